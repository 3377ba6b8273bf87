"""`index build` over a benchmark collection with --workers N and with --scheduler local:N, then a query demo.

1. Times ``template-descriptor index build DATA/off --out INDEX -t TEMPLATE`` twice from an empty
   cache: once with ``--workers N`` (a process pool) and once with ``--scheduler local:N`` (a Dask
   LocalCluster of N processes), and checks that both indexes hold bit-identical descriptors.
2. Makes a rotated, rescaled (×1.7), translated and decimated (½ the faces) copy of one benchmark
   model and queries it against the index (``query --json --render``).

Writes results/index_build.md and results/index_query.png::

    nice -n 10 .venv/bin/python benchmarks/bench_index.py --data ../shared/data/watertight --workers 2 --rounds 2 \\
        --out results/index_build.md
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def run(argv: list[str], env: dict) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "template_descriptor", *argv], env=env, capture_output=True, text=True)
    return time.perf_counter() - t0, proc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data" / "watertight"))
    ap.add_argument("--template", default="sphere")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--model", default="21", help="benchmark model to copy and query (default 21)")
    ap.add_argument("--seed", type=int, default=0, help="first rotation seed tried for the copy (default 0)")
    ap.add_argument("--rounds", type=int, default=2,
                    help="builds of each kind, in alternating order (default 2: A B, then B A)")
    ap.add_argument("--out", default=None, help="Markdown report (default: print only)")
    args = ap.parse_args(argv)

    from scipy.spatial.transform import Rotation

    from template_descriptor.index import ShapeIndex
    from template_descriptor.io import load_mesh, save_mesh
    from template_descriptor.mesh import Mesh, is_closed_manifold
    from template_descriptor.template_make import decimate

    off = Path(args.data) / "off"
    n_models = len(list(off.glob("*.off")))
    work = Path(tempfile.mkdtemp(prefix="bench-index-"))
    env = {**os.environ, "TEMPLATE_DESCRIPTOR_CACHE": str(work / "unused-cache")}
    times: dict[str, list[float]] = {}
    indexes = {}
    identical = True
    variants = [(f"--workers {args.workers}", ["--workers", str(args.workers)]),
                (f"--scheduler local:{args.workers}", ["--scheduler", f"local:{args.workers}"])]
    try:
        for r in range(args.rounds):
            for label, extra in (variants if r % 2 == 0 else variants[::-1]):  # alternate the order: shared load
                key = label.split()[0].strip("-")
                out, cache = work / f"{key}-{r}", work / f"cache-{key}-{r}"
                t, proc = run(["index", "build", str(off), "--out", str(out), "-t", args.template, "--cache",
                               str(cache), "--quiet", *extra], env)
                if proc.returncode not in (0, 1):
                    raise SystemExit(f"index build {label} failed:\n{proc.stderr}")
                times.setdefault(label, []).append(t)
                indexes[label] = ShapeIndex.load(out)
                first = next(iter(indexes.values()))
                identical = identical and first.names == indexes[label].names and np.array_equal(
                    first.descriptors, indexes[label].descriptors)
                shutil.rmtree(cache, ignore_errors=True)
                print(f"round {r + 1}: index build {label}: {t:.1f} s, {len(indexes[label])} models", flush=True)
        print(f"bit-identical across all builds: {identical}")

        M = load_mesh(off / f"{args.model}.off")
        for seed in range(args.seed, args.seed + 20):  # the first rotation whose decimated copy stays closed
            R = Rotation.random(random_state=np.random.default_rng(seed)).as_matrix()
            V, F = decimate(M.vertices @ R.T * 1.7 + np.array([1.0, -2.0, 0.5]), M.faces, M.faces.shape[0] // 2)
            if is_closed_manifold(F):
                break
        else:
            raise SystemExit(f"no decimated copy of {args.model} stayed closed; choose another --model")
        copy = work / f"{args.model}-copy.off"
        save_mesh(copy, Mesh(V, F))
        png = Path(args.out).with_name("index_query.png") if args.out else work / "index_query.png"
        t, proc = run(["query", str(copy), "--index", str(work / f"workers-{args.rounds - 1}"), "--top", "5", "--json",
                       "--render", str(png)], env)
        if proc.returncode != 0:
            raise SystemExit(f"query failed:\n{proc.stderr}")
        hits = json.loads(proc.stdout.splitlines()[0])["hits"]
        print(f"query of a rotated, ×1.7, decimated ({M.faces.shape[0]} → {F.shape[0]} faces) copy of "
              f"{args.model}: {[(h['name'], round(h['distance'], 4)) for h in hits]} in {t:.1f} s")
    finally:
        shutil.rmtree(work, ignore_errors=True)

    if args.out:
        order_text = " / ".join(" then ".join(v[0] for v in (variants if r % 2 == 0 else variants[::-1]))
                                for r in range(args.rounds))
        lines = [
            "# `index build` over the benchmark, and a query",
            "",
            f"Written by `benchmarks/bench_index.py --data {args.data} --workers {args.workers} "
            f"--template {args.template} --model {args.model} --seed {args.seed} --rounds {args.rounds} "
            f"--out {args.out}` "
            f"on {os.cpu_count()} cores shared with other work (wall times include process and cluster start-up; "
            "each run from an empty cache).",
            "",
            f"| {n_models} models, template {args.template} | wall time per run (s) | models indexed |",
            "|---|---:|---:|",
            *[f"| `index build {label}` | {', '.join(f'{x:.1f}' for x in t)} | {len(indexes[label])} |"
              for label, t in times.items()],
            "",
            f"Runs in alternating order ({order_text}); the machine's other load varies between runs.",
            "",
            f"Descriptors bit-identical across all the builds: **{identical}**.",
            "",
            f"Query: model {args.model} rotated at random (seed {seed}), scaled ×1.7, translated and decimated "
            f"from {M.faces.shape[0]} to {F.shape[0]} faces (`query --top 5 --json --render`, {t:.1f} s "
            "with start-up):",
            "",
            "| rank | name | distance |",
            "|---:|---|---:|",
            *[f"| {r} | {h['name']} | {h['distance']:.4g} |" for r, h in enumerate(hits, 1)],
            "",
            f"![query and hits]({png.name})",
            "",
        ]
        Path(args.out).write_text("\n".join(lines), encoding="utf-8")
        print(f"wrote {args.out} and {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
