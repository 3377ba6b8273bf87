"""Shepard interpolation of surface samples (the paper's §2.2, Shepard 1968).

The model surface S is sampled area-uniformly (:func:`sample_surface`), the
feature f is evaluated at the samples p_i, and the mapped feature function on
the template T is the inverse-distance-weighted mean

.. math::

    \\hat f(p) = \\frac{\\sum_i w_i(p)\\, f(p_i)}{\\sum_i w_i(p)}, \\qquad
    w_i(p) = |p - p_i|^{-\\alpha}, \\quad \\alpha > 0,

evaluated at the template's vertices (:func:`shepard_interpolation`).  The
paper uses α = 1, 2, 3 but does not state how many samples it drew; the
number is the caller's (a measurement of the sampling error against the
count is in ``docs/mapping.md``).
"""

from __future__ import annotations

import logging
import math

import numba
import numpy as np

from ..errors import MeshError
from ..mesh import Mesh, face_areas

log = logging.getLogger(__name__)

__all__ = [
    "COINCIDENCE_RTOL",
    "sample_surface",
    "shepard_interpolation",
]

#: A point closer to a sample than ``COINCIDENCE_RTOL`` times the diagonal of
#: the samples' bounding box is taken to coincide with it: f̂ there is the
#: sample's value (the mean over all coinciding samples), the limit of the
#: Shepard interpolant.
COINCIDENCE_RTOL = 1e-12


# --------------------------------------------------------------------------- sampling


