"""Stored template bases: loaded, not recomputed; checked; the same harmonics as a fresh solve; guarded by the index."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import subspace_angles

from template_descriptor import harmonics
from template_descriptor.basis import Basis, basis_checksum, basis_path, load_basis, save_basis
from template_descriptor.cli import main
from template_descriptor.errors import IndexMismatchError, TemplateError
from template_descriptor.index import ShapeIndex
from template_descriptor.io import load_mesh, save_mesh
from template_descriptor.template import Template, bundled_template_dir

BUNDLED = [t["name"] for t in Template.available()]
SAMPLE = Path(__file__).resolve().parents[1] / "template_descriptor" / "sample"


@pytest.fixture
def no_eigensolver(monkeypatch):
    """Any call of the eigensolver (sparse or dense) fails the test."""

    def refuse(*a, **k):
        raise AssertionError("the eigensolver was called")

    monkeypatch.setattr(harmonics, "eigsh", refuse)
    monkeypatch.setattr(harmonics, "manifold_harmonics", refuse)
    monkeypatch.setattr("scipy.linalg.eigh", refuse)


@pytest.fixture
def sphere_copy(tmp_path) -> Path:
    """The bundled sphere's three files in a folder of their own."""
    src = bundled_template_dir()
    for suffix in (".off", ".json", ".basis.npz"):
        shutil.copy(src / f"sphere{suffix}", tmp_path / f"sphere{suffix}")
    return tmp_path / "sphere.off"


def test_every_bundled_template_has_a_basis_file():
    assert BUNDLED == ["fish", "fourleg", "hand", "plier", "sphere", "teddy"]
    for name in BUNDLED:
        assert basis_path(bundled_template_dir() / f"{name}.off").is_file(), name


def test_loading_a_bundled_template_does_not_call_the_eigensolver(no_eigensolver):
    from template_descriptor import TemplateDescriptor

    for name in BUNDLED:
        T = Template.load(name)
        assert T.basis.stored and T.eigenvectors.shape == (T.n_vertices, 20) and T.scale > 0
    ident = TemplateDescriptor(templates=BUNDLED).identity()  # every template's fingerprint and basis checksum
    assert len(ident["template_bases"]) == len(BUNDLED)
    assert Template.load("sphere", n_harmonics=8).eigenvectors.shape == (500, 8)  # a prefix, still no solve


def _clusters(lam: np.ndarray, rel: float = 1e-2) -> list[np.ndarray]:
    """Runs of consecutive eigenvalues closer than ``rel`` (relative): numerically one eigenspace."""
    out, start = [], 0
    for i in range(1, lam.size + 1):
        if i == lam.size or lam[i] - lam[i - 1] > rel * max(lam[i], 1e-12):
            out.append(np.arange(start, i))
            start = i
    return out


