"""Ray projection: the farthest surface point along rays from the origin (Saupe & Vranić 2001).

For the sphere template the paper's *projection* mapping is the descriptor of
Saupe & Vranić (2001): on the normalized model S (origin = area-weighted
centre of mass), for each direction u the mapped feature is

.. math::

    \\hat f(u) = \\max\\{\\, t > 0 : t\\,u \\in S \\,\\},

the distance |p| = t of the farthest intersection p of the ray {t u : t > 0}
with the surface, which is f(p) = |p| at that point.  The template's vertices
(which lie approximately on a sphere) give the directions.
"""

from __future__ import annotations

import logging
import math

import numba
import numpy as np

from ..errors import ParameterError
from ..mesh import Mesh

log = logging.getLogger(__name__)

__all__ = ["ray_projection", "BARYCENTRIC_TOLERANCE"]

#: Rays are tested against each triangle enlarged by this barycentric margin,
#: so a ray through an edge or a vertex is never lost between the triangles
#: that share it (it may then hit several of them, which is harmless for the
#: farthest hit).
BARYCENTRIC_TOLERANCE = 1e-10

# A triangle is skipped when |det| <= _PARALLEL_RTOL * |e1| |e2|: the ray lies
# within ~1e-14 rad of its plane or the triangle has zero area.  Its neighbours
# across the edges then report the hit.
_PARALLEL_RTOL = 1e-14


def ray_projection(
    V: np.ndarray,
    F: np.ndarray,
    directions: np.ndarray,
    miss_value: float = 0.0,
) -> np.ndarray:
    """Distance from the origin to the farthest intersection along each ray.

    Parameters
    ----------
    V : (n, 3) array_like of float
        Vertex positions of the model S, normalized so that the origin is its
        centre of mass (:func:`template_descriptor.mesh.normalize`).
    F : (m, 3) array_like of int
        Triangles (0-based vertex indices); the mesh need not be closed.
    directions : (k, 3) array_like of float
        Ray directions u (e.g. the template's vertices); they are normalized,
        so any non-zero length will do.
    miss_value : float, default 0.0
        f̂ for a ray that meets no triangle (Saupe & Vranić use 0); may be NaN
        to mark misses.

    Returns
    -------
    f_hat : (k,) float64
        max{t > 0 : t u/|u| ∈ S} per direction, or ``miss_value``.

    Raises
    ------
    MeshError
        If (V, F) is not a valid triangle mesh.
    ParameterError
        If ``directions`` has the wrong shape, non-finite entries or a zero
        vector, or ``miss_value`` is not a number.

    Notes
    -----
    *Misses.*  When the centre of mass lies outside the surface (cups,
    glasses, pliers, tables, chairs, hands) many rays hit nothing -- up to
    410 of 500 sphere directions on benchmark model ``56.off`` -- and get
    ``miss_value``.  Hits at t <= 0 (behind or at the origin) do not count.

    *Robustness.*  Möller–Trumbore in float64 against both faces of every
    triangle, with the barycentric tolerance :data:`BARYCENTRIC_TOLERANCE`
    so rays through edges and vertices are caught.  Triangles the ray grazes
    within ~1e-14 rad of their plane, and zero-area triangles, are skipped
    (the adjacent faces report the hit).

    *Speed and determinism.*  A numba kernel runs in parallel over rays, each
    ray independent, so the result does not depend on the thread count.  Each
    triangle is culled by a cone from the origin: with ĉ the normalized sum of
    its unit vertex directions and cos r the smallest cosine between ĉ and
    those directions, a ray u can only hit it if u·ĉ ≥ cos r (valid when
    cos r > 0; wider triangles are always tested).  500 rays against 55,000
    triangles take a few tens of milliseconds.

    libigl's ``AABB.intersect_ray`` would be faster still but reports hit
    distances in single precision (``igl::Hit`` stores floats).

    Examples
    --------
    >>> import numpy as np
    >>> V = np.array([[-1, -1, 2], [1, -1, 2], [0, 1, 2]], float)
    >>> F = np.array([[0, 1, 2]])
    >>> ray_projection(V, F, np.array([[0, 0, 5.0], [0, 0, -1.0]]))
    array([2., 0.])
    """
    mesh = Mesh(V, F)
    U = _unit_directions(directions)
    try:
        miss = float(miss_value)
    except (TypeError, ValueError):
        raise ParameterError(f"miss_value must be a number (or NaN), got {miss_value!r}") from None
    if U.shape[0] == 0:
        return np.empty(0, dtype=np.float64)
    tri = _triangle_data(mesh.V, mesh.F)
    out = _farthest_hit_kernel(U, *tri, BARYCENTRIC_TOLERANCE, miss)
    n_miss = int(np.count_nonzero(_missed(out, miss)))
    if n_miss:
        log.debug("ray_projection: %d of %d rays hit nothing (set to %r)", n_miss, U.shape[0], miss)
    return out


