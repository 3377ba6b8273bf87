"""Triangle meshes: the :class:`Mesh` type, validation, moments, normalization, topology, primitives.

Reading and writing files is :mod:`template_descriptor.io`.

The paper assumes every model S (and every template T) is normalized: the
origin moved to the surface's centre of mass, the axes rotated by continuous
PCA (Vranić, Saupe, Richter 2001), and the mesh isotropically scaled to unit
variance.  :func:`normalize` does exactly that, with every moment integrated
exactly over the triangles (not estimated from the vertices).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .errors import MeshError, ParameterError

log = logging.getLogger(__name__)

#: Meshes with more vertices or faces than this are refused before allocation.
MAX_ELEMENTS = 20_000_000

__all__ = [
    "Mesh",
    "MAX_ELEMENTS",
    "warn_if_several_pieces",
    "remove_unreferenced_vertices",
    "geometry_sha256",
    "normalize",
    "normalization_transform",
    "SIGN_RULES",
    "face_areas",
    "area_moments",
    "edge_manifold_report",
    "is_closed_manifold",
    "require_closed_manifold",
    "connected_components",
    "sphere_mesh",
    "icosphere",
    "decimate",
    "subdivide_midpoints",
]


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh: ``vertices`` (n, 3) float64 and ``faces`` (m, 3) int64.

    Parameters
    ----------
    vertices : (n, 3) array_like of float
        Vertex positions.
    faces : (m, 3) array_like of int
        Triangles as 0-based vertex indices, counter-clockwise seen from outside.
    name : str, optional
        A label (the file stem when loaded from a file).

    Notes
    -----
    Construction validates once (shapes, finite coordinates, indices in range)
    and raises :class:`~template_descriptor.errors.MeshError` with a message
    saying what is wrong; code inside the library then trusts the arrays.
    The arrays are made read-only so a ``Mesh`` can be shared and cached.

    Examples
    --------
    >>> import numpy as np
    >>> V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> Mesh(V, F).n_faces
    4
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = ""

    def __post_init__(self) -> None:
        V, F = _validate_arrays(self.vertices, self.faces, self.name)
        object.__setattr__(self, "vertices", V)
        object.__setattr__(self, "faces", F)

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def V(self) -> np.ndarray:  # libigl-style short names
        return self.vertices

    @property
    def F(self) -> np.ndarray:
        return self.faces

    def face_areas(self) -> np.ndarray:
        """Areas of the faces, (m,)."""
        return face_areas(self.vertices, self.faces)

    @property
    def area(self) -> float:
        return float(self.face_areas().sum())

    def copy_with(self, vertices: np.ndarray | None = None, faces: np.ndarray | None = None) -> Mesh:
        """A new mesh with some arrays replaced."""
        return Mesh(
            self.vertices if vertices is None else vertices,
            self.faces if faces is None else faces,
            self.name,
        )

    def __repr__(self) -> str:
        label = f" {self.name!r}" if self.name else ""
        return f"<Mesh{label}: {self.n_vertices} vertices, {self.n_faces} faces>"


def _validate_arrays(vertices, faces, name: str = "") -> tuple[np.ndarray, np.ndarray]:
    what = f"mesh {name!r}" if name else "mesh"
    try:
        V = np.array(vertices, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise MeshError(f"{what}: vertices are not numeric ({exc})") from None
    F_in = np.asarray(faces)
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"{what}: vertices must have shape (n, 3), got {V.shape}")
    if F_in.ndim != 2 or F_in.shape[1] != 3:
        raise MeshError(f"{what}: faces must have shape (m, 3) (triangles), got {F_in.shape}")
    if V.shape[0] > MAX_ELEMENTS or F_in.shape[0] > MAX_ELEMENTS:
        raise MeshError(f"{what}: {V.shape[0]} vertices / {F_in.shape[0]} faces exceed the limit of {MAX_ELEMENTS}")
    if V.shape[0] == 0 or F_in.shape[0] == 0:
        raise MeshError(f"{what}: it has {V.shape[0]} vertices and {F_in.shape[0]} faces; a mesh needs both")
    if F_in.size and not np.issubdtype(F_in.dtype, np.integer):
        if not np.all(np.isfinite(F_in)) or not np.all(np.equal(np.mod(F_in, 1), 0)):
            raise MeshError(f"{what}: face indices must be integers")
    F = np.array(F_in, dtype=np.int64, copy=True)
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        raise MeshError(
            f"{what}: {int(bad.sum())} vertices have NaN or infinite coordinates "
            f"(first: vertex {int(np.flatnonzero(bad)[0])}); repair or remove them"
        )
    _check_face_indices(F, V.shape[0], what)
    V.setflags(write=False)
    F.setflags(write=False)
    return V, F


# ------------------------------------------------------------------- geometry


def face_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Triangle areas.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    (m,) float64
    """
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def area_moments(V: np.ndarray, F: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Exact surface moments of a triangle mesh.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    area : float
        Total area A = ∫_S dA.
    centroid : (3,) float64
        Centre of mass (1/A) ∫_S x dA.
    second : (3, 3) float64
        Second moment (1/A) ∫_S (x - centroid)(x - centroid)ᵀ dA.

    Notes
    -----
    Over a triangle with vertices a, b, c and area A_t (barycentric integrals
    ∫ λ_i λ_j dA = A_t (1 + δ_ij) / 12):
    ∫ x dA = A_t (a + b + c) / 3 and
    ∫ x xᵀ dA = A_t / 12 · (a aᵀ + b bᵀ + c cᵀ + s sᵀ), s = a + b + c.
    """
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    _check_indices(V, F)
    from . import _kernels
    from ._compile import announce

    announce(_kernels.moments, _kernels.third_moments)
    A, centroid, second = _kernels.moments(V, F)
    if not np.isfinite(A) or A <= 0.0:
        raise MeshError("surface area must be positive for normalization; the mesh has only zero-area faces")
    return float(A), centroid, second


def _third_moments(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(1/A)∫_S x_k^3 dA for k = 0, 1, 2, exact.

    Over a triangle, ∫ x³ dA = A_t/10 · h_3(x_a, x_b, x_c), with the complete
    homogeneous polynomial h_3 = (p_1³ + 3 p_1 p_2 + 2 p_3) / 6 in the power
    sums p_k = x_a^k + x_b^k + x_c^k.
    """
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    _check_indices(V, F)
    from . import _kernels

    return _kernels.third_moments(V, F)


def _check_indices(V: np.ndarray, F: np.ndarray) -> None:
    """The compiled moment kernels read V[F] unchecked: refuse other shapes and indices outside [0, len(V))."""
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"expected V of shape (n, 3) and F of shape (m, 3), got {V.shape} and {F.shape}")
    _check_face_indices(F, V.shape[0], "mesh")


