#!/usr/bin/env python
"""Which fusion rule, on which collection: results/fusion_collections.md.

For each collection (``NAME=FOLDER``: meshes and their ``.cla``) and each of its two class-split halves (the
classes shuffled with a seed and dealt alternately), the models are described with the index defaults and the
four families template, Shape-DNA, D2 and views.  Then, leave-one-out and re-ranked:

* each family alone (the best of them is the bar the fusion must clear);
* the rule before this study: query-adaptive weights (separation excess) times the coherence prior
  (power 16), equal fixed weights — through the query path (``search.Retriever``);
* every fixed weight vector on the simplex in steps of 0.1, times the coherence prior at power 16, 32 and 64
  (the library's power, ``retrieval.PRIOR_POWER``, is the default's), times the remesh prior
  (``retrieval.remesh_prior`` of the share of models each family saw remeshed, from the repair records);
* the default vector with the remesh prior at powers 0 (none), 1, 1.5, 2 and 3;
  These are scored on the fused distance matrix (``search.fit_family_weights``'s scoring, which is what the
  query path gives with fixed weights when candidates cover the collection; the chosen default is scored
  through the query path too, and the two are printed side by side);
* the fixed weights fitted on every *other* collection (leave one collection out, its halves with it):
  what a rule fitted elsewhere gives on a collection of a kind it has not seen;
* weights fitted on labels (``index build --classes``): 2 and 5 labelled models per class (5 seeds), scored
  on the whole collection through the query path.

::

    python scripts/fusion_collections.py watertight=../shared/data/watertight \\
        shapedb-dev=../shared/data/shapedb-dev holed=/tmp/holed-wt arap=/tmp/arap holed-arap=/tmp/holed-arap \\
        shared-pose=/tmp/shared-pose soup-wt=/tmp/soup-wt --held-out soup-wt --cache /tmp/cache \\
        --out results/fusion_collections.md --json results/fusion_collections.json

(holed: ``scripts/make_holed_collection.py``; arap, holed-arap: ``scripts/make_pose_collection.py --save``
and ``make_holed_collection.py``; shared-pose: ``scripts/shared_pose_collection.py --save``; soup-wt:
``scripts/make_soup_collection.py``.)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

from template_descriptor import TemplateDescriptor  # noqa: E402
from template_descriptor.datasets import Dataset  # noqa: E402
from template_descriptor.params import INDEX_DEFAULTS  # noqa: E402
from template_descriptor.repair import remeshed_shares  # noqa: E402
from template_descriptor.retrieval import (  # noqa: E402
    FAMILY_WEIGHTS,
    LABEL_PENALTY,
    PRIOR_POWER,
    REMESH_POWER,
    coherence,
    coherence_prior,
    family_weights,
    query_stats,
    remesh_prior,
    retrieval_stats,
)
from template_descriptor.search import (  # noqa: E402
    WEIGHT_CV_MARGIN,
    FusionState,
    QueryConfig,
    Retriever,
    _fused_matrix,
    _score,
    fit_family_weights,
    weight_grid,
)

FAMILIES = ("template", "shape-dna", "d2", "views")
POWERS = (16, 32, 64)
#: Powers of the remesh prior measured with the default vector (the library's is retrieval.REMESH_POWER).
REMESH_POWERS = (0, 1, 1.5, 2, 3)
#: The pseudo-block that carries each model's remeshed flags (one per family) through the class split.
REM = "_remeshed"
#: The library's prior power: the default's and the "fitted elsewhere" column's.
P = str(PRIOR_POWER)
LABELS_PER_CLASS = (2, 5)
SEEDS = 5


def load(folder: str, cache: str | None, workers: int) -> tuple[dict, list[str]]:
    """The four families' blocks of a collection (and, under :data:`REM`, each model's (F,) flags: which families
    described it from a watertight remesh, from its repair record), and the models' labels."""
    ds = Dataset.from_folder(folder)
    est = TemplateDescriptor(**{**INDEX_DEFAULTS, "families": FAMILIES}, n_jobs=workers, verbose=False)
    res = est.describe_batch(list(ds.paths), cache_dir=cache)
    keep = [ds.names.index(n) for n in res.names]
    rem = np.array([[remeshed_shares([r], [f])[f] for f in FAMILIES] for r in res.repairs], np.float64)
    return {**{f: res.family(f) for f in FAMILIES}, REM: rem.reshape(-1, len(FAMILIES))}, [ds.labels[i] for i in keep]


