"""Compiled (numba) kernels of exact mean-value interpolation.

Private module: :mod:`template_descriptor.mapping.mean_value` is the public
front.  The functions here trust their inputs (validated there).

Notation (Ju, Schaefer, Warren 2005; Floater, Kós, Reimers 2005): for a query
point x and a model vertex v_j, ``d_j = |v_j - x|`` and ``u_j = (v_j - x)/d_j``.
For a directed edge a -> b, ``c_ab = u_a x u_b``, ``s_ab = |c_ab| = sin θ_ab`` and
the arc length ``θ_ab = atan2(s_ab, u_a . u_b)`` (one atan2 per *undirected*
edge, shared by the two faces of the edge).  For a face (v_1, v_2, v_3) with
``C_i = c`` of the edge opposite v_i (directed v_{i+1} -> v_{i+2}) and
``n_i = C_i / s_i``, the mean vector of its spherical triangle is
``m = ½ Σ_i θ_i n_i`` and, writing ``m = Σ_j λ_j u_j``,

    λ_i = (C_i · m) / D,      D = det[u_1, u_2, u_3] = u_1 · C_1,

and the face adds ``w_i = λ_i / d_i`` to the weight of v_i.  Faces seen almost
edge-on (|D| small against θ², where the formula above cancels) go through
:func:`near_plane_face`, an algebraically equivalent form written in the
face's plane that needs no cancellation (see its docstring).

Layout: faces are ordered along a Morton curve and cut into *ranges* (cache
sized chunks in exact mode, tree leaves in far-field mode).  Each range owns a
private copy of its vertices and edges, so per query point the unit vectors
are computed once per (point, range vertex) and the arcs once per (point,
range edge).  Results are summed per point in a fixed order: they do not
depend on the number of threads.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numba import njit, prange

__all__ = [
    "face_edges",
    "build_ranges",
    "exact_kernel",
    "range_contribution",
    "near_plane_face",
    "SNAP",
]

#: Status returned by :func:`range_contribution` when the point is (within
#: the snapping distance of) a vertex or a face: the value is then final.
SNAP = 1

#: |D| <= NEAR_PLANE_RATIO * (θ_1² + θ_2² + θ_3²) sends a face to
#: :func:`near_plane_face`.  Measured harmless: the general formula's error is
#: about 1e-16 / NEAR_PLANE_RATIO in λ (absolute) just above the threshold.
NEAR_PLANE_RATIO = 1e-4


# ----------------------------------------------------------------- preparation


@njit(cache=True)
def face_edges(F: np.ndarray, n: int):
    """Undirected edges of a triangle list and, per face corner, its opposite edge.

    Returns ``(edges (E, 2) int64 with edges[:, 0] < edges[:, 1],
    fe (m, 3) int64, fs (m, 3) float64)``: ``fe[f, i]`` is the edge opposite
    corner i of face f, directed F[f, i+1] -> F[f, i+2]; ``fs[f, i]`` is +1
    when that direction is edges[e, 0] -> edges[e, 1], else -1.
    """
    m = F.shape[0]
    size = 16
    while size < 8 * m:
        size *= 2
    mask = np.uint64(size - 1)
    keys = np.full(size, -1, np.int64)
    ids = np.empty(size, np.int64)
    ea = np.empty(3 * m, np.int64)
    eb = np.empty(3 * m, np.int64)
    fe = np.empty((m, 3), np.int64)
    fs = np.empty((m, 3), np.float64)
    ne = 0
    for f in range(m):
        for i in range(3):
            a = F[f, (i + 1) % 3]
            b = F[f, (i + 2) % 3]
            lo = min(a, b)
            hi = max(a, b)
            key = lo * n + hi
            h = (np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(17)
            slot = np.int64(h & mask)
            while True:
                k = keys[slot]
                if k == key:
                    e = ids[slot]
                    break
                if k == -1:
                    keys[slot] = key
                    ids[slot] = ne
                    ea[ne] = lo
                    eb[ne] = hi
                    e = ne
                    ne += 1
                    break
                slot = (slot + 1) & (size - 1)
            fe[f, i] = e
            fs[f, i] = 1.0 if a == lo else -1.0
    edges = np.empty((ne, 2), np.int64)
    edges[:, 0] = ea[:ne]
    edges[:, 1] = eb[:ne]
    return edges, fe, fs


@njit(cache=True)
def build_ranges(F: np.ndarray, order: np.ndarray, ptr: np.ndarray, edges: np.ndarray, fe: np.ndarray, fs: np.ndarray, n: int):
    """Range-local vertex and edge lists for faces ``order[ptr[r]:ptr[r+1]]``.

    Returns ``(v_ptr, v_gid, e_ptr, e_a, e_b, fl_v, fl_e, fl_s)``: range r owns
    local vertices ``v_gid[v_ptr[r]:v_ptr[r+1]]`` (global ids) and local edges
    ``e_ptr[r]:e_ptr[r+1]`` with endpoints ``e_a``, ``e_b`` as indices into the
    range's vertex block; ``fl_v[j]``, ``fl_e[j]``, ``fl_s[j]`` are face
    ``order[j]``'s corners, opposite edges and edge signs in local indices.
    """
    m = order.shape[0]
    R = ptr.shape[0] - 1
    E = edges.shape[0]
    vstamp = np.full(n, -1, np.int64)
    vloc = np.zeros(n, np.int32)
    estamp = np.full(E, -1, np.int64)
    eloc = np.zeros(E, np.int32)
    v_gid = np.empty(3 * m, np.int64)
    e_a = np.empty(3 * m, np.int32)
    e_b = np.empty(3 * m, np.int32)
    v_ptr = np.zeros(R + 1, np.int64)
    e_ptr = np.zeros(R + 1, np.int64)
    fl_v = np.empty((m, 3), np.int32)
    fl_e = np.empty((m, 3), np.int32)
    fl_s = np.empty((m, 3), np.float64)
    nv = 0
    nedge = 0
    for r in range(R):
        vb = nv
        eb = nedge
        for j in range(ptr[r], ptr[r + 1]):
            g = order[j]
            for i in range(3):
                v = F[g, i]
                if vstamp[v] != r:
                    vstamp[v] = r
                    vloc[v] = nv - vb
                    v_gid[nv] = v
                    nv += 1
                fl_v[j, i] = vloc[v]
            for i in range(3):
                e = fe[g, i]
                if estamp[e] != r:
                    estamp[e] = r
                    eloc[e] = nedge - eb
                    e_a[nedge] = vloc[edges[e, 0]]
                    e_b[nedge] = vloc[edges[e, 1]]
                    nedge += 1
                fl_e[j, i] = eloc[e]
                fl_s[j, i] = fs[g, i]
        v_ptr[r + 1] = nv
        e_ptr[r + 1] = nedge
    return v_ptr, v_gid[:nv].copy(), e_ptr, e_a[:nedge].copy(), e_b[:nedge].copy(), fl_v, fl_e, fl_s


# ------------------------------------------------------------- near-plane face


@njit(cache=True)
def _atanc(z: float) -> float:
    """atan(z) / z, accurate near 0."""
    if abs(z) < 1e-4:
        z2 = z * z
        return 1.0 - z2 / 3.0 + z2 * z2 / 5.0
    return math.atan(z) / z


@njit(cache=True)
def near_plane_face(x0, x1, x2, P, i1, i2, i3, fv, eps_snap):
    """Weights of one face seen (almost) edge-on from x, without cancellation.

    Parameters
    ----------
    x0, x1, x2 : float
        Query point x.
    P : (nv, 3) float64
        Vertex coordinates; the face is ``P[i1], P[i2], P[i3]`` (counter-clockwise
        seen from outside).
    fv : (nv,) float64
        Vertex values f.
    eps_snap : float
        Absolute snapping distance to the face.

    Returns
    -------
    status : int
        0: the weights below are final; 2: the foot of x lies in the closed
        face and x is off its plane by more than ``eps_snap`` (the caller uses
        the general formula, which is accurate there); :data:`SNAP`: x lies
        within ``eps_snap`` of the face, ``value`` is the face's linear
        interpolant at the foot of x.
    n_c, w_c : float
        The face's contributions Σ_i w_i f_i and Σ_i w_i.
    value : float
        Snapped value (status SNAP).

    Notes
    -----
    With N the unit normal, H = N·(v_1 - x) the height of the plane above x,
    q = x + H N the foot, and per directed edge a -> b (opposite vertex j) its
    length L, inward in-plane normal t = N × (b - a)/L, signed distance
    δ = t·(q - a) of the foot to the edge line and r = sqrt(δ² + H²), the unit
    normal of the plane through x, a, b is n = (δ N + H t)/r (exact).  The mean
    vector m = ½ Σ θ n splits into m·N = ½ Σ θ δ / r and m_∥ = (H/2) Σ θ t / r,
    and ``w = H J`` with ``Σ_j J_j = S0 = m·N / H²`` and ``Σ_j J_j (v_j - q) =
    S1 = m_∥ / H``, solved with the face's barycentric coordinates.  For a foot
    outside the face the planar angles φ of the edges seen from q sum (signed)
    to zero, so

        S0 = ½ Σ sgn(δ) [ (θ - φ)/H² - θ / (r (r + |δ|)) ],

    where θ - φ = atan2(L H² (P/(r + |δ|) - |δ|), (P + H²) P + L² r |δ|) with
    P = (a - q)·(b - q) has the factor H² in closed form: nothing cancels as
    H -> 0, and the face's weights vanish linearly with H as they should.
    """
    ax = P[i1, 0]
    ay = P[i1, 1]
    az = P[i1, 2]
    bx = P[i2, 0]
    by = P[i2, 1]
    bz = P[i2, 2]
    cx = P[i3, 0]
    cy = P[i3, 1]
    cz = P[i3, 2]
    # face normal
    e1x = bx - ax
    e1y = by - ay
    e1z = bz - az
    e2x = cx - ax
    e2y = cy - ay
    e2z = cz - az
    nx = e1y * e2z - e1z * e2y
    ny = e1z * e2x - e1x * e2z
    nz = e1x * e2y - e1y * e2x
    A2 = math.sqrt(nx * nx + ny * ny + nz * nz)
    nx /= A2
    ny /= A2
    nz /= A2
    H = nx * (ax - x0) + ny * (ay - x1) + nz * (az - x2)
    # in-plane vectors v'_j = (v_j - x) - H N
    vx = np.empty(3)
    vy = np.empty(3)
    vz = np.empty(3)
    vx[0] = ax - x0 - H * nx
    vy[0] = ay - x1 - H * ny
    vz[0] = az - x2 - H * nz
    vx[1] = bx - x0 - H * nx
    vy[1] = by - x1 - H * ny
    vz[1] = bz - x2 - H * nz
    vx[2] = cx - x0 - H * nx
    vy[2] = cy - x1 - H * ny
    vz[2] = cz - x2 - H * nz
    L = np.empty(3)
    tx = np.empty(3)
    ty = np.empty(3)
    tz = np.empty(3)
    dl = np.empty(3)
    dmin = np.inf
    for j in range(3):
        p = (j + 1) % 3
        q = (j + 2) % 3
        gx = vx[q] - vx[p]
        gy = vy[q] - vy[p]
        gz = vz[q] - vz[p]
        Lj = math.sqrt(gx * gx + gy * gy + gz * gz)
        L[j] = Lj
        # t = N x (b - a) / L
        tx[j] = (ny * gz - nz * gy) / Lj
        ty[j] = (nz * gx - nx * gz) / Lj
        tz[j] = (nx * gy - ny * gx) / Lj
        dl[j] = -(tx[j] * vx[p] + ty[j] * vy[p] + tz[j] * vz[p])
        dmin = min(dmin, dl[j])
    fa = fv[i1]
    fb = fv[i2]
    fc = fv[i3]
    if abs(H) <= eps_snap and dmin >= -eps_snap:
        # on the face: linear interpolation at the foot (clipped barycentrics)
        b0 = max(L[0] * dl[0], 0.0)
        b1 = max(L[1] * dl[1], 0.0)
        b2 = max(L[2] * dl[2], 0.0)
        s = b0 + b1 + b2
        if s <= 0.0:
            return SNAP, 0.0, 0.0, (fa + fb + fc) / 3.0
        return SNAP, 0.0, 0.0, (b0 * fa + b1 * fb + b2 * fc) / s
    if dmin >= 0.0:
        return 2, 0.0, 0.0, 0.0
    if H == 0.0:
        return 0, 0.0, 0.0, 0.0
    H2 = H * H
    S0 = 0.0
    S1x = 0.0
    S1y = 0.0
    S1z = 0.0
    for j in range(3):
        p = (j + 1) % 3
        q = (j + 2) % 3
        d = dl[j]
        ad = abs(d)
        r = math.sqrt(d * d + H2)
        # arc θ between a - x and b - x  (|cross| = L r exactly)
        pax = vx[p] + H * nx
        pay = vy[p] + H * ny
        paz = vz[p] + H * nz
        pbx = vx[q] + H * nx
        pby = vy[q] + H * ny
        pbz = vz[q] + H * nz
        th = math.atan2(L[j] * r, pax * pbx + pay * pby + paz * pbz)
        S1x += th * tx[j] / r
        S1y += th * ty[j] / r
        S1z += th * tz[j] / r
        if d != 0.0:
            Pp = vx[p] * vx[q] + vy[p] * vy[q] + vz[p] * vz[q]
            y = L[j] * (Pp / (r + ad) - ad)
            X = (Pp + H2) * Pp + L[j] * L[j] * r * ad
            if X > 0.0:
                z = H2 * y / X
                G = (y / X) * _atanc(z)
            else:
                G = math.atan2(H2 * y, X) / H2
            sg = 1.0 if d > 0.0 else -1.0
            S0 += sg * (G - th / (r * (r + ad)))
    S0 *= 0.5
    S1x *= 0.5
    S1y *= 0.5
    S1z *= 0.5
    # J_j = S0 α_j + γ_j · S1, α_j = L_j δ_j / 2A, γ_j = t_j L_j / 2A ; w_j = H J_j
    nc = 0.0
    wc = 0.0
    for j in range(3):
        J = (S0 * L[j] * dl[j] + L[j] * (tx[j] * S1x + ty[j] * S1y + tz[j] * S1z)) / A2
        w = H * J
        wc += w
        if j == 0:
            nc += w * fa
        elif j == 1:
            nc += w * fb
        else:
            nc += w * fc
    return 0, nc, wc, 0.0


# ------------------------------------------------------------------ the kernel


@njit(cache=True, inline="always")
def range_contribution(
    x0, x1, x2, vb, ve, eb, ee, fb, fe_, P, fv, e_a, e_b, fl_v, fl_e, fl_s, f_ok,
    ux, uy, uz, invd, cx, cy, cz, T, th, eps_vertex, eps_snap,
):
    """Σ_i w_i f_i and Σ_i w_i over the faces fb..fe_ of one range.

    ``P[vb:ve]``, ``fv[vb:ve]`` are the range's vertices and values, edges
    ``eb:ee`` index into them.  The scratch arrays hold at least ``ve - vb``
    (vertex) and ``ee - eb`` (edge) entries.  Returns ``(status, N, W, value)``
    with status :data:`SNAP` when x is within ``eps_vertex`` of a vertex or
    ``eps_snap`` of a face (``value`` is then f̂(x)).
    """
    nv = ve - vb
    jmin = -1
    dmin = np.inf
    for j in range(nv):
        ex = P[vb + j, 0] - x0
        ey = P[vb + j, 1] - x1
        ez = P[vb + j, 2] - x2
        d = math.sqrt(ex * ex + ey * ey + ez * ez)
        if d < dmin:
            dmin = d
            jmin = j
        inv = 1.0 / d
        ux[j] = ex * inv
        uy[j] = ey * inv
        uz[j] = ez * inv
        invd[j] = inv
    if dmin <= eps_vertex:
        return SNAP, 0.0, 0.0, fv[vb + jmin]
    ne = ee - eb
    for e in range(ne):
        a = e_a[eb + e]
        b = e_b[eb + e]
        ax = ux[a]
        ay = uy[a]
        az = uz[a]
        bx = ux[b]
        by = uy[b]
        bz = uz[b]
        qx = ay * bz - az * by
        qy = az * bx - ax * bz
        qz = ax * by - ay * bx
        s = math.sqrt(qx * qx + qy * qy + qz * qz)
        t = math.atan2(s, ax * bx + ay * by + az * bz)
        cx[e] = qx
        cy[e] = qy
        cz[e] = qz
        th[e] = t
        T[e] = t / s if s > 0.0 else 0.0
    N = 0.0
    W = 0.0
    for j in range(fb, fe_):
        if not f_ok[j]:
            continue
        i1 = fl_v[j, 0]
        i2 = fl_v[j, 1]
        i3 = fl_v[j, 2]
        k1 = fl_e[j, 0]
        k2 = fl_e[j, 1]
        k3 = fl_e[j, 2]
        s1 = fl_s[j, 0]
        s2 = fl_s[j, 1]
        s3 = fl_s[j, 2]
        C1x = s1 * cx[k1]
        C1y = s1 * cy[k1]
        C1z = s1 * cz[k1]
        C2x = s2 * cx[k2]
        C2y = s2 * cy[k2]
        C2z = s2 * cz[k2]
        C3x = s3 * cx[k3]
        C3y = s3 * cy[k3]
        C3z = s3 * cz[k3]
        T1 = T[k1]
        T2 = T[k2]
        T3 = T[k3]
        mx = 0.5 * (T1 * C1x + T2 * C2x + T3 * C3x)
        my = 0.5 * (T1 * C1y + T2 * C2y + T3 * C3y)
        mz = 0.5 * (T1 * C1z + T2 * C2z + T3 * C3z)
        D = ux[i1] * C1x + uy[i1] * C1y + uz[i1] * C1z
        t1 = th[k1]
        t2 = th[k2]
        t3 = th[k3]
        if abs(D) <= NEAR_PLANE_RATIO * (t1 * t1 + t2 * t2 + t3 * t3):
            st, nc, wc, val = near_plane_face(x0, x1, x2, P, vb + i1, vb + i2, vb + i3, fv, eps_snap)
            if st == SNAP:
                return SNAP, 0.0, 0.0, val
            if st == 0:
                N += nc
                W += wc
                continue
            if D == 0.0:  # foot inside, off the plane by rounding only: snap
                st, nc, wc, val = near_plane_face(x0, x1, x2, P, vb + i1, vb + i2, vb + i3, fv, np.inf)
                return SNAP, 0.0, 0.0, val
        invD = 1.0 / D
        w1 = (C1x * mx + C1y * my + C1z * mz) * invD * invd[i1]
        w2 = (C2x * mx + C2y * my + C2z * mz) * invD * invd[i2]
        w3 = (C3x * mx + C3y * my + C3z * mz) * invD * invd[i3]
        N += w1 * fv[vb + i1] + w2 * fv[vb + i2] + w3 * fv[vb + i3]
        W += w1 + w2 + w3
    return 0, N, W, 0.0


@njit(cache=True, parallel=True)
def exact_kernel(points, v_ptr, P, fv, e_ptr, e_a, e_b, f_ptr, fl_v, fl_e, fl_s, f_ok, eps_vertex, eps_snap, out):
    """f̂ at every point: sum over all ranges (parallel over points)."""
    k = points.shape[0]
    R = f_ptr.shape[0] - 1
    maxv = 1
    maxe = 1
    for r in range(R):
        maxv = max(maxv, v_ptr[r + 1] - v_ptr[r])
        maxe = max(maxe, e_ptr[r + 1] - e_ptr[r])
    for p in prange(k):
        ux = np.empty(maxv)
        uy = np.empty(maxv)
        uz = np.empty(maxv)
        invd = np.empty(maxv)
        cx = np.empty(maxe)
        cy = np.empty(maxe)
        cz = np.empty(maxe)
        T = np.empty(maxe)
        th = np.empty(maxe)
        x0 = points[p, 0]
        x1 = points[p, 1]
        x2 = points[p, 2]
        N = 0.0
        W = 0.0
        snapped = False
        val = 0.0
        for r in range(R):
            st, n_r, w_r, v_r = range_contribution(
                x0, x1, x2, v_ptr[r], v_ptr[r + 1], e_ptr[r], e_ptr[r + 1], f_ptr[r], f_ptr[r + 1],
                P, fv, e_a, e_b, fl_v, fl_e, fl_s, f_ok, ux, uy, uz, invd, cx, cy, cz, T, th,
                eps_vertex, eps_snap,
            )
            if st == SNAP:
                snapped = True
                val = v_r
                break
            N += n_r
            W += w_r
        out[p] = val if snapped else N / W
