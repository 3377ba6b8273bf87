"""The far-field set-up, piece by piece: face sort, ranges, node geometry, exact moment shifts, mesh cache.

Each compiled step is checked against a plain NumPy construction of the same object.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from template_descriptor.mapping import _bvh, _prepared
from template_descriptor.mapping import _mvc_kernels as K
from template_descriptor.template import Template


@pytest.fixture(scope="module")
def mesh():
    """The sphere template, lifted to a bumpy star-shaped surface (not symmetric, so the tree is not either)."""
    T = Template.load("sphere")
    V = np.array(T.vertices, dtype=np.float64)
    V *= (1.0 + 0.3 * np.sin(3 * V[:, [0]]) * np.cos(2 * V[:, [1]]))
    return np.ascontiguousarray(V), np.ascontiguousarray(T.faces, dtype=np.int64)


@pytest.fixture
def prep(mesh):
    _prepared._cache.clear()
    return _prepared.prepare(*mesh)


def test_radix_argsort_is_a_stable_argsort():
    rng = np.random.default_rng(1)
    for codes in (
        rng.integers(0, 2**63, 5000, dtype=np.uint64),
        rng.integers(0, 40, 5000).astype(np.uint64),  # many ties: stability matters
        np.array([2**64 - 1, 0, 2**63, 1, 0, 2**64 - 1], dtype=np.uint64),
        np.zeros(7, np.uint64),  # every digit constant: every pass skipped
        np.zeros(0, np.uint64),
    ):
        order, sorted_codes = K.radix_argsort(codes)
        np.testing.assert_array_equal(order, np.argsort(codes, kind="stable"))
        np.testing.assert_array_equal(sorted_codes, codes[order])


def test_faces_are_in_stable_morton_order(mesh, prep):
    V, F = mesh
    codes, N, ok, cen = K.face_data(V, F, _prepared.EPS_DEGENERATE)
    order = np.argsort(codes, kind="stable")
    np.testing.assert_array_equal(prep.order, order)
    np.testing.assert_array_equal(prep.codes, codes[order])
    np.testing.assert_array_equal(prep.fN, N[order].T)
    np.testing.assert_array_equal(prep.centroids, cen[order])


def _ranges_reference(F, order, ptr):
    """The ranges built with Python sets and dicts: vertices and undirected edges in order of first appearance."""
    v_gid, e_a, e_b, v_ptr, e_ptr = [], [], [], [0], [0]
    fl_v = np.empty((len(order), 3), np.int64)
    fl_e = np.empty((len(order), 3), np.int64)
    for r in range(len(ptr) - 1):
        vloc, eloc = {}, {}
        for j in range(ptr[r], ptr[r + 1]):
            face = F[order[j]]
            for i, v in enumerate(face):
                if v not in vloc:
                    vloc[v] = len(vloc)
                    v_gid.append(v)
                fl_v[j, i] = vloc[v]
            for i in range(3):
                a, b = sorted((face[(i + 1) % 3], face[(i + 2) % 3]))
                if (a, b) not in eloc:
                    eloc[(a, b)] = len(eloc)
                    e_a.append(vloc[a])
                    e_b.append(vloc[b])
                fl_e[j, i] = eloc[(a, b)]
        v_ptr.append(len(v_gid))
        e_ptr.append(len(e_a))
    return v_ptr, v_gid, e_ptr, e_a, e_b, fl_v, fl_e


@pytest.mark.parametrize("size", [1, 7, 64, 384])
def test_ranges_match_a_dictionary_construction(mesh, prep, size):
    V, F = mesh
    m = F.shape[0]
    # a duplicate face and a face with a repeated vertex exercise the deduplication
    F2 = np.vstack([F, F[:1], [[F[5, 0], F[5, 0], F[5, 1]]]])
    order = np.r_[prep.order, m, m + 1]
    ptr = np.unique(np.r_[np.arange(0, m + 2, size), m + 2]).astype(np.int64)
    got = K.build_ranges(F2, order, ptr, V.shape[0])
    want = _ranges_reference(F2, order, ptr)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(np.asarray(g, np.int64), np.asarray(w, np.int64))


def test_node_centres_radii_and_areas(mesh, prep):
    V, F = mesh
    tree = _bvh._tree(prep)
    nodes = tree.nodes
    area = 0.5 * np.linalg.norm(prep.fN, axis=0)
    for i in range(nodes.lo.shape[0]):
        faces = prep.order[nodes.lo[i]:nodes.hi[i]]
        a = area[nodes.lo[i]:nodes.hi[i]]
        c = (a[:, None] * prep.centroids[nodes.lo[i]:nodes.hi[i]]).sum(axis=0) / a.sum()
        np.testing.assert_allclose(nodes.C[i], c, rtol=0, atol=1e-12)
        np.testing.assert_allclose(nodes.A[i], a.sum(), rtol=1e-13)
        corners = V[np.unique(F[faces])]
        assert nodes.R[i] == pytest.approx(np.linalg.norm(corners - nodes.C[i], axis=1).max(), rel=1e-14)


def _radon7():
    """Radon's 7-point rule on a triangle (exact to degree 5): barycentrics (7, 3), weights (7,)."""
    s = math.sqrt(15.0)
    a1, b1, w1 = (6 - s) / 21, (9 + 2 * s) / 21, (155 - s) / 1200
    a2, b2, w2 = (6 + s) / 21, (9 - 2 * s) / 21, (155 + s) / 1200
    lam = np.array([[1 / 3, 1 / 3, 1 / 3], [a1, a1, b1], [a1, b1, a1], [b1, a1, a1],
                    [a2, a2, b2], [a2, b2, a2], [b2, a2, a2]])
    return lam, np.array([9 / 40, w1, w1, w1, w2, w2, w2])