def split_remeshed(blocks: dict) -> tuple[dict, dict]:
    """The families' blocks, and each family's remeshed share (the state's ``remeshed``)."""
    b = {f: X for f, X in blocks.items() if f != REM}
    return b, dict(zip(FAMILIES, np.asarray(blocks[REM]).mean(axis=0).tolist()))


def halves(blocks: dict, labels: list[str], seed: int = 0) -> list[tuple[dict, list[str]]]:
    classes = sorted(set(labels))
    np.random.default_rng(seed).shuffle(classes)
    out = []
    for part in (set(classes[::2]), set(classes[1::2])):
        m = np.array([lab in part for lab in labels])
        out.append(({f: X[m] for f, X in blocks.items()}, [lab for lab, k in zip(labels, m) if k]))
    return out


def query_path(blocks: dict, labels: list[str], state: FusionState, config: QueryConfig | None = None) -> dict:
    config = config or QueryConfig()
    s = retrieval_stats(Retriever(blocks, config, state=state).leave_one_out(rerank=True), labels)
    return {"NN": float(s["NN"]), "FT": float(s["FT"])}


def alone(blocks: dict, labels: list[str], f: str) -> dict:
    have = np.isfinite(blocks[f]).all(axis=1)
    b = {f: blocks[f][have]}
    return query_path(b, [lab for lab, h in zip(labels, have) if h], FusionState.fit(b))


def scaled_distances(blocks: dict, st: FusionState) -> list[np.ndarray]:
    """Each family's (n, n) distances over its scale, NaN for the models it is missing for."""
    from template_descriptor.retrieval import distance_matrix

    out = []
    for f, m, s in zip(st.families, st.metrics, st.scales):
        X = np.asarray(blocks[f], np.float64)
        have = np.isfinite(X).all(axis=1)
        D = np.full((len(X), len(X)), np.nan)
        D[np.ix_(have, have)] = distance_matrix(X[have], metric=m) / float(s)
        out.append(D)
    return out


def study_set(blocks: dict, labels: list[str]) -> dict:
    """Every measurement of one collection (or half)."""
    blocks, shares = split_remeshed(blocks)
    st = FusionState.fit(blocks, remeshed=shares)
    names = st.families
    cfg = QueryConfig()
    Ds = scaled_distances(blocks, st)
    coh = [coherence(D[np.ix_(np.isfinite(D).any(axis=1), np.isfinite(D).any(axis=1))], 5) for D in Ds]
    grid, _ = weight_grid(len(names))
    rp = remesh_prior([shares[f] for f in names])
    out = {"models": len(labels), "classes": len(set(labels)), "coherence": dict(zip(names, coh)),
           "remeshed": shares, "alone": {f: alone(blocks, labels, f) for f in names}, "grid": {}, "remesh": {}}
    for p in POWERS:
        pri = coherence_prior(coh, power=p) * rp
        out["grid"][str(p)] = [dict(zip(("FT", "NN"), _score(_fused_matrix(Ds, w * pri), labels, cfg))) for w in grid]
    default = np.array([FAMILY_WEIGHTS[f] for f in names])
    for q in REMESH_POWERS:  # the default vector with the remesh prior at other powers (0: none)
        pri = coherence_prior(coh) * remesh_prior([shares[f] for f in names], power=q)
        out["remesh"][str(q)] = dict(zip(("FT", "NN"), _score(_fused_matrix(Ds, default * pri), labels, cfg)))
    before = replace(st.with_weights([1.0] * len(names)), prior=coherence_prior(coh, power=16), remeshed=None)
    out["before"] = query_path(blocks, labels, before, QueryConfig(fusion_adaptive=True))
    out["default"] = query_path(blocks, labels, st)
    return out


def labelled_study(blocks: dict, labels: list[str]) -> dict:
    """Weights fitted on k labelled models per class, scored on the whole collection (query path)."""
    blocks, shares = split_remeshed(blocks)
    lab = np.array(labels)
    out = {}
    for start, st in (("default", FusionState.fit(blocks, remeshed=shares)),
                      ("equal", FusionState.fit(blocks, weights=[1.0] * len(blocks), remeshed=shares))):
        out[start] = _labelled_runs(blocks, labels, lab, st)
    return out


