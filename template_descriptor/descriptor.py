"""The descriptor: selection → mapping → expansion, for one template or several, and the peer families.

For a model S and a template T (paper §2):

1. S' = normalize(S) (centre of mass, continuous PCA, unit variance);
2. f(p) = |p| on S' (selection);
3. f̂ on T's vertices by mean-value interpolation of f's vertex values, by
   Shepard interpolation of f on area-uniform samples, or by ray projection
   (mapping);
4. g = f̂ / f_T, c_i = gᵀ R φ_i for i = 1..N, times T's scale constant so that
   g ≡ 1 gives (1, 0, …, 0) (signal processing).

Descriptors for several templates are concatenated in the given order; the
per-template scale makes their blocks comparable.  Each template (or peer
family: Shape-DNA, D2, the sphere energies, the views) is one *block*: an object with ``family``, ``tag``,
``width``, ``needs_closed``, ``params()`` and ``compute(S)`` (and optionally ``closes_soups``: takes the
watertight remesh of a polygon soup, and ``rotation_free``: takes the model centred and scaled but not
rotated, :mod:`template_descriptor.pipeline`), built from a
:class:`~template_descriptor.estimator.TemplateDescriptor` by :func:`family_blocks`.
One model goes through :mod:`template_descriptor.pipeline`, many through
:mod:`template_descriptor.batch`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from . import mapping as mp
from .errors import ParameterError
from .features import get_feature
from .mesh import Mesh, require_closed_manifold
from .params import MAPPINGS, block_params, param
from .peers import d2_histogram, d2_points, shape_dna
from .template import Template

log = logging.getLogger(__name__)

__all__ = ["MAPPINGS", "map_feature", "TemplateBlock", "PeerBlock", "EnergyBlock", "ViewsBlock", "family_blocks",
           "family_columns", "describe_blocks"]


def map_feature(
    S: Mesh,
    template: Template,
    mapping: str = "mean-value",
    *,
    alpha: float = param("alpha").default,
    samples: int = param("samples").default,
    random_state: int = param("random_state").default,
    tolerance: float = param("tolerance").default,
    feature: str = "distance",
) -> np.ndarray:
    """The mapped feature f̂ on the template's vertices.

    Parameters
    ----------
    S : Mesh
        The model, **already normalized** (see :func:`~template_descriptor.mesh.normalize`).
    template : Template
    mapping : {"mean-value", "shepard", "projection"}
        ``"mean-value"``: f at S's vertices, mean-value interpolated at T's
        vertices (S must be closed and edge-manifold).
        ``"shepard"``: f at ``samples`` area-uniform samples (seeded by
        ``random_state``), Shepard-interpolated with weights |p - p_i|^-alpha.
        ``"projection"``: along the ray from the origin through each template
        vertex, the distance to the farthest intersection with S (0 where the
        ray misses S; Saupe–Vranić 2001).  Uses the feature |p| by definition.
    alpha, samples, random_state, tolerance
        As in :class:`~template_descriptor.estimator.TemplateDescriptor`.
    feature : str, default "distance"
        Feature name in :data:`template_descriptor.features.FEATURES`.

    Returns
    -------
    f_hat : (n_T,) float64
    """
    mapping = param("mapping").check(mapping)
    f = get_feature(feature)
    P = template.vertices
    if mapping == "mean-value":
        require_closed_manifold(S, purpose="mean-value interpolation")
        return mp.mean_value_interpolation(S.vertices, S.faces, f(S.vertices), P, tolerance=tolerance)
    if mapping == "shepard":
        pts, _ = mp.sample_surface(S.vertices, S.faces, int(samples), seed=random_state)
        return mp.shepard_interpolation(pts, f(pts), P, alpha=alpha)
    if feature != "distance":
        raise ParameterError("mapping='projection' is defined for the distance feature only")
    return mp.ray_projection(S.vertices, S.faces, P)


# ---------------------------------------------------------------------- blocks


@dataclass(frozen=True)
class TemplateBlock:
    """One template's block of the descriptor: a template, a mapping and its parameters.

    Mean-value blocks with the same tolerance are evaluated together by :func:`describe_blocks`
    (``mean_value_tolerance`` says which can be); the others use :meth:`compute`.  Only the
    mean-value mapping needs a closed surface (``needs_closed``).
    """

    template: Template
    mapping: str = "mean-value"
    alpha: float = param("alpha").default
    samples: int = param("samples").default
    random_state: int = param("random_state").default
    tolerance: float = param("tolerance").default

    family = "template"

    def params(self) -> dict:
        """The parameters that identify this block in the cache."""
        return block_params(self.mapping, dict(alpha=self.alpha, samples=self.samples,
                                               random_state=self.random_state, tolerance=self.tolerance))

    @property
    def tag(self) -> str:
        return f"{self.template.fingerprint()}:{self.template.basis.checksum}"

    @property
    def width(self) -> int:
        return self.template.n_harmonics

    @property
    def needs_closed(self) -> bool:
        return self.mapping == "mean-value"

    @property
    def mean_value_tolerance(self) -> float | None:
        """The far-field tolerance of a mean-value block (its group in :func:`describe_blocks`), else None."""
        return self.tolerance if self.mapping == "mean-value" else None

    @property
    def shepard_samples(self) -> tuple[int, int] | None:
        """(samples, random_state) of a Shepard block: blocks with the same pair share their samples p_i."""
        return (int(self.samples), int(self.random_state)) if self.mapping == "shepard" else None

    def finish(self, f_hat: np.ndarray) -> np.ndarray:
        """The block from f̂ on the template's vertices: scale · (gᵀ R φ_i), g = f̂ / f_T."""
        return self.template.expand(f_hat / self.template.f_T)

    def compute(self, S: Mesh) -> np.ndarray:
        """The block for a normalized model S."""
        return self.finish(map_feature(S, self.template, self.mapping, alpha=self.alpha, samples=self.samples,
                                       random_state=self.random_state, tolerance=self.tolerance))


