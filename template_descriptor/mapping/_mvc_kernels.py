"""Compiled (numba) kernels of exact mean-value interpolation.

Private module: :mod:`template_descriptor.mapping.mean_value` is the public
front; the functions here trust their (validated) inputs.

Notation (Ju, Schaefer, Warren 2005; Floater, Kós, Reimers 2005).  For a query
point x and a model vertex v_j: ``d_j = |v_j - x|``, ``u_j = (v_j - x)/d_j``.
Per undirected edge (a, b), computed once per point and shared by the edge's
two faces::

    θ = 2 atan(|u_a - u_b| / |u_a + u_b|)        (arc length, accurate on [0, π])
    s = sin θ = |u_a - u_b| |u_a + u_b| / 2
    ν = 1 - cos θ = |u_a - u_b|² / 2

one arctangent per edge, evaluated by :func:`atan2pos` (a polynomial that the
compiler vectorizes; ~2 ulp).  For a face (v_1, v_2, v_3), counter-clockwise
from outside, let C_i = u_{i+1} × u_{i+2} (the edge opposite v_i), so that
``n_i = C_i / s_i`` are the normals of the planes through x and the edges and
the mean vector of the spherical triangle is ``m = ½ Σ_i θ_i n_i``.  Writing
``m = Σ_j λ_j u_j`` gives ``λ_i = (C_i · m) / D`` with
``D = det[u_1, u_2, u_3]``, and by the Binet–Cauchy identity
``C_i · C_j = cos θ_i cos θ_j - cos θ_k = ν_k - ν_i - ν_j + ν_i ν_j`` (i, j, k
distinct) and ``C_i · C_i = s_i²``, so::

    2 C_1 · m = θ_1 s_1 + (θ_2/s_2) P_3 + (θ_3/s_3) P_2,   P_k = C_i · C_j   (cyclic)
    D = (u_1 · Ñ) / (d_2 d_3),     Ñ = (v_2 - v_1) × (v_3 - v_1)

-- scalars per edge and one precomputed normal per face, no cross products
per point.  The face adds ``w_i = λ_i / d_i`` to v_i's weight and f_hat(x) =
Σ w_i f_i / Σ w_i.  Faces seen (almost) edge-on, where λ = (C·m)/D cancels,
are recomputed by :func:`near_plane_face`, a cancellation-free planar form.

Layout: faces are ordered along a Morton curve and cut into *ranges* (cache
sized chunks in exact mode, tree leaves in far-field mode).  Each range owns
private copies of its vertices and edges.  Results are summed per point in a
fixed order, so they do not depend on the number of threads.  All kernels use
``error_model='numpy'`` (no Python zero-division checks, which would block
vectorization) and no fast-math except FMA contraction.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

__all__ = [
    "SNAP",
    "NEAR_PLANE_RATIO",
    "POINT_BLOCK",
    "face_edges",
    "build_ranges",
    "atan2pos",
    "near_plane_face",
    "range_contribution",
    "exact_kernel",
]

#: Status of :func:`range_contribution` / :func:`near_plane_face` when x is
#: within the snapping distance of a vertex or a face (the value is final).
SNAP = 1

#: A face with |D| <= NEAR_PLANE_RATIO * (ν_1 + ν_2 + ν_3) (x within about
#: 1e-4 of its plane, relative to its angular size) goes to
#: :func:`near_plane_face`; above it the general formula's error is about
#: 1e-16 / NEAR_PLANE_RATIO in λ (absolute), i.e. 1e-12.
NEAR_PLANE_RATIO = 1e-4

#: Points evaluated together against each range (the range's data is then
#: read once from memory for POINT_BLOCK points).
POINT_BLOCK = 4

_JIT = dict(cache=True, error_model="numpy", fastmath={"contract"})

_TAN_PI_8 = 0.41421356237309504880
_PI_4 = 0.78539816339744830962
_PI_2 = 1.57079632679489661923


# ----------------------------------------------------------------- preparation


@njit(cache=True)
def face_edges(F: np.ndarray, n: int):
    """Undirected edges of a triangle list and, per face corner, its opposite edge.

    Returns ``(edges, fe)``: ``edges`` (E, 2) int64 with ``edges[:, 0] <
    edges[:, 1]``; ``fe[f, i]`` the edge opposite corner i of face f (between
    ``F[f, i+1]`` and ``F[f, i+2]``).  Open addressing hash, O(m).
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
    edges = np.empty((ne, 2), np.int64)
    edges[:, 0] = ea[:ne]
    edges[:, 1] = eb[:ne]
    return edges, fe


