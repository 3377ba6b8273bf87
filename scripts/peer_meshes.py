#!/usr/bin/env python
"""Which mesh, and which Laplacian, the peer families should use on real polygon soups: results/shapedb/peer_meshes.md.

For every model of a class-labelled collection (default ../shared/data/shapedb-dev) the mesh after
``basic`` repair (welded, as it is: open, many pieces) and the closed surface ``repair="auto"``
makes for the mean-value mapping (MeshFix or a watertight remesh) are described by

* Shape-DNA with the cotangent Laplacian (libigl, Neumann boundary) on either mesh, and with the
  robust Laplacian of Sharp & Crane 2020 (``robust-laplacian``: intrinsic Delaunay, tufted cover of
  non-manifold edges) on the mesh as it is;
* D2 on either mesh.

(The template family always runs on the closed surface; its figures are in results/shapedb/tables.md.)

Leave-one-out NN, FT, ST per variant, each family compared by its own metric.

    python scripts/peer_meshes.py --data ../shared/data/shapedb-dev --workers 2 --out results/shapedb/peer_meshes.md
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def robust_shape_dna(M, n: int = 20) -> np.ndarray:
    """Shape-DNA with the robust Laplacian (L, M from robust-laplacian), the same normalization and weighting."""
    import robust_laplacian
    import scipy.sparse.linalg as sla

    from template_descriptor.mesh import connected_components
    from template_descriptor.peers import SHIFT, reweight_spectrum

    V = M.vertices / np.sqrt(M.area)
    L, Mm = robust_laplacian.mesh_laplacian(np.ascontiguousarray(V), np.ascontiguousarray(M.faces))
    n_comp = int(connected_components(M.faces, M.n_vertices).max()) + 1
    k = n + n_comp
    lam = sla.eigsh(L.tocsc(), k=k, M=Mm.tocsc(), sigma=SHIFT, which="LM",
                    v0=np.random.default_rng(0).random(V.shape[0]), return_eigenvectors=False)
    lam = np.sort(lam)
    return reweight_spectrum(lam[n_comp:k], "index")


def one(path: str) -> dict:
    from template_descriptor.io import load_mesh
    from template_descriptor.mesh import normalize
    from template_descriptor.peers import d2_histogram, shape_dna
    from template_descriptor.repair import prepare

    out: dict = {"path": path}
    try:
        t0 = time.perf_counter()
        R, C, rep = prepare(load_mesh(path), "auto", needs_closed=True)
        out["repair_s"] = time.perf_counter() - t0
        out["step"] = rep.step
        SR, SC = normalize(R), normalize(C)
        for name, fn in [("shape-dna as is", lambda: shape_dna(SR)), ("shape-dna closed", lambda: shape_dna(SC)),
                         ("shape-dna robust as is", lambda: robust_shape_dna(SR)),
                         ("d2 as is", lambda: d2_histogram(SR)), ("d2 closed", lambda: d2_histogram(SC))]:
            try:
                out[name] = fn().tolist()
            except Exception as exc:  # noqa: BLE001 - a variant that fails on a model is counted, not fatal
                out[name] = f"{type(exc).__name__}: {exc}"
    except Exception as exc:  # noqa: BLE001
        out["error"] = f"{type(exc).__name__}: {exc}"
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "shapedb-dev")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "shapedb" / "peer_meshes.md")
    args = ap.parse_args(argv)
    from joblib import Parallel, delayed

    from template_descriptor.datasets import Dataset
    from template_descriptor.retrieval import METRICS, distance_matrix, retrieval_stats

    ds = Dataset.from_folder(args.data)
    t0 = time.perf_counter()
    rows = Parallel(n_jobs=args.workers)(delayed(one)(str(p)) for p in ds.paths)
    wall = time.perf_counter() - t0
    labels = list(ds.labels)
    ok = [i for i, r in enumerate(rows) if "error" not in r]
    for i in ok:  # the remeshed surface for soups (step "remesh"), the mesh as it is for the rest
        r = rows[i]
        for fam in ("shape-dna", "d2"):
            r[f"{fam} closed if remeshed"] = r[f"{fam} closed" if r["step"] == "remesh" else f"{fam} as is"]
    variants = ["shape-dna as is", "shape-dna closed", "shape-dna closed if remeshed", "shape-dna robust as is",
                "d2 as is", "d2 closed", "d2 closed if remeshed"]
    L = ["# Peer families on polygon soups: which mesh, which Laplacian", "",
         f"Written by `python scripts/peer_meshes.py --data {args.data} --workers {args.workers} --out {args.out}` "
         f"({len(ds)} models, {wall:.0f} s on {args.workers} workers).  'as is': the mesh after `basic` repair "
         "(welded, open, in pieces); 'closed': the surface `repair=\"auto\"` gives the mean-value mapping; "
         "'closed if remeshed': the remeshed surface for the models `auto` remeshes (soups, open surfaces, "
         "several pieces, non-manifold edges), the mesh as it is for the others (closed, or a few missing faces "
         "filled by MeshFix); "
         "'robust': Sharp & Crane's Laplacian.  Leave-one-out over the models every variant could describe.", "",
         f"Models not described at all: {len(rows) - len(ok)}.", "",
         "| variant | models failed | NN | FT | ST |", "|---|---:|---:|---:|---:|"]
    stats = {}
    for v in variants:
        good = [i for i in ok if isinstance(rows[i].get(v), list)]
        common = [i for i in ok if all(isinstance(rows[i].get(w), list) for w in variants)]
        X = np.array([rows[i][v] for i in common])
        fam = v.split(" ")[0]
        s = retrieval_stats(distance_matrix(X, metric=METRICS.get(fam, "euclidean")), [labels[i] for i in common])
        stats[v] = {k: float(s[k]) for k in ("NN", "FT", "ST")}
        L.append(f"| {v} | {len(ok) - len(good)} | {s['NN']:.1f} | {s['FT']:.1f} | {s['ST']:.1f} |")
    steps: dict[str, int] = {}
    for i in ok:
        steps[rows[i]["step"]] = steps.get(rows[i]["step"], 0) + 1
    L += ["", f"Repair steps (auto): {', '.join(f'{v} {k}' for k, v in sorted(steps.items()))}; median repair time "
          f"{np.median([rows[i]['repair_s'] for i in ok]):.2f} s.", ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(L))
    args.out.with_suffix(".json").write_text(json.dumps({"stats": stats, "steps": steps, "wall_s": wall,
                                                         "failed": [rows[i] for i in range(len(rows)) if i not in ok]},
                                                        indent=1) + "\n")
    print("\n".join(L))
    return 0


if __name__ == "__main__":
    sys.exit(main())
