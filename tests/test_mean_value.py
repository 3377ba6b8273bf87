"""Mean-value interpolation (template_descriptor.mapping.mean_value): exact, reference and far-field.

Accuracy of the plain NumPy reference itself (Ju et al.'s arcsin/sin chain in
float64, edge-on triangles re-evaluated in np.longdouble), measured here
against the whole computation in np.longdouble: about 1e-12 relative at points
farther than 1e-6 L from the surface (asserted <= 1e-10,
``test_reference_accuracy``); nearer, it snaps points within about 1e-6 of a
triangle's size to the triangle (Ju's test π - h < ε), so there it is good to
about 1e-6 relative (asserted in ``test_points_near_the_surface``).  The
compiled kernel keeps about 1e-9 down to 1e-9 L from the surface.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from template_descriptor.errors import MeshError
from template_descriptor.io import load_mesh
from template_descriptor.mapping import mean_value as mv
from template_descriptor.mapping import mean_value_interpolation, mean_value_reference
from template_descriptor.mesh import normalize

# ------------------------------------------------------------------ meshes


def _octahedron():
    V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    F = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    return V, F


def _dented_cube():
    """A cube [-1, 1]^3 whose top face is a pyramid pointing inwards (non-convex, 16 faces)."""
    V = np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], float)
    V = np.vstack([V, [0.0, 0.0, 0.3]])  # apex of the dent, index 8
    F = [[0, 2, 1], [1, 2, 3], [0, 1, 5], [0, 5, 4], [1, 3, 7], [1, 7, 5], [3, 2, 6], [3, 6, 7], [2, 0, 4], [2, 4, 6]]
    F += [[4, 5, 8], [5, 7, 8], [7, 6, 8], [6, 4, 8]]  # top: the dent
    return V, np.array(F)


def _torus(nu=16, nv=10, R=1.0, r=0.4):
    u = 2 * np.pi * np.arange(nu) / nu
    v = 2 * np.pi * np.arange(nv) / nv
    U, W = np.meshgrid(u, v, indexing="ij")
    V = np.stack([(R + r * np.cos(W)) * np.cos(U), (R + r * np.cos(W)) * np.sin(U), r * np.sin(W)], -1).reshape(-1, 3)
    idx = lambda i, j: (i % nu) * nv + (j % nv)  # noqa: E731
    F = []
    for i in range(nu):
        for j in range(nv):
            a, b, c, d = idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)
            F += [[a, b, c], [a, c, d]]
    return _outward(V, np.array(F))


def _outward(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6
    return V, (F if vol > 0 else F[:, ::-1].copy())


def _bumpy_sphere(level=5, seed=0):
    """An icosphere subdivided ``level`` times (20·4^level faces) with smooth radial bumps."""
    t = (1 + 5**0.5) / 2
    V = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
                  [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11],
                  [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    V /= np.linalg.norm(V, axis=1)[:, None]
    for _ in range(level):
        edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        mid = V[uniq[:, 0]] + V[uniq[:, 1]]
        mid /= np.linalg.norm(mid, axis=1)[:, None]
        m = F.shape[0]
        e01, e12, e20 = (inv.ravel()[k * m : (k + 1) * m] + V.shape[0] for k in range(3))
        V = np.vstack([V, mid])
        F = np.concatenate([np.c_[F[:, 0], e01, e20], np.c_[F[:, 1], e12, e01], np.c_[F[:, 2], e20, e12],
                            np.c_[e01, e12, e20]])
    rng = np.random.default_rng(seed)
    k = rng.normal(size=(4, 3))
    r = 1 + 0.15 * np.sin(V @ k.T).sum(1) / 4
    return _outward(V * r[:, None], F)


def _random_points(n, scale, seed):
    return np.random.default_rng(seed).uniform(-scale, scale, size=(n, 3))


def _surface_points(V, F, n, seed):
    """n random surface points, their face ids and the faces' unit normals."""
    rng = np.random.default_rng(seed)
    fi = rng.integers(0, F.shape[0], n)
    bc = rng.dirichlet([1, 1, 1], n)
    a, b, c = V[F[fi, 0]], V[F[fi, 1]], V[F[fi, 2]]
    nrm = np.cross(b - a, c - a)
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    return bc[:, :1] * a + bc[:, 1:2] * b + bc[:, 2:] * c, fi, bc, nrm


