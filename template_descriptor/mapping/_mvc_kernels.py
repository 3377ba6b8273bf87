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
private copies of its vertices and edges.  Per range the work is a few
contiguous loops that the compiler vectorizes (AVX2 here), each indexed
gather split into its own loop (a loop that gathers and stores cannot be
vectorized: numba cannot tell the compiler that the arrays do not alias).

Floating point: ``error_model='numpy'`` (no Python zero-division checks, which
also block vectorization); FMA contraction everywhere; reassociation only in
the per-range sum of the face terms (:func:`_sum2`), which changes the order
of that sum, not its accuracy.  The order is fixed for a compiled kernel and
each point is summed by one thread, so results are bit-identical across runs
and thread counts (tested).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

__all__ = [
    "face_data",
    "SNAP",
    "NEAR_PLANE_RATIO",
    "POINT_BLOCK",
    "build_ranges",
    "morton_codes",
    "radix_argsort",
    "sort_faces",
    "extent",
    "atan2pos",
    "near_plane_face",
    "range_contribution",
    "range_eval",
    "exact_kernel",
]

#: Status of :func:`range_contribution` / :func:`near_plane_face` when x is
#: within the snapping distance of a vertex or a face (the value is final).
SNAP = 1

#: A face with |D| <= NEAR_PLANE_RATIO * (ν_1 + ν_2 + ν_3) (x within about
#: 1e-3 of its plane, relative to its angular size) goes to
#: :func:`near_plane_face` (the choice is measured in ``docs/mapping.md``).
NEAR_PLANE_RATIO = 1e-3

#: Points evaluated together against each range (the range's data is then
#: read once from memory for POINT_BLOCK points).
POINT_BLOCK = 4

_JIT = dict(cache=True, error_model="numpy", fastmath={"contract"})

_TAN_PI_8 = 0.41421356237309504880
_PI_4 = 0.78539816339744830962
_PI_2 = 1.57079632679489661923


# ----------------------------------------------------------------- preparation


