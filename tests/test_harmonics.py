"""Manifold harmonics: known spectra, orthonormality, sign rule, expansion."""

from __future__ import annotations

import numpy as np
import pytest

import template_descriptor.harmonics as harmonics
from conftest import assert_harmonic_basis
from template_descriptor.basis import Basis
from template_descriptor.harmonics import expand, laplacian, manifold_harmonics, reconstruct
from template_descriptor.mesh import Mesh, normalize, sphere_mesh
from template_descriptor.template import Template


@pytest.fixture(scope="module")
def sphere():
    return sphere_mesh(1000)


def test_laplacian_properties(sphere):
    M, R = laplacian(sphere.V, sphere.F)
    assert abs(M - M.T).max() < 1e-12
    np.testing.assert_allclose(M @ np.ones(sphere.n_vertices), 0, atol=1e-10)
    assert R.sum() == pytest.approx(sphere.area, rel=1e-12)


def test_sphere_spectrum_multiplicities(sphere):
    """Eigenvalues of the unit sphere: l(l+1) with multiplicity 2l+1 (1, 3, 5, 7)."""
    lam, phi, R = manifold_harmonics(sphere.V, sphere.F, n_harmonics=16)
    expected = np.repeat([0, 2, 6, 12], [1, 3, 5, 7]).astype(float)
    np.testing.assert_allclose(lam, expected, rtol=0.01, atol=1e-9)
    # the groups are separated: within-group spread far below the gaps
    for l in range(1, 4):
        g = lam[l * l:(l + 1) ** 2]
        assert g.max() - g.min() < 0.02 * l * (l + 1)


@pytest.fixture(scope="module")
def ellipsoid() -> Mesh:
    """Three different axes: a spectrum without multiple eigenvalues, so eigenvectors are unique up to sign."""
    S = sphere_mesh(300)
    return normalize(Mesh(S.V * [1.0, 1.3, 1.7], S.F))


def test_basis_solves_the_eigenproblem(sphere):
    """Every column, φ_1 included, is an R-orthonormal eigenvector of M φ = λ R φ, in order."""
    lam, phi, R = manifold_harmonics(sphere.V, sphere.F, n_harmonics=20)
    assert_harmonic_basis(sphere.V, sphere.F, lam, phi, R)


def test_solver_finds_the_constant_that_replaces_phi1(sphere, monkeypatch):
    """φ_1 = 1/sqrt(area) is written over the solver's first vector: that vector must be the constant already
    (else the overwrite hides a wrong solve), and the re-orthonormalized φ_2..φ_N stay the solver's vectors."""
    raw: dict = {}
    monkeypatch.setattr(harmonics, "eigsh", _spy(raw))
    lam, phi, R = manifold_harmonics(sphere.V, sphere.F, n_harmonics=12)
    order = np.argsort(raw["lam"], kind="stable")
    lam_raw, phi_raw = raw["lam"][order], raw["phi"][:, order]
    assert abs(lam_raw[0]) < 1e-10 * lam_raw[-1]
    c = phi_raw[:, 0] * np.sqrt(R.sum())  # a constant ±1 if the solver's φ_1 is the R-normalized constant
    np.testing.assert_allclose(c, np.sign(c[0]), atol=1e-8)
    np.testing.assert_allclose(lam[1:], lam_raw[1:], rtol=1e-12)
    overlap = np.abs(np.sum(phi * (R[:, None] * phi_raw), axis=0))  # |<φ_j, φ_j^raw>_R|, 1 for the same vector
    np.testing.assert_allclose(overlap, 1.0, atol=1e-8)


def _spy(store: dict):
    """scipy's eigsh, keeping a copy of what it returned (manifold_harmonics overwrites φ_1 afterwards)."""
    from scipy.sparse.linalg import eigsh

    def spy(*args, **kw):
        lam, phi = eigsh(*args, **kw)
        store["lam"], store["phi"] = lam.copy(), phi.copy()
        return lam, phi

    return spy


