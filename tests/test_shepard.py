"""Shepard interpolation and area-uniform surface sampling (template_descriptor.mapping.shepard)."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from template_descriptor.errors import MeshError
from template_descriptor.mapping.shepard import sample_surface, shepard_interpolation

ALPHAS = [0.5, 1.0, 2.0, 2.7, 3.0, 4.0]


def _cloud(m=300, k=40, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(m, 3)), rng.normal(size=m), 1.5 * rng.normal(size=(k, 3))


def _shepard_direct(samples, values, points, alpha):
    """The paper's formula, literally (fine while no weight over- or underflows)."""
    d = np.linalg.norm(points[:, None, :] - samples[None, :, :], axis=2)
    w = d**-alpha
    return (w * values).sum(1) / w.sum(1)


def _tetra():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return V, F


def _barycentric(P, V, F, face_index):
    """Barycentric coordinates of P in their faces and the worst reconstruction error."""
    a, b, c = (V[F[face_index, j]] for j in range(3))
    M = np.stack([b - a, c - a], axis=2)  # (n, 3, 2)
    MtM = np.einsum("nki,nkj->nij", M, M)
    rhs = np.einsum("nki,nk->ni", M, P - a)
    lam12 = np.linalg.solve(MtM, rhs[..., None])[..., 0]
    lam = np.column_stack([1 - lam12.sum(1), lam12])
    recon = lam[:, :1] * a + lam[:, 1:2] * b + lam[:, 2:] * c
    return lam, np.abs(recon - P).max()


# --------------------------------------------------------------------------- Shepard


@pytest.mark.parametrize("alpha", ALPHAS)
def test_matches_the_formula(alpha):
    S, f, P = _cloud()
    np.testing.assert_allclose(shepard_interpolation(S, f, P, alpha), _shepard_direct(S, f, P, alpha),
                               rtol=1e-12, atol=1e-14)


def test_docstring_value():
    S = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    # w = (1/0.25^2, 1/0.75^2) = (16, 16/9): f_hat = (16/9) / (16 + 16/9) = 0.1
    assert shepard_interpolation(S, [0.0, 1.0], [[0.25, 0, 0]], alpha=2) == pytest.approx(0.1, rel=1e-15)


@pytest.mark.parametrize("alpha", ALPHAS + [60.0])
def test_reproduces_constants(alpha):
    S, _, P = _cloud(seed=1)
    out = shepard_interpolation(S, np.full(len(S), 3.25), P, alpha)
    np.testing.assert_allclose(out, 3.25, rtol=1e-14)


@pytest.mark.parametrize("alpha", [1.0, 2.0, 3.0, 2.5])
def test_interpolates_at_samples(alpha):
    S, f, _ = _cloud(seed=2)
    idx = np.array([0, 7, 123, 299])
    np.testing.assert_array_equal(shepard_interpolation(S, f, S[idx], alpha), f[idx])
    # within the coincidence tolerance (1e-12 of the cloud's size) still exact
    near = S[idx] + 1e-14
    np.testing.assert_array_equal(shepard_interpolation(S, f, near, alpha), f[idx])
    # just outside it: close to the sample's value, not equal to it
    out = shepard_interpolation(S, f, S[idx] + 1e-7, alpha)
    np.testing.assert_allclose(out, f[idx], atol=1e-4)


def test_coinciding_samples_give_their_mean():
    S, f, _ = _cloud(seed=3)
    S = np.vstack([S, S[5]])
    f = np.append(f, f[5] + 2.0)
    assert shepard_interpolation(S, f, S[5:6])[0] == pytest.approx(f[5] + 1.0, rel=1e-15)


@pytest.mark.parametrize("alpha", [0.3, 1.0, 2.0, 3.0, 7.5])
def test_convex_combination(alpha):
    S, f, P = _cloud(m=500, k=200, seed=4)
    P = np.vstack([P, 50 * P[:20], 1e-3 * P[:20]])
    out = shepard_interpolation(S, f, P, alpha)
    assert np.all(out >= f.min()) and np.all(out <= f.max())


def test_large_alpha_is_stable_and_tends_to_nearest_neighbour():
    # d^-400 under- or overflows double for every d != 1: the unscaled formula gives 0/0 or inf/inf
    S, f, P = _cloud(m=200, k=50, seed=5)
    for scale in (1e-3, 1.0, 1e3):
        out = shepard_interpolation(scale * S, f, scale * P, alpha=400.0)
        d = np.linalg.norm(P[:, None] - S[None], axis=2)
        order = np.sort(d, axis=1)
        clear = order[:, 1] / order[:, 0] > 1.05  # nearest sample distinctly nearest
        nearest = f[d.argmin(1)]
        assert np.isfinite(out).all()
        np.testing.assert_allclose(out[clear], nearest[clear], atol=1e-6)