@dataclass(frozen=True)
class PeerBlock:
    """A peer family's block (Shape-DNA or D2, :mod:`template_descriptor.peers`), computed on the normalized model.

    Both peers are invariant to similarity transforms, so normalizing first changes nothing but rounding,
    and both are defined on open surfaces too (``needs_closed`` is False).  Under ``repair="auto"`` they
    take the watertight remesh wherever a soup is remeshed (``closes_soups``; a closed mesh or a holed surface,
    a scan with holes, they take as it is), which retrieves better on soups (results/shapedb/peer_meshes.md)
    and keeps a scan's own spectrum (results/holed.md).
    """

    family: str
    width: int
    random_state: int = param("random_state").default
    weighting: str = param("shape_dna_weighting").default

    mean_value_tolerance = None
    needs_closed = False
    closes_soups = True

    @property
    def tag(self) -> str:
        return f"peer:{self.family}"

    def params(self) -> dict:
        width = {"shape-dna": "n_eigenvalues", "d2": "d2_bins"}[self.family]
        return block_params(self.family, {width: self.width, "random_state": self.random_state,
                                          "shape_dna_weighting": self.weighting})

    @property
    def takes_points(self) -> bool:
        """D2 is defined on points too (pairs of the cloud's points); Shape-DNA needs a surface."""
        return self.family == "d2"

    def compute(self, S: Mesh) -> np.ndarray:
        if self.family == "shape-dna":
            return shape_dna(S, n=self.width, weighting=self.weighting)
        return d2_histogram(S, bins=self.width, seed=self.random_state)

    def compute_points(self, points: np.ndarray) -> np.ndarray:
        """The D2 block of a point cloud (:func:`~template_descriptor.peers.d2_points`)."""
        return d2_points(points, bins=self.width, seed=self.random_state)


@dataclass(frozen=True)
class EnergyBlock:
    """The rotation-invariant family: ‖c_l‖^½ per degree l of g = f̂ / r on concentric icospheres of radius r
    (:mod:`template_descriptor.invariant`).

    It needs a closed surface (mean-value mapping) and a model that is centred and scaled but **not**
    rotated (``rotation_free``: :func:`~template_descriptor.pipeline.describe_model` normalizes it without PCA).
    """

    tolerance: float = param("tolerance").default

    family = "energy"
    needs_closed = True
    rotation_free = True
    mean_value_tolerance = None

    @property
    def tag(self) -> str:
        from . import invariant as inv

        return (f"energy:L{inv.DEGREES}:level{inv.LEVEL}:r{','.join(f'{r:g}' for r in inv.RADII)}"
                ":distance:g=f/r:sqrt-norm")

    @property
    def width(self) -> int:
        from . import invariant as inv

        return inv.DEGREES * len(inv.RADII)

    def params(self) -> dict:
        return block_params("energy", {"tolerance": self.tolerance})

    def compute(self, S: Mesh) -> np.ndarray:
        """The block of a model S that is centred and scaled (``normalize(S, rotate=False)``), closed."""
        from . import invariant as inv

        require_closed_manifold(S, purpose="mean-value interpolation")
        f = get_feature("distance")(S.vertices)
        f_hat = mp.mean_value_interpolation(S.vertices, S.faces, f, inv.shell_points(), tolerance=self.tolerance)
        return inv.energy_block(f_hat)


@dataclass(frozen=True)
class ViewsBlock:
    """The view family (:mod:`template_descriptor.views`): depth images and silhouettes along the principal axes
    and the cube diagonals, as flip-symmetric DFT magnitudes.

    It takes the mesh as it is (after ``basic`` repair): no closed surface (``needs_closed``), never the remesh of a
    soup (``closes_soups`` False), and finds its own frame from the triangles (``rotation_free``: the pipeline
    does not rotate it first).
    """

    family = "views"
    needs_closed = False
    closes_soups = False
    rotation_free = True
    takes_points = True
    mean_value_tolerance = None

    @property
    def tag(self) -> str:
        from . import views

        return views.tag()

    @property
    def width(self) -> int:
        from . import views

        return views.width()

    def params(self) -> dict:
        return block_params("views", {})

    def compute(self, S: Mesh) -> np.ndarray:
        from . import views

        return views.views_block(S.vertices, S.faces)

    def compute_points(self, points: np.ndarray) -> np.ndarray:
        """The views block of a point cloud (:func:`~template_descriptor.views.points_block`: point splats)."""
        from . import views

        return views.points_block(points)


def family_blocks(estimator) -> list:
    """The blocks of a :class:`~template_descriptor.estimator.TemplateDescriptor`, family by family in
    ``estimator.families`` order."""
    e = estimator
    out: list = []
    for fam in e.families:
        if fam == "template":
            out += [TemplateBlock(T, e.mapping, e.alpha, e.samples, e.random_state, e.tolerance)
                    for T in e.template_objects()]
        elif fam == "shape-dna":
            out.append(PeerBlock("shape-dna", e.n_eigenvalues, e.random_state, e.shape_dna_weighting))
        elif fam == "energy":
            out.append(EnergyBlock(e.tolerance))
        elif fam == "views":
            out.append(ViewsBlock())
        else:
            out.append(PeerBlock("d2", e.d2_bins, e.random_state))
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
        :class:`TemplateBlock`, :class:`PeerBlock`, or any object with ``tag``, ``width``,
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
