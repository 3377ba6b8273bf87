"""Templates: the bundled set, making new ones (decimate, check, retry, normalize, rotate), the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import assert_harmonic_basis, benchmark_model
from template_descriptor import template_make as tm
from template_descriptor.cli import main
from template_descriptor.errors import TemplateError
from template_descriptor.io import load_mesh
from template_descriptor.mesh import (
    Mesh,
    area_moments,
    connected_components,
    is_closed_manifold,
    normalize,
    sphere_mesh,
)
from template_descriptor.template import Template, bundled_template_dir
from template_descriptor.template_make import (
    make_template,
    parse_rotation,
    retry_plan,
    rotation_matrix,
    save_template,
    template_problems,
)

BUNDLED = ["sphere", "plier", "fourleg", "teddy", "fish", "hand"]
SAMPLE = Path(tm.__file__).resolve().parent / "sample"


@pytest.fixture(scope="module")
def bundled() -> dict[str, Template]:
    return {name: Template.load(name) for name in BUNDLED}


@pytest.fixture(scope="module")
def sample_model() -> Mesh:
    """A small benchmark-like model shipped with the package (a hand, about 1,000 vertices)."""
    path = SAMPLE / "181.off"
    assert path.is_file(), f"bundled sample model {path} is missing: it is part of the package"
    return load_mesh(path)


@pytest.fixture(scope="module")
def made(sample_model) -> tuple[Mesh, dict]:
    return make_template(SAMPLE / "181.off", vertices=500, name="hand_small")


# ------------------------------------------------------------ bundled set


def test_bundled_names():
    names = {t["name"] for t in Template.available()}
    assert set(BUNDLED) <= names
    for t in Template.available():
        if t["name"] in BUNDLED:
            assert Path(t["path"]).parent == bundled_template_dir()
            assert t["source"]


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_is_closed_manifold_single_component(bundled, name):
    T = bundled[name]
    assert is_closed_manifold(T.faces)
    labels = connected_components(T.faces, T.n_vertices)
    assert np.unique(labels).size == 1
    assert 400 <= T.n_vertices <= 600
    if name == "sphere":
        assert T.n_vertices == 500
    assert template_problems(T.vertices, T.faces, 400, 600) == []


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_spectrum(bundled, name):
    T = bundled[name]
    assert T.eigenvalues.shape == (20,) and T.eigenvalues[1] > 1e-3, "λ_2 > 0 on a connected surface"
    assert_harmonic_basis(T.vertices, T.faces, T.eigenvalues, T.eigenvectors, T.areas)


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_files_are_normalized_and_recorded(name):
    off = bundled_template_dir() / f"{name}.off"
    S = load_mesh(off)
    A, c, C = area_moments(S.V, S.F)
    np.testing.assert_allclose(c, 0.0, atol=1e-9)
    assert np.trace(C) + c @ c == pytest.approx(1.0, rel=1e-9)  # unit variance
    if name == "sphere":  # degenerate variances: normalize() keeps the coordinate axes
        np.testing.assert_allclose(np.linalg.eigvalsh(C), 1.0 / 3.0, rtol=1e-3)
    else:
        np.testing.assert_allclose(C - np.diag(np.diag(C)), 0.0, atol=1e-9)  # PCA axes
        assert np.all(np.diff(np.diag(C)) <= 1e-12)  # x, y, z by decreasing variance
    info = json.loads(off.with_suffix(".json").read_text())
    assert info["name"] == name
    assert info["achieved_vertices"] == S.n_vertices and info["achieved_faces"] == S.n_faces
    assert info["normalized"] is True and info["rotation"] is None
    assert set(info["tool_versions"]) >= {"python", "numpy", "fast-simplification", "libigl", "template-descriptor"}
    if name != "sphere":
        assert info["target_vertices"] == 500
        assert len(info["source_sha256"]) == 64
        assert info["attempts"][-1]["problems"] == []


@pytest.mark.parametrize("name", [n for n in BUNDLED if n != "sphere"])
def test_bundled_source_checksums(watertight, name):
    info = json.loads((bundled_template_dir() / f"{name}.json").read_text())
    src = benchmark_model(watertight, info["source_id"])
    assert tm.file_sha256(src) == info["source_sha256"]


def test_sphere_spectrum_groups(bundled):
    """Degrees l = 0..3 come in groups of 1, 3, 5, 7 near l (l + 1) / r^2."""
    T = bundled["sphere"]
    r = float(np.linalg.norm(T.vertices, axis=1).mean())
    lam = T.eigenvalues[:16]
    bounds = [(0, 1, 0), (1, 4, 1), (4, 9, 2), (9, 16, 3)]
    for a, b, l in bounds:
        expected = l * (l + 1) / r**2
        np.testing.assert_allclose(lam[a:b], expected, rtol=0.03, atol=1e-8)
    # the three largest gaps in λ_1..λ_16 fall exactly between the groups
    gaps = np.argsort(np.diff(lam))[-3:]
    assert sorted(gaps + 1) == [1, 4, 9]
    # within a group the spread is far smaller than the distance to the next group
    for a, b, _ in bounds[1:]:
        assert np.ptp(lam[a:b]) < 0.05 * (lam[b] - lam[b - 1] if b < 16 else lam[a])


def test_sphere_file_is_reproduced():
    S = normalize(sphere_mesh(500))
    B = load_mesh(bundled_template_dir() / "sphere.off")
    np.testing.assert_array_equal(S.F, B.F)
    np.testing.assert_allclose(S.V, B.V, atol=1e-12)


def test_load_by_name_and_by_path(tmp_path):
    hand = Template.load("hand")
    assert hand.name == "hand" and hand.n_vertices == 500
    p = tmp_path / "ball.off"
    from template_descriptor.io import save_mesh

    save_mesh(p, sphere_mesh(300))
    ball = Template.load(p)
    assert ball.n_vertices == 300


# ----------------------------------------------------------- make_template


def test_make_template_from_small_model(made, sample_model, tmp_path):
    T, info = made
    assert template_problems(T.V, T.F, 400, 600) == []
    assert info["achieved_vertices"] == T.n_vertices
    assert info["source"] == "181.off"
    assert info["source_sha256"] == tm.file_sha256(SAMPLE / "181.off")
    assert info["source_vertices"] == sample_model.n_vertices
    assert info["target_vertices"] == 500 and info["accepted_vertices"] == [400, 600]
    assert info["rotation"] is None and info["normalized"] is True
    assert info["min_distance_to_origin"] == pytest.approx(np.linalg.norm(T.V, axis=1).min())
    # normalized like the models: normalize() is idempotent on it
    np.testing.assert_allclose(normalize(T).V, T.V, atol=1e-10)

    off = save_template(tmp_path, T, info)
    assert off == tmp_path / "hand_small.off"
    record = json.loads(off.with_suffix(".json").read_text())
    assert record["name"] == "hand_small" and record["source_sha256"] == info["source_sha256"]
    assert record["tool_versions"]["fast-simplification"]
    loaded = Template.load(off)
    assert loaded.n_vertices == T.n_vertices and loaded.info["source"] == "181.off"
    np.testing.assert_allclose(loaded.vertices, T.V, atol=1e-9)


def test_make_template_other_size(sample_model):
    T, info = make_template(sample_model, vertices=300, name="h300")
    assert 240 <= T.n_vertices <= 360 and is_closed_manifold(T.F)
    assert info["source_sha256"] is None and len(info["source_geometry_sha256"]) == 64


def test_rotation_is_applied_after_normalization(made, sample_model):
    T0, _ = made
    T1, info = make_template(SAMPLE / "181.off", vertices=500, name="hand_small", rotate="z:90")
    Q = rotation_matrix("z:90")
    np.testing.assert_allclose(T1.V, T0.V @ Q.T, atol=1e-12)
    assert info["rotation"] == "z:90"
    np.testing.assert_allclose(info["rotation_matrix"], Q)
    # the pose moved the largest-variance axis from x to y ...
    var = np.diag(area_moments(T1.V, T1.F)[2])
    assert np.argmax(var) == 1
    # ... and normalizing again undoes exactly the rotation
    np.testing.assert_allclose(normalize(T1).V, T0.V, atol=1e-9)


def test_rotated_template_keeps_its_pose_when_loaded(tmp_path):
    T1, info = make_template(SAMPLE / "181.off", vertices=500, name="hand_rot", rotate="z:90")
    off = save_template(tmp_path, T1, info)
    np.testing.assert_allclose(Template.load(off).vertices, T1.V, atol=1e-9)


def test_parse_rotation():
    assert parse_rotation(None) == [] and parse_rotation("") == []
    assert parse_rotation("X:90, z:-30.5") == [("x", 90.0), ("z", -30.5)]
    for bad in ["q:90", "x90", "x:", "x:ninety", "x:90;y:3"]:
        with pytest.raises(TemplateError, match="AXIS:DEGREES"):
            parse_rotation(bad)
    Q = rotation_matrix("x:90,z:-30")
    assert np.linalg.det(Q) == pytest.approx(1.0)
    np.testing.assert_allclose(Q @ Q.T, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(Q, rotation_matrix("z:-30") @ rotation_matrix("x:90"), atol=1e-15)
    np.testing.assert_allclose(rotation_matrix("x:90") @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(rotation_matrix("y:90") @ [0, 0, 1], [1, 0, 0], atol=1e-15)


def test_retry_plan_is_deterministic_and_bounded():
    plan = retry_plan(500, 400, 600)
    assert plan == retry_plan(500, 400, 600)
    assert plan[0] == {"target_vertices": 500, "agg": 7.0, "jitter": False}
    assert all(400 <= a["target_vertices"] <= 600 for a in plan)
    assert [a["jitter"] for a in plan] == sorted(a["jitter"] for a in plan)  # unperturbed round first
    assert len({(a["target_vertices"], a["agg"], a["jitter"]) for a in plan}) == len(plan)
    assert {a["target_vertices"] for a in retry_plan(500, 495, 505)} <= set(range(495, 506))


def test_retry_after_a_bad_decimation(monkeypatch, sample_model):
    real = tm.decimate
    calls = []

    def flaky(V, F, target_faces, *, agg=7.0):
        Vd, Fd = real(V, F, target_faces, agg=agg)
        calls.append((target_faces, agg))
        if len(calls) == 1:
            Fd = np.concatenate([Fd, Fd[:1, ::-1]])  # a duplicated face pair (cf. 201.off)
        return Vd, Fd

    monkeypatch.setattr(tm, "decimate", flaky)
    T, info = make_template(sample_model, vertices=500, name="retried")
    assert len(info["attempts"]) == 2
    first, second = info["attempts"]
    assert "1 duplicate faces" in first["problems"]
    assert (second["target_vertices"], second["agg"]) == (500, 5.0)  # the plan's second step
    assert second["problems"] == [] and is_closed_manifold(T.F)
    assert info["decimation"]["agg"] == 5.0


def test_fails_clearly_when_every_attempt_fails(monkeypatch, sample_model):
    real = tm.decimate

    def broken(V, F, target_faces, *, agg=7.0):
        Vd, Fd = real(V, F, target_faces, agg=agg)
        return Vd, Fd[1:]  # always a hole

    monkeypatch.setattr(tm, "decimate", broken)
    with pytest.raises(TemplateError) as err:
        make_template(sample_model, vertices=500, name="never", offsets=(0, 1), aggressiveness=(7.0,))
    msg = str(err.value)
    assert "4 decimations" in msg and "3 boundary edges" in msg and "500–501 vertices" in msg


def test_rejects_unusable_sources(sample_model):
    open_mesh = Mesh(sample_model.V, sample_model.F[1:], name="holey")
    with pytest.raises(TemplateError, match="boundary edges"):
        make_template(open_mesh)
    with pytest.raises(TemplateError, match="fewer than"):
        make_template(sphere_mesh(100), vertices=500)
    with pytest.raises(TemplateError, match="file name"):
        make_template(sample_model, name="../evil")
    two = Mesh(np.vstack([sphere_mesh(600).V, sphere_mesh(600).V + 3.0]),
               np.vstack([sphere_mesh(600).F, sphere_mesh(600).F + 600]), name="two")
    with pytest.raises(TemplateError, match="2 connected components"):
        make_template(two)


def test_small_source_is_used_as_is():
    T, info = make_template(sphere_mesh(450), vertices=500, name="ball")
    assert T.n_vertices == 450 and info["attempts"][0]["note"].startswith("source already")


def test_plier_201_needs_the_retry(watertight):
    """docs/DESIGN.md: fast-simplification leaves a duplicated face pair on 201.off near 1,000 faces."""
    T, info = make_template(benchmark_model(watertight, 201), vertices=500, name="plier")
    assert info["attempts"][0]["problems"], "the default decimation of 201.off was expected to be defective"
    assert info["attempts"][-1]["problems"] == [] and template_problems(T.V, T.F, 400, 600) == []
    bundled = load_mesh(bundled_template_dir() / "plier.off")
    np.testing.assert_allclose(T.V, bundled.V, atol=1e-9)  # the bundled file is reproduced


# -------------------------------------------------------------------- CLI


def test_cli_template_make_and_list(tmp_path, capsys):
    rc = main(["template", "make", str(SAMPLE / "181.off"), "--vertices", "500", "--name", "mine",
               "--out", str(tmp_path), "--rotate", "x:90"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "mine.off" in out and "500 vertices" in out
    info = json.loads((tmp_path / "mine.json").read_text())
    assert info["rotation"] == "x:90" and info["source"] == "181.off"
    assert is_closed_manifold(load_mesh(tmp_path / "mine.off").F)

    assert main(["template", "list"]) == 0
    table = capsys.readouterr().out
    for name in BUNDLED:
        assert any(line.split()[0] == name and " 500" in line for line in table.splitlines()[2:])


def test_cli_template_list_eigenvalues(capsys):
    assert main(["template", "list", "--eigenvalues", "3"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[-3:] == ["lambda_1", "lambda_2", "lambda_3"]
    sphere = next(line for line in lines if line.startswith("sphere"))
    assert float(sphere.split()[-1]) == pytest.approx(2.0, rel=0.03)


def test_cli_errors(tmp_path, capsys):
    assert main(["template", "make", str(SAMPLE / "181.off"), "--rotate", "w:3", "--out", str(tmp_path)]) == 2
    assert "error:" in capsys.readouterr().err
    assert main(["template", "show", "no-such-template"]) == 2
    err = capsys.readouterr().err
    assert "error:" in err and "hand" in err  # lists the bundled names
    assert main(["template", "make", str(tmp_path / "missing.off"), "--out", str(tmp_path)]) == 2
    assert "no such file" in capsys.readouterr().err


def test_cli_template_show_text(capsys):
    assert main(["template", "show", "sphere", "--n-harmonics", "4"]) == 0
    out = capsys.readouterr().out
    assert "500 vertices" in out and "defects: none" in out
    lam = [float(x) for x in next(line for line in out.splitlines() if line.startswith("lambda")).split()[1:]]
    assert len(lam) == 4 and lam[0] == 0.0 and lam[1] == pytest.approx(2.0, rel=0.03)


def test_open_template_advice_does_not_offer_other_mappings():
    """A template needs a closed surface for its basis whatever the mapping: no 'use shepard' advice."""
    from template_descriptor import Mesh, Template
    from template_descriptor.errors import TemplateError
    from template_descriptor.mesh import sphere_mesh

    S = sphere_mesh(200)
    with pytest.raises(TemplateError, match="boundary edges") as info:
        Template(Mesh(S.vertices, S.faces[1:]), "open")
    assert "shepard" not in str(info.value) and "closed model" in str(info.value)
