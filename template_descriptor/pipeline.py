"""One model through the method: load → repair → normalize → descriptor blocks.

This is the only place a single model is described.  The estimator
(:meth:`TemplateDescriptor.describe_one <template_descriptor.estimator.TemplateDescriptor.describe_one>`),
the batches and their worker processes (:mod:`template_descriptor.batch`) and the Dask tasks
(:mod:`template_descriptor.cluster`) all call :func:`describe_model`.

Input repair sits before normalization, at the mesh boundary: each block says whether it needs a
closed surface (``needs_closed``: the mean-value mapping does), and gets the least-changed mesh it
can use (:func:`~template_descriptor.repair.prepare`).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence

import numpy as np

from .budget import within_budget
from .descriptor import describe_blocks
from .errors import ArgumentTypeError
from .io import load_mesh
from .mesh import Mesh, normalize, warn_if_several_pieces
from .repair import RepairReport, soup_mesh
from .repair import prepare as repair_mesh

log = logging.getLogger(__name__)

__all__ = ["needs_closed", "describe_model", "suspicious", "check_blocks"]


def needs_closed(blocks: Sequence) -> bool:
    """Whether any of the blocks needs a closed, edge-manifold surface."""
    return any(b.needs_closed for b in blocks)


def describe_model(item: Mesh | str | os.PathLike, blocks: Sequence, repair: str = "auto", *,
                   normalized: bool = False) -> tuple[list[np.ndarray], RepairReport]:
    """The blocks of one model, and what repair did to it.

    Each block gets the least-changed mesh it can use (:func:`~template_descriptor.repair.prepare`): the
    blocks that need a closed surface (the mean-value mapping) the mesh closed where it must be; the
    peers (Shape-DNA, D2; ``closes_soups``) the watertight remesh wherever ``"auto"`` remeshes the model
    and otherwise the repaired mesh as it is; the others (Shepard, projection) the repaired mesh.  A mesh
    that needs no repair is the one mesh of every block.  A ``rotation_free`` block (the sphere energies,
    :class:`~template_descriptor.descriptor.EnergyBlock`) gets its mesh centred and scaled, not rotated.

    Parameters
    ----------
    item : Mesh or path
        The model S, or its file (read with :func:`~template_descriptor.io.load_mesh`).
    blocks : sequence
        Descriptor blocks (:func:`~template_descriptor.descriptor.family_blocks`).
    repair : {"none", "basic", "auto", "full"}, default "auto"
    normalized : bool, default False
        S is already normalized: skip normalization.

    Returns
    -------
    blocks : list of (width_j,) float64 arrays
    report : RepairReport

    Raises
    ------
    TemplateDescriptorError
        If the model cannot be read, repaired or described (the message names it).
    """
    if isinstance(item, Mesh):
        M, label = item, item.name or "mesh"
    elif isinstance(item, (str, os.PathLike)):
        M, label = load_mesh(item), str(item)
    else:
        raise ArgumentTypeError(f"need a Mesh or a mesh file, got {type(item).__name__}; "
                                "use load_mesh(path) or Mesh(V, F)")
    M, decimated_from = within_budget(M)  # a mesh above the face budget: decimated before anything costly
    closed_idx = [i for i, b in enumerate(blocks) if b.needs_closed]
    soup_idx = [i for i, b in enumerate(blocks) if not b.needs_closed and getattr(b, "closes_soups", False)]
    open_idx = [i for i, b in enumerate(blocks) if not b.needs_closed and i not in soup_idx]
    R, C, report = repair_mesh(M, repair, needs_closed=bool(closed_idx), needs_open=bool(open_idx),
                               closes_soups=bool(soup_idx), label=label)
    report.decimated_from = decimated_from
    out: list[np.ndarray | None] = [None] * len(blocks)
    warn_if_several_pieces(R)
    soup = soup_mesh(R, C, report)
    for idx, mesh in ((closed_idx, C), (soup_idx, soup), (open_idx, R)):
        free = [i for i in idx if getattr(blocks[i], "rotation_free", False)]
        for group, rotate in (([i for i in idx if i not in free], True), (free, False)):
            if not group:
                continue
            S = mesh if normalized else normalize(mesh, rotate=rotate)
            for i, v in zip(group, describe_blocks(S, [blocks[i] for i in group])):
                out[i] = v
    return out, report  # type: ignore[return-value]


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
        why = suspicious(block)
        if why:
            what = getattr(getattr(b, "template", None), "name", None) or b.family
            out.append(f"its {what} descriptor {why} (a flat or degenerate model?)")
            log.warning("%s: %s", name, out[-1])
    return out
