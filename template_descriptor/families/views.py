"""The views family: depth images and silhouettes of the mesh as it is, as flip-symmetric DFT magnitudes.

The recipe and its constants are :mod:`template_descriptor.views`; this module is its block.  The family takes
the mesh after basic repair (never the remesh of a soup), finds its own frame from the triangles, and describes
a point cloud by splats of its points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..mesh import Mesh
from ..params import block_params
from . import FamilyBlock

__all__ = ["ViewsBlock", "blocks", "identity_tag"]


@dataclass(frozen=True)
class ViewsBlock(FamilyBlock):
    """The views block (:func:`template_descriptor.views.views_block`)."""

    family = "views"

    @property
    def tag(self) -> str:
        from .. import views

        return views.tag()

    @property
    def width(self) -> int:
        from .. import views

        return views.width()

    def params(self) -> dict:
        return block_params(self.family, {})

    def compute(self, S: Mesh) -> np.ndarray:
        from .. import views

        return views.views_block(S.vertices, S.faces)

    def compute_points(self, points: np.ndarray) -> np.ndarray:
        """The block of a point cloud (:func:`~template_descriptor.views.points_block`: point splats)."""
        from .. import views

        return views.points_block(points)


def blocks(e) -> list[ViewsBlock]:
    return [ViewsBlock()]


def identity_tag() -> str:
    """The recipe's tag, saved in the descriptors' identity: the family has no parameters, its constants are its
    identity."""
    from .. import views

    return views.tag()
