"""Peer descriptors the benchmark compares against: Shape-DNA and the D2 shape distribution.

* :func:`shape_dna` -- Reuter, Wolter, Peinecke 2006, "Laplace–Beltrami spectra
  as 'Shape-DNA' of surfaces and solids": the first n non-zero eigenvalues of
  the Laplace–Beltrami operator of the model S, scaled by its surface area.
* :func:`d2_histogram` -- Osada, Funkhouser, Chazelle, Dobkin 2002, "Shape
  distributions": the histogram of distances between random pairs of
  area-uniform surface points.

Both are invariant to rotation, translation and uniform scaling by
construction, so they need no pose normalization.  Each family is compared as
its authors recommend (:data:`METRICS`, used by
:func:`template_descriptor.retrieval.family_distances`):

* Shape-DNA: Euclidean distance between the *reweighted* spectra λ_i·A / i
  (Reuter et al.; lapy's ``shapedna.reweight_ev``), which :func:`shape_dna`
  returns by default (``weighting="index"``), so that the large, less stable
  high eigenvalues do not swamp the distance;
* D2: the L1 distance between the histograms (Osada et al. 2002 compared PDFs
  and CDFs under several norms; the L1 norm of the PDFs is theirs);
* the template descriptor: Euclidean (the paper, §3).
"""

from __future__ import annotations

import logging

import numpy as np

from .errors import MeshError, ParameterError
from .mesh import Mesh, connected_components, face_areas, remove_unreferenced_vertices, subdivide_midpoints
from .retrieval import METRICS  # the distance each family is compared with

log = logging.getLogger(__name__)

#: Faces with area at most this fraction of the mean face area are left out of the Laplacian.
DEGENERATE_AREA = 1e-12

#: When the Laplacian is singular with DEGENERATE_AREA (slivers), faces below this fraction are left out too.
SLIVER_AREA = 1e-6

#: A mesh with fewer vertices than this many per eigenvalue asked for is refined (edge midpoints) first.
REFINE_BELOW = 10

#: Shift of the shift-invert eigensolver, in units of 1 / area (the eigenvalues are area-normalized).
SHIFT = -1e-6

#: The inertia count that checks the spectrum complete is taken at σ = λ_k·(1 + COUNT_MARGIN) + COUNT_MARGIN.
COUNT_MARGIN = 1e-8

#: A mesh, or a piece of a mesh of several, with at most this many vertices is solved densely (exactly, and
#: faster than ARPACK at that size).  A mesh of one piece has at least :data:`REFINE_BELOW` × (n + 1) vertices,
#: 210 for the default n = 20, so there this decides for the pieces of a model made of many: their spectra are
#: solved piece by piece (the matrices are block diagonal), which ARPACK found hard as a whole (hundreds of
#: near-zero eigenvalues, copies of identical pieces' eigenvalues).
DENSE_BELOW = 200

#: ARPACK's relative tolerance on the Ritz values of (S − σI)⁻¹ on the first try (a retry uses 0, machine
#: precision).  The eigenvalues come out within ~1e-13 of a tol-0 run, in less time; a copy of a repeated
#: eigenvalue it misses is found by the inertia count and asked for again.
LANCZOS_TOL = 1e-12

#: How often the eigensolver is asked again where the inertia count says it skipped an eigenvalue.
COUNT_ATTEMPTS = 3

#: Seed of ARPACK's start vector (a private hook: the tests vary it as another machine's rounding would).
_START_SEED = 0

#: Neighbours of each point in the point-cloud Laplacian of :func:`shape_dna_points` (robust-laplacian's default).
POINT_NEIGHBORS = 30

#: A point cloud is subsampled to at most this many points for :func:`shape_dna_points`.
POINT_SAMPLES = 10_000

#: D2 distances are divided by their mean; the histogram covers [0, D2_RANGE] of those units.
D2_RANGE = 4.0

