"""Decimation that keeps a closed mesh closed (fast-simplification, checked and retried).

Quadric decimation (fast-simplification, a Garland–Heckbert QSlim port) can
break manifoldness: on benchmark model 201 it left one duplicated face pair (a
non-manifold edge) at several targets around 1,000 faces while a nearby
target was clean.  :func:`decimate_closed` therefore checks every result and
retries with nearby targets in a fixed, deterministic order.
"""

from __future__ import annotations

import logging

import numpy as np

from .errors import MeshError
from .mesh import Mesh, connected_components, edge_manifold_report

log = logging.getLogger(__name__)

__all__ = ["decimate_closed", "closed_mesh_problems"]


def closed_mesh_problems(mesh: Mesh) -> list[str]:
    """What keeps a mesh from being closed, edge-manifold and in one piece (empty when fine)."""
    rep = edge_manifold_report(mesh.faces)
    problems = [f"{v} {k.replace('_', ' ')}" for k, v in rep.items() if v]
    n_comp = int(np.unique(connected_components(mesh.faces, mesh.n_vertices)).size)
    if n_comp != 1:
        problems.append(f"{n_comp} connected components")
    return problems


def _retry_targets(target: int, tries: int, spread: float = 0.05) -> list[int]:
    """target, then target·(1 ± 5 %), target·(1 ± 10 %), … alternating (deterministic)."""
    out = [target]
    for k in range(1, tries):
        step = max(1, round(target * spread * ((k + 1) // 2)))
        out.append(target + step if k % 2 else target - step)
    return out


#: fast-simplification aggressiveness values tried in turn (7 is the library's default).
AGGRESSIVENESS = (7.0, 5.0, 9.0, 3.0)


def decimate_closed(mesh: Mesh, target_faces: int, *, tries: int = 9,
                    aggressiveness: tuple[float, ...] = AGGRESSIVENESS) -> Mesh:
    """Decimate to about ``target_faces`` faces, keeping the mesh closed, edge-manifold and connected.

    Parameters
    ----------
    mesh : Mesh
        A closed, edge-manifold mesh.
    target_faces : int
        Wanted face count (a closed genus-0 mesh with n vertices has 2n - 4 faces).
    tries : int, default 9
        Targets tried per aggressiveness: the target, then ±5 %, ±10 %, … of
        it (up to ±20 %: a small change of target rarely changes the outcome,
        on model 121 every target from 1,200 to 2,500 faces failed at
        aggressiveness 7 and 3,000 worked).
    aggressiveness : tuple of float
        fast-simplification aggressiveness values, tried in this order (on
        model 201 every target failed at 7 and every one worked at 5).
        A result is accepted when it has no defect and its face count is
        within 10 % of the target.

    Returns
    -------
    Mesh
        The first result without defects; unused vertices are dropped.

    Raises
    ------
    MeshError
        If every try leaves a defect; the message lists what each try left.
    """
    import fast_simplification

    if target_faces >= mesh.n_faces:
        return mesh
    if target_faces < 4:
        raise ValueError(f"target_faces must be at least 4, got {target_faces}")
    report = []
    tries_list = [(agg, t) for agg in aggressiveness for t in _retry_targets(int(target_faces), tries)]
    for agg, t in tries_list:
        reduction = 1.0 - t / mesh.n_faces
        V, F = fast_simplification.simplify(np.array(mesh.vertices, np.float64), np.array(mesh.faces, np.int64),
                                            target_reduction=float(np.clip(reduction, 0.0, 0.999)), agg=agg)
        used = np.unique(F)
        remap = np.full(V.shape[0], -1, np.int64)
        remap[used] = np.arange(used.size)
        out = Mesh(V[used], remap[F], mesh.name)
        problems = closed_mesh_problems(out)
        if abs(out.n_faces - t) > 0.1 * t:
            problems.append(f"{out.n_faces} faces reached")
        if not problems:
            if (agg, t) != tries_list[0]:
                log.info("%s: decimation to %d faces was defective; aggressiveness %g and %d faces worked",
                         mesh.name, target_faces, agg, t)
            return out
        report.append(f"{t} faces at aggressiveness {agg:g}: {', '.join(problems)}")
    raise MeshError(
        f"decimating {mesh.name or 'the mesh'} ({mesh.n_faces} faces) never gave a closed, edge-manifold, "
        f"connected mesh; tried {'; '.join(report)}. Try another target or repair the input first"
    )
