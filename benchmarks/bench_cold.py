"""Cold single calls of mean-value interpolation on model 305: far field vs exact, each building its structures.

Run from the repository root::

    python benchmarks/bench_cold.py --out results/cold_call.md

Model 305 of the benchmark (55,644 faces, normalized), f = |x|, the sphere template's 500 vertices.  Each
call starts from an empty mesh cache, so the exact call pays its mesh preparation and the far-field call
its preparation, tree and moments too.  The calls alternate ``--repeats`` times in a fresh interpreter per
thread count (``NUMBA_NUM_THREADS``); the best time of each is reported, with the median.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
import numpy as np
sys.path.insert(0, sys.argv[1])
from template_descriptor.mapping import mean_value_interpolation, _prepared
from template_descriptor.mesh import normalize
from template_descriptor.io import load_mesh
from template_descriptor.template import Template
S = normalize(load_mesh(sys.argv[2]))
V, F = S.vertices, S.faces
f = np.linalg.norm(V, axis=1)
X = Template.load("sphere").vertices
tols = json.loads(sys.argv[4])
def cold(tol):
    _prepared._cache.clear()
    t0 = time.perf_counter()
    out = mean_value_interpolation(V, F, f, X, tolerance=tol)
    return time.perf_counter() - t0, out
for tol in [0.0] + tols:
    cold(tol)  # loads (or compiles) the kernels
times = {str(t): [] for t in [0.0] + tols}
for _ in range(int(sys.argv[3])):
    for tol in [0.0] + tols:
        times[str(tol)].append(cold(tol)[0])
exact = cold(0.0)[1]
scale = np.maximum(np.abs(exact), 1e-3 * np.abs(f).max())
err = {str(t): float((np.abs(cold(t)[1] - exact) / scale).max()) for t in tols}
print(json.dumps({"times": times, "err": err, "faces": int(F.shape[0])}))
"""


STAGES = r"""
import json, sys, time
import numpy as np
sys.path.insert(0, sys.argv[1])
from template_descriptor.mapping import _bvh, _prepared
from template_descriptor.mapping import mean_value as mv
from template_descriptor.mesh import normalize
from template_descriptor.io import load_mesh
from template_descriptor.template import Template
S = normalize(load_mesh(sys.argv[2]))
f = np.linalg.norm(S.vertices, axis=1)
tol = float(sys.argv[4])
def once():
    _prepared._cache.clear()
    t = [time.perf_counter()]
    V, F, g, X, _ = mv._check_inputs(S.vertices, S.faces, f, Template.load("sphere").vertices, tol)
    prep = _prepared.prepare(V, F); t.append(time.perf_counter())
    tree = _bvh._tree(prep); t.append(time.perf_counter())
    _bvh._moments(prep, tree, g, _bvh.order_for_tolerance(tol)); t.append(time.perf_counter())
    _bvh.far_field(prep, g, X, tol); t.append(time.perf_counter())
    return np.diff(t)
once()
print(json.dumps(np.min([once() for _ in range(int(sys.argv[3]))], axis=0).tolist()))
"""


def stages(args, path) -> list[str]:
    """Best-of-repeats time of each stage of a cold far-field call, per thread count (Markdown rows)."""
    tol = float(args.tolerances.split(",")[0])
    lines = ["", f"Stages of one cold far-field call at tolerance {tol:g} (ms, best of {args.repeats}; "
             "`--stages`): checks and mesh preparation, tree, moments, evaluation.", "",
             "| numba threads | preparation | tree | moments | evaluation | total |", "|---:|---:|---:|---:|---:|---:|"]
    for n in args.threads.split(","):
        env = dict(os.environ, NUMBA_NUM_THREADS=n, OPENBLAS_NUM_THREADS=n)
        cmd = [sys.executable, "-c", STAGES, str(REPO), str(path), str(args.repeats), str(tol)]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
        r = json.loads(out.strip().splitlines()[-1])
        lines.append(f"| {n} | " + " | ".join(f"{1e3 * x:.1f}" for x in r) + f" | {1e3 * sum(r):.1f} |")
    return lines


def main() -> None:
    import numpy as np

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data" / "watertight"))
    ap.add_argument("--model", type=int, default=305)
    ap.add_argument("--threads", default="1,2", help="numba thread counts (default 1,2)")
    ap.add_argument("--tolerances", default="1e-6,1e-4")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", help="also write the table as Markdown here")
    ap.add_argument("--stages", action="store_true",
                    help="also time the stages of a cold far-field call (at the first tolerance)")
    args = ap.parse_args()
    tols = [float(t) for t in args.tolerances.split(",")]
    path = Path(args.data) / "off" / f"{args.model}.off"
    lines = ["# Cold single calls: far field against exact", "",
             f"Produced by `python benchmarks/bench_cold.py{'' if args.repeats == 7 else f' --repeats {args.repeats}'}"
             f"{' --stages' if args.stages else ''}"
             f" --out FILE` on {time.strftime('%Y-%m-%d %H:%M')} "
             f"({os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}, Python {platform.python_version()}).  "
             f"Model {args.model}, the sphere template's 500 vertices, an empty mesh cache before every call; "
             f"best (and median) of {args.repeats} alternating calls.", "",
             "| numba threads | tolerance | cold (s) best | median | exact cold (s) best | median | "
             "speed-up (best) | speed-up (median) | max error / tolerance |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for n in args.threads.split(","):
        env = dict(os.environ, NUMBA_NUM_THREADS=n, OPENBLAS_NUM_THREADS=n)
        r = json.loads(subprocess.run([sys.executable, "-c", CHILD, str(REPO), str(path), str(args.repeats),
                                       json.dumps(tols)], check=True, capture_output=True, text=True,
                                      env=env).stdout.strip().splitlines()[-1])
        ex = r["times"]["0.0"]
        for t in tols:
            ff = r["times"][str(t)]
            lines.append(f"| {n} | {t:g} | {min(ff):.4f} | {np.median(ff):.4f} | {min(ex):.4f} | "
                         f"{np.median(ex):.4f} | {min(ex) / min(ff):.2f} | {np.median(ex) / np.median(ff):.2f} | "
                         f"{r['err'][str(t)] / t:.2f} |")
    if args.stages:
        lines += stages(args, path)
    lines.append("")
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
