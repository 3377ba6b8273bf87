#!/usr/bin/env python
"""Can a collection tell, without labels, which descriptor family is right on it?  results/fusion_label_free.md.

For each collection (``NAME=FOLDER``: meshes and their ``.cla``), described with the index defaults and the four
families, each family's label-free statistics on its 10-NN lists are printed beside the one that needs the labels
(precision of the 5 nearest, P@5):

* **coherence**: ``retrieval.coherence`` (k = 5), the fusion's prior;
* **reciprocal**: the fraction of k-NN pairs (k = 10) that are mutual;
* **hubness**: the skewness of how often each model is among the others' 5 nearest (high: a few hubs);
* **agreement**: the mean overlap of the family's 10 nearest with each other family's;
* **spectral**: the spectral meta-learner of Parisi et al. (PNAS 2014): the families read as noisy votes on
  "j is among q's 10 nearest", whose covariance is rank one off the diagonal if they err independently; its
  leading vector estimates each family's balanced accuracy (normalised to sum 1).

A statistic that told the right family would rank the families as P@5 does on every collection::

    python scripts/fusion_label_free.py watertight=../shared/data/watertight shapedb-dev=../shared/data/shapedb-dev \\
        shared-pose=/tmp/shared-pose --cache /tmp/cache --out results/fusion_label_free.md
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fusion_collections import FAMILIES, load, split_remeshed  # noqa: E402  (the same collections, described alike)

from template_descriptor.retrieval import METRICS, coherence, distance_matrix  # noqa: E402

STATS = ("coherence", "reciprocal", "hubness", "agreement", "spectral", "P@5")


def knn(D: np.ndarray, k: int) -> np.ndarray:
    A = D.copy()
    np.fill_diagonal(A, np.inf)
    return np.argsort(A, axis=1, kind="stable")[:, :k]


def spectral(N: dict) -> dict:
    """Parisi et al.'s estimate of each family's balanced accuracy from its k-NN votes (normalised)."""
    names = list(N)
    n = len(next(iter(N.values())))
    votes = []
    for f in names:
        V = np.zeros((n, n))
        V[np.repeat(np.arange(n), N[f].shape[1]), N[f].ravel()] = 1
        votes.append(np.maximum(V, V.T)[np.triu_indices(n, 1)])
    C = np.cov(np.array(votes))
    v = np.zeros(len(names))
    for i in range(len(names)):
        others = [j for j in range(len(names)) if j != i]
        est = [C[i, j] * C[i, k] / C[j, k] for j, k in itertools.combinations(others, 2) if C[j, k] > 0]
        v[i] = np.sqrt(max(float(np.median(est)), 0.0)) if est else 0.0
    v = v / v.sum() if v.sum() > 0 else v
    return dict(zip(names, v.tolist()))


def study(folder: str, cache: str | None, workers: int) -> dict:
    from scipy.stats import skew

    loaded, labels = load(folder, cache, workers)
    blocks, _ = split_remeshed(loaded)
    lab = np.array(labels)
    have = np.all([np.isfinite(X).all(axis=1) for X in blocks.values()], axis=0)  # models every family describes
    lab = lab[have]
    D = {f: distance_matrix(X[have], metric=METRICS[f]) for f, X in blocks.items()}
    N = {f: knn(A, 10) for f, A in D.items()}
    n = len(lab)
    out = {}
    for f in FAMILIES:
        Nf = N[f]
        mutual = np.mean([q in Nf[j] for q in range(n) for j in Nf[q]])
        occ = np.bincount(Nf[:, :5].ravel(), minlength=n)
        agree = np.mean([np.mean([len(set(Nf[q]) & set(N[g][q])) / 10 for q in range(n)]) for g in FAMILIES if g != f])
        out[f] = {"coherence": coherence(D[f], 5), "reciprocal": float(mutual), "hubness": float(skew(occ)),
                  "agreement": float(agree), "P@5": float((lab[Nf[:, :5]] == lab[:, None]).mean())}
    for f, v in spectral(N).items():
        out[f]["spectral"] = v
    return {"models": n, "stats": out}


def markdown(results: dict, command: str) -> str:
    L = ["# Which family is right, without labels?", "", f"Produced by `{command}`.", "",
         "Per collection, each family's label-free statistics and, last, its P@5 (the labels' answer). In each "
         "column the family a statistic ranks first is in bold; hubness is read the other way (fewer hubs "
         "first). A statistic that told the right family would put in bold the same family as P@5 on every "
         "collection.", ""]
    L += ["| collection | family | " + " | ".join(STATS) + " |", "|---|---|" + "---:|" * len(STATS)]
    agree_rows = []
    for name, r in results.items():
        s = r["stats"]
        best = {st: (min if st == "hubness" else max)(FAMILIES, key=lambda f, st=st: s[f][st]) for st in STATS}
        agree_rows.append((name, [st for st in STATS[:-1] if best[st] == best["P@5"]]))
        for f in FAMILIES:
            cells = [(f"**{s[f][st]:.3f}**" if best[st] == f else f"{s[f][st]:.3f}") for st in STATS]
            L.append(f"| {name} ({r['models']}) | {f} | " + " | ".join(cells) + " |")
    L += ["", "Statistics that picked the labels' best family: "
          + "; ".join(f"{n}: {', '.join(a) if a else 'none'}" for n, a in agree_rows) + ".", ""]
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collections", nargs="+", help="NAME=FOLDER (meshes with a .cla)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache", default=None)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    results = {}
    for spec in args.collections:
        name, _, folder = spec.partition("=")
        if not folder:
            ap.error(f"{spec!r}: give NAME=FOLDER")
        results[name] = study(folder, args.cache, args.workers)
    md = markdown(results, "python scripts/fusion_label_free.py " + " ".join(sys.argv[1:] if argv is None else argv))
    if args.out:
        Path(args.out).write_text(md)
    else:
        print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
