"""Property-based tests (hypothesis): the mesh reader and mean-value interpolation on random closed meshes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from template_descriptor.errors import MeshError
from template_descriptor.io import load_mesh
from template_descriptor.mapping import mean_value_interpolation
from template_descriptor.mesh import Mesh, sphere_mesh

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

_tokens = st.sampled_from(["0", "1", "-1", "2", "3", "4", "0.5", "nan", "inf", "-inf", "1e308", "x", "OFF", "\n",
                           "#", "99999999", "-7", "3.", ".5e-3"])


@SETTINGS
@given(head=st.sampled_from(["OFF\n", "OFF\n4 4 0\n", "COFF\n", "", "OFF 3 1 0\n", "ply\n"]),
       body=st.lists(_tokens, max_size=80), suffix=st.sampled_from([".off", ".obj", ".ply", ".stl"]))
def test_reader_never_fails_unexpectedly(tmp_path, head, body, suffix):
    """Any text gives either a valid Mesh or a MeshError (never another exception, never a crash)."""
    p = tmp_path / f"m{suffix}"
    p.write_text(head + " ".join(body))
    try:
        M = load_mesh(p)
    except MeshError:
        return
    assert np.isfinite(M.vertices).all() and M.faces.min() >= 0 and M.faces.max() < M.n_vertices


@SETTINGS
@given(data=st.binary(max_size=300), suffix=st.sampled_from([".off", ".obj", ".ply", ".stl"]))
def test_reader_on_random_bytes(tmp_path, data, suffix):
    """Any bytes give either a MeshError naming the file or a valid Mesh (never another exception)."""
    p = tmp_path / f"b{suffix}"
    p.write_bytes(data)
    try:
        M = load_mesh(p)
    except MeshError as exc:
        assert str(p) in str(exc) or p.name in str(exc), exc
        return
    assert np.isfinite(M.vertices).all() and M.n_faces > 0
    assert M.faces.min() >= 0 and M.faces.max() < M.n_vertices


def _cloud_or_error_naming(p) -> None:
    """``load_model(p)`` gives a PointCloud of finite (n, 3) points, or a MeshError that names the file."""
    from template_descriptor.io import load_model

    try:
        C = load_model(p)
    except MeshError as exc:
        assert p.name in str(exc), exc
        return
    assert np.isfinite(C.points).all() and C.points.shape[1] == 3


@SETTINGS
@given(body=st.lists(st.sampled_from(["0", "1", "-1", "2.5", "nan", "inf", "x", ",", "\t", "\n", "#", "//", "7",
                                      "1e400", "3", "x,y,z", ";"]), max_size=120),
       suffix=st.sampled_from([".xyz", ".pts", ".csv"]))
def test_point_text_reader_never_fails_unexpectedly(tmp_path, body, suffix):
    """Any text gives either a valid PointCloud or a MeshError naming the file."""
    p = tmp_path / f"c{suffix}"
    p.write_text(" ".join(body))
    _cloud_or_error_naming(p)


_PCD_HEAD = (b"VERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\nWIDTH 6\nHEIGHT 1\n"
             b"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 6\nDATA binary\n")


@SETTINGS
@given(cut=st.integers(0, len(_PCD_HEAD) + 96), flips=st.lists(st.tuples(st.integers(0, len(_PCD_HEAD) + 95),
                                                                         st.integers(0, 255)), max_size=6))
def test_pcd_reader_never_fails_unexpectedly(tmp_path, cut, flips):
    """A binary PCD cut short or with bytes changed (header or data) gives a PointCloud or a MeshError naming it."""
    rec = np.zeros(6, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])
    rec["x"], rec["y"], rec["z"] = np.random.default_rng(1).normal(size=(3, 6))
    data = bytearray(_PCD_HEAD + rec.tobytes())
    for i, b in flips:
        data[i] = b
    p = tmp_path / "c.pcd"
    p.write_bytes(bytes(data[:cut]) if cut else bytes(data))
    _cloud_or_error_naming(p)


def test_a_point_file_too_small_names_the_file(tmp_path):
    from template_descriptor.io import load_model

    p = tmp_path / "few.xyz"
    p.write_text("1 2 3\n4 5 6\n")
    with pytest.raises(MeshError, match="few.xyz.*at least 4"):
        load_model(p)


_BASE = sphere_mesh(60)


def _random_closed_mesh(radii: np.ndarray) -> Mesh:
    """A star-shaped (generally non-convex) closed mesh: the sphere's vertices moved radially."""
    return Mesh(_BASE.V * radii[:, None], _BASE.F)


radii_st = st.lists(st.floats(0.4, 1.6), min_size=_BASE.n_vertices, max_size=_BASE.n_vertices).map(np.array)
coef_st = st.lists(st.floats(-3, 3), min_size=4, max_size=4).map(np.array)


@SETTINGS
@given(radii=radii_st, coef=coef_st, seed=st.integers(0, 2**31 - 1))
def test_linear_precision_on_random_closed_meshes(radii, coef, seed):
    S = _random_closed_mesh(radii)
    rng = np.random.default_rng(seed)
    points = rng.uniform(-2.5, 2.5, size=(40, 3))
    f = coef[0] + S.V @ coef[1:]
    got = mean_value_interpolation(S.V, S.F, f, points)
    want = coef[0] + points @ coef[1:]
    scale = 1 + np.abs(coef).sum() * 2.5
    np.testing.assert_allclose(got, want, atol=1e-9 * scale)


@SETTINGS
@given(radii=radii_st, seed=st.integers(0, 2**31 - 1), offset=st.sampled_from([0.0, 1e-12, 1e-10, 1e-9, -1e-9]))
def test_finite_near_the_surface(radii, seed, offset):
    """Points on or within 1e-9 of the surface give finite values (no range bound: weights may be negative)."""
    S = _random_closed_mesh(radii)
    rng = np.random.default_rng(seed)
    t = rng.integers(0, S.n_faces, 30)
    b = rng.dirichlet([1, 1, 1], 30)
    tri = S.V[S.F[t]]
    p = np.einsum("ki,kij->kj", b, tri)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1)[:, None]
    points = p + offset * n
    f = np.linalg.norm(S.V, axis=1)
    vals = mean_value_interpolation(S.V, S.F, f, points)
    assert np.isfinite(vals).all()
    if offset == 0.0:  # on a face: the face's linear interpolant
        np.testing.assert_allclose(vals, np.einsum("ki,ki->k", b, f[S.F[t]]), rtol=1e-6)


@pytest.mark.parametrize("which", ["vertex", "edge"])
def test_on_vertices_and_edges_of_random_mesh(which):
    rng = np.random.default_rng(5)
    S = _random_closed_mesh(rng.uniform(0.5, 1.5, _BASE.n_vertices))
    f = rng.normal(size=S.n_vertices)
    if which == "vertex":
        np.testing.assert_allclose(mean_value_interpolation(S.V, S.F, f, S.V), f, rtol=1e-12, atol=1e-12)
    else:
        a, b = S.F[:, 0], S.F[:, 1]
        mid = 0.3 * S.V[a] + 0.7 * S.V[b]
        np.testing.assert_allclose(mean_value_interpolation(S.V, S.F, f, mid), 0.3 * f[a] + 0.7 * f[b], rtol=1e-8,
                                   atol=1e-8)