def sample_surface(
    V: np.ndarray,
    F: np.ndarray,
    n: int,
    seed: int | np.random.Generator = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Draw ``n`` points uniformly by area on a triangle mesh.

    Parameters
    ----------
    V : (nv, 3) array_like of float
        Vertex positions of the model S.
    F : (m, 3) array_like of int
        Triangles (0-based vertex indices).
    n : int
        Number of samples p_i, ``n >= 1``.
    seed : int or numpy.random.Generator, default 0
        Seed of a :func:`numpy.random.default_rng` generator (or a generator,
        which is then advanced).  The same seed gives the same samples.

    Returns
    -------
    points : (n, 3) float64
        The samples p_i.
    face_index : (n,) int64
        The triangle each sample lies on.

    Raises
    ------
    MeshError
        If (V, F) is not a valid triangle mesh or its total area is zero.
    ValueError
        If ``n`` is not a positive integer.

    Notes
    -----
    A triangle is chosen with probability proportional to its area (inverse
    transform of the cumulative areas of the faces with positive area, so a
    zero-area face is never chosen), then a point uniformly on it with the
    square-root trick: for r1, r2 ~ U[0, 1), s = sqrt(r1),
    ``p = (1 - s) a + s (1 - r2) b + s r2 c``.  The draws are, in order,
    ``n`` face variates then ``(n, 2)`` barycentric variates.

    Examples
    --------
    >>> import numpy as np
    >>> V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> P, fi = sample_surface(V, F, 5, seed=1)
    >>> P.shape, fi.shape
    ((5, 3), (5,))
    """
    n = _positive_int(n, "n")
    mesh = Mesh(V, F)
    V, F = mesh.V, mesh.F
    areas = face_areas(V, F)
    positive = np.flatnonzero(areas > 0)
    if positive.size == 0 or not np.isfinite(areas).all():
        raise MeshError(
            f"cannot sample a mesh of total area {float(areas.sum())!r}: every face is "
            "degenerate (or the area is not finite); check the mesh"
        )
    cum = np.cumsum(areas[positive])
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    u = rng.random(n) * cum[-1]
    pick = np.minimum(np.searchsorted(cum, u, side="right"), positive.size - 1)
    face_index = positive[pick].astype(np.int64)
    r = rng.random((n, 2))
    s = np.sqrt(r[:, 0])
    b1 = s * (1.0 - r[:, 1])
    b2 = s * r[:, 1]
    tri = F[face_index]
    a, b, c = V[tri[:, 0]], V[tri[:, 1]], V[tri[:, 2]]
    points = (1.0 - s)[:, None] * a + b1[:, None] * b + b2[:, None] * c
    return points, face_index


# --------------------------------------------------------------------------- Shepard


def shepard_interpolation(
    samples: np.ndarray,
    values: np.ndarray,
    points: np.ndarray,
    alpha: float = 2.0,
) -> np.ndarray:
    """Shepard (inverse-distance-weighted) interpolation at arbitrary points.

    Parameters
    ----------
    samples : (m, 3) array_like of float
        Scattered points p_i (e.g. from :func:`sample_surface`), ``m >= 1``.
    values : (m,) array_like of float
        Known values f(p_i).
    points : (k, 3) array_like of float
        Where to evaluate f̂ (e.g. the template's vertices); ``k`` may be 0.
    alpha : float, default 2.0
        The exponent α > 0 of the weights w_i(p) = |p - p_i|^-α.

    Returns
    -------
    f_hat : (k,) float64
        f̂(p) = Σ_i w_i(p) f(p_i) / Σ_i w_i(p) at each point.

    Raises
    ------
    ValueError
        On a non-positive or non-finite ``alpha``, shapes that do not match,
        no samples, or NaN / infinite inputs.

    Notes
    -----
    *Exactness at the samples.*  Where a point lies within
    ``COINCIDENCE_RTOL`` × (diagonal of the samples' bounding box) of a
    sample, f̂ is that sample's value (the mean of all such samples), the
    limit of f̂ as p approaches p_i.

    *Numerical stability.*  The weights are scaled by the nearest distance
    d_min: w_i = (d_min / d_i)^α ∈ (0, 1], which leaves f̂ unchanged and
    cannot overflow (the nearest weight is 1) nor underflow to 0 / 0, for any
    α.  f̂ is a convex combination of the f(p_i): min f ≤ f̂ ≤ max f, and
    constants are reproduced (zeroth-order precision).

    *Speed and determinism.*  A numba kernel runs in parallel over the points;
    each point's sums are accumulated serially in sample order, so the result
    does not depend on the number of threads.  α = 1, 2, 3, 4 avoid ``pow``.

    Examples
    --------
    >>> import numpy as np
    >>> P = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    >>> shepard_interpolation(P, np.array([0.0, 1.0]), np.array([[0.25, 0, 0]]), alpha=2)
    array([0.1])
    """
    alpha = _check_alpha(alpha)
    samples = _points_array(samples, "samples")
    points = _points_array(points, "points")
    if samples.shape[0] == 0:
        raise ValueError("samples is empty: Shepard interpolation needs at least one sample p_i")
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1 or values.shape[0] != samples.shape[0]:
        raise ValueError(
            f"values must have shape ({samples.shape[0]},) (one f(p_i) per sample), got {values.shape}"
        )
    if not np.isfinite(values).all():
        raise ValueError("values holds NaN or infinite entries; every f(p_i) must be finite")
    if points.shape[0] == 0:
        return np.empty(0, dtype=np.float64)

    span = samples.max(axis=0) - samples.min(axis=0)
    scale = max(float(np.sqrt(span @ span)), float(np.abs(samples).max()), np.finfo(float).tiny)
    tol2 = (COINCIDENCE_RTOL * scale) ** 2
    mode = {1.0: 1, 2.0: 2, 3.0: 3, 4.0: 4}.get(alpha, 0)
    sx, sy, sz = (np.ascontiguousarray(samples[:, j]) for j in range(3))
    return _shepard_kernel(sx, sy, sz, np.ascontiguousarray(values), np.ascontiguousarray(points), alpha, mode, tol2)


@numba.njit(parallel=True, cache=True, nogil=True)
def _shepard_kernel(sx, sy, sz, f, P, alpha, mode, tol2):  # pragma: no cover - compiled
    k = P.shape[0]
    m = sx.shape[0]
    out = np.empty(k, dtype=np.float64)
    half = 0.5 * alpha
    for j in numba.prange(k):
        px = P[j, 0]
        py = P[j, 1]
        pz = P[j, 2]
        dmin2 = np.inf
        for i in range(m):
            dx = sx[i] - px
            dy = sy[i] - py
            dz = sz[i] - pz
            d2 = dx * dx + dy * dy + dz * dz
            dmin2 = min(dmin2, d2)
        num = 0.0
        den = 0.0
        if dmin2 <= tol2:  # p coincides with one or more samples: their (mean) value
            for i in range(m):
                dx = sx[i] - px
                dy = sy[i] - py
                dz = sz[i] - pz
                if dx * dx + dy * dy + dz * dz <= tol2:
                    num += f[i]
                    den += 1.0
        else:
            for i in range(m):
                dx = sx[i] - px
                dy = sy[i] - py
                dz = sz[i] - pz
                r = dmin2 / (dx * dx + dy * dy + dz * dz)  # (d_min / d_i)^2 in (0, 1]
                if mode == 2:
                    w = r
                elif mode == 1:
                    w = math.sqrt(r)
                elif mode == 3:
                    w = r * math.sqrt(r)
                elif mode == 4:
                    w = r * r
                else:
                    w = r**half
                num += w * f[i]
                den += w
        out[j] = num / den
    return out


# --------------------------------------------------------------------------- validation


def _check_alpha(alpha) -> float:
    try:
        a = float(alpha)
    except (TypeError, ValueError):
        raise ValueError(f"alpha must be a positive number, got {alpha!r}") from None
    if not math.isfinite(a) or a <= 0:
        raise ValueError(f"alpha must be a finite number > 0 (the paper uses 1, 2, 3), got {alpha!r}")
    return a


def _positive_int(n, name: str) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"{name} must be a positive integer, got {n!r}")
    return int(n)


def _points_array(x, name: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric (k, 3) array ({exc})") from None
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (k, 3), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} holds NaN or infinite coordinates; pass finite points")
    return a