@njit(cache=True)
def _spread3(x):
    """Insert two zero bits between the low 21 bits of x (Morton interleave)."""
    x = x & np.uint64(0x1FFFFF)
    x = (x | (x << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    x = (x | (x << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    x = (x | (x << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    x = (x | (x << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    x = (x | (x << np.uint64(2))) & np.uint64(0x1249249249249249)
    return x


@njit(parallel=True, cache=True, error_model="numpy")
def face_data(V: np.ndarray, F: np.ndarray, eps_degenerate: float):
    """Per face: Morton code of the centroid, Ñ = (v2 - v1) × (v3 - v1), positive-area flag, centroid.

    A face is zero-area when |Ñ|² <= eps_degenerate² × (longest edge)⁴; its Ñ
    is then set to 0.
    """
    m = F.shape[0]
    N = np.empty((m, 3))
    Cn = np.empty((m, 3))
    ok = np.empty(m, np.bool_)
    for f in prange(m):
        a = F[f, 0]
        b = F[f, 1]
        c = F[f, 2]
        e1x = V[b, 0] - V[a, 0]
        e1y = V[b, 1] - V[a, 1]
        e1z = V[b, 2] - V[a, 2]
        e2x = V[c, 0] - V[a, 0]
        e2y = V[c, 1] - V[a, 1]
        e2z = V[c, 2] - V[a, 2]
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        l1 = e1x * e1x + e1y * e1y + e1z * e1z
        l2 = e2x * e2x + e2y * e2y + e2z * e2z
        l3 = (e2x - e1x) ** 2 + (e2y - e1y) ** 2 + (e2z - e1z) ** 2
        lm = max(l1, max(l2, l3))
        n2 = nx * nx + ny * ny + nz * nz
        good = n2 > eps_degenerate * eps_degenerate * lm * lm
        ok[f] = good
        N[f, 0] = nx if good else 0.0
        N[f, 1] = ny if good else 0.0
        N[f, 2] = nz if good else 0.0
        for k in range(3):
            Cn[f, k] = (V[a, k] + V[b, k] + V[c, k]) / 3.0
    return morton_codes(Cn), N, ok, Cn


@njit(parallel=True, cache=True, error_model="numpy")
def morton_codes(X: np.ndarray) -> np.ndarray:
    """Morton codes (21 bits per axis) of the points ``X`` (m, 3) on a cubic grid over their bounding box."""
    m = X.shape[0]
    lo, hi = _bbox(X)
    ext = max(hi[0] - lo[0], max(hi[1] - lo[1], hi[2] - lo[2]))
    scale = (2.0**21 - 1.0) / ext if ext > 0.0 else 0.0
    codes = np.empty(m, np.uint64)
    for f in prange(m):
        code = np.uint64(0)
        for k in range(3):
            q = np.uint64(min((X[f, k] - lo[k]) * scale, 2.0**21 - 1.0))
            code |= _spread3(q) << np.uint64(k)
        codes[f] = code
    return codes


@njit(cache=True)
def radix_argsort(codes: np.ndarray):
    """``(argsort(codes, kind="stable"), sorted codes)`` for uint64 codes, in O(m).

    A least-significant-digit radix sort with 11-bit digits; a digit that is
    the same for every code is skipped.
    """
    m = codes.shape[0]
    order = np.arange(m)
    tmp = np.empty(m, np.int64)
    keys = codes.copy()
    ktmp = np.empty(m, np.uint64)
    cnt = np.empty(2049, np.int64)
    mask = np.uint64(2047)
    for shift in range(0, 64, 11):
        sh = np.uint64(shift)
        cnt[:] = 0
        for j in range(m):
            cnt[((keys[j] >> sh) & mask) + 1] += 1
        if m == 0 or cnt[((keys[0] >> sh) & mask) + 1] == m:
            continue  # one digit value: this pass would not move anything
        for d in range(2048):
            cnt[d + 1] += cnt[d]
        for j in range(m):
            d = (keys[j] >> sh) & mask
            q = cnt[d]
            cnt[d] = q + 1
            ktmp[q] = keys[j]
            tmp[q] = order[j]
        keys, ktmp = ktmp, keys
        order, tmp = tmp, order
    return order, keys


@njit(parallel=True, cache=True)
def sort_faces(codes: np.ndarray, N: np.ndarray, Cn: np.ndarray):
    """Faces in Morton order: ``(order, codes[order], N[order].T, Cn[order])``, normals as (3, m).

    ``order = argsort(codes, kind="stable")`` (by :func:`radix_argsort`).
    """
    m = codes.shape[0]
    order, keys = radix_argsort(codes)
    NT = np.empty((3, m))
    Cs = np.empty((m, 3))
    for j in prange(m):
        g = order[j]
        for k in range(3):
            NT[k, j] = N[g, k]
            Cs[j, k] = Cn[g, k]
    return order, keys, NT, Cs


@njit(cache=True)
def _bbox(X: np.ndarray):
    """Lower and upper corners (3,) of the bounding box of the rows of ``X`` (n, 3)."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i in range(X.shape[0]):
        for k in range(3):
            lo[k] = min(lo[k], X[i, k])
            hi[k] = max(hi[k], X[i, k])
    return lo, hi


@njit(cache=True)
def extent(V: np.ndarray) -> float:
    """Diagonal of the bounding box of the rows of ``V`` (n, 3)."""
    lo, hi = _bbox(V)
    return math.sqrt((hi[0] - lo[0]) ** 2 + (hi[1] - lo[1]) ** 2 + (hi[2] - lo[2]) ** 2)


@njit(inline="always", cache=True)
def _local_id(key, stamp, keys, ids, r, shift, mask, count):
    """Range r's local id of ``key`` in an open-addressing table, adding it as id ``count`` when absent.

    Linear probing from the Fibonacci hash of key (the high bits of key × 2^64/φ); the live
    entries of range r carry stamp r, so the table is never cleared.  Returns (id, added).
    """
    s = (np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(shift)
    while stamp[s] == r and keys[s] != key:
        s = (s + np.uint64(1)) & np.uint64(mask)
    if stamp[s] == r:
        return ids[s], False
    stamp[s] = r
    keys[s] = key
    ids[s] = count
    return count, True


@njit(parallel=True, cache=True)
def build_ranges(F: np.ndarray, order: np.ndarray, ptr: np.ndarray, n: int):
    """Range-local vertex and edge lists for the faces ``order[ptr[r]:ptr[r+1]]``.

    Returns ``(v_ptr, v_gid, e_ptr, e_a, e_b, fl_v, fl_e)``: range r owns the
    local vertices ``v_gid[v_ptr[r]:v_ptr[r+1]]`` (global ids, in order of
    first appearance) and local edges ``e_ptr[r]:e_ptr[r+1]`` (undirected, in
    order of first appearance), whose endpoints ``e_a``, ``e_b`` (the lower,
    then the higher global id) index the range's vertex block; ``fl_v[j]`` and
    ``fl_e[j]`` are face ``order[j]``'s corners and opposite edges (edge i
    between corners i+1 and i+2) as local indices.  ``n``: number of vertices.

    Each range deduplicates its own corners and edges in small hash tables
    (no global edge list), so the ranges are built in parallel; each range
    writes into a block of 3 × its faces, compacted at the end.
    """
    m = order.shape[0]
    R = ptr.shape[0] - 1
    maxf = 1
    for r in range(R):
        maxf = max(maxf, ptr[r + 1] - ptr[r])
    size = 2
    bits = 1
    while size < 12 * maxf:  # load factor at most 1/4
        size *= 2
        bits += 1
    mask = size - 1
    shift = 64 - bits
    vs = np.empty(3 * m, np.int64)
    ea = np.empty(3 * m, np.int32)
    eb = np.empty(3 * m, np.int32)
    nv_r = np.zeros(R + 1, np.int64)
    ne_r = np.zeros(R + 1, np.int64)
    fl_v = np.empty((m, 3), np.int32)
    fl_e = np.empty((m, 3), np.int32)
    CH = max(1, min(16, R // 16))  # ranges per parallel task (each allocates its tables once)
    for ch in prange((R + CH - 1) // CH):
        vstamp = np.full(size, -1, np.int64)
        vkey = np.empty(size, np.int64)
        vval = np.empty(size, np.int32)
        estamp = np.full(size, -1, np.int64)
        ekey = np.empty(size, np.int64)
        evl = np.empty(size, np.int32)
        for r in range(ch * CH, min(R, ch * CH + CH)):
            base = 3 * ptr[r]
            nv = 0
            ne = 0
            for j in range(ptr[r], ptr[r + 1]):
                g = order[j]
                for i in range(3):
                    v = F[g, i]
                    lv, added = _local_id(v, vstamp, vkey, vval, r, shift, mask, nv)
                    if added:
                        vs[base + nv] = v
                        nv += 1
                    fl_v[j, i] = lv
                for i in range(3):
                    i1 = (i + 1) % 3
                    i2 = (i + 2) % 3
                    a = F[g, i1]
                    b = F[g, i2]
                    la = fl_v[j, i1]
                    lb = fl_v[j, i2]
                    if a > b:
                        a, b = b, a
                        la, lb = lb, la
                    le, added = _local_id(a * n + b, estamp, ekey, evl, r, shift, mask, ne)
                    if added:
                        ea[base + ne] = la
                        eb[base + ne] = lb
                        ne += 1
                    fl_e[j, i] = le
            nv_r[r + 1] = nv
            ne_r[r + 1] = ne
    v_ptr = np.cumsum(nv_r)
    e_ptr = np.cumsum(ne_r)
    v_gid = np.empty(v_ptr[R], np.int64)
    e_a = np.empty(e_ptr[R], np.int32)
    e_b = np.empty(e_ptr[R], np.int32)
    for r in prange(R):
        base = 3 * ptr[r]
        for q in range(v_ptr[r + 1] - v_ptr[r]):
            v_gid[v_ptr[r] + q] = vs[base + q]
        for q in range(e_ptr[r + 1] - e_ptr[r]):
            e_a[e_ptr[r] + q] = ea[base + q]
            e_b[e_ptr[r] + q] = eb[base + q]
    return v_ptr, v_gid, e_ptr, e_a, e_b, fl_v, fl_e


# ------------------------------------------------------------------ arithmetic


@njit(inline="always", **_JIT)
def _atan_poly(y2: float) -> float:
    """atan(y)/y as a polynomial in y² for |y| <= tan(π/8).

    The Taylor series Σ_{k<20} (-1)^k y^{2k}/(2k+1): truncation error below
    1e-17 on the interval.
    """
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
    return p


@njit(inline="always", **_JIT)
def atan2pos(a: float, b: float) -> float:
    """atan2(a, b) for a, b >= 0 (not both 0), branch-free so loops vectorize.

    Reduction to |y| <= tan(π/8) (atan z = π/2 - atan(1/z), atan z = π/4 +
    atan((z-1)/(z+1))), then :func:`_atan_poly`.  Measured: at most 2 ulp from
    libm's atan2 on [0, π/2].
    """
    sw = a > b
    hi = a if sw else b
    lo = b if sw else a
    big = lo > _TAN_PI_8 * hi
    num = lo - hi if big else lo
    den = lo + hi if big else hi
    y = num / den
    r = y * _atan_poly(y * y) + (_PI_4 if big else 0.0)
    return _PI_2 - r if sw else r


@njit(inline="always", **_JIT)
def edge_terms(dd2: float, ss2: float):
    """(θ s, θ / s, ν) of an edge from dd2 = |u_a - u_b|², ss2 = |u_a + u_b|².

    θ = 2 atan(|u_a - u_b| / |u_a + u_b|) with one square root and one
    division: with P = sqrt(dd2 ss2) = 2 sin θ, tan(θ/2) or its inverse is
    P / max(dd2, ss2), and the second reduction (z - 1)/(z + 1) equals
    (lo2 - hi2)/(lo2 + hi2 + 2P); the reciprocals of the denominator and of P
    come from one division.  θ/s is set to 1 where s = 0 (u_a = ±u_b: the edge's
    faces are then edge-on and handled by :func:`near_plane_face`).
    """
    P = math.sqrt(dd2 * ss2)
    sw = dd2 > ss2
    hi2 = dd2 if sw else ss2
    lo2 = ss2 if sw else dd2
    big = lo2 > (_TAN_PI_8 * _TAN_PI_8) * hi2
    num = lo2 - hi2 if big else P
    den = lo2 + hi2 + 2.0 * P if big else hi2
    pos = P > 0.0
    R = 1.0 / (den * P)
    y = num * (P * R) if pos else 0.0
    half = y * _atan_poly(y * y) + (_PI_4 if big else 0.0)
    half = _PI_2 - half if sw else half
    th = 2.0 * half
    T = 2.0 * th * (den * R) if pos else 1.0
    return 0.5 * th * P, T, 0.5 * dd2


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
        pab = ((vx[p] + H * nx) * (vx[q] + H * nx) + (vy[p] + H * ny) * (vy[q] + H * ny)
               + (vz[p] + H * nz) * (vz[q] + H * nz))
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

#: Rows of the per-thread scratch arrays.
_WV = 4  # per vertex: u_x, u_y, u_z, 1/d
_WE = 9  # per edge: gathered u_a, u_b (6), θ s, θ/s, ν
_WF = 21  # per face: gathered ν (3), θ/s (3), θ s (3), u_1 (3), 1/d (3), f (3), then N_f, W_f, edge-on flag


@njit(fastmath={"contract", "reassoc"}, error_model="numpy", cache=True, inline="always")
def _sum2(a, b, n):
    """Σ a[:n], Σ b[:n] (vectorized; a fixed order for a given build)."""
    sa = 0.0
    sb = 0.0
    for i in range(n):
        sa += a[i]
        sb += b[i]
    return sa, sb


@njit(inline="always", **_JIT)
def range_contribution(x0, x1, x2, r, rg, fv, wv, we, wf, eps_vertex, eps_snap):
    """Σ_i w_i f_i and Σ_i w_i over the faces of range r, for point x.

    ``rg`` is a :class:`~template_descriptor.mapping._prepared.Ranges`; ``fv``
    the values ``f[rg.v_gid]``; ``rg.fN[:, j]`` is face j's Ñ (zero for
    zero-area faces).  ``wv``, ``we``, ``wf`` are scratch arrays of shapes
    (4, >= vertices), (9, >= edges), (21, >= faces) of the range.  Returns
    ``(status, N, W, value)``; status :data:`SNAP` when x is within
    ``eps_vertex`` of a vertex or ``eps_snap`` of a face (``value`` is then
    f_hat(x)).

    Each stage is a gather loop (indexed loads into contiguous rows) followed
    by a contiguous arithmetic loop, which the compiler vectorizes (a loop
    mixing gathers with stores does not vectorize: the aliasing cannot be
    checked).
    """
    vb = rg.v_ptr[r]
    ve = rg.v_ptr[r + 1]
    eb = rg.e_ptr[r]
    ee = rg.e_ptr[r + 1]
    fb = rg.f_ptr[r]
    fe_ = rg.f_ptr[r + 1]
    P = rg.P
    e_a = rg.e_a
    e_b = rg.e_b
    fl_v = rg.fl_v
    fl_e = rg.fl_e
    fN = rg.fN
    nv = ve - vb
    for j in range(nv):  # unit vectors and distances, once per (point, vertex)
        ex = P[0, vb + j] - x0
        ey = P[1, vb + j] - x1
        ez = P[2, vb + j] - x2
        inv = 1.0 / math.sqrt(ex * ex + ey * ey + ez * ez)
        wv[0, j] = ex * inv
        wv[1, j] = ey * inv
        wv[2, j] = ez * inv
        wv[3, j] = inv
    jmax = 0
    imax = wv[3, 0]
    for j in range(1, nv):
        if wv[3, j] > imax:
            imax = wv[3, j]
            jmax = j
    if not imax < 1.0 / eps_vertex:  # also catches d == 0 (1/d = inf)
        return SNAP, 0.0, 0.0, fv[vb + jmax]
    ne = ee - eb
    for e in range(ne):  # gather the edges' unit vectors
        a = e_a[eb + e]
        b = e_b[eb + e]
        we[0, e] = wv[0, a]
        we[1, e] = wv[1, a]
        we[2, e] = wv[2, a]
        we[3, e] = wv[0, b]
        we[4, e] = wv[1, b]
        we[5, e] = wv[2, b]
    for e in range(ne):  # one arc per (point, edge)
        dx = we[0, e] - we[3, e]
        dy = we[1, e] - we[4, e]
        dz = we[2, e] - we[5, e]
        sx = we[0, e] + we[3, e]
        sy = we[1, e] + we[4, e]
        sz = we[2, e] + we[5, e]
        ts, t, nu = edge_terms(dx * dx + dy * dy + dz * dz, sx * sx + sy * sy + sz * sz)
        we[6, e] = ts
        we[7, e] = t
        we[8, e] = nu
    nf = fe_ - fb
    for jj in range(nf):  # gather per face
        j = fb + jj
        i1 = fl_v[j, 0]
        i2 = fl_v[j, 1]
        i3 = fl_v[j, 2]
        k1 = fl_e[j, 0]
        k2 = fl_e[j, 1]
        k3 = fl_e[j, 2]
        wf[0, jj] = we[8, k1]
        wf[1, jj] = we[8, k2]
        wf[2, jj] = we[8, k3]
        wf[3, jj] = we[7, k1]
        wf[4, jj] = we[7, k2]
        wf[5, jj] = we[7, k3]
        wf[6, jj] = we[6, k1]
        wf[7, jj] = we[6, k2]
        wf[8, jj] = we[6, k3]
        wf[9, jj] = wv[0, i1]
        wf[10, jj] = wv[1, i1]
        wf[11, jj] = wv[2, i1]
        wf[12, jj] = wv[3, i1]
        wf[13, jj] = wv[3, i2]
        wf[14, jj] = wv[3, i3]
        wf[15, jj] = fv[vb + i1]
        wf[16, jj] = fv[vb + i2]
        wf[17, jj] = fv[vb + i3]
    nflag = 0
    for jj in range(nf):  # the face formula, branch-free; edge-on faces flagged (W_f = NaN)
        n1 = wf[0, jj]
        n2 = wf[1, jj]
        n3 = wf[2, jj]
        T1 = wf[3, jj]
        T2 = wf[4, jj]
        T3 = wf[5, jj]
        p3 = n3 - n1 - n2 + n1 * n2  # C_1 . C_2
        p1 = n1 - n2 - n3 + n2 * n3  # C_2 . C_3
        p2 = n2 - n1 - n3 + n1 * n3  # C_1 . C_3
        c1 = wf[6, jj] + T2 * p3 + T3 * p2  # 2 C_i . m
        c2 = T1 * p3 + wf[7, jj] + T3 * p1
        c3 = T1 * p2 + T2 * p1 + wf[8, jj]
        j = fb + jj
        id2 = wf[13, jj]
        id3 = wf[14, jj]
        D = (wf[9, jj] * fN[0, j] + wf[10, jj] * fN[1, j] + wf[11, jj] * fN[2, j]) * id2 * id3
        near = abs(D) <= NEAR_PLANE_RATIO * (n1 + n2 + n3)
        g = 0.5 / D
        a1 = c1 * wf[12, jj]
        a2 = c2 * id2
        a3 = c3 * id3
        tn = (a1 * wf[15, jj] + a2 * wf[16, jj] + a3 * wf[17, jj]) * g
        tw = (a1 + a2 + a3) * g
        wf[18, jj] = 0.0 if near else tn
        wf[19, jj] = 0.0 if near else tw
        wf[20, jj] = 1.0 if near else 0.0
        nflag += 1 if near else 0
    N, W = _sum2(wf[18], wf[19], nf)
    if nflag == 0:
        return 0, N, W, 0.0
    for jj in range(nf):  # edge-on faces (rare)
        if wf[20, jj] == 0.0:
            continue
        j = fb + jj
        n1 = wf[0, jj]
        n2 = wf[1, jj]
        n3 = wf[2, jj]
        D = (wf[9, jj] * fN[0, j] + wf[10, jj] * fN[1, j] + wf[11, jj] * fN[2, j]) * wf[13, jj] * wf[14, jj]
        if fN[0, j] == 0.0 and fN[1, j] == 0.0 and fN[2, j] == 0.0:
            continue  # zero-area face
        i1 = vb + fl_v[j, 0]
        i2 = vb + fl_v[j, 1]
        i3 = vb + fl_v[j, 2]
        st, nc, wc, val = near_plane_face(x0, x1, x2, P, fv, i1, i2, i3, eps_snap)
        if st == SNAP:
            return SNAP, 0.0, 0.0, val
        if st == 2:  # foot inside, off the face: the general formula is accurate
            if D == 0.0:
                st, nc, wc, val = near_plane_face(x0, x1, x2, P, fv, i1, i2, i3, np.inf)
                return SNAP, 0.0, 0.0, val
            T1 = wf[3, jj]
            T2 = wf[4, jj]
            T3 = wf[5, jj]
            p3 = n3 - n1 - n2 + n1 * n2
            p1 = n1 - n2 - n3 + n2 * n3
            p2 = n2 - n1 - n3 + n1 * n3
            a1 = (wf[6, jj] + T2 * p3 + T3 * p2) * wf[12, jj]
            a2 = (T1 * p3 + wf[7, jj] + T3 * p1) * wf[13, jj]
            a3 = (T1 * p2 + T2 * p1 + wf[8, jj]) * wf[14, jj]
            g = 0.5 / D
            nc = (a1 * wf[15, jj] + a2 * wf[16, jj] + a3 * wf[17, jj]) * g
            wc = (a1 + a2 + a3) * g
        N += nc
        W += wc
    return 0, N, W, 0.0


@njit(**_JIT)
def range_eval(x0, x1, x2, r, rg, fv, wv, we, wf, eps_vertex, eps_snap):
    """:func:`range_contribution` of range r (one compiled copy shared by the exact and far-field kernels)."""
    return range_contribution(x0, x1, x2, r, rg, fv, wv, we, wf, eps_vertex, eps_snap)


@njit(inline="always", **_JIT)
def _padded(n):
    """A row length >= n whose byte stride is an odd multiple of 64 (rows of the
    scratch arrays then fall in different cache sets: a stride that is a
    multiple of 4 KiB made them collide and ran 3x slower)."""
    s = (n + 7) // 8
    if s % 2 == 0:
        s += 1
    return 8 * s


@njit(inline="always", **_JIT)
def range_sizes(rg):
    """Scratch row lengths: largest vertex, edge and face counts over the ranges of ``rg``, padded."""
    v_ptr = rg.v_ptr
    e_ptr = rg.e_ptr
    f_ptr = rg.f_ptr
    maxv = 1
    maxe = 1
    maxf = 1
    for r in range(f_ptr.shape[0] - 1):
        maxv = max(maxv, v_ptr[r + 1] - v_ptr[r])
        maxe = max(maxe, e_ptr[r + 1] - e_ptr[r])
        maxf = max(maxf, f_ptr[r + 1] - f_ptr[r])
    return _padded(maxv), _padded(maxe), _padded(maxf)


@njit(parallel=True, **_JIT)
def exact_kernel(points, rg, fv, eps_vertex, eps_snap, out):
    """f_hat at every point into ``out``, summing all ranges of ``rg`` (parallel over blocks of points).

    ``fv`` = ``f[rg.v_gid]``; ``eps_vertex``, ``eps_snap``: absolute snapping distances.
    """
    k = points.shape[0]
    R = rg.f_ptr.shape[0] - 1
    maxv, maxe, maxf = range_sizes(rg)
    B = POINT_BLOCK
    nblocks = (k + B - 1) // B
    for blk in prange(nblocks):
        wv = np.empty((_WV, maxv))
        we = np.empty((_WE, maxe))
        wf = np.empty((_WF, maxf))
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
                st, n_r, w_r, v_r = range_eval(
                    points[p, 0], points[p, 1], points[p, 2], r, rg, fv, wv, we, wf, eps_vertex, eps_snap,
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
