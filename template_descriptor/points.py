"""Point clouds: models given as points with no faces (a vertex-only PLY, a scan before meshing).

A :class:`PointCloud` is what :func:`~template_descriptor.io.load_model` returns for a file that holds
points only.  The families that take points say so (``takes_points``: D2 from point pairs, the views family
from point splats); the others need a surface, and :func:`~template_descriptor.pipeline.describe_model` refuses
a point cloud for them with a message naming the families that take it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import MeshError
from .mesh import MAX_ELEMENTS

__all__ = ["PointCloud", "MIN_POINTS"]

#: Fewer points than this are refused: no shape to describe.
MIN_POINTS = 4


@dataclass(frozen=True)
class PointCloud:
    """Points ``(n, 3)`` float64 of a model, with no faces.

    Parameters
    ----------
    points : (n, 3) array_like of float
        Finite coordinates; at least :data:`MIN_POINTS` of them, not all equal.
    name : str, optional

    Raises
    ------
    MeshError
        If the array is not (n, 3), not finite, too small or all one point.

    Examples
    --------
    >>> import numpy as np
    >>> PointCloud(np.eye(4, 3), "four").n_points
    4
    """

    points: np.ndarray
    name: str = ""

    def __post_init__(self) -> None:
        what = f"point cloud {self.name!r}" if self.name else "point cloud"
        try:
            P = np.array(self.points, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise MeshError(f"{what}: points are not numeric ({exc})") from None
        if P.ndim != 2 or P.shape[1] != 3:
            raise MeshError(f"{what}: points must have shape (n, 3), got {P.shape}")
        if P.shape[0] > MAX_ELEMENTS:
            raise MeshError(f"{what}: {P.shape[0]} points exceed the limit of {MAX_ELEMENTS}")
        if P.shape[0] < MIN_POINTS:
            raise MeshError(f"{what}: {P.shape[0]} points; a shape needs at least {MIN_POINTS}")
        if not np.isfinite(P).all():
            raise MeshError(f"{what}: some coordinates are NaN or infinite")
        if not np.ptp(P, axis=0).max() > 0:
            raise MeshError(f"{what}: every point is the same point; nothing to describe")
        P.setflags(write=False)
        object.__setattr__(self, "points", P)

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])
