"""A point cloud of up to 10⁶ points queried end to end against a default index: wall and CPU time, one core.

Run from the repository root::

    python benchmarks/bench_points.py                          # an index of the bundled sample, built here
    python benchmarks/bench_points.py --index IDX --points 1000000 100000 10000 --out results/point_speed.md

The clouds are area-uniform samples of the sample's model ``--model`` (seed 0), written as ``.xyz`` text
(six columns: x y z and a normal, as scanners export), binary little-endian PLY (float32 x y z), binary PCD and,
where laspy is installed, LAS.  Each is queried in a fresh interpreter restricted to one thread (and one core
where ``taskset`` exists):

* *in process*: ``ShapeIndex.load`` and a warm-up query (kernels compiled or loaded, as in a session that has
  queried before) are not counted; then ``load_model`` (reading), ``ShapeIndex.describe_with_record`` (reading
  again, and the families that take points) and ``ShapeIndex.query`` of the descriptor (fused search and
  re-ranking) are timed;
* *CLI*: ``template-descriptor query -i IDX CLOUD --top 10 --json``, the whole command's wall time (interpreter
  start, imports, index loading, kernels from numba's cache, the query), and the same with ``--partial`` (the
  cloud as a one-sided scan, against the index's simulated scans).

The index is the defaults' (``index build --partial`` of the sample: six templates; template, Shape-DNA, D2,
views; simulated one-sided scans), so a cloud's query is fused over the families it has.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "template_descriptor" / "sample"

CHILD = r"""
import json, resource, sys, time
from template_descriptor.index import ShapeIndex
from template_descriptor.io import load_model
idx = ShapeIndex.load(sys.argv[1])
idx.query(sys.argv[3], k=10)  # warm-up: kernels loaded, describers made
t, c = time.perf_counter(), time.process_time()
C = load_model(sys.argv[2])
t_read, c_read = time.perf_counter() - t, time.process_time() - c
t, c = time.perf_counter(), time.process_time()
D, record = idx.describe_with_record(sys.argv[2])
t_describe, c_describe = time.perf_counter() - t, time.process_time() - c
t, c = time.perf_counter(), time.process_time()
hits = idx.query(D, k=10)
t_query, c_query = time.perf_counter() - t, time.process_time() - c
ru = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"points": C.n_points, "read": t_read, "read_cpu": c_read, "describe": t_describe,
                  "describe_cpu": c_describe, "query": t_query, "query_cpu": c_query,
                  "peak_rss_mb": ru.ru_maxrss / 1024, "hits": [h.name for h in hits[:3]]}))