def _subdivide(tri, val, levels):
    """Each triangle (corners ``tri`` (m, 3, 3), corner values ``val`` (m, 3)) cut into 4**levels."""
    for _ in range(levels):
        mids = [(0, 1), (1, 2), (2, 0)]
        mt = np.stack([(tri[:, a] + tri[:, b]) / 2 for a, b in mids], axis=1)
        mv = np.stack([(val[:, a] + val[:, b]) / 2 for a, b in mids], axis=1)
        T = [(tri[:, 0], mt[:, 0], mt[:, 2]), (mt[:, 0], tri[:, 1], mt[:, 1]),
             (mt[:, 2], mt[:, 1], tri[:, 2]), (mt[:, 0], mt[:, 1], mt[:, 2])]
        Vv = [(val[:, 0], mv[:, 0], mv[:, 2]), (mv[:, 0], val[:, 1], mv[:, 1]),
              (mv[:, 2], mv[:, 1], val[:, 2]), (mv[:, 0], mv[:, 1], mv[:, 2])]
        tri = np.concatenate([np.stack(t, axis=1) for t in T])
        val = np.concatenate([np.stack(v, axis=1) for v in Vv])
    return tri, val


def _direct_moments(V, F, f, faces, c, P, levels):
    """M_β = ∫ ρ n · ∇(δ^β) dA about c (δ = p - c), by the 7-point rule on the faces cut 4**levels times."""
    lam, w = _radon7()
    tri, val = _subdivide(V[F[faces]], f[F[faces]], levels)  # (m, 3 corners, 3), (m, 3)
    nrm = 0.5 * np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # (m, 3): area × normal
    pts = np.einsum("qk,mkx->mqx", lam, tri) - c  # δ at the rule's points
    rho = np.einsum("qk,mk->mq", lam, val)
    exps = [(i, j, n - i - j) for n in range(P + 1) for i in range(n, -1, -1) for j in range(n - i, -1, -1)]
    M1 = np.zeros(len(exps))
    Mf = np.zeros(len(exps))
    for k, e in enumerate(exps):
        for a in range(3):
            if e[a] == 0:
                continue
            g = list(e)
            g[a] -= 1
            mono = np.prod(pts ** np.array(g), axis=2)  # (m, q)
            M1[k] += e[a] * np.einsum("q,mq,m->", w, mono, nrm[:, a])
            Mf[k] += e[a] * np.einsum("q,mq,mq,m->", w, mono, rho, nrm[:, a])
    return M1, Mf


def _blocks(P):
    """Slices of the order-k terms (graded order), k = 1..P."""
    return [slice(math.comb(k + 2, 3), math.comb(k + 3, 3)) for k in range(1, P + 1)]


def _check_moments(V, F, f, prep, nodes_to_check, P, levels, rtol):
    tree = _bvh._tree(prep)
    mom = _bvh._moments(prep, tree, f, P)
    nodes = tree.nodes
    for i in nodes_to_check:
        faces = prep.order[nodes.lo[i]:nodes.hi[i]]
        M1, Mf = _direct_moments(V, F, f, faces, nodes.C[i], P, levels)
        for k, b in enumerate(_blocks(P), start=1):
            # each order against its own size: |M_β| <= k A r^(k-1) max|ρ| (high orders are small, and
            # order 1 of ρ = 1 cancels to ~0 over a closed part)
            bound = k * nodes.A[i] * nodes.R[i] ** (k - 1)
            np.testing.assert_allclose(mom.M1[i, b], M1[b], rtol=0, atol=rtol * bound)
            np.testing.assert_allclose(mom.Mf[i, b], Mf[b], rtol=0, atol=rtol * bound * np.abs(f).max())
    return mom, nodes