def test_independent_of_thread_count():
    S, f, P = _cloud(m=5000, k=64, seed=6)
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = shepard_interpolation(S, f, P, 2.5)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        many = shepard_interpolation(S, f, P, 2.5)
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(one, many)


@pytest.mark.parametrize("alpha", [0, -1, -0.5, float("nan"), float("inf"), "two", None])
def test_alpha_must_be_positive(alpha):
    S, f, P = _cloud()
    with pytest.raises(ValueError, match="alpha"):
        shepard_interpolation(S, f, P, alpha)


def test_input_validation():
    S, f, P = _cloud()
    with pytest.raises(ValueError, match="values"):
        shepard_interpolation(S, f[:-1], P)
    with pytest.raises(ValueError, match="samples"):
        shepard_interpolation(S[:, :2], f, P)
    with pytest.raises(ValueError, match="points"):
        shepard_interpolation(S, f, P[:, :2])
    with pytest.raises(ValueError, match="empty"):
        shepard_interpolation(np.zeros((0, 3)), np.zeros(0), P)
    with pytest.raises(ValueError, match="NaN"):
        shepard_interpolation(S, np.where(np.arange(len(f)) == 3, np.nan, f), P)
    with pytest.raises(ValueError, match="NaN"):
        shepard_interpolation(S, f, np.full((1, 3), np.inf))
    assert shepard_interpolation(S, f, np.zeros((0, 3))).shape == (0,)


# --------------------------------------------------------------------------- sampling


def test_sample_surface_is_deterministic_by_seed():
    V, F = _tetra()
    P1, i1 = sample_surface(V, F, 1000, seed=3)
    P2, i2 = sample_surface(V, F, 1000, seed=3)
    P3, _ = sample_surface(V, F, 1000, seed=4)
    np.testing.assert_array_equal(P1, P2)
    np.testing.assert_array_equal(i1, i2)
    assert not np.allclose(P1, P3)
    assert P1.shape == (1000, 3) and P1.dtype == np.float64
    assert i1.shape == (1000,) and i1.dtype == np.int64
    # the default seed is fixed too
    np.testing.assert_array_equal(sample_surface(V, F, 10)[0], sample_surface(V, F, 10)[0])


def test_samples_lie_on_their_faces():
    V, F = _tetra()
    P, fi = sample_surface(V, F, 500, seed=1)
    lam, err = _barycentric(P, V, F, fi)
    assert err < 1e-13
    assert lam.min() >= -1e-12 and lam.max() <= 1 + 1e-12


def test_faces_chosen_in_proportion_to_area():
    # two triangles of areas 1 and 3
    V = np.array([[0, 0, 0], [2, 0, 0], [0, 1, 0], [10, 0, 0], [16, 0, 0], [10, 1, 0]], float)
    F = np.array([[0, 1, 2], [3, 4, 5]])
    n = 40_000
    _, fi = sample_surface(V, F, n, seed=0)
    frac = np.mean(fi == 1)
    sigma = np.sqrt(0.75 * 0.25 / n)
    assert abs(frac - 0.75) < 5 * sigma


def test_uniform_within_a_triangle():
    # the four midpoint sub-triangles of a triangle have equal area: each gets ~1/4
    V = np.array([[0, 0, 0], [3, 0, 0], [1, 2, 0.5]], float)
    F = np.array([[0, 1, 2]])
    n = 40_000
    P, fi = sample_surface(V, F, n, seed=2)
    lam, err = _barycentric(P, V, F, fi)
    assert err < 1e-13
    corner = lam > 0.5
    counts = np.array([corner[:, 0].sum(), corner[:, 1].sum(), corner[:, 2].sum(), (~corner.any(1)).sum()]) / n
    assert np.all(np.abs(counts - 0.25) < 5 * np.sqrt(0.25 * 0.75 / n))


def test_zero_area_faces_never_sampled():
    V, F = _tetra()
    V = np.vstack([V, [[0.5, 0, 0], [2, 2, 2]]])  # vertex 4 on edge (0, 1): collinear with it
    F = np.vstack([F[:2], [[0, 1, 4]], F[2:], [[5, 5, 5]], [[0, 0, 3]]])
    zero = {2, 5, 6}
    _, fi = sample_surface(V, F, 20_000, seed=0)
    assert not zero & set(np.unique(fi).tolist())
    assert set(np.unique(fi).tolist()) == {0, 1, 3, 4}


def test_sample_surface_errors():
    V, F = _tetra()
    for n in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="positive integer"):
            sample_surface(V, F, n)
    with pytest.raises(MeshError, match="area"):
        sample_surface(np.zeros((3, 3)), [[0, 1, 2]], 10)
    with pytest.raises(MeshError):
        sample_surface(V, F + 10, 10)


