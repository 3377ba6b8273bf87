"""Mapping: carry the model's feature f onto the template's vertices (the paper's §2.2).

Three schemes, each a plain function of arrays:

* :func:`mean_value_interpolation` -- Ju, Schaefer, Warren 2005 mean-value
  interpolation of per-vertex values of a closed mesh (the paper's choice);
* :func:`shepard_interpolation` -- Shepard's inverse-distance weights on
  area-uniform surface samples (:func:`sample_surface`);
* :func:`ray_projection` -- distance to the farthest intersection along rays
  from the origin (Saupe & Vranić 2001).
"""

from __future__ import annotations

from .mean_value import mean_value_interpolation, mean_value_reference
from .projection import ray_projection
from .shepard import sample_surface, shepard_interpolation

__all__ = [
    "mean_value_interpolation",
    "mean_value_reference",
    "shepard_interpolation",
    "sample_surface",
    "ray_projection",
]