@pytest.mark.parametrize(("P", "levels"), [(3, 0), (5, 0), (7, 2)])
def test_moments_are_exact_integrals_shifted_exactly(mesh, prep, P, levels):
    """Leaf moments are the exact integrals, and inner nodes' moments (shifted up from their children) equal the
    direct sum over their faces, order by order.  Reference: the 7-point rule, exact for P <= 5 (integrands of
    degree <= 5), on faces cut into 16 for P = 7 (its error then below 1e-10 of each order's moments)."""
    V, F = mesh
    f = np.linalg.norm(V, axis=1) + V[:, 0]
    nodes = _bvh._tree(prep).nodes
    inner = np.flatnonzero(nodes.leaf_of < 0)
    assert inner.size > 3
    check = list(itertools.chain(inner[:3], inner[-3:], np.flatnonzero(nodes.leaf_of >= 0)[:2]))
    mom, nodes = _check_moments(V, F, f, prep, check, P, levels, 1e-9 if levels else 1e-11)
    # the norms the opening test uses: squared (11, 1f, ff) norms of the orders P - 1 and P, then |M1| of both
    tb = _bvh.tables(P)
    i = inner[0]
    for slot, b in enumerate(_blocks(P)[-2:]):
        w = tb.mult[b]
        m1, mf = mom.M1[i, b], mom.Mf[i, b]
        np.testing.assert_allclose(mom.Q[i, 3 * slot:3 * slot + 3],
                                   [np.sum(w * m1 * m1), np.sum(w * m1 * mf), np.sum(w * mf * mf)], rtol=1e-12)
        assert mom.Q[i, 6 + slot] == pytest.approx(math.sqrt(np.sum(w * m1 * m1)), rel=1e-12)


def test_upward_pass_over_a_large_tree():
    """A tree of some 800 nodes, so the upward pass runs over many parallel subtrees and combines the nodes above
    them: the root's and some deeper nodes' moments still equal the direct integrals."""
    T = Template.load("sphere")
    V, F = np.array(T.vertices, dtype=np.float64), np.array(T.faces, dtype=np.int64)
    for _ in range(2):  # 16 x the faces: split every edge at its midpoint, projected back onto the sphere
        e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(e, axis=0, return_inverse=True)
        mid = V[uniq].mean(axis=1)
        V = np.vstack([V, mid / np.linalg.norm(mid, axis=1, keepdims=True)])
        m = F.shape[0]
        a, b, c = (V.shape[0] - len(uniq) + inv.reshape(3, m)).astype(np.int64)
        F = np.vstack([np.c_[F[:, 0], a, c], np.c_[a, F[:, 1], b], np.c_[c, b, F[:, 2]], np.c_[a, b, c]])
    V = np.ascontiguousarray(V * (1.0 + 0.3 * np.sin(3 * V[:, [0]]) * np.cos(2 * V[:, [1]])))
    f = np.linalg.norm(V, axis=1) + V[:, 0]
    _prepared._cache.clear()
    prep = _prepared.prepare(V, F)
    nodes = _bvh._tree(prep).nodes
    nn = nodes.lo.shape[0]
    assert nn > 500 and nodes.skip[0] > max(nn // 64, 1)  # the root sits above the parallel subtrees
    deep = np.flatnonzero((nodes.leaf_of < 0) & (nodes.hi - nodes.lo < 300))[::37][:3]
    _check_moments(V, F, f, prep, [0, 1, *deep], 5, 0, 1e-11)


def test_mesh_cache_confirms_a_hit_by_comparing_the_arrays():
    """The cache key hashes a sample of the rows; a mesh that differs elsewhere gets its own structures."""
    rng = np.random.default_rng(3)
    V = rng.normal(size=(3000, 3))  # > 1024 rows: the key samples every 2nd vertex and every 5th face
    F = np.array([rng.choice(3000, 3, replace=False) for _ in range(6000)], dtype=np.int64)
    _prepared._cache.clear()
    p1 = _prepared.prepare(V.copy(), F.copy())
    assert _prepared.prepare(V.copy(), F.copy()) is p1  # same content in other arrays: a hit
    V2 = V.copy()
    V2[1, 0] += 1e-9  # an unsampled row: same sampled key, different mesh
    p2 = _prepared.prepare(V2, F.copy())
    assert p2 is not p1 and p2.V[1, 0] == V2[1, 0]
    F2 = F.copy()
    F2[[1, 3]] = F2[[3, 1]]  # unsampled face rows
    p3 = _prepared.prepare(V.copy(), F2)
    assert p3 is not p1 and np.array_equal(p3.F, F2)
    # all three stay cached side by side: alternating between them rebuilds nothing
    for _ in range(2):
        assert _prepared.prepare(V.copy(), F.copy()) is p1
        assert _prepared.prepare(V2.copy(), F.copy()) is p2
        assert _prepared.prepare(V.copy(), F2.copy()) is p3
