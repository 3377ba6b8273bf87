"""Where the time of one descriptor goes: every stage of the pipeline, timed per model.

Run from the repository root::

    python benchmarks/bench_pipeline.py --label before            # writes results/pipeline-before.json
    python benchmarks/bench_pipeline.py --label after --out results/pipeline.md

Each run times, for every chosen benchmark model (default: all of them), in one process and one thread of
work at a time:

* ``read`` (``load_mesh``), ``validate`` (closed and edge-manifold check), ``normalize``;
* ``sphere exact`` / ``sphere far-field``: mean-value mapping of f onto the sphere template's vertices
  (tolerance 0 and 1e-6), and ``expand`` (g = f̂ / f_T, c = scale · φᵀ R g);
* ``six exact`` / ``six far-field``: the six bundled templates' vertices in one stacked kernel call,
  as ``describe`` does;
* ``default six``: the six-template descriptor with the package's default parameters, end to end
  from the file (read, normalize, map, expand);
* ``shape-dna`` and ``d2``: the peer families;
* ``write``: one row into a descriptor ``.npz``.

It also measures cold-process costs in fresh interpreters: ``import template_descriptor``, and the
first mean-value call (exact and far-field) against the second in the same process, with the on-disk
compilation cache as it is.

Each label's figures go to ``results/pipeline-LABEL.json``; ``--out`` renders every label found there
side by side (median and 90th percentile per stage) as Markdown.  The machine may be shared: the load
average is recorded.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from template_descriptor import describe  # noqa: E402
from template_descriptor.datasets import Dataset  # noqa: E402
from template_descriptor.io import load_mesh
from template_descriptor.mapping import mean_value_interpolation  # noqa: E402
from template_descriptor.mesh import is_closed_manifold, normalize  # noqa: E402
from template_descriptor.peers import d2_histogram, shape_dna  # noqa: E402
from template_descriptor.template import Template  # noqa: E402

SIX = ("sphere", "plier", "fourleg", "teddy", "fish", "hand")
STAGES = ("read", "validate", "normalize", "sphere exact", "sphere far-field", "expand", "six exact",
          "six far-field", "default six", "shape-dna", "d2", "write")


def _timed(fn, *a, **kw):
    t0 = time.perf_counter()
    out = fn(*a, **kw)
    return out, time.perf_counter() - t0


def time_model(path: Path, templates: list[Template], workdir: Path) -> dict[str, float]:
    t: dict[str, float] = {}
    M, t["read"] = _timed(load_mesh, path)
    _, t["validate"] = _timed(is_closed_manifold, M.faces)
    S, t["normalize"] = _timed(normalize, M)
    f = np.linalg.norm(S.vertices, axis=1)
    T0 = templates[0]
    f_hat, t["sphere exact"] = _timed(mean_value_interpolation, S.vertices, S.faces, f, T0.vertices)
    _, t["sphere far-field"] = _timed(mean_value_interpolation, S.vertices, S.faces, f, T0.vertices,
                                      tolerance=1e-6)
    _, t["expand"] = _timed(T0.expand, f_hat / T0.f_T)
    P = np.vstack([T.vertices for T in templates])
    _, t["six exact"] = _timed(mean_value_interpolation, S.vertices, S.faces, f, P)
    _, t["six far-field"] = _timed(mean_value_interpolation, S.vertices, S.faces, f, P, tolerance=1e-6)
    t0 = time.perf_counter()
    row = describe(load_mesh(path), templates)
    t["default six"] = time.perf_counter() - t0
    _, t["shape-dna"] = _timed(shape_dna, S)
    _, t["d2"] = _timed(d2_histogram, S)
    t0 = time.perf_counter()
    np.savez(workdir / "row.npz", descriptors=row[None, :], names=np.array([path.stem]))
    t["write"] = time.perf_counter() - t0
    return t


COLD = r"""
import time, sys
t0 = time.perf_counter()
import numpy as np
from template_descriptor.mapping import mean_value_interpolation
from template_descriptor.mesh import sphere_mesh
t_import = time.perf_counter() - t0
S = sphere_mesh(2000)
P = sphere_mesh(500).vertices * 0.5
f = np.linalg.norm(S.vertices, axis=1)
out = {"import mapping": t_import}
for tol, name in ((0.0, "exact"), (1e-6, "far-field")):
    t0 = time.perf_counter(); mean_value_interpolation(S.vertices, S.faces, f, P, tolerance=tol)
    out[f"first {name} call"] = time.perf_counter() - t0
    t0 = time.perf_counter(); mean_value_interpolation(S.vertices, S.faces, f, P, tolerance=tol)
    out[f"second {name} call"] = time.perf_counter() - t0