def _on(R: np.ndarray, labels: list[str], queries: np.ndarray) -> dict:
    """NN / FT (percent) of some queries of a leave-one-out rank matrix (each ranking over every model)."""
    s = query_stats(R, labels)
    return {"NN": float(100 * np.nanmean(s["NN"][queries])), "FT": float(100 * np.nanmean(s["FT"][queries]))}


def _labelled_runs(blocks: dict, labels: list[str], lab: np.ndarray, st: FusionState) -> dict:
    out = {"default": query_path(blocks, labels, st)}
    R0 = Retriever(blocks, QueryConfig(), state=st).leave_one_out(rerank=True)
    for per in LABELS_PER_CLASS:
        runs = []
        for seed in range(SEEDS):
            rng = np.random.default_rng(seed)
            pick = set()
            for c in sorted(set(labels)):
                ix = np.flatnonzero(lab == c)
                pick |= set(rng.choice(ix, min(per, len(ix)), replace=False).tolist())
            part = [labels[i] if i in pick else None for i in range(len(labels))]
            w, rep = fit_family_weights(blocks, part, state=st)
            fitted = query_path(blocks, labels, st.with_weights(w))
            # what an index built with these labels answers: the weights use="auto" takes, and the rankings
            # moved towards each query's predicted class; scored on the unlabelled models, against the start
            r = Retriever(blocks, QueryConfig(), state=st.with_weights(w) if rep["better"] else st)
            r.set_labels(part)
            unl = np.array([i not in pick for i in range(len(labels))])
            runs.append({"weights": rep["weights"], "cv": rep["cv"], "better": rep["better"], **fitted,
                         "auto": fitted if rep["better"] else out["default"],
                         "start_unlabelled": _on(R0, labels, unl),
                         "with_labels_unlabelled": _on(r.leave_one_out(rerank=True), labels, unl),
                         "predicted": float(100 * np.mean([r.predicted[i] == labels[i] for i in np.flatnonzero(unl)]))})
        out[str(per)] = runs
    return out


def _ranking(res: dict, power: int) -> tuple[list[int], np.ndarray]:
    """The grid's vectors at ``power`` by collections cleared, then mean FT; and how many each clears."""
    sets = res["sets"]
    names = list(sets)
    bestFT = np.array([max(v["FT"] for v in sets[n]["alone"].values()) for n in names])
    bestNN = np.array([sets[n]["alone"][max(sets[n]["alone"], key=lambda f: sets[n]["alone"][f]["FT"])]["NN"]
                       for n in names])
    FT = np.array([[x["FT"] for x in sets[n]["grid"][str(power)]] for n in names])
    NN = np.array([[x["NN"] for x in sets[n]["grid"][str(power)]] for n in names])
    ok = (FT >= bestFT[:, None]) & (NN >= bestNN[:, None] - 0.5)
    order = sorted(range(len(res["grid"])), key=lambda g: (-ok[:, g].sum(), -FT[:, g].mean()))
    return order, ok.sum(axis=0)


def _default_item(res: dict, gi: int, chosen: np.ndarray) -> str:
    """Item 3 of the write-up: where the library's default vector ranks in the table at the library's power."""
    order, cleared = _ranking(res, PRIOR_POWER)
    w = dict(zip(FAMILIES, chosen.tolist()))
    if order[0] == gi:
        return (f"3. **The default** is the first vector of the power-{P} table (most collections cleared, then the "
                f"highest mean FT): {w}.")
    first = "/".join(f"{v:.1f}" for v in np.array(res["grid"])[order[0]])
    return (f"3. **The default** {w} was the first vector of the power-32 table when it was chosen; at power {P}, "
            f"with the families "
            f"measured here it ranks {order.index(gi) + 1} (it clears {int(cleared[gi])} of {len(res['sets'])} sets; "
            f"the first, {first}, clears {int(cleared[order[0]])}): see the per-collection figures below for what "
            "each gives on the large collections.")