def _check_face_indices(F: np.ndarray, n_vertices: int, what: str) -> None:
    """Raise MeshError unless every index of F lies in [0, n_vertices)."""
    if F.size and (F.min() < 0 or F.max() >= n_vertices):
        raise MeshError(
            f"{what}: face indices must lie in [0, {n_vertices - 1}], found range [{int(F.min())}, {int(F.max())}]"
        )


#: Relative gap under which two PCA variances are treated as equal.
PCA_DEGENERACY_TOL = 1e-6


#: Axis sign rules :func:`normalize` offers.
SIGN_RULES = ("third-moment", "vranic")


def normalization_transform(
    V: np.ndarray, F: np.ndarray, sign_rule: str = "third-moment"
) -> tuple[np.ndarray, np.ndarray, float]:
    """The translation, rotation and scale that :func:`normalize` applies.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    sign_rule : {"third-moment", "vranic"}
        How each axis is oriented (see Notes).

    Returns
    -------
    centroid : (3,) float64
        Area-weighted centre of mass (subtracted first).
    axes : (3, 3) float64
        Orthogonal matrix whose columns are the new x, y, z axes in the old
        frame (new coordinates are ``(V - centroid) @ axes``); det may be -1.
    scale : float
        Factor applied last, 1 / σ with σ² = (1/A) ∫_S |x - centroid|² dA.

    Notes
    -----
    *Axes.* Eigenvectors of the continuous covariance
    C = (1/A) ∫_S (x - c)(x - c)ᵀ dA, ordered by decreasing variance.

    *Degenerate variances.* When eigenvalues agree to a relative
    ``PCA_DEGENERACY_TOL`` (a sphere, a cube, a rotationally symmetric vase),
    PCA does not define the axes inside that eigenspace; the rule then keeps
    the current coordinate axes: the basis of the eigenspace is the one
    closest (orthogonal Procrustes) to the coordinate axes that span it best.
    Hence :func:`normalize` is idempotent also for such meshes.

    *Signs.* ``"third-moment"`` (default): each axis is oriented so the
    third moment (1/A)∫ x_k³ dA is positive (the heavier tail points to
    +x_k).  ``"vranic"``: the rule of Vranić, Saupe & Richter 2001, the sign
    of Σ_t A_t sign(c_tk) c_tk² over the triangle centroids c_t.  Where the
    chosen moment vanishes (≤ 1e-9 σ³, a symmetric shape) the axis keeps the
    sign that best agrees with the current coordinate axis.
    """
    if sign_rule not in SIGN_RULES:
        raise ParameterError(f"sign_rule must be one of {', '.join(SIGN_RULES)}, got {sign_rule!r}")
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    _, centroid, C = area_moments(V, F)
    evals, evecs = np.linalg.eigh(C)
    order = np.argsort(-evals, kind="stable")
    evals, evecs = evals[order], evecs[:, order]
    total = float(evals.sum())
    if total <= 0:
        raise MeshError("the surface has zero variance (all points coincide); it cannot be normalized")

    # Keep the current axes inside degenerate eigenspaces.
    axes = evecs.copy()
    i = 0
    while i < 3:
        j = i + 1
        while j < 3 and abs(evals[j - 1] - evals[j]) <= PCA_DEGENERACY_TOL * total:
            j += 1
        if j - i > 1:
            U = evecs[:, i:j]  # (3, m) orthonormal basis of the eigenspace
            weight = (U**2).sum(axis=1)  # how well each coordinate axis lies in it
            chosen = np.sort(np.argsort(-weight, kind="stable")[: j - i])
            E = np.eye(3)[:, chosen]
            W, _, Zt = np.linalg.svd(U.T @ E)
            axes[:, i:j] = U @ (W @ Zt)
        i = j

    # Sign rule: positive third moment, else agreement with the current axis.
    sigma = np.sqrt(total)
    W = (V - centroid) @ axes
    if sign_rule == "third-moment":
        m3 = _third_moments(W, F)
    else:
        A_t = face_areas(W, F)
        c = W[F].mean(axis=1)
        m3 = (A_t @ (np.sign(c) * c * c)) / A_t.sum()
    for k in range(3):
        if abs(m3[k]) > 1e-9 * sigma**3:
            flip = m3[k] < 0
        else:
            flip = axes[np.argmax(np.abs(axes[:, k])), k] < 0
        if flip:
            axes[:, k] = -axes[:, k]
    return centroid, axes, 1.0 / sigma


