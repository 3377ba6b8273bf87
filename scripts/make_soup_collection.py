#!/usr/bin/env python
"""Polygon-soup copies of a labelled collection: the same shapes, broken as models downloaded from the web are.

Each model of ``--data`` (a folder of meshes with its ``.cla``) is, seeded per model:

* cut into 4–12 pieces (``--pieces``): edge-connected patches grown from random faces, which together hold
  every face, so the shape is the same;
* unwelded: each piece has its own copies of its vertices, moved by a random offset of 0.1–0.5 % of the
  bounding-box diagonal (``--offset``), so the seams between pieces are open gaps no welding closes;
* given a random orientation: each piece is flipped with probability one half (soups are not oriented);
* for ``--duplicate`` of the models, given a second, slightly moved copy of one piece (a doubled part).

The copies are written as OFF under ``OUT/off/`` with the class file ``OUT/soup.cla`` (the classes of the
input), and a ``manifest.json`` lists each model's pieces.  ``repair="auto"`` finds no closed surface in such
a model and takes the watertight remesh, as it does for most of shapedb-dev.  Nothing is written into the
repository::

    python scripts/make_soup_collection.py --data ../shared/data/watertight --out /tmp/soup-wt
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from make_holed_collection import face_neighbours, write_copies  # noqa: E402

from template_descriptor.datasets import Dataset  # noqa: E402
from template_descriptor.mesh import Mesh  # noqa: E402


def pieces(F: np.ndarray, k: int, rng: np.random.Generator, nb: list[np.ndarray]) -> np.ndarray:
    """Each face's piece: ``k`` patches grown together, breadth-first, from random seed faces (a face no patch
    reaches, in a part not connected to any seed, becomes a piece of its own part's)."""
    part = np.full(F.shape[0], -1, dtype=np.int64)
    seeds = rng.choice(F.shape[0], size=min(k, F.shape[0]), replace=False)
    part[seeds] = np.arange(len(seeds))
    frontier = list(seeds.tolist())
    while True:
        while frontier:
            nxt = []
            for f in rng.permutation(frontier).tolist():
                for g in nb[f].tolist():
                    if part[g] < 0:
                        part[g] = part[f]
                        nxt.append(g)
            frontier = nxt
        left = np.flatnonzero(part < 0)
        if left.size == 0:
            return part
        part[left[0]] = part.max() + 1  # another connected part of the model: its own piece
        frontier = [int(left[0])]


def soup_copy(M: Mesh, rng: np.random.Generator, args) -> tuple[Mesh, dict]:
    F0 = np.asarray(M.faces, np.int64)
    V0 = np.asarray(M.vertices, np.float64)
    diag = float(np.linalg.norm(V0.max(axis=0) - V0.min(axis=0)))
    k = int(rng.integers(args.pieces[0], args.pieces[1] + 1))
    part = pieces(F0, k, rng, face_neighbours(F0))
    chosen = list(range(int(part.max()) + 1))
    doubled = int(rng.integers(len(chosen))) if rng.random() < args.duplicate else None
    if doubled is not None:
        chosen.append(doubled)
    Vs, Fs, flipped = [], [], 0
    base = 0
    for p in chosen:
        Fp = F0[part == p]
        used, inv = np.unique(Fp, return_inverse=True)
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        Vp = V0[used] + direction * diag * rng.uniform(*args.offset)
        Fp = inv.reshape(-1, 3)
        if rng.random() < 0.5:
            Fp = Fp[:, ::-1]
            flipped += 1
        Vs.append(Vp)
        Fs.append(Fp + base)
        base += len(Vp)
    V, F = np.vstack(Vs), np.vstack(Fs)
    order = rng.permutation(len(F))  # a soup's faces come in no particular order
    rec = {"pieces": int(part.max()) + 1, "flipped": flipped, "doubled": doubled is not None,
           "faces": int(len(F)), "vertices": int(len(V))}
    return Mesh(V, F[order], M.name), rec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="a folder of meshes with its .cla class file")
    ap.add_argument("--out", required=True, help="output folder (outside the repository)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pieces", type=int, nargs=2, default=(4, 12), metavar=("MIN", "MAX"))
    ap.add_argument("--offset", type=float, nargs=2, default=(0.001, 0.005), metavar=("MIN", "MAX"),
                    help="each piece's shift, as fractions of the bounding-box diagonal")
    ap.add_argument("--duplicate", type=float, default=0.5, help="share of the models with a doubled piece")
    args = ap.parse_args(argv)
    ds = Dataset.from_folder(args.data)
    if ds.labels is None:
        ap.error(f"{args.data}: no class file; the soup copies keep the classes, so one is needed")
    out = Path(args.out)
    manifest = write_copies(ds, out, soup_copy, args, "soup.cla")
    p = np.array([r["pieces"] for r in manifest.values()])
    print(f"{out}: {len(manifest)} soup copies; pieces {p.min()}-{p.max()} (median {np.median(p):.0f}); "
          f"{sum(r['doubled'] for r in manifest.values())} with a doubled piece")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