def _power_item(res: dict, gi: int) -> str:
    """The default vector at powers 32 and 64, set by set: which sets move (the second prior-power step)."""
    if "64" not in next(iter(res["sets"].values()))["grid"]:
        return ""
    moved = [(n, s["grid"]["32"][gi], s["grid"]["64"][gi]) for n, s in res["sets"].items()
             if (s["grid"]["32"][gi]["NN"], s["grid"]["32"][gi]["FT"]) != (s["grid"]["64"][gi]["NN"],
                                                                          s["grid"]["64"][gi]["FT"])]
    cells = "; ".join(f"{n} {a['NN']:.1f} / {a['FT']:.1f} at 32, {b['NN']:.1f} / {b['FT']:.1f} at 64"
                      for n, a, b in moved)
    return (f"Then the views family came to be compared over the orderings of its axes, which made it stronger, and "
            f"the default vector, from power 32 to 64, moves on {len(moved)} of {len(res['sets'])} sets "
            f"({cells or 'none'}); the prior power is {P}.")


def _cleared(s: dict, r: dict) -> bool:
    b = s["alone"][max(s["alone"], key=lambda f: s["alone"][f]["FT"])]
    return r["FT"] >= b["FT"] and r["NN"] >= b["NN"] - 0.5


def _loco_item(res: dict) -> str:
    """Item 4 of the write-up: where the weights fitted on the other collections fall short of the best family."""
    short = [n for n, s in res["sets"].items() if not _cleared(s, res["loco"][n])]
    return (f"it falls short of the best family on {len(short)} of {len(res['sets'])} sets"
            + (f" ({', '.join(short)})." if short else "."))


def _remesh_item(res: dict, gi: int) -> str:
    """Item 5 of the write-up: the remesh prior, how its power was chosen and what it costs where it acts."""
    sets = res["sets"]
    qs = [str(q) for q in REMESH_POWERS]
    held_out = set(res.get("held_out", ()))
    held = [n for n in sets if n.split("/")[0] in held_out]
    chosen_on = [n for n in sets if n not in held]
    acting = [n for n, s in sets.items() if max(s["remeshed"].values()) > 0.05]
    ok = {q: sum(_cleared(sets[n], sets[n]["remesh"][q]) for n in chosen_on) for q in qs}
    least = next((q for q in qs if ok[q] == len(chosen_on)), None)
    chosen = ("the least power that clears every set" if least == f"{REMESH_POWER:g}" else
              f"the library's power (the least that clears every set: {least or 'none of those measured'})")
    # the class halves of each remeshed collection: the best power of one half, scored on the other
    cross = []
    for n in acting:
        h = [f"{n}/h0", f"{n}/h1"]
        if "/" in n or not all(x in sets for x in h):
            continue
        if n in held:
            continue
        for a, b in (h, h[::-1]):
            q = max(qs, key=lambda q: (sets[a]["remesh"][q]["FT"], -float(q)))
            r = sets[b]["remesh"][q]
            verdict = "clears" if _cleared(sets[b], r) else "short of"
            cross.append(f"{a}'s best p = {q} gives {b} {r['NN']:.1f} / {r['FT']:.1f} ({verdict} its best family)")
    cost = "; ".join(f"{n} {sets[n]['remesh']['0']['FT']:.1f} → {sets[n]['remesh'][f'{REMESH_POWER:g}']['FT']:.1f} FT"
                     for n in held)
    return (f"5. **What repair did, as a prior.** Without it the default vector clears {ok['0']} of {len(chosen_on)} "
            "sets. "
            "None of the neighbourhood statistics tells shapedb-dev from the others (item 1), but the repair records "
            "do: there the template, Shape-DNA and D2 families described about half of the models from the "
            "watertight remesh of a soup, a stand-in for the surface the user gave, while the views saw every model "
            "as it is. The remesh prior multiplies each family's weight by ((1 − r_f) / (1 − r_min))^p, r_f the share "
            "of the models family f saw remeshed (`retrieval.remesh_prior`; the index computes the shares from its "
            "repair records). Sets cleared by the default vector at p = "
            f"{', '.join(f'{q}: {v}' for q, v in ok.items())} (the table *The remesh prior* below); p = "
            f"{REMESH_POWER:g} is {chosen}. It acts only where a family saw remeshes ({', '.join(acting) or 'none'}). "
            + (f"Across the class halves: {'; '.join(cross)}; so the power is the least that clears the halves, "
               "not a fit of one. " if cross else "")
            + (f"Held out (made after the power was chosen, not used to choose it: {', '.join(sorted(held_out))}): "
               f"FT with no prior → with it: {cost}; the table says whether the fusion clears the best family there."
               if held else ""))


