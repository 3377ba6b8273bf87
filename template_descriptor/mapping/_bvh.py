"""Far-field mean-value interpolation: a tree over the triangles with multipole moments.

Private module behind ``mean_value_interpolation(..., tolerance > 0)``.

The interpolant is a ratio of two surface integrals (numerator with density
ρ = f, denominator with ρ = 1) of the kernel

    K(x, p) = n_p · g(p - x),    g(y) = y / |y|⁴ = -½ ∇Φ(y),   Φ(y) = 1/|y|²,

so a cluster of triangles around a centre c seen from far away is a
"dipole layer" of the potential Φ, as the solid-angle kernel is for the
winding number (Barill, Dickson, Schmidt, Levin, Jacobson 2018).  With
z = c - x, δ = p - c and the Taylor coefficients T_β(z) of Φ(z + δ) = Σ_β T_β δ^β,

    ∫_node ρ K dA = -½ Σ_{1 <= |β| <= P} T_β(z) M_β,    M_β = ∫_node ρ n · ∇(δ^β) dA.

The coefficients follow from Φ(z + δ) |z + δ|² = 1 by the recurrence

    T_0 = 1/|z|²,   T_β = -(2 Σ_a z_a T_{β-e_a} + Σ_a T_{β-2e_a}) / |z|²,

(a few flops each).  Moments are integrated exactly per leaf (triangle
averages of monomials from complete homogeneous polynomials, :func:`leaf_moments`)
and carried up the tree exactly by the shift
``M_β(c') = Σ_{γ<=β} C(β, γ) (c - c')^{β-γ} M_γ(c)`` (three one-axis shifts).

Tree: the faces in Morton order split at the highest differing Morton bit
(octree cells), leaves of at most :data:`LEAF_FACES` faces, nodes in preorder
with ``skip`` pointers for a stackless traversal.  Node centre: the
area-weighted centroid; radius r: largest distance to a vertex of the node.
Leaves are expanded like any node when the criterion accepts them, and
evaluated exactly (the compiled face kernel) otherwise; accepted
nodes are expanded in batches of :data:`EXPANSION_BATCH`, so that the
recurrence for T_β runs across nodes in vector lanes.

Error model.  f_hat = f̄ + Σ w (f - f̄) / Σ w for any constant f̄, so with f̄
close to f_hat(x) only the expansion of the centred density ρ' = f - f̄ must
be accurate (plus, weakly, that of ρ = 1).  Each point is evaluated twice: a
coarse pass (order :data:`COARSE_ORDER`, nodes with r/d <= :data:`COARSE_T`)
gives W̃ ≈ Σ w and f̄ ≈ f_hat(x); the fine pass expands a node at order P when
t = r/d <= :data:`T_MAX` and

    E = c_{P+1} max(μ_P r, μ_{P-1} r²) / (d^{P+3} (1 - t))
      <= CALIBRATION · tol · s · |W̃| · (A_node / A)^BUDGET_EXPONENT,

with s = max(|f̄|, :data:`SCALE_FLOOR` · max|f|) and μ_k the Frobenius norm
of the node's order-k moment tensor of ρ' (plus COARSE_SLACK · s times that
of ρ = 1).  By Cauchy–Schwarz, |Σ_{|β|=k} T_β M_β| <= c_k μ_k / d^{k+2} with
c_k = |∇^k Φ|_F / k! at unit distance (:func:`_tensor_norms`); E
extrapolates this bound to the first omitted order with the ratio r per
order, and to the tail with 1/(1 - t).  The budgets are spread over the nodes
in quadrature (BUDGET_EXPONENT = 0.5: the nodes' errors are taken to have
independent signs) and :data:`CALIBRATION` takes back the bound's typical
slack.  Where the weights cancel (f_hat near 0 outside a non-convex model)
the coarse pass can overestimate s·|W̃|; the fine pass is then repeated (at
most twice, reusing its exact leaves) with the scale it found itself
whenever that is below half the one it used.  How the constants were
calibrated and the errors measured over benchmark models: ``docs/mapping.md``.
"""

from __future__ import annotations

import hashlib
import logging
import math
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cache
from typing import NamedTuple

import numba
import numpy as np
from numba import njit, prange

from . import _mvc_kernels as K
from ._prepared import EPS_SNAP, EPS_VERTEX, Prepared, Ranges, make_ranges

log = logging.getLogger(__name__)

__all__ = ["far_field", "order_for_tolerance", "LEAF_FACES"]

_JIT = dict(cache=True, error_model="numpy", fastmath={"contract"})

#: Faces per tree leaf (evaluated exactly when opened).  With leaves expanded
#: when far enough, 64 ran about 10 % faster cold than 32 on model 305 at 1e-6
#: (fewer nodes to build and carry moments for; ``docs/mapping.md``).
LEAF_FACES = 64
#: Expansion order and opening ratio of the coarse pass (which only needs f̄
#: and W̃ to a few per cent; the choice is measured in ``docs/mapping.md``).
#: COARSE_T <= T_MAX keeps the coarse pass's exact leaves a subset of the fine
#: pass's (they are reused).
COARSE_ORDER = 3
COARSE_T = 0.5
#: Largest r/d at which the fine pass expands a node.
T_MAX = 0.5
#: Relative floor of the error scale s (in units of max|f|).
SCALE_FLOOR = 1e-3
#: Allowance for the coarse pass's relative error of f̄.
COARSE_SLACK = 0.1
#: Node budgets scale with (A_node / A)^BUDGET_EXPONENT: 1 adds the nodes'
#: error estimates as if they had one sign, 0.5 in quadrature (independent signs).
BUDGET_EXPONENT = 0.5
#: The per-node estimate (Cauchy–Schwarz bound of the first omitted order,
#: extrapolated by r) is compared with CALIBRATION × its budget (calibrated as
#: described in ``docs/mapping.md``).
CALIBRATION = 10.0


