"""The D2 family (Osada et al. 2002): the histogram of distances between random pairs of surface points.

Computed by :func:`template_descriptor.peers.d2_histogram` on a mesh and :func:`~template_descriptor.peers.d2_points`
on a point cloud, compared by the L1 distance of the PDFs.  Under ``repair="auto"`` it takes the watertight
remesh of a soup, as Shape-DNA does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..mesh import Mesh
from ..params import block_params, param
from ..peers import d2_histogram, d2_points
from . import FamilyBlock

__all__ = ["D2Block", "blocks"]


@dataclass(frozen=True)
class D2Block(FamilyBlock):
    """The D2 block: a ``width``-bin histogram of pairs drawn with ``random_state``."""

    width: int = param("d2_bins").default
    random_state: int = param("random_state").default

    family = "d2"

    @property
    def tag(self) -> str:
        return "peer:d2"

    def params(self) -> dict:
        return block_params(self.family, {"d2_bins": self.width, "random_state": self.random_state})

    def compute(self, S: Mesh) -> np.ndarray:
        return d2_histogram(S, bins=self.width, seed=self.random_state)

    def compute_points(self, points: np.ndarray) -> np.ndarray:
        """The block of a point cloud: pairs of its points."""
        return d2_points(points, bins=self.width, seed=self.random_state)


def blocks(e) -> list[D2Block]:
    return [D2Block(e.d2_bins, e.random_state)]