#: Default number of random point pairs of :func:`d2_histogram` (Osada et al. used 1024², as here).
D2_PAIRS = 1024 * 1024

#: Shape-DNA weightings of :func:`reweight_spectrum` (the first is the default).
WEIGHTINGS = ("index", "raw", "log")


__all__ = ["shape_dna", "shape_dna_points", "reweight_spectrum", "d2_histogram", "d2_points", "METRICS", "WEIGHTINGS",
           "DEGENERATE_AREA", "REFINE_BELOW", "DENSE_BELOW", "SHIFT", "LANCZOS_TOL", "COUNT_MARGIN", "COUNT_ATTEMPTS",
           "D2_RANGE", "D2_PAIRS", "POINT_NEIGHBORS", "POINT_SAMPLES"]


def _as_VF(mesh_or_VF) -> tuple[np.ndarray, np.ndarray, str]:
    if isinstance(mesh_or_VF, Mesh):
        m = mesh_or_VF
    else:
        try:
            V, F = mesh_or_VF
        except (TypeError, ValueError):
            raise MeshError("expected a Mesh or a (V, F) pair of arrays") from None
        m = Mesh(V, F)  # validates
    return m.vertices, m.faces, m.name


# ------------------------------------------------------------------ Shape-DNA


def shape_dna(
    mesh_or_VF: Mesh | tuple[np.ndarray, np.ndarray], n: int = 20, weighting: str = "index"
) -> np.ndarray:
    """Shape-DNA: the first n non-zero Laplace–Beltrami eigenvalues, times the surface area, reweighted.

    Parameters
    ----------
    mesh_or_VF : Mesh or (V, F)
        A triangle mesh S, V (n_v, 3) float and F (m, 3) int.
    n : int, default 20
        Number of eigenvalues.
    weighting : {"index", "raw", "log"}, default "index"
        How the spectrum is weighted for comparison by Euclidean distance
        (:func:`reweight_spectrum`): ``"index"`` λ_i·A / i, as Reuter et al.
        recommend; ``"raw"`` λ_i·A; ``"log"`` log(λ_i·A).

    Returns
    -------
    lam : (n,) ndarray of float64
        The weighted λ_1·A ≤ … ≤ λ_n·A, with A the surface area and λ_i the
        non-zero eigenvalues of the generalized problem L φ = λ M φ.
        Dimensionless, hence invariant to scale (λ ∝ 1/s², A ∝ s²), rotation
        and translation.

    Raises
    ------
    MeshError
        If every face has zero area, or the eigensolver does not converge.  Where it does not find every
        eigenvalue the inertia count says there is in :data:`COUNT_ATTEMPTS` tries, its last answer is
        returned with a warning in the log.

    Notes
    -----
    * L is libigl's cotangent stiffness (``-igl.cotmatrix``, positive
      semidefinite) and M the Voronoi mass matrix
      (``igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI)``), both on the mesh
      first scaled to unit area, so the eigenvalues come out area-normalized.
    * Faces of area ≤ :data:`DEGENERATE_AREA` × the mean face area (e.g. the 20
      collinear triangles of Watertight ``351.off``) are left out of L and M:
      their cotangents are infinite (libigl returns NaN) and their area is 0.
      Vertices no longer used are dropped.  Where the Laplacian is still singular (slivers of a web
      model, area ~10⁻⁹ of the mean), faces below :data:`SLIVER_AREA` × the mean are left out too.
    * A mesh with fewer than :data:`REFINE_BELOW` vertices per eigenvalue asked for (counting the
      zero ones) is subdivided at its edge midpoints (:func:`~template_descriptor.mesh.subdivide_midpoints`:
      the surface stays the same) until it has them: the linear finite elements of a low-poly model (a
      web model of a few dozen vertices) cannot resolve the n-th eigenfunction.
    * One zero eigenvalue per connected component (of the remaining faces) is
      skipped, so "non-zero" is decided by topology, not by a threshold.  L and M of
      a mesh of several pieces are block diagonal, so its spectrum is the union of
      the pieces': each piece is solved on its own (its n + 1 smallest, densely up to
      :data:`DENSE_BELOW` vertices), which is exact and spares ARPACK a cluster of as
      many zero eigenvalues as pieces, and the copies that identical pieces repeat.
    * M is diagonal (lumped), so the pencil is solved in its standard form S y = λ y, S = M^(-1/2) L M^(-1/2)
      (the same eigenvalues; ARPACK then needs no M-products).
    * ``scipy.sparse.linalg.eigsh`` in shift-invert mode with σ = :data:`SHIFT`
      (slightly negative, so S − σI is positive definite) and a fixed start
      vector, so a rerun gives the same bits; (S − σI)⁻¹ is applied through
      one sparse LU factorization with SuperLU's symmetric minimum-degree
      ordering (``MMD_AT_PLUS_A``), whose factor has about half the fill of
      the default column ordering.  ARPACK's tolerance is :data:`LANCZOS_TOL`
      on the first try and machine precision on a retry.  Meshes with too few
      vertices for ARPACK use a dense solver.
    * Every copy of a repeated eigenvalue (a symmetric model: spheres, cylinders,
      cups) is found on every machine: Lanczos can stop with a copy missing,
      depending on rounding, so the result is checked by an inertia count
      (Sylvester's law: the negative pivots of an LDLᵀ factorization of S − σI,
      σ just above λ_k, are the eigenvalues below σ), and ARPACK is asked again
      for more eigenvalues where it missed one.  The check costs one more sparse
      factorization (with the ordering of the first), which the standard form and
      the tolerance pay for (``benchmarks/bench_shape_dna.py``).
    * Cross-checked against lapy (``TriaMesh``, ``Solver``) in
      ``tests/test_peers.py`` (lapy lumps its mass matrix barycentrically,
      this one with Voronoi areas; docs/DESIGN.md gives the measured
      agreement).  It is kept as the peer rather than lapy itself because it
      needs no extra dependency, is reproducible to the bit (fixed ARPACK
      start vector), and handles zero-area faces and several components
      explicitly.

    Examples
    --------
    >>> from template_descriptor.mesh import Mesh
    >>> import numpy as np
    >>> V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> shape_dna(Mesh(V, F), n=3).shape
    (3,)
    """

    V, F, name = _as_VF(mesh_or_VF)
    label = f"mesh {name!r}" if name else "mesh"
    n = int(n)
    if n < 1:
        raise ParameterError(f"n must be a positive number of eigenvalues, got {n}")
    _check_weighting(weighting)
    lam, n_comp = _spectrum(V, F, n, label, DEGENERATE_AREA)
    if lam is None:  # slivers (area ~1e-9 of the mean: cotangents ~1e9) in a web model
        log.info("%s: the Laplacian is singular; faces below %g of the mean area left out", label, SLIVER_AREA)
        lam, n_comp = _spectrum(V, F, n, label, SLIVER_AREA, last=True)
    k = n + n_comp
    return reweight_spectrum(lam[n_comp:k], weighting)