def _remesh_table(res: dict) -> list[str]:
    sets = res["sets"]
    qs = [str(q) for q in REMESH_POWERS]
    L = ["", "## The remesh prior", "",
         "The default vector × coherence prior (power " + P + ") × remesh prior at power p (0: none), on the fused "
         "matrix, re-ranked; the sets where some family saw remeshes. ✓: FT ≥ the best family's, NN ≥ its NN − 0.5.",
         "", "| collection | remeshed (template / shape-dna / d2 / views) | best alone | "
         + " | ".join(f"p = {q}" for q in qs) + " |", "|---|---|---|" + "---|" * len(qs)]
    for n, s in sets.items():
        if max(s["remeshed"].values()) <= 0.05:
            continue
        bf = max(s["alone"], key=lambda f: s["alone"][f]["FT"])
        b = s["alone"][bf]
        cells = [f"{s['remesh'][q]['NN']:.1f} / {s['remesh'][q]['FT']:.1f}"
                 + (" ✓" if _cleared(s, s["remesh"][q]) else "") for q in qs]
        shares = " / ".join(f"{100 * s['remeshed'][f]:.0f} %" for f in FAMILIES)
        L.append(f"| {n} | {shares} | {bf} {b['NN']:.1f} / {b['FT']:.1f} | " + " | ".join(cells) + " |")
    return L


