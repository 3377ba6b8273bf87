"""The descriptor row: the blocks of the chosen families, made and evaluated together.

A model's row concatenates *blocks*, family by family (:mod:`template_descriptor.families`: one module per
family, one table, :data:`~template_descriptor.families.FAMILIES`): one block per template for the paper's
template family (selection → mapping → expansion, :mod:`template_descriptor.families.template`), one block for each
other family (Shape-DNA, D2, the sphere energies, the views).  A block is an object with ``family``, ``tag``,
``width``, ``needs_closed``, ``params()`` and ``compute(S)`` (and, from its family's row, ``closes_soups``: takes
the watertight remesh of a polygon soup, ``rotation_free``: takes the model centred and scaled but not rotated,
``takes_points``: describes point clouds too; :mod:`template_descriptor.pipeline`), made from a
:class:`~template_descriptor.estimator.TemplateDescriptor` by :func:`family_blocks`.  One model goes through
:mod:`template_descriptor.pipeline`, many through :mod:`template_descriptor.batch`.
"""

from __future__ import annotations

import importlib
import logging
from collections.abc import Sequence

import numpy as np

from . import mapping as mp
from .families import family
from .families.d2 import D2Block
from .families.energy import EnergyBlock
from .families.shape_dna import ShapeDNABlock
from .families.template import TemplateBlock, map_feature
from .families.views import ViewsBlock
from .features import get_feature
from .mesh import Mesh, require_closed_manifold
from .params import MAPPINGS

log = logging.getLogger(__name__)

__all__ = ["MAPPINGS", "map_feature", "TemplateBlock", "ShapeDNABlock", "D2Block", "EnergyBlock", "ViewsBlock",
           "family_blocks", "family_identity_tags", "family_columns", "describe_blocks"]


def family_blocks(estimator) -> list:
    """The blocks of a :class:`~template_descriptor.estimator.TemplateDescriptor`, family by family in
    ``estimator.families`` order: each family's row names its module, whose ``blocks(estimator)`` makes them."""
    out: list = []
    for name in estimator.families:
        out += _family_module(name).blocks(estimator)
    return out


def _family_module(name: str):
    """The module of the family called ``name``, named by its row of the table."""
    return importlib.import_module(f"{__package__}.families.{family(name).module}")


def family_identity_tags(families: Sequence[str]) -> dict[str, str]:
    """What the families' modules add to a descriptor's identity (``identity_tag()``: the views recipe's tag), by
    family name, for the families that have one."""
    out = {}
    for name in families:
        module = _family_module(name)
        if hasattr(module, "identity_tag"):
            out[name] = module.identity_tag()
    return out


def family_columns(blocks: Sequence, families: Sequence[str] | None = None) -> dict[str, slice]:
    """The columns of each family in a row that concatenates ``blocks`` (families in block order by default)."""
    names = list(families) if families is not None else list(dict.fromkeys(b.family for b in blocks))
    cols, start = {}, 0
    for fam in names:
        w = sum(b.width for b in blocks if b.family == fam)
        cols[fam] = slice(start, start + w)
        start += w
    return cols


def describe_blocks(S: Mesh, blocks: Sequence) -> list[np.ndarray]:
    """The blocks of a normalized model.

    Mean-value blocks with the same tolerance are evaluated in one kernel call on the stacked
    vertices of their templates (the per-vertex set-up of the model is then shared); Shepard
    blocks with the same samples and seed share one draw of the samples and one kernel pass for
    all their exponents (Table 1's α = 1, 2, 3); each block gets the same bits as alone.  The
    others go through their ``compute``.

    Parameters
    ----------
    S : Mesh
        The model, already normalized.
    blocks : sequence
        :class:`TemplateBlock`, a family's block, or any object with ``tag``, ``width``,
        ``needs_closed``, ``params()``, ``compute(S)`` and ``mean_value_tolerance`` (None, or a
        tolerance together with ``template`` and ``finish(f_hat)``); optionally ``shepard_samples``
        (None, or ``(samples, random_state)`` together with ``template``, ``alpha`` and ``finish``).

    Returns
    -------
    list of (width_j,) arrays, one per block, in order.
    """
    out: list[np.ndarray | None] = [None] * len(blocks)
    mv = [i for i, b in enumerate(blocks) if b.mean_value_tolerance is not None]
    if mv:
        require_closed_manifold(S, purpose="mean-value interpolation")
        f = get_feature("distance")(S.vertices)
        for tol in sorted({blocks[i].mean_value_tolerance for i in mv}):
            idx = [i for i in mv if blocks[i].mean_value_tolerance == tol]
            P = np.vstack([blocks[i].template.vertices for i in idx])
            f_hat = mp.mean_value_interpolation(S.vertices, S.faces, f, P, tolerance=tol)
            start = 0
            for i in idx:
                n = blocks[i].template.n_vertices
                out[i] = blocks[i].finish(f_hat[start:start + n])
                start += n
    sh = [i for i, b in enumerate(blocks) if getattr(b, "shepard_samples", None) is not None]
    for key in dict.fromkeys(blocks[i].shepard_samples for i in sh):
        idx = [i for i in sh if blocks[i].shepard_samples == key]
        # one draw of samples, one pass over them for every exponent and template vertex
        pts, _ = mp.sample_surface(S.vertices, S.faces, key[0], seed=key[1])
        templates = list({id(blocks[i].template): blocks[i].template for i in idx}.values())
        alphas = sorted({float(blocks[i].alpha) for i in idx})
        f_hat = mp.shepard_interpolation(pts, get_feature("distance")(pts), np.vstack([T.vertices for T in templates]),
                                         alpha=alphas)
        starts = np.cumsum([0] + [T.n_vertices for T in templates])
        for i in idx:
            t = next(j for j, T in enumerate(templates) if T is blocks[i].template)
            out[i] = blocks[i].finish(f_hat[alphas.index(float(blocks[i].alpha)), starts[t]:starts[t + 1]])
    for i, b in enumerate(blocks):
        if out[i] is None:
            out[i] = np.asarray(b.compute(S), dtype=np.float64)
    return out  # type: ignore[return-value]