def normalize(mesh: Mesh, sign_rule: str = "third-moment", *, rotate: bool = True) -> Mesh:
    """Normalize a mesh as the paper does: centre of mass, continuous PCA, unit variance.

    Parameters
    ----------
    mesh : Mesh
        Any mesh with positive area.
    sign_rule : {"third-moment", "vranic"}, default "third-moment"
        Orientation of the principal axes (see :func:`normalization_transform`).
    rotate : bool, default True
        False: centre and scale only, no PCA rotation (for the rotation-invariant descriptors,
        :mod:`template_descriptor.invariant`).

    Returns
    -------
    Mesh
        S' with the area-weighted centre of mass at the origin, the principal
        axes of the continuous covariance along x, y, z by decreasing variance,
        and σ² = (1/A) ∫_S |x|² dA = 1 (the *total* variance, i.e. the RMS
        distance of the surface from its centre is 1).  When the rotation is a
        reflection the faces are re-oriented so normals keep pointing outward.

    Notes
    -----
    See :func:`normalization_transform` for the sign rule and for meshes
    whose variances coincide.  ``normalize(normalize(S)) == normalize(S)``.

    Examples
    --------
    >>> import numpy as np
    >>> from template_descriptor.mesh import Mesh, normalize
    >>> V = np.array([[0, 0, 0], [2, 0, 0], [0, 1, 0], [0, 0, 3]], float)
    >>> F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> S = normalize(Mesh(V, F))
    >>> bool(np.allclose(normalize(S).vertices, S.vertices))
    True
    """
    centroid, axes, scale = normalization_transform(mesh.vertices, mesh.faces, sign_rule)
    if not rotate:
        return Mesh((mesh.vertices - centroid) * scale, mesh.faces, mesh.name)
    V = ((mesh.vertices - centroid) @ axes) * scale
    F = mesh.faces
    if np.linalg.det(axes) < 0:
        F = F[:, [0, 2, 1]]
    return Mesh(V, F, mesh.name)