def order_for_tolerance(tol: float) -> int:
    """Expansion order P used for a tolerance.

    A higher order expands nearer nodes (fewer exact leaves, faster
    evaluation) but costs more to set up (moments O(P³) per face, shifts
    O(P⁴) per node); the table minimizes the measured cold time (see
    ``docs/mapping.md``).
    """
    if tol >= 1e-3:
        return 4
    if tol >= 1e-4:
        return 5
    if tol >= 1e-5:
        return 6
    if tol >= 1e-7:
        return 7
    if tol >= 1e-9:
        return 8
    return 10


# ------------------------------------------------------------ multi-indices


def _tensor_norms(P: int) -> np.ndarray:
    """c_k = |∇^k Φ(z)|_F / k! at |z| = 1, k = 0..P (rotation invariant).

    By Cauchy–Schwarz, |Σ_{|β|=k} T_β(z) M_β| <= c_k μ_k / |z|^(k+2) with
    μ_k² = Σ_{|β|=k} (k!/β!) M_β² (the Frobenius norm of the moment tensor).
    """
    exps = [(i, j, n - i - j) for n in range(P + 1) for i in range(n, -1, -1) for j in range(n - i, -1, -1)]
    index = {e: k for k, e in enumerate(exps)}
    T = np.zeros(len(exps))
    ck = np.zeros(P + 1)
    for k, e in enumerate(exps):  # recurrence at z = (1, 0, 0)
        if k == 0:
            T[0] = 1.0
        else:
            acc = 0.0
            if e[0] >= 1:
                acc += 2.0 * T[index[(e[0] - 1, e[1], e[2])]]
            for a in range(3):
                if e[a] >= 2:
                    g = list(e)
                    g[a] -= 2
                    acc += T[index[tuple(g)]]
            T[k] = -acc
        n = sum(e)
        ck[n] += T[k] ** 2 * math.factorial(e[0]) * math.factorial(e[1]) * math.factorial(e[2]) / math.factorial(n)
    return np.sqrt(ck)


class Tables(NamedTuple):
    """Index tables of the multi-indices β (|β| <= P, graded order) for order P (see :func:`tables`)."""

    P: int  # expansion order
    nb: int  # number of β with |β| <= P
    ng: int  # number of γ with |γ| <= P - 1 (the monomials δ^γ inside M_β)
    mult: np.ndarray  # (nb,) multinomials |β|! / β!
    ck: np.ndarray  # (P + 2,) c_k = |∇^k Φ|_F / k! at unit distance, k = 0..P+1
    p1: np.ndarray  # (nb, 3) index of β - e_a (nb where β_a = 0: a slot holding 0)
    p2: np.ndarray  # (nb, 3) index of β - 2 e_a (nb where β_a < 2)
    cidx: np.ndarray  # (nb, 3) index of β - e_a (0 where β_a = 0)
    ccoef: np.ndarray  # (nb, 3) β_a
    up: np.ndarray  # (ng, 3) index of γ + e_a (|γ| <= P - 1)
    avg: np.ndarray  # (nb,) γ! / |γ|! · 2 / ((|γ| + 1)(|γ| + 2)): avg δ^γ from h_|γ| (see leaf_moments)
    ln_ptr: np.ndarray  # (3, n_lines + 1) lines along axis a: ln_idx[a, ln_ptr[a, l]:ln_ptr[a, l+1]]
    ln_idx: np.ndarray  # (3, ·) indices of β on each line, by increasing β_a (the other two fixed)


@cache
def tables(P: int) -> Tables:
    """Index tables of the multi-indices β (|β| <= P, graded order) for order P."""
    exps = []
    for n in range(P + 1):
        for i in range(n, -1, -1):
            for j in range(n - i, -1, -1):
                exps.append((i, j, n - i - j))
    index = {e: k for k, e in enumerate(exps)}
    nb = len(exps)
    unit = ((1, 0, 0), (0, 1, 0), (0, 0, 1))
    p1 = np.full((nb, 3), nb, np.int64)  # nb: a slot that holds 0
    p2 = np.full((nb, 3), nb, np.int64)
    cidx = np.zeros((nb, 3), np.int64)
    ccoef = np.zeros((nb, 3), np.float64)
    for k, e in enumerate(exps):
        for a in range(3):
            if e[a] >= 1:
                g = tuple(e[b] - unit[a][b] for b in range(3))
                p1[k, a] = index[g]
                cidx[k, a] = index[g]
                ccoef[k, a] = e[a]
            if e[a] >= 2:
                p2[k, a] = index[tuple(e[b] - 2 * unit[a][b] for b in range(3))]
    ng = math.comb(P + 2, 3)  # |γ| <= P - 1
    up = np.zeros((ng, 3), np.int64)
    for k in range(ng):
        for a in range(3):
            up[k, a] = index[tuple(exps[k][b] + unit[a][b] for b in range(3))]
    avg = np.array([math.factorial(e[0]) * math.factorial(e[1]) * math.factorial(e[2]) / math.factorial(sum(e))
                    * 2.0 / ((sum(e) + 1) * (sum(e) + 2)) for e in exps])
    mult = np.array(
        [math.factorial(sum(e)) / (math.factorial(e[0]) * math.factorial(e[1]) * math.factorial(e[2])) for e in exps]
    )
    ck = _tensor_norms(P + 1)
    # the shift M(c') = exp((c - c')·∇) M(c) factorizes into three one-axis shifts; along axis a
    # it acts on each line of β (the other two exponents fixed) as a one-variable Taylor shift
    ptrs, idxs = [], []
    for a in range(3):
        b, c = [q for q in range(3) if q != a]
        ptr, idx = [0], []
        for s_ in range(P):  # lines of length P - s_ + 1 >= 2
            for u in range(s_ + 1):
                for k in range(P - s_ + 1):
                    e = [0, 0, 0]
                    e[a], e[b], e[c] = k, u, s_ - u
                    idx.append(index[tuple(e)])
                ptr.append(len(idx))
        ptrs.append(ptr)
        idxs.append(idx)
    ln_ptr = np.array(ptrs, np.int64)
    ln_idx = np.array(idxs, np.int64)
    return Tables(
        P=P, nb=nb, ng=ng, mult=mult, ck=ck, p1=p1, p2=p2, cidx=cidx, ccoef=ccoef,
        up=up, avg=avg, ln_ptr=ln_ptr, ln_idx=ln_idx,
    )