def _spectrum(V: np.ndarray, F: np.ndarray, n: int, label: str, degenerate: float, *,
              last: bool = False) -> tuple[np.ndarray | None, int]:
    """The k = n + (components) smallest eigenvalues of L φ = λ M φ on the unit-area mesh, and the component count.

    Faces of area ≤ ``degenerate`` × the mean face area are left out first.  ``None`` for the eigenvalues
    when L − σM is exactly singular, unless ``last`` (then a MeshError).
    """
    import igl
    import scipy.sparse.linalg as sla

    A_t = face_areas(V, F)
    keep = A_t > degenerate * A_t.mean()
    if not keep.all():
        log.debug("%s: %d degenerate faces left out of the Laplacian", label, int((~keep).sum()))
    F = F[keep]
    if F.shape[0] == 0:
        raise MeshError(f"{label}: every face has zero area; shape-DNA needs a surface with area")
    V, F, _ = remove_unreferenced_vertices(V, F)
    A = float(A_t[keep].sum())
    V = np.ascontiguousarray(V / np.sqrt(A))  # unit area: eigenvalues are then λ·A
    F = np.ascontiguousarray(F, dtype=np.int64)
    n_comp = int(connected_components(F, V.shape[0]).max()) + 1
    k = n + n_comp
    while V.shape[0] < REFINE_BELOW * k:  # a coarse (web, low-poly) model: refine the same surface
        V, F = subdivide_midpoints(V, F)
    L = -igl.cotmatrix(V, F).tocsc()
    M = igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI).tocsc()
    try:
        lam = _pencil_spectrum(L, M, connected_components(F, V.shape[0]), n, n_comp, label)
    except RuntimeError as exc:
        if "singular" in str(exc) and not last:
            return None, n_comp
        raise MeshError(f"{label}: the Laplace–Beltrami eigensolver failed ({exc})") from None
    except (sla.ArpackNoConvergence, sla.ArpackError) as exc:
        raise MeshError(f"{label}: the Laplace–Beltrami eigensolver failed ({exc})") from None
    lam = np.sort(np.asarray(lam, dtype=np.float64))
    gap = lam[n_comp]
    if np.abs(lam[:n_comp]).max() > 1e-6 * max(gap, 1e-300):
        log.warning(
            "%s: the %d smallest eigenvalues (%s) are not clearly zero next to the first non-zero one (%g)",
            label, n_comp, np.array2string(lam[:n_comp], precision=3), gap,
        )
    return lam, n_comp


