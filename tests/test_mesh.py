"""Mesh IO, validation and normalization (continuous PCA, exact moments)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from template_descriptor.errors import MeshError, MeshFormatError
from template_descriptor.io import load_mesh, save_mesh
from template_descriptor.mesh import (
    Mesh,
    area_moments,
    edge_manifold_report,
    is_closed_manifold,
    normalization_transform,
    normalize,
    sphere_mesh,
)


def box(a=1.0, b=2.0, c=3.0) -> Mesh:
    V = np.array([[x, y, z] for x in (0, a) for y in (0, b) for z in (0, c)], float)
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return Mesh(V, F, "box")


def test_area_moments_exact_on_box():
    A, c, C = area_moments(box().V, box().F)
    assert A == pytest.approx(2 * (1 * 2 + 2 * 3 + 1 * 3))
    np.testing.assert_allclose(c, [0.5, 1.0, 1.5], atol=1e-14)
    # Var along x of the surface of an a×b×c box, from the continuous definition:
    # faces ⟂ x (area bc, at x = ±a/2) give (a/2)², the others give a²/12 over their area.
    a, b, cc = 1.0, 2.0, 3.0
    var_x = (2 * b * cc * (a / 2) ** 2 + 2 * (a * b + a * cc) * a**2 / 12) / A
    assert C[0, 0] == pytest.approx(var_x, rel=1e-13)
    assert abs(C[0, 1]) < 1e-14


def test_normalize_result_properties():
    S = normalize(box())
    A, c, C = area_moments(S.V, S.F)
    np.testing.assert_allclose(c, 0, atol=1e-14)
    assert np.trace(C) == pytest.approx(1.0, rel=1e-13)  # unit total variance
    d = np.diag(C)
    assert d[0] > d[1] > d[2]  # decreasing variance along x, y, z
    np.testing.assert_allclose(C - np.diag(d), 0, atol=1e-14)


def test_normalize_invariant_to_similarity(watertight):
    S = load_mesh(watertight / "off" / "1.off")
    evals = np.linalg.eigvalsh(area_moments(S.V, S.F)[2])
    assert np.min(np.diff(evals)) > 0.05 * evals.max()  # well separated variances
    ref = normalize(S).vertices
    rng = np.random.default_rng(7)
    for _ in range(3):
        R = Rotation.random(random_state=rng).as_matrix()
        moved = Mesh(3.7 * S.V @ R.T + rng.normal(size=3) * 10, S.F)
        np.testing.assert_allclose(normalize(moved).vertices, ref, atol=1e-8)


def test_normalize_reflection_keeps_outward_orientation():
    S = sphere_mesh(200)
    mirrored = Mesh(S.V * np.array([-1.0, 1.0, 1.0]), S.F[:, [0, 2, 1]])
    for M in (S, mirrored):
        N = normalize(M)
        a, b, c = N.V[N.F[:, 0]], N.V[N.F[:, 1]], N.V[N.F[:, 2]]
        outward = np.einsum("ij,ij->i", np.cross(b - a, c - a), a + b + c)
        assert (outward > 0).all()


@pytest.mark.parametrize("make", [lambda: box(1, 2, 3), lambda: sphere_mesh(500), lambda: box(2, 2, 2),
                                  lambda: box(1, 3, 3)])
def test_normalize_idempotent(make):
    """Also with two (box 1×3×3) or three (sphere, cube) equal variances, where the rule keeps the axes."""
    once = normalize(make())
    twice = normalize(once)
    np.testing.assert_allclose(twice.vertices, once.vertices, atol=1e-12)
    np.testing.assert_array_equal(twice.faces, once.faces)


def test_degenerate_variances_keep_current_axes():
    cube = normalize(box(2, 2, 2))
    centroid, axes, scale = normalization_transform(cube.V, cube.F)
    np.testing.assert_allclose(np.abs(axes), np.eye(3), atol=1e-12)


def test_sign_rule_third_moment_positive(watertight):
    from template_descriptor.mesh import _third_moments

    S = normalize(load_mesh(watertight / "off" / "21.off"))
    assert (_third_moments(S.V, S.F) > 0).all()


def test_validation_errors():
    V = np.zeros((3, 3))
    with pytest.raises(MeshError, match="face indices"):
        Mesh(V, [[0, 1, 5]])
    with pytest.raises(MeshError, match="NaN"):
        Mesh([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    with pytest.raises(MeshError, match="shape"):
        Mesh(np.zeros((3, 2)), [[0, 1, 2]])
    with pytest.raises(MeshError, match="zero-area"):
        normalize(Mesh(V, [[0, 1, 2]]))


def test_load_roundtrip_and_quads(tmp_path):
    p = tmp_path / "cube.off"
    p.write_text("OFF\n8 6 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0 0 1\n1 0 1\n1 1 1\n0 1 1\n"
                 "4 0 3 2 1\n4 4 5 6 7\n4 0 1 5 4\n4 1 2 6 5\n4 2 3 7 6\n4 3 0 4 7\n")
    M = load_mesh(p)
    assert M.n_faces == 12 and M.name == "cube" and is_closed_manifold(M.F)
    assert M.area == pytest.approx(6.0)
    for suffix in (".obj", ".ply", ".stl", ".off"):
        q = save_mesh(tmp_path / f"c{suffix}", M)
        N = load_mesh(q)
        assert N.area == pytest.approx(6.0, rel=1e-6)


@pytest.mark.parametrize("content,match", [
    ("", "empty"),
    ("hello world\n", "OFF"),
    ("OFF\n8 6 0\n0 0 0\n1 0 0\n", "truncated"),
])
def test_load_bad_files(tmp_path, content, match):
    p = tmp_path / "bad.off"
    p.write_text(content)
    with pytest.raises(MeshFormatError, match=match):
        load_mesh(p)


def test_load_missing_and_unknown(tmp_path):
    with pytest.raises(MeshFormatError, match="no such file"):
        load_mesh(tmp_path / "nope.off")
    q = tmp_path / "m.dae"
    q.write_text("1 2 3\n")
    with pytest.raises(MeshFormatError, match="unknown mesh format"):
        load_mesh(q)


def test_unreferenced_vertices_dropped(tmp_path, caplog):
    p = tmp_path / "t.off"
    p.write_text("OFF\n5 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n9 9 9\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n")
    M = load_mesh(p)
    assert M.n_vertices == 4 and "unreferenced" in caplog.text


def test_edge_manifold_report():
    S = sphere_mesh(100)
    assert is_closed_manifold(S.F)
    open_F = S.F[1:]
    assert edge_manifold_report(open_F)["boundary_edges"] == 3
    dup = np.vstack([S.F, S.F[:1, [0, 2, 1]]])
    rep = edge_manifold_report(dup)
    assert rep["nonmanifold_edges"] == 3 and rep["duplicate_faces"] == 1
    flipped = S.F.copy()
    flipped[0] = flipped[0, [0, 2, 1]]
    assert edge_manifold_report(flipped)["inconsistent_edges"] == 3


def test_third_moments_exact():
    from template_descriptor.mesh import _third_moments

    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    # ∫ x³ over the unit right triangle = ∫₀¹ x³ (1 - x) dx = 1/20; area 1/2
    np.testing.assert_allclose(_third_moments(V, np.array([[0, 1, 2]])), [0.1, 0.1, 0.0], atol=1e-15)
    rng = np.random.default_rng(1)
    T = rng.normal(size=(3, 3))
    # midpoint rule on a fine barycentric grid of the same triangle
    k = 400
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    keep = i + j < k
    b1, b2 = (i[keep] + 1 / 3) / k, (j[keep] + 1 / 3) / k
    up = np.stack([b1, b2, 1 - b1 - b2], 1) @ T
    b1d, b2d = (i[i + j < k - 1] + 2 / 3) / k, (j[i + j < k - 1] + 2 / 3) / k
    down = np.stack([b1d, b2d, 1 - b1d - b2d], 1) @ T
    pts = np.vstack([up, down])
    np.testing.assert_allclose(_third_moments(T, np.array([[0, 1, 2]])), (pts**3).mean(axis=0), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("rule", ["third-moment", "vranic"])
def test_sign_rules_invariant_and_idempotent(rule, watertight):
    S = load_mesh(watertight / "off" / "301.off")
    ref = normalize(S, sign_rule=rule)
    R = Rotation.random(random_state=11).as_matrix()
    np.testing.assert_allclose(normalize(Mesh(S.V @ R.T, S.F), sign_rule=rule).vertices, ref.vertices, atol=1e-8)
    np.testing.assert_allclose(normalize(ref, sign_rule=rule).vertices, ref.vertices, atol=1e-12)
    with pytest.raises(ValueError, match="sign_rule"):
        normalize(S, sign_rule="coin")