print(__import__("json").dumps(out))
"""


def cold_costs(repeats: int = 2) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import template_descriptor"], check=True, env=env)
    out = {"python + import template_descriptor": time.perf_counter() - t0}
    runs = []
    for _ in range(repeats):  # the first may fill the on-disk compilation cache; report the last
        res = subprocess.run([sys.executable, "-c", COLD], check=True, env=env, capture_output=True, text=True)
        runs.append(json.loads(res.stdout.strip().splitlines()[-1]))
    out.update({f"{k} (first process)": v for k, v in runs[0].items()})
    out.update({f"{k} (later process)": v for k, v in runs[-1].items()})
    return out


def render(results_dir: Path) -> str:
    runs = {}
    for p in sorted(results_dir.glob("pipeline-*.json")):
        runs[p.stem.removeprefix("pipeline-")] = json.loads(p.read_text())
    labels = sorted(runs, key=lambda k: (k != "before", runs[k]["meta"]["when"]))  # "before" first
    lines = ["# Where the time goes: the pipeline stage by stage", "",
             "Written by `python benchmarks/bench_pipeline.py --label LABEL --out results/pipeline.md` "
             "(each label's run is kept in `results/pipeline-LABEL.json`). Seconds per model, one process.", ""]
    for k in labels:
        m = runs[k]["meta"]
        cold = (f"; cold-process costs measured again at commit {m['cold_commit']}, {m['cold_when']}"
                if "cold_commit" in m else "")
        lines.append(f"- **{k}**: {m['models']} models, commit {m['commit']}, {m['when']}, {m['cpus']} CPUs, "
                     f"load average {m['load']}, numba threads {m.get('numba_threads', '?')}, Python {m['python']}"
                     f"{cold}.")
    lines += ["", "| stage | " + " | ".join(f"{k} median | {k} p90" for k in labels) + " |",
              "|---|" + "---:|---:|" * len(labels)]
    for s in STAGES:
        cells = []
        for k in labels:
            st = runs[k]["stages"].get(s)
            cells.append(f"{st['median']:.4f} | {st['p90']:.4f}" if st else "– | –")
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    lines += ["", "Cold-process costs (seconds; fresh interpreters, on-disk compilation cache as found):", "",
              "| cost | " + " | ".join(labels) + " |", "|---|" + "---:|" * len(labels)]
    keys = list(dict.fromkeys(k for lab in labels for k in runs[lab]["cold"]))
    for key in keys:
        lines.append(f"| {key} | " + " | ".join(
            f"{runs[lab]['cold'][key]:.3f}" if key in runs[lab]["cold"] else "–" for lab in labels) + " |")
    return "\n".join(lines) + "\n"


def _commit() -> str:
    return subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True).stdout.strip()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--label", help="name of this run (its figures go to results/pipeline-LABEL.json)")
    ap.add_argument("--data", default=None, help="benchmark folder (default: ../shared/data/watertight)")
    ap.add_argument("--every", type=int, default=1, help="every k-th model only (default: all)")
    ap.add_argument("--results", default=str(REPO / "results"), help="folder of the pipeline-*.json files")
    ap.add_argument("--out", help="render every label's figures into this Markdown file")
    ap.add_argument("--cold-only", action="store_true",
                    help="measure only the cold-process costs again, into the existing figures of --label")
    args = ap.parse_args()
    results = Path(args.results)
    if args.label and args.cold_only:
        path = results / f"pipeline-{args.label}.json"
        record = json.loads(path.read_text())
        record["cold"] = cold_costs()
        record["meta"]["cold_commit"] = _commit()
        record["meta"]["cold_when"] = time.strftime("%Y-%m-%d %H:%M")
        path.write_text(json.dumps(record, indent=1) + "\n")
        for k, v in record["cold"].items():
            print(f"{k:>40}: {v:.3f} s")
    elif args.label:
        ds = Dataset.watertight(args.data) if args.data is None else Dataset.from_folder(args.data)
        paths = ds.paths[:: args.every]
        templates = [Template.load(n) for n in SIX]
        bases = [T.eigenvectors for T in templates]  # the templates' bases are set-up, not per-model work
        del bases
        per: dict[str, list[float]] = {s: [] for s in STAGES}
        with tempfile.TemporaryDirectory() as tmp:
            time_model(paths[0], templates, Path(tmp))  # warm-up: compilation is measured by cold_costs
            for i, p in enumerate(paths):
                for k, v in time_model(p, templates, Path(tmp)).items():
                    per[k].append(v)
                print(f"\r{i + 1}/{len(paths)}", end="", file=sys.stderr, flush=True)
        print(file=sys.stderr)
        commit = _commit()
        record = {
            "meta": {"models": len(paths), "commit": commit, "when": time.strftime("%Y-%m-%d %H:%M"),
                     "cpus": os.cpu_count(), "load": round(os.getloadavg()[0], 2),
                     "numba_threads": int(__import__("numba").config.NUMBA_NUM_THREADS),
                     "python": platform.python_version()},
            "stages": {k: {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)),
                           "total": float(np.sum(v))} for k, v in per.items()},
            "cold": cold_costs(),
        }
        results.mkdir(parents=True, exist_ok=True)
        (results / f"pipeline-{args.label}.json").write_text(json.dumps(record, indent=1) + "\n")
        for k, v in record["stages"].items():
            print(f"{k:>18}: median {v['median']:.4f} s  p90 {v['p90']:.4f} s  total {v['total']:.1f} s")
        for k, v in record["cold"].items():
            print(f"{k:>40}: {v:.3f} s")
    if args.out:
        Path(args.out).write_text(render(results))
        print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