def shape_dna_points(points: np.ndarray, n: int = 20, weighting: str = "index", *,
                     n_neighbors: int = POINT_NEIGHBORS, max_points: int = POINT_SAMPLES, seed: int = 0,
                     label: str = "point cloud") -> np.ndarray:
    """Shape-DNA of a point cloud: :func:`shape_dna` with the Laplacian of the points (Sharp & Crane 2020).

    L and M are robust-laplacian's ``point_cloud_laplacian`` (the intrinsic Delaunay Laplacian of the tufted
    cover of each point's local triangulation of its ``n_neighbors`` nearest neighbours, and its lumped mass);
    the pencil is solved as :func:`shape_dna` solves a mesh's, on the cloud scaled to unit area (ΣM = 1), one
    zero eigenvalue skipped per connected piece of L's graph.

    Parameters
    ----------
    points : (n_p, 3) array_like
        The cloud, at least ``n_neighbors`` + 1 points.
    n, weighting
        As :func:`shape_dna`.
    n_neighbors : int, default :data:`POINT_NEIGHBORS`
    max_points : int, default :data:`POINT_SAMPLES`
        A larger cloud is subsampled to this many points (uniformly at random without replacement, seeded
        ``seed``) first: the low eigenvalues need no more, and the cost grows with the points.

    Returns
    -------
    lam : (n,) ndarray of float64
        As :func:`shape_dna`'s, comparable with a mesh's by the same metric.

    Raises
    ------
    MeshError
        Too few points, or the eigensolver fails.
    """
    try:
        import robust_laplacian
    except ImportError:
        raise MeshError(f"{label}: Shape-DNA of a point cloud needs robust-laplacian: pip install "
                        "'template-descriptor[points]'") from None
    from scipy.sparse.csgraph import connected_components as graph_components

    n = int(n)
    if n < 1:
        raise ParameterError(f"n must be a positive number of eigenvalues, got {n}")
    _check_weighting(weighting)
    P = np.ascontiguousarray(points, dtype=np.float64)
    if len(P) > max_points:
        P = P[np.sort(np.random.default_rng(seed).choice(len(P), max_points, replace=False))]
    if len(P) < max(n_neighbors + 1, 2 * (n + 1)):
        raise MeshError(f"{label}: {len(P)} points are too few for the Shape-DNA of points "
                        f"(at least {max(n_neighbors + 1, 2 * (n + 1))})")
    P = P - P.mean(axis=0)
    P /= np.abs(P).max()  # the Laplacian's construction is scale-free; this keeps its mollification so too
    L, M = robust_laplacian.point_cloud_laplacian(P, mollify_factor=1e-5, n_neighbors=int(n_neighbors))
    L, M = L.tocsc(), M.tocsc()
    area = float(M.diagonal().sum())
    if not area > 0:
        raise MeshError(f"{label}: the points span no area; Shape-DNA needs a surface")
    M = (M / area).tocsc()  # unit area: the eigenvalues are λ·A
    n_comp, comp = graph_components(L, directed=False)
    try:
        lam = _pencil_spectrum(L, M, comp, n, int(n_comp), label)
    except RuntimeError as exc:
        raise MeshError(f"{label}: the Laplace–Beltrami eigensolver failed ({exc})") from None
    lam = np.sort(np.asarray(lam, dtype=np.float64))
    return reweight_spectrum(lam[n_comp:n_comp + n], weighting)