@pytest.mark.parametrize("name", BUNDLED)
def test_stored_basis_is_a_fresh_solve_up_to_sign_and_rotation(name):
    """Each stored eigenspace is spanned by a fresh solve's; the fresh one runs 12 further to cover a cut one.

    On the sphere, N = 20 keeps 4 of the 9 nearly equal degree-4 functions; a fresh solve may turn them within
    their eigenspace or flip signs, so the check is by principal angles (in the R inner product), not by values.
    """
    T = Template.load(name)
    stored = T.basis
    fresh = Basis.compute(T.vertices, T.faces, stored.n_harmonics + 12)
    np.testing.assert_allclose(fresh.eigenvalues[:20], stored.eigenvalues, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(fresh.areas, stored.areas)
    w = np.sqrt(stored.areas)[:, None]
    for idx in _clusters(stored.eigenvalues):
        lo, hi = stored.eigenvalues[idx[0]], stored.eigenvalues[idx[-1]]
        near = np.flatnonzero((fresh.eigenvalues >= lo * (1 - 1e-2) - 1e-12) & (fresh.eigenvalues <= hi * (1 + 1e-2)))
        assert near.size >= idx.size
        theta = subspace_angles(w * fresh.eigenvectors[:, near], w * stored.eigenvectors[:, idx])
        assert theta.max() < 1e-6, (name, idx.tolist(), theta.max())


def test_stored_basis_round_trips_bit_for_bit(tmp_path):
    T = Template.load("hand", stored_basis=False)
    path = save_basis(tmp_path / "hand.basis.npz", T.basis)
    with np.load(path, allow_pickle=False) as z:  # pickle-free
        assert str(z["format"]) == "template-descriptor-basis"
    b = load_basis(path, T.vertices, T.faces)
    assert b.stored and b.checksum == T.basis.checksum
    for a in ("vertices", "faces", "eigenvalues", "eigenvectors", "areas"):
        assert getattr(b, a).tobytes() == getattr(T.basis, a).tobytes(), a


def test_prefix_of_a_stored_basis_has_its_own_checksum():
    full, eight = Template.load("sphere").basis, Template.load("sphere", n_harmonics=8).basis
    np.testing.assert_array_equal(eight.eigenvectors, full.eigenvectors[:, :8])
    assert eight.checksum != full.checksum and eight.stored


def test_more_harmonics_than_stored_are_computed_with_a_warning(caplog):
    T = Template.load("sphere", n_harmonics=25)
    with caplog.at_level("WARNING"):
        assert T.eigenvectors.shape == (500, 25)
    assert not T.basis.stored and "holds 20 harmonics, 25 were asked for" in caplog.text


def test_a_damaged_basis_file_is_refused(sphere_copy):
    p = basis_path(sphere_copy)
    with np.load(p, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    d["eigenvectors"] = d["eigenvectors"].copy()
    d["eigenvectors"][3, 5] *= 1 + 1e-12  # one value, one part in 10¹²: the checksum no longer matches
    np.savez(p, **d)
    with pytest.raises(TemplateError, match="does not match its checksum"):
        Template.load(sphere_copy)
    p.write_bytes(b"not a zip file")
    with pytest.raises(TemplateError, match="unreadable template basis"):
        Template.load(sphere_copy)


def test_a_basis_of_another_mesh_is_refused(sphere_copy):
    M = load_mesh(sphere_copy)
    V = M.V.copy()
    V[7] *= 1.01
    save_mesh(sphere_copy, M.copy_with(vertices=V))
    with pytest.raises(TemplateError, match="other vertices"):
        Template.load(sphere_copy)
    with pytest.raises(TemplateError, match="template basis"):  # the message says how to make it again
        Template.load(sphere_copy)
    assert Template.load(sphere_copy, stored_basis=False).n_vertices == 500


def test_cli_template_basis_writes_what_load_uses(tmp_path, capsys):
    from template_descriptor.mesh import sphere_mesh

    off = save_mesh(tmp_path / "ball.off", sphere_mesh(200))
    assert main(["template", "basis", str(off), "--n-harmonics", "12"]) == 0
    assert "12 harmonics" in capsys.readouterr().out
    T = Template.load(off, n_harmonics=12)
    assert T.basis.stored
    fresh = Basis.compute(T.vertices, T.faces, 12)
    np.testing.assert_allclose(fresh.eigenvalues, T.eigenvalues, rtol=1e-9, atol=1e-12)


def test_checksum_hashes_bytes():
    b = Template.load("fish").basis
    assert b.checksum == basis_checksum(b.vertices, b.faces, b.eigenvalues, b.eigenvectors, b.areas)[:16]
    flipped = b.eigenvectors.copy()
    flipped[:, 4] *= -1  # a sign flip: the same eigenspace, other coefficients
    assert basis_checksum(b.vertices, b.faces, b.eigenvalues, flipped, b.areas)[:16] != b.checksum


def test_index_records_the_bases_and_refuses_others(sphere_copy, tmp_path, capsys):
    """A query or an `index add` expanded in another basis (here: one sign flipped) is refused, with the reason."""
    out = tmp_path / "ball.index"
    models = [str(SAMPLE / f"{i}.off") for i in (1, 2, 21, 22)]
    assert main(["index", "build", *models[:3], "--out", str(out), "-t", str(sphere_copy), "--no-cache",
                 "--quiet"]) == 0
    checksum = Template.load(sphere_copy).basis.checksum
    assert main(["index", "info", str(out)]) == 0
    assert checksum in capsys.readouterr().out
    assert json.loads((out / "index.json").read_text())["identity"]["template_bases"] == [checksum]

    b = load_basis(basis_path(sphere_copy))
    phi = b.eigenvectors.copy()
    phi[:, 4] *= -1
    save_basis(basis_path(sphere_copy), Basis(b.vertices, b.faces, b.eigenvalues, phi, b.areas))
    with pytest.raises(IndexMismatchError, match="harmonic bases differ"):
        ShapeIndex.load(out).check_templates()
    for argv in (["query", models[3], "--index", str(out)], ["index", "add", str(out), models[3], "--no-cache"]):
        assert main(argv) == 2
        assert "harmonic bases differ" in capsys.readouterr().err
