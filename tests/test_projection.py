"""Ray projection, farthest hit along rays from the origin (template_descriptor.mapping.projection)."""

from __future__ import annotations

import igl
import numpy as np
import pytest

from template_descriptor.errors import MeshError
from template_descriptor.mapping.projection import ray_projection


def _icosphere(level=3, radius=1.0):
    t = (1 + 5**0.5) / 2
    V = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    for _ in range(level):
        V, F = igl.upsample(V, F)
        V = V / np.linalg.norm(V, axis=1)[:, None]
    return radius * V, F.astype(np.int64)


def _box(lo, hi):
    """Closed axis-aligned box [lo, hi] as 12 outward triangles."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    V = np.array([[(hi if (i >> j) & 1 else lo)[j] for j in range(3)] for i in range(8)])
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    F = np.array([f for a, b, c, d in quads for f in ((a, b, c), (a, c, d))], dtype=np.int64)
    return V, F


def _unit(D):
    return D / np.linalg.norm(D, axis=1)[:, None]


def _box_exit(lo, hi, U):
    """Analytic distance at which rays from an interior origin leave the box."""
    with np.errstate(divide="ignore"):
        t = np.where(U > 0, hi / U, np.where(U < 0, lo / U, np.inf))
    return t.min(axis=1)


def _brute_force(V, F, U):
    """Farthest Möller–Trumbore hit, one ray at a time against every triangle (no culling)."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = b - a, c - a
    out = np.zeros(len(U))
    for j, u in enumerate(U):
        p = np.cross(u, e2)
        det = np.einsum("ij,ij->i", e1, p)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = -a
            bu = np.einsum("ij,ij->i", s, p) * inv
            q = np.cross(s, e1)
            bv = (q @ u) * inv
            t = np.einsum("ij,ij->i", e2, q) * inv
            ok = (det != 0) & (bu >= 0) & (bv >= 0) & (bu + bv <= 1) & (t > 0)
        out[j] = t[ok].max() if ok.any() else 0.0
    return out


def _random_directions(k, seed=0):
    return _unit(np.random.default_rng(seed).normal(size=(k, 3)))


# --------------------------------------------------------------------------- analytic cases


def test_unit_sphere_within_tessellation_bound():
    V, F = _icosphere(3)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    # a flat triangle inscribed in the unit sphere is at least sqrt(1 - R_c^2) from the centre
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (b - c, c - a, a - b))
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    Rc = la * lb * lc / (2 * area2)
    lower = np.sqrt(1 - Rc.max() ** 2)
    out = ray_projection(V, F, _random_directions(2000))
    assert np.all(out <= 1 + 1e-12) and np.all(out >= lower - 1e-12)
    assert out.min() < 1 - 0.5 * (1 - lower)  # the test sees the facets, not a sphere


def test_rays_through_vertices_and_edges_are_not_lost():
    V, F = _icosphere(2, radius=1.7)
    E = igl.edges(F)
    mid = 0.5 * (V[E[:, 0]] + V[E[:, 1]])
    centroids = V[F].mean(axis=1)
    for P in (V, mid, centroids):
        out = ray_projection(V, F, P)
        np.testing.assert_allclose(out, np.linalg.norm(P, axis=1), rtol=1e-12)


def test_box_exact_distances():
    lo, hi = np.array([-1.0, -0.5, -2.0]), np.array([2.0, 1.5, 0.75])
    V, F = _box(lo, hi)
    axes = np.vstack([np.eye(3), -np.eye(3)])
    np.testing.assert_allclose(ray_projection(V, F, axes), [2.0, 1.5, 0.75, 1.0, 0.5, 2.0], rtol=1e-14)
    corners = V  # rays through the corners (vertices of three faces)
    np.testing.assert_allclose(ray_projection(V, F, corners), np.linalg.norm(V, axis=1), rtol=1e-13)
    U = _random_directions(3000, seed=1)
    np.testing.assert_allclose(ray_projection(V, F, U), _box_exit(lo, hi, U), rtol=1e-12)


def test_directions_need_not_be_unit():
    V, F = _box([-1, -1, -1], [1, 2, 3])
    U = _random_directions(200, seed=2)
    scale = np.random.default_rng(3).uniform(1e-3, 1e3, size=(200, 1))
    np.testing.assert_allclose(ray_projection(V, F, U * scale), ray_projection(V, F, U), rtol=1e-14)


def test_farthest_of_nested_shells():
    V1, F1 = _icosphere(3, radius=1.0)
    V2, F2 = _icosphere(2, radius=2.0)
    V = np.vstack([V1, V2])
    F = np.vstack([F1, F2 + len(V1)])
    U = _random_directions(1000, seed=4)
    outer = ray_projection(V2, F2, U)
    np.testing.assert_array_equal(ray_projection(V, F, U), outer)
    assert np.all(outer > 1.8)