def _rel(a, b, f, floor=1e-3):
    """|a - b| relative to max(|b|, floor · max|f|).

    The floor keeps the measure meaningful where f_hat is near 0 (points
    outside a non-convex model, where the weights cancel and every
    implementation loses digits in proportion to Σ|w_j| / |Σ w_j|).
    """
    return np.abs(a - b) / np.maximum(np.abs(b), floor * np.abs(f).max())


MESHES = {"octahedron": _octahedron, "dented cube": _dented_cube, "torus": _torus}
BOTH = {"compiled": mean_value_interpolation, "reference": mean_value_reference}


# --------------------------------------------------------- barycentric truths


@pytest.mark.parametrize("impl", BOTH.values(), ids=BOTH.keys())
@pytest.mark.parametrize("mesh", MESHES.values(), ids=MESHES.keys())
def test_linear_precision(mesh, impl):
    """a + b·x is reproduced at points inside and outside (first-order precision)."""
    V, F = mesh()
    X = _random_points(60, 2.0, seed=1)  # inside and outside
    for a, b in [(0.5, [1.0, -2.0, 0.25]), (-3.0, [0.0, 0.0, 1.0])]:
        f = a + V @ np.array(b)
        got = impl(V, F, f, X)
        assert np.abs(got - (a + X @ np.array(b))).max() <= 1e-9


@pytest.mark.parametrize("impl", BOTH.values(), ids=BOTH.keys())
@pytest.mark.parametrize("mesh", MESHES.values(), ids=MESHES.keys())
def test_partition_of_unity(mesh, impl):
    """The coordinates b_j(x) (f = e_j) sum to 1 and reproduce x."""
    V, F = mesh()
    X = _random_points(8, 1.8, seed=2)
    B = np.stack([impl(V, F, np.eye(V.shape[0])[j], X) for j in range(V.shape[0])], axis=1)
    assert np.abs(B.sum(1) - 1).max() <= 1e-10
    assert np.abs(B @ V - X).max() <= 1e-9


@pytest.mark.parametrize("impl", BOTH.values(), ids=BOTH.keys())
def test_lagrange_property(impl):
    """At a vertex, and within EPS_VERTEX L of it, f_hat equals that vertex's value."""
    V, F = _torus()
    f = np.random.default_rng(3).normal(size=V.shape[0])
    assert np.array_equal(impl(V, F, f, V), f)
    L = np.linalg.norm(V.max(0) - V.min(0))
    near = V + 0.3 * mv.EPS_VERTEX * L * np.array([0.6, 0.0, 0.8])
    assert np.array_equal(impl(V, F, f, near), f)


@pytest.mark.parametrize("impl", BOTH.values(), ids=BOTH.keys())
def test_points_on_faces_and_edges(impl):
    """On a face or an edge f_hat is the face's linear interpolant."""
    V, F = _dented_cube()
    f = np.random.default_rng(4).normal(size=V.shape[0])
    P, fi, bc, _ = _surface_points(V, F, 40, seed=5)
    want = (bc * f[F[fi]]).sum(1)
    assert np.abs(impl(V, F, f, P) - want).max() <= 1e-12 * np.abs(f).max() * 10
    # edge midpoints (including edges of the non-convex dent)
    E = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1), axis=0)
    M = 0.5 * (V[E[:, 0]] + V[E[:, 1]])
    assert np.abs(impl(V, F, f, M) - 0.5 * (f[E[:, 0]] + f[E[:, 1]])).max() <= 1e-11