# ----------------------------------------------------------------- topology


def remove_unreferenced_vertices(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Remove vertices no face uses, reindexing the faces.

    Returns ``(V, F, n_dropped)``; with out-of-range indices nothing is
    changed, so that validation reports them.
    """
    if F.size and (F.min() < 0 or F.max() >= V.shape[0]):
        return V, F, 0
    used = np.zeros(V.shape[0], dtype=bool)
    used[F.ravel()] = True
    if used.all():
        return V, F, 0
    remap = np.cumsum(used) - 1
    return V[used], remap[F], int((~used).sum())


def geometry_sha256(V: np.ndarray, F: np.ndarray, *extra: bytes) -> str:
    """Hex SHA-256 of a mesh's geometry: the float64 vertex bytes, the int64 face bytes, then ``extra``.

    The one geometry hash of the package (template provenance, template fingerprints).
    """
    import hashlib

    h = hashlib.sha256()
    h.update(np.ascontiguousarray(V, np.float64).tobytes())
    h.update(np.ascontiguousarray(F, np.int64).tobytes())
    for b in extra:
        h.update(b)
    return h.hexdigest()



def _edges(F: np.ndarray) -> np.ndarray:
    return np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]], axis=0)


def subdivide_midpoints(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split every triangle 1:4 at its edge midpoints; the surface (and each face's orientation) is unchanged.

    Unlike ``igl.upsample`` it takes any triangle set: an edge shared by three or more faces (non-manifold)
    gets one midpoint like any other.

    Parameters
    ----------
    V : (n, 3) float array
    F : (m, 3) int array

    Returns
    -------
    V2 : (n + e, 3) float64
        ``V`` followed by the midpoints of the e distinct edges.
    F2 : (4m, 3) int64

    Examples
    --------
    >>> V = np.eye(3); F = np.array([[0, 1, 2]])
    >>> V2, F2 = subdivide_midpoints(V, F)
    >>> V2.shape, F2.shape, float(face_areas(V2, F2).sum() / face_areas(V, F).sum())
    ((6, 3), (4, 3), 1.0)
    """
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    m = F.shape[0]
    E = np.sort(_edges(F), axis=1)  # edges (a, b), (b, c), (c, a) of every face, in that order
    uniq, inv = np.unique(E, axis=0, return_inverse=True)
    mid = V.shape[0] + inv.reshape(3, m)  # mid[0]: ab, mid[1]: bc, mid[2]: ca
    V2 = np.vstack([V, 0.5 * (V[uniq[:, 0]] + V[uniq[:, 1]])])
    a, b, c = F.T
    ab, bc, ca = mid
    F2 = np.vstack([np.column_stack(t) for t in ((a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca))])
    return V2, F2


def edge_manifold_report(F: np.ndarray) -> dict:
    """Counts that decide whether a triangle mesh is closed and edge-manifold.

    Parameters
    ----------
    F : (m, 3) int

    Returns
    -------
    dict
        ``boundary_edges`` (edges with one face), ``nonmanifold_edges`` (more
        than two faces), ``inconsistent_edges`` (two faces traversing the edge
        in the same direction), ``degenerate_faces`` (repeated vertex index),
        ``duplicate_faces`` (same vertex set twice).
    """
    F = np.asarray(F, np.int64)
    n = int(F.max()) + 1 if F.size else 0
    E = _edges(F)
    lo, hi = np.minimum(E[:, 0], E[:, 1]), np.maximum(E[:, 0], E[:, 1])
    key = lo * n + hi  # one int64 per undirected edge (n² < 2⁶³ for any mesh we accept)
    _, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    # orientation: +1 if the directed edge goes from low to high index
    direction = np.where(E[:, 0] < E[:, 1], 1, -1)
    dir_sum = np.bincount(inv, weights=direction, minlength=counts.shape[0])
    two = counts == 2
    degenerate = int(((F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])).sum())
    fs = np.sort(F, axis=1)
    if n < 2_000_000:  # n³ < 2⁶³: one int64 per face
        n_dup = fs.shape[0] - np.unique((fs[:, 0] * n + fs[:, 1]) * n + fs[:, 2]).shape[0]
    else:
        n_dup = fs.shape[0] - np.unique(fs, axis=0).shape[0]
    return {
        "boundary_edges": int((counts == 1).sum()),
        "nonmanifold_edges": int((counts > 2).sum()),
        "inconsistent_edges": int((two & (dir_sum != 0)).sum()),
        "degenerate_faces": degenerate,
        "duplicate_faces": int(n_dup),
    }


