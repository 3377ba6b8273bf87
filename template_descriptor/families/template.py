"""The template family (paper §2): |p| on the model, carried onto a template, expanded in its harmonics.

For a model S and a template T:

1. S' = normalize(S) (centre of mass, continuous PCA, unit variance);
2. f(p) = |p| on S' (selection);
3. f̂ on T's vertices by mean-value interpolation of f's vertex values, by Shepard interpolation of f on
   area-uniform samples, or by ray projection (mapping: :func:`map_feature`);
4. g = f̂ / f_T, c_i = gᵀ R φ_i for i = 1..N, times T's scale constant so that g ≡ 1 gives (1, 0, …, 0)
   (signal processing: :meth:`TemplateBlock.finish`).

One block per template; several templates' blocks are concatenated in the given order, and the per-template
scale makes them comparable.  Mean-value blocks with the same tolerance, and Shepard blocks with the same
samples, are evaluated together by :func:`template_descriptor.descriptor.describe_blocks`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import mapping as mp
from ..errors import ParameterError
from ..features import get_feature
from ..mesh import Mesh, require_closed_manifold
from ..params import block_params, param
from ..template import Template
from . import FamilyBlock

__all__ = ["map_feature", "TemplateBlock", "blocks"]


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


@dataclass(frozen=True)
class TemplateBlock(FamilyBlock):
    """One template's block of the descriptor: a template, a mapping and its parameters.

    Mean-value blocks with the same tolerance are evaluated together by
    :func:`~template_descriptor.descriptor.describe_blocks` (``mean_value_tolerance`` says which can be); the
    others use :meth:`compute`.  Only the mean-value mapping needs a closed surface (``needs_closed``).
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
        """The family's row says ``closed`` for its default mapping; Shepard and projection take any surface."""
        return self.mapping == "mean-value"

    @property
    def closes_soups(self) -> bool:
        return False

    @property
    def mean_value_tolerance(self) -> float | None:
        """The far-field tolerance of a mean-value block (its group in ``describe_blocks``), else None."""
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


def blocks(e) -> list[TemplateBlock]:
    """One block per template of a :class:`~template_descriptor.estimator.TemplateDescriptor` ``e``."""
    return [TemplateBlock(T, e.mapping, e.alpha, e.samples, e.random_state, e.tolerance) for T in e.template_objects()]