@pytest.mark.parametrize("impl", BOTH.values(), ids=BOTH.keys())
def test_point_on_a_face_plane_outside_it(impl):
    """A point in the plane of a face but outside it: finite and continuous across the plane."""
    V, F = _octahedron()
    f = np.array([0.3, -1.0, 2.0, 0.5, 1.5, -0.7])
    # plane x + y + z = 1 of face (0, 2, 4), points in it outside the face (outside the mesh)
    X = np.array([[1.5, 0.5, -1.0], [2.0, -0.5, -0.5], [-0.4, 0.7, 0.7], [3.0, -1.0, -1.0]])
    n = np.ones(3) / np.sqrt(3)
    mid = impl(V, F, f, X)
    side = 0.5 * (impl(V, F, f, X + 1e-6 * n) + impl(V, F, f, X - 1e-6 * n))
    assert np.isfinite(mid).all()
    assert np.abs(mid - side).max() <= 1e-8
    # the face adds nothing exactly in its plane: agrees with the other implementation
    other = mean_value_reference if impl is mean_value_interpolation else mean_value_interpolation
    assert np.abs(mid - other(V, F, f, X)).max() <= 1e-10


def _with_zero_area_face(V, F, f):
    """Split edge (a, b) of face 0 at its midpoint m, closing the mesh with the zero-area face (a, b, m)."""
    a, b, c = F[0]
    m = V.shape[0]
    V2 = np.vstack([V, 0.5 * (V[a] + V[b])])
    F2 = np.vstack([F[1:], [[a, m, c], [m, b, c], [a, b, m]]])
    return V2, F2, np.r_[f, 0.5 * (f[a] + f[b])]


@pytest.mark.parametrize("impl", BOTH.values(), ids=BOTH.keys())
def test_zero_area_faces(impl):
    """A zero-area face changes nothing (same piecewise-linear f); points on it get the edge's value."""
    V, F = _torus()
    f = np.random.default_rng(6).normal(size=V.shape[0])
    V2, F2, f2 = _with_zero_area_face(V, F, f)
    assert (~mv._nondegenerate(V2, F2)).sum() == 1
    X = _random_points(30, 1.6, seed=7)
    assert np.abs(impl(V2, F2, f2, X) - impl(V, F, f, X)).max() <= 1e-11
    a, b = F[0, 0], F[0, 1]
    on = np.array([0.25 * V[a] + 0.75 * V[b], 0.6 * V[a] + 0.4 * V[b]])
    want = np.array([0.25 * f[a] + 0.75 * f[b], 0.6 * f[a] + 0.4 * f[b]])
    assert np.abs(impl(V2, F2, f2, on) - want).max() <= 1e-11


# -------------------------------------------------------- the continuous definition