def _missed(out: np.ndarray, miss: float) -> np.ndarray:
    return np.isnan(out) if math.isnan(miss) else out == miss


def _unit_directions(directions) -> np.ndarray:
    try:
        D = np.asarray(directions, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"directions must be a numeric (k, 3) array ({exc})") from None
    if D.ndim != 2 or D.shape[1] != 3:
        raise ParameterError(f"directions must have shape (k, 3), got {D.shape}")
    if not np.isfinite(D).all():
        raise ParameterError("directions holds NaN or infinite entries; pass finite ray directions")
    norms = np.linalg.norm(D, axis=1)
    zero = np.flatnonzero(norms == 0)
    if zero.size:
        raise ParameterError(
            f"{zero.size} direction(s) are zero vectors (first: row {int(zero[0])}); a ray needs a "
            "non-zero direction"
        )
    return np.ascontiguousarray(D / norms[:, None])


def _triangle_data(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per-triangle arrays for the kernel: v0, e1, e2, det threshold, cone (ĉ, cos r)."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1 = b - a
    e2 = c - a
    det_tol = _PARALLEL_RTOL * np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)

    with np.errstate(invalid="ignore", divide="ignore"):
        ua = a / np.linalg.norm(a, axis=1)[:, None]
        ub = b / np.linalg.norm(b, axis=1)[:, None]
        uc = c / np.linalg.norm(c, axis=1)[:, None]
        axis = ua + ub + uc
        axis /= np.linalg.norm(axis, axis=1)[:, None]
        cos_r = np.minimum(np.minimum((axis * ua).sum(1), (axis * ub).sum(1)), (axis * uc).sum(1))
    # A cone is only a valid bound when it is narrower than a half-space; the
    # margin keeps rays through the cone's rim (edges, vertices) in.  NaN (a
    # vertex at the origin) fails the test and falls back to "always test".
    ok = cos_r > 1e-3
    cone = np.where(ok, cos_r - 1e-9, -2.0)
    axis = np.where(ok[:, None], axis, 0.0)

    def soa(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return tuple(np.ascontiguousarray(x[:, j]) for j in range(3))

    return (*soa(a), *soa(e1), *soa(e2), np.ascontiguousarray(det_tol), *soa(axis), np.ascontiguousarray(cone))


@numba.njit(parallel=True, cache=True, nogil=True)
def _farthest_hit_kernel(
    U, ax, ay, az, e1x, e1y, e1z, e2x, e2y, e2z, det_tol, cx, cy, cz, cone, eps, miss
):  # pragma: no cover - compiled
    k = U.shape[0]
    m = ax.shape[0]
    out = np.empty(k, dtype=np.float64)
    for j in numba.prange(k):
        ux = U[j, 0]
        uy = U[j, 1]
        uz = U[j, 2]
        best = -1.0
        for i in range(m):
            if ux * cx[i] + uy * cy[i] + uz * cz[i] < cone[i]:
                continue
            # Möller–Trumbore with the ray origin at 0
            px = uy * e2z[i] - uz * e2y[i]
            py = uz * e2x[i] - ux * e2z[i]
            pz = ux * e2y[i] - uy * e2x[i]
            det = e1x[i] * px + e1y[i] * py + e1z[i] * pz
            if abs(det) <= det_tol[i]:
                continue
            inv = 1.0 / det
            tx = -ax[i]
            ty = -ay[i]
            tz = -az[i]
            bu = (tx * px + ty * py + tz * pz) * inv
            if bu < -eps or bu > 1.0 + eps:
                continue
            qx = ty * e1z[i] - tz * e1y[i]
            qy = tz * e1x[i] - tx * e1z[i]
            qz = tx * e1y[i] - ty * e1x[i]
            bv = (ux * qx + uy * qy + uz * qz) * inv
            if bv < -eps or bu + bv > 1.0 + eps:
                continue
            t = (e2x[i] * qx + e2y[i] * qy + e2z[i] * qz) * inv
            if t > 0.0 and t > best:
                best = t
        out[j] = best if best > 0.0 else miss
    return out
