"""Templates chosen for the collection, and the rotation-invariant sphere family, measured.

Writes ``results/templates.md`` and ``results/templates.json``::

    python scripts/template_selection.py --out results/templates.md --workers 2 --clean-cache

(``make template-study``).  On Watertight and shapedb-dev (``--watertight``, ``--shapedb``):

1. **The sphere energies** (:mod:`template_descriptor.invariant`): the transforms, metrics, shells and
   degrees tried, against the PCA-aligned sphere descriptors, leave-one-out over each collection, and their
   change under 20 random rotations of models against the plain coefficients without PCA.
2. **The energies as a fourth family**: the default hybrid with re-ranking, with and without them, on each
   collection and on each half of its classes (the 2-fold class split below).
3. **Template selection** (:func:`~template_descriptor.template_select.select_templates`): the classes of a
   collection are split at random (seed ``--seed``) into two halves; templates are selected on one half
   (supervised and unsupervised, K = 8) and evaluated on the other (FT of the concatenated template
   descriptor for K = 1…8, and in the hybrid with re-ranking), both directions; and across collections
   (selected on all of one, evaluated on all of the other).  The bundled templates are the reference.

Every descriptor goes through the library's one-model pipeline with the default repair; blocks are cached
in ``--cache`` (``--clean-cache`` empties it first, so that the selection times are cold).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

from template_descriptor import invariant as inv
from template_descriptor.batch import describe_blocks_batch
from template_descriptor.datasets import Dataset
from template_descriptor.descriptor import D2Block, EnergyBlock, ShapeDNABlock, TemplateBlock
from template_descriptor.families import family
from template_descriptor.features import get_feature
from template_descriptor.mapping import mean_value_interpolation
from template_descriptor.mesh import icosphere
from template_descriptor.params import HYBRID_TEMPLATES, block_params, param
from template_descriptor.pipeline import describe_model
from template_descriptor.retrieval import distance_matrix, retrieval_stats
from template_descriptor.search import QueryConfig, Retriever
from template_descriptor.template import Template
from template_descriptor.template_select import (
    CANDIDATES_PER_CLASS,
    greedy_first_tier,
    select_templates,
    squared_distances,
)

STATS = ("NN", "FT", "ST", "DCG")
K_MAX = 8  # templates selected (--k)
NH = param("n_harmonics").default  # N of each template block
NB = len(HYBRID_TEMPLATES)  # the bundled templates
LIBRARY_VARIANT = "energies L = 10, 7 shells, sqrt, cityblock"  # the library's EnergyBlock, checked below


@dataclass(frozen=True)
class ShellValues(EnergyBlock):
    """f̂ at :func:`~template_descriptor.invariant.shell_points`, unreduced (the variants are computed from it)."""

    level: int = inv.LEVEL
    family = "energy-raw"

    @property
    def row(self):
        return family("energy")  # the mesh and pose of the energy family: closed, unrotated

    def params(self) -> dict:
        return block_params("energy", {"tolerance": self.tolerance})

    @property
    def tag(self) -> str:
        return f"energy-raw:level{self.level}:r{','.join(f'{r:g}' for r in inv.RADII)}"

    @property
    def width(self) -> int:
        return len(inv.RADII) * icosphere(self.level).n_vertices

    def compute(self, S):
        f = get_feature("distance")(S.vertices)
        return mean_value_interpolation(S.vertices, S.faces, f, inv.shell_points(level=self.level),
                                        tolerance=self.tolerance)


def say(*a) -> None:
    print(time.strftime("%H:%M:%S"), *a, flush=True)


def stats(D: np.ndarray, labels) -> dict:
    s = retrieval_stats(D, labels)
    return {k: round(float(s[k]), 1) for k in STATS}


def describe(paths, blocks, args, desc) -> list[np.ndarray]:
    """One (n, width) array per block, every model described (the statistics are over whole collections)."""
    res = describe_blocks_batch(paths, blocks, cache_dir=args.cache, workers=args.workers, desc=desc,
                                progress=sys.stderr.isatty(), on_error="collect")
    if res.failures:
        raise SystemExit(f"{len(res.failures)} models could not be described (the study needs every model of "
                         f"a collection): {res.failures[:5]}; fix or remove them and rerun (--cache keeps the rest)")
    out, c = [], 0
    for b in blocks:
        out.append(res.descriptors[:, c:c + b.width])
        c += b.width
    return out


def class_halves(labels, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Row indices of the two halves of a random split of the classes."""
    classes = list(dict.fromkeys(labels))
    perm = np.random.default_rng(seed).permutation(len(classes))
    first = {classes[i] for i in perm[: (len(classes) + 1) // 2]}
    lab = np.asarray(labels)
    a = np.flatnonzero([c in first for c in lab])
    b = np.flatnonzero([c not in first for c in lab])
    return a, b


def hybrid_rows(blocks: dict, labels, rows: dict) -> dict:
    """Leave-one-out through the index's query path for each named family set (with re-ranking unless 'no rerank')."""
    out = {}
    for name, (fams, rr) in rows.items():
        r = Retriever({f: blocks[f] for f in fams}, QueryConfig())
        out[name] = stats(r.leave_one_out(rerank=rr), labels)
    return out


def ft_curve(X: np.ndarray, labels, k_max: int, width: int = NH) -> list[float]:
    """FT of the concatenated first K template blocks, K = 1 … k_max."""
    return [stats(distance_matrix(X[:, :width * k]), labels)["FT"] for k in range(1, k_max + 1)]


# ------------------------------------------------------------------ 1. the sphere energies
FINE_LEVEL, FINE_DEGREES = 4, 16  # 2562 vertices, 256 harmonics: do degrees past 9 help?


def fine_variants(raw: np.ndarray) -> dict[str, tuple[np.ndarray, str]]:
    """The default energies (7 shells, sqrt, L1) on the level-4 icosphere, for L = 10, 13, 16."""
    _, W, _ = inv.sphere_harmonics(FINE_LEVEL, FINE_DEGREES)
    radii = np.asarray(inv.RADII)
    n = raw.shape[0]
    F = raw.reshape(n, len(radii), W.shape[0]) / radii[None, :, None]
    E = inv.degree_energies(np.einsum("nsm,mk->nsk", F, W), FINE_DEGREES)
    return {f"level-{FINE_LEVEL} icosphere ({W.shape[0]} vertices), L = {L}, 7 shells, sqrt, cityblock":
            (np.sqrt(E[:, :, :L]).reshape(n, -1), "cityblock") for L in (10, 13, FINE_DEGREES)}


def held_out_variant(V: dict, labels, halves) -> list[dict]:
    """Each fold: the energy variant with the best FT on one class half, scored on the other (no peeking)."""
    lab = np.asarray(labels)
    out = []
    for fold, (a, b) in enumerate((halves, halves[::-1]), start=1):
        cand = {k: v for k, v in V.items() if "energies" in k}
        ft_a = {k: stats(distance_matrix(X[a], metric=mt), lab[a].tolist())["FT"] for k, (X, mt) in cand.items()}
        best = max(ft_a, key=ft_a.get)

        def ev(k, b=b):
            return stats(distance_matrix(V[k][0][b], metric=V[k][1]), lab[b].tolist())

        sphere = next(k for k in V if k.startswith("PCA-aligned bundled sphere"))
        out.append({"fold": fold, "chosen": best, "chosen_on_selection_half": ft_a[best], "chosen_evaluated": ev(best),
                    "library_evaluated": ev(LIBRARY_VARIANT), "pca_sphere_evaluated": ev(sphere)})
    return out


def energy_variants(raw: np.ndarray, pca: dict) -> dict[str, tuple[np.ndarray, str]]:
    """Each variant's descriptors and metric, from f̂ on the shells (n, shells · icosphere vertices)."""
    _, W, _ = inv.sphere_harmonics()
    radii = np.asarray(inv.RADII)
    n, m = raw.shape[0], W.shape[0]
    F = raw.reshape(n, len(radii), m)
    C = np.einsum("nsm,mk->nsk", F / radii[None, :, None], W)
    E = inv.degree_energies(C)  # (n, shells, L)
    one = list(inv.RADII).index(1.0)
    tr = {"plain": lambda e: e, "sqrt": np.sqrt, "log": lambda e: np.log(e + 1e-12)}
    V: dict[str, tuple[np.ndarray, str]] = {
        f"PCA-aligned bundled sphere template, N = {NH} (the paper's)": (pca["sphere"], "euclidean"),
        f"PCA-aligned {m}-vertex icosphere, N = {NH}": (pca["icosphere"], "euclidean"),
        f"no PCA: icosphere coefficients, N = {NH}, r = 1": (C[:, one, :NH], "euclidean"),
        f"no PCA: icosphere coefficients, N = {C.shape[2]}, r = 1": (C[:, one, :], "euclidean"),
    }
    for t in ("plain", "sqrt", "log"):
        for metric in ("euclidean", "cityblock"):
            V[f"energies L = 10, r = 1, {t}, {metric}"] = (tr[t](E[:, one]), metric)
    for t in ("plain", "sqrt", "log"):
        for metric in ("euclidean", "cityblock"):
            V[f"energies L = 10, 7 shells, {t}, {metric}"] = (tr[t](E).reshape(n, -1), metric)
    for L in (4, 6, 8):
        V[f"energies L = {L}, 7 shells, sqrt, cityblock"] = (np.sqrt(E[:, :, :L]).reshape(n, -1), "cityblock")
    V["energies l = 1 … 9 (no l = 0), 7 shells, sqrt, cityblock"] = (np.sqrt(E[:, :, 1:]).reshape(n, -1), "cityblock")
    G = np.einsum("nsm,mk->nsk", F, W)  # f̂ itself, not divided by r
    V["energies of f̂ (not f̂ / r), 7 shells, sqrt, cityblock"] = (np.sqrt(inv.degree_energies(G)).reshape(n, -1),
                                                                   "cityblock")
    for drop in (0, len(radii) - 1):
        keep = [i for i in range(len(radii)) if i != drop]
        V[f"energies L = 10, shells without r = {radii[drop]:g}, sqrt, cityblock"] = (
            np.sqrt(E[:, keep]).reshape(n, -1), "cityblock")
    return V


def rotation_check(paths, labels, n_models: int, n_rot: int, seed: int) -> dict:
    """Relative change (2-norm) under random rotations, for models of ``n_models`` different classes: of the
    energies ‖c_l‖ themselves, of the library's block (their square roots) and of the plain icosphere
    coefficients without PCA (r = 1)."""
    from scipy.spatial.transform import Rotation

    from template_descriptor.io import load_mesh
    from template_descriptor.mesh import Mesh

    energy, raw_block = EnergyBlock(), ShellValues()
    _, W, _ = inv.sphere_harmonics()
    radii = np.asarray(inv.RADII)
    one = list(inv.RADII).index(1.0)

    def three(M):
        (blk, raw), _ = describe_model(M, [energy, raw_block])
        C = raw.reshape(len(radii), W.shape[0]) / radii[:, None] @ W
        return inv.degree_energies(C).ravel(), blk, C[one]

    rng = np.random.default_rng(seed)
    classes = list(dict.fromkeys(labels))
    picked = [labels.index(classes[i]) for i in rng.choice(len(classes), n_models, replace=False)]
    rel: dict[str, list[float]] = {"energies": [], "block": [], "plain coefficients": []}
    for i in picked:
        M = load_mesh(paths[i])
        ref = three(M)
        for R in Rotation.random(n_rot, random_state=rng).as_matrix():
            for key, v, v0 in zip(rel, three(Mesh(M.vertices @ R.T, M.faces, M.name)), ref):
                rel[key].append(float(np.linalg.norm(v - v0) / np.linalg.norm(v0)))
    q = lambda v: {"median": float(np.median(v)), "max": float(np.max(v))}  # noqa: E731
    return {"models": [f"{Path(paths[i]).stem} ({labels[i]})" for i in picked], "rotations": n_rot,
            **{k: q(v) for k, v in rel.items()}}


# ------------------------------------------------------------------ 3. template selection
def select(paths, labels, args, prefix) -> tuple[dict, list[Template]]:
    sel = select_templates(paths, K_MAX, labels, n_jobs=args.workers, cache_dir=args.cache, verbose=False,
                           prefix=prefix)
    rec = {"criterion": sel.criterion, "seconds": round(sel.seconds, 1), "values": [round(v, 4) for v in sel.values],
           "sources": [(i["source"], i["selection"]["source_class"]) for i in sel.infos],
           "skipped": [s[0] for s in sel.skipped]}
    return rec, sel.templates


def evaluate(templates: list[Template], paths, labels, bundled: np.ndarray, peers: dict, args, desc) -> dict:
    blocks = [TemplateBlock(T) for T in templates]
    X = np.hstack(describe(paths, blocks, args, desc))
    fams = {"shape-dna": peers["shape-dna"], "d2": peers["d2"]}
    hyb = {}
    for name, T in ((f"bundled {NB}", bundled), (f"selected {NB}", X[:, :NH * NB]), (f"selected {K_MAX}", X)):
        hyb[name] = hybrid_rows({"template": T, **fams}, labels, {"r": (("template", "shape-dna", "d2"), True)})["r"]
    return {"ft": ft_curve(X, labels, len(templates)), "hybrid+rerank": hyb}


def cold_selection(col: dict, args) -> dict:
    """Wall time of both selections on the first Watertight half with no cache (every model described afresh)."""
    rows = col["halves"][0]
    paths = [col["paths"][i] for i in rows]
    labels = [col["labels"][i] for i in rows]
    out = {"models": len(paths)}
    for kind, L in (("supervised", labels), ("unsupervised", None)):
        say(f"cold {kind} selection on {len(paths)} models, no cache")
        sel = select_templates(paths, K_MAX, L, n_jobs=args.workers, cache_dir=None, verbose=False, prefix="cold")
        out[kind] = round(sel.seconds, 1)
    return out


def selection_study(cols: dict, args) -> dict:
    out: dict = {"folds": [], "cross": []}
    for cname, c in cols.items():
        lab = np.asarray(c["labels"])
        h1, h2 = c["halves"]
        for fold, (sel_rows, ev_rows) in enumerate(((h1, h2), (h2, h1))):
            sp = [c["paths"][i] for i in sel_rows]
            ep = [c["paths"][i] for i in ev_rows]
            elab = lab[ev_rows].tolist()
            bundled = c["bundled"][ev_rows]
            peers = {f: c[f][ev_rows] for f in ("shape-dna", "d2")}
            sel_bundled = c["bundled"][sel_rows]
            order, _ = greedy_first_tier([squared_distances(sel_bundled[:, NH * b:NH * (b + 1)]) for b in range(NB)],
                                         lab[sel_rows].tolist(), NB)
            reordered = np.hstack([bundled[:, NH * b:NH * (b + 1)] for b in order])
            rec = {"collection": cname, "fold": fold + 1, "selected_on": sorted(set(lab[sel_rows])),
                   "evaluated_on": sorted(set(elab)), "bundled": ft_curve(bundled, elab, NB),
                   "bundled, greedy order": ft_curve(reordered, elab, NB),
                   "bundled sources evaluated": [f"{t} ({cls})" for t, cls in c["bundled_sources"].items()
                                                 if cls in set(elab)],
                   "bundled order": [HYBRID_TEMPLATES[b] for b in order]}
            for kind, L in (("supervised", lab[sel_rows].tolist()), ("unsupervised", None)):
                say(f"{cname} fold {fold + 1}: {kind} selection on {len(sp)} models")
                srec, T = select(sp, L, args, f"{cname[0]}{fold + 1}{kind[0]}")
                say(f"  {srec['seconds']} s; evaluating on {len(ep)} models")
                rec[kind] = {**srec, **evaluate(T, ep, elab, bundled, peers, args, f"{cname} fold {fold + 1} {kind}")}
            out["folds"].append(rec)
    names = list(cols)
    for a, b in ((names[0], names[1]), (names[1], names[0])):
        A, B = cols[a], cols[b]
        rec = {"selected_on": a, "evaluated_on": b, "bundled": ft_curve(B["bundled"], B["labels"], NB),
               "shared classes": sorted(set(A["labels"]) & set(B["labels"]))}
        for kind, L in (("supervised", A["labels"]), ("unsupervised", None)):
            say(f"{kind} selection on all of {a}")
            srec, T = select(A["paths"], L, args, f"x{a[0]}{kind[0]}")
            say(f"  {srec['seconds']} s; evaluating on {b}")
            rec[kind] = {**srec, **evaluate(T, B["paths"], B["labels"], B["bundled"],
                                            {f: B[f] for f in ("shape-dna", "d2")}, args, f"{a}->{b} {kind}")}
        out["cross"].append(rec)
    return out


# ------------------------------------------------------------------ the report
def _fmt(v) -> str:
    return "" if v is None else f"{v:.1f}"


def write_md(res: dict, path: Path) -> None:
    L = ["# Templates chosen for the collection, and the rotation-invariant sphere family", "",
         f"Written by `{res['command']}` on {res['date']} ({res['machine']}; {res['seconds']:.0f} s in all).  "
         "Leave-one-out over each collection (its models as the defaults describe them, `repair=\"auto\"`); "
         "NN, FT, ST, DCG in percent.  Class split: the classes of each collection in two halves at random "
         f"(seed {res['seed']}); every half-row is leave-one-out within the half.", ""]
    names = list(res["collections"])
    n_ico = inv.sphere_harmonics()[0].shape[0]
    L += ["## 1. The sphere energies (no PCA) against the PCA-aligned sphere descriptors", "",
          f"Energies ‖c_l‖ of g = f̂ / r in each degree l of the level-{inv.LEVEL} icosphere ({n_ico} vertices; "
          f"degrees 0…{inv.DEGREES - 1}, {inv.DEGREES ** 2} harmonics); f = |p| carried by mean value onto "
          f"{len(res['radii'])} concentric icospheres of radii "
          f"{', '.join(f'{r:g}' for r in res['radii'])} (units of the model's RMS radius) around the model, "
          "centred and scaled but not rotated.  **Bold**: the library's `energy` family "
          f"(`EnergyBlock`: {len(res['radii'])} shells, square roots of the norms, L1 distance).  The library's "
          "variant was fixed in exploratory runs before this table, so this table is exploratory too: the "
          "held-out check below picks the variant on one class half and scores it on the other.", "",
          "| variant | " + " | ".join(f"{c} NN | {c} FT" for c in names) + " |",
          "|---|" + "---:|---:|" * len(names)]
    first = res["collections"][names[0]]["energy_variants"]
    for v in first:
        bold = v == LIBRARY_VARIANT
        cells = []
        for c in names:
            s = res["collections"][c]["energy_variants"][v]
            cells += [f"{s['NN']:.1f}", f"{s['FT']:.1f}"]
        if bold:
            v, cells = f"**{v}**", [f"**{x}**" for x in cells]
        L.append(f"| {v} | " + " | ".join(cells) + " |")
    for c in names:
        lib = res["collections"][c]["energy_library_vs_variant"]
        L.append("")
        L.append(f"{c}: the library block against the bold variant computed here: max abs difference {lib:.1e}.")
    L += ["", "Held out: in each fold the energy variant (any row above whose name starts with \"energies\") with "
          "the best FT on the selection half of the classes, scored on the other half, next to the library's "
          "variant and the PCA-aligned sphere template on that half:", "",
          "| collection | fold | chosen on the selection half | its FT there | evaluated NN | evaluated FT | "
          "library NN | library FT | PCA sphere NN | PCA sphere FT |",
          "|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for c in names:
        for h in res["collections"][c]["energy_held_out"]:
            e, lib, sph = h["chosen_evaluated"], h["library_evaluated"], h["pca_sphere_evaluated"]
            L.append(f"| {c} | {h['fold']} | {h['chosen']} | {h['chosen_on_selection_half']:.1f} | {e['NN']:.1f} | "
                     f"{e['FT']:.1f} | {lib['NN']:.1f} | {lib['FT']:.1f} | {sph['NN']:.1f} | {sph['FT']:.1f} |")
    L += ["", "Other invariant constructions tried, on general templates.  A general template has no degree "
          "clusters (its eigenvalues are simple), so no energy is rotation-invariant there; the most one can "
          "drop is the sign of each coefficient, which does not undo a rotation or a PCA axis flip (a flip "
          "reflects the model, which changes f̂ on a non-symmetric template):", "",
          "| descriptor | " + " | ".join(f"{c} NN | {c} FT" for c in names) + " |",
          "|---|" + "---:|---:|" * len(names)]
    for v in res["collections"][names[0]]["general_templates"]:
        cells = []
        for c in names:
            g = res["collections"][c]["general_templates"][v]
            cells += [f"{g['NN']:.1f}", f"{g['FT']:.1f}"]
        L.append(f"| {v} | " + " | ".join(cells) + " |")
    rc = res["rotation"]
    L += ["", f"**Rotation invariance** ({len(rc['models'])} Watertight models of different classes, "
          f"{', '.join(rc['models'])}; {rc['rotations']} random rotations each; relative 2-norm change against "
          "the model as it is, no PCA anywhere): the energies ‖c_l‖ (all shells) median "
          f"{100 * rc['energies']['median']:.3f} %, max {100 * rc['energies']['max']:.3f} %; the library's block "
          f"(their square roots) median {100 * rc['block']['median']:.3f} %, max {100 * rc['block']['max']:.3f} %; "
          f"the plain icosphere coefficients (r = 1, {inv.DEGREES ** 2} coefficients) median "
          f"{100 * rc['plain coefficients']['median']:.1f} %, max {100 * rc['plain coefficients']['max']:.1f} %.", ""]
    L += ["## 2. The energies as a fourth family (hybrid with re-ranking, the index's query path)", "",
          "| collection | classes | family set | NN | FT | ST | DCG |", "|---|---|---|---:|---:|---:|---:|"]
    for c in names:
        for part, rows in res["collections"][c]["hybrid"].items():
            for name, s in rows.items():
                L.append(f"| {c} | {part} | {name} | " + " | ".join(f"{s[k]:.1f}" for k in STATS) + " |")
    L += ["", res["hybrid_verdict"], ""]
    L += ["## 3. Template selection", "",
          f"FT of the concatenated template descriptor of the first K templates (N = {NH} each), on the half of "
          "the classes the templates were **not** selected on.  Supervised: greedy forward selection on "
          f"leave-one-out FT among {CANDIDATES_PER_CLASS} medoids per class (Shape-DNA + D2 space); "
          "unsupervised: greedy k-medoids coverage in the same space (`template select`).  Bundled: the "
          f"{NB} templates in their order ({', '.join(HYBRID_TEMPLATES)}), and in the greedy order chosen on the "
          "selection half.  The bundled set is not held out: five of its templates were made from Watertight "
          "models and the set was chosen on all of Watertight (Table 3's best row), which favours it, not "
          "selection, on Watertight's folds; the bundled sources that fall in each evaluated half are listed "
          "after the table.", ""]
    head = "| collection | fold: evaluated on | templates | " + " | ".join(f"K={k}" for k in range(1, K_MAX + 1)) + " |"
    L += [head, "|---|---|---|" + "---:|" * K_MAX]

    def curve(v):
        return " | ".join(_fmt(v[k]) if k < len(v) else "" for k in range(K_MAX))

    for f in res["selection"]["folds"]:
        where = f"{f['fold']}: {', '.join(f['evaluated_on'])}"
        for kind in ("bundled", "bundled, greedy order"):
            L.append(f"| {f['collection']} | {where} | {kind} | {curve(f[kind])} |")
        for kind in ("supervised", "unsupervised"):
            L.append(f"| {f['collection']} | {where} | selected, {kind} | {curve(f[kind]['ft'])} |")
    L += [""] + [f"{f['collection']} fold {f['fold']}: bundled templates made from models of the evaluated classes: "
                 f"{', '.join(f['bundled sources evaluated']) or 'none'}." for f in res["selection"]["folds"]]
    L += ["", "Across collections (selected on all of one, evaluated on all of the other; classes shared by the two "
          "collections: " + ", ".join(res["selection"]["cross"][0]["shared classes"]) + "):", "",
          "| selected on → evaluated on | templates | " + " | ".join(f"K={k}" for k in range(1, K_MAX + 1)) + " |",
          "|---|---|" + "---:|" * K_MAX]
    for x in res["selection"]["cross"]:
        where = f"{x['selected_on']} → {x['evaluated_on']}"
        L.append(f"| {where} | bundled | {curve(x['bundled'])} |")
        for kind in ("supervised", "unsupervised"):
            L.append(f"| {where} | selected, {kind} | {curve(x[kind]['ft'])} |")
    L += ["", "The same templates as the hybrid's template family (hybrid with re-ranking, FT, on the evaluation "
          "side):", "",
          f"| collection | fold | bundled {NB} | supervised {NB} | supervised {K_MAX} | unsupervised {NB} | "
          f"unsupervised {K_MAX} |", "|---|---|---:|---:|---:|---:|---:|"]
    for f in res["selection"]["folds"] + res["selection"]["cross"]:
        c = f.get("collection", f"{f['selected_on']} → {f['evaluated_on']}")
        fold = f.get("fold", "all")
        s, u = f["supervised"]["hybrid+rerank"], f["unsupervised"]["hybrid+rerank"]
        b, sn, sk = f"bundled {NB}", f"selected {NB}", f"selected {K_MAX}"
        L.append(f"| {c} | {fold} | {s[b]['FT']:.1f} | {s[sn]['FT']:.1f} | {s[sk]['FT']:.1f} | {u[sn]['FT']:.1f} | "
                 f"{u[sk]['FT']:.1f} |")
    L += ["", f"Selection runs (K = {K_MAX}; seconds of `select_templates` with the cache as this run found it: the "
          "Shape-DNA and D2 descriptors of every model made in part 1, a candidate template's descriptors cached "
          "after a first run of this script; the cold times follow):", "",
          "| selected on | criterion | seconds | sources (class) |", "|---|---|---:|---|"]
    for f in res["selection"]["folds"] + res["selection"]["cross"]:
        where = (f"{f['collection']} fold {f['fold']}" if "fold" in f else f"all of {f['selected_on']}")
        for kind in ("supervised", "unsupervised"):
            r = f[kind]
            src = ", ".join(f"{Path(s).stem} ({c})" if c else Path(s).stem for s, c in r["sources"])
            L.append(f"| {where} | {r['criterion']} | {r['seconds']:.0f} | {src} |")
    cs = res["cold_selection"]
    L += ["", f"Cold (no cache, {res['machine']}), on the {cs['models']} models of Watertight's first half, K = "
          f"{K_MAX}: supervised {cs['supervised']:.0f} s, unsupervised {cs['unsupervised']:.0f} s (describing "
          "included: Shape-DNA and D2 of every model, and for the supervised criterion every model on every "
          "candidate).  The warm times above depend on what the cache held when each ran (a candidate made in "
          "a fold is reused, by content, in the cross-collection runs).", ""]
    L += ["", res["selection_verdict"], ""]
    path.write_text("\n".join(L) + "\n")


def verdicts(res: dict) -> None:
    names = list(res["collections"])
    wins = []
    for c in names:
        h = res["collections"][c]["hybrid"]
        for part in [p for p in h if p != "all classes"]:
            d = h[part]["hybrid+rerank + energy"]["FT"] - h[part]["hybrid+rerank (default)"]["FT"]
            wins.append((c, part, d))
    ok = all(d > 0 for _, _, d in wins)
    res["hybrid_verdict"] = (
        "Adding the energies changes FT of the hybrid with re-ranking by "
        + ", ".join(f"{d:+.1f} ({c}, {p})" for c, p, d in wins) + " on the class halves: "
        + ("it helps in every half of both collections." if ok else "it does not help in every half."))
    res["energy_in_every_half"] = ok
    lines, beats = [], {}
    for kind in ("supervised", "unsupervised"):
        for ref in ("bundled", "bundled, greedy order"):
            gaps = [[round(f[kind]["ft"][k] - f[ref][k], 1) for k in range(NB)]
                    for f in res["selection"]["folds"] if f["collection"] == names[0]]
            same_k = [k + 1 for k in range(NB) if all(g[k] >= 3 for g in gaps)]
            beats[(kind, ref)] = all(g[NB - 1] >= 3 for g in gaps)
            lines.append(f"- {kind} selection minus {ref}, FT at the same K (K = 1…{NB}): "
                         + "; ".join(f"fold {i + 1}: {g}" for i, g in enumerate(gaps))
                         + f".  At K = {NB}, fixed before the run (the bundled set's size): "
                         + ("**at least 3 points in both folds**" if beats[(kind, ref)]
                            else "not 3 points in both folds")
                         + ("; K with at least 3 in both folds: " + ", ".join(map(str, same_k)) if same_k else
                            "; no K gains 3 points in both folds") + ".")
    res["selection_beats_bundled_by_3"] = beats[("supervised", "bundled")] or beats[("unsupervised", "bundled")]
    res["selection_verdict"] = "\n".join([f"On {names[0]}:", ""] + lines)


def main(argv=None) -> None:
    global K_MAX
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--watertight", default="../shared/data/watertight")
    ap.add_argument("--shapedb", default="../shared/data/shapedb-dev")
    ap.add_argument("--out", default="results/templates.md")
    ap.add_argument("--cache", default=".cache/templates")
    ap.add_argument("--clean-cache", action="store_true")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--k", type=int, default=K_MAX, help="templates selected (K = 1 … k are reported)")
    ap.add_argument("--per-class", type=int, default=None, help="the first N models of each class only (smoke runs)")
    args = ap.parse_args(argv)
    K_MAX = args.k
    if K_MAX < NB:
        ap.error(f"--k must be at least {NB} (the bundled templates it is compared with)")
    inv.sphere_harmonics(FINE_LEVEL, FINE_DEGREES)  # the fine variants' cluster check, before hours of describing
    t0 = time.perf_counter()
    if args.clean_cache and os.path.isdir(args.cache):
        shutil.rmtree(args.cache)
    sphere = Template.load("sphere")
    ico = Template(icosphere(inv.LEVEL), "icosphere642")
    bundled = [Template.load(n) for n in HYBRID_TEMPLATES]
    blocks = [*(TemplateBlock(T) for T in bundled), TemplateBlock(ico),
              ShapeDNABlock(param("n_eigenvalues").default),
              D2Block(param("d2_bins").default),
              EnergyBlock(), ShellValues(), ShellValues(level=FINE_LEVEL)]
    assert bundled[0].name == sphere.name
    res: dict = {"command": "python " + " ".join([sys.argv[0], *(argv or sys.argv[1:])]),
                 "date": datetime.now().strftime("%Y-%m-%d %H:%M"), "seed": args.seed, "radii": list(inv.RADII),
                 "machine": f"{os.cpu_count()} CPUs, Python {platform.python_version()}, {args.workers} workers",
                 "collections": {}}
    cols = {}
    for cname, root in (("Watertight", args.watertight), ("shapedb-dev", args.shapedb)):
        ds = Dataset.from_folder(root)
        if args.per_class:
            seen: dict = {}
            ds = ds.subset([i for i, c in enumerate(ds.labels) if seen.setdefault(c, []).append(i) or
                            len(seen[c]) <= args.per_class])
        labels = list(ds.labels)
        say(f"{cname}: describing {len(ds)} models ({len(set(labels))} classes)")
        t = time.perf_counter()
        out = describe([str(p) for p in ds.paths], blocks, args, cname)
        say(f"  {time.perf_counter() - t:.0f} s")
        X = {"bundled": np.hstack(out[:NB]), "icosphere": out[NB], "shape-dna": out[NB + 1], "d2": out[NB + 2],
             "energy": out[NB + 3], "raw": out[NB + 4], "raw-fine": out[NB + 5]}
        halves = class_halves(labels, args.seed)
        by_stem = {Path(p).name: c for p, c in zip(ds.paths, labels)}
        sources = {T.name: by_stem.get(str(T.info.get("source"))) for T in bundled}
        cols[cname] = {"paths": [str(p) for p in ds.paths], "labels": labels, "halves": halves,
                       "bundled_sources": {t: c for t, c in sources.items() if c}, **X}
        V = {**energy_variants(X["raw"], {"sphere": out[0], "icosphere": X["icosphere"]}),
             **fine_variants(X["raw-fine"])}
        rec = {"models": len(ds), "classes": len(set(labels)),
               "energy_variants": {k: stats(distance_matrix(Xv, metric=mt), labels) for k, (Xv, mt) in V.items()},
               "energy_held_out": held_out_variant(V, labels, halves)}
        n, m = len(ds), inv.sphere_harmonics()[0].shape[0]
        R = X["raw"].reshape(n, len(inv.RADII), m) / np.asarray(inv.RADII)[None, :, None]
        mine = np.sqrt(inv.degree_energies(R @ inv.sphere_harmonics()[1])).reshape(n, -1)
        rec["energy_library_vs_variant"] = float(np.abs(mine - X["energy"]).max())
        B = X["bundled"]
        rec["general_templates"] = {
            f"{NB} bundled templates, coefficients c_i (PCA-aligned; the paper's combined descriptor)":
                stats(distance_matrix(B), labels),
            f"{NB} bundled templates, |c_i| (PCA-aligned, signs dropped)":
                stats(distance_matrix(np.abs(B)), labels),
            f"{NB} bundled templates, |c_i| with c_1 (the mean) kept signed":
                stats(distance_matrix(np.where(np.arange(B.shape[1]) % NH == 0, B, np.abs(B))), labels)}
        fam = {"template": X["bundled"], "shape-dna": X["shape-dna"], "d2": X["d2"], "energy": X["energy"]}
        sets = {"hybrid+rerank (default)": (("template", "shape-dna", "d2"), True),
                "hybrid+rerank + energy": (("template", "shape-dna", "d2", "energy"), True),
                "hybrid+rerank, energy for template": (("energy", "shape-dna", "d2"), True),
                "hybrid (no rerank)": (("template", "shape-dna", "d2"), False),
                "hybrid + energy (no rerank)": (("template", "shape-dna", "d2", "energy"), False)}
        rec["hybrid"] = {}
        for part, rows in (("all classes", np.arange(n)), ("half 1", halves[0]), ("half 2", halves[1])):
            rec["hybrid"][part] = hybrid_rows({f: v[rows] for f, v in fam.items()},
                                              [labels[i] for i in rows], sets)
        rec["halves"] = [sorted({labels[i] for i in h}) for h in halves]
        res["collections"][cname] = rec
        say(f"  energy rows and hybrids done; hybrid+rerank {rec['hybrid']['all classes']}")
    say("rotation check")
    res["rotation"] = rotation_check(cols["Watertight"]["paths"], cols["Watertight"]["labels"], 5, 20, args.seed)
    res["selection"] = selection_study(cols, args)
    res["cold_selection"] = cold_selection(cols["Watertight"], args)
    res["seconds"] = time.perf_counter() - t0
    verdicts(res)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(res, indent=1, default=str) + "\n")
    write_md(res, out)
    say(f"wrote {out} and {out.with_suffix('.json')}")


if __name__ == "__main__":
    main()
