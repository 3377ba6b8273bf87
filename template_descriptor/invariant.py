"""A template descriptor that needs no PCA: manifold-harmonic energies on spheres (the paper's §4 future work).

On the sphere the eigenspace of degree l of the Laplace–Beltrami operator (eigenvalue l(l + 1),
multiplicity 2l + 1) is carried onto itself by every rotation, so the energy ‖c_l‖ of a function's
coefficients in that eigenspace does not change when the function is rotated: the manifold-harmonic
analogue of Kazhdan, Funkhouser and Rusinkiewicz's spherical harmonic descriptor (SGP 2003).  The model is
centred and scaled as the paper normalizes it, but not rotated (:func:`~template_descriptor.mesh.normalize`
with ``rotate=False``); f = |p| is carried by mean-value interpolation onto concentric icospheres of
radii r (:data:`RADII`, inside and around the unit-RMS model, as the SHD's concentric shells), each
g = f̂ / f_T = f̂ / r is expanded in the icosphere's harmonics, and the block holds
‖c_l‖^½ = (Σ_m c_lm²)^¼ for l = 0 … L - 1 on every shell.  (For g ≡ 1 the l = 0 entry is (4π)^¼, not 1:
the fusion scales each family by its median distance, so the constant does not matter there.)

The discrete icosphere splits the continuous eigenvalues slightly (its symmetry group is the icosahedron's),
but for l < :data:`DEGREES` its spectrum still falls into clusters of exactly 2l + 1 eigenvalues, with gaps
between clusters far wider than the splitting (:func:`sphere_harmonics` checks it), so the clusters are
grouped by the known multiplicities: the first l² eigenpairs are the degrees below l.  An energy is the
norm of a projection onto a whole cluster, which is the same for any orthonormal basis of it, so it does not
depend on the eigensolver's choice inside a cluster either (nor on the machine).

The square root of the norms and the L1 distance (:data:`~template_descriptor.retrieval.METRICS`), the seven
shells and L = 10 are fixed constants of the family (they are in its cache tag, not user parameters);
results/templates.md lists the variants tried and checks the choice on held-out class halves.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from .errors import TemplateError

__all__ = ["LEVEL", "DEGREES", "RADII", "sphere_harmonics", "degree_energies", "shell_points", "energy_block"]

#: Subdivisions of the icosahedron: 10·4³ + 2 = 642 vertices.
LEVEL = 3
#: Degrees l = 0 … L - 1 (L² = 100 harmonics on 642 vertices).
DEGREES = 10
#: Shell radii, in units of the normalized model's RMS distance from its centre (1).
RADII = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0)
#: Largest accepted ratio of a cluster's spread to the gap above it (the clusters must be clean).
MAX_SPLIT_RATIO = 0.25


@lru_cache(maxsize=4)
def sphere_harmonics(level: int = LEVEL, degrees: int = DEGREES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The unit icosphere's vertices and its first ``degrees²`` harmonics, as R-weighted projectors.

    Returns
    -------
    P : (n, 3) float64
        The icosphere's vertices (unit radius).
    W : (n, degrees²) float64
        R φ: a function g at the vertices has coefficients c = gᵀ W (φ R-orthonormal).
    lam : (degrees²,) float64
        The eigenvalues, degree by degree.

    Raises
    ------
    TemplateError
        If the spectrum does not fall into clean clusters of 2l + 1 (too coarse an icosphere for the degrees).
    """
    from .harmonics import manifold_harmonics
    from .mesh import icosphere

    S = icosphere(level)
    n = degrees * degrees
    lam, phi, R = manifold_harmonics(S.vertices, S.faces, n + 1)
    for l in range(degrees):
        group = lam[l * l:(l + 1) ** 2]
        gap = lam[(l + 1) ** 2] - group.max()
        if l and (group.max() - group.min()) > MAX_SPLIT_RATIO * gap:
            raise TemplateError(f"the level-{level} icosphere's degree-{l} eigenvalues are not a clean cluster of "
                                f"{2 * l + 1} (spread {group.max() - group.min():.3g} against a gap of {gap:.3g}); "
                                "ask sphere_harmonics for fewer degrees or a finer level (the energy family's "
                                "own invariant.DEGREES and invariant.LEVEL pass this check)")
    W = np.asarray(R, np.float64)[:, None] * phi[:, :n]
    W.setflags(write=False)
    return S.vertices, W, lam[:n]


def degree_energies(c: np.ndarray, degrees: int = DEGREES) -> np.ndarray:
    """‖c_l‖ for l = 0 … degrees - 1: the norms of the coefficients' clusters [l², (l + 1)²), last axis.

    Examples
    --------
    >>> degree_energies(np.array([3.0, 0.0, 3.0, 4.0]), 2)
    array([3., 5.])
    """
    c = np.asarray(c, np.float64)
    return np.stack([np.linalg.norm(c[..., l * l:(l + 1) ** 2], axis=-1) for l in range(degrees)], axis=-1)


def shell_points(radii=RADII, level: int = LEVEL) -> np.ndarray:
    """The vertices of the concentric icospheres, shell after shell: (len(radii) · n, 3)."""
    P = sphere_harmonics(level)[0]
    return np.vstack([r * P for r in radii])


def energy_block(f_hat: np.ndarray, radii=RADII, level: int = LEVEL, degrees: int = DEGREES) -> np.ndarray:
    """The block from f̂ at :func:`shell_points`: ‖c_l‖^½ of g = f̂ / r on each shell, shell after shell."""
    _, W, _ = sphere_harmonics(level, degrees)
    G = np.asarray(f_hat, np.float64).reshape(len(radii), W.shape[0]) / np.asarray(radii, np.float64)[:, None]
    return np.sqrt(degree_energies(G @ W, degrees)).ravel()