def _pencil_spectrum(L, M, comp: np.ndarray, n: int, n_comp: int, label: str) -> np.ndarray:
    """The n_comp zero eigenvalues and the n smallest non-zero ones of L φ = λ M φ on a surface of n_comp pieces
    (``comp``: each vertex's piece).

    One piece: its n + 1 smallest.  Several: L and M are block diagonal, so each piece's n + 1 smallest (its
    zero one first) are solved on its own, and the union's n smallest non-zero ones kept.
    """
    if n_comp == 1:
        return _smallest(L, M, n + 1, label)
    order = np.argsort(comp, kind="stable")
    parts = []
    for idx in np.split(order, np.flatnonzero(np.diff(comp[order])) + 1):
        sub = np.ix_(idx, idx)
        parts.append(np.sort(_smallest(L[sub].tocsc(), M[sub].tocsc(), min(n + 1, idx.size), label)))
    rest = np.sort(np.concatenate([p[1:] for p in parts]))[:n]
    return np.concatenate([[p[0] for p in parts], rest])


def _smallest(L, M, k: int, label: str) -> np.ndarray:
    """The k smallest eigenvalues of L φ = λ M φ (one connected piece, or a whole mesh): a dense solve up to
    :data:`DENSE_BELOW` vertices (or too few for ARPACK's Lanczos basis), else :func:`_lanczos_counted`."""
    import scipy.linalg

    if L.shape[0] <= max(2 * k + 1, DENSE_BELOW):
        return scipy.linalg.eigh(L.toarray(), M.toarray(), eigvals_only=True, subset_by_index=[0, k - 1])
    return _lanczos_counted(L, M, k, label)


