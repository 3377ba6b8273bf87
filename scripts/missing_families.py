#!/usr/bin/env python
"""What a missing family costs and gives in the fused, re-ranked search: results/missing_families.md.

1. *Nothing missing costs nothing.*  On a collection where every family describes every model (the
   bundled sample; ``--watertight`` adds Watertight), the leave-one-out ranks of the fused search, with
   and without re-ranking, are compared with those of ``main``'s ``template_descriptor/search.py``
   (``git show main:…``, loaded as a module beside this package): they must be equal bit for bit.
2. *What a missing family gives.*  On a class-labelled collection of real soups (default
   ../shared/data/shapedb-dev), described with the index's defaults (``repair="auto"``): the models whose
   closing fails enter with their template family missing (counted), then the template family is
   marked missing for a seeded random ``--fraction`` of the models as well.  Leave-one-out NN / FT of the
   fused + re-ranked search (the product's query path, :class:`~template_descriptor.search.Retriever`):
   every model kept with its missing family, against dropping those models from the collection (what a
   refusal does).  Queries are all kept models; the figures over the affected models alone are given too.

    python scripts/missing_families.py --data ../shared/data/shapedb-dev --cache /tmp/td-cache --workers 2 \\
        --out results/missing_families.md
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main_search_module():
    """``main``'s search.py, imported as ``template_descriptor._search_main`` (its relative imports resolve)."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", "main:template_descriptor/search.py"], check=True,
                         capture_output=True, text=True).stdout
    import template_descriptor

    path = Path(template_descriptor.__file__).parent / "_search_main_tmp.py"
    path.write_text(src)
    try:
        spec = importlib.util.spec_from_file_location("template_descriptor._search_main", path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = mod
        spec.loader.exec_module(mod)
    finally:
        path.unlink()
    return mod


def stats(R: np.ndarray, labels, rows=None) -> dict:
    """NN / FT (percent) of the rank matrix R (leave-one-out), over the queries ``rows`` (default all)."""
    from template_descriptor.retrieval import retrieval_stats

    lab = np.asarray(labels)
    per = retrieval_stats(R, list(lab), per_class=False) if rows is None else None
    if rows is None:
        return {"NN": per["NN"], "FT": per["FT"]}
    nn, ft = [], []
    for q in rows:
        order = np.argsort(R[q], kind="stable")
        order = order[order != q]
        same = lab[order] == lab[q]
        c = int(same.sum())
        nn.append(100.0 * same[0])
        ft.append(100.0 * same[:c].sum() / c if c else 0.0)
    return {"NN": float(np.mean(nn)), "FT": float(np.mean(ft))}


def describe(paths, cache, workers):
    from template_descriptor import TemplateDescriptor
    from template_descriptor.params import HYBRID_FAMILIES, HYBRID_TEMPLATES

    est = TemplateDescriptor(templates=HYBRID_TEMPLATES, families=HYBRID_FAMILIES, n_jobs=workers, verbose=False)
    return est.describe_batch(paths, cache_dir=cache)


def same_as_main(blocks, old) -> dict:
    from template_descriptor.search import Retriever

    out = {}
    for rerank in (False, True):
        new = Retriever(blocks).leave_one_out(rerank=rerank)
        ref = old.Retriever(blocks).leave_one_out(rerank=rerank)
        out["rerank" if rerank else "fused"] = bool(np.array_equal(new, ref))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "shapedb-dev"))
    ap.add_argument("--watertight", help="also check bit-identity on this Watertight folder (off/, watertight.cla)")
    ap.add_argument("--fraction", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "results" / "missing_families.md"))
    a = ap.parse_args(argv)

    from template_descriptor.datasets import Dataset
    from template_descriptor.search import Retriever

    t0 = time.perf_counter()
    old = main_search_module()
    checks = []
    sample = Dataset.sample()
    res = describe(list(sample.paths), a.cache, a.workers)
    assert not res.missing.any()
    checks.append(("bundled sample", len(res.names), same_as_main({f: res.family(f) for f in res.family_columns},
                                                                   old)))
    if a.watertight:
        wt = Dataset.from_folder(Path(a.watertight) / "off", Path(a.watertight) / "watertight.cla")
        res = describe(list(wt.paths), a.cache, a.workers)
        checks.append(("Watertight", len(res.names), same_as_main({f: res.family(f) for f in res.family_columns},
                                                                    old)))

    data = Path(a.data)
    ds = Dataset.from_folder(data / "obj", data / f"{data.name}.cla")
    res = describe(list(ds.paths), a.cache, a.workers)
    lab_of = dict(zip(ds.names, ds.labels))
    labels = np.array([lab_of[n] for n in res.names])
    fams = list(res.family_columns)
    B = {f: res.family(f).copy() for f in fams}
    n = len(res.names)
    natural = np.flatnonzero(res.missing[:, fams.index("template")])
    rng = np.random.default_rng(a.seed)
    marked = np.sort(rng.choice(n, int(round(a.fraction * n)), replace=False))
    gone = np.union1d(natural, marked)
    Bm = {f: X.copy() for f, X in B.items()}
    Bm["template"][gone] = np.nan
    rows = []

    def run(what, blocks, keep, affected):
        sub = {f: X[keep] for f, X in blocks.items()}
        R = Retriever(sub).leave_one_out(rerank=True)
        lab = labels[keep]
        pos = {j: i for i, j in enumerate(keep)}
        aff = [pos[j] for j in affected if j in pos]
        others = [pos[j] for j in keep if j not in set(gone.tolist())]
        rows.append((what, len(keep), stats(R, lab), stats(R, lab, others), stats(R, lab, aff) if aff else None))

    everyone = np.arange(n)
    if natural.size == 0:
        run("every model, every family", B, everyone, marked)
    else:
        run(f"every model; template missing for the {natural.size} the remesh cannot close", B, everyone, marked)
    run(f"+ template marked missing for {marked.size} random models ({100 * a.fraction:.0f} %), kept", Bm,
        everyone, gone)
    run(f"those {gone.size} models dropped (refused)", B, np.setdiff1d(everyone, gone), [])
    wall = time.perf_counter() - t0

    lines = ["# A missing family: what it costs and what it gives", "",
             "Command: `python scripts/missing_families.py --data ../shared/data/shapedb-dev"
             f"{' --watertight ../shared/data/watertight' if a.watertight else ''} --cache /tmp/td-cache "
             "--workers 2 --out results/missing_families.md` "
             f"(seed {a.seed}); wall time {wall:.0f} s on 2 shared CPUs.", "",
             "## No family missing: bit for bit as before", "",
             "Leave-one-out ranks of the fused search (and fused + re-ranked) of this branch against `main`'s "
             "`template_descriptor/search.py` on the same descriptors:", "",
             "| collection | models | fused ranks equal | fused + rerank ranks equal |", "|---|---:|:---:|:---:|"]
    for name, m, c in checks:
        lines.append(f"| {name} | {m} | {'yes' if c['fused'] else 'NO'} | {'yes' if c['rerank'] else 'NO'} |")
    lines += ["", f"## {data.name}: the template family missing for some models", "",
              f"{len(ds.names)} files; {len(res.failures)} refused (no family can describe them), {natural.size} "
              "indexed with the template family missing because no repair closes them. Default index parameters "
              "(six templates; template, Shape-DNA, D2 fused per query; diffusion re-ranking), leave-one-out "
              "through `Retriever.leave_one_out(rerank=True)`. 'Affected' are the models whose template family "
              "is missing (as queries).", "",
              f"| collection | models | NN | FT | NN, the {n - gone.size} others | FT, the others | NN affected | "
              "FT affected |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for what, m, s_all, s_oth, s_aff in rows:
        aff = f"{s_aff['NN']:.1f} | {s_aff['FT']:.1f}" if s_aff else "– | –"
        lines.append(f"| {what} | {m} | {s_all['NN']:.1f} | {s_all['FT']:.1f} | {s_oth['NN']:.1f} | "
                     f"{s_oth['FT']:.1f} | {aff} |")
    lines += ["", "Kept, a model without its template family is still found by its Shape-DNA and D2 (the fused "
              "distance of a pair is over the families both have, the query's weights renormalised over them), "
              "and it stays findable by the others; dropped, it is neither a query nor a hit. 'The others' are the "
              "models whose families are all there, as queries, in each collection (dropped: their classes are "
              "smaller, so their FT is over fewer relevant models). 'Affected' with every family is what these "
              "models would have retrieved had they been closed; kept without the template family is what "
              "they retrieve now; dropped, they retrieve nothing and are found by nobody.",
              ""]
    Path(a.out).write_text("\n".join(lines))
    Path(a.out).with_suffix(".json").write_text(json.dumps(
        {"checks": checks, "rows": rows, "natural": natural.tolist(), "marked": marked.tolist(),
         "failures": res.failures}, indent=1, default=str) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
