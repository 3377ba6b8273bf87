"""Signal processing on the template: the discrete Laplace–Beltrami operator and its eigenbasis.

The paper (§2.3) uses the Laplacian of Meyer, Desbrun, Schröder, Barr 2002:
cotangent weights m_ij and Voronoi point areas r_i, L = R⁻¹ M.  L is similar to
the symmetric K = R^-1/2 M R^-1/2, so we solve the equivalent symmetric
generalized problem M φ = λ R φ with scipy's shift-invert Lanczos (``eigsh``).
Its eigenvectors are R-orthonormal, φ_iᵀ R φ_j = δ_ij, and a mesh function g
expands as g = Σ c_i φ_i with c_i = gᵀ R φ_i.
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh

from .errors import MeshError, ParameterError

log = logging.getLogger(__name__)

__all__ = ["laplacian", "manifold_harmonics", "fix_signs", "expand", "reconstruct"]


def laplacian(V: np.ndarray, F: np.ndarray) -> tuple[sp.csc_matrix, np.ndarray]:
    """Cotangent stiffness matrix M and Voronoi point areas R (libigl).

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    M : (n, n) scipy.sparse.csc_matrix
        Symmetric positive semidefinite: M_ij = -m_ij for adjacent i ≠ j
        (m_ij = (cot α_ij + cot β_ij) / 2), M_ii = Σ_k m_ik.  This is minus
        libigl's ``cotmatrix``.
    R : (n,) float64
        Voronoi point areas r_i (libigl ``massmatrix`` with
        ``MASSMATRIX_TYPE_VORONOI``: mixed Voronoi areas of Meyer et al.).
        They sum to the surface area.
    """
    import igl

    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    M = -sp.csc_matrix(igl.cotmatrix(V, F))
    R = np.asarray(igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI).diagonal(), dtype=np.float64)
    if not np.all(R > 0):
        bad = int(np.flatnonzero(~(R > 0))[0])
        raise MeshError(
            f"vertex {bad} has point area {R[bad]!r}; every vertex needs a positive Voronoi area "
            "(remove unreferenced vertices and zero-area faces around it)"
        )
    return M, R


def fix_signs(phi: np.ndarray) -> np.ndarray:
    """Apply the documented sign rule to eigenvectors, in place and returned.

    Rule: each column is negated if needed so that its entry of largest
    magnitude is positive; among entries whose magnitudes agree to a relative
    1e-8, the one of lowest vertex index decides.  The constant φ_1 is
    therefore positive.  This makes cached bases reproducible; it does not
    make descriptors of templates whose eigenvalues are (nearly) multiple
    comparable across different tessellations.
    """
    for j in range(phi.shape[1]):
        a = np.abs(phi[:, j])
        k = int(np.flatnonzero(a >= a.max() * (1.0 - 1e-8))[0])
        if phi[k, j] < 0:
            phi[:, j] = -phi[:, j]
    return phi


def manifold_harmonics(
    V: np.ndarray, F: np.ndarray, n_harmonics: int = 20, *, method: str = "eigsh"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The first N manifold harmonics of a closed triangle mesh.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    n_harmonics : int, default 20
        N, the number of eigenpairs (the paper's N = 20).  Must be < n.
    method : {"eigsh", "dense"}
        ``"eigsh"``: shift-invert Lanczos around σ = -1e-8·(n / area) (just
        below the zero eigenvalue so the shifted matrix is positive definite);
        ``"dense"``: ``scipy.linalg.eigh`` on the full matrices (small meshes,
        cross-checks).

    Returns
    -------
    lam : (N,) float64
        Eigenvalues λ_1 = 0 ≤ λ_2 ≤ … ≤ λ_N (non-decreasing; |λ_1| is at
        round-off level).
    phi : (n, N) float64
        Eigenvectors, R-orthonormal (φᵀ R φ = I), signs fixed by
        :func:`fix_signs`; φ_1 is the constant 1 / sqrt(area).
    R : (n,) float64
        Voronoi point areas.

    Notes
    -----
    With N = 20 on a sphere the basis holds degrees 0–3 (16 functions) and 4
    of the 9 nearly equal degree-4 functions; which 4 depends on the
    tessellation.  Descriptors on one fixed template are unaffected (the basis
    is fixed once computed), but the last functions of an incomplete
    eigenspace should not be compared between different templates.

    Examples
    --------
    >>> from template_descriptor.mesh import sphere_mesh
    >>> S = sphere_mesh(300)
    >>> lam, phi, R = manifold_harmonics(S.V, S.F, n_harmonics=4)
    >>> np.round(lam, 1).tolist()     # 0, then l(l+1) = 2 three times
    [0.0, 2.0, 2.0, 2.0]
    """
    n = int(np.asarray(V).shape[0])
    N = int(n_harmonics)
    if not 1 <= N < n:
        raise ParameterError(f"n_harmonics must be between 1 and n_vertices - 1 = {n - 1}, got {N}")
    M, R = laplacian(V, F)
    area = float(R.sum())
    if method == "dense":
        from scipy.linalg import eigh

        lam, phi = eigh(M.toarray(), np.diag(R), subset_by_index=[0, N - 1])
    elif method == "eigsh":
        sigma = -1e-8 * n / area
        v0 = np.random.default_rng(0).standard_normal(n)  # explicit seed: reproducible Lanczos
        lam, phi = eigsh(M, k=N, M=sp.diags(R).tocsc(), sigma=sigma, which="LM", v0=v0)
    else:
        raise ParameterError(f"method must be 'eigsh' or 'dense', got {method!r}")
    order = np.argsort(lam, kind="stable")
    lam = np.asarray(lam[order], dtype=np.float64)
    phi = np.asarray(phi[:, order], dtype=np.float64)
    # The kernel of M is exactly the constants on a connected closed mesh: use the exact
    # constant so that g ≡ 1 expands to (c_1, 0, ..., 0) to round-off.
    phi[:, 0] = 1.0 / np.sqrt(area)
    lam[0] = 0.0
    # Re-orthonormalize the rest against it in the R inner product (modified Gram–Schmidt).
    for j in range(1, N):
        v = phi[:, j]
        for i in range(j):
            v = v - (phi[:, i] @ (R * v)) * phi[:, i]
        phi[:, j] = v / np.sqrt(v @ (R * v))
    return lam, fix_signs(phi), R


def expand(g: np.ndarray, phi: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Expansion coefficients c_i = gᵀ R φ_i of a mesh function.

    Parameters
    ----------
    g : (n,) or (n, k) float
    phi : (n, N) float
    R : (n,) float

    Returns
    -------
    (N,) or (N, k) float64
    """
    g = np.asarray(g, dtype=np.float64)
    return phi.T @ (R[:, None] * g if g.ndim == 2 else R * g)


def reconstruct(c: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """g ≈ Σ_i c_i φ_i from (the first len(c)) coefficients."""
    c = np.asarray(c, dtype=np.float64)
    return phi[:, : c.shape[0]] @ c
