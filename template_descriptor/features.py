"""Selection: feature functions f : S → R on the (normalized) model (the paper's §2.1).

A feature is a callable taking points of the model's surface, (k, 3), and
returning their values, (k,).  The paper (after Saupe & Vranić 2001) uses the
distance to the centre of mass, f(p) = |p|, which on a normalized model is the
distance to the origin.  Constant and linear functions are useless here: both
interpolation schemes reproduce them exactly everywhere (paper, §2.1).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .errors import ParameterError

Feature = Callable[[np.ndarray], np.ndarray]

__all__ = ["Feature", "distance_to_origin", "FEATURES", "get_feature"]


def distance_to_origin(points: np.ndarray) -> np.ndarray:
    """f(p) = |p|, the distance to the centre of mass of a normalized model.

    Parameters
    ----------
    points : (k, 3) float

    Returns
    -------
    (k,) float64

    Examples
    --------
    >>> distance_to_origin(np.array([[3.0, 4.0, 0.0]]))
    array([5.])
    """
    return np.linalg.norm(np.asarray(points, dtype=np.float64), axis=1)


#: Features by name; add new ones here (they must be functions of position).
FEATURES: dict[str, Feature] = {"distance": distance_to_origin}


def get_feature(name: str | Feature) -> Feature:
    """Look a feature up by name (or pass a callable through)."""
    if callable(name):
        return name
    try:
        return FEATURES[name]
    except KeyError:
        raise ParameterError(f"unknown feature {name!r}; known features: {', '.join(FEATURES)}") from None