@njit(cache=True)
def build_ranges(F: np.ndarray, order: np.ndarray, ptr: np.ndarray, edges: np.ndarray, fe: np.ndarray, n: int):
    """Range-local vertex and edge lists for the faces ``order[ptr[r]:ptr[r+1]]``.

    Returns ``(v_ptr, v_gid, e_ptr, e_a, e_b, fl_v, fl_e)``: range r owns the
    local vertices ``v_gid[v_ptr[r]:v_ptr[r+1]]`` (global ids) and local edges
    ``e_ptr[r]:e_ptr[r+1]``, whose endpoints ``e_a``, ``e_b`` index the range's
    vertex block; ``fl_v[j]`` and ``fl_e[j]`` are face ``order[j]``'s corners
    and opposite edges as local indices.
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
        v_ptr[r + 1] = nv
        e_ptr[r + 1] = nedge
    return v_ptr, v_gid[:nv].copy(), e_ptr, e_a[:nedge].copy(), e_b[:nedge].copy(), fl_v, fl_e


# ------------------------------------------------------------------ arithmetic


@njit(inline="always", **_JIT)
def atan2pos(a: float, b: float) -> float:
    """atan2(a, b) for a, b >= 0 (not both 0), branch-free so loops vectorize.

    Reduction to |y| <= tan(π/8) (atan z = π/4 + atan((z-1)/(z+1)), atan z =
    π/2 - atan(1/z)), then the Taylor series Σ_{k<20} (-1)^k y^{2k+1}/(2k+1),
    whose truncation error is below 1e-17 there.  Measured: at most 2 ulp from
    libm's atan2 on [0, π/2].
    """
    sw = a > b
    hi = a if sw else b
    lo = b if sw else a
    big = lo > _TAN_PI_8 * hi
    num = lo - hi if big else lo
    den = lo + hi if big else hi
    y = num / den
    y2 = y * y
    p = -0.02564102564102564
    p = p * y2 + 0.02702702702702703
    p = p * y2 - 0.02857142857142857
    p = p * y2 + 0.030303030303030304
    p = p * y2 - 0.03225806451612903
    p = p * y2 + 0.034482758620689655
    p = p * y2 - 0.037037037037037035
    p = p * y2 + 0.04
    p = p * y2 - 0.043478260869565216
    p = p * y2 + 0.047619047619047616
    p = p * y2 - 0.05263157894736842
    p = p * y2 + 0.058823529411764705
    p = p * y2 - 0.06666666666666667
    p = p * y2 + 0.07692307692307693
    p = p * y2 - 0.09090909090909091
    p = p * y2 + 0.1111111111111111
    p = p * y2 - 0.14285714285714285
    p = p * y2 + 0.2
    p = p * y2 - 0.3333333333333333
    p = p * y2 + 1.0
    r = y * p + (_PI_4 if big else 0.0)
    return _PI_2 - r if sw else r


@njit(**_JIT)
def _atanc(z: float) -> float:
    """atan(z) / z, accurate near 0."""
    if abs(z) < 1e-4:
        z2 = z * z
        return 1.0 - z2 / 3.0 + z2 * z2 / 5.0
    return math.atan(z) / z


# ------------------------------------------------------------- near-plane face


@njit(**_JIT)
def near_plane_face(x0, x1, x2, P, fv, i1, i2, i3, eps_snap):
    """Weights of one face seen (almost) edge-on from x, without cancellation.

    Parameters
    ----------
    x0, x1, x2 : float
        Query point x.
    P : (3, nv) float64
        Vertex coordinates (x row, y row, z row); the face is columns i1, i2,
        i3, counter-clockwise seen from outside.
    fv : (nv,) float64
        Vertex values f.
    eps_snap : float
        Absolute snapping distance to the face.

    Returns
    -------
    status : int
        0: the contributions are final; 2: the foot of x lies in the closed
        face and x is off the face by more than ``eps_snap`` (the general
        formula is accurate there: use it); :data:`SNAP`: x lies within
        ``eps_snap`` of the face and ``value`` is the face's linear interpolant
        at the foot of x (barycentrics clipped to the triangle).
    n_c, w_c : float
        The face's Σ_i w_i f_i and Σ_i w_i (status 0).
    value : float
        Snapped value (status SNAP).

    Notes
    -----
    With N the unit normal, H = N·(v_1 - x) the height of the plane above x,
    q = x + H N the foot, and per directed edge a -> b its length L, inward
    in-plane normal t = N × (b - a)/L, signed distance δ = t·(q - a) of the
    foot to the edge's line and r = sqrt(δ² + H²), the unit normal of the plane
    through x, a, b is exactly n = (δ N + H t)/r.  The mean vector
    m = ½ Σ θ n then splits into m·N = ½ Σ θ δ/r and m_∥ = (H/2) Σ θ t/r, and
    w = H J with ``Σ_j J_j = S0 = m·N/H²``, ``Σ_j J_j (v_j - q) = S1 = m_∥/H``,
    solved with the face's barycentric coordinates.  For a foot outside the
    face the edges' planar angles φ seen from q sum (signed) to zero, so

        S0 = ½ Σ sgn(δ) [(θ - φ)/H² - θ/(r (r + |δ|))],

    where ``θ - φ = atan2(L H² (p/(r + |δ|) - |δ|), (p + H²) p + L² r |δ|)``,
    p = (a - q)·(b - q), carries its factor H² in closed form: nothing cancels
    as H -> 0 and the weights vanish linearly with H, as they should.
    """
    ax = P[0, i1]
    ay = P[1, i1]
    az = P[2, i1]
    e1x = P[0, i2] - ax
    e1y = P[1, i2] - ay
    e1z = P[2, i2] - az
    e2x = P[0, i3] - ax
    e2y = P[1, i3] - ay
    e2z = P[2, i3] - az
    nx = e1y * e2z - e1z * e2y
    ny = e1z * e2x - e1x * e2z
    nz = e1x * e2y - e1y * e2x
    A2 = math.sqrt(nx * nx + ny * ny + nz * nz)
    if not A2 > 0.0:
        return 0, 0.0, 0.0, 0.0
    nx /= A2
    ny /= A2
    nz /= A2
    H = nx * (ax - x0) + ny * (ay - x1) + nz * (az - x2)
    idx = (i1, i2, i3)
    vx = np.empty(3)
    vy = np.empty(3)
    vz = np.empty(3)
    for j in range(3):  # in-plane vectors v'_j = (v_j - x) - H N = v_j - q
        vx[j] = P[0, idx[j]] - x0 - H * nx
        vy[j] = P[1, idx[j]] - x1 - H * ny
        vz[j] = P[2, idx[j]] - x2 - H * nz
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
        tx[j] = (ny * gz - nz * gy) / Lj
        ty[j] = (nz * gx - nx * gz) / Lj
        tz[j] = (nx * gy - ny * gx) / Lj
        dl[j] = -(tx[j] * vx[p] + ty[j] * vy[p] + tz[j] * vz[p])
        dmin = min(dmin, dl[j])
    fa = fv[i1]
    fb = fv[i2]
    fc = fv[i3]
    if abs(H) <= eps_snap and dmin >= -eps_snap:
        b0 = max(L[0] * dl[0], 0.0)
        b1 = max(L[1] * dl[1], 0.0)
        b2 = max(L[2] * dl[2], 0.0)
        s = b0 + b1 + b2
        if not s > 0.0:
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
        pab = (vx[p] + H * nx) * (vx[q] + H * nx) + (vy[p] + H * ny) * (vy[q] + H * ny) + (vz[p] + H * nz) * (vz[q] + H * nz)
        th = math.atan2(L[j] * r, pab)  # |(a - x) × (b - x)| = L r exactly
        S1x += th * tx[j] / r
        S1y += th * ty[j] / r
        S1z += th * tz[j] / r
        if d != 0.0:
            pp = vx[p] * vx[q] + vy[p] * vy[q] + vz[p] * vz[q]
            y = L[j] * (pp / (r + ad) - ad)
            X = (pp + H2) * pp + L[j] * L[j] * r * ad
            if X > 0.0:
                G = (y / X) * _atanc(H2 * y / X)
            else:
                G = math.atan2(H2 * y, X) / H2
            sg = 1.0 if d > 0.0 else -1.0
            S0 += sg * (G - th / (r * (r + ad)))
    S0 *= 0.5
    S1x *= 0.5
    S1y *= 0.5
    S1z *= 0.5
    nc = 0.0
    wc = 0.0
    fj = (fa, fb, fc)
    for j in range(3):
        J = L[j] * (S0 * dl[j] + tx[j] * S1x + ty[j] * S1y + tz[j] * S1z) / A2
        w = H * J
        wc += w
        nc += w * fj[j]
    return 0, nc, wc, 0.0


# ------------------------------------------------------------------ the kernel


@njit(inline="always", **_JIT)
def range_contribution(
    x0, x1, x2, vb, ve, eb, ee, fb, fe_, P, fv, e_a, e_b, fl_v, fl_e, fN,
    ux, uy, uz, invd, TS, T, NU, nbuf, wbuf, flag, eps_vertex, eps_snap,
):
    """Σ_i w_i f_i and Σ_i w_i over the faces fb..fe_ of one range, for point x.

    ``P[:, vb:ve]``, ``fv[vb:ve]`` are the range's vertices and values; edges
    ``eb:ee`` index into them; ``fN[:, j]`` is face j's Ñ (zero for zero-area
    faces).  Scratch arrays hold at least the range's vertex, edge and face
    counts.  Returns ``(status, N, W, value)``; status :data:`SNAP` when x is
    within ``eps_vertex`` of a vertex or ``eps_snap`` of a face (``value`` is
    then f_hat(x)).
    """
    nv = ve - vb
    for j in range(nv):  # unit vectors and distances once per (point, vertex)
        ex = P[0, vb + j] - x0
        ey = P[1, vb + j] - x1
        ez = P[2, vb + j] - x2
        inv = 1.0 / math.sqrt(ex * ex + ey * ey + ez * ez)
        ux[j] = ex * inv
        uy[j] = ey * inv
        uz[j] = ez * inv
        invd[j] = inv
    jmax = 0
    imax = invd[0]
    for j in range(1, nv):
        if invd[j] > imax:
            imax = invd[j]
            jmax = j
    if not imax < 1.0 / eps_vertex:  # also catches d == 0 (inv = inf)
        return SNAP, 0.0, 0.0, fv[vb + jmax]
    ne = ee - eb
    for e in range(ne):  # one arc per (point, edge)
        a = e_a[eb + e]
        b = e_b[eb + e]
        dx = ux[a] - ux[b]
        dy = uy[a] - uy[b]
        dz = uz[a] - uz[b]
        sx = ux[a] + ux[b]
        sy = uy[a] + uy[b]
        sz = uz[a] + uz[b]
        dd2 = dx * dx + dy * dy + dz * dz
        ss2 = sx * sx + sy * sy + sz * sz
        dn = math.sqrt(dd2)
        sn = math.sqrt(ss2)
        th = 2.0 * atan2pos(dn, sn)
        s = 0.5 * dn * sn
        TS[e] = th * s
        T[e] = th / s if s > 0.0 else 1.0
        NU[e] = 0.5 * dd2
    nf = fe_ - fb
    for jj in range(nf):  # branch-free per face; edge-on faces flagged
        j = fb + jj
        i1 = fl_v[j, 0]
        i2 = fl_v[j, 1]
        i3 = fl_v[j, 2]
        k1 = fl_e[j, 0]
        k2 = fl_e[j, 1]
        k3 = fl_e[j, 2]
        n1 = NU[k1]
        n2 = NU[k2]
        n3 = NU[k3]
        T1 = T[k1]
        T2 = T[k2]
        T3 = T[k3]
        p3 = n3 - n1 - n2 + n1 * n2  # C_1 . C_2
        p1 = n1 - n2 - n3 + n2 * n3  # C_2 . C_3
        p2 = n2 - n1 - n3 + n1 * n3  # C_1 . C_3
        c1 = TS[k1] + T2 * p3 + T3 * p2
        c2 = T1 * p3 + TS[k2] + T3 * p1
        c3 = T1 * p2 + T2 * p1 + TS[k3]
        id1 = invd[i1]
        id2 = invd[i2]
        id3 = invd[i3]
        D = (ux[i1] * fN[0, j] + uy[i1] * fN[1, j] + uz[i1] * fN[2, j]) * id2 * id3
        near = abs(D) <= NEAR_PLANE_RATIO * (n1 + n2 + n3)
        g = 0.5 / D
        a1 = c1 * id1
        a2 = c2 * id2
        a3 = c3 * id3
        tn = (a1 * fv[vb + i1] + a2 * fv[vb + i2] + a3 * fv[vb + i3]) * g
        tw = (a1 + a2 + a3) * g
        nbuf[jj] = 0.0 if near else tn
        wbuf[jj] = 0.0 if near else tw
        flag[jj] = near
    N = 0.0
    W = 0.0
    for jj in range(nf):
        if flag[jj]:
            j = fb + jj
            if fN[0, j] == 0.0 and fN[1, j] == 0.0 and fN[2, j] == 0.0:
                continue  # zero-area face
            i1 = vb + fl_v[j, 0]
            i2 = vb + fl_v[j, 1]
            i3 = vb + fl_v[j, 2]
            st, nc, wc, val = near_plane_face(x0, x1, x2, P, fv, i1, i2, i3, eps_snap)
            if st == SNAP:
                return SNAP, 0.0, 0.0, val
            if st == 2:  # foot inside, off the face: general formula is accurate
                k1 = fl_e[j, 0]
                k2 = fl_e[j, 1]
                k3 = fl_e[j, 2]
                n1 = NU[k1]
                n2 = NU[k2]
                n3 = NU[k3]
                p3 = n3 - n1 - n2 + n1 * n2
                p1 = n1 - n2 - n3 + n2 * n3
                p2 = n2 - n1 - n3 + n1 * n3
                c1 = TS[k1] + T[k2] * p3 + T[k3] * p2
                c2 = T[k1] * p3 + TS[k2] + T[k3] * p1
                c3 = T[k1] * p2 + T[k2] * p1 + TS[k3]
                l1 = fl_v[j, 0]
                l2 = fl_v[j, 1]
                l3 = fl_v[j, 2]
                D = (ux[l1] * fN[0, j] + uy[l1] * fN[1, j] + uz[l1] * fN[2, j]) * invd[l2] * invd[l3]
                if D == 0.0:
                    st, nc, wc, val = near_plane_face(x0, x1, x2, P, fv, i1, i2, i3, np.inf)
                    return SNAP, 0.0, 0.0, val
                g = 0.5 / D
                a1 = c1 * invd[l1]
                a2 = c2 * invd[l2]
                a3 = c3 * invd[l3]
                nc = (a1 * fv[i1] + a2 * fv[i2] + a3 * fv[i3]) * g
                wc = (a1 + a2 + a3) * g
            N += nc
            W += wc
        else:
            N += nbuf[jj]
            W += wbuf[jj]
    return 0, N, W, 0.0


@njit(parallel=True, **_JIT)
def exact_kernel(points, v_ptr, P, fv, e_ptr, e_a, e_b, f_ptr, fl_v, fl_e, fN, eps_vertex, eps_snap, out):
    """f_hat at every point, summing all ranges (parallel over blocks of points)."""
    k = points.shape[0]
    R = f_ptr.shape[0] - 1
    maxv = 1
    maxe = 1
    maxf = 1
    for r in range(R):
        maxv = max(maxv, v_ptr[r + 1] - v_ptr[r])
        maxe = max(maxe, e_ptr[r + 1] - e_ptr[r])
        maxf = max(maxf, f_ptr[r + 1] - f_ptr[r])
    B = POINT_BLOCK
    nblocks = (k + B - 1) // B
    for blk in prange(nblocks):
        ux = np.empty(maxv)
        uy = np.empty(maxv)
        uz = np.empty(maxv)
        invd = np.empty(maxv)
        TS = np.empty(maxe)
        T = np.empty(maxe)
        NU = np.empty(maxe)
        nbuf = np.empty(maxf)
        wbuf = np.empty(maxf)
        flag = np.empty(maxf, np.bool_)
        p0 = blk * B
        p1 = min(k, p0 + B)
        Nacc = np.zeros(B)
        Wacc = np.zeros(B)
        done = np.zeros(B, np.bool_)
        val = np.zeros(B)
        for r in range(R):
            for p in range(p0, p1):
                q = p - p0
                if done[q]:
                    continue
                st, n_r, w_r, v_r = range_contribution(
                    points[p, 0], points[p, 1], points[p, 2],
                    v_ptr[r], v_ptr[r + 1], e_ptr[r], e_ptr[r + 1], f_ptr[r], f_ptr[r + 1],
                    P, fv, e_a, e_b, fl_v, fl_e, fN, ux, uy, uz, invd, TS, T, NU, nbuf, wbuf, flag,
                    eps_vertex, eps_snap,
                )
                if st == SNAP:
                    done[q] = True
                    val[q] = v_r
                else:
                    Nacc[q] += n_r
                    Wacc[q] += w_r
        for p in range(p0, p1):
            q = p - p0
            out[p] = val[q] if done[q] else Nacc[q] / Wacc[q]
