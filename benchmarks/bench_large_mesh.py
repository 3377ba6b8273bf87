"""A big mesh described and queried against the 400-model default index: wall time per stage and peak RSS, one core.

Run from the repository root::

    python benchmarks/bench_large_mesh.py                                   # builds the index in a temp folder
    python benchmarks/bench_large_mesh.py --index /tmp/idx400 --out results/large_meshes.md

The big meshes are Watertight models midpoint-subdivided (:func:`~template_descriptor.mesh.subdivide_midpoints`):
for each ``--faces`` target, the model and number of subdivisions whose face count comes nearest to it (at least
the target), vertex and face order shuffled (``--seed``: a scan's order is not a subdivision's), written as binary
PLY (float32 coordinates, as scanners write them) to a temporary folder.  The default index (``index build`` with
the defaults: six templates, Shape-DNA, D2) of the Watertight models is built with ``--workers`` or reused
(``--index``).  Each mesh is then described and queried in a fresh interpreter restricted to one thread
(``OMP_NUM_THREADS=1`` and the like) and, where ``taskset`` exists, one core: ``ShapeIndex.describe_with_record``
(read, face budget, repair, normalization, families; each stage timed where
:func:`~template_descriptor.pipeline.describe_model` calls it), then ``ShapeIndex.query`` of the descriptor
(fused search and re-ranking).  Peak RSS is the child's ``ru_maxrss``; CPU is its user + system time, which
other work on the machine does not inflate as it does wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "watertight" / "off"

CHILD = r"""
import json, resource, sys, time
t_start = time.perf_counter()
from template_descriptor import pipeline
from template_descriptor.index import ShapeIndex
stages, cpu = {}, {}
def timed(name, f):
    def g(*a, **kw):
        t, c = time.perf_counter(), time.process_time()
        try:
            return f(*a, **kw)
        finally:
            stages[name] = stages.get(name, 0.0) + time.perf_counter() - t
            cpu[name] = cpu.get(name, 0.0) + time.process_time() - c
    return g
for name in ("load_mesh", "within_budget", "repair_mesh", "normalize", "describe_blocks"):
    setattr(pipeline, name, timed(name, getattr(pipeline, name)))
t = time.perf_counter()
idx = ShapeIndex.load(sys.argv[1])
idx.describe(sys.argv[3])  # warm-up on the original model: kernels and templates loaded
stages.clear()
cpu.clear()
t_setup = time.perf_counter() - t
t, c = time.perf_counter(), time.process_time()
D, record = idx.describe_with_record(sys.argv[2])
t_describe, c_describe = time.perf_counter() - t, time.process_time() - c
t, c = time.perf_counter(), time.process_time()
hits = idx.query(D, k=10)
t_query, c_query = time.perf_counter() - t, time.process_time() - c
ru = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"stages": stages, "stages_cpu": cpu, "setup": t_setup, "describe": t_describe, "query": t_query,
                  "describe_cpu": c_describe, "query_cpu": c_query,
                  "total": time.perf_counter() - t_start, "cpu": ru.ru_utime + ru.ru_stime,
                  "peak_rss_mb": ru.ru_maxrss / 1024, "record": json.loads(record) if record else None,
                  "hits": [h.name for h in hits[:3]]}))