"""

ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}


def write_clouds(folder: Path, model: str, n: int) -> list[Path]:
    from template_descriptor.io import load_mesh
    from template_descriptor.mapping import sample_surface

    M = load_mesh(SAMPLE / f"{model}.off")
    P, fi = sample_surface(M.vertices, M.faces, n, seed=0)
    e1 = M.vertices[M.faces[fi, 1]] - M.vertices[M.faces[fi, 0]]
    e2 = M.vertices[M.faces[fi, 2]] - M.vertices[M.faces[fi, 0]]
    N = np.cross(e1, e2)
    N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)
    out = []
    xyz = folder / f"cloud{n}.xyz"
    np.savetxt(xyz, np.hstack([P, N]), fmt="%.6f")
    out.append(xyz)
    ply = folder / f"cloud{n}.ply"
    head = f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\nproperty float x\nproperty float y\n" \
           "property float z\nend_header\n"
    ply.write_bytes(head.encode() + P.astype("<f4").tobytes())
    out.append(ply)
    pcd = folder / f"cloud{n}.pcd"
    head = f"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\n" \
           f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
    pcd.write_bytes(head.encode() + P.astype("<f4").tobytes())
    out.append(pcd)
    try:
        import laspy
    except ImportError:
        return out
    h = laspy.LasHeader(point_format=3, version="1.2")
    h.scales = [1e-5] * 3
    h.offsets = list(P.min(axis=0))
    las = laspy.LasData(h)
    las.x, las.y, las.z = P[:, 0], P[:, 1], P[:, 2]
    path = folder / f"cloud{n}.las"
    las.write(path)
    out.append(path)
    return out


def one_core(cmd: list[str]) -> list[str]:
    return (["taskset", "-c", "0"] + cmd) if shutil.which("taskset") else cmd


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--index", default=None, help="a saved default index (default: the sample's, built here)")
    ap.add_argument("--points", type=int, nargs="+", default=[1_000_000, 100_000, 10_000])
    ap.add_argument("--model", default="1", help="the sample model the clouds are sampled from")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    env = {**os.environ, **ONE_THREAD}
    exe = Path(sys.executable).with_name("template-descriptor")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        index = args.index
        if index is None:
            index = str(tmp / "index")
            t = time.time()
            subprocess.run([str(exe), "index", "build", str(SAMPLE), "--out", index, "--workers", str(args.workers),
                            "--quiet", "--no-cache", "--partial"], check=True, env=os.environ)
            print(f"index of the sample built in {time.time() - t:.0f} s", file=sys.stderr)
        rows = []
        for n in args.points:
            for f in write_clouds(tmp, args.model, n):
                r = subprocess.run(one_core([sys.executable, "-c", CHILD, index, str(f), str(SAMPLE / "1.off")]),
                                   capture_output=True, text=True, env=env, check=True)
                res = json.loads(r.stdout.strip().splitlines()[-1])
                t, ru = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
                subprocess.run(one_core([str(exe), "query", "-i", index, str(f), "--top", "10", "--json"]),
                               capture_output=True, text=True, env=env, check=True)
                res["cli"] = time.perf_counter() - t
                ru2 = resource.getrusage(resource.RUSAGE_CHILDREN)
                res["cli_cpu"] = ru2.ru_utime + ru2.ru_stime - ru.ru_utime - ru.ru_stime
                t, ru = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
                r = subprocess.run(one_core([str(exe), "query", "-i", index, str(f), "--top", "10", "--json",
                                             "--partial"]), capture_output=True, text=True, env=env)
                res["partial"] = time.perf_counter() - t if r.returncode == 0 else None
                ru2 = resource.getrusage(resource.RUSAGE_CHILDREN)
                res["partial_cpu"] = ru2.ru_utime + ru2.ru_stime - ru.ru_utime - ru.ru_stime
                res.update(file=f.suffix, bytes=f.stat().st_size, n=n)
                rows.append(res)
                print(f"{n} points {f.suffix}: read {res['read']:.2f} s, describe {res['describe']:.2f} s, "
                      f"query {res['query']:.3f} s, CLI {res['cli']:.2f} s ({res['cli_cpu']:.2f} s CPU)",
                      file=sys.stderr)
    lines = ["# Point-cloud queries: time per stage, one core", "",
             f"Written by `python benchmarks/bench_points.py {' '.join(sys.argv[1:] if argv is None else argv)}` "
             f"on {platform.processor() or platform.machine()} (Python {platform.python_version()}, "
             f"{os.cpu_count()} CPUs, one thread and one core per query).  Seconds; *in process* excludes the index "
             "loading and a warm-up query; CPU time is what other work on the machine does not inflate; *CLI* is "
             "`template-descriptor query -i IDX CLOUD --top 10 --json` "
             "from a fresh interpreter, start-up and index loading included.", "",
             "| points | file | MB | read (wall / CPU) | describe: read + families (wall / CPU) | query | in process, "
             "describe + query | CLI end to end (wall / CPU) | CLI `--partial` (wall / CPU) | peak RSS MB | top hit |",
             "|---:|---|---:|---|---|---:|---:|---|---|---:|---|"]
    for r in rows:
        lines.append(f"| {r['n']} | {r['file']} | {r['bytes'] / 1e6:.1f} | {r['read']:.2f} / {r['read_cpu']:.2f} | "
                     f"{r['describe']:.2f} / {r['describe_cpu']:.2f} | {r['query']:.3f} | "
                     f"{r['describe'] + r['query']:.2f} | {r['cli']:.2f} / {r['cli_cpu']:.2f} | "
                     + (f"{r['partial']:.2f} / {r['partial_cpu']:.2f}" if r["partial"] is not None else "failed")
                     + f" | {r['peak_rss_mb']:.0f} | {r['hits'][0]} |")
    md = "\n".join(lines) + "\n"
    print(md)
    if args.out:
        Path(args.out).write_text(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
