#!/usr/bin/env python
"""Which holed surfaces' peers should take the remesh: the rule of ``repair.modelled_holes`` against others.

A *holed surface* (``repair.holed_surface``) has its holes filled for the template family; its peers
(Shape-DNA, D2) take the filled surface, or, where its holes look modelled (``repair.modelled_holes``), the
watertight remesh as a soup's do.  This script measures that line on one collection with classes::

    python scripts/modelled_holes_study.py ../shared/data/shapedb-dev --cache /tmp/cache-rev5 \\
        --stats holed=/tmp/holed-wt --stats holed-arap=/tmp/holed-arap --out results/modelled_holes.md

1. Every model is described with the index defaults (the cache of ``scripts/holed_study.py`` serves).
2. The *candidates* are the models that are open, edge-manifold and capped at most ``HOLE_CAP_AREA`` after
   ``basic`` (holed surfaces by their caps, before the one-piece rule).  Each is described three ways, all
   families: as a holed surface with the peers on the filled surface, the same with the peers on the remesh,
   and as a soup (remeshed for every family).
3. Each rule -- which candidates are holed surfaces, and of those, whose peers take the remesh -- gives a
   matrix (the candidates' rows of the chosen treatment, everyone else's as described), scored leave-one-out
   through the query path (``search.Retriever``): each family alone and the fused hybrid, re-ranked.
4. The hole statistics each rule reads (largest cap over the area, the loops' length-weighted isoperimetric
   quotient 4π·cap / perimeter², the open pieces' share, faces) are listed per candidate, and summarised for
   the ``--stats`` collections (holed scans: what a rule must leave alone).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from template_descriptor import TemplateDescriptor, pipeline
from template_descriptor import repair as rp
from template_descriptor.datasets import Dataset
from template_descriptor.io import load_mesh
from template_descriptor.mesh import connected_components, edge_manifold_report, face_areas
from template_descriptor.params import INDEX_DEFAULTS
from template_descriptor.retrieval import retrieval_stats
from template_descriptor.search import QueryConfig, Retriever

FAMILIES = ("template", "shape-dna", "d2")
PEERS = ("shape-dna", "d2")


def hole_stats(path: Path) -> dict | None:
    """The statistics of the rules for one model after ``basic``; None unless it is a candidate."""
    R, _ = rp.repair(load_mesh(path), "basic")
    V, F = R.vertices, R.faces
    rep = edge_manifold_report(F)
    if rep["nonmanifold_edges"] or not rep["boundary_edges"]:
        return None
    B = rp._boundary_edges(F, V.shape[0])
    cap, length = rp._loops(V, F, B)
    area = float(face_areas(V, F).sum())
    if cap.sum() > rp.HOLE_CAP_AREA * area:
        return None
    comp = connected_components(F, V.shape[0])
    piece = np.bincount(comp[F[:, 0]], weights=face_areas(V, F))[np.unique(comp[B[:, 0]])]
    return {"faces": int(F.shape[0]), "loops": int(cap.size), "caps": float(cap.sum() / area),
            "largest_cap": float(cap.max() / area), "shape": float((4 * np.pi * cap / length).sum() / length.sum()),
            "share": float(piece.max() / piece.sum())}


def treated(path: Path, blocks, holed: bool, peers_remeshed: bool) -> np.ndarray:
    """One model's row, its hole decisions forced."""
    saved = rp.holed_surface, rp.modelled_holes
    rp.holed_surface = lambda V, F: holed
    rp.modelled_holes = lambda V, F: peers_remeshed
    try:
        vals, _ = pipeline.describe_model(path, blocks, "auto")
    finally:
        rp.holed_surface, rp.modelled_holes = saved
    return np.concatenate(vals)


def score(X: np.ndarray, cols: dict, labels: list[str]) -> dict:
    out = {}
    for name, fams, rerank in [(f, (f,), False) for f in FAMILIES] + [("hybrid+rerank", FAMILIES, True)]:
        s = retrieval_stats(Retriever({f: X[:, cols[f]] for f in fams}, QueryConfig()).leave_one_out(rerank=rerank),
                            labels)
        out[name] = (float(s["NN"]), float(s["FT"]))
    return out


