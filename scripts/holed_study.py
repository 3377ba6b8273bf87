#!/usr/bin/env python
"""Holes and soups: what the default index retrieves on collections of closed, holed and soup meshes.

For each collection (``NAME=FOLDER``, a folder of meshes with its ``.cla``) the models are described with the
index defaults (six templates; template, Shape-DNA and D2, or ``--families``; ``repair="auto"``), and each
family alone, the fused hybrid of all of them and its re-ranking are scored leave-one-out through the query
path (``search.Retriever``, as ``ShapeIndex.leave_one_out`` and Table 3 of ``make benchmark`` do).  The repair
steps and the holed surfaces (``repair.holed_surface``) are counted, and the holes' caps (``repair.hole_caps``)
of every open model after ``basic`` are summarised: where the line between holes and soups
(``repair.HOLE_CAP_AREA``) lies::

    python scripts/make_holed_collection.py --data ../shared/data/watertight --out /tmp/holed-watertight
    python scripts/holed_study.py watertight=../shared/data/watertight holed=/tmp/holed-watertight \\
        shapedb-dev=../shared/data/shapedb-dev --workers 2 --out results/holed.md

``--json`` writes the figures too; ``--label`` names the code in the table's title (a run of an older checkout
with the same script gives the "before" table).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

from template_descriptor import TemplateDescriptor  # noqa: E402
from template_descriptor.datasets import Dataset  # noqa: E402
from template_descriptor.params import INDEX_DEFAULTS  # noqa: E402
from template_descriptor.retrieval import STAT_NAMES, retrieval_stats  # noqa: E402
from template_descriptor.search import QueryConfig, Retriever  # noqa: E402


def rows_of(families: tuple[str, ...]) -> dict:
    """The table's rows: each family alone, then the fused hybrid of all of them, plain and re-ranked."""
    return {**{f: ((f,), False) for f in families}, "hybrid": (families, False), "hybrid+rerank": (families, True)}


def cap_summary(paths) -> dict:
    """The holes' caps (Σ cap / area, :func:`repair.hole_caps`) of each open model after ``basic``."""
    from template_descriptor import repair as rp
    from template_descriptor.io import load_mesh
    from template_descriptor.mesh import edge_manifold_report

    caps, nonmanifold, closed = [], 0, 0
    if not hasattr(rp, "hole_caps"):  # a checkout from before the holes' caps (the "before" table)
        return {"closed": None, "nonmanifold": None, "caps": []}
    for p in paths:
        try:
            R, _ = rp.repair(load_mesh(p), "basic")
        except Exception:  # noqa: BLE001 - counted among neither
            continue
        rep = edge_manifold_report(R.faces)
        if rep["nonmanifold_edges"]:
            nonmanifold += 1
        elif rep["boundary_edges"]:
            caps.append(rp.hole_caps(R.vertices, R.faces)[1])
        else:
            closed += 1
    return {"closed": closed, "nonmanifold": nonmanifold, "caps": caps}


def study(name: str, folder: str, workers: int, cache: str | None,
          families: tuple[str, ...] = INDEX_DEFAULTS["families"]) -> dict:
    ds = Dataset.from_folder(folder)
    est = TemplateDescriptor(**{**INDEX_DEFAULTS, "families": families}, n_jobs=workers, verbose=False)
    t0 = time.perf_counter()
    res = est.describe_batch(list(ds.paths), cache_dir=cache)
    seconds = time.perf_counter() - t0
    keep = [ds.names.index(n) for n in res.names]
    labels = [ds.labels[i] for i in keep]
    blocks = {f: res.family(f) for f in families}
    rows = {}
    for row, (fams, rerank) in rows_of(families).items():
        # a family alone is scored on the models that have it; the fusion on every model (a missing family's
        # pairs fused over the families both models have)
        have = np.all([np.isfinite(blocks[f]).all(axis=1) for f in fams], axis=0) if len(fams) == 1 else \
            np.ones(len(labels), dtype=bool)
        r = Retriever({f: blocks[f][have] for f in fams}, QueryConfig())
        s = retrieval_stats(r.leave_one_out(rerank=rerank), [lab for lab, h in zip(labels, have) if h])
        rows[row] = {k: float(s[k]) for k in STAT_NAMES} | {"models": int(have.sum())}
    records = [json.loads(r) for r in res.repairs]
    steps: dict[str, int] = {}
    for r in records:
        steps[r["step"]] = steps.get(r["step"], 0) + 1
    missing = {f: int((~np.isfinite(blocks[f]).all(axis=1)).sum()) for f in blocks}
    return {"name": name, "folder": str(folder), "models": len(ds), "described": len(res.names), "missing": missing,
            "refused": len(res.failures), "seconds": seconds, "rows": rows, "steps": steps,
            "holed": sum(bool(r.get("holed")) for r in records), "caps": cap_summary(ds.paths)}