def test_farthest_of_three_crossings():
    # along +x the ray leaves box A at 1, enters box B at 2, leaves it at 3.5
    Va, Fa = _box([-1, -1, -1], [1, 1, 1])
    Vb, Fb = _box([2, -0.5, -0.5], [3.5, 0.5, 0.5])
    V = np.vstack([Va, Vb])
    F = np.vstack([Fa, Fb + 8])
    U = np.array([[1.0, 0, 0], [1.0, 0.1, -0.05], [-1.0, 0, 0], [0, 1.0, 0]])
    expect = [3.5, np.linalg.norm([1, 0.1, -0.05]) * 3.5, 1.0, 1.0]
    np.testing.assert_allclose(ray_projection(V, F, U), expect, rtol=1e-14)


def test_origin_outside_takes_the_far_side_and_misses_get_miss_value():
    lo, hi = np.array([1.0, -1, -1]), np.array([3.0, 1, 1])
    V, F = _box(lo, hi)
    U = np.array([[1.0, 0, 0], [1.0, 0.2, 0.1], [-1.0, 0, 0], [0, 1.0, 0], [1.0, 2.0, 0]])
    out = ray_projection(V, F, U)
    np.testing.assert_allclose(out, [3.0, 3.0 * np.linalg.norm([1, 0.2, 0.1]), 0, 0, 0], rtol=1e-14)
    out = ray_projection(V, F, U, miss_value=-7.5)
    np.testing.assert_array_equal(out[2:], -7.5)
    out = ray_projection(V, F, U, miss_value=np.nan)
    assert np.isnan(out[2:]).all() and np.isfinite(out[:2]).all()


def test_hits_behind_the_origin_do_not_count():
    V = np.array([[-1, -1, -2], [1, -1, -2], [0, 1, -2]], float)
    F = np.array([[0, 1, 2]])
    np.testing.assert_array_equal(ray_projection(V, F, [[0, 0, 1.0], [0, 0, -1.0]]), [0.0, 2.0])


def test_wide_triangles_around_the_origin():
    # triangles far wider than a hemisphere seen from the origin (no culling cone applies)
    V = np.array([[-100, -100, 0.5], [100, -100, 0.5], [0, 100, 0.5],
                  [-100, -100, -0.25], [0, 100, -0.25], [100, -100, -0.25]])
    F = np.array([[0, 1, 2], [3, 4, 5]])
    U = _unit(np.array([[0.3, 0.2, 1.0], [-0.1, 0.4, -1.0], [0.0, 1.0, 0.0]]))
    np.testing.assert_allclose(ray_projection(V, F, U), [0.5 / U[0, 2], -0.25 / U[1, 2], 0.0], rtol=1e-14)


def test_input_validation():
    V, F = _box([-1, -1, -1], [1, 1, 1])
    with pytest.raises(ValueError, match="zero"):
        ray_projection(V, F, [[1.0, 0, 0], [0, 0, 0]])
    with pytest.raises(ValueError, match="shape"):
        ray_projection(V, F, [1.0, 0, 0])
    with pytest.raises(ValueError, match="NaN"):
        ray_projection(V, F, [[np.nan, 0, 0]])
    with pytest.raises(ValueError, match="miss_value"):
        ray_projection(V, F, [[1.0, 0, 0]], miss_value="none")
    with pytest.raises(MeshError):
        ray_projection(V, F + 100, [[1.0, 0, 0]])
    with pytest.raises(MeshError):
        ray_projection(V[:, :2], F, [[1.0, 0, 0]])
    assert ray_projection(V, F, np.zeros((0, 3))).shape == (0,)


# --------------------------------------------------------------------------- benchmark models


@pytest.mark.slow
@pytest.mark.parametrize("model", ["56", "351"])
def test_agrees_with_brute_force_and_libigl_on_benchmark_models(watertight, model):
    # 56: glasses (centre of mass outside, many misses); 351: 7 zero-area and 20 near-zero faces
    from template_descriptor.io import load_mesh
    from template_descriptor.mesh import normalize

    S = normalize(load_mesh(watertight / "off" / f"{model}.off"))
    V, F = np.ascontiguousarray(S.V), np.ascontiguousarray(S.F)
    U = _random_directions(300, seed=5)
    out = ray_projection(V, F, U)
    np.testing.assert_allclose(out, _brute_force(V, F, U), rtol=1e-10, atol=0)
    # libigl's AABB is independent, but reports distances in single precision
    tree = igl.AABB()
    tree.init(V, F)
    hits = tree.intersect_ray(V, F, np.zeros_like(U), U)
    ref = np.array([max((h[1] for h in hh if h[1] > 0), default=0.0) for hh in hits])
    np.testing.assert_allclose(out, ref, rtol=1e-6, atol=0)
    if model == "56":
        assert np.mean(out == 0) > 0.5
