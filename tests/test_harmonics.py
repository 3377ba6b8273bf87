"""Manifold harmonics: known spectra, orthonormality, sign rule, expansion."""

from __future__ import annotations

import numpy as np
import pytest

from template_descriptor.harmonics import expand, laplacian, manifold_harmonics, reconstruct
from template_descriptor.mesh import normalize, sphere_mesh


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
    lam, phi, R = manifold_harmonics(sphere.V, sphere.F, N=16)
    expected = np.repeat([0, 2, 6, 12], [1, 3, 5, 7]).astype(float)
    np.testing.assert_allclose(lam, expected, rtol=0.01, atol=1e-9)
    # the groups are separated: within-group spread far below the gaps
    for l in range(1, 4):
        g = lam[l * l:(l + 1) ** 2]
        assert g.max() - g.min() < 0.02 * l * (l + 1)


def test_r_orthonormal_and_sorted(sphere):
    lam, phi, R = manifold_harmonics(sphere.V, sphere.F, N=20)
    np.testing.assert_allclose(phi.T @ (R[:, None] * phi), np.eye(20), atol=1e-10)
    assert lam[0] == 0 and np.all(np.diff(lam) >= 0)
    np.testing.assert_allclose(phi[:, 0], 1 / np.sqrt(R.sum()))


def test_eigsh_matches_dense():
    S = normalize(sphere_mesh(300))
    l1, p1, R = manifold_harmonics(S.V, S.F, N=10, method="eigsh")
    l2, p2, _ = manifold_harmonics(S.V, S.F, N=10, method="dense")
    np.testing.assert_allclose(l1, l2, rtol=1e-9, atol=1e-10)
    # eigenvectors of a non-degenerate eigenvalue agree, sign rule included
    np.testing.assert_allclose(p1[:, 0], p2[:, 0], atol=1e-12)


def test_sign_rule_is_reproducible(sphere):
    _, p1, _ = manifold_harmonics(sphere.V, sphere.F, N=12)
    _, p2, _ = manifold_harmonics(sphere.V, sphere.F, N=12)
    np.testing.assert_array_equal(p1, p2)
    for j in range(12):
        a = np.abs(p1[:, j])
        k = np.flatnonzero(a >= a.max() * (1 - 1e-8))[0]  # first of the (nearly) largest entries
        assert p1[k, j] > 0


def test_expansion_reconstructs_basis_functions(sphere):
    lam, phi, R = manifold_harmonics(sphere.V, sphere.F, N=10)
    g = 2.0 * phi[:, 0] - 0.5 * phi[:, 3] + phi[:, 7]
    c = expand(g, phi, R)
    np.testing.assert_allclose(c, [2, 0, 0, -0.5, 0, 0, 0, 1, 0, 0], atol=1e-10)
    np.testing.assert_allclose(reconstruct(c, phi), g, atol=1e-10)


def test_bad_N(sphere):
    with pytest.raises(ValueError, match="N must be"):
        manifold_harmonics(sphere.V, sphere.F, N=0)
