"""Big meshes: the face budget above which a model is decimated before anything costly is done with it.

The descriptors are computed at a resolution of thousands of faces; nothing needs a scan's millions of faces
past reading and validating it.  :func:`within_budget` decimates a mesh above :data:`FACE_BUDGET` faces with
the quadric edge collapse of :func:`~template_descriptor.mesh.decimate` (fast-simplification), before repair,
normalization and the families (:func:`~template_descriptor.pipeline.describe_model`); the repair record keeps
the face count read (:attr:`~template_descriptor.repair.RepairReport.decimated_from`).  A mesh within the budget
is passed on as the very same object, so its descriptors are bit-identical with or without the budget.

How the budget was chosen is measured in results/large_meshes.md (``python scripts/face_budget_study.py``).
"""

from __future__ import annotations

import numpy as np

from .mesh import Mesh, decimate, remove_unreferenced_vertices

__all__ = ["FACE_BUDGET", "within_budget"]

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
    V, F = decimate(mesh.vertices, mesh.faces, budget, agg=AGGRESSIVENESS)
    _, inv, count = np.unique(np.sort(F, axis=1), axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    odd = ((F[:, 0] > F[:, 1]).astype(np.int64) + (F[:, 1] > F[:, 2]) + (F[:, 0] > F[:, 2])) % 2  # winding parity
    folded = (count[inv] == 2) & (np.bincount(inv, weights=odd)[inv] == 1)  # a pair wound opposite ways
    if folded.any():
        V, F, _ = remove_unreferenced_vertices(V, F[~folded])
    return Mesh(V, F, mesh.name), mesh.n_faces