def _numpy_samples(V, F, n, rng):
    """The sampler's definition in NumPy (searchsorted inverse transform): the compiled one must match its bits."""
    from template_descriptor.mesh import face_areas

    areas = face_areas(V, F)
    positive = np.flatnonzero(areas > 0)
    cum = np.cumsum(areas[positive])
    u = rng.random(n) * cum[-1]
    fi = positive[np.minimum(np.searchsorted(cum, u, side="right"), positive.size - 1)]
    r = rng.random((n, 2))
    s = np.sqrt(r[:, 0])
    a, b, c = (V[F[fi, j]] for j in range(3))
    P = (1.0 - s)[:, None] * a + (s * (1.0 - r[:, 1]))[:, None] * b + (s * r[:, 1])[:, None] * c
    return P, fi


@pytest.mark.parametrize("areas", ["even", "skewed"])
def test_compiled_sampler_has_the_bits_of_numpy_searchsorted(areas):
    # faces of very unequal areas put many faces into one bucket of the lookup table, and none into others
    rng = np.random.default_rng(5)
    V = rng.normal(size=(300, 3))
    F = rng.integers(0, 300, size=(900, 3))
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    if areas == "skewed":
        V[:150] *= 1e-4  # faces among the first 150 vertices are tiny
        F = np.vstack([F, [[0, 0, 1]]])  # and one of zero area
    P, fi = sample_surface(V, F, 20_000, seed=np.random.default_rng(11))
    P0, f0 = _numpy_samples(V, F, 20_000, np.random.default_rng(11))
    np.testing.assert_array_equal(fi, f0)
    np.testing.assert_array_equal(P, P0)


def test_surface_sampler_draws_continue_one_stream():
    from template_descriptor.mapping.shepard import surface_sampler

    V, F = _tetra()
    draw = surface_sampler(V, F)
    rng, rng0 = np.random.default_rng(2), np.random.default_rng(2)
    for n in (1, 7, 1000):
        P, fi = draw(n, rng)
        P0, f0 = _numpy_samples(V, F, n, rng0)
        np.testing.assert_array_equal(P, P0)
        np.testing.assert_array_equal(fi, f0)
    with pytest.raises(ValueError, match="shape"):
        draw.pair_distances(5, rng, out=np.empty(4))


@pytest.mark.parametrize("n_faces", [1, 2, 7, 500])
def test_bucket_search_is_searchsorted_at_every_edge(n_faces):
    # u exactly at, and one ulp either side of, every cumulative area and every bucket edge, 0 and the total
    from template_descriptor.mapping import shepard

    rng = np.random.default_rng(n_faces)
    V = rng.normal(size=(n_faces + 2, 3))
    F = np.column_stack([np.zeros(n_faces, int), np.arange(1, n_faces + 1), np.arange(2, n_faces + 2)])
    V[: n_faces // 3 + 1] *= 1e-3  # uneven areas
    sampler = shepard.surface_sampler(V, F)
    corners, positive, cum, bucket_count, width = sampler._args
    edges = np.arange(bucket_count.shape[0]) * width
    u = np.concatenate([cum, edges, [0.0, cum[-1]]])
    u = np.concatenate([u, np.nextafter(u, np.inf), np.nextafter(u, -np.inf)])
    u = u[(u >= 0) & (u <= cum[-1])]
    points = np.empty((u.size, 3))
    face_index = np.empty(u.size, dtype=np.int64)
    shepard._sample_kernel(corners, positive, cum, bucket_count, width, u, np.full((u.size, 2), 0.25), points,
                           face_index)
    expect = positive[np.minimum(np.searchsorted(cum, u, side="right"), positive.size - 1)]
    np.testing.assert_array_equal(face_index, expect)


def test_several_exponents_in_one_pass_give_each_exponent_s_bits():
    S, f, P = _cloud(m=500, k=60, seed=4)
    alphas = [1.0, 2.0, 3.0, 2.7]
    many = shepard_interpolation(S, f, P, alpha=alphas)
    assert many.shape == (4, 60)
    for row, a in zip(many, alphas):
        np.testing.assert_array_equal(row, shepard_interpolation(S, f, P, alpha=a))
        np.testing.assert_allclose(row, _shepard_direct(S, f, P, a), rtol=1e-12)
    assert shepard_interpolation(S, f, P[:0], alpha=alphas).shape == (4, 0)
    with pytest.raises(ValueError, match="at least one exponent"):
        shepard_interpolation(S, f, P, alpha=[])
    with pytest.raises(ValueError, match="> 0"):
        shepard_interpolation(S, f, P, alpha=[1.0, -2.0])  # each exponent checked
