#!/usr/bin/env python
"""Do perturbed copies of real soups find their original? results/shapedb/copies.md.

Two models per class of a class-labelled collection (default ../shared/data/shapedb-dev, seeded choice)
are perturbed four ways, each copy written as a file and queried against the default index of the whole
collection (``ShapeIndex.build`` with the defaults: six templates; template, Shape-DNA and D2; repair
``auto``; fused, re-ranked):

* rotated (random rotation) and scaled (×1.7);
* decimated to 50 % of the faces (fast-simplification);
* 5 faces removed;
* written as STL (every triangle's corners stored apart, as STL does).

A copy succeeds when its original is its first hit.

    python scripts/shapedb_copies.py --data ../shared/data/shapedb-dev --workers 2 --out results/shapedb/copies.md
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def perturbations(M, rng) -> dict:
    from scipy.spatial.transform import Rotation

    from template_descriptor.mesh import Mesh, decimate, remove_unreferenced_vertices

    R = Rotation.random(random_state=rng).as_matrix()
    out = {"rotated and scaled": Mesh(M.vertices @ R.T * 1.7, M.faces)}
    if M.n_faces >= 8:
        V, F = decimate(M.vertices, M.faces, max(4, M.n_faces // 2))
        out["decimated to 50 %"] = Mesh(V, F)
    keep = np.ones(M.n_faces, dtype=bool)
    keep[rng.choice(M.n_faces, min(5, M.n_faces - 4), replace=False)] = False
    V, F, _ = remove_unreferenced_vertices(M.vertices, M.faces[keep])
    out["5 faces removed"] = Mesh(V, F)
    out["written as STL"] = M
    return out


def same_shape(a: Path, b: Path) -> bool:
    """Whether two files hold one shape: normalized surfaces within 1 % of the diagonal (Hausdorff)."""
    from template_descriptor.io import load_mesh
    from template_descriptor.mesh import normalize
    from template_descriptor.repair import repair, survival

    A, B = (normalize(repair(load_mesh(p), "basic")[0]) for p in (a, b))
    return survival(A, B, 0.01)[2] <= 0.01


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "shapedb-dev")
    ap.add_argument("--per-class", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache", type=Path, default=ROOT / ".cache" / "shapedb")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "shapedb" / "copies.md")
    args = ap.parse_args(argv)
    from template_descriptor.datasets import Dataset
    from template_descriptor.index import ShapeIndex
    from template_descriptor.io import load_mesh, save_mesh

    ds = Dataset.from_folder(args.data)
    t0 = time.perf_counter()
    idx = ShapeIndex.build(ds.paths, n_jobs=args.workers, cache_dir=args.cache, verbose=False)
    t_build = time.perf_counter() - t0
    rng = np.random.default_rng(args.seed)
    labels = list(ds.labels)
    picks = []
    for c in dict.fromkeys(labels):
        members = [i for i, lab in enumerate(labels) if lab == c]
        picks += sorted(rng.choice(members, min(args.per_class, len(members)), replace=False).tolist())
    rows, hits_ok = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for i in picks:
            src = ds.paths[i]
            M = load_mesh(src)
            for kind, C in perturbations(M, rng).items():
                p = Path(tmp) / f"{src.stem}-{len(rows)}.{'stl' if kind == 'written as STL' else 'obj'}"
                save_mesh(p, C)
                try:
                    hit = idx.query(str(p), k=1)[0]
                    ok, got, step = hit.name == src.stem, hit.name, json.loads(idx.last_query_repairs[0])["step"]
                except Exception as exc:  # noqa: BLE001 - a copy that cannot be described counts as a miss
                    ok, got, step = False, f"{type(exc).__name__}: {exc}", "-"
                dup = (not ok and got in ds.names and same_shape(src, ds.paths[list(ds.names).index(got)]))
                rows.append({"model": src.stem, "class": labels[i], "copy": kind, "first": got, "ok": ok,
                             "duplicate": bool(dup), "repair": step})
                hits_ok.setdefault(kind, []).append(ok)
    total = np.mean([r["ok"] for r in rows])
    L = ["# Perturbed copies of shapedb-dev models against the default index", "",
         f"Written by `python scripts/shapedb_copies.py --data {args.data} --workers {args.workers} --out {args.out}`. "
         f"{len(picks)} models ({args.per_class} per class, seed {args.seed}), four copies each, queried against the "
         f"default index of all {len(ds)} models (built in {t_build:.0f} s; {idx.info()['n']} indexed).", "",
         f"**Original first: {100 * total:.0f} %** ({sum(r['ok'] for r in rows)} of {len(rows)} copies); the original "
         f"or a file of the same shape first (another file of the collection whose normalized surface lies within 1 % "
         f"of the diagonal of the original's, Hausdorff: the collection holds duplicates): "
         f"{100 * np.mean([r['ok'] or r['duplicate'] for r in rows]):.0f} % "
         f"({sum(r['ok'] or r['duplicate'] for r in rows)} of {len(rows)}).", "",
         "| copy | original first |", "|---|---:|"]
    for kind, v in hits_ok.items():
        L.append(f"| {kind} | {sum(v)} / {len(v)} |")
    misses = [r for r in rows if not r["ok"]]
    if misses:
        L += ["", "Misses:", "", "| model | class | copy | first hit | same shape | repair of the copy |",
              "|---|---|---|---|---|---|"]
        L += [f"| {r['model']} | {r['class']} | {r['copy']} | {r['first']} | {'yes' if r['duplicate'] else 'no'} | "
              f"{r['repair']} |" for r in misses]
    L.append("")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(L))
    args.out.with_suffix(".json").write_text(json.dumps(rows, indent=1) + "\n")
    print("\n".join(L))
    return 0


if __name__ == "__main__":
    sys.exit(main())
