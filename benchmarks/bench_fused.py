"""The index's query path at scale: fused search and re-ranking on synthetic multi-family collections.

Collections of n models are drawn like real hybrid descriptors: each synthetic model is one of the 400
Watertight models (at random) with Gaussian noise added family by family, ``--shape-sigma`` times the
family's per-coefficient standard deviation (0.34: the spread of a class, as results/search.md uses for
one family); D2 histograms are clipped at 0.  Queries are collection models moved by ``--query-sigma``
(0.04: what a rotated, rescaled, decimated copy of a model moves its descriptor).

For each size it reports

* build: the fusion state, each family's search structure (FAISS from 5·10⁴ models) and the fused
  k-NN graph, wall time and peak resident memory;
* fused recall@10 against exact fused search (every model scored), without re-ranking;
* re-ranked recall@10: the local diffusion of ``query`` against the full diffusion (the whole graph);
  where ``--exact-graph-max`` allows, the full diffusion runs on the exact fused graph;
* single-query latency, median and p99, given a descriptor, without and with re-ranking;

and once, end to end, a 20,000-face mesh against the default index of the 400 models (describing included,
templates loaded once), split into description, search and re-ranking.

Run (writes results/fused_search.md and .json)::

    python benchmarks/bench_fused.py --sizes 2e4,1e5,1e6 --out results/fused_search.md

``--descriptors`` is a ``template-descriptor describe`` file of the 400 models with the three families
(``describe ../shared/data/watertight -t sphere,plier,fourleg,teddy,fish,hand --family template,shape-dna,d2``);
without it they are described here (cached in .cache/benchmark-fused).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from template_descriptor.params import HYBRID_FAMILIES, HYBRID_TEMPLATES  # noqa: E402


def rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def real_blocks(path: str | None, data: Path) -> tuple[dict[str, np.ndarray], list[str], list[str]]:
    """The 400 models' hybrid descriptors by family, their names and paths."""
    from template_descriptor.datasets import Dataset
    from template_descriptor.descriptor_file import family_key, load_descriptors
    from template_descriptor.estimator import TemplateDescriptor

    if path:
        z = load_descriptors(path)
        root = Path(z["root"])
        return ({f: np.asarray(z[family_key(f)], np.float64) for f in HYBRID_FAMILIES}, list(z["names"]),
                [str(root / p) for p in z["paths"]])
    ds = Dataset.from_folder(data)
    est = TemplateDescriptor(templates=HYBRID_TEMPLATES, families=HYBRID_FAMILIES, verbose=True)
    res = est.describe_batch(ds.paths, cache_dir=REPO / ".cache" / "benchmark-fused", on_error="raise")
    return {f: res.family(f) for f in HYBRID_FAMILIES}, list(res.names), [str(p) for p in ds.paths]