def markdown(res: dict, command: str) -> str:
    grid = np.array(res["grid"])
    sets = res["sets"]
    names = list(sets)
    chosen = np.array([FAMILY_WEIGHTS[f] for f in FAMILIES])
    gi = int(np.argmin(np.abs(grid - chosen).sum(axis=1)))
    L = ["# Fusion rules across collections: fixed family weights, a coherence prior and a remesh prior", "",
         f"Produced by `{command}`. Leave-one-out, re-ranked (diffusion, k = 5, α = 0.9), index defaults "
         f"(six templates, `repair=\"auto\"`), families {', '.join(FAMILIES)}. Each collection and its two "
         "class-split halves (`/h0`, `/h1`). NN / FT in percent.", "",
         "## How the rule was chosen, in this order", "",
         "1. **Can the collection say which family is right?** The rule before weighed each family per query by "
         "how sharply its nearest neighbours stand out; the label-free statistics of "
         "[fusion_label_free.md](fusion_label_free.md) (coherence, reciprocal neighbours, hubness, agreement, a "
         "spectral accuracy estimate) were measured against the labels' answer: none picks the right family on "
         "every collection. So the weights are not estimated per collection, they are fixed, and the coherence "
         "prior stays to catch a family that is confidently wrong on a collection (the shared-pose and ARAP sets).",
         "2. **Fixed weights, every vector of the grid** (steps of 0.1, times the prior), scored on every collection "
         "and half (the table *The fixed weight vectors over all collections*). At prior power 16 the best vectors "
         "fail the shared-pose collection, where even small weights on the extrinsic families cost Shape-DNA; at "
         "power 32 they clear it. The prior power went to 32 (a family whose coherence is within 0.8 of the best "
         "has prior 1 at either power, so Watertight, shapedb-dev and the holed sets do not move). "
         + _power_item(res, gi),
         _default_item(res, gi, chosen),
         "4. **Fitted elsewhere** (column below): the vector with the best mean FT over the other collections, "
         "scored on the one left out: " + _loco_item(res) + " A collection of another kind may want other "
         "weights, which is what `index build --classes` is for (last tables).",
         _remesh_item(res, gi), "",
         "## The rules, per collection", "",
         "* **best alone**: the best single family, re-ranked (through the query path);",
         "* **before**: the rule of the last round: query-adaptive weights (separation excess) × coherence prior "
         "(power 16), through the query path;",
         f"* **default**: the fixed weights {dict(zip(FAMILIES, chosen.tolist()))} × coherence prior (power {P}) × "
         f"remesh prior (power {REMESH_POWER:g}), through the query path (and, in brackets, the same on the fused "
         "distance matrix, the grid's scoring);",
         f"* **fitted elsewhere**: the fixed weights of the grid (power {P}) with the best mean FT over the *other* "
         "collections (leave one collection out, its halves with it), scored here;",
         "* **best fixed here**: the best vector of the grid on this collection (an oracle: it uses the labels).", "",
         "| collection | models | best alone | before | default | fitted elsewhere (weights) | best fixed here "
         "(weights) | default ≥ best alone? |", "|---|---:|---|---|---|---|---|---|"]
    for n in names:
        s = sets[n]
        bf = max(s["alone"], key=lambda f: s["alone"][f]["FT"])
        b = s["alone"][bf]
        g32 = s["grid"][P]
        best = int(np.argmax([x["FT"] for x in g32]))
        lo = res["loco"][n]
        ok = s["default"]["FT"] >= b["FT"] and s["default"]["NN"] >= b["NN"] - 0.5
        why = "yes" if ok else ("FT" if s["default"]["FT"] < b["FT"] else "") + (
            " NN" if s["default"]["NN"] < b["NN"] - 0.5 else "")
        L.append(f"| {n} | {s['models']} | {bf} {b['NN']:.1f} / {b['FT']:.1f} | {s['before']['NN']:.1f} / "
                 f"{s['before']['FT']:.1f} | {s['default']['NN']:.1f} / {s['default']['FT']:.1f} "
                 f"({g32[gi]['NN']:.1f} / {g32[gi]['FT']:.1f}) | {lo['NN']:.1f} / {lo['FT']:.1f} "
                 f"({'/'.join(f'{v:.1f}' for v in lo['weights'])}) | {g32[best]['NN']:.1f} / {g32[best]['FT']:.1f} "
                 f"({'/'.join(f'{v:.1f}' for v in grid[best])}) | {why} |")
    L += ["", "Weights are listed in the family order " + " / ".join(FAMILIES) + ".", "",
          "## Each family alone (re-ranked) and its coherence", "",
          "| collection | " + " | ".join(FAMILIES) + " |", "|---|" + "---:|" * len(FAMILIES)]
    for n in names:
        s = sets[n]
        L.append(f"| {n} | " + " | ".join(f"{s['alone'][f]['NN']:.1f} / {s['alone'][f]['FT']:.1f} "
                                          f"(c {s['coherence'][f]:.3f})" for f in FAMILIES) + " |")
    L += _remesh_table(res)
    L += ["", "## The fixed weight vectors over all collections", "",
          "Per coherence-prior power (each times the remesh prior), the vectors that clear the bar on the most "
          "collections (FT ≥ the best family's FT, NN ≥ its NN − 0.5), then by mean FT:", "",
          "| prior power | weights | collections cleared | mean FT | lowest FT − best alone | not cleared |",
          "|---:|---|---:|---:|---:|---|"]
    bestFT = np.array([max(v["FT"] for v in sets[n]["alone"].values()) for n in names])
    bestNN = np.array([sets[n]["alone"][max(sets[n]["alone"], key=lambda f: sets[n]["alone"][f]["FT"])]["NN"]
                       for n in names])
    for p in POWERS:
        FT = np.array([[x["FT"] for x in sets[n]["grid"][str(p)]] for n in names])
        NN = np.array([[x["NN"] for x in sets[n]["grid"][str(p)]] for n in names])
        ok = (FT >= bestFT[:, None]) & (NN >= bestNN[:, None] - 0.5)
        order = sorted(range(len(grid)), key=lambda g: (-ok[:, g].sum(), -FT[:, g].mean()))[:5]
        for g in order:
            L.append(f"| {p} | {'/'.join(f'{v:.1f}' for v in grid[g])} | {int(ok[:, g].sum())} / {len(names)} | "
                     f"{FT[:, g].mean():.2f} | {(FT[:, g] - bestFT).min():+.1f} | "
                     f"{', '.join(n for n, o in zip(names, ok[:, g]) if not o) or '-'} |")
    L += ["", "## Weights fitted on labels (`index build --classes`)", "",
          f"k labelled models per class ({SEEDS} seeded draws), the weights fitted on them by "
          "`search.fit_family_weights`, the whole collection scored through the query path. CV: the fit's own "
          "2-fold cross-validated FT of the fitted weights against the starting weights on the labelled models "
          "(needs 4 labels per class); `use=\"auto\"` (the index's rule) takes the fit only where that CV is "
          f"at least {WEIGHT_CV_MARGIN:g} points above the start's. Two starts: the default weights (fitted on "
          "these collections), and equal weights "
          "(a start that knows nothing of the collection, as the defaults would on a kind of collection they "
          "were not fitted on).", "",
          "| collection | start | start NN / FT | k | fitted NN / FT (mean over draws, min–max FT) | "
          "CV FT fitted / start | `use=\"auto\"` NN / FT (draws that took the fit) |",
          "|---|---|---|---:|---|---|---|"]
    for (n, start), r in ((k, v) for name, by in res["labels"].items() for k, v in
                          (((name, s), x) for s, x in by.items())):
        for per in LABELS_PER_CLASS:
            runs = r[str(per)]
            ft = [x["FT"] for x in runs]
            cv = [x["cv"] for x in runs if x["cv"]]
            cvs = (f"{np.mean([c['fitted']['FT'] for c in cv]):.1f} / {np.mean([c['default']['FT'] for c in cv]):.1f}"
                   if cv else "-")
            auto = [x["auto"] for x in runs]
            L.append(f"| {n} | {start} | {r['default']['NN']:.1f} / {r['default']['FT']:.1f} | {per} | "
                     f"{np.mean([x['NN'] for x in runs]):.1f} / {np.mean(ft):.1f} ({min(ft):.1f}–{max(ft):.1f}) | "
                     f"{cvs} | {np.mean([a['NN'] for a in auto]):.1f} / {np.mean([a['FT'] for a in auto]):.1f} "
                     f"({sum(x['better'] for x in runs)} of {len(runs)}) |")
    L += ["", "## An index built with the labels (`index build --classes`): rankings moved towards the predicted class",
          "", "The same draws. The index keeps the labels: each model's predicted class is its label or its nearest "
          "labelled model's (by the fused distance), and each query's ranking moves every model of another "
          f"predicted class down by {LABEL_PENALTY:g} × the size of the query's predicted class (its predicted "
          "class: the first labelled model's in its ranking; the first hit stays first; `retrieval.label_order`), "
          "with the weights `use=\"auto\"` takes. Scored leave-one-out on "
          "the *unlabelled* models only (a labelled query knows its class), against the start's figures on the "
          "same queries.", "",
          "| collection | start | k | start, unlabelled queries NN / FT | with the labels NN / FT (mean over draws, "
          "min–max FT) | FT gain (min–max) | predicted class right (unlabelled) |", "|---|---|---:|---|---|---|---:|"]
    for (n, start), r in ((k, v) for name, by in res["labels"].items() for k, v in
                          (((name, s), x) for s, x in by.items())):
        for per in LABELS_PER_CLASS:
            runs = [x for x in r[str(per)] if "with_labels_unlabelled" in x]
            if not runs:
                continue
            a = [x["start_unlabelled"] for x in runs]
            b = [x["with_labels_unlabelled"] for x in runs]
            gain = [y["FT"] - x["FT"] for x, y in zip(a, b)]
            L.append(f"| {n} | {start} | {per} | {np.mean([x['NN'] for x in a]):.1f} / "
                     f"{np.mean([x['FT'] for x in a]):.1f} | {np.mean([x['NN'] for x in b]):.1f} / "
                     f"{np.mean([x['FT'] for x in b]):.1f} "
                     f"({min(x['FT'] for x in b):.1f}–{max(x['FT'] for x in b):.1f}) "
                     f"| {np.mean(gain):+.1f} ({min(gain):+.1f}–{max(gain):+.1f}) | "
                     f"{np.mean([x['predicted'] for x in runs]):.1f} % |")
    return "\n".join(L) + "\n"