# ----------------------------------------------------------------- the tree


@njit(cache=True)
def build_tree(codes: np.ndarray, leaf_size: int):
    """Radix tree over sorted Morton codes; nodes in preorder.

    Returns ``(lo, hi, skip)``: node i covers sorted faces lo[i]:hi[i];
    its subtree ends before skip[i]; a node with hi - lo <= leaf_size is a leaf;
    the children of an inner node i are i + 1 and skip[i + 1].
    """
    m = codes.shape[0]
    cap = 2 * m + 1
    lo = np.empty(cap, np.int64)
    hi = np.empty(cap, np.int64)
    parent = np.empty(cap, np.int64)
    st_lo = np.empty(cap, np.int64)
    st_hi = np.empty(cap, np.int64)
    st_par = np.empty(cap, np.int64)
    top = 0
    st_lo[0] = 0
    st_hi[0] = m
    st_par[0] = -1
    top = 1
    n = 0
    while top > 0:
        top -= 1
        a = st_lo[top]
        b = st_hi[top]
        par = st_par[top]
        lo[n] = a
        hi[n] = b
        parent[n] = par
        if b - a > leaf_size:
            x = codes[a] ^ codes[b - 1]
            if x == 0:
                mid = (a + b) // 2
            else:
                bit = 0
                while (x >> np.uint64(bit + 1)) != 0:
                    bit += 1
                mask = np.uint64(1) << np.uint64(bit)
                l = a
                h = b - 1  # codes[l] has the bit clear, codes[h] set
                while h - l > 1:
                    c = (l + h) // 2
                    if codes[c] & mask:
                        h = c
                    else:
                        l = c
                mid = h
            st_lo[top] = mid
            st_hi[top] = b
            st_par[top] = n
            top += 1
            st_lo[top] = a
            st_hi[top] = mid
            st_par[top] = n
            top += 1
        n += 1
    size = np.ones(n, np.int64)
    for i in range(n - 1, 0, -1):
        size[parent[i]] += size[i]
    skip = np.arange(n) + size
    return lo[:n].copy(), hi[:n].copy(), skip


@njit(parallel=True, cache=True, error_model="numpy")
def node_geometry(lo, hi, skip, leaf_of, fN, cen, v_ptr, X):
    """Area-weighted centroid c, radius r (max |v - c| over the node's vertices) and area of each node.

    ``fN`` (3, m) and ``cen`` (m, 3) are per face in Morton order.  Sums come
    from prefix sums (O(1) per node).  The radius scans the vertex blocks of
    the node's leaves (the ranges of the leaves: ``v_ptr``, coordinates ``X``
    (3, ·)); the leaves of a subtree are consecutive in preorder, so node i's
    block is ``v_ptr[leaf_of[first leaf]]:v_ptr[leaf_of[skip[i] - 1] + 1]``.
    """
    m = fN.shape[1]
    nn = lo.shape[0]
    pa = np.zeros(m + 1)
    px = np.zeros(m + 1)
    py = np.zeros(m + 1)
    pz = np.zeros(m + 1)
    for j in range(m):
        a = 0.5 * math.sqrt(fN[0, j] ** 2 + fN[1, j] ** 2 + fN[2, j] ** 2)
        pa[j + 1] = pa[j] + a
        px[j + 1] = px[j] + a * cen[j, 0]
        py[j + 1] = py[j] + a * cen[j, 1]
        pz[j + 1] = pz[j] + a * cen[j, 2]
    C = np.empty((nn, 3))
    R = np.empty(nn)
    A = np.empty(nn)
    first = np.empty(nn, np.int64)  # first leaf (in leaf numbering) of each subtree
    for i in range(nn - 1, -1, -1):
        first[i] = leaf_of[i] if leaf_of[i] >= 0 else first[i + 1]
    for i in prange(nn):
        a0 = lo[i]
        a1 = hi[i]
        sa = pa[a1] - pa[a0]
        if sa > 0.0:
            cx = (px[a1] - px[a0]) / sa
            cy = (py[a1] - py[a0]) / sa
            cz = (pz[a1] - pz[a0]) / sa
        else:
            cx = 0.0
            cy = 0.0
            cz = 0.0
            for j in range(a0, a1):
                cx += cen[j, 0]
                cy += cen[j, 1]
                cz += cen[j, 2]
            cx /= a1 - a0
            cy /= a1 - a0
            cz /= a1 - a0
        r2 = 0.0
        for q in range(v_ptr[first[i]], v_ptr[leaf_of[skip[i] - 1] + 1]):
            d = (X[0, q] - cx) ** 2 + (X[1, q] - cy) ** 2 + (X[2, q] - cz) ** 2
            r2 = d if d > r2 else r2
        C[i, 0] = cx
        C[i, 1] = cy
        C[i, 2] = cz
        R[i] = math.sqrt(r2)
        A[i] = sa
    return C, R, A


#: Leaves per parallel task of :func:`leaf_moments` (each task allocates its scratch once; fewer
#: when there are under 16 × as many leaves).
LEAF_CHUNK = 16


