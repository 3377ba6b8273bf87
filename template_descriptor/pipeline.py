"""One model through the method: load → repair → normalize → descriptor blocks.

This is the only place a single model is described.  The estimator
(:meth:`TemplateDescriptor.describe_one <template_descriptor.estimator.TemplateDescriptor.describe_one>`),
the batches and their worker processes (:mod:`template_descriptor.batch`) and the Dask tasks
(:mod:`template_descriptor.cluster`) all call :func:`describe_model`.

Input repair sits before normalization, at the mesh boundary: each block says whether it needs a
closed surface (``needs_closed``: the mean-value mapping does), and gets the least-changed mesh it
can use (:func:`~template_descriptor.repair.prepare`).

No model is refused while one family can describe it: under ``repair="auto"``, a model that no repair
closes without losing it (:func:`~template_descriptor.repair.close_surface` refuses) is described by
the families that take it as it is, and the blocks that need a closed surface come back as NaN
(:func:`is_missing`), the record saying why (``RepairReport.meshes``).  Under ``"none"``, ``"basic"`` and
``"full"`` a model those blocks cannot use is still refused with the advice of its level: the level was
asked for, and the advice (``--repair auto``) says how to get the model in.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence

import numpy as np

from .budget import within_budget
from .descriptor import describe_blocks
from .errors import ArgumentTypeError, MeshError
from .io import load_model
from .mesh import Mesh, normalize, warn_if_several_pieces
from .points import PointCloud
from .repair import RepairReport, soup_mesh
from .repair import prepare as repair_mesh

log = logging.getLogger(__name__)

__all__ = ["needs_closed", "describe_model", "is_missing", "missing_block", "suspicious", "check_blocks"]


def missing_block(width: int) -> np.ndarray:
    """The block of a family that could not describe a model: ``width`` NaNs (:func:`is_missing`)."""
    return np.full(int(width), np.nan)


def is_missing(block: np.ndarray) -> bool:
    """Whether a descriptor block is marked missing (every value NaN: :func:`missing_block`)."""
    block = np.asarray(block)
    return bool(block.size) and bool(np.isnan(block).all())


def _mesh_word(mesh: Mesh, original: Mesh, repaired: Mesh, closed: Mesh | None, report: RepairReport) -> str:
    """What a family's mesh is, for ``RepairReport.meshes``: ``"as is"``, ``"cleaned"``, ``"repaired by MeshFix"``,
    ``"holes filled"`` or ``"remeshed"``; ``"decimated from N faces"`` (and ``", cleaned"``) for a mesh that was
    above the face budget and is otherwise as it was."""
    if mesh is closed and closed is not original and closed is not repaired:  # the closed surface made for it
        return "holes filled" if report.closed_by == "meshfix" else "remeshed"
    if mesh is not original and mesh is not repaired:  # the peers' own remesh (a holed surface, modelled holes)
        return "remeshed"
    word = "as is" if mesh is original else "repaired by MeshFix" if report.meshfix_cleaned else "cleaned"
    if report.decimated_from:
        return f"decimated from {report.decimated_from} faces" + ("" if word == "as is" else f", {word}")
    return word


def needs_closed(blocks: Sequence) -> bool:
    """Whether any of the blocks needs a closed, edge-manifold surface."""
    return any(b.needs_closed for b in blocks)


def describe_model(item: Mesh | PointCloud | str | os.PathLike, blocks: Sequence, repair: str = "auto", *,
                   normalized: bool = False, missing_ok: bool | None = None) -> tuple[list[np.ndarray], RepairReport]:
    """The blocks of one model, and what repair did to it.

    Each block gets the least-changed mesh it can use (:func:`~template_descriptor.repair.prepare`): the
    blocks that need a closed surface (the mean-value mapping) the mesh closed where it must be; the
    peers (Shape-DNA, D2; ``closes_soups``) the watertight remesh wherever ``"auto"`` remeshes a soup, a holed
    surface's filled surface (its remesh where its holes look modelled: :func:`~template_descriptor.repair.soup_mesh`)
    and otherwise (a closed mesh) the repaired mesh as it is; the others (Shepard,
    projection) the repaired mesh.  A mesh that needs no repair is the one mesh of every block.  A
    ``rotation_free`` block (the sphere energies, :class:`~template_descriptor.families.energy.EnergyBlock`) gets
    its mesh centred and scaled, not rotated.

    Parameters
    ----------
    item : Mesh, PointCloud or path
        The model S (a Mesh, or a PointCloud for the families that take points), or its file (read with
        :func:`~template_descriptor.io.load_model`: a vertex-only PLY is a point cloud).
    blocks : sequence
        Descriptor blocks (:func:`~template_descriptor.descriptor.family_blocks`).
    repair : {"none", "basic", "auto", "full"}, default "auto"
    normalized : bool, default False
        S is already normalized: skip normalization.
    missing_ok : bool, optional
        Under ``"auto"``, whether the blocks that need a closed surface may come back missing when no
        repair closes the model.  Default: when some of ``blocks`` takes an open mesh (a family is left to
        describe it); a batch computing only the closed blocks of a row whose other blocks are cached
        passes True.

    Returns
    -------
    blocks : list of (width_j,) float64 arrays
        Under ``"auto"``, the blocks that need a closed surface of a model no repair closes are
        :func:`missing_block` (NaN); ``report.meshes`` says so and why.
    report : RepairReport
        With ``meshes``: per family, the mesh it was computed on.

    Raises
    ------
    TemplateDescriptorError
        If the model cannot be read, repaired or described (the message names it).
    """
    if isinstance(item, (Mesh, PointCloud)):
        M, label = item, item.name or ("mesh" if isinstance(item, Mesh) else "point cloud")
    elif isinstance(item, (str, os.PathLike)):
        M, label = load_model(item), str(item)
    else:
        raise ArgumentTypeError(f"need a Mesh, a PointCloud or a model file, got {type(item).__name__}; "
                                "use load_mesh(path) or Mesh(V, F)")
    if isinstance(M, PointCloud):
        return _describe_points(M, blocks, label, repair, missing_ok)
    M, decimated_from = within_budget(M)  # a mesh above the face budget: decimated before anything costly
    closed_idx = [i for i, b in enumerate(blocks) if b.needs_closed]
    soup_idx = [i for i, b in enumerate(blocks) if not b.needs_closed and getattr(b, "closes_soups", False)]
    open_idx = [i for i, b in enumerate(blocks) if not b.needs_closed and i not in soup_idx]
    missing = ""
    try:
        R, C, report = repair_mesh(M, repair, needs_closed=bool(closed_idx), needs_open=bool(open_idx),
                                   closes_soups=bool(soup_idx), label=label)
    except MeshError as exc:
        if missing_ok is None:
            missing_ok = len(closed_idx) < len(blocks)
        if repair != "auto" or not closed_idx or not missing_ok:
            raise  # asked-for level, or no family left that could describe the model
        # No repair closes it: the families that take it as it is describe it (the peers then take the
        # repaired mesh, as prepare gives them a soup whose remesh fails); a model none can use raises here.
        R, C, report = repair_mesh(M, repair, needs_closed=False, needs_open=True, closes_soups=False, label=label)
        why = str(exc)
        for head in (f"{label}: ", f"mesh {M.name!r}: ", "mesh: "):
            why = why[len(head):] if why.startswith(head) else why
        report.tried.append(why)
        missing = "missing: " + why.split(" (", 1)[0].split(";", 1)[0]
        log.warning("%s: the blocks that need a closed surface are left missing (%s)", label, why)
    report.decimated_from = decimated_from
    out: list[np.ndarray | None] = [None] * len(blocks)
    warn_if_several_pieces(R)
    soup = soup_mesh(R, C, report) if soup_idx else R  # (a holed surface's peers may need a remesh made)
    if missing:
        for i in closed_idx:
            out[i] = missing_block(blocks[i].width)
            report.meshes.setdefault(blocks[i].family, missing)
        closed_idx = []
    for idx, mesh in ((closed_idx, C), (soup_idx, soup), (open_idx, R)):
        for i in idx:
            report.meshes.setdefault(blocks[i].family, _mesh_word(mesh, M, R, C, report))
        free = [i for i in idx if getattr(blocks[i], "rotation_free", False)]
        for group, rotate in (([i for i in idx if i not in free], True), (free, False)):
            if not group:
                continue
            S = mesh if normalized else normalize(mesh, rotate=rotate)
            for i, v in zip(group, describe_blocks(S, [blocks[i] for i in group])):
                out[i] = v
    return out, report  # type: ignore[return-value]


def _describe_points(P: PointCloud, blocks: Sequence, label: str, repair: str,
                     missing_ok: bool | None) -> tuple[list[np.ndarray], RepairReport]:
    """The blocks of a point cloud: the blocks that take points (``takes_points``: D2, views) from them, nothing
    repaired.  The others need a surface: under ``"auto"``, where some block takes points (or ``missing_ok``),
    they come back missing, as a mesh's mean-value blocks do where no repair closes it; else a MeshError names
    the families that take points.  The record says which family saw the points."""
    need_surface = [i for i, b in enumerate(blocks) if not getattr(b, "takes_points", False)]
    if missing_ok is None:
        missing_ok = len(need_surface) < len(blocks)
    if need_surface and (repair != "auto" or not missing_ok):
        fams = list(dict.fromkeys(blocks[i].family for i in need_surface))
        raise MeshError(f"{label}: a point cloud ({P.n_points} points, no faces): the {', '.join(fams)} "
                        f"famil{'ies need' if len(fams) > 1 else 'y needs'} a surface; describe it with the "
                        "families that take points (--family d2,views)")
    report = RepairReport(level=repair, vertices_before=P.n_points, vertices_after=P.n_points)
    out = []
    for i, b in enumerate(blocks):
        if i in need_surface:
            out.append(missing_block(b.width))
            report.meshes.setdefault(b.family, "missing: a point cloud has no surface")
        else:
            out.append(np.asarray(b.compute_points(P.points), dtype=np.float64))
            report.meshes.setdefault(b.family, "points")
    return out, report


def suspicious(block: np.ndarray) -> str | None:
    """Why a descriptor block looks wrong (all zero, constant, not finite), or None."""
    if not np.all(np.isfinite(block)):
        return "has non-finite values"
    if not np.any(block):
        return "is all zero"
    if block.size > 1 and np.ptp(block) == 0:
        return "is constant"
    return None


def check_blocks(name: str, blocks: Sequence, values: Sequence[np.ndarray]) -> list[str]:
    """Warn (and return the warnings) for each block of one model that looks wrong (see :func:`suspicious`)."""
    out = []
    for b, block in zip(blocks, values):
        why = None if is_missing(block) else suspicious(block)  # a missing block is recorded, not suspicious
        if why:
            what = getattr(getattr(b, "template", None), "name", None) or b.family
            out.append(f"its {what} descriptor {why} (a flat or degenerate model?)")
            log.warning("%s: %s", name, out[-1])
    return out