def markdown(results: list[dict], label: str, command: str, families: tuple[str, ...]) -> str:
    L = [f"# Holes and soups: the default index on closed, holed and soup collections ({label})", "",
         f"Produced by `{command}`. Leave-one-out through the query path (`search.Retriever`), index defaults "
         f"(six templates; families {', '.join(families)}; `repair=\"auto\"`).", ""]
    L += ["| collection | indexed (refused) | descriptor | models scored | NN | FT | ST | DCG |",
          "|---|---|---|---:|---:|---:|---:|---:|"]
    for r in results:
        for row, s in r["rows"].items():
            L.append(f"| {r['name']} | {r['described']} ({r['refused']}) | {row} | {s.get('models', r['described'])} | "
                     f"{s['NN']:.1f} | {s['FT']:.1f} | {s['ST']:.1f} | {s['DCG']:.1f} |")
    L += ["", "A family missing for a model (no repair closes it: the template family) leaves it out of that family's "
          "own row only. Missing per family: " + "; ".join(
              f"{r['name']} " + (", ".join(f"{f} {n}" for f, n in r.get("missing", {}).items() if n) or "none")
              for r in results) + ".", ""]
    L += ["| collection | repair steps | holed surfaces | open models after basic: caps quantiles 0/50/90/100 % "
          "(Σ cap / area) | non-manifold | closed | describe s |", "|---|---|---:|---|---:|---:|---:|"]
    for r in results:
        c = r["caps"]
        q = " / ".join(f"{v:.3f}" for v in np.quantile(c["caps"], [0, 0.5, 0.9, 1])) if c["caps"] else "-"
        steps = ", ".join(f"{k} {v}" for k, v in sorted(r["steps"].items()))
        n = f" ({len(c['caps'])} models)" if c["caps"] else ""
        L.append(f"| {r['name']} | {steps} | {r['holed']} | {q}{n} | {c['nonmanifold']} | {c['closed']} | "
                 f"{r['seconds']:.0f} |")
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collections", nargs="+", help="NAME=FOLDER (meshes with a .cla)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache", default=None, help="descriptor cache folder (default: none)")
    ap.add_argument("--out", default=None, help="Markdown file to write (default: print)")
    ap.add_argument("--json", default=None, help="JSON file of the figures")
    ap.add_argument("--label", default="this checkout")
    ap.add_argument("--families", default=",".join(INDEX_DEFAULTS["families"]),
                    help="descriptor families, comma-separated (default: the index defaults); the hybrid fuses all")
    args = ap.parse_args(argv)
    families = tuple(f.strip() for f in args.families.split(",") if f.strip())
    results = []
    for spec in args.collections:
        name, _, folder = spec.partition("=")
        if not folder:
            ap.error(f"{spec!r}: give NAME=FOLDER")
        results.append(study(name, folder, args.workers, args.cache, families))
        print(f"{name}: {results[-1]['rows']['hybrid+rerank']}", file=sys.stderr)
    command = "python scripts/holed_study.py " + " ".join(argv if argv is not None else sys.argv[1:])
    text = markdown(results, args.label, command, families)
    if args.out:
        Path(args.out).write_text(text)
    else:
        print(text)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