@njit(parallel=True, cache=True, error_model="numpy", fastmath={"contract", "reassoc"})
def leaf_moments(V, F, f, order, fN, nodes, tb, M1, Mf):
    """Moments M_β (ρ = 1 into M1, ρ = f into Mf) of every leaf of ``nodes``, integrated exactly.

    ``fN`` (3, m): Ñ per face in Morton order ``order``; ``nodes``: the
    :class:`Nodes`; ``tb``: the :class:`Tables` of the order.  With δ = p - c
    (c: the leaf's centre), M_β = Σ_a β_a U^a_{β - e_a}, U^a_γ = Σ_faces (Ñ_a/2)
    avg_face(ρ δ^γ) (|γ| <= P - 1).

    Triangle averages of monomials: with a, b, c the corners' δ, avg (s·δ)^n =
    2 h_n(s·a, s·b, s·c) / ((n + 1)(n + 2)) (h_n: the complete homogeneous
    symmetric polynomial), so avg δ^γ = ``tb.avg[γ]`` × [s^γ] h_|γ|, with
    h_n(A, B, C) built degree by degree as polynomials in s: A^n = A · A^(n-1),
    h_n(A, B) = A^n + B h_(n-1)(A, B), h_n(A, B, C) = h_n(A, B) + C h_(n-1)(A, B, C).
    On the face ρ = α + g·δ (g: the in-plane gradient of the linear
    interpolant), so avg(ρ δ^γ) = α avg δ^γ + Σ_a g_a avg δ^(γ + e_a).  Loops
    run over the leaf's faces (vector lanes).
    """
    lo = nodes.lo
    hi = nodes.hi
    leaves = nodes.leaves
    C = nodes.C
    nb = tb.nb
    ng = tb.ng
    P = tb.P
    cidx = tb.cidx
    p1 = tb.p1
    up = tb.up
    cH = tb.avg
    ccoef = tb.ccoef
    nl = leaves.shape[0]
    mf = 1  # scratch allocated once per chunk of leaves, not per leaf (allocations stall the threads)
    for li in range(nl):
        mf = max(mf, hi[leaves[li]] - lo[leaves[li]])
    CH = max(1, min(LEAF_CHUNK, nl // 16))
    for ch in prange((nl + CH - 1) // CH):
        LA = np.empty((3, mf))
        LB = np.empty((3, mf))
        LC = np.empty((3, mf))
        hn = np.empty((3, mf))
        gr = np.empty((4, mf))
        P1 = np.zeros((nb + 1, mf))
        P2 = np.zeros((nb + 1, mf))
        H = np.zeros((nb + 1, mf))
        s1 = np.empty(mf)
        sf = np.empty(mf)
        U1 = np.empty((3, ng))
        Uf = np.empty((3, ng))
        for li in range(ch * CH, min(nl, ch * CH + CH)):
            i = leaves[li]
            nf = hi[i] - lo[i]
            for jj in range(nf):
                j = lo[i] + jj
                g = order[j]
                a0 = F[g, 0]
                a1 = F[g, 1]
                a2 = F[g, 2]
                for ax in range(3):
                    LA[ax, jj] = V[a0, ax] - C[i, ax]
                    LB[ax, jj] = V[a1, ax] - C[i, ax]
                    LC[ax, jj] = V[a2, ax] - C[i, ax]
                    hn[ax, jj] = 0.5 * fN[ax, j]
                # ρ = α + g·δ on the face (g: the in-plane gradient, Σ_i f_i (Ñ × e_i) / |Ñ|², e_i opposite corner i)
                nx = fN[0, j]
                ny = fN[1, j]
                nz = fN[2, j]
                n2 = nx * nx + ny * ny + nz * nz
                gx = 0.0
                gy = 0.0
                gz = 0.0
                if n2 > 0.0:
                    for c in range(3):
                        pa = F[g, (c + 1) % 3]
                        pb = F[g, (c + 2) % 3]
                        ex = V[pb, 0] - V[pa, 0]
                        ey = V[pb, 1] - V[pa, 1]
                        ez = V[pb, 2] - V[pa, 2]
                        fc = f[F[g, c]] / n2
                        gx += fc * (ny * ez - nz * ey)
                        gy += fc * (nz * ex - nx * ez)
                        gz += fc * (nx * ey - ny * ex)
                gr[1, jj] = gx
                gr[2, jj] = gy
                gr[3, jj] = gz
                gr[0, jj] = f[a0] - (gx * LA[0, jj] + gy * LA[1, jj] + gz * LA[2, jj])
            for jj in range(nf):
                P1[0, jj] = 1.0
                P2[0, jj] = 1.0
                H[0, jj] = 1.0
            for n in range(1, P + 1):  # degree n: rows u0:u1
                u0 = n * (n + 1) * (n + 2) // 6
                u1 = (n + 1) * (n + 2) * (n + 3) // 6
                for u in range(u0, u1):
                    r0 = p1[u, 0]
                    r1 = p1[u, 1]
                    r2 = p1[u, 2]
                    for l in range(nf):
                        P1[u, l] = LA[0, l] * P1[r0, l] + LA[1, l] * P1[r1, l] + LA[2, l] * P1[r2, l]
                    for l in range(nf):
                        P2[u, l] = P1[u, l] + LB[0, l] * P2[r0, l] + LB[1, l] * P2[r1, l] + LB[2, l] * P2[r2, l]
                    for l in range(nf):
                        H[u, l] = P2[u, l] + LC[0, l] * H[r0, l] + LC[1, l] * H[r1, l] + LC[2, l] * H[r2, l]
            for u in range(nb):  # H -> averages of the monomials
                c_ = cH[u]
                for l in range(nf):
                    H[u, l] *= c_
            for gi in range(ng):
                q0 = up[gi, 0]
                q1 = up[gi, 1]
                q2 = up[gi, 2]
                for l in range(nf):
                    s1[l] = H[gi, l]
                    sf[l] = gr[0, l] * H[gi, l] + gr[1, l] * H[q0, l] + gr[2, l] * H[q1, l] + gr[3, l] * H[q2, l]
                for a in range(3):
                    u1_ = 0.0
                    uf = 0.0
                    for l in range(nf):
                        u1_ += hn[a, l] * s1[l]
                        uf += hn[a, l] * sf[l]
                    U1[a, gi] = u1_
                    Uf[a, gi] = uf
            M1[i, 0] = 0.0
            Mf[i, 0] = 0.0
            for b in range(1, nb):
                s = 0.0
                t = 0.0
                for a in range(3):
                    s += ccoef[b, a] * U1[a, cidx[b, a]]
                    t += ccoef[b, a] * Uf[a, cidx[b, a]]
                M1[i, b] = s
                Mf[i, b] = t


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def _combine_children(i, skip, C, tb, M1, Mf, w, t4):
    """Moments of inner node i: its two children's moments shifted to its centre and added.

    The shift M(c') = exp((c - c')·∇) M(c) is three one-axis shifts; along axis a
    it acts on each line x_k = M_{β + k e_a} (k = 0..n, the other two exponents
    fixed) as the Taylor shift x'_k = Σ_m C(k, m) t^m x_{k-m}, which is
    n(n+1)/2 in-place steps x_k += t x_{k-1} (synthetic division).  The four
    columns of the scratch ``w`` (>= nb, 4) carry (M1, Mf) of both children, so
    every step is one 4-wide vector operation; ``t4`` (4,) is scratch.
    """
    nb = tb.nb
    ln_ptr = tb.ln_ptr
    ln_idx = tb.ln_idx
    ca = i + 1
    cb = skip[i + 1]
    for k in range(nb):
        w[k, 0] = M1[ca, k]
        w[k, 1] = Mf[ca, k]
        w[k, 2] = M1[cb, k]
        w[k, 3] = Mf[cb, k]
    for ax in range(3):
        t4[0] = C[ca, ax] - C[i, ax]
        t4[1] = t4[0]
        t4[2] = C[cb, ax] - C[i, ax]
        t4[3] = t4[2]
        for ln in range(ln_ptr.shape[1] - 1):
            s0 = ln_ptr[ax, ln]
            n = ln_ptr[ax, ln + 1] - s0 - 1
            for j in range(1, n + 1):
                for k in range(n, j - 1, -1):
                    hi_ = ln_idx[ax, s0 + k]
                    lo_ = ln_idx[ax, s0 + k - 1]
                    for q in range(4):
                        w[hi_, q] += t4[q] * w[lo_, q]
    for k in range(nb):
        M1[i, k] = w[k, 0] + w[k, 2]
        Mf[i, k] = w[k, 1] + w[k, 3]


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def _upward_range(i0, i1, nodes, leaf_size, tb, M1, Mf):
    """Moments of the inner nodes i1 - 1 .. i0 from their children (reverse preorder = children first)."""
    lo = nodes.lo
    hi = nodes.hi
    w = np.empty((tb.nb, 4))
    t4 = np.empty(4)
    for i in range(i1 - 1, i0 - 1, -1):
        if hi[i] - lo[i] <= leaf_size:
            continue
        _combine_children(i, nodes.skip, nodes.C, tb, M1, Mf, w, t4)


@njit(parallel=True, cache=True, error_model="numpy", fastmath={"contract"})
def upward_pass(nodes, leaf_size, tb, M1, Mf):
    """Moments of the inner nodes from their children (exact shifts), bottom-up.

    The tree is cut into the largest subtrees of at most ``nn / 64`` nodes
    (contiguous in preorder; at least 64 of them, more where the tree is
    unbalanced, so the threads stay busy), done in parallel in one parallel
    region; then the nodes above them (one fewer than the subtrees), serially.
    """
    lo = nodes.lo
    hi = nodes.hi
    skip = nodes.skip
    nn = lo.shape[0]
    cap = max(nn // 64, 1)
    roots = np.empty(nn, np.int64)
    top = np.empty(nn, np.int64)
    n_roots = 0
    n_top = 0
    i = 0
    while i < nn:
        if skip[i] - i <= cap:
            roots[n_roots] = i
            n_roots += 1
            i = skip[i]
        else:
            top[n_top] = i
            n_top += 1
            i += 1
    for q in prange(n_roots):
        r = roots[q]
        _upward_range(r, skip[r], nodes, leaf_size, tb, M1, Mf)
    w = np.empty((tb.nb, 4))
    t4 = np.empty(4)
    for q in range(n_top - 1, -1, -1):  # reverse preorder: children first
        i = top[q]
        if hi[i] - lo[i] > leaf_size:
            _combine_children(i, skip, nodes.C, tb, M1, Mf, w, t4)


# --------------------------------------------------------------- evaluation


@njit(inline="always", **_JIT)
def _expand(zx, zy, zz, nb, p1, p2, T, M1, Mf, i):
    """(-½ Σ T_β Mf_β, -½ Σ T_β M1_β) of node i, terms 1 <= index < nb."""
    inv = 1.0 / (zx * zx + zy * zy + zz * zz)
    T[0] = inv
    for b in range(1, nb):
        T[b] = -inv * (2.0 * (zx * T[p1[b, 0]] + zy * T[p1[b, 1]] + zz * T[p1[b, 2]])
                       + T[p2[b, 0]] + T[p2[b, 1]] + T[p2[b, 2]])
    sn = 0.0
    sd = 0.0
    for b in range(1, nb):
        sn += T[b] * Mf[i, b]
        sd += T[b] * M1[i, b]
    return -0.5 * sn, -0.5 * sd


#: Points per parallel task of :func:`far_kernel` (fewer when there are under 16 × as many points).
POINT_CHUNK = 8

#: Nodes whose expansions are evaluated together (the recurrence for T_β then
#: runs across nodes in vector lanes).
EXPANSION_BATCH = 16


@njit(**_JIT)
def _expand_batch(nbat, bz, bnode, nb, p1, p2, TB, M1, Mf):
    """Σ over the nbat buffered nodes of (-½ Σ T_β Mf_β, -½ Σ T_β M1_β), in buffer order.

    ``bz[:, l]`` is z = c - x of node ``bnode[l]``; ``TB`` (nb + 1, EXPANSION_BATCH)
    scratch whose row nb holds zeros.
    """
    inv = np.empty(EXPANSION_BATCH)
    for l in range(nbat):
        inv[l] = 1.0 / (bz[0, l] * bz[0, l] + bz[1, l] * bz[1, l] + bz[2, l] * bz[2, l])
        TB[0, l] = inv[l]
    for b in range(1, nb):
        q0 = p1[b, 0]
        q1 = p1[b, 1]
        q2 = p1[b, 2]
        r0 = p2[b, 0]
        r1 = p2[b, 1]
        r2 = p2[b, 2]
        for l in range(nbat):
            TB[b, l] = -inv[l] * (2.0 * (bz[0, l] * TB[q0, l] + bz[1, l] * TB[q1, l] + bz[2, l] * TB[q2, l])
                                  + TB[r0, l] + TB[r1, l] + TB[r2, l])
    sn_tot = 0.0
    sd_tot = 0.0
    for l in range(nbat):
        i = bnode[l]
        sn = 0.0
        sd = 0.0
        for b in range(1, nb):
            sn += TB[b, l] * Mf[i, b]
            sd += TB[b, l] * M1[i, b]
        sn_tot += -0.5 * sn
        sd_tot += -0.5 * sd
    return sn_tot, sd_tot


@njit(parallel=True, **_JIT)
def far_kernel(points, nodes, share, mom, tb, nb_coarse, rg, fvl, prm, out, stats):
    """Two-pass far-field evaluation (see the module notes) into ``out``; stats[p] = (expanded nodes, exact leaves).

    ``nodes``: the :class:`Nodes`; ``share[i]`` = (A_i / A)^BUDGET_EXPONENT /
    c_{P+1}; ``mom``: the :class:`Moments` of f at order ``tb.P`` (``tb``: its
    :class:`Tables`), the coarse pass using their first ``nb_coarse`` terms;
    ``rg``: the leaves as :class:`~template_descriptor.mapping._prepared.Ranges`,
    ``fvl`` = ``f[rg.v_gid]``; ``prm``: the :class:`FarParams`.
    """
    C = nodes.C
    R = nodes.R
    skip = nodes.skip
    leaf_of = nodes.leaf_of
    n_leaves = nodes.leaves.shape[0]
    Q = mom.Q
    M1 = mom.M1
    Mf = mom.Mf
    nb_fine = tb.nb
    P = tb.P
    p1 = tb.p1
    p2 = tb.p2
    eps_vertex = prm.eps_vertex
    eps_snap = prm.eps_snap
    tol = prm.tol
    floor = prm.floor
    t_coarse = prm.t_coarse
    t_max = prm.t_max
    slack = prm.slack
    k = points.shape[0]
    nn = skip.shape[0]
    maxv, maxe, maxf = K.range_sizes(rg)
    PB = max(1, min(POINT_CHUNK, k // 16))  # points per parallel task (each allocates its scratch once)
    for blk in prange((k + PB - 1) // PB):
        wv = np.empty((4, maxv))
        we = np.empty((9, maxe))
        wf = np.empty((21, maxf))
        T = np.zeros(max(nb_fine, nb_coarse) + 1)
        TB = np.zeros((nb_fine + 1, EXPANSION_BATCH))
        bz = np.empty((3, EXPANSION_BATCH))
        bnode = np.empty(EXPANSION_BATCH, np.int64)
        cache_id = np.empty(n_leaves, np.int64)
        cache_n = np.empty(n_leaves)
        cache_w = np.empty(n_leaves)
        new_id = np.empty(n_leaves, np.int64)
        new_n = np.empty(n_leaves)
        new_w = np.empty(n_leaves)
        for p in range(blk * PB, min(k, blk * PB + PB)):
            x0 = points[p, 0]
            x1 = points[p, 1]
            x2 = points[p, 2]
            # ---- coarse pass
            N = 0.0
            W = 0.0
            nc = 0
            snapped = False
            val = 0.0
            i = 0
            while i < nn:
                li = leaf_of[i]
                zx = C[i, 0] - x0
                zy = C[i, 1] - x1
                zz = C[i, 2] - x2
                if R[i] * R[i] <= t_coarse * t_coarse * (zx * zx + zy * zy + zz * zz):
                    a, b = _expand(zx, zy, zz, nb_coarse, p1, p2, T, M1, Mf, i)
                    N += a
                    W += b
                    i = skip[i]
                elif li < 0:
                    i += 1
                else:
                    st, a, b, v = K.range_eval(x0, x1, x2, li, rg, fvl, wv, we, wf, eps_vertex, eps_snap)
                    if st == K.SNAP:
                        snapped = True
                        val = v
                        break
                    cache_id[nc] = li
                    cache_n[nc] = a
                    cache_w[nc] = b
                    nc += 1
                    N += a
                    W += b
                    i = skip[i]
            if snapped:
                out[p] = val
                stats[p, 0] = 0
                stats[p, 1] = nc
                continue
            # ---- fine pass(es).  The error scale s·|W̃| comes from the coarse pass; where
            # the weights cancel (f_hat near 0 outside a non-convex model) that pass can
            # overestimate it, so the fine pass is repeated (at most twice) with the
            # scale it found itself when that is less than half the one it used.
            fbar = N / W
            s = max(abs(fbar), floor)
            Wt = abs(W)
            n_exp = 0
            n_leaf = 0
            for _rep in range(3):
                budget = tol * s * Wt
                N = 0.0
                W = 0.0
                ci = 0
                n2 = 0
                n_exp = 0
                n_leaf = 0
                nbat = 0
                i = 0
                while i < nn:
                    li = leaf_of[i]
                    cached = False
                    if li >= 0:
                        while ci < nc and cache_id[ci] < li:  # leaf ids increase in preorder
                            ci += 1
                        cached = ci < nc and cache_id[ci] == li
                    if cached:  # exact already
                        a = cache_n[ci]
                        b = cache_w[ci]
                        ci += 1
                        new_id[n2] = li
                        new_n[n2] = a
                        new_w[n2] = b
                        n2 += 1
                        n_leaf += 1
                        N += a
                        W += b
                        i = skip[i]
                        continue
                    zx = C[i, 0] - x0
                    zy = C[i, 1] - x1
                    zz = C[i, 2] - x2
                    d2 = zx * zx + zy * zy + zz * zz
                    r = R[i]
                    ok = False
                    if r * r <= t_max * t_max * d2:
                        d = math.sqrt(d2)
                        # |order-k terms| <= c_k mu_k / d^(k+2); next order extrapolated by r:
                        # E = max(mu_P r, mu_(P-1) r^2) + slack s max(|M1|_P r, |M1|_(P-1) r^2) <= B,
                        # tested as max(mu_P^2 r^2, mu_(P-1)^2 r^4) <= (B - slack s ...)^2 (no square roots)
                        mp2 = max(Q[i, 5] - 2.0 * fbar * Q[i, 4] + fbar * fbar * Q[i, 3], 0.0)
                        mq2 = max(Q[i, 2] - 2.0 * fbar * Q[i, 1] + fbar * fbar * Q[i, 0], 0.0)
                        dp = d2 * d  # d^(P+3) by squaring
                        base = d
                        e = P
                        while e > 0:
                            if e & 1:
                                dp *= base
                            base *= base
                            e >>= 1
                        rest = budget * share[i] * dp * (1.0 - r / d) - slack * s * max(Q[i, 7] * r, Q[i, 6] * r * r)
                        r2 = r * r
                        ok = rest >= 0.0 and max(mp2, mq2 * r2) * r2 <= rest * rest
                    if ok:
                        bz[0, nbat] = zx
                        bz[1, nbat] = zy
                        bz[2, nbat] = zz
                        bnode[nbat] = i
                        nbat += 1
                        if nbat == EXPANSION_BATCH:
                            a, b = _expand_batch(nbat, bz, bnode, nb_fine, p1, p2, TB, M1, Mf)
                            N += a
                            W += b
                            nbat = 0
                        n_exp += 1
                        i = skip[i]
                    elif li >= 0:
                        st, a, b, v = K.range_eval(x0, x1, x2, li, rg, fvl, wv, we, wf, eps_vertex, eps_snap)
                        if st == K.SNAP:
                            snapped = True
                            val = v
                            break
                        new_id[n2] = li
                        new_n[n2] = a
                        new_w[n2] = b
                        n2 += 1
                        n_leaf += 1
                        N += a
                        W += b
                        i = skip[i]
                    else:
                        i += 1
                if snapped:
                    break
                if nbat > 0:
                    a, b = _expand_batch(nbat, bz, bnode, nb_fine, p1, p2, TB, M1, Mf)
                    N += a
                    W += b
                s_new = max(abs(N / W), floor)
                if s_new * abs(W) >= 0.5 * s * Wt:
                    break
                # rescale, re-centre and reuse this pass's leaves
                fbar = N / W
                s = s_new
                Wt = abs(W)
                for q in range(n2):
                    cache_id[q] = new_id[q]
                    cache_n[q] = new_n[q]
                    cache_w[q] = new_w[q]
                nc = n2
            stats[p, 0] = n_exp
            stats[p, 1] = n_leaf
            out[p] = val if snapped else N / W


# ------------------------------------------------------------------- driver


@njit(cache=True, error_model="numpy")
def _norms(M1, Mf, mult, k0, k1, k2):
    """Per node: squared Frobenius norms (11, 1f, ff) of the moment blocks k0:k1 (order P - 1) and k1:k2
    (order P), then the norms of ρ = 1 at both orders (the columns of :class:`Moments` ``Q``)."""
    nn = M1.shape[0]
    Q = np.zeros((nn, 8))
    for i in range(nn):
        for slot in range(2):
            a = k0 if slot == 0 else k1
            b = k1 if slot == 0 else k2
            s11 = 0.0
            s1f = 0.0
            sff = 0.0
            for k in range(a, b):
                w = mult[k]
                s11 += M1[i, k] * M1[i, k] * w
                s1f += M1[i, k] * Mf[i, k] * w
                sff += Mf[i, k] * Mf[i, k] * w
            Q[i, 3 * slot] = s11
            Q[i, 3 * slot + 1] = s1f
            Q[i, 3 * slot + 2] = sff
        Q[i, 6] = math.sqrt(Q[i, 0])
        Q[i, 7] = math.sqrt(Q[i, 3])
    return Q


class Nodes(NamedTuple):
    """The tree's nodes in preorder (see :func:`build_tree`, :func:`node_geometry`); passed whole to the kernels."""

    lo: np.ndarray  # (nn,) node i covers the sorted faces lo[i]:hi[i]
    hi: np.ndarray
    skip: np.ndarray  # (nn,) end of node i's subtree
    leaf_of: np.ndarray  # (nn,) leaf number of node i, -1 for inner nodes
    leaves: np.ndarray  # (n_leaves,) node ids of the leaves
    C: np.ndarray  # (nn, 3) centres
    R: np.ndarray  # (nn,) radii
    A: np.ndarray  # (nn,) areas


class Moments(NamedTuple):
    """Moments of every node at one order P, for one f (see :func:`_moments`)."""

    M1: np.ndarray  # (nn, nb) ρ = 1
    Mf: np.ndarray  # (nn, nb) ρ = f
    Q: np.ndarray  # (nn, 8) squared norms (11, 1f, ff) of orders P - 1 and P, then |M1| at orders P - 1 and P


class FarParams(NamedTuple):
    """Scalar parameters of :func:`far_kernel`."""

    eps_vertex: float  # absolute snapping distance to a vertex
    eps_snap: float  # absolute snapping distance to a face
    tol: float  # tolerance × CALIBRATION
    floor: float  # SCALE_FLOOR × max|f|
    t_coarse: float  # COARSE_T
    t_max: float  # T_MAX
    slack: float  # COARSE_SLACK


@contextmanager
def _dynamic_schedule():
    """Parallel loops launched inside hand out their iterations one at a time (their costs differ).

    Set from Python around the kernel calls: numba's ``parallel_chunksize`` context inside a
    kernel would make it uncacheable.  The setting is per thread and restored on exit.
    """
    previous = numba.set_parallel_chunksize(1)
    try:
        yield
    finally:
        numba.set_parallel_chunksize(previous)


@dataclass
class _Tree:
    """Per-mesh far-field state: the nodes, the leaves as ranges, and cached moments."""

    nodes: Nodes
    ranges: Ranges
    moments: dict


def _tree(prep: Prepared) -> _Tree:
    """The tree over prep's faces (built once per mesh)."""
    if prep.tree is None:
        log.debug("far field: tree over %d faces", prep.F.shape[0])
        lo, hi, skip = build_tree(prep.codes, LEAF_FACES)
        is_leaf = (hi - lo) <= LEAF_FACES
        leaves = np.flatnonzero(is_leaf)
        leaf_of = np.full(lo.shape[0], -1, np.int64)
        leaf_of[leaves] = np.arange(leaves.size)
        # leaves in preorder are consecutive ranges of the Morton order
        rg = make_ranges(prep, np.r_[lo[leaves], prep.F.shape[0]].astype(np.int64))
        C, R, A = node_geometry(lo, hi, skip, leaf_of, prep.fN, prep.centroids, rg.v_ptr, rg.P)
        nodes = Nodes(lo=lo, hi=hi, skip=skip, leaf_of=leaf_of, leaves=leaves, C=C, R=R, A=A)
        prep.tree = _Tree(nodes=nodes, ranges=rg, moments={})
    return prep.tree


def _moments(prep: Prepared, tree: _Tree, f: np.ndarray, P: int) -> Moments:
    """Moments M1 (ρ = 1), Mf (ρ = f) of every node at order P and their norms Q (cached, 3 entries)."""
    key = (P, hashlib.sha256(np.ascontiguousarray(f)).digest())
    got = tree.moments.get(key)
    if got is not None:
        return got
    nodes = tree.nodes
    nn = nodes.lo.shape[0]
    log.debug("far field: moments of order %d for %d nodes", P, nn)
    tb = tables(P)
    M1 = np.zeros((nn, tb.nb))
    Mf = np.zeros((nn, tb.nb))
    with _dynamic_schedule():
        leaf_moments(prep.V, prep.F, f, prep.order, prep.fN, nodes, tb, M1, Mf)
        upward_pass(nodes, LEAF_FACES, tb, M1, Mf)
    # squared Frobenius norms of the order P-1 and P moment blocks: (11, 1f, ff) each,
    # then the norms (not squared) of ρ = 1 at orders P-1 and P
    Q = _norms(M1, Mf, tb.mult, math.comb(P + 1, 3), math.comb(P + 2, 3), math.comb(P + 3, 3))
    got = Moments(M1=M1, Mf=Mf, Q=Q)
    while len(tree.moments) >= 3:
        tree.moments.pop(next(iter(tree.moments)))
    tree.moments[key] = got
    return got


def far_field(
    prep: Prepared,
    f: np.ndarray,
    points: np.ndarray,
    tol: float,
    *,
    return_stats: bool = False,
    P: int | None = None,
    cal: float | None = None,
    alpha: float | None = None,
):
    """f_hat at points in far-field mode (``tol`` > 0); see the module notes.

    Parameters
    ----------
    prep : _prepared.Prepared
        The mesh structures (the tree and moments are cached on it).
    f : (n,) float64
        Vertex values.
    points : (k, 3) float64
        Query points x.
    tol : float
        Tolerance, relative to max(|f_hat(x)|, SCALE_FLOOR max|f|).
    return_stats : bool
        Also return (k, 2) counts of expanded nodes and exact leaves per point
        (of the last fine pass).
    P, cal, alpha : optional
        Override :func:`order_for_tolerance`, :data:`CALIBRATION` and
        :data:`BUDGET_EXPONENT` (for tuning and benchmarks).

    Returns
    -------
    (k,) float64, and the stats when asked.
    """
    tree = _tree(prep)
    P = order_for_tolerance(tol) if P is None else P
    mom = _moments(prep, tree, f, P)
    tb = tables(P)
    nb_coarse = math.comb(min(COARSE_ORDER, P) + 3, 3)
    rg = tree.ranges
    out = np.empty(points.shape[0])
    stats = np.zeros((points.shape[0], 2), np.int64)
    floor = SCALE_FLOOR * float(np.abs(f).max()) if f.size else 0.0
    floor = max(floor, np.finfo(float).tiny)
    alpha = BUDGET_EXPONENT if alpha is None else alpha
    A = tree.nodes.A
    share = (np.maximum(A, 0.0) / A[0]) ** alpha / float(tb.ck[P + 1])
    prm = FarParams(
        eps_vertex=EPS_VERTEX * prep.L, eps_snap=EPS_SNAP * prep.L, tol=tol * (CALIBRATION if cal is None else cal),
        floor=floor, t_coarse=COARSE_T, t_max=T_MAX, slack=COARSE_SLACK,
    )
    # points in Morton order: consecutive points then open nearly the same nodes, whose moments stay in cache
    perm = K.radix_argsort(K.morton_codes(points))[0]
    with _dynamic_schedule():
        far_kernel(np.ascontiguousarray(points[perm]), tree.nodes, share, mom, tb, nb_coarse, rg, f[rg.v_gid], prm,
                   out, stats)
    out[perm] = out.copy()
    stats[perm] = stats.copy()
    if return_stats:
        return out, stats
    return out