#: The rules compared: (name, which candidates are holed surfaces, whose peers take the remesh).
RULES = [
    ("every candidate a soup (remeshed)", lambda s: False, lambda s: False),
    ("one-piece rule, peers on the filled surface (revision 4)", lambda s: s["share"] >= rp.HOLED_MAIN_PIECE,
     lambda s: False),
    ("one-piece rule, every holed surface's peers remeshed", lambda s: s["share"] >= rp.HOLED_MAIN_PIECE,
     lambda s: True),
    ("one-piece rule, peers remeshed below 5,000 faces", lambda s: s["share"] >= rp.HOLED_MAIN_PIECE,
     lambda s: s["faces"] < 5000),
    ("one-piece rule, peers remeshed at 3 loops or fewer", lambda s: s["share"] >= rp.HOLED_MAIN_PIECE,
     lambda s: s["loops"] <= 3),
    ("one-piece rule, peers remeshed for an opening or slits (no round rule)",
     lambda s: s["share"] >= rp.HOLED_MAIN_PIECE,
     lambda s: s["largest_cap"] > rp.OPENING_CAP or s["shape"] < rp.SLIT_SHAPE),
    ("one-piece rule, peers remeshed for modelled holes (revision 5)", lambda s: s["share"] >= rp.HOLED_MAIN_PIECE,
     lambda s: s["largest_cap"] > rp.OPENING_CAP or not rp.SLIT_SHAPE <= s["shape"] <= rp.ROUND_SHAPE),
    ("no one-piece rule, peers on the filled surface", lambda s: True, lambda s: False),
    ("no one-piece rule, peers remeshed for modelled holes", lambda s: True,
     lambda s: s["largest_cap"] > rp.OPENING_CAP or not rp.SLIT_SHAPE <= s["shape"] <= rp.ROUND_SHAPE),
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collection", help="a folder of meshes with its .cla (the one scored)")
    ap.add_argument("--cache", default=None, help="descriptor cache of the defaults (default: none)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--stats", action="append", default=[], help="NAME=FOLDER: summarise its hole statistics")
    ap.add_argument("--out", default=None, help="Markdown file to write (default: print)")
    args = ap.parse_args(argv)
    ds = Dataset.from_folder(args.collection)
    est = TemplateDescriptor(**INDEX_DEFAULTS, n_jobs=args.workers, verbose=False)
    res = est.describe_batch(list(ds.paths), cache_dir=args.cache)
    names = list(res.names)
    path = dict(zip(ds.names, ds.paths))
    labels = [dict(zip(ds.names, ds.labels))[n] for n in names]
    cols = est.family_slices()
    blocks = est.blocks()
    stats = {n: s for n in names if (s := hole_stats(path[n])) is not None}
    print(f"{len(stats)} candidates", file=sys.stderr)
    rows = {n: {"filled": treated(path[n], blocks, True, False), "peers remeshed": treated(path[n], blocks, True, True),
                "soup": treated(path[n], blocks, False, False)} for n in stats}
    X0 = res.descriptors
    L = [f"# Modelled holes: which holed surfaces' peers take the remesh ({Path(args.collection).name})", "",
         "Produced by `python scripts/modelled_holes_study.py " + " ".join(argv if argv is not None else sys.argv[1:])
         + f"`. {len(stats)} candidates (open, edge-manifold, caps at most {rp.HOLE_CAP_AREA} of the area after "
         "`basic`), each described as a holed surface (peers on the filled surface, or on the remesh) or as a soup; "
         "leave-one-out NN / FT through the query path.", "",
         "| rule | holed | peers remeshed | template | Shape-DNA | D2 | hybrid+rerank |",
         "|---|---:|---:|---|---|---|---|"]
    for title, is_holed, remeshed in RULES:
        X = X0.copy()
        n_holed = n_peers = 0
        for n, s in stats.items():
            i = names.index(n)
            if not is_holed(s):
                X[i] = rows[n]["soup"]
                continue
            n_holed += 1
            n_peers += bool(remeshed(s))
            X[i] = rows[n]["peers remeshed" if remeshed(s) else "filled"]
        sc = score(X, cols, labels)
        cells = " | ".join(f"{sc[f][0]:.1f} / {sc[f][1]:.1f}" for f in (*FAMILIES, "hybrid+rerank"))
        L.append(f"| {title} | {n_holed} | {n_peers} | {cells} |")
        print(title, sc["hybrid+rerank"], file=sys.stderr)
    L += ["", "Per candidate (the statistics the rules read):", "",
          "| model | class | faces | loops | Σ cap / area | largest cap / area | shape quotient | open piece share |",
          "|---|---|---:|---:|---:|---:|---:|---:|"]
    for n, s in sorted(stats.items(), key=lambda kv: kv[1]["shape"]):
        L.append(f"| {n} | {labels[names.index(n)]} | {s['faces']} | {s['loops']} | {s['caps']:.4f} | "
                 f"{s['largest_cap']:.4f} | {s['shape']:.3f} | {s['share']:.2f} |")
    for spec in args.stats:
        name, _, folder = spec.partition("=")
        found = [s for p in Dataset.from_folder(folder).paths if (s := hole_stats(p)) is not None]
        q = {k: np.quantile([s[k] for s in found], [0, 0.05, 0.5, 0.95, 1]) for k in ("largest_cap", "shape")}
        modelled = sum(s["largest_cap"] > rp.OPENING_CAP or not rp.SLIT_SHAPE <= s["shape"] <= rp.ROUND_SHAPE
                       for s in found)
        L += ["", f"{name} ({folder}): {len(found)} candidates; largest cap / area quantiles 0/5/50/95/100 %: "
              + " / ".join(f"{v:.3f}" for v in q["largest_cap"]) + "; shape quotient: "
              + " / ".join(f"{v:.3f}" for v in q["shape"]) + f"; modelled by the rule: {modelled}."]
    text = "\n".join(L) + "\n"
    if args.out:
        Path(args.out).write_text(text)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