def is_closed_manifold(F: np.ndarray) -> bool:
    """True when every edge has exactly two consistently oriented faces and no face repeats."""
    return not any(edge_manifold_report(F).values())


#: What to do about an open or non-manifold model before mean-value interpolation.
OPEN_MESH_ADVICE = "repair it (e.g. close holes) or use mapping='shepard' or mapping='projection', which accept it"


def require_closed_manifold(mesh: Mesh, purpose: str = "mean-value interpolation",
                            advice: str = OPEN_MESH_ADVICE) -> None:
    """Raise :class:`MeshError` unless the mesh is closed and edge-manifold.

    The message names the defect, what needs it (``purpose``) and what to do (``advice``: by default,
    the mappings that accept open meshes).
    """
    rep = edge_manifold_report(mesh.faces)
    problems = [f"{v} {k.replace('_', ' ')}" for k, v in rep.items() if v]
    if problems:
        label = f"mesh {mesh.name!r}" if mesh.name else "mesh"
        raise MeshError(
            f"{label} is not a closed, edge-manifold, consistently oriented surface "
            f"({', '.join(problems)}), which {purpose} needs; {advice}"
        )


def warn_if_several_pieces(mesh: Mesh) -> int:
    """Log (at info level) when a mesh has several connected pieces (allowed); returns their number."""
    n = int(np.unique(connected_components(mesh.faces, mesh.n_vertices)).size)
    if n > 1:
        log.info("%s has %d connected pieces; they are described together as one surface",
                    f"mesh {mesh.name!r}" if mesh.name else "the mesh", n)
    return n


