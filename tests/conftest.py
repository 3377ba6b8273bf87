"""Shared fixtures and checks: benchmark data location (tests needing it skip when it is absent), basis checks."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")  # before anything can import pyvista

from template_descriptor.datasets import watertight_root  # noqa: E402
from template_descriptor.errors import MeshFormatError  # noqa: E402


@pytest.fixture(scope="session")
def watertight() -> Path:
    """The Watertight benchmark folder, found by the package's resolver (``$TEMPLATE_DESCRIPTOR_DATA`` or
    ``../shared/data/watertight``); tests that need it skip when it is absent (it is not part of the package)."""
    try:
        root = watertight_root()
    except MeshFormatError as exc:
        pytest.skip(str(exc))
    if not (root / "off").is_dir():
        pytest.skip(f"benchmark data not found: {root} holds no off/ folder")
    return root


def benchmark_model(watertight: Path, i: int) -> Path:
    return watertight / "off" / f"{i}.off"


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory, monkeypatch):
    """Keep the CLI's default descriptor cache out of the user's home during tests."""
    monkeypatch.setenv("TEMPLATE_DESCRIPTOR_CACHE", str(tmp_path_factory.getbasetemp() / "td-cache"))


def assert_harmonic_basis(V, F, lam, phi, R, *, rtol: float = 1e-8, orth_atol: float = 1e-10) -> None:
    """Fail unless (λ, φ, R) is a manifold-harmonic basis of the closed, connected mesh (V, F).

    Checks, each with a message naming what broke: R are the mesh's Voronoi point areas; λ_1 = 0 ≤ λ_2 ≤ … (λ_2 > 0
    on a connected surface); φ is R-orthonormal (φᵀ R φ = I); every column solves M φ_j = λ_j R φ_j, the residual
    relative to |M φ| + |λ R φ|; φ_1 is the positive constant 1 / sqrt(area).
    """
    from template_descriptor.harmonics import laplacian

    M, R_mesh = laplacian(V, F)
    n, N = phi.shape
    assert lam.shape == (N,) and R.shape == (n,) == R_mesh.shape, "shapes of λ, φ, R disagree"
    np.testing.assert_allclose(R, R_mesh, rtol=1e-12, err_msg="R are not the mesh's Voronoi point areas")
    assert np.all(np.diff(lam) >= 0), f"eigenvalues are not sorted: {lam}"
    assert abs(lam[0]) <= 1e-10 * max(1.0, abs(lam[-1])), f"λ_1 = {lam[0]} is not 0"
    assert N < 2 or lam[1] > 1e-6 * max(1.0, lam[-1]), f"λ_2 = {lam[1]}: not positive on a connected surface"
    G = phi.T @ (R[:, None] * phi)
    np.testing.assert_allclose(G, np.eye(N), atol=orth_atol, err_msg="φ is not R-orthonormal (φᵀ R φ ≠ I)")
    Mphi, lRphi = M @ phi, (R[:, None] * phi) * lam
    resid = np.abs(Mphi - lRphi).max(axis=0) / (np.abs(Mphi).max() + np.abs(lRphi).max())
    bad = np.flatnonzero(resid > rtol)
    assert bad.size == 0, f"columns {bad.tolist()} do not solve M φ = λ R φ (relative residuals {resid[bad]})"
    np.testing.assert_allclose(phi[:, 0], 1.0 / np.sqrt(R.sum()), rtol=1e-12,
                               err_msg="φ_1 is not the positive constant 1 / sqrt(area)")