def _ray_hits(X, D, V, F):
    """For rays x + t d (t > 0): per ray Σ sign/t and Σ sign f/t (f linear per face), via Möller–Trumbore."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = b - a, c - a
    nrm = np.cross(e1, e2)
    pvec = np.cross(D[:, None, :], e2[None])
    det = np.einsum("rfk,fk->rf", pvec, e1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        tvec = X[None, None, :] - a[None]
        u = np.einsum("rfk,rfk->rf", np.broadcast_to(tvec, pvec.shape), pvec) * inv
        qvec = np.cross(np.broadcast_to(tvec, pvec.shape), e1[None])
        v = np.einsum("rfk,rk->rf", qvec, D) * inv
        t = np.einsum("rfk,fk->rf", qvec, e2) * inv
    hit = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & np.isfinite(t)
    sign = np.sign(D @ nrm.T)
    return hit, sign, t, u, v


@pytest.mark.parametrize("mesh", [_octahedron, _dented_cube], ids=["octahedron", "dented cube"])
def test_matches_integral_over_directions(mesh):
    """f_hat(x) = ∫ Σ± f(p)/|p - x| dω / ∫ Σ± 1/|p - x| dω over the unit sphere of directions.

    Brute force: 100,000 Fibonacci directions, every ray-surface crossing
    signed by the orientation it crosses with.  The sphere quadrature of this
    piecewise-smooth integrand is good to about 3e-5 here (measured: 6.5e-5 at
    50,000 directions, 1.1e-5 at 150,000).
    """
    V, F = mesh()
    f = 1.0 + np.sin(2 * V[:, 0]) + V[:, 1] ** 2  # not linear: a real test of the weights
    n = 100_000
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (1 + 5**0.5) * k
    D = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], 1)
    X = np.array([[0.1, -0.2, 0.3], [0.3, 0.1, -0.5], [0.05, 0.6, -0.1], [1.7, 1.1, 0.4], [0.2, -0.1, 1.6]])
    fF = f[F]
    got = mean_value_interpolation(V, F, f, X)
    for x, g in zip(X, got):
        num = den = 0.0
        for D_ in np.array_split(D, 2):
            hit, sign, t, u, v = _ray_hits(x, D_, V, F)
            fp = (1 - u - v) * fF[None, :, 0] + u * fF[None, :, 1] + v * fF[None, :, 2]
            w = np.where(hit, sign / t, 0.0)
            num += (w * fp).sum()
            den += w.sum()
        assert abs(g - num / den) <= 3e-4 * abs(g), (x, g, num / den)


def _gauss_triangle(k):
    """Collapsed (Duffy) Gauss rule on the unit triangle: barycentrics, weights (summing to 1/2)."""
    x, w = np.polynomial.legendre.leggauss(k)
    x, w = (x + 1) / 2, w / 2
    s, t = np.meshgrid(x, x, indexing="ij")
    ws = np.outer(w, w) * s
    l1, l2 = s * (1 - t), s * t
    return np.stack([1 - l1 - l2, l1, l2], -1).reshape(-1, 3), ws.ravel()


def test_matches_surface_integral():
    """f_hat(x) = ∫ f K dA / ∫ K dA with K = n·(p - x)/|p - x|^4, by 24×24-point quadrature per face (torus)."""
    V, F = _torus()
    f = np.cos(V[:, 0]) + V[:, 2] ** 3
    lam, w = _gauss_triangle(24)
    X = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.05], [0.0, -1.1, 0.0], [2.0, 1.0, 1.0], [0.2, 0.3, 0.9]])
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    N2 = np.cross(b - a, c - a)  # 2 A n
    P = lam[None, :, 0, None] * a[:, None] + lam[None, :, 1, None] * b[:, None] + lam[None, :, 2, None] * c[:, None]
    fp = lam @ f[F].T  # (q, m)
    got = mean_value_interpolation(V, F, f, X)
    for x, g in zip(X, got):
        y = P - x
        K = np.einsum("mqk,mk->mq", y, N2) / (y * y).sum(-1) ** 2 * w[None]  # n dA = Ñ dλ
        assert abs(g - (K * fp.T).sum() / K.sum()) <= 1e-9 * abs(g)


def test_triangle_seen_edge_on_has_no_cancellation():
    """One triangle, x approaching its plane outside it: the weights' ratios stay exact.

    For a single face w_i = H ∫ φ_i / |p - x|^4 dA, so the normalized weights
    w_i / Σ w are ratios of smooth integrals whatever the height H: a
    64×64-point quadrature gives them to ~1e-12.  The compiled kernel (the
    planar form of ``near_plane_face`` below |D| = 1e-3 θ²) must match down to
    H = 1e-11, where the general formula would have lost everything.
    """
    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.2, 0.9, 0.0]])
    F = np.array([[0, 1, 2]])
    lam, w = _gauss_triangle(64)
    P = lam @ V
    for foot in ([1.3, 0.8, 0.0], [-0.4, 0.3, 0.0], [0.5, -0.3, 0.0]):
        for h in (1e-2, 1e-5, 1e-8, 1e-11):
            x = np.array(foot) + [0.0, 0.0, h]
            K = w / ((P - x) ** 2).sum(1) ** 2
            want = (lam * K[:, None]).sum(0) / K.sum()
            got = np.array([mean_value_interpolation(V, F, np.eye(3)[j], x)[0] for j in range(3)])
            assert np.abs(got - want).max() <= 1e-10, (foot, h, got, want)


# ------------------------------------------------------------------- real models


def _model(watertight, i):
    m = normalize(load_mesh(watertight / "off" / f"{i}.off"))
    return m.V, m.F, np.linalg.norm(m.V, axis=1)


def _sphere_points(n=500):
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (1 + 5**0.5) * k
    return np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], 1)


def _distance(V, F, X):
    import igl

    d2, _, _ = igl.point_mesh_squared_distance(X, V, F)
    return np.sqrt(d2)


def test_compiled_matches_reference_on_benchmark_models(watertight):
    """Compiled and NumPy reference agree to 1e-10 at points farther than 1e-6 L (model 125, 305 decimated).

    Relative to max(|f_hat|, max|f|): at sphere points outside these
    non-convex models f_hat can be near 0 (-0.003 at one point of 125 while
    f is about 1), where the float64 reference loses digits to the
    cancellation of the weights (3e-11 absolute there, against 6e-13 for the
    compiled kernel; see ``test_reference_accuracy``).
    """
    import fast_simplification

    V, F, f = _model(watertight, 125)
    V2, F2, _ = _model(watertight, 305)
    V2, F2 = fast_simplification.simplify(np.array(V2), np.array(F2, np.int64), target_reduction=0.93)
    for Vm, Fm, fm in [(V, F, f), (V2, F2.astype(np.int64), np.linalg.norm(V2, axis=1))]:
        X = _sphere_points(500) * 1.1
        L = np.linalg.norm(Vm.max(0) - Vm.min(0))
        far = _distance(Vm, Fm, X) > 1e-6 * L
        got = mean_value_interpolation(Vm, Fm, fm, X)
        ref = mean_value_reference(Vm, Fm, fm, X)
        assert far.sum() > 400
        assert _rel(got, ref, fm, floor=1.0)[far].max() <= 1e-10


def test_zero_area_faces_of_model_351(watertight):
    """Model 351's 20 zero-area faces: finite, and compiled equals the reference, also on those faces."""
    V, F, f = _model(watertight, 351)
    zero = ~mv._nondegenerate(V, F)
    assert zero.sum() == 20
    X = np.concatenate([_sphere_points(60), V[F[zero]].mean(axis=1)])  # the latter on the zero-area faces
    got = mean_value_interpolation(V, F, f, X)
    assert np.isfinite(got).all()
    assert _rel(got, mean_value_reference(V, F, f, X), f, floor=1.0).max() <= 1e-10