def connected_components(F: np.ndarray, n_vertices: int | None = None) -> np.ndarray:
    """Component label per vertex (faces sharing a vertex are connected); (n,) int."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as _cc

    F = np.asarray(F, np.int64)
    n = int(F.max()) + 1 if n_vertices is None else int(n_vertices)
    E = _edges(F)
    A = coo_matrix((np.ones(E.shape[0]), (E[:, 0], E[:, 1])), shape=(n, n))
    _, labels = _cc(A, directed=False)
    return labels


# ----------------------------------------------------------------- primitives


def _outward_from_origin(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """The faces of a star-shaped mesh around the origin, each turned so its normal points away from it."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    inward = np.einsum("ij,ij->i", np.cross(b - a, c - a), a + b + c) < 0
    F[inward] = F[inward][:, [0, 2, 1]]
    return F


def icosphere(level: int = 3, radius: float = 1.0) -> Mesh:
    """The icosahedron subdivided ``level`` times (1:4 at edge midpoints), its vertices pushed onto the sphere.

    It has 10·4^level + 2 vertices (642 at level 3) and the icosahedron's symmetry, so its Laplace–Beltrami
    eigenvalues come in clusters of the continuous sphere's multiplicities 2l + 1 for the low degrees l
    (:mod:`template_descriptor.invariant`).

    Examples
    --------
    >>> S = icosphere(3)
    >>> S.n_vertices, S.n_faces, bool(np.allclose(np.linalg.norm(S.vertices, axis=1), 1.0))
    (642, 1280, True)
    """
    level = int(level)
    if level < 0:
        raise ParameterError(f"icosphere level must be >= 0, got {level}")
    t = (1.0 + np.sqrt(5.0)) / 2.0
    V = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], np.float64)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], np.int64)
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    for _ in range(level):
        V, F = subdivide_midpoints(V, F)
        V /= np.linalg.norm(V, axis=1, keepdims=True)
    return Mesh(radius * V, _outward_from_origin(V, F), name=f"icosphere{level}")


def sphere_mesh(n: int = 500, radius: float = 1.0) -> Mesh:
    """A closed triangulated sphere with ``n`` nearly uniform vertices.

    The vertices are a Fibonacci (golden-angle) point set on the sphere of the
    given radius; the faces are their convex hull (scipy's Qhull), oriented
    outward.  Deterministic: the same ``n`` always gives the same mesh.

    Parameters
    ----------
    n : int, default 500
        Number of vertices (>= 4).
    radius : float, default 1.0

    Returns
    -------
    Mesh
    """
    from scipy.spatial import ConvexHull

    if n < 4:
        raise ParameterError(f"a sphere mesh needs at least 4 vertices, got n={n}")
    i = np.arange(n, dtype=np.float64) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    V = radius * np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
    F = ConvexHull(V).simplices.astype(np.int64)
    return Mesh(V, _outward_from_origin(V, F), name="sphere")


def decimate(V: np.ndarray, F: np.ndarray, target_faces: int, *, agg: float = 7.0) -> tuple[np.ndarray, np.ndarray]:
    """Quadric edge-collapse decimation (fast-simplification) to ``target_faces`` triangles.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    target_faces : int
        Number of faces to reduce to (0 < target_faces <= m).
    agg : float, default 7.0
        fast-simplification's aggressiveness (its default).

    Returns
    -------
    V : (n', 3) float64
    F : (m', 3) int64
        Unreferenced vertices removed.  Nothing is checked here: see
        :func:`template_problems`.
    """
    import fast_simplification

    V = np.array(V, dtype=np.float64, order="C")  # writable C copies (Mesh arrays are read-only)
    F = np.array(F, dtype=np.int64, order="C")
    if not 0 < target_faces <= F.shape[0]:
        raise ParameterError(f"target_faces must be in 1..{F.shape[0]}, got {target_faces}")
    P, T = fast_simplification.simplify(V, F, target_count=int(target_faces), agg=agg)
    P = np.asarray(P, dtype=np.float64)
    T = np.asarray(T, dtype=np.int64).reshape(-1, 3)
    return remove_unreferenced_vertices(P, T)[:2]
