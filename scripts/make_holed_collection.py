#!/usr/bin/env python
"""Holed copies of a labelled collection: what a scanner leaves of each model, in the same classes.

Each model of ``--data`` (a folder of meshes with its ``.cla``) loses, seeded per model:

* 5–40 small holes (``--holes``), each a patch of 1–30 edge-connected faces (``--hole-faces``) grown from a
  random face; the patches never touch each other (each one's faces and their neighbours are kept out of the
  next), so every hole is its own boundary loop;
* for ``--cut`` of the models, a cut-off end: every face whose centroid lies beyond the ``--cut-quantile``
  of the vertices along a random one of the model's principal axes, at one of its two ends (a hand, a foot,
  the tip of a tail or a wing is removed).

The copies are written as OFF under ``OUT/off/`` with the class file ``OUT/holed.cla`` (the classes of the
input), and a ``manifest.json`` lists each model's holes, removed faces and boundary edges.  Nothing is
written into the repository::

    python scripts/make_holed_collection.py --data ../shared/data/watertight --out /tmp/holed-watertight
    template-descriptor benchmark --data /tmp/holed-watertight --out /tmp/holed-results --workers 2
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from template_descriptor.datasets import ClassFile, Dataset  # noqa: E402
from template_descriptor.io import load_mesh, save_mesh  # noqa: E402
from template_descriptor.mesh import Mesh, edge_manifold_report, remove_unreferenced_vertices  # noqa: E402


def face_neighbours(F: np.ndarray) -> list[np.ndarray]:
    """For each face, the faces that share an edge with it."""
    m = F.shape[0]
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    face = np.tile(np.arange(m), 3)
    key = E[:, 0] * (int(F.max()) + 1) + E[:, 1]
    order = np.argsort(key, kind="stable")
    ks, fs = key[order], face[order]
    starts = np.flatnonzero(np.concatenate(([True], ks[1:] != ks[:-1], [True])))
    nb: list[list[int]] = [[] for _ in range(m)]
    for a, b in zip(starts[:-1], starts[1:]):
        group = fs[a:b].tolist()
        for f in group:
            nb[f].extend(g for g in group if g != f)
    return [np.array(x, dtype=np.int64) for x in nb]


def punch_holes(F: np.ndarray, n_holes: int, sizes: np.ndarray, rng: np.random.Generator,
                nb: list[np.ndarray]) -> np.ndarray:
    """The faces to remove: ``n_holes`` disjoint, non-touching patches of ``sizes[i]`` edge-connected faces."""
    removed = np.zeros(F.shape[0], dtype=bool)
    blocked = np.zeros(F.shape[0], dtype=bool)  # removed faces and their neighbours: holes never touch
    for size in sizes[:n_holes]:
        free = np.flatnonzero(~blocked)
        if free.size == 0:
            break
        patch = [int(rng.choice(free))]
        inside = {patch[0]}
        frontier = [patch[0]]
        while len(patch) < size and frontier:
            f = frontier.pop(int(rng.integers(len(frontier))))
            for g in nb[f].tolist():
                if g not in inside and not blocked[g] and len(patch) < size:
                    inside.add(g)
                    patch.append(g)
                    frontier.append(g)
        removed[patch] = True
        blocked[patch] = True
        for f in patch:
            blocked[nb[f]] = True
    return removed


def cut_end(V: np.ndarray, F: np.ndarray, quantile: float, rng: np.random.Generator) -> np.ndarray:
    """The faces beyond ``quantile`` of the vertices along a random principal axis, at a random end."""
    X = V - V.mean(axis=0)
    _, _, Wt = np.linalg.svd(X, full_matrices=False)
    axis = Wt[int(rng.integers(3))] * (1 if rng.random() < 0.5 else -1)
    t = X @ axis
    return (X[F].mean(axis=1) @ axis) > np.quantile(t, quantile)


def holed_copy(M: Mesh, rng: np.random.Generator, args) -> tuple[Mesh, dict]:
    n_holes = int(rng.integers(args.holes[0], args.holes[1] + 1))
    sizes = rng.integers(args.hole_faces[0], args.hole_faces[1] + 1, size=n_holes)
    drop = np.zeros(M.n_faces, dtype=bool)
    cut = bool(rng.random() < args.cut)
    if cut:
        drop |= cut_end(M.vertices, M.faces, args.cut_quantile, rng)
    F0 = M.faces[~drop]
    nb = face_neighbours(F0)
    holes = punch_holes(F0, n_holes, sizes, rng, nb)
    V, F, _ = remove_unreferenced_vertices(M.vertices, F0[~holes])
    rec = {"holes": n_holes, "hole_faces": int(holes.sum()), "cut_faces": int(drop.sum()), "cut": cut,
           "faces": int(F.shape[0]), "boundary_edges": int(edge_manifold_report(F)["boundary_edges"])}
    return Mesh(V, F, M.name), rec


def write_copies(ds, out: Path, make, args, cla: str) -> dict:
    """Each model of ``ds`` through ``make(mesh, rng, args) -> (copy, record)`` (rng seeded by ``args.seed`` and
    the model's row), written as ``out/off/NAME.off``, with the class file ``out/CLA`` and ``out/manifest.json``
    (the arguments and each model's record).  Returns the records."""
    (out / "off").mkdir(parents=True, exist_ok=True)
    manifest = {}
    for k, (path, name) in enumerate(zip(ds.paths, ds.names)):
        copy, rec = make(load_mesh(path), np.random.default_rng([args.seed, k]), args)
        save_mesh(out / "off" / f"{name}.off", copy)
        manifest[name] = rec
    ClassFile.from_labels(dict(zip(ds.names, ds.labels))).write(out / cla)
    (out / "manifest.json").write_text(json.dumps({"args": vars(args), "models": manifest}, indent=1))
    return manifest


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="a folder of meshes with its .cla class file")
    ap.add_argument("--out", required=True, help="output folder (outside the repository)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--holes", type=int, nargs=2, default=(5, 40), metavar=("MIN", "MAX"))
    ap.add_argument("--hole-faces", type=int, nargs=2, default=(1, 30), metavar=("MIN", "MAX"))
    ap.add_argument("--cut", type=float, default=0.25, help="share of the models with a cut-off end")
    ap.add_argument("--cut-quantile", type=float, default=0.97)
    args = ap.parse_args(argv)
    ds = Dataset.from_folder(args.data)
    if ds.labels is None:
        ap.error(f"{args.data}: no class file; the holed copies keep the classes, so one is needed")
    out = Path(args.out)
    manifest = write_copies(ds, out, holed_copy, args, "holed.cla")
    holes = np.array([r["holes"] for r in manifest.values()])
    bnd = np.array([r["boundary_edges"] for r in manifest.values()])
    print(f"{out}: {len(manifest)} holed copies; holes {holes.min()}-{holes.max()} (median {np.median(holes):.0f}); "
          f"boundary edges {bnd.min()}-{bnd.max()} (median {np.median(bnd):.0f}); "
          f"{sum(r['cut'] for r in manifest.values())} with a cut-off end")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
