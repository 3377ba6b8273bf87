"""Mesh repair (template_descriptor.repair): clean meshes untouched, each defect repaired, reports and advice."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import template_descriptor as td
from template_descriptor.errors import MeshError
from template_descriptor.io import load_mesh
from template_descriptor.mesh import Mesh, edge_manifold_report, is_closed_manifold, sphere_mesh
from template_descriptor.repair import (
    RepairReport,
    closed_defects,
    repair,
    repair_advice,
    require_closed,
    signed_volume,
)

SAMPLE = Path(td.__file__).parent / "sample"

try:
    import pymeshfix  # noqa: F401

    HAVE_MESHFIX = True
except ImportError:  # the optional "repair" extra
    HAVE_MESHFIX = False
needs_meshfix = pytest.mark.skipif(not HAVE_MESHFIX, reason="repair='full' needs the optional pymeshfix")


@pytest.fixture(scope="module")
def ball() -> Mesh:
    return sphere_mesh(300)


@pytest.fixture(scope="module")
def model() -> Mesh:
    return load_mesh(SAMPLE / "1.off")


def _closed_outward(M: Mesh) -> bool:
    return is_closed_manifold(M.F) and signed_volume(M.V, M.F) > 0


@pytest.mark.parametrize("level", ["none", "basic"])
@pytest.mark.parametrize("name", ["1.off", "101.off", "201.off", "301.off"])
def test_clean_mesh_passes_through_unchanged(name, level):
    M = load_mesh(SAMPLE / name)
    R, rep = repair(M, level)
    assert R is M  # the very object: bit-identical arrays and descriptors
    assert not rep.changed and rep.remaining == [] and "nothing to repair" in rep.summary()


@needs_meshfix
def test_full_leaves_a_clean_mesh_without_self_intersections_unchanged(ball, model):
    for M in (ball, model):
        R, rep = repair(M, "full")
        assert R is M and rep.self_intersections == 0 and not rep.meshfix


def test_descriptors_of_clean_meshes_bit_identical_to_the_libigl_path():
    """The mean-value sphere descriptor after load_mesh + repair('basic') equals the one of the libigl-read mesh."""
    import igl

    from template_descriptor import Template, describe
    from template_descriptor.mesh import remove_unreferenced_vertices

    T = Template.load("sphere")
    for name in ("1.off", "161.off", "281.off"):
        V, F = igl.read_triangle_mesh(str(SAMPLE / name))  # how meshes were read before the io split
        V, F, _ = remove_unreferenced_vertices(np.asarray(V, np.float64), np.asarray(F, np.int64))
        before = describe(Mesh(V, F, Path(name).stem), T)
        R, _ = repair(load_mesh(SAMPLE / name), "basic")
        after = describe(R, T)
        assert before.tobytes() == after.tobytes(), name


def test_inverted_and_flipped_faces(ball):
    inv = ball.copy_with(faces=ball.F[:, [0, 2, 1]])
    R, rep = repair(inv, "basic")
    assert rep.flipped_faces == ball.n_faces and np.array_equal(R.F, ball.F)
    rng = np.random.default_rng(1)
    F = np.array(ball.F)
    sel = rng.random(F.shape[0]) < 0.2
    F[sel] = F[sel][:, [0, 2, 1]]
    R, rep = repair(ball.copy_with(faces=F), "basic")
    assert rep.flipped_faces == int(sel.sum()) and np.array_equal(R.F, ball.F)
    assert rep.changed and rep.remaining == []


def test_duplicate_degenerate_and_unreferenced(ball):
    F = np.vstack([ball.F, ball.F[:7], [[0, 0, 1]], ball.F[3:4, [1, 2, 0]]])
    V = np.vstack([ball.V, [[5.0, 5.0, 5.0]]])
    R, rep = repair(Mesh(V, F), "basic")
    assert (rep.duplicate_faces, rep.degenerate_faces, rep.unreferenced_vertices) == (8, 1, 1)
    assert np.array_equal(R.F, ball.F) and np.array_equal(R.V, ball.V)


@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e6])
def test_unwelded_mesh_is_welded_at_any_scale(ball, scale):
    """An STL-like mesh (3 vertices per face, off by less than the tolerance) comes back closed."""
    V = ball.V[ball.F.ravel()] * scale
    V = V + np.random.default_rng(0).uniform(-1, 1, V.shape) * 1e-9 * scale  # below 1e-6 x the diagonal
    R, rep = repair(Mesh(V, np.arange(V.shape[0]).reshape(-1, 3)), "basic")
    assert rep.welded_vertices == V.shape[0] - ball.n_vertices
    assert R.n_vertices == ball.n_vertices and _closed_outward(R)


def test_collapsed_edges_give_zero_area_faces_that_are_removed(ball):
    V = np.array(ball.V)
    a, b = ball.F[0, 0], ball.F[0, 1]
    V[b] = V[a]  # two faces now have zero area
    R, rep = repair(Mesh(V, ball.F), "basic")
    assert rep.welded_vertices == 1 and rep.degenerate_faces == 2 and _closed_outward(R)
    assert (R.face_areas() > 0).all()


def test_cavity_keeps_inward_orientation(ball):
    """A shell inside another (a hollow solid) is oriented inward, the outer shell outward."""
    inner = ball.V * 0.5
    n = ball.n_vertices
    F = np.vstack([ball.F, ball.F[:, [0, 2, 1]] + n])  # outer outward, inner inward: a valid hollow solid
    M = Mesh(np.vstack([ball.V, inner]), F)
    assert repair(M, "basic")[0] is M
    wrong = Mesh(M.V, np.vstack([ball.F[:, [0, 2, 1]], ball.F + n]))  # both shells reversed
    R, rep = repair(wrong, "basic")
    assert np.array_equal(R.F, M.F) and rep.flipped_faces == 2 * ball.n_faces


def test_basic_leaves_holes_and_says_so(ball):
    R, rep = repair(ball.copy_with(faces=ball.F[3:]), "basic")
    assert rep.remaining and "boundary edges" in rep.remaining[0] and "still" in rep.summary()
    with pytest.raises(MeshError, match=r"after repair 'basic'.*boundary edges.*repair='full'"):
        require_closed(R, "basic")


@needs_meshfix
def test_full_closes_holes_fins_and_stray_pieces(model):
    rng = np.random.default_rng(2)
    holes = model.copy_with(faces=np.delete(model.F, rng.choice(model.n_faces, 4, replace=False), axis=0))
    a, b = model.F[0, :2]
    fin_v = np.vstack([model.V, (model.V[a] + model.V[b]) / 2 + 0.05])
    fin = Mesh(fin_v, np.vstack([model.F, [[a, b, model.n_vertices]]]))
    n = model.n_vertices
    tri = model.V.max(axis=0) + 0.01 * np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]])  # a small stray triangle
    stray = Mesh(np.vstack([model.V, tri]), np.vstack([model.F, [[n, n + 1, n + 2]]]))
    for broken in (holes, fin, stray):
        assert closed_defects(broken.F)
        R, rep = repair(broken, "full")
        assert rep.meshfix and rep.remaining == [] and _closed_outward(R), rep.summary()
        assert abs(R.area - model.area) < 0.05 * model.area
    assert repair(stray, "full")[1].dropped_pieces == 1


def test_report_is_json_and_one_line(ball):
    _, rep = repair(ball.copy_with(faces=ball.F[:, [0, 2, 1]]), "basic")
    d = json.loads(json.dumps(rep.to_dict()))
    assert d["flipped_faces"] == ball.n_faces and d["level"] == "basic"
    assert "\n" not in rep.summary() and f"{ball.n_faces} flipped faces" in rep.summary()
    assert not RepairReport("basic").changed


def test_advice_fits_the_level():
    defects = ["4 boundary edges"]
    assert "repair='basic'" in repair_advice(defects, "none")
    assert "repair='full'" in repair_advice(defects, "basic")
    full = repair_advice(defects, "full")
    assert "repair='full'" not in full and "mesh editor" in full


def test_level_none_and_bad_arguments(ball):
    broken = ball.copy_with(faces=ball.F[:, [0, 2, 1]])
    R, rep = repair(broken, "none")
    assert R is broken and not rep.changed
    with pytest.raises(ValueError, match="unknown repair level"):
        repair(ball, "some")
    with pytest.raises(ValueError, match="weld_tolerance"):
        repair(ball, "basic", weld_tolerance=float("nan"))
    assert edge_manifold_report(ball.F)["boundary_edges"] == 0


def test_template_make_repairs_the_source(tmp_path):
    from template_descriptor.errors import TemplateError
    from template_descriptor.io import save_mesh
    from template_descriptor.template_make import make_template

    S = sphere_mesh(1500)
    T, info = make_template(S, vertices=500, name="ball")
    assert "repair" not in info  # a clean source is used as it is and nothing is recorded
    T2, info2 = make_template(S.copy_with(faces=S.F[:, [0, 2, 1]]), vertices=500, name="ball")
    assert info2["repair"]["flipped_faces"] == S.n_faces and np.array_equal(T2.F, T.F)
    T3, _ = make_template(save_mesh(tmp_path / "ball.stl", S), vertices=500)  # STL: welded on load
    assert T3.n_vertices == T.n_vertices
    with pytest.raises(TemplateError, match=r"after repair 'basic' \(\d+ boundary edges\).*repair='full'"):
        make_template(S.copy_with(faces=S.F[3:]), vertices=500, name="ball")


# ------------------------------------------------------------- in the pipeline


def test_describe_repairs_by_default_and_logs_one_line(model, caplog):
    from template_descriptor import Template, describe

    T = Template.load("sphere")
    clean = describe(model, T)
    inverted = model.copy_with(faces=model.F[:, [0, 2, 1]])
    with caplog.at_level("INFO"):
        again = describe(inverted, T)
    assert again.tobytes() == clean.tobytes()  # the faces are flipped back exactly
    lines = [r.getMessage() for r in caplog.records if "repair" in r.getMessage()]
    assert len(lines) == 1 and f"{model.n_faces} flipped faces" in lines[0]
    F = np.array(model.F)
    F[::7] = F[::7, [0, 2, 1]]  # some faces flipped: inconsistent edges, which mean-value cannot take
    with pytest.raises(MeshError, match=r"not a closed.*inconsistent edges.*repair='basic'"):
        describe(model.copy_with(faces=F), T, repair="none")
    assert describe(model.copy_with(faces=F), T).tobytes() == clean.tobytes()


def test_batch_records_repair_reports_in_the_npz(tmp_path, model):
    from template_descriptor.descriptor_file import load_descriptors, save_descriptors
    from template_descriptor.estimator import TemplateDescriptor
    from template_descriptor.io import save_mesh

    clean = save_mesh(tmp_path / "clean.off", model)
    flipped = save_mesh(tmp_path / "flipped.off", model.copy_with(faces=model.F[:, [0, 2, 1]]))
    holed = save_mesh(tmp_path / "holed.off", model.copy_with(faces=model.F[5:]))
    est = TemplateDescriptor(verbose=False, repair="basic")
    assert "repair" not in est.identity()  # repair prepares the input; it is not part of the descriptor
    res = est.describe_batch([clean, flipped, holed])
    assert res.names == ["clean", "flipped"] and res.descriptors[0].tobytes() == res.descriptors[1].tobytes()
    reports = [json.loads(r) for r in res.repairs]
    assert reports[0]["flipped_faces"] == 0 and reports[1]["flipped_faces"] == model.n_faces
    (name, why), = res.failures
    assert name == "holed" and "after repair 'basic'" in why and "repair='full'" in why
    out = save_descriptors(tmp_path / "d.npz", res, est)
    assert [json.loads(r)["flipped_faces"] for r in load_descriptors(out)["repairs"]] == [0, model.n_faces]
    if HAVE_MESHFIX:
        full = TemplateDescriptor(verbose=False, repair="full").describe_batch([holed])
        assert full.names == ["holed"] and json.loads(full.repairs[0])["meshfix"]
        auto = TemplateDescriptor(verbose=False).describe_batch([clean, flipped, holed])  # the default
        assert auto.names == ["clean", "flipped", "holed"]
        assert [json.loads(r)["step"] for r in auto.repairs] == ["none", "basic", "meshfix"]
        assert auto.repair_summary() == "repair: 1 as they were, 1 cleaned (basic), 1 closed by MeshFix"


def test_back_to_back_pair_left_by_an_edge_collapse_is_removed(ball):
    """fast-simplification can leave a face and its reverse on an edge (2 non-manifold edges, 1 duplicate)."""
    a, b = ball.F[0, :2]
    d = ball.n_vertices
    V = np.vstack([ball.V, (ball.V[a] + ball.V[b]) / 2 * 1.01])
    F = np.vstack([ball.F[:10], [[a, b, d]], ball.F[10:], [[a, d, b]]])
    assert edge_manifold_report(F)["nonmanifold_edges"] == 1
    R, rep = repair(Mesh(V, F), "basic")
    assert np.array_equal(R.V, ball.V) and np.array_equal(R.F, ball.F)
    assert (rep.duplicate_faces, rep.unreferenced_vertices, rep.remaining) == (2, 1, [])
    # a face written twice in opposite orientations on a closed surface keeps one copy (it is needed)
    R, rep = repair(ball.copy_with(faces=np.vstack([ball.F, ball.F[:1, [0, 2, 1]]])), "basic")
    assert rep.duplicate_faces == 1 and R.n_faces == ball.n_faces and _closed_outward(R)
