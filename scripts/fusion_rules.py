#!/usr/bin/env python
"""Fusion rules against collections where a family is confidently wrong: results/fusion_rules.md.

Every rule is unsupervised (no label is used) and gives each query one weight per family; the fused
distance Σ_f w_f(q) d_f(q, j) / s_f is re-ranked by diffusion with the library's defaults.  Collections:

* Watertight, the 400 models (three families);
* Watertight with a fourth family of pure noise (40 Gaussian coordinates per model);
* the 10 random 10-of-20 class subsets of Watertight (seeded);
* the shared-pose collection (scripts/shared_pose_collection.py): every model bent into the same poses,
  so the extrinsic families (template, D2) cluster by pose and only Shape-DNA by identity;
* the ARAP pose collection of results/pose_collection.md (random poses per model).

    python scripts/fusion_rules.py --watertight W.npz --shared-pose P.npz --arap A.npz --out results/fusion_rules.md

W.npz is a ``describe`` file of the 400 models with the three families; P.npz is written by
scripts/shared_pose_collection.py, A.npz by ``scripts/make_pose_collection.py --descriptors A.npz``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FAM = ("template", "shape-dna", "d2")


def _separation(D: np.ndarray, k: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Per query: median / mean of the k nearest (self left out), and the k nearest's indices."""
    A = D.copy()
    np.fill_diagonal(A, np.inf)
    idx = np.argpartition(A, k - 1, axis=1)[:, :k]
    near = np.take_along_axis(A, idx, 1).mean(axis=1)
    np.fill_diagonal(A, np.nan)
    med = np.nanmedian(A, axis=1)
    return med / np.maximum(near, 1e-300), idx


def _overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([len(set(x) & set(y)) / len(x) for x, y in zip(a, b)])


def rule_weights(D: dict, rule: str) -> np.ndarray:
    """(n, F) weights of one rule (see RULES)."""
    names = list(D)
    sep, nn = zip(*(_separation(D[f]) for f in names))
    S = np.maximum(np.stack(sep, axis=1) - 1.0, 0.0)
    if rule == "separation-squared":
        S = S ** 2
    if rule in ("non-redundant", "agreement"):
        F = len(names)
        O = np.zeros((len(S), F))
        for i in range(F):
            for j in range(F):
                if i != j:
                    O[:, i] += _overlap(nn[i], nn[j])
        S = S / (1.0 + O) if rule == "non-redundant" else S * (1.0 + O / max(F - 1, 1))
    if rule == "collection-prior":
        S = np.broadcast_to(S.mean(axis=0), S.shape).copy()
    total = S.sum(axis=1, keepdims=True)
    return np.where(total > 0, S / np.where(total > 0, total, 1), 1.0 / S.shape[1])


RULES = {
    "separation + coherence prior": "the new default: separation times each family's collection-level prior "
                                    "π_f = min(1, (c_f / max c) / 0.8)^16, c_f the family's shared-nearest-neighbour "
                                    "coherence (k = 5; retrieval.coherence_prior)",
    "separation": "the rule before: w_f ∝ max(r_f − 1, 0), r_f = median distance / mean of the 10 nearest",
    "separation-squared": "the same, squared (sharper)",
    "separation-cubed": "the same, cubed",
    "non-redundant": "separation, each family's weight divided by 1 + the overlap of its 10 nearest with each "
                     "other family's (families that agree share one vote)",
    "non-redundant squared": "non-redundant on the squared separation",
    "agreement": "separation, times 1 + the mean overlap with the other families (the consensus earns weight)",
    "collection-prior": "each family's mean separation over the collection, the same for every query",
    "rank": "reciprocal-rank fusion, Σ_f 1 / (60 + rank_f): no distances, no weights",
}
#: The rules the product's query path implements (search.FusedSearch): measured through it, leave-one-out.
PRODUCT = {"separation + coherence prior": (1.0, False, True), "separation": (1.0, False, False),
           "separation-squared": (2.0, False, False), "separation-cubed": (3.0, False, False),
           "non-redundant": (1.0, True, False), "non-redundant squared": (2.0, True, False)}


def fused(desc: dict, rule: str) -> np.ndarray:
    from template_descriptor.retrieval import family_distances, robust_scale

    D = family_distances(desc)
    if rule == "rank":
        n = len(next(iter(D.values())))
        score = np.zeros((n, n))
        for M in D.values():
            R = np.argsort(np.argsort(M, axis=1, kind="stable"), axis=1)
            score += 1.0 / (60.0 + R)
        return 1.0 / score  # a distance: smaller is better
    W = rule_weights(D, rule)
    out = np.zeros_like(next(iter(D.values())))
    for i, M in enumerate(D.values()):
        out += W[:, i:i + 1] * M / robust_scale(M)
    return out


def evaluate(desc: dict, labels, rule: str) -> dict:
    """NN and FT of the rule + re-ranking: through the query path where the product implements the rule
    (leave-one-out, as ``benchmark`` and ``query``), else dense matrices with ``retrieval.rerank``."""
    from template_descriptor.retrieval import rerank, retrieval_stats

    if rule in PRODUCT:
        from dataclasses import replace

        from template_descriptor.benchmark import _loo
        from template_descriptor.search import QueryConfig

        power, shared, prior = PRODUCT[rule]
        cfg = replace(QueryConfig(), fusion_power=power, fusion_shared_votes=shared, fusion_prior=prior)
        R, _ = _loo(desc, list(desc), True, cfg)
        s = retrieval_stats(R, labels)
    else:
        s = retrieval_stats(rerank(fused(desc, rule)), labels)
    return {k: float(s[k]) for k in ("NN", "FT")}


