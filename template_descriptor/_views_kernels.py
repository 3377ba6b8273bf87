"""Compiled kernels of the view family (:mod:`template_descriptor.views`): a z-buffer over triangles, point splats.

Private module, imported on first use (numba is loaded only then).  Both take points already in the model's frame
(inside the unit ball) and return ``[axis, (front, back, silhouette), u, v]`` images: along axis a the image plane is
spanned by the other two axes in increasing order (u the smaller index), pixel (i, j) has its centre at
u = -1 + (i + 0.5) · 2 / R, v likewise, front = (1 + w_max) / 2, back = (1 - w_min) / 2, background 0.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["rasterize_kernel", "splat_kernel"]


@numba.njit(cache=True, nogil=True, inline="always")
def _axes(a):  # pragma: no cover - compiled
    if a == 0:
        return 1, 2, 0
    if a == 1:
        return 0, 2, 1
    return 0, 1, 2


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
    out = np.zeros((3, 3, R, R))
    for a in range(3):
        for i in range(R):
            for j in range(R):
                if hi[a, i, j] > -np.inf:
                    out[a, 0, i, j] = 0.5 * (1.0 + min(1.0, hi[a, i, j]))
                    out[a, 1, i, j] = 0.5 * (1.0 - max(-1.0, lo[a, i, j]))
                    out[a, 2, i, j] = 1.0
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _mark_points(hi, lo, a, X, z, R):  # pragma: no cover - compiled
    """Each point of X (n, 3) marks its pixel of image a (coordinates times z): the nearest and farthest depth."""
    iu, iv, iw = _axes(a)
    for p in range(X.shape[0]):
        i = _pixel(z * X[p, iu], R)
        j = _pixel(z * X[p, iv], R)
        w = X[p, iw]
        if w > hi[a, i, j]:
            hi[a, i, j] = w
        if w < lo[a, i, j]:
            lo[a, i, j] = w


@numba.njit(cache=True, nogil=True)
def rasterize_kernel(P, F, R, zoom, marks):  # pragma: no cover - compiled
    """Z-buffer of the triangles F over vertices P (n, 3) along the three axes, plus (``marks``) each vertex's own
    pixel.

    Along axis a the image coordinates (not the depth) are multiplied by ``zoom[a]`` first.
    """
    hi = np.full((3, R, R), -np.inf)
    lo = np.full((3, R, R), np.inf)
    h = 0.5 * R
    for a in range(3):
        iu, iv, iw = _axes(a)
        z = zoom[a]
        if marks:  # every vertex marks its pixel (sub-pixel and edge-on triangles, isolated pieces)
            _mark_points(hi, lo, a, P, z, R)
        for t in range(F.shape[0]):
            p0, p1, p2 = F[t, 0], F[t, 1], F[t, 2]
            # pixel coordinates: pixel centres at integers
            x0 = (z * P[p0, iu] + 1.0) * h - 0.5
            y0 = (z * P[p0, iv] + 1.0) * h - 0.5
            x1 = (z * P[p1, iu] + 1.0) * h - 0.5
            y1 = (z * P[p1, iv] + 1.0) * h - 0.5
            x2 = (z * P[p2, iu] + 1.0) * h - 0.5
            y2 = (z * P[p2, iv] + 1.0) * h - 0.5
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
            w0, w1, w2 = P[p0, iw], P[p1, iw], P[p2, iw]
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
def splat_kernel(X, R, zoom):  # pragma: no cover - compiled
    """Point splats: each sample of X (n, 3) marks its pixel along each axis (image coordinates times zoom[a])."""
    hi = np.full((3, R, R), -np.inf)
    lo = np.full((3, R, R), np.inf)
    for a in range(3):
        _mark_points(hi, lo, a, X, zoom[a], R)
    return _finish(hi, lo, R)
