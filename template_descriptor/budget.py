"""Big meshes: the face budget above which a model is decimated before anything costly is done with it.

The descriptors are computed at a resolution of thousands of faces; nothing needs a scan's millions of faces
past reading and validating it.  :func:`within_budget` decimates a mesh above :data:`FACE_BUDGET` faces with
the quadric edge collapse of :func:`~template_descriptor.mesh.decimate` (fast-simplification, on the mesh in
:func:`locality_order`), before repair,
normalization and the families (:func:`~template_descriptor.pipeline.describe_model`); the repair record keeps
the face count read (:attr:`~template_descriptor.repair.RepairReport.decimated_from`).  A mesh within the budget
is passed on as the very same object, so its descriptors are bit-identical with or without the budget.

How the budget was chosen is measured in results/large_meshes.md (``python scripts/face_budget_study.py``).
"""

from __future__ import annotations

import numpy as np

from .mesh import Mesh, decimate, remove_unreferenced_vertices

__all__ = ["FACE_BUDGET", "within_budget", "locality_order"]

#: A mesh with more faces than this is decimated to this many before repair and description.  Above every
#: benchmark model (Watertight's largest has 55,644 faces, shapedb-dev's 86,361), so that their descriptors are
#: unchanged; models subdivided and decimated back to it describe as their originals do (results/large_meshes.md).
#: It is part of the descriptor cache's keys (:mod:`template_descriptor.batch`).
FACE_BUDGET = 100_000

#: fast-simplification's aggressiveness for it.  Its default, 7, left 6 non-manifold edges and 5 folded face
#: pairs on a Watertight model subdivided to 3.56 million faces (a flat, regular lattice, where every collapse
#: costs nothing), which then sent the model to the watertight remesh; 5 and 3 left it closed and manifold, in
#: the same time.
AGGRESSIVENESS = 5.0


def within_budget(mesh: Mesh, budget: int | None = None) -> tuple[Mesh, int]:
    """``mesh`` reduced to the face budget, and the number of faces it had (0 when it was within it).

    Parameters
    ----------
    mesh : Mesh
    budget : int, optional
        Default :data:`FACE_BUDGET` (read at call time).

    Returns
    -------
    mesh : Mesh
        ``mesh`` itself when it has at most ``budget`` faces, else its decimation to ``budget`` faces with the
        same name.  Faces the collapse folded onto each other (two faces on the same three vertices wound
        opposite ways, no volume between them, which it can leave on a closed surface) are dropped in pairs.
    decimated_from : int
        ``mesh.n_faces`` when it was decimated, else 0.
    """
    budget = FACE_BUDGET if budget is None else int(budget)
    if mesh.n_faces <= budget:
        return mesh, 0
    V, F = decimate(*locality_order(mesh.vertices, mesh.faces), budget, agg=AGGRESSIVENESS)
    _, inv, count = np.unique(np.sort(F, axis=1), axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    odd = ((F[:, 0] > F[:, 1]).astype(np.int64) + (F[:, 1] > F[:, 2]) + (F[:, 0] > F[:, 2])) % 2  # winding parity
    folded = (count[inv] == 2) & (np.bincount(inv, weights=odd)[inv] == 1)  # a pair wound opposite ways
    if folded.any():
        V, F, _ = remove_unreferenced_vertices(V, F[~folded])
    return Mesh(V, F, mesh.name), mesh.n_faces


def _spread_bits(q: np.ndarray) -> np.ndarray:
    """The 21 low bits of each uint64 of ``q`` spread to every third bit (bit i to bit 3i)."""
    q = q & np.uint64(0x1FFFFF)
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        q = (q | (q << np.uint64(shift))) & np.uint64(mask)
    return q


def locality_order(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same mesh with its vertices in Morton (Z-curve) order of their positions and its faces by first vertex.

    Nothing geometric changes: the vertices are permuted and the faces reindexed and reordered.  Neighbours on
    the surface then lie near each other in memory, which the edge collapse's passes over the faces depend on:
    a mesh read in a random vertex and face order (as the benchmark's are) is decimated more than twice as fast
    after it (the face-budget column of results/large_meshes.md, ``benchmarks/bench_large_mesh.py``).

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    V : (n, 3) float64
        ``V[perm]`` for the Morton order ``perm`` (21 bits a coordinate, over the bounding box).
    F : (m, 3) int64
        The faces on the new indices (each face's corners in their order: the winding is kept), sorted by
        their smallest vertex index.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    lo = V.min(axis=0)
    scale = (2**21 - 1) / max(float(np.ptp(V, axis=0).max()), 1e-300)
    q = ((V - lo) * scale).astype(np.uint64)
    code = _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << np.uint64(1)) | (_spread_bits(q[:, 2]) << np.uint64(2))
    perm = np.argsort(code, kind="stable")
    rank = np.empty_like(perm)
    rank[perm] = np.arange(perm.size)
    F = rank[F]
    first = F.min(axis=1).astype(np.int32 if perm.size < 2**31 else np.int64)  # int32 sorts in half the time
    return np.ascontiguousarray(V[perm]), np.ascontiguousarray(F[np.argsort(first)])