def singles(desc: dict, labels) -> dict:
    from template_descriptor.retrieval import METRICS, distance_matrix, retrieval_stats

    out = {}
    for f, X in desc.items():
        s = retrieval_stats(distance_matrix(X, metric=METRICS.get(f, "euclidean")), labels)
        out[f] = {k: float(s[k]) for k in ("NN", "FT")}
    return out


def _load(path: Path, cla: Path | None = None) -> tuple[dict, list]:
    z = np.load(path, allow_pickle=False)
    keys = {f: (f"family_{f.replace('-', '_')}" if f"family_{f.replace('-', '_')}" in z.files
                else f.replace("-", "_") if f.replace("-", "_") in z.files else f) for f in FAM}
    desc = {f: np.asarray(z[k], np.float64) for f, k in keys.items()}
    if "labels" in z.files:
        labels = [str(s) for s in z["labels"]]
    else:
        from template_descriptor.datasets import read_cla

        lab = read_cla(cla)
        labels = [lab[str(n)] for n in z["names"]]
    return desc, labels


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--watertight", type=Path, required=True)
    ap.add_argument("--cla", type=Path, default=ROOT.parent / "shared" / "data" / "watertight" / "watertight.cla")
    ap.add_argument("--shared-pose", type=Path, required=True)
    ap.add_argument("--arap", type=Path)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "fusion_rules.md")
    args = ap.parse_args(argv)

    colls: dict[str, tuple[dict, list]] = {}
    wt, wl = _load(args.watertight, args.cla)
    colls["Watertight"] = (wt, wl)
    rng = np.random.default_rng(0)
    colls["Watertight + noise family"] = ({**wt, "noise": rng.standard_normal((len(wl), 40))}, wl)
    colls["shared poses"] = _load(args.shared_pose)
    if args.arap:
        colls["ARAP poses"] = _load(args.arap)
    classes = sorted(set(wl))
    subsets = []
    for s in range(10):
        pick = set(np.random.default_rng(100 + s).choice(classes, 10, replace=False).tolist())
        idx = np.array([i for i, c in enumerate(wl) if c in pick])
        subsets.append(({f: X[idx] for f, X in wt.items()}, [wl[i] for i in idx]))

    table: dict = {}
    for name, (desc, labels) in colls.items():
        table[name] = {"singles": singles({f: desc[f] for f in FAM}, labels),
                       "rules": {r: evaluate(desc, labels, r) for r in RULES}}
        print(name, table[name], file=sys.stderr, flush=True)
    sub = {r: [] for r in RULES}
    sdna = []
    for desc, labels in subsets:
        sdna.append(singles({"shape-dna": desc["shape-dna"]}, labels)["shape-dna"]["FT"])
        for r in RULES:
            sub[r].append(evaluate(desc, labels, r)["FT"])

    L = ["# Fusion rules where a family is confidently wrong", "",
         f"Written by `python scripts/fusion_rules.py {' '.join(sys.argv[1:])}`, its inputs by "
         "`template-descriptor describe ../shared/data/watertight/off -t sphere,plier,fourleg,teddy,fish,hand "
         "--family template,shape-dna,d2 -o /tmp/wt.npz -j 2`, `python scripts/shared_pose_collection.py --out "
         "/tmp/sp.npz` (ten Watertight humans bent by ARAP into the same six poses, three more humans into two "
         "of them; a class is one human) and `python scripts/make_pose_collection.py --descriptors /tmp/arap.npz "
         "--out /tmp/pose_collection.md` (results/pose_collection.md's collection).  The rules marked in the list "
         "run through the product's query path (`search.Retriever`, leave-one-out, as `benchmark` and `query`); "
         "the others on dense matrices.  Each rule gives each query one "
         "weight per family without labels; the fused distance is re-ranked by diffusion (k = 5, α = 0.9).  FT "
         "(and NN) in percent, leave-one-out.", "", "Rules:", ""]
    L += [f"* **{r}**{' (query path)' if r in PRODUCT else ''}: {d}" for r, d in RULES.items()]
    L += ["", "| collection | best single family | " + " | ".join(RULES) + " |",
          "|---|---|" + "---:|" * len(RULES)]
    for name, t in table.items():
        best = max(t["singles"], key=lambda f: t["singles"][f]["FT"])
        L.append(f"| {name} | {best} {t['singles'][best]['FT']:.1f} | "
                 + " | ".join(f"{t['rules'][r]['FT']:.1f} (NN {t['rules'][r]['NN']:.1f})" for r in RULES) + " |")
    L += ["", "Each family alone (FT / NN):", "", "| collection | " + " | ".join(FAM) + " |",
          "|---|" + "---:|" * len(FAM)]
    for name, t in table.items():
        L.append(f"| {name} | " + " | ".join(f"{t['singles'][f]['FT']:.1f} / {t['singles'][f]['NN']:.1f}"
                                            for f in FAM) + " |")
    L += ["", "Ten random 10-of-20 class subsets of Watertight: the subsets where the rule's FT beats Shape-DNA "
          "alone, and the smallest margin:", "", "| rule | subsets won | smallest margin |", "|---|---:|---:|"]
    for r in RULES:
        m = np.array(sub[r]) - np.array(sdna)
        L.append(f"| {r} | {int((m > 0).sum())} / 10 | {m.min():+.1f} |")
    L.append("")
    args.out.write_text("\n".join(L))
    summary = {"collections": table, "subsets": sub, "subset_shape_dna": sdna}
    args.out.with_suffix(".json").write_text(json.dumps(summary, indent=1) + "\n")
    print("\n".join(L))
    return 0


if __name__ == "__main__":
    sys.exit(main())