def three_families(collections: list[tuple[str, str]], cache: str | None, workers: int, command: str) -> str:
    """The default fusion rule against the rule before on the three families of the last round (no views)."""
    fams = ("template", "shape-dna", "d2")
    L = ["# Three families (template, Shape-DNA, D2): fixed weights against query-adaptive ones", "",
         f"Produced by `{command}`. Leave-one-out, re-ranked, through the query path. **before**: query-adaptive "
         "weights × coherence prior (power 16), equal fixed weights; **default**: the fixed weights "
         f"{dict(zip(fams, family_weights(fams).round(3).tolist()))} (FAMILY_WEIGHTS renormalised) × coherence "
         f"prior (power {P}) × remesh prior (power {REMESH_POWER:g}). For an index built with "
         "`--family template,shape-dna,d2`.", "",
         "| collection | before NN / FT | default NN / FT |", "|---|---|---|"]
    for name, folder in collections:
        blocks, labels = load(folder, cache, workers)
        b = {f: blocks[f] for f in fams}
        st = FusionState.fit(b, remeshed={f: v for f, v in split_remeshed(blocks)[1].items() if f in fams})
        coh = [coherence(D[np.ix_(np.isfinite(D).any(axis=1), np.isfinite(D).any(axis=1))], 5)
               for D in scaled_distances(b, st)]
        before = query_path(b, labels, replace(st.with_weights([1.0] * 3), prior=coherence_prior(coh, power=16),
                                               remeshed=None), QueryConfig(fusion_adaptive=True))
        default = query_path(b, labels, st)
        L.append(f"| {name} | {before['NN']:.1f} / {before['FT']:.1f} | {default['NN']:.1f} / {default['FT']:.1f} |")
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collections", nargs="+", help="NAME=FOLDER (meshes with a .cla)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache", default=None, help="descriptor cache folder (default: none)")
    ap.add_argument("--labels", default="watertight,shapedb-dev,shared-pose",
                    help="collections of the labelled-weights study (comma-separated names)")
    ap.add_argument("--held-out", default="", help="collections (comma-separated names) made after the remesh "
                    "prior's power was chosen: reported, not used to choose it")
    ap.add_argument("--out", default=None, help="Markdown file to write (default: print)")
    ap.add_argument("--json", default=None, help="JSON file of the figures")
    ap.add_argument("--three-families", default=None, metavar="OUT.md",
                    help="only compare the two rules on the three families of the last round, into OUT.md")
    args = ap.parse_args(argv)
    command = "python scripts/fusion_collections.py " + " ".join(sys.argv[1:] if argv is None else argv)
    if args.three_families:
        pairs = [spec.partition("=")[::2] for spec in args.collections]
        Path(args.three_families).write_text(three_families(pairs, args.cache, args.workers, command))
        return 0
    t0 = time.perf_counter()
    sets, parent, labelled = {}, {}, {}
    want_labels = {s.strip() for s in args.labels.split(",") if s.strip()}
    for spec in args.collections:
        name, _, folder = spec.partition("=")
        if not folder:
            ap.error(f"{spec!r}: give NAME=FOLDER")
        blocks, labels = load(folder, args.cache, args.workers)
        for nm, (b, lab) in [(name, (blocks, labels))] + [(f"{name}/h{i}", h) for i, h in
                                                            enumerate(halves(blocks, labels))]:
            sets[nm] = study_set(b, lab)
            parent[nm] = name
            print(f"{nm}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        if name in want_labels:
            labelled[name] = labelled_study(blocks, labels)
    grid, _ = weight_grid(len(FAMILIES))
    names = list(sets)
    FT32 = np.array([[x["FT"] for x in sets[n]["grid"][P]] for n in names])
    NN32 = np.array([[x["NN"] for x in sets[n]["grid"][P]] for n in names])
    loco = {}
    for n in names:
        fit = [i for i, m in enumerate(names) if parent[m] != parent[n]]
        g = int(np.argmax(FT32[fit].mean(axis=0)))
        i = names.index(n)
        loco[n] = {"weights": grid[g].tolist(), "FT": float(FT32[i, g]), "NN": float(NN32[i, g])}
    res = {"families": FAMILIES, "grid": grid.tolist(), "sets": sets, "loco": loco, "labels": labelled,
           "held_out": [s.strip() for s in args.held_out.split(",") if s.strip()], "seconds": time.perf_counter() - t0}
    md = markdown(res, command)
    if args.out:
        Path(args.out).write_text(md)
    else:
        print(md)
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
