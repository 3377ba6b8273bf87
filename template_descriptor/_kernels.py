"""Compiled kernels of the mesh boundary: OFF scanning (:mod:`template_descriptor.io`) and surface moments
(:mod:`template_descriptor.mesh`).

Private module, imported on first use so that ``import template_descriptor`` does not load numba.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["off_scan", "moments", "third_moments", "tri_area"]


@numba.njit(cache=True, nogil=True)
def off_scan(b, n_head, nv, nf, ws, float_chars, F):  # pragma: no cover - compiled
    """Check an OFF body line by line and read its faces; returns (status, v0, v1).

    status 0: ``n_head`` header lines, then exactly nv lines of 3 tokens of float characters
    (bytes ``v0:v1``), then nf lines ``3 i j k`` of digits (at most 18 each, i, j, k < nv),
    blank lines anywhere; anything else gives a status > 0 (the caller falls back).
    """
    n = b.shape[0]
    line = 0  # non-empty lines seen
    v0 = -1
    v1 = -1
    i = 0
    while i < n:
        # one physical line: its tokens
        tokens = 0
        while i < n and b[i] != 10:
            if ws[b[i]]:
                i += 1
                continue
            t0 = i
            while i < n and not ws[b[i]]:
                i += 1
            tokens += 1
            if line < n_head:
                continue
            if line < n_head + nv:  # a vertex line
                if tokens > 3:
                    return 1, v0, v1
                for j in range(t0, i):
                    if not float_chars[b[j]]:
                        return 2, v0, v1
                if v0 < 0:
                    v0 = t0
                v1 = i
            elif line < n_head + nv + nf:  # a face line
                if tokens > 4:
                    return 3, v0, v1
                if tokens == 1:
                    if i - t0 != 1 or b[t0] != 51:  # "3"
                        return 4, v0, v1
                    continue
                if i - t0 > 18:
                    return 5, v0, v1
                x = 0
                for j in range(t0, i):
                    d = b[j] - 48
                    if d < 0 or d > 9:
                        return 6, v0, v1
                    x = 10 * x + d
                if x >= nv:
                    return 7, v0, v1
                F[line - n_head - nv, tokens - 2] = x
            else:
                return 8, v0, v1  # more lines than the header announced
        if tokens > 0:
            if n_head <= line < n_head + nv and tokens != 3:
                return 1, v0, v1
            if n_head + nv <= line and tokens != 4:
                return 3, v0, v1
            line += 1
        i += 1  # the newline
    if line != n_head + nv + nf:
        return 9, v0, v1
    return 0, v0, v1


@numba.njit(cache=True, nogil=True)
def moments(V, F):  # pragma: no cover - compiled
    """Area, centroid and centred second moment in two passes over the faces (no (m, 3, 3) temporaries)."""
    m = F.shape[0]
    A = 0.0
    s1 = np.zeros(3)
    for t in range(m):
        a, b, c = F[t, 0], F[t, 1], F[t, 2]
        A_t = tri_area(V, a, b, c)
        A += A_t
        for k in range(3):
            s1[k] += A_t * (V[a, k] + V[b, k] + V[c, k])
    centroid = s1 / (3.0 * A)
    second = np.zeros((3, 3))
    q = np.empty((3, 3))
    for t in range(m):
        A_t = tri_area(V, F[t, 0], F[t, 1], F[t, 2])
        for j in range(3):
            for k in range(3):
                q[j, k] = V[F[t, j], k] - centroid[k]
        for i in range(3):
            si = q[0, i] + q[1, i] + q[2, i]
            for k in range(i, 3):
                sk = q[0, k] + q[1, k] + q[2, k]
                second[i, k] += A_t * (q[0, i] * q[0, k] + q[1, i] * q[1, k] + q[2, i] * q[2, k] + si * sk)
    for i in range(3):
        for k in range(i):
            second[i, k] = second[k, i]
    return A, centroid, second / (12.0 * A)


@numba.njit(cache=True, nogil=True, inline="always")
def tri_area(V, a, b, c):  # pragma: no cover - compiled
    ux, uy, uz = V[b, 0] - V[a, 0], V[b, 1] - V[a, 1], V[b, 2] - V[a, 2]
    vx, vy, vz = V[c, 0] - V[a, 0], V[c, 1] - V[a, 1], V[c, 2] - V[a, 2]
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    return 0.5 * np.sqrt(nx * nx + ny * ny + nz * nz)


@numba.njit(cache=True, nogil=True)
def third_moments(V, F):  # pragma: no cover - compiled
    A = 0.0
    out = np.zeros(3)
    for t in range(F.shape[0]):
        a, b, c = F[t, 0], F[t, 1], F[t, 2]
        A_t = tri_area(V, a, b, c)
        A += A_t
        for k in range(3):
            xa, xb, xc = V[a, k], V[b, k], V[c, k]
            p1 = xa + xb + xc
            p2 = xa * xa + xb * xb + xc * xc
            p3 = xa * xa * xa + xb * xb * xb + xc * xc * xc
            out[k] += A_t * (p1 * p1 * p1 + 3.0 * p1 * p2 + 2.0 * p3) / 6.0
    return out / (10.0 * A)