def synthetic(real: dict[str, np.ndarray], n: int, n_queries: int, *, shape_sigma: float, query_sigma: float,
              seed: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    m = len(next(iter(real.values())))
    src = rng.integers(0, m, n)
    qrows = rng.integers(0, n, n_queries)
    X, Q = {}, {}
    for f, R in real.items():
        s = R.std(axis=0)
        s = np.where(s > 0, s, s[s > 0].min())
        X[f] = R[src] + shape_sigma * s * rng.standard_normal((n, R.shape[1]))
        Q[f] = X[f][qrows] + query_sigma * s * rng.standard_normal((n_queries, R.shape[1]))
        if f == "d2":
            X[f], Q[f] = np.maximum(X[f], 0.0), np.maximum(Q[f], 0.0)
    return X, Q


def recall(found: np.ndarray, truth: np.ndarray, k: int = 10) -> float:
    return float(np.mean([len(set(a[:k].tolist()) & set(b[:k].tolist())) / k for a, b in zip(found, truth)]))


def full_diffusion_top(reranker, seeds: np.ndarray, dists: np.ndarray, k: int) -> np.ndarray:
    """The top k of the diffusion solved on the whole graph (nodes: every model)."""
    sub, f = reranker.query_local(seeds, dists, nodes=reranker.n_)
    pos = f > 0
    return sub[pos][np.lexsort((sub[pos], -f[pos]))][:k]


def local_top(retriever, Q1: dict, k: int) -> np.ndarray:
    return retriever.query(Q1, k, rerank=True)[0].indices[:k]


def time_queries(fn, Q: dict, n: int) -> tuple[float, float]:
    t = []
    for i in range(n):
        q = {f: X[i:i + 1] for f, X in Q.items()}
        t0 = time.perf_counter()
        fn(q)
        t.append(time.perf_counter() - t0)
    t = np.array(t) * 1e3
    return float(np.median(t)), float(np.percentile(t, 99))


def one_size(real: dict, n: int, args) -> dict:
    from template_descriptor.search import QueryConfig, Retriever

    X, Q = synthetic(real, n, args.queries, shape_sigma=args.shape_sigma, query_sigma=args.query_sigma,
                     seed=args.seed)
    row: dict = {"n": n, "descriptor_mib": round(sum(a.nbytes for a in X.values()) / 2 ** 20, 1)}
    base = rss_mib()
    t0 = time.perf_counter()
    r = Retriever(X, QueryConfig(), search="auto")
    row["structures_s"] = round(time.perf_counter() - t0, 1)
    t1 = time.perf_counter()
    r.ensure_graph()
    row["graph_s"] = round(time.perf_counter() - t1, 1)
    row["build_s"] = round(time.perf_counter() - t0, 1)
    row["peak_rss_mib"] = round(rss_mib(), 0)
    row["build_rss_mib"] = round(rss_mib() - base, 0)
    row["search"] = {f: type(s).__name__ for f, s in r.fused.searchers.items()}
    print(f"n={n}: built in {row['build_s']} s (graph {row['graph_s']} s), peak RSS {row['peak_rss_mib']} MiB",
          file=sys.stderr, flush=True)

    ev = {f: A[: args.eval] for f, A in Q.items()}
    _, fused, _ = r.fused.search(ev, 10)
    _, exact = r.fused.exact_search(ev, 10)
    row["recall10"] = round(recall(fused, exact), 4)

    R = r.reranker()
    d, i, _ = r.fused.search(ev, R.k)
    full_graph = "approximate"
    if n <= args.exact_graph_max:  # the full diffusion on the exact fused graph
        from template_descriptor.retrieval import Reranker

        ei, ed = [], []
        for s in range(0, n, 64):
            rows = np.arange(s, min(s + 64, n))
            qq = {f: X[f][rows] for f in X}
            dd, ii = r.fused.exact_search(qq, R.k + 1, batch=64)
            keep = ii != rows[:, None]
            first = keep & (np.cumsum(keep, axis=1) <= R.k)
            ei.append(ii[first].reshape(len(rows), R.k))
            ed.append(dd[first].reshape(len(rows), R.k))
        gi, gd = np.vstack(ei), np.vstack(ed)
        row["graph_recall"] = round(recall(r.graph[0], gi, R.k), 4)
        R_full = Reranker(R.k, R.alpha).fit_neighbors(gi, gd)
        full_graph = "exact"
    else:
        R_full = R
        rows = np.random.default_rng(1).choice(n, 200, replace=False)
        dd, ii = r.fused.exact_search({f: X[f][rows] for f in X}, R.k + 1)
        keep = ii != rows[:, None]
        first = keep & (np.cumsum(keep, axis=1) <= R.k)
        row["graph_recall"] = round(recall(r.graph[0][rows], ii[first].reshape(len(rows), R.k), R.k), 4)
    loc, ful = [], []
    for j in range(len(i)):
        q1 = {f: A[j:j + 1] for f, A in ev.items()}
        loc.append(local_top(r, q1, 10))
        ful.append(full_diffusion_top(R_full, i[j], d[j], 10))
    row["rerank_recall10"] = round(recall(np.array(loc), np.array(ful)), 4)
    row["rerank_reference"] = f"full diffusion on the {full_graph} graph"

    r.query({f: A[:1] for f, A in Q.items()}, 10)  # warm
    row["query_ms"] = [round(x, 2) for x in time_queries(lambda q: r.query(q, 10, rerank=False), Q, args.single)]
    row["query_rerank_ms"] = [round(x, 2) for x in time_queries(lambda q: r.query(q, 10, rerank=True), Q,
                                                                  args.single)]
    print(f"n={n}: recall@10 {row['recall10']}, re-ranked {row['rerank_recall10']}, query {row['query_ms']} ms, "
          f"re-ranked {row['query_rerank_ms']} ms", file=sys.stderr, flush=True)
    return row


def end_to_end(real: dict, names: list[str], paths: list[str], args) -> dict:
    """A 20,000-face mesh against the default index of the 400 models, warm."""
    from template_descriptor.estimator import TemplateDescriptor
    from template_descriptor.index import ShapeIndex
    from template_descriptor.io import load_mesh
    from template_descriptor.mesh import Mesh
    from template_descriptor.template_make import decimate

    est = TemplateDescriptor(templates=HYBRID_TEMPLATES, families=HYBRID_FAMILIES, verbose=False)
    idx = ShapeIndex(np.hstack([real[f] for f in HYBRID_FAMILIES]), names, paths, est)
    big = max(paths, key=lambda p: load_mesh(p).n_faces)
    M = load_mesh(big)
    V, F = decimate(M.vertices, M.faces, args.faces) if M.n_faces > args.faces else (M.vertices, M.faces)
    mesh = Mesh(V, F, "query")
    idx.query(mesh, 10)  # warm: templates, kernels, graph
    t = {"describe": [], "search": [], "rerank": [], "total": []}
    for _ in range(args.e2e_repeats):
        t0 = time.perf_counter()
        fv = idx.describe(mesh)
        t1 = time.perf_counter()
        idx.query(fv, 10, rerank=False)
        t2 = time.perf_counter()
        idx.query(fv, 10, rerank=True)
        t3 = time.perf_counter()
        t["describe"].append(t1 - t0)
        t["search"].append(t2 - t1)
        t["rerank"].append(max(t3 - t2 - (t2 - t1), 0.0))
        t["total"].append(t1 - t0 + t3 - t2)
    med = {k: round(float(np.median(v)) * 1e3, 1) for k, v in t.items()}
    return {"mesh": f"{Path(big).name} decimated to {mesh.n_faces} faces", "median_ms": med,
            "repeats": args.e2e_repeats}


def report(rows: list[dict], e2e: dict, args) -> str:
    L = ["# Fused search and re-ranking at scale", "",
         f"Written by `python benchmarks/bench_fused.py {' '.join(sys.argv[1:])}` on {platform.processor() or 'CPU'}, "
         f"{os.cpu_count()} cores, Python {platform.python_version()}.  Synthetic collections drawn around the 400 "
         f"Watertight models' hybrid descriptors (shape σ {args.shape_sigma}, query σ {args.query_sigma}; see the "
         "script's docstring).  Recall@10 over "
         f"{args.eval} queries; latency over {args.single} single queries, given a descriptor.", "",
         "| models | search | build (s) | of which graph (s) | peak RSS (MiB) | fused recall@10 | graph recall@5 | "
         "re-ranked recall@10 | against | query median / p99 (ms) | re-ranked median / p99 (ms) |",
         "|---:|---|---:|---:|---:|---:|---:|---:|---|---:|---:|"]
    for r in rows:
        search = ", ".join(sorted(set(r["search"].values())))
        L.append(f"| {r['n']:,} | {search} | {r['build_s']} | {r['graph_s']} | {r['peak_rss_mib']:.0f} | "
                 f"{r['recall10']:.3f} | {r['graph_recall']:.3f} | {r['rerank_recall10']:.3f} | "
                 f"{r['rerank_reference']} | {r['query_ms'][0]} / {r['query_ms'][1]} | "
                 f"{r['query_rerank_ms'][0]} / {r['query_rerank_ms'][1]} |")
    m = e2e["median_ms"]
    L += ["", "## End to end", "",
          f"A mesh of {e2e['mesh']} queried against the default index of the 400 models (six templates, "
          f"template + Shape-DNA + D2, fused, re-ranked), warm (templates loaded, kernels compiled), median of "
          f"{e2e['repeats']}: **{m['total']:.0f} ms** = description {m['describe']:.0f} ms + search "
          f"{m['search']:.1f} ms + re-ranking {m['rerank']:.1f} ms.", ""]
    return "\n".join(L)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--descriptors", help="describe .npz of the 400 models with the three families")
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "watertight")
    ap.add_argument("--sizes", default="2e4,1e5,1e6")
    ap.add_argument("--queries", type=int, default=1000)
    ap.add_argument("--eval", type=int, default=200, help="queries for the recalls (default 200)")
    ap.add_argument("--single", type=int, default=200, help="queries timed one by one (default 200)")
    ap.add_argument("--shape-sigma", type=float, default=0.34)
    ap.add_argument("--query-sigma", type=float, default=0.04)
    ap.add_argument("--exact-graph-max", type=float, default=2e4,
                    help="largest size at which the exact fused graph is computed for the reference")
    ap.add_argument("--faces", type=int, default=20_000, help="faces of the end-to-end query mesh")
    ap.add_argument("--e2e-repeats", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    real, names, paths = real_blocks(args.descriptors, args.data)
    e2e = end_to_end(real, names, paths, args)
    print(f"end to end: {e2e}", file=sys.stderr, flush=True)
    rows = [one_size(real, int(float(s)), args) for s in args.sizes.split(",")]
    text = report(rows, e2e, args)
    print(text)
    if args.out:
        args.out.write_text(text)
        args.out.with_suffix(".json").write_text(json.dumps({"sizes": rows, "end_to_end": e2e}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
