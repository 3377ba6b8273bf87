"""Exact (NumPy/BLAS) against FAISS (IVF, HNSW) nearest-neighbour search on descriptor-like vectors.

Synthetic collections of 10^4 … 10^6 vectors of the real dimension are drawn
around real descriptors R (e.g. the 400 benchmark models with six templates):

* *shapes*: ``n / variants`` centres, each a real descriptor (chosen at random)
  plus Gaussian noise of ``--shape-sigma`` · s, s the per-coefficient standard
  deviation of R.  The default 0.34 is the spread of a class in real data (the
  median distance between two models of a class of the bundled sample,
  /(√2 ‖s‖)): new models of the real classes, so the collection has clusters;
* *variants* (``--variants`` > 1): each shape ``variants`` times, each copy with
  noise ``--variant-sigma`` · s (near-duplicates);
* *queries*: a vector of the collection plus noise ``--variant-sigma`` · s.  The
  default 0.04 is what a rotated, rescaled (×1.7) and decimated (½ the faces)
  copy of a sample model moves its six-template descriptor (0.03–0.05 · ‖s‖).

Recall@10 is the mean fraction of the exact 10 nearest neighbours that a method
returns.  Single-query latency is timed per query (median and 99th
percentile); batched latency is the time of one call over all queries, per
query.  Every method runs on one thread (BLAS and FAISS/OpenMP), as on a shared
machine.

Run (writes results/search.md)::

    nice -n 10 .venv/bin/python benchmarks/bench_search.py --sizes 1e4,3e4,1e5,3e5,1e6 --hnsw-max 1e5 \
        --out results/search.md

``--descriptors`` is a file written by ``template-descriptor describe``; without
it the bundled sample is described with the six bundled templates (about a minute), which is what
/work/plan/data/sample6.npz holds (``template-descriptor describe template_descriptor/sample -t
sphere,plier,fourleg,teddy,fish,hand --out sample6.npz``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

SIX = ["sphere", "plier", "fourleg", "teddy", "fish", "hand"]


def real_descriptors(path: str | None) -> tuple[np.ndarray, str]:
    from template_descriptor.descriptor_file import load_descriptors

    if path:
        z = load_descriptors(path)
        return np.asarray(z["descriptors"], np.float64), f"{path} ({', '.join(map(str, z['templates']))})"
    from template_descriptor.estimator import TemplateDescriptor

    sample = REPO / "template_descriptor" / "sample"
    res = TemplateDescriptor(templates=SIX, verbose=False).describe_batch(sorted(sample.glob("*.off")))
    return res.descriptors, f"the bundled sample ({len(res.names)} models; {', '.join(SIX)})"


def synthetic(real: np.ndarray, n: int, n_queries: int, *, shape_sigma: float, variant_sigma: float,
              variants: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` database vectors and ``n_queries`` queries around the real descriptors (see module docstring)."""
    rng = np.random.default_rng(seed)
    s = real.std(axis=0)
    s = np.where(s > 0, s, s[s > 0].min() if (s > 0).any() else 1.0)
    n_shapes = max(1, n // int(variants))
    centres = real[rng.integers(0, real.shape[0], n_shapes)]
    centres += shape_sigma * s * rng.standard_normal((n_shapes, real.shape[1]))
    which = rng.permutation(np.arange(n) % n_shapes)
    X = centres[which]
    if variants > 1:
        X += variant_sigma * s * rng.standard_normal((n, real.shape[1]))
    Q = X[rng.integers(0, n, n_queries)] + variant_sigma * s * rng.standard_normal((n_queries, real.shape[1]))
    return X, Q


def recall_at(found: np.ndarray, truth: np.ndarray, k: int = 10) -> float:
    return float(np.mean([len(set(f[:k]) & set(t[:k])) / k for f, t in zip(found, truth)]))


def time_single(search, Q: np.ndarray, k: int) -> tuple[float, float]:
    """Median and 99th percentile of one-query calls, in ms."""
    t = []
    for q in Q:
        t0 = time.perf_counter()
        search(q[None, :], k)
        t.append(time.perf_counter() - t0)
    t = np.array(t) * 1e3
    return float(np.median(t)), float(np.percentile(t, 99))


def time_batch(search, Q: np.ndarray, k: int) -> tuple[float, tuple[np.ndarray, np.ndarray]]:
    search(Q, k)  # warm-up: first BLAS / FAISS call, first touch of the buffers
    t0 = time.perf_counter()
    res = search(Q, k)
    return (time.perf_counter() - t0) * 1e3 / Q.shape[0], res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--descriptors",
                    help="descriptor .npz (template-descriptor describe); default: describe the sample")
    ap.add_argument("--sizes", default="1e4,1e5,1e6", help="collection sizes, comma-separated (default 1e4,1e5,1e6)")
    ap.add_argument("--queries", type=int, default=1000, help="queries for recall and batched latency (default 1000)")
    ap.add_argument("--single", type=int, default=200, help="queries timed one by one (default 200)")
    ap.add_argument("--shape-sigma", type=float, default=0.34,
                    help="spread of the models of a class, in s (default 0.34)")
    ap.add_argument("--variant-sigma", type=float, default=0.04,
                    help="perturbation of a query (and of near-duplicates), in s (default 0.04)")
    ap.add_argument("--variants", type=int, default=1, help="near-duplicate copies of each shape (default 1: none)")
    ap.add_argument("--nprobe", default="8,16,32", help="IVF cells visited per query to try (default 8,16,32)")
    ap.add_argument("--ef-search", default="32,64,128", help="HNSW efSearch values to try (default 32,64,128)")
    ap.add_argument("--hnsw-max", type=float, default=1e6, help="largest size at which HNSW is built (default 1e6)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", help="write a Markdown report here (e.g. results/search.md)")
    args = ap.parse_args(argv)

    import faiss
    from threadpoolctl import threadpool_info, threadpool_limits

    from template_descriptor.search import ExactSearch, FaissSearch

    threadpool_limits(1)
    faiss.omp_set_num_threads(1)
    k = 10
    real, source = real_descriptors(args.descriptors)
    d = real.shape[1]
    print(f"real descriptors: {real.shape[0]} × {d} from {source}", flush=True)
    sizes = [int(float(s)) for s in args.sizes.split(",")]
    nprobes = [int(x) for x in args.nprobe.split(",")]
    efs = [int(x) for x in args.ef_search.split(",")]
    rows: list[dict] = []
    structure: list[str] = []

    def emit(r: dict) -> None:
        rows.append(r)
        print(f"n={r['n']:>8}  {r['method']:<28} build {r['build_s']:7.2f} s  recall@10 {r['recall']:.3f}  "
              f"single median {r['med']:8.3f} ms  p99 {r['p99']:8.3f} ms  batched {r['batch']:7.3f} ms/query",
              flush=True)

    for n in sizes:
        X, Q = synthetic(real, n, args.queries, shape_sigma=args.shape_sigma, variant_sigma=args.variant_sigma,
                         variants=args.variants, seed=args.seed + n)
        t0 = time.perf_counter()
        ex = ExactSearch(X)
        b = time.perf_counter() - t0
        batch, (dt, it) = time_batch(ex.search, Q, k)
        med, p99 = time_single(ex.search, Q[: args.single], k)
        emit(dict(n=n, method="exact (NumPy/BLAS)", build_s=b, recall=1.0, med=med, p99=p99, batch=batch))
        # how clustered: nearest-neighbour distance against the distance to a random vector
        rnd = np.linalg.norm(Q[:, None, :] - X[np.random.default_rng(1).integers(0, n, (Q.shape[0], 1))], axis=2)
        structure.append(f"| {n:,} | {np.median(dt[:, 0]):.4g} | {np.median(dt[:, 9]):.4g} | {np.median(rnd):.4g} |")

        t0 = time.perf_counter()
        ivf = FaissSearch(X, "ivf", seed=args.seed)
        b = time.perf_counter() - t0
        for npb in nprobes:
            ivf.set_search_params(nprobe=npb)
            batch, (_, fi) = time_batch(ivf.search, Q, k)
            med, p99 = time_single(ivf.search, Q[: args.single], k)
            emit(dict(n=n, method=f"FAISS IVF-Flat nlist={ivf.nlist} nprobe={npb}", build_s=b,
                      recall=recall_at(fi, it), med=med, p99=p99, batch=batch))
        del ivf
        if n <= args.hnsw_max:
            t0 = time.perf_counter()
            hn = FaissSearch(X, "hnsw", M=32, ef_construction=80)
            b = time.perf_counter() - t0
            for ef in efs:
                hn.set_search_params(ef_search=ef)
                batch, (_, fi) = time_batch(hn.search, Q, k)
                med, p99 = time_single(hn.search, Q[: args.single], k)
                emit(dict(n=n, method=f"FAISS HNSW-Flat M=32 efSearch={ef}", build_s=b,
                          recall=recall_at(fi, it), med=med, p99=p99, batch=batch))
            del hn

    if args.out:
        blas = ", ".join(sorted({f"{i.get('internal_api')} {i.get('version')}" for i in threadpool_info()
                                 if i.get("user_api") == "blas"}))
        command = " ".join("--" + a.replace("_", "-") + "=" + str(v) for a, v in vars(args).items()
                           if v is not None and a != "out")
        lines = [
            "# Nearest-neighbour search: exact (NumPy/BLAS) against FAISS",
            "",
            f"Written by `benchmarks/bench_search.py {command}`.",
            "",
            f"Vectors of dimension d = {d} (20 coefficients for each of {d // 20} templates), drawn around "
            f"{real.shape[0]} real descriptors R from {source}: n/{args.variants} shapes = a random row of R + "
            f"{args.shape_sigma:g}·s·N(0, I) (s: the per-coefficient standard deviation of R; 0.34 is the spread of a "
            f"class in real data)"
            + (f", each {args.variants} times with noise {args.variant_sigma:g}·s" if args.variants > 1 else "")
            + f"; {args.queries} queries = a vector of the collection + {args.variant_sigma:g}·s·N(0, I) "
            "(0.04 is how far "
            f"a rotated, rescaled, decimated copy of a model moves its descriptor), {args.single} of them timed one "
            f"by one.  One thread for everything (BLAS: {blas or 'unknown'}; faiss {faiss.__version__}); "
            f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores shared with other work, so "
            "latencies are noisy upward.  FAISS candidates (max(2k, k+16)) are re-scored exactly in float64, so "
            "every method reports exact distances.",
            "",
            "| n | method | build (s) | recall@10 | single query median (ms) | single p99 (ms) | batched (ms/query) |",
            "|---:|---|---:|---:|---:|---:|---:|",
        ]
        for r in rows:
            lines.append(f"| {r['n']:,} | {r['method']} | {r['build_s']:.2f} | {r['recall']:.3f} | {r['med']:.3f} | "
                         f"{r['p99']:.3f} | {r['batch']:.3f} |")
        lines += ["", "Where FAISS starts to pay (from the rows above; FAISS = its fastest configuration with "
                  "recall@10 ≥ 0.95 at that size):", "",
                  "| n | exact single (ms) | FAISS single (ms) | exact batched (ms/query) | FAISS batched (ms/query) "
                  "| FAISS configuration | its recall@10 |", "|---:|---:|---:|---:|---:|---|---:|"]
        for n in sizes:
            ex = next(r for r in rows if r["n"] == n and r["method"].startswith("exact"))
            good = [r for r in rows if r["n"] == n and not r["method"].startswith("exact") and r["recall"] >= 0.95]
            if good:
                best = min(good, key=lambda r: r["med"])
                lines.append(f"| {n:,} | {ex['med']:.3f} | {best['med']:.3f} | {ex['batch']:.3f} | "
                             f"{min(r['batch'] for r in good):.3f} | {best['method']} | {best['recall']:.3f} |")
        over = [n for n in sizes if next(r for r in rows if r["n"] == n and r["method"].startswith("exact"))["med"] > 5]
        lines += ["", f"Exact single-query search takes more than 5 ms (median) from n = {over[0]:,} on."
                  if over else "Exact single-query search stays under 5 ms (median) at every size measured."]
        lines += [
            "",
            "How clustered the data are (medians over the queries): distance to the nearest and the 10th nearest "
            "vector, and to a random vector of the collection.",
            "",
            "| n | 1st NN | 10th NN | random |",
            "|---:|---:|---:|---:|",
            *structure,
            "",
        ]
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text("\n".join(lines), encoding="utf-8")
        Path(args.out).with_suffix(".json").write_text(json.dumps({"rows": rows, "args": vars(args)}, indent=1))
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
