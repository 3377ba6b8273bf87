"""Fusion and re-ranking study on a labelled benchmark (issue 10): writes results/fusion_study.md.

Reads descriptors computed once (keep the files outside the repository)::

    template-descriptor describe ../shared/data/watertight/off -t sphere,plier,fourleg,teddy,fish,hand \\
        --workers 2 --out /work/plan/data/template6.npz
    python scripts/describe_families.py ../shared/data/watertight/off --workers 2 --lapy \\
        --out /work/plan/data/peers.npz
    python scripts/fusion_study.py --template /work/plan/data/template6.npz --peers /work/plan/data/peers.npz \\
        --cla ../shared/data/watertight/watertight.cla --out results/fusion_study.md

Everything below is computed from those two files; no number is typed in.

Rules fixed before looking at any result (the "stated in advance" part):

* families compared as their authors recommend: template Euclidean, Shape-DNA λ_i·A / i Euclidean,
  D2 L1 (``retrieval.METRICS``);
* fusion: median scale, query-adaptive "excess" weights with k = 10 (``retrieval.fuse`` defaults); the
  other rules are shown as alternatives, not chosen from;
* re-ranking (k, α) from the grid k ∈ {5, 10, 15, 20} × α ∈ {0.7, 0.8, 0.9, 0.95, 0.99} by 2-fold
  cross-validation over classes: the classes are split in two halves by a seeded permutation; on each
  half, as a collection of its own, the grid point with the best criterion of hybrid+rerank is picked
  and reported on the *other* half.  The default is the pick of the two folds when they agree; otherwise
  the grid point with the larger of the two halves' minimum criterion.

The hybrid is template + Shape-DNA + D2, the three families issue 14 names as "the hybrid"; a first
version of this study fused template and Shape-DNA alone (shown as a row), whose re-ranked NN was 89.8.
One change was made after seeing a result, and the report says so: the criterion was first FT alone;
that rule picked α = 0.99, where diffusion trades NN away (NN 87 on the 400).  The criterion is now the
mean of NN, FT, ST and DCG, the four statistics the issue's targets name (``benchmark.CRITERIA``).  Both
rules' picks and their held-out figures are reported, so the cost of that change can be read off.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from template_descriptor.benchmark import GRID_ALPHA, GRID_K, adaptive_fusion, cross_validate_rerank, rerank_grid
from template_descriptor.datasets import read_cla
from template_descriptor.peers import reweight_spectrum
from template_descriptor.retrieval import (
    STAT_NAMES,
    distance_matrix,
    fuse,
    fusion_weights,
    rerank,
    retrieval_stats,
)


def load(template_npz: str, peers_npz: str, cla: str):
    t = np.load(template_npz, allow_pickle=False)
    p = np.load(peers_npz, allow_pickle=False)
    names = [str(s) for s in t["names"]]
    pnames = [str(s) for s in p["names"]]
    pos = {n: i for i, n in enumerate(pnames)}
    missing = [n for n in names if n not in pos]
    if missing:
        raise SystemExit(f"{len(missing)} models of {template_npz} are not in {peers_npz} (first {missing[0]})")
    order = np.array([pos[n] for n in names])
    lab = read_cla(cla)
    labels = np.array([lab[n] for n in names])
    fam = {"template": t["descriptors"], "sdna_raw": p["shape_dna_raw"][order], "d2": p["d2"][order]}
    if "lapy_raw" in p.files:
        fam["lapy_raw"] = p["lapy_raw"][order]
    timing = {k[:-8]: float(p[k]) for k in p.files if k.endswith("_seconds")}
    return names, labels, fam, timing


def row(D, labels) -> dict:
    s = retrieval_stats(D, labels)
    return {k: s[k] for k in STAT_NAMES}


def fmt_table(rows: dict, title: str, label: str = "descriptor") -> list[str]:
    out = [f"### {title}", "", f"| {label} | " + " | ".join(STAT_NAMES) + " |", "|---|" + "---:|" * len(STAT_NAMES)]
    for name, r in rows.items():
        out.append(f"| {name} | " + " | ".join(f"{r[s]:.1f}" for s in STAT_NAMES) + " |")
    return out + [""]


def sub(D: dict, idx) -> dict:
    return {k: v[np.ix_(idx, idx)] for k, v in D.items()}


#: The hybrid this study measured: three families fused with query-adaptive weights (before the views family and
#: the fixed weights of results/fusion_collections.md).
HYBRID = ("template", "shape-dna", "d2")


def hybrid(D: dict, families=HYBRID, *, k=10, alpha=0.9, do_rerank=True, **fuse_kw):
    F = fuse({f: D[f] for f in families}, **fuse_kw) if len(families) > 1 else D[families[0]]
    return rerank(F, k=k, alpha=alpha) if do_rerank else F


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--template", required=True, help=".npz of template-descriptor describe (6 templates)")
    ap.add_argument("--peers", required=True, help=".npz of scripts/describe_families.py")
    ap.add_argument("--cla", required=True, help="class file")
    ap.add_argument("--out", default="results/fusion_study.md")
    ap.add_argument("--seed", type=int, default=0, help="seed of the class split of the cross-validation")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    names, labels, fam, timing = load(args.template, args.peers, args.cla)
    n = len(names)
    classes = list(dict.fromkeys(labels.tolist()))
    L = [f"# Fusion and re-ranking study ({n} models, {len(classes)} classes)", "",
         "Produced by `python scripts/fusion_study.py --template T.npz --peers P.npz --cla watertight.cla "
         "--out results/fusion_study.md` (see the script's docstring for how T.npz and P.npz are made); "
         "every number below comes from that run. Statistics in percent, leave-one-out queries, "
         "C = class size − 1.", ""]

    # ------------------------------------------------------------- families
    sd = {w: reweight_spectrum(fam["sdna_raw"], w) for w in ("index", "raw", "log")}
    D = {"template": distance_matrix(fam["template"]), "shape-dna": distance_matrix(sd["index"]),
         "d2": distance_matrix(fam["d2"], metric="cityblock")}
    rows = {"template, 6 templates combined (Euclidean)": row(D["template"], labels)}
    for w in ("index", "raw", "log"):
        rows[f"Shape-DNA, weighting {w!r}" + (" (default)" if w == "index" else "")] = \
            row(distance_matrix(sd[w]), labels)
    rows["D2, L1 (default)"] = row(D["d2"], labels)
    rows["D2, L2"] = row(distance_matrix(fam["d2"]), labels)
    L += fmt_table(rows, "Single families and their comparison rules")
    L += ["Shape-DNA 'index' is λ_i·A / i (Reuter et al.; lapy's `reweight_ev`), 'raw' λ_i·A (this project's "
          "earlier peers row), 'log' log(λ_i·A). D2 L1 is the L1 distance of the 64-bin PDFs (Osada et al.).", ""]

    if "lapy_raw" in fam:
        lap = reweight_spectrum(fam["lapy_raw"], "index")
        r_ours = row(D["shape-dna"], labels)
        r_lapy = row(distance_matrix(lap), labels)
        rel = np.abs(fam["sdna_raw"] - fam["lapy_raw"]) / fam["lapy_raw"]
        diff = max(abs(r_ours[s] - r_lapy[s]) for s in STAT_NAMES)
        L += fmt_table({"ours (cotangent / Voronoi mass), λ·A/i": r_ours,
                        "lapy 1.7 (linear FEM, consistent mass), λ·A/i": r_lapy},
                       "Shape-DNA cross-checked against lapy")
        L += [f"Eigenvalues λ_i·A, i = 1..20, relative difference ours vs lapy over the {n} models: median "
              f"{100 * np.median(rel):.2f} %, 95th percentile {100 * np.quantile(rel, 0.95):.2f} %, max "
              f"{100 * rel.max():.2f} % (lapy's consistent mass matrix gives slightly larger eigenvalues than a "
              f"lumped one). The retrieval statistics differ by at most {diff:.1f} points.", ""]
        if timing:
            L += ["Time for the whole collection (describe_families.py, 2 workers): "
                  + ", ".join(f"{k} {v:.0f} s" for k, v in timing.items()) + ".", ""]

    # --------------------------------------------------------------- fusion
    fz = {
        "hybrid = template + Shape-DNA + D2, adaptive weights (default)": fuse({f: D[f] for f in HYBRID}),
        "template + Shape-DNA, adaptive": fuse({f: D[f] for f in ("template", "shape-dna")}),
        "template + Shape-DNA, equal weights 1:1": fuse([D["template"], D["shape-dna"]], weights=[1, 1]),
        "template + Shape-DNA, adaptive 'ratio'": fuse([D["template"], D["shape-dna"]], rule="ratio"),
        "template + Shape-DNA, adaptive 'log'": fuse([D["template"], D["shape-dna"]], rule="log"),
        "template + Shape-DNA, adaptive, mean scale": fuse([D["template"], D["shape-dna"]], scale="mean"),
        "template + Shape-DNA + D2, equal weights": fuse([D["template"], D["shape-dna"], D["d2"]], weights=[1, 1, 1]),
    }
    L += fmt_table({k: row(v, labels) for k, v in fz.items()}, "Fusion without re-ranking", "fusion")

    # ----------------------------------------------- cross-validated (k, α)
    L += [f"## Re-ranking parameters by 2-fold cross-validation over classes (seed {args.seed})", ""]
    cvs = {c: cross_validate_rerank(D, labels, seed=args.seed, criterion=c, families=HYBRID, fusion=adaptive_fusion)
           for c in ("FT", "mean4")}
    halves = cvs["mean4"]["halves"]
    L += [f"Half 1: {', '.join(halves[0])}.", f"Half 2: {', '.join(halves[1])}.", ""]
    for c, cv in cvs.items():
        name = {"FT": "FT alone (the first rule)", "mean4": "mean of NN, FT, ST, DCG (the rule used)"}[c]
        why = "both folds pick it" if cv["picks"][0] == cv["picks"][1] else \
            "the folds differ; it has the larger minimum criterion over the two halves"
        cv_rows = {}
        for f in cv["folds"]:
            cv_rows[f"chosen on half {f['chosen_on']} (k={f['k']}, α={f['alpha']}), reported on half "
                    f"{f['reported_on']}"] = f["hybrid+rerank"]
            cv_rows[f"  Shape-DNA on half {f['reported_on']}"] = f["shape-dna"]
        L += fmt_table(cv_rows, f"Criterion: {name}", "fold")
        L += [f"Rule's pick: k = {cv['default'][0]}, α = {cv['default'][1]} ({why}).", ""]
        for st in ("NN", "FT"):
            for h, G in enumerate(cv["grids"]):
                A = np.array(G[st], dtype=float)
                L.append(f"{st} on half {h + 1}: " + "; ".join(
                    f"k={GRID_K[i]}: " + " ".join(f"{A[i, j]:.1f}" for j in range(A.shape[1]))
                    for i in range(A.shape[0])) + " (α = " + ", ".join(map(str, GRID_ALPHA)) + ").")
        L += [""]
    cv = cvs["mean4"]
    k_def, a_def = cv["default"]
    L += [f"**Defaults: k = {k_def}, α = {a_def}** (`retrieval.RERANK_K`, `retrieval.RERANK_ALPHA`).", ""]

    # ------------------------------------------------------- main table
    main_rows = {
        "combined (template, 6)": D["template"], "shape-dna": D["shape-dna"], "d2": D["d2"],
        "hybrid": fz["hybrid = template + Shape-DNA + D2, adaptive weights (default)"],
    }
    reranked = {
        "combined+rerank": rerank(D["template"], k=k_def, alpha=a_def),
        "shape-dna+rerank": rerank(D["shape-dna"], k=k_def, alpha=a_def),
        "d2+rerank": rerank(D["d2"], k=k_def, alpha=a_def),
        "hybrid+rerank": rerank(main_rows["hybrid"], k=k_def, alpha=a_def),
        "template+Shape-DNA+rerank (two families)": rerank(fz["template + Shape-DNA, adaptive"], k=k_def, alpha=a_def),
        "equal-weight hybrid+rerank": rerank(fz["template + Shape-DNA + D2, equal weights"], k=k_def, alpha=a_def),
    }
    T3 = {k: row(v, labels) for k, v in {**main_rows, **reranked}.items()}
    L += fmt_table(T3, f"All {n} models, defaults (k = {k_def}, α = {a_def})")
    hr, sdr = T3["hybrid+rerank"], T3["shape-dna"]
    beats = all(hr[s] > sdr[s] for s in STAT_NAMES)
    target = {"NN": 90, "FT": 68, "ST": 82, "DCG": 88}
    meets = all(hr[s] >= v for s, v in target.items())
    missed = [f"{s} {hr[s]:.1f} < {v}" for s, v in target.items() if hr[s] < v]
    L += [f"hybrid+rerank beats Shape-DNA on every statistic: **{'yes' if beats else 'no'}**; reaches the "
          f"targets NN ≥ 90, FT ≥ 68, ST ≥ 82, DCG ≥ 88: **{'yes' if meets else 'no'}**"
          + (f" (missed: {', '.join(missed)})" if missed else "") + ".", ""]

    # ------------------------------------------------- sensitivity grid
    Gall = rerank_grid(D, labels, HYBRID, fusion=adaptive_fusion)
    L += [f"### Sensitivity: NN / FT / ST / DCG of hybrid+rerank on all {n} models", "",
          "| k \\ α | " + " | ".join(str(a) for a in GRID_ALPHA) + " |", "|---|" + "---:|" * len(GRID_ALPHA)]
    for i, k in enumerate(GRID_K):
        L.append(f"| {k} | " + " | ".join(" / ".join(f"{Gall[st][i, j]:.1f}" for st in ("NN", "FT", "ST", "DCG"))
                                           for j in range(len(GRID_ALPHA))) + " |")
    L += ["", f"FT range {np.nanmin(Gall['FT']):.1f}–{np.nanmax(Gall['FT']):.1f}, "
          f"NN range {np.nanmin(Gall['NN']):.1f}–{np.nanmax(Gall['NN']):.1f}.", ""]

    # ------------------------------------------- random halves of classes
    L += ["## Not an artefact of this class set: 10 seeded random choices of 10 of the 20 classes", "",
          "Each subset is a collection of its own (scales, weights and graph recomputed on it), defaults.", "",
          "| seed | classes | Shape-DNA FT | hybrid+rerank FT | Δ |", "|---:|---|---:|---:|---:|"]
    wins = 0
    for s in range(10):
        r = np.random.default_rng(1000 + s)
        chosen = sorted(r.choice(classes, size=len(classes) // 2, replace=False).tolist())
        ix = np.flatnonzero(np.isin(labels, chosen))
        Ds = sub(D, ix)
        a = retrieval_stats(Ds["shape-dna"], labels[ix])["FT"]
        b = retrieval_stats(hybrid(Ds, k=k_def, alpha=a_def), labels[ix])["FT"]
        wins += b > a
        L.append(f"| {1000 + s} | {', '.join(chosen)} | {a:.1f} | {b:.1f} | {b - a:+.1f} |")
    L += ["", f"hybrid+rerank FT above Shape-DNA FT on **{wins} of 10** subsets.", ""]

    # ------------------------------------------------- weights per class
    W = fusion_weights({f: D[f] for f in ("template", "shape-dna", "d2")})
    W2 = fusion_weights({f: D[f] for f in ("template", "shape-dna")})
    pc_sd = retrieval_stats(D["shape-dna"], labels, per_class=True)["per_class"]
    pc_t = retrieval_stats(D["template"], labels, per_class=True)["per_class"]
    pc_h = retrieval_stats(reranked["hybrid+rerank"], labels, per_class=True)["per_class"]
    L += ["## The adaptive weights per class", "",
          "Mean over a class's queries of the per-query weights (`retrieval.fusion_weights`, no labels used), "
          "for template + Shape-DNA and for the default hybrid (with D2 as a third family); FT per class beside them.",
          "",
          "| class | hybrid: w template | w Shape-DNA | 3 families: w template | w Shape-DNA | w D2 | FT template "
          "| FT Shape-DNA | FT hybrid+rerank |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for c in classes:
        m = labels == c
        L.append(f"| {c} | {W2[m, 0].mean():.2f} | {W2[m, 1].mean():.2f} | {W[m, 0].mean():.2f} | "
                 f"{W[m, 1].mean():.2f} | {W[m, 2].mean():.2f} | {pc_t[c]['FT']:.1f} | {pc_sd[c]['FT']:.1f} | "
                 f"{pc_h[c]['FT']:.1f} |")
    L += ["", f"Run time {time.perf_counter() - t_start:.0f} s.", ""]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(L))
    print("\n".join(L))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
