"""Compiled kernels of the view family (:mod:`template_descriptor.views`): a z-buffer over triangles, point splats.

Private module, imported on first use (numba is loaded only then).  Both take points already in the model's frame
(inside the unit ball) and view frames ``M`` (d, 3, 3): view a projects a point p to u = M[a, 0]·p, v = M[a, 1]·p
and the depth w = M[a, 2]·p.  They return ``[view, (front, back, silhouette), u, v]`` images: pixel (i, j) has its
centre at z·u = -1 + (i + 0.5) · 2 / R, z·v likewise (z the view's zoom), front = (1 + w_max) / 2,
back = (1 - w_min) / 2, background 0.  With the three principal axes as frames (along axis a the other two axes in
increasing order, :func:`template_descriptor.views.view_matrices`) the arithmetic is that of coordinates picked
out of the frame: exact.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["zbuffer_kernel", "splat_kernel"]


@numba.njit(cache=True, nogil=True, inline="always")
def _pixel(x, R):  # pragma: no cover - compiled
    i = int(np.floor((x + 1.0) * 0.5 * R))
    if i < 0:
        return 0
    if i >= R:
        return R - 1
    return i


@numba.njit(cache=True, nogil=True)
def _finish(hi, lo, R):  # pragma: no cover - compiled
    nd = hi.shape[0]
    out = np.zeros((nd, 3, R, R))
    for a in range(nd):
        for i in range(R):
            for j in range(R):
                if hi[a, i, j] > -np.inf:
                    out[a, 0, i, j] = 0.5 * (1.0 + min(1.0, hi[a, i, j]))
                    out[a, 1, i, j] = 0.5 * (1.0 - max(-1.0, lo[a, i, j]))
                    out[a, 2, i, j] = 1.0
    return out


@numba.njit(cache=True, nogil=True)
def _project(X, M, a, Q):  # pragma: no cover - compiled
    """Q[p] = (u, v, w) of X[p] in view a."""
    for p in range(X.shape[0]):
        for c in range(3):
            Q[p, c] = M[a, c, 0] * X[p, 0] + M[a, c, 1] * X[p, 1] + M[a, c, 2] * X[p, 2]


@numba.njit(cache=True, nogil=True, inline="always")
def _mark_points(hi, lo, a, Q, z, R):  # pragma: no cover - compiled
    """Each projected point of Q (n, 3: u, v, w) marks its pixel of image a (u, v times z): nearest, farthest w."""
    for p in range(Q.shape[0]):
        i = _pixel(z * Q[p, 0], R)
        j = _pixel(z * Q[p, 1], R)
        w = Q[p, 2]
        if w > hi[a, i, j]:
            hi[a, i, j] = w
        if w < lo[a, i, j]:
            lo[a, i, j] = w


@numba.njit(cache=True, nogil=True)
def zbuffer_kernel(P, F, M, zoom, R, marks):  # pragma: no cover - compiled
    """Z-buffer of the triangles F over vertices P (n, 3) along each view frame of M (d, 3, 3), plus (``marks``)
    each vertex's own pixel.  In view a the image coordinates (not the depth) are multiplied by ``zoom[a]``."""
    nd = M.shape[0]
    hi = np.full((nd, R, R), -np.inf)
    lo = np.full((nd, R, R), np.inf)
    h = 0.5 * R
    Q = np.empty((P.shape[0], 3))
    for a in range(nd):
        z = zoom[a]
        _project(P, M, a, Q)
        if marks:  # every vertex marks its pixel (sub-pixel and edge-on triangles, isolated pieces)
            _mark_points(hi, lo, a, Q, z, R)
        for t in range(F.shape[0]):
            p0, p1, p2 = F[t, 0], F[t, 1], F[t, 2]
            # pixel coordinates: pixel centres at integers
            x0 = (z * Q[p0, 0] + 1.0) * h - 0.5
            y0 = (z * Q[p0, 1] + 1.0) * h - 0.5
            x1 = (z * Q[p1, 0] + 1.0) * h - 0.5
            y1 = (z * Q[p1, 1] + 1.0) * h - 0.5
            x2 = (z * Q[p2, 0] + 1.0) * h - 0.5
            y2 = (z * Q[p2, 1] + 1.0) * h - 0.5
            area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
            if area == 0.0:
                continue
            i0 = max(0, int(np.ceil(min(x0, x1, x2))))
            i1 = min(R - 1, int(np.floor(max(x0, x1, x2))))
            j0 = max(0, int(np.ceil(min(y0, y1, y2))))
            j1 = min(R - 1, int(np.floor(max(y0, y1, y2))))
            if i0 > i1 or j0 > j1:
                continue
            inv = 1.0 / area
            w0, w1, w2 = Q[p0, 2], Q[p1, 2], Q[p2, 2]
            eps = -1e-9
            for i in range(i0, i1 + 1):
                for j in range(j0, j1 + 1):
                    b0 = ((x1 - i) * (y2 - j) - (x2 - i) * (y1 - j)) * inv
                    b1 = ((x2 - i) * (y0 - j) - (x0 - i) * (y2 - j)) * inv
                    b2 = 1.0 - b0 - b1
                    if b0 < eps or b1 < eps or b2 < eps:
                        continue
                    w = b0 * w0 + b1 * w1 + b2 * w2
                    if w > hi[a, i, j]:
                        hi[a, i, j] = w
                    if w < lo[a, i, j]:
                        lo[a, i, j] = w
    return _finish(hi, lo, R)


@numba.njit(cache=True, nogil=True)
def splat_kernel(X, M, zoom, R):  # pragma: no cover - compiled
    """Point splats: each sample of X (n, 3) marks its pixel in each view of M (image coordinates times zoom[a])."""
    nd = M.shape[0]
    hi = np.full((nd, R, R), -np.inf)
    lo = np.full((nd, R, R), np.inf)
    Q = np.empty((X.shape[0], 3))
    for a in range(nd):
        _project(X, M, a, Q)
        _mark_points(hi, lo, a, Q, zoom[a], R)
    return _finish(hi, lo, R)
