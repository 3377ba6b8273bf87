"""Describe a benchmark by the peer families (Shape-DNA, D2, optionally lapy's Shape-DNA) into one .npz.

The template family comes from ``template-descriptor describe`` (its own .npz); this script adds the others,
so scripts/fusion_study.py can fuse them without recomputing anything::

    template-descriptor describe ../shared/data/watertight/off -t sphere,plier,fourleg,teddy,fish,hand \\
        --workers 2 --out /tmp/template6.npz
    python scripts/describe_families.py ../shared/data/watertight/off --workers 2 --out /tmp/peers.npz [--lapy]

The .npz holds ``names`` (file stems), ``shape_dna_raw`` (n, 20) raw λ_i·A (the study applies each weighting),
``d2`` (n, 64) and, with ``--lapy``, ``lapy_raw`` (n, 20): lapy's area-normalized eigenvalues 1..20.
Keep the file outside the repository.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import numpy as np

from template_descriptor.batch import describe_blocks_batch
from template_descriptor.datasets import collect_mesh_paths
from template_descriptor.mesh import Mesh
from template_descriptor.peers import D2_PAIRS, d2_histogram, shape_dna


def lapy_shape_dna(V: np.ndarray, F: np.ndarray, n: int = 20) -> np.ndarray:
    """lapy's Shape-DNA: eigenvalues 1..n of the linear-FEM Laplace–Beltrami operator, times the area."""
    from lapy import Solver, TriaMesh
    from lapy.shapedna import normalize_ev

    T = TriaMesh(V, F)
    ev, _ = Solver(T).eigs(k=n + 1)
    return normalize_ev(T, ev, method="surface")[1:n + 1]


@dataclass(frozen=True)
class Family:
    """A peer family as a block of :func:`describe_blocks_batch` (cached per model)."""

    name: str
    width: int
    pairs: int = D2_PAIRS

    mean_value_tolerance = None

    @property
    def family(self) -> str:
        return self.name

    @property
    def tag(self) -> str:
        return f"family:{self.name}:v2"

    def params(self) -> dict:
        extra = {"pairs": self.pairs} if self.name == "d2" else {}
        return {"family": self.name, "width": self.width, "v": 2, **extra}

    def compute(self, S: Mesh) -> np.ndarray:
        if self.name == "shape-dna-raw":
            return shape_dna(S, n=self.width, weighting="raw")
        if self.name == "d2":
            return d2_histogram(S, bins=self.width, n_pairs=self.pairs, seed=0)
        if self.name == "lapy-raw":
            return lapy_shape_dna(S.vertices, S.faces, self.width)
        raise ValueError(self.name)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("inputs", nargs="+")
    ap.add_argument("--out", required=True)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--cache", default=None, help="descriptor cache folder (default: none)")
    ap.add_argument("--lapy", action="store_true", help="also lapy's Shape-DNA (needs lapy)")
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--d2-pairs", type=int, default=D2_PAIRS, help="D2 point pairs per model (default 1024²)")
    args = ap.parse_args(argv)
    paths = collect_mesh_paths(args.inputs)[: args.limit]
    fams = [Family("shape-dna-raw", 20), Family("d2", 64, args.d2_pairs)]
    fams += [Family("lapy-raw", 20)] if args.lapy else []
    out = {}
    for fam in fams:
        t0 = time.perf_counter()
        res = describe_blocks_batch(paths, [fam], cache_dir=args.cache, on_error="raise", desc=fam.name,
                                     workers=args.workers, progress=False)
        dt = time.perf_counter() - t0
        out[fam.name.replace("-", "_")] = res.descriptors
        out[fam.name.replace("-", "_") + "_seconds"] = np.array(dt)
        names = res.names
        print(f"{fam.name}: {res.descriptors.shape} in {dt:.0f} s ({args.workers} workers)", flush=True)
    np.savez(args.out, names=np.array(names), d2_pairs=np.array(args.d2_pairs), **out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