def _lanczos_counted(L, M, k: int, label: str) -> np.ndarray:
    """The k smallest eigenvalues of L φ = λ M φ by shift-invert Lanczos, checked complete by an inertia count.

    M is the lumped (diagonal) mass matrix, so the pencil is solved in standard form: with
    D = M^(-1/2), S = D L D has the same eigenvalues (S y = λ y for y = M^(1/2) φ), and ARPACK then needs
    no M-products or M-inner products.  ARPACK (shift-invert about :data:`SHIFT`, a fixed start vector,
    tolerance :data:`LANCZOS_TOL`) can stop with one copy of a repeated eigenvalue missing: a Krylov space
    holds one direction of each eigenspace, and the other copies come from rounding, which differs between
    machines.  Sylvester's law of inertia counts the eigenvalues below σ = λ_k·(1 + m) + m exactly
    (m = :data:`COUNT_MARGIN`, far above ARPACK's error and far below a gap between eigenvalues): they are
    the negative pivots of an LDLᵀ factorization of S − σI, congruent to L − σM (:func:`_count_below`).
    Where the count exceeds what ARPACK found below σ, it is asked again for that many eigenvalues and two
    more, from another start vector, until the count agrees.
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as sla

    n_v = L.shape[0]
    m = M.diagonal()
    if M.count_nonzero() != np.count_nonzero(m) or not (m > 0).all():
        raise MeshError(f"{label}: the mass matrix is not a positive diagonal (lumped) one")
    D = sp.diags(1.0 / np.sqrt(m))
    S = (D @ L @ D).tocsc()
    I = sp.identity(n_v, format="csc")
    # (S - σI)⁻¹ from one sparse LU with a symmetric fill-reducing ordering: S - σI is symmetric
    # positive definite, and on 28k vertices this factor has half the fill of SuperLU's default
    # (COLAMD) ordering, which halves the cost of the solves the Lanczos iterations are made of.
    lu = sla.splu((S - SHIFT * I).tocsc(), permc_spec="MMD_AT_PLUS_A", options={"SymmetricMode": True})
    OPinv = sla.LinearOperator((n_v, n_v), matvec=lu.solve, dtype=np.float64)
    order = np.argsort(lu.perm_c)  # the same ordering serves the inertia counts: their matrices have S's pattern
    want = k
    for attempt in range(COUNT_ATTEMPTS):
        v0 = np.random.default_rng(_START_SEED + attempt).random(n_v)  # fixed start: reproducible to the bit
        lam = np.sort(sla.eigsh(S, k=min(want, n_v - 2), sigma=SHIFT, which="LM", v0=v0, OPinv=OPinv,
                                tol=LANCZOS_TOL if attempt == 0 else 0.0, return_eigenvectors=False))
        sigma = lam[k - 1] * (1.0 + COUNT_MARGIN) + COUNT_MARGIN
        found = int(np.count_nonzero(lam < sigma))
        below = _count_below(S, I, sigma, order)
        if below is None:  # a zero pivot: no count to check against, ARPACK's answer stands
            log.debug("%s: no inertia count below %.9g (a zero pivot); ARPACK's spectrum is taken", label, sigma)
            return lam[:k]
        if below == found:
            return lam[:k]
        log.debug("%s: ARPACK found %d eigenvalues below %.9g, the inertia of L - σM says %s; asking again",
                  label, found, sigma, below)
        want = max(want, below) + 2  # a copy or two beyond the count
    # A mesh whose spectrum ARPACK cannot complete (slivers, an eigenvalue of very high multiplicity): its
    # last, largest answer is taken, loudly, rather than the model refused.
    log.warning("%s: the Laplace–Beltrami eigensolver found %d eigenvalues below %.6g where the inertia count says "
                "%d, in %d attempts; Shape-DNA may have skipped one (slivers, or a very symmetric mesh?)",
                label, found, sigma, below, COUNT_ATTEMPTS)
    return lam[:k]


def _count_below(L, M, sigma: float, order: np.ndarray) -> int | None:
    """How many eigenvalues of L φ = λ M φ lie below sigma: the negative pivots of L − σM (Sylvester's law).

    SuperLU factors P(L − σM)Pᵀ (P the symmetric ``order``) with diagonal pivots only (``diag_pivot_thresh``
    0, symmetric mode), so its U is D Lᵀ and the signs of U's diagonal are the inertia.  ``None`` where a
    zero pivot forced an off-diagonal one (the row and column permutations then differ) or sigma is an
    eigenvalue to the last bit (an exactly singular matrix): no count then.
    """
    import scipy.sparse.linalg as sla

    A = (L - sigma * M)[order][:, order].tocsc()
    try:
        lu = sla.splu(A, permc_spec="NATURAL", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    except RuntimeError:  # exactly singular
        return None
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return None
    return int(np.count_nonzero(lu.U.diagonal() < 0))


def _check_weighting(weighting: str) -> None:
    if weighting not in WEIGHTINGS:
        raise ParameterError(f"Shape-DNA weighting must be one of {', '.join(map(repr, WEIGHTINGS))}, "
                             f"got {weighting!r}")


def reweight_spectrum(lam: np.ndarray, weighting: str = "index") -> np.ndarray:
    """Weight an area-normalized spectrum λ_1·A ≤ … ≤ λ_n·A for Euclidean comparison.

    Parameters
    ----------
    lam : (n,) or (m, n) array_like of float
        Raw Shape-DNA (``shape_dna(..., weighting="raw")``), one spectrum per row.
    weighting : {"index", "raw", "log"}, default "index"
        * ``"index"``: λ_i·A / i, i = 1..n, Reuter et al.'s recommendation
          (lapy's ``shapedna.reweight_ev``): eigenvalues grow about linearly
          with i (Weyl's law, λ_i·A ≈ 4π i), so the division puts every index
          on the same footing; without it the last few, least stable,
          eigenvalues dominate the distance.
        * ``"raw"``: λ_i·A unchanged (the largest eigenvalues then dominate a Euclidean distance).
        * ``"log"``: log(λ_i·A): differences become relative differences.

    Returns
    -------
    (n,) or (m, n) ndarray of float64

    Examples
    --------
    >>> reweight_spectrum([4.0, 8.0, 12.0]).tolist()
    [4.0, 4.0, 4.0]
    """
    _check_weighting(weighting)
    lam = np.array(lam, dtype=np.float64)
    if weighting == "index":
        return lam / np.arange(1, lam.shape[-1] + 1)
    if weighting == "log":
        if np.any(lam <= 0):
            raise ParameterError("log weighting needs positive eigenvalues; the spectrum holds a value <= 0")
        return np.log(lam)
    return lam


# ------------------------------------------------------------------------ D2


def d2_histogram(
    mesh_or_VF: Mesh | tuple[np.ndarray, np.ndarray],
    bins: int = 64,
    n_pairs: int = D2_PAIRS,
    seed: int = 0,
    *,
    r_max: float = D2_RANGE,
) -> np.ndarray:
    """The D2 shape distribution of Osada et al. 2002 as a normalized histogram.

    Parameters
    ----------
    mesh_or_VF : Mesh or (V, F)
        A triangle mesh S.
    bins : int, default 64
        Number of histogram bins.
    n_pairs : int, default 1024²
        Number of random point pairs.
    seed : int, default 0
        Seed of the random sampling (``numpy.random.default_rng``); the same
        seed on the same mesh gives the same histogram.
    r_max : float, default :data:`D2_RANGE` = 4
        Upper end of the histogram, in units of the mean pair distance.

    Returns
    -------
    h : (bins,) ndarray of float64
        Fractions of the pairs whose distance / mean distance falls in each of
        ``bins`` equal bins over [0, r_max]; sums to 1.

    Notes
    -----
    *Sampling.* Each point of a pair is drawn independently and area-uniformly
    by the project's one surface sampler,
    :func:`template_descriptor.mapping.shepard.sample_surface` (a face with
    probability proportional to its area, then barycentrics
    (1 − √r₁, √r₁(1 − r₂), √r₁ r₂)), in batches of 2¹⁸ pairs from one
    generator: first the batch's first points, then its second points.

    *Comparison.* Osada et al. compare D2 histograms with the L1 norm of the
    PDFs: use ``metric="cityblock"`` (:data:`METRICS`).

    *Scale.* Distances are divided by their mean over the ``n_pairs`` samples,
    Osada et al.'s "align by mean" normalization, so the histogram is scale
    invariant without normalizing the model; it is rotation and translation
    invariant because distances are.

    *Range.* [0, 4] mean distances, so bins are 1/16 of the mean distance
    wide.  Measured on the 380 Watertight models (2¹⁷ pairs each): the
    largest distance is 4.0 mean distances (glasses); 40 models have pairs
    beyond 3 (at most 1.7 % of them), one beyond 4 (0.0008 %).  A distance
    beyond ``r_max`` is counted in the last bin rather than dropped, keeping
    the sum at 1.

    Examples
    --------
    >>> from template_descriptor.mesh import Mesh
    >>> import numpy as np
    >>> V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> h = d2_histogram(Mesh(V, F), bins=8, n_pairs=1000)
    >>> h.shape, round(float(h.sum()), 12)
    ((8,), 1.0)
    """
    V, F, name = _as_VF(mesh_or_VF)
    label = f"mesh {name!r}" if name else "mesh"
    bins, n_pairs = _d2_args(bins, n_pairs, r_max)
    from .mapping.shepard import surface_sampler

    if not face_areas(V, F).sum() > 0:
        raise MeshError(f"{label}: the surface has zero area; D2 needs area to sample points on")
    draw = surface_sampler(V, F)  # the draws of sample_surface, with its set-up done once
    rng = np.random.default_rng(seed)
    d = np.empty(n_pairs)
    chunk = 1 << 18
    for start in range(0, n_pairs, chunk):
        m = min(chunk, n_pairs - start)
        draw.pair_distances(m, rng, out=d[start : start + m])  # p: the next m samples, q: the m after
    return _d2_bins(d, bins, r_max, label)


def _d2_args(bins, n_pairs, r_max) -> tuple[int, int]:
    """D2's ``bins`` and ``n_pairs`` as ints, checked with ``r_max`` (:func:`d2_histogram`, :func:`d2_points`)."""
    bins, n_pairs = int(bins), int(n_pairs)
    if bins < 1:
        raise ParameterError(f"bins must be positive, got {bins}")
    if n_pairs < 1:
        raise ParameterError(f"n_pairs must be positive, got {n_pairs}")
    if not (np.isfinite(r_max) and r_max > 0):
        raise ParameterError(f"r_max must be a positive number of mean distances, got {r_max}")
    return bins, n_pairs


def _d2_bins(d: np.ndarray, bins: int, r_max: float, label: str) -> np.ndarray:
    """The D2 histogram of pair distances ``d``: divided by their mean, ``bins`` bins over [0, r_max], the last
    bin taking everything beyond; fractions of the pairs."""
    mean = d.mean()
    if not mean > 0:
        raise MeshError(f"{label}: all sampled point pairs coincide; the surface is degenerate")
    r = d / mean
    over = r > r_max
    if over.any():
        log.debug(
            "%s: %d of %d D2 distances beyond %g mean distances go to the last bin",
            label, int(over.sum()), d.size, r_max,
        )
    idx = np.minimum((r * (bins / r_max)).astype(np.int64), bins - 1)
    h = np.bincount(idx, minlength=bins).astype(np.float64)
    return h / d.size


def d2_points(points: np.ndarray, bins: int = 64, n_pairs: int = D2_PAIRS, seed: int = 0, *,
              r_max: float = D2_RANGE, label: str = "point cloud") -> np.ndarray:
    """D2 (:func:`d2_histogram`) of a point cloud: the distances of ``n_pairs`` pairs of its points, each point
    drawn uniformly (with replacement) from ``points``, in batches of 2¹⁸ pairs from one generator seeded
    ``seed``: first the batch's first points, then its second points.

    The points stand for the surface's area-uniform samples, so a cloud sampled evenly over a surface has the
    D2 of that surface, up to sampling noise; an uneven scan weights its denser parts more.

    Returns
    -------
    h : (bins,) ndarray of float64
        As :func:`d2_histogram`'s; sums to 1.
    """
    bins, n_pairs = _d2_args(bins, n_pairs, r_max)
    P = np.ascontiguousarray(points, dtype=np.float64)
    rng = np.random.default_rng(seed)
    d = np.empty(n_pairs)
    chunk = 1 << 18
    for start in range(0, n_pairs, chunk):
        m = min(chunk, n_pairs - start)
        i = rng.integers(0, len(P), m)
        j = rng.integers(0, len(P), m)
        d[start:start + m] = np.sqrt(((P[i] - P[j]) ** 2).sum(axis=1))
    return _d2_bins(d, bins, r_max, label)

