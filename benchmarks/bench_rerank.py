"""Re-ranking at scale: graph build and one new query on 100,000 descriptors of dimension 140.

Run from the repository root::

    python benchmarks/bench_rerank.py --out results/rerank.md [--template T.npz --peers P.npz]

The collection is synthetic and clustered: perturbed copies of real descriptors when the .npz files of
scripts/fusion_study.py are given (each Watertight model's 6-template descriptor, 120 values, and its
Shape-DNA λ·A/i, 20 values, each family divided by its median pairwise distance: 140 values), else of
400 Gaussian centres of the same dimension.  Each centre gets n / 400 copies with Gaussian noise of
``--noise`` times the median centre-to-nearest-centre distance / √d per coordinate.

Timed, each once after a small warm-up (the machine may be shared; the load average is reported):

* the exact k-NN of every vector (blocked float32 matrix products, ``retrieval.knn_euclidean``),
* the graph (``Reranker.fit_neighbors``: affinities, symmetrization, normalization),
* one new query: distances to all n vectors, then its re-ranked top 100 (``Reranker.query``,
  conjugate gradients on I − αS), as the median of several queries.

Targets (issue 10): build ≤ 5 min, query ≤ 1 s on 2 cores.  Also reported: how many of the query's
re-ranked top 100 come from its own cluster, before and after re-ranking.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import time
from pathlib import Path

import numpy as np

from template_descriptor.retrieval import RERANK_ALPHA, RERANK_K, Reranker, distance_matrix, knn_euclidean


def centres_from_files(template_npz: str, peers_npz: str) -> np.ndarray:
    from template_descriptor.peers import reweight_spectrum

    t = np.load(template_npz, allow_pickle=False)
    p = np.load(peers_npz, allow_pickle=False)
    pos = {str(n): i for i, n in enumerate(p["names"])}
    order = np.array([pos[str(n)] for n in t["names"]])
    blocks = [t["descriptors"], reweight_spectrum(p["shape_dna_raw"][order], "index")]
    out = []
    for B in blocks:
        D = distance_matrix(B)
        out.append(B / np.median(D[~np.eye(len(B), dtype=bool)]))
    return np.hstack(out)


def collection(n: int, centres: np.ndarray, noise: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    D = distance_matrix(centres)
    np.fill_diagonal(D, np.inf)
    sigma = noise * np.median(D.min(axis=1)) / np.sqrt(centres.shape[1])
    labels = np.arange(n) % len(centres)
    X = centres[labels] + sigma * rng.standard_normal((n, centres.shape[1]))
    return X, labels


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--dim", type=int, default=140, help="dimension of the Gaussian centres (no files given)")
    ap.add_argument("--template", help=".npz of template-descriptor describe (6 templates)")
    ap.add_argument("--peers", help=".npz of scripts/describe_families.py")
    ap.add_argument("--noise", type=float, default=0.5)
    ap.add_argument("--k", type=int, default=RERANK_K)
    ap.add_argument("--alpha", type=float, default=RERANK_ALPHA)
    ap.add_argument("--queries", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    if args.template and args.peers:
        centres = centres_from_files(args.template, args.peers)
        source = "perturbed copies of the Watertight descriptors (6-template combined + Shape-DNA λ·A/i)"
    else:
        centres = rng.standard_normal((400, args.dim))
        source = f"perturbed copies of 400 Gaussian centres in dimension {args.dim}"
    X, labels = collection(args.n, centres, args.noise, args.seed)
    n, d = X.shape
    lines = []

    def say(s=""):
        print(s, flush=True)
        lines.append(s)

    knn_euclidean(X[:2000], args.k)  # warm-up (BLAS threads, page faults)
    t0 = time.perf_counter()
    idx, dist = knn_euclidean(X, args.k)
    t_knn = time.perf_counter() - t0
    t0 = time.perf_counter()
    R = Reranker(args.k, args.alpha).fit_neighbors(idx, dist)
    t_graph = time.perf_counter() - t0
    # new queries: fresh perturbations of random centres (not in the collection)
    D = distance_matrix(centres)
    np.fill_diagonal(D, np.inf)
    sigma = args.noise * np.median(D.min(axis=1)) / np.sqrt(d)
    times, t_dist, own_before, own_after = [], [], [], []
    R.query(np.linalg.norm(X - X[0], axis=1), top=100)  # warm-up
    for _ in range(args.queries):
        c = int(rng.integers(len(centres)))
        x = centres[c] + sigma * rng.standard_normal(d)
        t0 = time.perf_counter()
        dq = np.sqrt(np.maximum(((X - x) ** 2).sum(axis=1), 0.0))
        t1 = time.perf_counter()
        top, _ = R.query(dq, top=100)
        t2 = time.perf_counter()
        t_dist.append(t1 - t0)
        times.append(t2 - t0)
        own_after.append(int((labels[top] == c).sum()))
        own_before.append(int((labels[np.argsort(dq)[:100]] == c).sum()))
    per = n // len(centres)
    say("# Re-ranking at scale")
    say()
    say(f"Produced by `python benchmarks/bench_rerank.py --n {args.n}"
        + (" --template T.npz --peers P.npz" if args.template else "") + f" --out {args.out}` on "
        f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC; {os.cpu_count()} CPUs, load average "
        f"{os.getloadavg()[0]:.1f} at the end (the machine may be shared); Python {platform.python_version()}.")
    say()
    say(f"Collection: {n:,} vectors of dimension {d}, {source}; {per} copies per centre (noise {args.noise}). "
        f"Graph: k = {args.k}, α = {args.alpha}; {R.A_.nnz:,} non-zeros in I − αS.")
    say()
    say("| step | time |")
    say("|---|---:|")
    say(f"| exact k-NN of every vector (blocked float32 products) | {t_knn:.1f} s |")
    say(f"| graph from the k-NN (affinities, symmetrization, normalization) | {t_graph:.2f} s |")
    say(f"| **build total** (target ≤ 300 s) | **{t_knn + t_graph:.1f} s** |")
    say(f"| one new query: distances to all {n:,} | {1000 * np.median(t_dist):.0f} ms |")
    say(f"| **one new query: distances + re-ranked top 100** (median of {args.queries}; target ≤ 1 s) "
        f"| **{1000 * np.median(times):.0f} ms** |")
    say()
    say(f"Query's own cluster ({per} members) among its top 100: {np.mean(own_before):.1f} by distance, "
        f"{np.mean(own_after):.1f} after re-ranking (mean of {args.queries} queries).")
    say()
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