def test_reference_accuracy(watertight):
    """The float64 reference and the compiled kernel against Ju's pseudocode in np.longdouble (model 125).

    At points farther than 1e-6 L from the surface: the reference within
    1e-10 of max(|f_hat|, max|f|) (measured 1.6e-11), the compiled kernel
    within 1e-10 of max(|f_hat|, 0.1 max|f|) (measured 1.4e-11).
    """
    V, F, f = _model(watertight, 125)
    X = _sphere_points(60) * 1.05
    L = np.linalg.norm(V.max(0) - V.min(0))
    far = _distance(V, F, X) > 1e-6 * L
    ld = mv._reference(V, F, f, X, np.longdouble)
    assert _rel(mean_value_reference(V, F, f, X), ld, f, floor=1.0)[far].max() <= 1e-10
    assert _rel(mean_value_interpolation(V, F, f, X), ld, f, floor=0.1)[far].max() <= 1e-10


def test_points_near_the_surface():
    """Points 1e-5 .. 1e-9 L off faces, edges and vertices: finite, and f_hat follows its normal slope.

    With q on the surface and f_lin(q) the surface value, f_hat(q + s n) is
    f_lin(q) + s ∂f_hat/∂n + O(s²).  The compiled kernel's values at s = 1e-7 L
    and 1e-9 L agree with the slope measured at 100 times the distance to
    1e-9 max|f| (measured: 2e-10, on the inner side of edges; 1e-12 on faces).
    The reference snaps to the surface below about 1e-6 of a triangle's size,
    so near it it is good to about 1e-6 max|f|.
    """
    V, F = _bumpy_sphere(level=2)
    f = 1 + V[:, 0] ** 2 - V[:, 1] * V[:, 2]
    L = np.linalg.norm(V.max(0) - V.min(0))
    P, fi, bc, nrm = _surface_points(V, F, 10, seed=8)
    flin = (bc * f[F[fi]]).sum(1)
    e = F[:12, :2]  # edges: midpoints, offset along the mean normal of the two faces
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    fn = np.cross(b - a, c - a)
    fn /= np.linalg.norm(fn, axis=1)[:, None]
    en = np.stack([fn[(np.sort(F[:, [0, 1]], 1) == np.sort(ee)).all(1)
                      | (np.sort(F[:, [1, 2]], 1) == np.sort(ee)).all(1)
                      | (np.sort(F[:, [2, 0]], 1) == np.sort(ee)).all(1)].sum(0) for ee in e])
    en /= np.linalg.norm(en, axis=1)[:, None]
    vn = V[:6] / np.linalg.norm(V[:6], axis=1)[:, None]
    Q = np.concatenate([P, 0.5 * (V[e[:, 0]] + V[e[:, 1]]), V[:6]])
    N = np.concatenate([nrm, en, vn])
    fq = np.concatenate([flin, 0.5 * (f[e[:, 0]] + f[e[:, 1]]), f[:6]])
    for side in (1.0, -1.0):
        slope = {s: (mean_value_interpolation(V, F, f, Q + side * s * L * N) - fq) / (side * s * L)
                 for s in (1e-5, 1e-7, 1e-9)}
        assert all(np.isfinite(v).all() for v in slope.values())
        for near, far in ((1e-7, 1e-5), (1e-9, 1e-7)):
            assert (np.abs(slope[near] - slope[far]) * near * L).max() <= 1e-9 * np.abs(f).max()
        for s in (1e-7, 1e-9):
            ref = mean_value_reference(V, F, f, Q + side * s * L * N)
            assert np.isfinite(ref).all()
            assert np.abs(ref - fq).max() <= 10 * s * L * np.abs(slope[s]).max() + 1e-6 * np.abs(f).max()