def test_eigsh_matches_dense(ellipsoid):
    S = ellipsoid
    l1, p1, R = manifold_harmonics(S.V, S.F, n_harmonics=10, method="eigsh")
    l2, p2, _ = manifold_harmonics(S.V, S.F, n_harmonics=10, method="dense")
    assert_harmonic_basis(S.V, S.F, l1, p1, R)
    assert_harmonic_basis(S.V, S.F, l2, p2, R)
    np.testing.assert_allclose(l1, l2, rtol=1e-9, atol=1e-10)
    gaps = np.diff(l1) / l1[-1]
    assert gaps.min() > 1e-3, f"the test mesh needs simple eigenvalues, relative gaps {gaps}"
    # simple eigenvalues: each eigenvector is unique up to sign, and the sign rule fixes the sign
    np.testing.assert_allclose(p1, p2, atol=1e-9)


# ---------------------------------------- the checks above can fail: feed them wrong bases


def _mutations(lam, phi, R):
    """Wrong bases, each breaking one property: name -> (λ, φ)."""
    area = R.sum()
    ramp = phi[:, 0] * (1 + 1e-3 * np.arange(phi.shape[0]) / phi.shape[0])  # φ_1 no longer constant
    c, s = np.cos(0.3), np.sin(0.3)
    mixed = phi.copy()  # φ_2 (λ = 2) and φ_5 (λ = 6) rotated into each other: still R-orthonormal, not eigenvectors
    mixed[:, 1], mixed[:, 4] = c * phi[:, 1] + s * phi[:, 4], -s * phi[:, 1] + c * phi[:, 4]
    swapped = phi.copy()
    swapped[:, [2, 7]] = phi[:, [7, 2]]
    return {
        "phi1 not constant": (lam, np.column_stack([ramp / np.sqrt(ramp @ (R * ramp)), phi[:, 1:]])),
        "phi1 = 1/area": (lam, np.column_stack([np.full_like(R, 1 / area), phi[:, 1:]])),
        "phi1 negated": (lam, np.column_stack([-phi[:, 0], phi[:, 1:]])),
        "eigenvectors mixed": (lam, mixed),
        "eigenvectors swapped": (lam, swapped),
        "eigenvalue off": (lam * np.r_[np.ones(lam.size - 1), 1.01], phi),  # λ_N 1 % too large, still sorted
        "eigenvalues unsorted": (np.r_[lam[0], lam[:0:-1]], phi),
    }


@pytest.mark.parametrize("mutation", ["phi1 not constant", "phi1 = 1/area", "phi1 negated", "eigenvectors mixed",
                                      "eigenvectors swapped", "eigenvalue off", "eigenvalues unsorted"])
def test_basis_check_catches_a_corrupted_template(mutation, monkeypatch):
    """Mutation test: a Template whose basis is corrupted must fail the check the basis tests rely on."""
    T = Template(sphere_mesh(300), "mutant", n_harmonics=10)
    lam, phi, R = T.eigenvalues, T.eigenvectors, T.areas
    assert_harmonic_basis(T.vertices, T.faces, lam, phi, R)  # the real basis passes
    bad_lam, bad_phi = _mutations(lam, phi, R)[mutation]
    b = T.basis  # what a broken solver would have cached:
    monkeypatch.setitem(T.__dict__, "basis", Basis(b.vertices, b.faces, bad_lam, bad_phi, R))
    with pytest.raises(AssertionError):
        assert_harmonic_basis(T.vertices, T.faces, T.eigenvalues, T.eigenvectors, T.areas)


def test_sign_rule_is_reproducible(sphere):
    _, p1, _ = manifold_harmonics(sphere.V, sphere.F, n_harmonics=12)
    _, p2, _ = manifold_harmonics(sphere.V, sphere.F, n_harmonics=12)
    np.testing.assert_array_equal(p1, p2)
    for j in range(12):
        a = np.abs(p1[:, j])
        k = np.flatnonzero(a >= a.max() * (1 - 1e-8))[0]  # first of the (nearly) largest entries
        assert p1[k, j] > 0


def test_expansion_reconstructs_basis_functions(sphere):
    lam, phi, R = manifold_harmonics(sphere.V, sphere.F, n_harmonics=10)
    g = 2.0 * phi[:, 0] - 0.5 * phi[:, 3] + phi[:, 7]
    c = expand(g, phi, R)
    np.testing.assert_allclose(c, [2, 0, 0, -0.5, 0, 0, 0, 1, 0, 0], atol=1e-10)
    np.testing.assert_allclose(reconstruct(c, phi), g, atol=1e-10)


def test_bad_N(sphere):
    with pytest.raises(ValueError, match="n_harmonics must be"):
        manifold_harmonics(sphere.V, sphere.F, n_harmonics=0)
