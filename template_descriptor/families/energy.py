"""The energy family: rotation-invariant harmonic energies of |p| on concentric spheres (no PCA).

‖c_l‖^½ per degree l of g = f̂ / r on concentric icospheres of radius r (:mod:`template_descriptor.invariant`),
f̂ the mean-value interpolant of |p|.  It needs a closed surface and a model that is centred and scaled but not
rotated (the row's ``pose``: :func:`~template_descriptor.pipeline.describe_model` normalizes it without PCA).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import mapping as mp
from ..features import get_feature
from ..mesh import Mesh, require_closed_manifold
from ..params import block_params, param
from . import FamilyBlock

__all__ = ["EnergyBlock", "blocks"]


@dataclass(frozen=True)
class EnergyBlock(FamilyBlock):
    """The sphere energies of a closed model, the mean-value mapping at ``tolerance``."""

    tolerance: float = param("tolerance").default

    family = "energy"

    @property
    def tag(self) -> str:
        from .. import invariant as inv

        return (f"energy:L{inv.DEGREES}:level{inv.LEVEL}:r{','.join(f'{r:g}' for r in inv.RADII)}"
                ":distance:g=f/r:sqrt-norm")

    @property
    def width(self) -> int:
        from .. import invariant as inv

        return inv.DEGREES * len(inv.RADII)

    def params(self) -> dict:
        return block_params(self.family, {"tolerance": self.tolerance})

    def compute(self, S: Mesh) -> np.ndarray:
        """The block of a model S that is centred and scaled (``normalize(S, rotate=False)``), closed."""
        from .. import invariant as inv

        require_closed_manifold(S, purpose="mean-value interpolation")
        f = get_feature("distance")(S.vertices)
        f_hat = mp.mean_value_interpolation(S.vertices, S.faces, f, inv.shell_points(), tolerance=self.tolerance)
        return inv.energy_block(f_hat)


def blocks(e) -> list[EnergyBlock]:
    return [EnergyBlock(e.tolerance)]