# -------------------------------------------------------------------- far field


@pytest.mark.parametrize("tol", [1e-3, 1e-6])
def test_far_field_within_tolerance_synthetic(tol):
    """Far-field mode on a 20,480-face mesh: every value within 10 tol of exact (around, near, far)."""
    V, F = _bumpy_sphere(level=5)
    f = np.linalg.norm(V, axis=1) + 0.3 * V[:, 0]
    L = np.linalg.norm(V.max(0) - V.min(0))
    P, _, _, nrm = _surface_points(V, F, 40, seed=9)
    X = np.concatenate([_sphere_points(300) * 1.02, _sphere_points(100) * 0.6, _sphere_points(50) * 4]
                       + [P + s * L * nrm for s in (1e-2, -1e-3, 1e-5, -1e-7)])
    exact = mean_value_interpolation(V, F, f, X)
    approx = mean_value_interpolation(V, F, f, X, tolerance=tol)
    assert _rel(approx, exact, f).max() <= 10 * tol


def test_far_field_within_tolerance_on_benchmark_models(watertight):
    """Models 305 (55,644 faces) and 351: sphere vertices and points near the surface, 10 tol at 1e-3, 1e-6."""
    for i in (305, 351):
        V, F, f = _model(watertight, i)
        L = np.linalg.norm(V.max(0) - V.min(0))
        P, _, _, nrm = _surface_points(V, F, 30, seed=10)
        X = np.concatenate([_sphere_points(500)] + [P + s * L * nrm for s in (1e-3, -1e-4, 1e-6, -1e-8)])
        exact = mean_value_interpolation(V, F, f, X)
        for tol in (1e-3, 1e-6):
            assert _rel(mean_value_interpolation(V, F, f, X, tolerance=tol), exact, f).max() <= 10 * tol


def test_far_field_snaps_like_exact(monkeypatch):
    """Vertices and face points give the same values with or without tolerance."""
    monkeypatch.setattr(mv, "FAR_FIELD_MIN_PAIRS", 0)  # far field below the crossover too
    V, F = _bumpy_sphere(level=4)
    f = V[:, 2] ** 2
    P, fi, bc, _ = _surface_points(V, F, 20, seed=11)
    X = np.concatenate([V[:20], P])
    exact = mean_value_interpolation(V, F, f, X)
    assert np.array_equal(exact[:20], f[:20])
    assert np.abs(exact[20:] - (bc * f[F[fi]]).sum(1)).max() <= 1e-12
    assert np.array_equal(mean_value_interpolation(V, F, f, X, tolerance=1e-4), exact)


