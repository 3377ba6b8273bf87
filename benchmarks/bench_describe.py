"""``describe`` with the six bundled templates, default settings, one worker, no cache: before against now.

Run from the repository root::

    python benchmarks/bench_describe.py --before ../wt-before          # a checkout of the earlier code
    python benchmarks/bench_describe.py --before ../wt-before --out results/describe_speed.md

Each version runs in its own fresh interpreter (its own ``sys.path``; the on-disk compilation cache
as found, after one warm-up model so that compilation is not timed), on the benchmark models with ids
1, 11, 21, ..., 391 (``--every``): read, normalize, map onto the six templates, expand.  The two
versions alternate ``--repeats`` times in one run, one thread each (``NUMBA_NUM_THREADS=1``,
``OPENBLAS_NUM_THREADS=1``), and the best wall time of each is compared.  The earlier code's default
mean-value mode was exact; this one's is the far field at the default tolerance.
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
SIX = ("sphere", "plier", "fourleg", "teddy", "fish", "hand")

CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
from template_descriptor import describe
from template_descriptor.io import load_mesh
from template_descriptor.template import Template
paths = json.loads(sys.argv[2])
T = [Template.load(n) for n in json.loads(sys.argv[3])]
for t in T:
    t.eigenvectors  # the templates' bases are set-up, not per-model work
describe(load_mesh(paths[0]), T)  # warm-up: loads (or compiles) the kernels
t0 = time.perf_counter()
rows = [describe(load_mesh(p), T) for p in paths]
print(json.dumps({"seconds": time.perf_counter() - t0, "rows": [r.tolist() for r in rows]}))
"""


def run(repo: Path, paths: list[str]) -> dict:
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    env.pop("PYTHONPATH", None)
    out = subprocess.run([sys.executable, "-c", CHILD, str(repo), json.dumps(paths), json.dumps(SIX)],
                         check=True, capture_output=True, text=True, env=env, cwd=repo)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    import numpy as np

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", required=True, help="a checkout of the earlier code (its repository root)")
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data" / "watertight"))
    ap.add_argument("--every", type=int, default=10, help="models 1, 1 + every, ... (default 10: 38 models)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", help="also write the figures as Markdown here")
    args = ap.parse_args()
    off = Path(args.data) / "off"
    ids = [i for i in range(1, 10_000, args.every) if (off / f"{i}.off").is_file()]
    paths = [str(off / f"{i}.off") for i in ids]
    before_repo = Path(args.before).resolve()
    commit = {k: subprocess.run(["git", "-C", str(r), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True).stdout.strip() for k, r in (("before", before_repo), ("now", REPO))}
    times: dict[str, list[float]] = {"before": [], "now": []}
    rows = {}
    for _ in range(args.repeats):
        for label, repo in (("before", before_repo), ("now", REPO)):
            r = run(repo, paths)
            times[label].append(r["seconds"])
            rows[label] = np.array(r["rows"])
            print(f"{label}: {r['seconds']:.2f} s", file=sys.stderr)
    best = {k: min(v) for k, v in times.items()}
    err = np.linalg.norm(rows["now"] - rows["before"], axis=1) / np.linalg.norm(rows["before"], axis=1)
    lines = [
        "# `describe` with the six templates: earlier exact default against the current default", "",
        f"Produced by `python benchmarks/bench_describe.py --before DIR --out FILE` on "
        f"{time.strftime('%Y-%m-%d %H:%M')} ({os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}, "
        f"Python {platform.python_version()}).  {len(paths)} benchmark models (ids {ids[0]}, {ids[1]}, ..., "
        f"{ids[-1]}); one process and one thread each, no cache, compilation not timed; best of "
        f"{args.repeats} alternating runs.", "",
        "| code | commit | default mean-value mode | wall time (s) | per model (s) | all runs (s) |",
        "|---|---|---|---:|---:|---|",
        f"| before | {commit['before']} | exact | {best['before']:.2f} | {best['before'] / len(paths):.3f} | "
        + ", ".join(f"{t:.2f}" for t in times["before"]) + " |",
        f"| now | {commit['now']} | far field, default tolerance | {best['now']:.2f} | "
        f"{best['now'] / len(paths):.3f} | " + ", ".join(f"{t:.2f}" for t in times["now"]) + " |", "",
        f"**Speed-up: {best['before'] / best['now']:.2f}×.**  Descriptors of now against before: relative "
        f"2-norm difference max {err.max():.2e}, median {np.median(err):.2e}.", ""]
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
