#!/usr/bin/env python
"""repair="auto" leaves clean meshes alone and describes the soups: results/shapedb/auto_repair.md.

1. The closed benchmark models (default ../shared/data/watertight, every model) are described with the
   defaults (six templates; template, Shape-DNA, D2) under ``repair="basic"`` and ``repair="auto"``; the
   two must agree bit for bit.
2. Every model of a collection of soups (default ../shared/data/shapedb-dev) is described with the
   defaults, stage by stage: reading, repair (with the step taken), normalization and description of each
   block, one model at a time on one process, so that a remeshed model's cost can be set beside a clean
   one's of the same size.  Each model is timed ``--repeat`` times and its fastest run kept (as ``timeit``
   does): what other processes on the machine add to a run is noise, not the model's cost.

    python scripts/auto_repair_check.py --out results/shapedb/auto_repair.md
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def timed_model(path: str) -> dict:
    from template_descriptor import TemplateDescriptor
    from template_descriptor.descriptor import describe_blocks
    from template_descriptor.io import load_mesh
    from template_descriptor.mesh import normalize
    from template_descriptor.params import HYBRID_FAMILIES, HYBRID_TEMPLATES
    from template_descriptor.repair import prepare, soup_mesh

    est = TemplateDescriptor(templates=HYBRID_TEMPLATES, families=HYBRID_FAMILIES, verbose=False)
    blocks = est.blocks()
    out = {"path": path}
    t0 = time.perf_counter()
    M = load_mesh(path)
    t1 = time.perf_counter()
    try:
        R, C, rep = prepare(M, "auto", needs_closed=True, closes_soups=True)
    except Exception as exc:  # noqa: BLE001
        return {**out, "error": f"{type(exc).__name__}: {exc}"}
    t2 = time.perf_counter()
    SC, SR = normalize(C), normalize(soup_mesh(R, C, rep))  # the peers' mesh, as pipeline.py gives it
    t3 = time.perf_counter()
    describe_blocks(SC, [b for b in blocks if b.needs_closed])
    t4 = time.perf_counter()
    describe_blocks(SR, [b for b in blocks if not b.needs_closed])  # the peers: Shape-DNA, D2
    t5 = time.perf_counter()
    return {**out, "faces": M.n_faces, "closed_faces": C.n_faces, "step": rep.step, "read": t1 - t0,
            "repair": t2 - t1, "normalize": t3 - t2, "template": t4 - t3, "peers": t5 - t4, "total": t5 - t0}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--closed", type=Path, default=ROOT.parent / "shared" / "data" / "watertight")
    ap.add_argument("--soups", type=Path, default=ROOT.parent / "shared" / "data" / "shapedb-dev")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per soup; the fastest is kept")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "shapedb" / "auto_repair.md")
    args = ap.parse_args(argv)
    from template_descriptor import TemplateDescriptor
    from template_descriptor.datasets import Dataset
    from template_descriptor.params import HYBRID_FAMILIES, HYBRID_TEMPLATES
    from template_descriptor.repair import REMESH_FACES, REMESH_RESOLUTION

    wt = Dataset.from_folder(args.closed)
    kw = dict(templates=HYBRID_TEMPLATES, families=HYBRID_FAMILIES, n_jobs=args.workers, verbose=False)
    t0 = time.perf_counter()
    basic = TemplateDescriptor(repair="basic", **kw).describe_batch(wt.paths, on_error="raise")
    auto = TemplateDescriptor(repair="auto", **kw).describe_batch(wt.paths, on_error="raise")
    same = basic.descriptors.tobytes() == auto.descriptors.tobytes()
    t_wt = time.perf_counter() - t0

    soups = Dataset.from_folder(args.soups)
    rows = [min((timed_model(str(p)) for _ in range(max(1, args.repeat))), key=lambda r: r.get("total", 0.0))
            for p in soups.paths]
    ok = [r for r in rows if "error" not in r]
    steps: dict[str, int] = {}
    for r in ok:
        steps[r["step"]] = steps.get(r["step"], 0) + 1
    stages = ("read", "repair", "normalize", "template", "peers", "total")
    L = ["# repair=\"auto\" on closed models and on soups", "",
         f"Written by `python scripts/auto_repair_check.py --out {args.out}` (repair.REMESH_RESOLUTION "
         f"{REMESH_RESOLUTION}, repair.REMESH_FACES {REMESH_FACES}).", "",
         f"**Closed models.** The {len(wt)} models of {args.closed.name} described with the defaults under "
         f"`repair=\"basic\"` and `repair=\"auto\"`: **{'bit-identical' if same else 'DIFFERENT'}** "
         f"({basic.descriptors.shape[0]} × {basic.descriptors.shape[1]} values; {t_wt:.0f} s for both on "
         f"{args.workers} workers).  Repair steps under auto: {auto.repair_summary()}.", "",
         f"**Soups.** {len(ok)} of the {len(soups)} models of {args.soups.name} described with the defaults "
         f"({len(rows) - len(ok)} refused); steps: "
         + ", ".join(f"{v} {k}" for k, v in sorted(steps.items())) + ".  Time per model (one process, one model "
         f"at a time, no cache, the fastest of {max(1, args.repeat)} runs), median and 90th percentile, by the step "
         "taken:", "",
         "| step | models | median faces | " + " | ".join(f"{s} (s)" for s in stages) + " |",
         "|---|---:|---:|" + "---:|" * len(stages)]
    for step in sorted(steps):
        sel = [r for r in ok if r["step"] == step]
        L.append(f"| {step} | {len(sel)} | {np.median([r['faces'] for r in sel]):.0f} | "
                 + " | ".join(f"{np.median([r[s] for r in sel]):.3f} / {np.percentile([r[s] for r in sel], 90):.3f}"
                              for s in stages) + " |")
    # cost of a remeshed model against clean ones of about the same size
    clean = [r for r in ok if r["step"] in ("none", "basic")]
    remeshed = [r for r in ok if r["step"] == "remesh"]
    ratios = []
    for r in remeshed:
        near = sorted(clean, key=lambda c: abs(np.log(c["faces"] / r["faces"])))[:5]
        if near:
            ratios.append(r["total"] / np.median([c["total"] for c in near]))
    if ratios:
        over = sum(q > 3.0 for q in ratios)
        L += ["", f"A remeshed model against the 5 clean models nearest in face count: median cost ratio "
              f"**{np.median(ratios):.2f}×**, 90th percentile {np.percentile(ratios, 90):.2f}×, largest "
              f"{max(ratios):.2f}× ({len(ratios)} remeshed models, {over} above 3×).  By the input's size:", "",
              "| input faces | remeshed | median ratio | 90th percentile | largest | above 3× |",
              "|---|---:|---:|---:|---:|---:|"]
        for lo, hi, what in ((0, 1_000, "under 1,000"), (1_000, 3_000, "1,000–3,000"),
                             (3_000, 10_000, "3,000–10,000"), (10_000, np.inf, "over 10,000")):
            sel = [q for q, r in zip(ratios, remeshed) if lo <= r["faces"] < hi]
            if sel:
                L.append(f"| {what} | {len(sel)} | {np.median(sel):.2f}× | {np.percentile(sel, 90):.2f}× | "
                         f"{max(sel):.2f}× | {sum(q > 3.0 for q in sel)} |")
    failed = [r for r in rows if "error" in r]
    if failed:
        L += ["", "Refused:", ""] + [f"* {Path(r['path']).name}: {r['error']}" for r in failed]
    L.append("")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(L))
    args.out.with_suffix(".json").write_text(json.dumps({"bit_identical": same, "rows": rows}, indent=1) + "\n")
    print("\n".join(L))
    return 0


if __name__ == "__main__":
    sys.exit(main())