def test_small_meshes_go_exact_below_the_crossover():
    """Below the crossover a positive tolerance computes exactly (the same bits); above it, the far field."""
    V, F = _bumpy_sphere(level=4)
    f = np.linalg.norm(V, axis=1)
    X = _sphere_points(64) * 1.1
    assert F.shape[0] * X.shape[0] < mv.FAR_FIELD_MIN_PAIRS and not mv.uses_far_field(F.shape[0], X.shape[0], 1e-4)
    exact = mean_value_interpolation(V, F, f, X)
    assert np.array_equal(mean_value_interpolation(V, F, f, X, tolerance=1e-4), exact)
    X = _sphere_points(F.shape[0] // 3) * 1.1  # above the crossover: far field, within the tolerance, not exact
    assert mv.uses_far_field(F.shape[0], X.shape[0], 1e-4)
    exact = mean_value_interpolation(V, F, f, X)
    far = mean_value_interpolation(V, F, f, X, tolerance=1e-4)
    assert not np.array_equal(far, exact) and _rel(far, exact, f).max() <= 10 * 1e-4


# ---------------------------------------------------------------- determinism


def test_deterministic_across_runs_and_threads(monkeypatch):
    """Bit-identical results for 1 and 2 numba threads and repeated calls (exact and far-field)."""
    monkeypatch.setattr(mv, "FAR_FIELD_MIN_PAIRS", 0)  # far field below the crossover too
    V, F = _bumpy_sphere(level=4)
    f = np.linalg.norm(V, axis=1)
    X = _sphere_points(64) * 1.1
    before = numba.get_num_threads()
    try:
        runs = []
        for nt in (1, min(2, numba.config.NUMBA_NUM_THREADS), 1):
            numba.set_num_threads(nt)
            mv._cache.clear()
            runs.append((mean_value_interpolation(V, F, f, X), mean_value_interpolation(V, F, f, X, tolerance=1e-5)))
    finally:
        numba.set_num_threads(before)
    for exact, far in runs[1:]:
        assert np.array_equal(exact, runs[0][0])
        assert np.array_equal(far, runs[0][1])


# ------------------------------------------------------------------ validation


def test_input_validation():
    V, F = _octahedron()
    f = np.ones(6)
    X = np.zeros((2, 3))
    with pytest.raises(MeshError, match="shape"):
        mean_value_interpolation(V[:, :2], F, f, X)
    with pytest.raises(MeshError, match="NaN"):
        mean_value_interpolation(np.where(V == 1, np.nan, V), F, f, X)
    with pytest.raises(MeshError, match="indices"):
        mean_value_interpolation(V, F + 6, f, X)
    with pytest.raises(MeshError, match="triangles"):
        mean_value_interpolation(V, F[:, :2], f, X)
    with pytest.raises(ValueError, match="one value per vertex"):
        mean_value_interpolation(V, F, np.ones(5), X)
    with pytest.raises(ValueError, match="NaN"):
        mean_value_interpolation(V, F, np.r_[np.nan, f[1:]], X)
    with pytest.raises(ValueError, match=r"\(k, 3\)"):
        mean_value_interpolation(V, F, f, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="points"):
        mean_value_interpolation(V, F, f, np.full((1, 3), np.inf))
    with pytest.raises(ValueError, match="tolerance"):
        mean_value_interpolation(V, F, f, X, tolerance=-1e-3)
    with pytest.raises(ValueError, match="tolerance"):
        mean_value_interpolation(V, F, f, X, tolerance=math.nan)
    with pytest.raises(MeshError):
        mean_value_reference(V, F + 6, f, X)
    with pytest.raises(MeshError, match="zero area"):
        mean_value_interpolation(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), [[0, 1, 2], [0, 2, 1]], np.ones(3), X)
    assert mean_value_interpolation(V, F, f, np.zeros((0, 3))).shape == (0,)
    assert mean_value_interpolation(V, F, f, [0.1, 0.2, 0.3]).shape == (1,)
