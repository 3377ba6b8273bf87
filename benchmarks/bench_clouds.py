#!/usr/bin/env python
"""What the models' clouds add to `index build`: results/clouds_speed.md.

For a seeded sample of a collection's models, one process and one thread: the time to describe each model with
the index defaults (no cache; the compiled kernels warmed up on another model first), and the time to describe
its cloud (``index._model_cloud``: ``index.CLOUD_POINTS`` surface samples, the families that take points), which
``index build`` adds unless ``--no-clouds``.  Best of ``--rounds`` per model::

    python benchmarks/bench_clouds.py --data ../shared/data/watertight --models 40 --out results/clouds_speed.md
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from datetime import datetime
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from template_descriptor import TemplateDescriptor  # noqa: E402
from template_descriptor.datasets import Dataset  # noqa: E402
from template_descriptor.descriptor import family_blocks  # noqa: E402
from template_descriptor.index import CLOUD_POINTS, _model_cloud  # noqa: E402
from template_descriptor.io import load_mesh  # noqa: E402
from template_descriptor.params import INDEX_DEFAULTS  # noqa: E402


def best(f, rounds: int) -> float:
    t = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        f()
        t.append(time.perf_counter() - t0)
    return min(t)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--models", type=int, default=40)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    command = "python benchmarks/bench_clouds.py " + " ".join(sys.argv[1:] if argv is None else argv)
    ds = Dataset.from_folder(args.data)
    rng = np.random.default_rng(args.seed)
    pick = np.sort(rng.choice(len(ds.paths), min(args.models, len(ds.paths)), replace=False))
    est = TemplateDescriptor(**INDEX_DEFAULTS, n_jobs=1, verbose=False)
    blocks = [b for b in family_blocks(est) if getattr(b, "takes_points", False)]
    warm = load_mesh(ds.paths[int(pick[0])])
    est.describe_one(warm)
    _model_cloud(warm, blocks)
    describe_s, cloud_s, faces = [], [], []
    for i in pick.tolist():
        M = load_mesh(ds.paths[i])
        faces.append(M.n_faces)
        describe_s.append(best(lambda M=M: est.describe_one(M), args.rounds))
        cloud_s.append(best(lambda M=M: _model_cloud(M, blocks), args.rounds))
        print(f"{ds.names[i]}: describe {describe_s[-1]:.3f} s, cloud {cloud_s[-1]:.3f} s", file=sys.stderr)
    d, c = np.array(describe_s), np.array(cloud_s)
    md = "\n".join([
        "# What the models' clouds add to `index build`", "",
        f"Written by `{command}` on {datetime.now():%Y-%m-%d %H:%M} ({platform.python_version()}, {os.cpu_count()} "
        f"CPUs, one process, one thread, load average {os.getloadavg()[0]:.2f}). {len(pick)} models of "
        f"{args.data} (seed {args.seed}; {int(np.median(faces))} faces median), best of {args.rounds} runs each, the "
        "compiled kernels warmed up first.", "",
        "| per model | median (s) | mean (s) | max (s) |", "|---|---:|---:|---:|",
        f"| describe with the index defaults (no cache) | {np.median(d):.3f} | {d.mean():.3f} | {d.max():.3f} |",
        f"| its cloud ({CLOUD_POINTS} points; {', '.join(b.family for b in blocks)}) | {np.median(c):.3f} | "
        f"{c.mean():.3f} | {c.max():.3f} |", "",
        f"The clouds add **{100 * c.sum() / d.sum():.0f} %** to the time of describing the models "
        "(`index build --no-clouds` leaves them out).", ""])
    print(md)
    if args.out:
        Path(args.out).write_text(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
