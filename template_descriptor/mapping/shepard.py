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
from collections.abc import Sequence

import numba
import numpy as np

from .._compile import announce
from ..errors import MeshError, ParameterError
from ..mesh import Mesh, face_areas

log = logging.getLogger(__name__)

__all__ = [
    "COINCIDENCE_RTOL",
    "sample_surface",
    "surface_sampler",
    "SurfaceSampler",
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
    ParameterError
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
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    return surface_sampler(V, F)(n, rng)


def surface_sampler(V: np.ndarray, F: np.ndarray):
    """The set-up of :func:`sample_surface` done once, for many draws from one mesh.

    Parameters
    ----------
    V : (nv, 3) array_like of float
    F : (m, 3) array_like of int

    Returns
    -------
    draw : SurfaceSampler
        ``draw(n, rng) -> (points, face_index)``: exactly what
        ``sample_surface(V, F, n, rng)`` returns (the same draws from ``rng``,
        the same bits), without validating the mesh and summing its areas
        again; ``draw.pair_distances(n, rng)``: the distances between the
        next n points and the n after them (D2's pairs).

    Raises
    ------
    MeshError
        As :func:`sample_surface`.

    Notes
    -----
    The face of each sample is the inverse transform of the cumulative areas,
    ``searchsorted(cum, u, side="right")``; it is found by a compiled kernel
    that first looks ``u`` up in a table of equal-width buckets of the total
    area, then bisects inside the range of three buckets (a few faces where
    the areas are even; O(log m) at worst), instead of bisecting all m.  The result is the
    same index as NumPy's search (``tests/test_shepard.py``).
    """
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
    total = float(cum[-1])
    n_buckets = positive.size
    width = total / n_buckets
    if not width >= np.finfo(float).tiny:  # the bucket of u is u / width
        raise MeshError(f"cannot sample a mesh of total area {total!r}: too small to sample (scale the mesh up)")
    # bucket_count[b] = number of cumulative areas <= b * width (b = 0 .. n_buckets + 2)
    bucket_count = np.searchsorted(cum, np.arange(n_buckets + 3) * width, side="right").astype(np.int64)
    corners = np.ascontiguousarray(np.asarray(V, dtype=np.float64)[F[positive]])  # (faces drawn from, 3, 3)
    positive = positive.astype(np.int64)

    return SurfaceSampler(corners, positive, cum, bucket_count, width)


class SurfaceSampler:
    """Draws of :func:`sample_surface` from one mesh, its set-up done once (made by :func:`surface_sampler`)."""

    def __init__(self, corners, positive, cum, bucket_count, width):
        self._args = (corners, positive, cum, bucket_count, width)
        self.total_area = float(cum[-1])

    def __call__(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` samples and their faces: the bits of ``sample_surface(V, F, n, rng)`` (``rng``: a Generator)."""
        announce(_sample_kernel, _pair_distance_kernel)
        u = rng.random(n) * self.total_area
        r = rng.random((n, 2))
        points = np.empty((n, 3))
        face_index = np.empty(n, dtype=np.int64)
        _sample_kernel(*self._args, u, r, points, face_index)
        return points, face_index

    def pair_distances(self, n: int, rng: np.random.Generator, out: np.ndarray | None = None) -> np.ndarray:
        """|p_i - q_i| for n pairs: p = the next ``self(n, rng)`` points, q the ones after.

        The same draws and bits as ``np.sqrt(((p - q) ** 2).sum(axis=1))``, without storing the
        points.  ``out``: an optional float64 array of shape (n,) to write the distances into.
        """
        if out is not None and (out.shape != (n,) or out.dtype != np.float64 or not out.flags.writeable):
            raise ParameterError(f"out must be a writable float64 array of shape ({n},), got {out.dtype} {out.shape}")
        announce(_sample_kernel, _pair_distance_kernel)
        u = np.empty(n)
        r = np.empty((n, 2))
        u2 = np.empty(n)
        r2 = np.empty((n, 2))
        for uu, rr in ((u, r), (u2, r2)):  # in the order the two calls of self(n, rng) would draw
            rng.random(out=uu)
            np.multiply(uu, self.total_area, out=uu)
            rng.random(out=rr)
        out = np.empty(n) if out is None else out
        _pair_distance_kernel(*self._args, u, r, u2, r2, out)
        return out


@numba.njit(cache=True, nogil=True, inline="always")
def _locate(cum, bucket_count, width, x):  # pragma: no cover - compiled
    """``min(searchsorted(cum, x, side="right"), len(cum) - 1)`` through the bucket table."""
    n_b = bucket_count.shape[0] - 3
    b = int(x / width)
    b = min(max(b, 1), n_b)  # rounding of x / width is off by one at most: search buckets b - 1 .. b + 1
    lo = bucket_count[b - 1]
    hi = bucket_count[b + 2]
    while lo < hi:  # first cum[j] > x in [lo, hi)
        mid = (lo + hi) >> 1
        if cum[mid] <= x:
            lo = mid + 1
        else:
            hi = mid
    return min(lo, cum.shape[0] - 1)


@numba.njit(cache=True, nogil=True, inline="always")
def _coordinate(corners, j, r0, r1, k):  # pragma: no cover - compiled
    """Coordinate k of the point (1 - √r0, √r0 (1 - r1), √r0 r1) on drawable face j."""
    s = math.sqrt(r0)
    return (1.0 - s) * corners[j, 0, k] + s * (1.0 - r1) * corners[j, 1, k] + s * r1 * corners[j, 2, k]


@numba.njit(cache=True, nogil=True)
def _sample_kernel(corners, positive, cum, bucket_count, width, u, r, points, face_index):  # pragma: no cover
    for i in range(u.shape[0]):
        j = _locate(cum, bucket_count, width, u[i])
        face_index[i] = positive[j]
        for k in range(3):
            points[i, k] = _coordinate(corners, j, r[i, 0], r[i, 1], k)


@numba.njit(cache=True, nogil=True)
def _pair_distance_kernel(corners, positive, cum, bucket_count, width, u, r, u2, r2, out):  # pragma: no cover
    for i in range(u.shape[0]):
        j = _locate(cum, bucket_count, width, u[i])
        j2 = _locate(cum, bucket_count, width, u2[i])
        d2 = 0.0
        for k in range(3):
            dk = _coordinate(corners, j, r[i, 0], r[i, 1], k) - _coordinate(corners, j2, r2[i, 0], r2[i, 1], k)
            d2 += dk * dk
        out[i] = math.sqrt(d2)


# --------------------------------------------------------------------------- Shepard


def shepard_interpolation(
    samples: np.ndarray,
    values: np.ndarray,
    points: np.ndarray,
    alpha: float | Sequence[float] = 2.0,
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
    alpha : float or sequence of float, default 2.0
        The exponent α > 0 of the weights w_i(p) = |p - p_i|^-α.  Several
        exponents are evaluated in one pass over the samples (the distances
        are shared), each with the same bits as alone.

    Returns
    -------
    f_hat : (k,) float64, or (len(alpha), k) for a sequence of exponents
        f̂(p) = Σ_i w_i(p) f(p_i) / Σ_i w_i(p) at each point.

    Raises
    ------
    ParameterError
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
    several = np.ndim(alpha) > 0
    alphas = np.array([_check_alpha(a) for a in (alpha if several else [alpha])], dtype=np.float64)
    if alphas.size == 0:
        raise ParameterError("alpha is an empty sequence: give at least one exponent")
    samples = _points_array(samples, "samples")
    points = _points_array(points, "points")
    if samples.shape[0] == 0:
        raise ParameterError("samples is empty: Shepard interpolation needs at least one sample p_i")
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1 or values.shape[0] != samples.shape[0]:
        raise ParameterError(
            f"values must have shape ({samples.shape[0]},) (one f(p_i) per sample), got {values.shape}"
        )
    if not np.isfinite(values).all():
        raise ParameterError("values holds NaN or infinite entries; every f(p_i) must be finite")
    if points.shape[0] == 0:
        return np.empty((alphas.size, 0) if several else 0, dtype=np.float64)

    span = samples.max(axis=0) - samples.min(axis=0)
    scale = max(float(np.sqrt(span @ span)), float(np.abs(samples).max()), np.finfo(float).tiny)
    tol2 = (COINCIDENCE_RTOL * scale) ** 2
    modes = np.array([{1.0: 1, 2.0: 2, 3.0: 3, 4.0: 4}.get(float(a), 0) for a in alphas], dtype=np.int64)
    sx, sy, sz = (np.ascontiguousarray(samples[:, j]) for j in range(3))
    out = _shepard_kernel(sx, sy, sz, np.ascontiguousarray(values), np.ascontiguousarray(points), alphas, modes, tol2)
    return out if several else out[0]


@numba.njit(parallel=True, cache=True, nogil=True)
def _shepard_kernel(sx, sy, sz, f, P, alphas, modes, tol2):  # pragma: no cover - compiled
    k = P.shape[0]
    m = sx.shape[0]
    na = alphas.shape[0]
    out = np.empty((na, k), dtype=np.float64)
    mode0 = modes[0]
    alpha0 = alphas[0]
    need_sqrt = False
    for a in range(na):
        need_sqrt = need_sqrt or modes[a] == 1 or modes[a] == 3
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
        num = np.zeros(na)
        den = np.zeros(na)
        if dmin2 <= tol2:  # p coincides with one or more samples: their (mean) value
            for i in range(m):
                dx = sx[i] - px
                dy = sy[i] - py
                dz = sz[i] - pz
                if dx * dx + dy * dy + dz * dz <= tol2:
                    for a in range(na):
                        num[a] += f[i]
                        den[a] += 1.0
        elif na == 1:  # one exponent (the common case): scalar sums
            num0 = 0.0
            den0 = 0.0
            for i in range(m):
                r = dmin2 / _dist2(sx[i] - px, sy[i] - py, sz[i] - pz)  # (d_min / d_i)^2 in (0, 1]
                w = _weight(r, math.sqrt(r) if need_sqrt else 0.0, mode0, alpha0)
                num0 += w * f[i]
                den0 += w
            num[0] = num0
            den[0] = den0
        else:  # several exponents: the distances shared
            for i in range(m):
                r = dmin2 / _dist2(sx[i] - px, sy[i] - py, sz[i] - pz)
                sr = math.sqrt(r) if need_sqrt else 0.0
                for a in range(na):
                    w = _weight(r, sr, modes[a], alphas[a])
                    num[a] += w * f[i]
                    den[a] += w
        for a in range(na):
            out[a, j] = num[a] / den[a]
    return out


@numba.njit(cache=True, inline="always")
def _dist2(dx, dy, dz):  # pragma: no cover - compiled
    return dx * dx + dy * dy + dz * dz


@numba.njit(cache=True, inline="always")
def _weight(r, sr, mode, alpha):  # pragma: no cover - compiled
    """(d_min / d_i)^α from r = (d_min / d_i)² and sr = √r (α = 1, 2, 3, 4 without pow)."""
    if mode == 2:
        return r
    if mode == 1:
        return sr
    if mode == 3:
        return r * sr
    if mode == 4:
        return r * r
    return r ** (0.5 * alpha)


# --------------------------------------------------------------------------- validation


def _check_alpha(alpha) -> float:
    try:
        a = float(alpha)
    except (TypeError, ValueError):
        raise ParameterError(f"alpha must be a positive number, got {alpha!r}") from None
    if not math.isfinite(a) or a <= 0:
        raise ParameterError(f"alpha must be a finite number > 0 (the paper uses 1, 2, 3), got {alpha!r}")
    return a


def _positive_int(n, name: str) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ParameterError(f"{name} must be a positive integer, got {n!r}")
    return int(n)


def _points_array(x, name: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be a numeric (k, 3) array ({exc})") from None
    if a.ndim != 2 or a.shape[1] != 3:
        raise ParameterError(f"{name} must have shape (k, 3), got {a.shape}")
    if not np.isfinite(a).all():
        raise ParameterError(f"{name} holds NaN or infinite coordinates; pass finite points")
    return a
