"""The Shape-DNA family (Reuter et al. 2006): the first non-zero Laplace–Beltrami eigenvalues of the surface.

Computed by :func:`template_descriptor.peers.shape_dna` (cotangent Laplacian, Voronoi mass matrix), reweighted
for the Euclidean distance (``shape_dna_weighting``).  Invariant to similarity transforms, defined on open
surfaces too; under ``repair="auto"`` it takes the watertight remesh of a soup (results/shapedb/peer_meshes.md)
and a holed scan as it is (results/holed.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..mesh import Mesh
from ..params import block_params, param
from ..peers import shape_dna
from . import FamilyBlock

__all__ = ["ShapeDNABlock", "blocks"]


@dataclass(frozen=True)
class ShapeDNABlock(FamilyBlock):
    """The Shape-DNA block: ``width`` eigenvalues, reweighted by ``weighting``."""

    width: int = param("n_eigenvalues").default
    weighting: str = param("shape_dna_weighting").default

    family = "shape-dna"

    @property
    def tag(self) -> str:
        return "peer:shape-dna"

    def params(self) -> dict:
        return block_params(self.family, {"n_eigenvalues": self.width, "shape_dna_weighting": self.weighting})

    def compute(self, S: Mesh) -> np.ndarray:
        return shape_dna(S, n=self.width, weighting=self.weighting)


def blocks(e) -> list[ShapeDNABlock]:
    return [ShapeDNABlock(e.n_eigenvalues, e.shape_dna_weighting)]
