"""What the views family's distance costs in a search: the plain L1 against the L1 minimised over the six orderings
of the principal axes (``"cityblock-axes"``, :func:`template_descriptor.views.symmetry_columns`).

Run from the repository root::

    python benchmarks/bench_views_search.py --sizes 1e4,1e5 --out results/views_search.md

Collections of n views blocks drawn around the bundled sample's (38 models): a random sample block, each value
times exp(0.3 · N(0, 1)), its columns put in a random one of the six axis orderings (as PCA orders two near-equal
axes either way); queries: collection rows times exp(0.05 · N(0, 1)), in another random ordering.  Timed on one
thread, after a warm-up: the exact search (``search.ExactSearch``) and FAISS IVF (``search.FaissSearch``,
``nlist`` = √n, ``nprobe`` 16) with either metric, single queries (median of ``--single``) and a batch
(``--queries``); pairs per second of the exact batch; recall@10 of each method against the exact search with the
same metric, and how often the query's own row is its first hit (``own first``).
"""

from __future__ import annotations

import os

for _v in ("NUMBA_NUM_THREADS", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from datetime import datetime  # noqa: E402

import numpy as np  # noqa: E402

METRICS = ("cityblock", "cityblock-axes")


def collection(n: int, m: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(X (n, d), Q (m, d), the row each query was drawn from (m,))."""
    from template_descriptor import TemplateDescriptor
    from template_descriptor import views as vw
    from template_descriptor.datasets import Dataset

    base = TemplateDescriptor(families=("views",), verbose=False).transform(Dataset.sample().paths)
    C = vw.symmetry_columns()
    rng = np.random.default_rng(seed)
    X = base[rng.integers(0, len(base), n)] * np.exp(0.3 * rng.normal(size=(n, base.shape[1])))
    X = X[np.arange(n)[:, None], C[rng.integers(0, len(C), n)]]
    src = rng.integers(0, n, m)
    Q = X[src] * np.exp(0.05 * rng.normal(size=(m, base.shape[1])))
    Q = Q[np.arange(m)[:, None], C[rng.integers(0, len(C), m)]]
    return np.ascontiguousarray(X), np.ascontiguousarray(Q), src


def timed(search, Q: np.ndarray, single: int) -> tuple[float, float, np.ndarray]:
    """(single-query median ms, batch ms per query, the batch's indices)."""
    search.search(Q[:2], 10)  # warm-up
    t = []
    for q in Q[:single]:
        t0 = time.perf_counter()
        search.search(q[None], 10)
        t.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    _, idx = search.search(Q, 10)
    return 1e3 * float(np.median(t)), 1e3 * (time.perf_counter() - t0) / len(Q), idx


def recall(idx: np.ndarray, ref: np.ndarray) -> float:
    return float(np.mean([len(set(a) & set(b)) / len(b) for a, b in zip(idx, ref)]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1e4,1e5")
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--single", type=int, default=50)
    ap.add_argument("--out", default=None, help="write the table here (Markdown)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    from template_descriptor.search import ExactSearch, FaissSearch, faiss_available

    rows = []
    t_all = time.perf_counter()
    for n in (int(float(s)) for s in args.sizes.split(",")):
        X, Q, src = collection(n, args.queries)
        exact = {}
        for metric in METRICS:
            t0 = time.perf_counter()
            s = ExactSearch(X, metric)
            build = time.perf_counter() - t0
            one, batch, idx = timed(s, Q, args.single)
            exact[metric] = idx
            rows.append({"n": n, "search": "exact", "metric": metric, "build_s": build, "single_ms": one,
                         "batch_ms": batch, "pairs_per_s": n / (batch / 1e3), "recall10": 1.0,
                         "own_first": float(np.mean(idx[:, 0] == src))})
        if faiss_available():
            for metric in METRICS:
                t0 = time.perf_counter()
                s = FaissSearch(X, "ivf", metric=metric, nprobe=16)
                build = time.perf_counter() - t0
                one, batch, idx = timed(s, Q, args.single)
                rows.append({"n": n, "search": "faiss ivf", "metric": metric, "build_s": build, "single_ms": one,
                             "batch_ms": batch, "pairs_per_s": None, "recall10": recall(idx, exact[metric]),
                             "own_first": float(np.mean(idx[:, 0] == src))})
        print(f"n = {n}: done", flush=True)
    head = (f"Written by `python benchmarks/bench_views_search.py --sizes {args.sizes} --queries {args.queries} "
            f"--single {args.single}` on {datetime.now():%Y-%m-%d %H:%M} ({platform.machine()}, "
            f"{os.cpu_count()} CPUs, Python {platform.python_version()}, one thread; "
            f"{time.perf_counter() - t_all:.0f} s in all).  The collections and queries: the script's docstring.  "
            "Recall@10 against the exact search with the same metric.")
    lines = ["# The views family's distance in a search: plain L1 against L1 over the axis orderings", "", head, "",
             "| models | search | metric | build (s) | single query median (ms) | batch (ms/query) | pairs/s (exact) "
             "| recall@10 | own first |", "|---:|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        pps = f"{r['pairs_per_s']:,.0f}" if r["pairs_per_s"] else "-"
        lines.append(f"| {r['n']:,} | {r['search']} | {r['metric']} | {r['build_s']:.2f} | {r['single_ms']:.2f} | "
                     f"{r['batch_ms']:.2f} | {pps} | {r['recall10']:.3f} | {100 * r['own_first']:.1f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"rows": rows, "header": head}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