"""


def face_counts(folder: Path) -> dict[Path, int]:
    """Face count of each OFF file from its header (the line after 'OFF')."""
    out = {}
    for p in sorted(folder.glob("*.off")):
        with open(p) as fh:
            tokens: list[str] = []
            for line in fh:
                tokens += line.split("#", 1)[0].split()
                if len(tokens) >= 3:
                    break
        out[p] = int(tokens[2] if tokens[0].upper() == "OFF" else tokens[1])
    return out


def pick(counts: dict[Path, int], target: int) -> tuple[Path, int, int]:
    """The (model, subdivisions, faces) whose subdivided face count is the nearest at or above ``target``."""
    best = None
    for p, m in counts.items():
        k = 0
        while m * 4**k < target:
            k += 1
        cand = (m * 4**k - target, p, k, m * 4**k)
        best = cand if best is None or cand[:1] < best[:1] else best
    return best[1], best[2], best[3]


def write_ply(path: Path, V: np.ndarray, F: np.ndarray) -> None:
    """Binary little-endian PLY, float32 coordinates, 'list uchar int' faces."""
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(V)}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n")
    rec = np.empty(len(F), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rec["n"] = 3
    rec["i"] = F
    with open(path, "wb") as fh:
        fh.write(head.encode("ascii"))
        fh.write(np.ascontiguousarray(V, "<f4").tobytes())
        fh.write(rec.tobytes())


def make_mesh(src: Path, k: int, seed: int, out: Path) -> tuple[int, int]:
    from template_descriptor.io import load_mesh
    from template_descriptor.mesh import subdivide_midpoints

    M = load_mesh(src)
    V, F = M.vertices, M.faces
    for _ in range(k):
        V, F = subdivide_midpoints(V, F)
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(V))
    rank = np.empty_like(perm)
    rank[perm] = np.arange(len(V))
    V, F = V[perm], rank[F][rng.permutation(len(F))]
    write_ply(out, V, F)
    return len(V), len(F)


def one_core_command() -> list[str]:
    if shutil.which("taskset") and hasattr(os, "sched_getaffinity"):
        return ["taskset", "-c", str(min(os.sched_getaffinity(0)))]
    return []


def run_child(index: Path, mesh: Path, warm: Path) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
               MKL_NUM_THREADS="1")
    env.pop("PYTHONPATH", None)
    t = time.perf_counter()
    out = subprocess.run([*one_core_command(), sys.executable, "-c", CHILD, str(index), str(mesh), str(warm)],
                         check=True, capture_output=True, text=True, env=env, cwd=REPO)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res["process_wall"] = time.perf_counter() - t
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(DATA), help="the Watertight models' OFF folder")
    ap.add_argument("--index", help="the default index of --data (built there if the folder does not exist)")
    ap.add_argument("--workers", type=int, default=2, help="workers of the index build")
    ap.add_argument("--faces", type=float, action="append", help="face count targets (default: 1e5, 1e6, 3.56e6)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the vertex and face order")
    ap.add_argument("--out", help="markdown file to write the table into (its own section, between markers)")
    args = ap.parse_args()
    targets = [int(f) for f in (args.faces or [1e5, 1e6, 3.56e6])]
    data = Path(args.data)
    tmp = Path(tempfile.mkdtemp(prefix="bench_large_mesh_"))
    index = Path(args.index) if args.index else tmp / "index"
    if not index.exists():
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "template_descriptor", "index", "build", str(data), "--out", str(index),
                        "--workers", str(args.workers), "--quiet"], check=True, cwd=REPO)
        print(f"index built in {time.perf_counter() - t:.0f} s", file=sys.stderr)
    counts = face_counts(data)
    rows = []
    try:
        for target in targets:
            src, k, _ = pick(counts, target)
            mesh = tmp / f"{src.stem}_x{k}.ply"
            nv, nf = make_mesh(src, k, args.seed, mesh)
            res = run_child(index, mesh, src)
            res.update(model=src.name, subdivisions=k, vertices=nv, faces=nf, mb=mesh.stat().st_size / 1e6)
            rows.append(res)
            print(json.dumps({k2: v for k2, v in res.items() if k2 != "record"}), file=sys.stderr)
            mesh.unlink()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)  # the meshes, and the index unless --index named it
    text = table(rows, args)
    print(text)
    if args.out:
        write_section(Path(args.out), "bench_large_mesh", text)


def write_section(path: Path, name: str, text: str) -> None:
    """Replace (or add, first) the section between ``<!-- name -->`` and ``<!-- /name -->`` of a markdown file
    (scripts/face_budget_study.py writes its own section of the same file)."""
    import re

    block = f"<!-- {name} -->\n{text.rstrip()}\n<!-- /{name} -->\n"
    old = path.read_text() if path.exists() else ""
    pat = re.compile(rf"<!-- {re.escape(name)} -->.*?<!-- /{re.escape(name)} -->\n", re.S)
    path.write_text(pat.sub(lambda _: block, old) if pat.search(old) else block + ("\n" + old if old else ""))


def table(rows: list[dict], args) -> str:
    cols = ("load_mesh", "within_budget", "repair_mesh", "normalize", "describe_blocks")
    lines = [
        "# Big meshes: described and queried on one core",
        "",
        f"Written by `python benchmarks/bench_large_mesh.py{' --out ' + args.out if args.out else ''}` "
        f"(seed {args.seed}) on {platform.node() or 'this machine'} ({platform.processor() or platform.machine()}, "
        f"Python {platform.python_version()}, {os.cpu_count()} cores shared with other work).",
        "Each mesh: a Watertight model midpoint-subdivided, vertex and face order shuffled, binary PLY; described by",
        "the 400-model default index (six templates, Shape-DNA, D2; `repair auto`) in a fresh one-thread interpreter",
        "pinned to one core, after a warm-up model (kernels and templates loaded), then its descriptor queried",
        "(fused search, re-ranking, top 10).  Each cell: seconds of wall time (and of CPU time of the one-thread",
        "child, which other work on a shared machine does not inflate as it does wall time); *process*: the whole",
        "child (interpreter start, imports, index load, warm-up model) and its peak RSS.",
        "",
        "| faces | model | MB | read | face budget | repair | normalize | families | **described** | query "
        "| described + queried | process | peak RSS |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        s, c = r["stages"], r["stages_cpu"]
        lines.append(
            f"| {r['faces']:,} | {r['model']} ×4^{r['subdivisions']} | {r['mb']:.0f} | "
            + " | ".join(f"{s.get(k, 0.0):.2f} ({c.get(k, 0.0):.2f})" for k in cols)
            + f" | **{r['describe']:.2f} ({r['describe_cpu']:.2f})** | {r['query']:.2f} ({r['query_cpu']:.2f}) "
            f"| {r['describe'] + r['query']:.2f} ({r['describe_cpu'] + r['query_cpu']:.2f}) "
            f"| {r['process_wall']:.1f} ({r['cpu']:.1f}) | {r['peak_rss_mb']:,.0f} MB |")
    lines += ["", "Repair records (the face budget's decimation is its first entry):", ""]
    from template_descriptor.repair import RepairReport

    for r in rows:
        if r.get("record"):
            lines.append(f"- {r['faces']:,} faces: {RepairReport.from_dict(r['record']).summary()}; "
                         f"first hits {', '.join(r['hits'])}")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
