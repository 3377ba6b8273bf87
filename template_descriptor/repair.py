"""Mesh repair: make meshes as users have them closed and consistently oriented, or say why not.

Mean-value interpolation (the default mapping) needs a closed, edge-manifold,
consistently oriented surface S.  Meshes from other tools often are not,
although they describe a closed shape: STL files store each triangle's
vertices separately, CAD exports hold duplicate or flipped faces, scans have
small holes, decimation leaves a non-manifold edge.  :func:`repair` fixes what
it can at one of three levels and reports what it changed:

``"none"``
    Nothing is changed.
``"basic"``
    Vertices closer than ``weld_tolerance`` × the bounding-box diagonal are
    welded; faces with a repeated vertex (degenerate) and repeated faces
    (duplicate) are dropped, then vertices no face uses; faces are oriented
    consistently (by propagation across the edges with two faces) and each
    closed piece outward (positive signed volume; a piece enclosed by another,
    a cavity, inward).  All of it in NumPy/SciPy; the vertex coordinates are
    never moved (a welded group keeps its first vertex).
``"full"``
    ``basic``, then, if the mesh is still not closed and edge-manifold or has
    self-intersecting triangles: small open pieces (below
    ``TINY_PIECE_AREA`` of the area) are dropped and MeshFix (Attene 2010,
    through pymeshfix, the optional ``repair`` extra) fills the holes, removes
    non-manifold parts and self-intersections.

A mesh that needs no repair -- closed, edge-manifold, consistently oriented
outward, no degenerate, duplicate or unused elements -- is returned as the
very same object, so its descriptor is bit-identical with or without repair.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field

import numpy as np

from .errors import MeshError, ParameterError
from .mesh import Mesh, connected_components, edge_manifold_report, face_areas, remove_unreferenced_vertices

log = logging.getLogger(__name__)

__all__ = [
    "LEVELS",
    "WELD_TOLERANCE",
    "TINY_PIECE_AREA",
    "RepairReport",
    "repair",
    "repair_for",
    "closed_defects",
    "repair_advice",
    "require_closed",
    "signed_volume",
]

#: Repair levels, from none to most.
LEVELS = ("none", "basic", "full")

#: Vertices closer than this fraction of the bounding-box diagonal are welded by "basic".
WELD_TOLERANCE = 1e-6

#: "full" drops open pieces whose area is below this fraction of the mesh's area before MeshFix.
TINY_PIECE_AREA = 0.01

#: Nesting (cavity) tests are skipped for meshes with more closed pieces than this.
MAX_NESTING_PIECES = 50


@dataclass
class RepairReport:
    """What :func:`repair` changed, as counts.

    Attributes
    ----------
    level : str
        The level asked for.
    vertices_before, faces_before, vertices_after, faces_after : int
    welded_vertices : int
        Vertices merged into another within the weld tolerance.
    degenerate_faces, duplicate_faces : int
        Faces dropped because a vertex repeats, or because the same vertex set
        came earlier.
    unreferenced_vertices : int
        Vertices dropped because no face used them.
    flipped_faces : int
        Faces reversed to make the orientation consistent and outward.
    dropped_pieces : int
        Small open pieces dropped ("full").
    meshfix : bool
        Whether MeshFix was run ("full").
    self_intersections : int
        Intersecting triangles found before MeshFix (-1: not checked).
    remaining : list of str
        Defects still present (empty when the mesh is closed and edge-manifold).
    """

    level: str
    vertices_before: int = 0
    faces_before: int = 0
    vertices_after: int = 0
    faces_after: int = 0
    welded_vertices: int = 0
    degenerate_faces: int = 0
    duplicate_faces: int = 0
    unreferenced_vertices: int = 0
    flipped_faces: int = 0
    dropped_pieces: int = 0
    meshfix: bool = False
    self_intersections: int = -1
    remaining: list[str] = field(default_factory=list)

    _COUNTS = ("welded_vertices", "degenerate_faces", "duplicate_faces", "unreferenced_vertices",
               "flipped_faces", "dropped_pieces")

    @property
    def changed(self) -> bool:
        """True when the mesh was modified."""
        return self.meshfix or any(getattr(self, k) for k in self._COUNTS)

    def summary(self) -> str:
        """One line naming what changed (and what remains)."""
        parts = [f"{getattr(self, k)} {k.replace('_', ' ')}" for k in self._COUNTS if getattr(self, k)]
        if self.meshfix:
            parts.append(f"MeshFix ({self.vertices_after} vertices, {self.faces_after} faces)")
        text = f"repair {self.level}: " + (", ".join(parts) if parts else "nothing to repair")
        if self.remaining:
            text += f"; still {', '.join(self.remaining)}"
        return text

    def to_dict(self) -> dict:
        """A JSON-able dict of every field."""
        return asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)


# ------------------------------------------------------------------- checks


def signed_volume(V: np.ndarray, F: np.ndarray) -> float:
    """Signed volume Σ det(a, b, c) / 6 enclosed by the triangles (positive when oriented outward)."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def closed_defects(F: np.ndarray) -> list[str]:
    """The defects that keep a mesh from being closed, edge-manifold and consistently oriented, in words."""
    return [f"{v} {k.replace('_', ' ')}" for k, v in edge_manifold_report(F).items() if v]


def repair_advice(defects: list[str], level: str, mapping: str | None = "mean-value") -> str:
    """Advice that fits the defects and the repair level already used.

    With ``mapping="mean-value"`` the mappings that accept open meshes are named too; ``mapping=None``
    (a template, which must be closed whatever the mapping) leaves them out.
    """
    if level == "none":
        text = "use repair='basic' or repair='full' (CLI: --repair basic|full)"
    elif level == "basic":
        holes = any("boundary" in d or "nonmanifold" in d for d in defects)
        what = "closes holes and resolves non-manifold edges" if holes else "resolves what basic cannot"
        text = f"use repair='full' (CLI: --repair full), which {what} with MeshFix"
    else:
        text = ("the defect remains after the full repair: fix the model in a mesh editor (close its holes, "
                "remove the non-manifold parts)")
    if mapping == "mean-value":
        text += (", or use mapping='shepard' or mapping='projection' (CLI: -m shepard / -m projection), "
                 "which accept open meshes")
    return text


def require_closed(mesh: Mesh, level: str = "none", purpose: str = "mean-value interpolation") -> None:
    """Raise :class:`MeshError` naming the defect and the advice that fits ``level`` unless ``mesh`` is closed."""
    defects = closed_defects(mesh.faces)
    if defects:
        label = f"mesh {mesh.name!r}" if mesh.name else "mesh"
        after = "" if level == "none" else f" after repair {level!r}"
        raise MeshError(f"{label} is not a closed, edge-manifold, consistently oriented surface{after} "
                        f"({', '.join(defects)}), which {purpose} needs; {repair_advice(defects, level)}")


# ------------------------------------------------------------------- steps


def _weld(V: np.ndarray, F: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Merge vertices closer than ``tol`` (transitively); each group keeps its lowest-index vertex."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as cc
    from scipy.spatial import cKDTree

    if tol <= 0 or V.shape[0] < 2:
        return V, F, 0
    pairs = cKDTree(V).query_pairs(tol, output_type="ndarray")
    if pairs.shape[0] == 0:
        return V, F, 0
    n = V.shape[0]
    A = coo_matrix((np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = cc(A, directed=False)
    # representative: the first vertex of each group; keep the order of first occurrence
    first = np.full(labels.max() + 1, n, dtype=np.int64)
    np.minimum.at(first, labels, np.arange(n))
    keep = np.zeros(n, dtype=bool)
    keep[first] = True
    new_index = np.cumsum(keep) - 1
    remap = new_index[first[labels]]
    return V[keep], remap[F], int(n - keep.sum())


def _drop_degenerate_and_duplicate(F: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Drop faces with a repeated vertex, and repeated faces (the first of each vertex set is kept).

    A face repeated with the opposite orientation is a back-to-back pair that encloses nothing, as an
    edge collapse leaves it (fast-simplification does): when every edge of the kept face then has an
    odd number of faces (3: two of the surface and itself; 1: only itself), the kept face goes too,
    which leaves every one of those edges with two faces or none.
    """
    degenerate = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    F = F[~degenerate]
    if F.shape[0] == 0:
        return F, int(degenerate.sum()), 0
    S = np.sort(F, axis=1)
    _, first, inverse = np.unique(S, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    keep = np.zeros(F.shape[0], dtype=bool)
    keep[first] = True
    # orientation of each face relative to its sorted vertex set: even (+1) or odd (-1) permutation
    even = ((F == S).all(axis=1) | (F == np.roll(S, 1, axis=1)).all(axis=1) | (F == np.roll(S, -1, axis=1)).all(axis=1))
    orient = np.where(even, 1, -1)
    both = np.zeros(first.shape[0], dtype=bool)
    np.logical_or.at(both, inverse, orient != orient[first][inverse])
    if both.any():
        G = F[keep]
        E = np.sort(np.concatenate([G[:, [0, 1]], G[:, [1, 2]], G[:, [2, 0]]]), axis=1)
        n = int(F.max()) + 1
        _, e_inv, e_cnt = np.unique(E[:, 0] * n + E[:, 1], return_inverse=True, return_counts=True)
        per_face = e_cnt[e_inv.ravel()].reshape(3, -1).T  # faces' edge counts, in G's order
        kept_index = np.flatnonzero(keep)
        group_of_kept = inverse[kept_index]
        drop = both[group_of_kept] & (per_face % 2 == 1).all(axis=1)  # then every edge count is even
        keep[kept_index[drop]] = False
    return F[keep], int(degenerate.sum()), int((~keep).sum())


def _orient_consistently(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which faces to flip so that neighbours across each two-face edge traverse it in opposite directions.

    Returns the flip mask and the patch label of each face (faces connected
    through two-face edges).  In each patch the first face keeps its
    orientation; a patch that cannot be oriented (a Möbius-like strip) is
    oriented along a spanning tree.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order
    from scipy.sparse.csgraph import connected_components as cc

    m = F.shape[0]
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]], axis=0)
    face = np.tile(np.arange(m), 3)
    n = int(F.max()) + 1
    key = np.minimum(E[:, 0], E[:, 1]) * n + np.maximum(E[:, 0], E[:, 1])
    order = np.argsort(key, kind="stable")
    ks = key[order]
    starts = np.flatnonzero(np.concatenate(([True], ks[1:] != ks[:-1])))
    counts = np.diff(np.append(starts, ks.shape[0]))
    two = starts[counts == 2]
    h0, h1 = order[two], order[two + 1]  # the two half-edges of each two-face edge
    f0, f1 = face[h0], face[h1]
    same = E[h0, 0] == E[h1, 0]  # same direction: the pair is inconsistent
    A = coo_matrix((np.ones(f0.shape[0]), (f0, f1)), shape=(m, m)).tocsr()
    A = A + A.T
    n_patch, patch = cc(A, directed=False)
    # parity per face: the XOR of "same" along the BFS tree from the patch's first face
    rel = {}
    for a, b, s in zip(f0.tolist(), f1.tolist(), same.tolist()):
        rel[(a, b)] = s
        rel[(b, a)] = s
    flip = np.zeros(m, dtype=bool)
    for root in np.unique(patch, return_index=True)[1]:
        nodes, pred = breadth_first_order(A, int(root), directed=False, return_predecessors=True)
        for f in nodes[1:].tolist():
            p = int(pred[f])
            flip[f] = flip[p] ^ rel[(p, f)]
    return flip, patch


def _outward(V: np.ndarray, F: np.ndarray, patch: np.ndarray, all_closed: bool = False) -> np.ndarray:
    """Per closed patch: flip it when its signed volume has the wrong sign (outward, cavities inward).

    ``all_closed``: the caller knows every patch is closed (the check is then skipped).
    """
    labels = np.unique(patch)
    closed = []
    for lab in labels:
        if all_closed or not edge_manifold_report(F[patch == lab])["boundary_edges"]:
            closed.append(lab)
    if not closed:
        return np.zeros(F.shape[0], dtype=bool)
    vols = {lab: signed_volume(V, F[patch == lab]) for lab in closed}
    depth = dict.fromkeys(closed, 0)
    if 1 < len(closed) <= MAX_NESTING_PIECES:
        import igl

        for lab in closed:
            Fp = F[patch == lab]
            probe = V[Fp[0]].mean(axis=0, keepdims=True)  # a point on this piece
            for other in closed:
                if other == lab:
                    continue
                Fo = np.ascontiguousarray(F[patch == other])
                w = float(np.asarray(igl.winding_number(np.ascontiguousarray(V), Fo, probe)).ravel()[0])
                if abs(w) > 0.5:
                    depth[lab] += 1
    flip = np.zeros(F.shape[0], dtype=bool)
    for lab in closed:
        want = 1.0 if depth[lab] % 2 == 0 else -1.0
        if vols[lab] * want < 0:
            flip |= patch == lab
    return flip


def _has_close_vertices(V: np.ndarray, weld_tolerance: float) -> bool:
    from scipy.spatial import cKDTree

    tol = weld_tolerance * float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    return tol > 0 and cKDTree(V).query_pairs(tol, output_type="ndarray").shape[0] > 0


def _needs_basic(mesh: Mesh, weld_tolerance: float = WELD_TOLERANCE) -> bool:
    """Whether "basic" would change anything: a defect, an unused vertex, vertices to weld, a piece inside out."""
    rep = edge_manifold_report(mesh.faces)
    if any(rep.values()):
        return True
    used = np.zeros(mesh.n_vertices, dtype=bool)
    used[mesh.faces.ravel()] = True
    if not used.all():
        return True
    if _has_close_vertices(mesh.vertices, weld_tolerance):
        return True
    patch = connected_components(mesh.faces, mesh.n_vertices)[mesh.faces[:, 0]]
    return bool(_outward(mesh.vertices, mesh.faces, patch, all_closed=True).any())


def _basic(V: np.ndarray, F: np.ndarray, rep: RepairReport, weld_tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    V, F, rep.welded_vertices = _weld(V, F, weld_tolerance * diag)
    F, rep.degenerate_faces, rep.duplicate_faces = _drop_degenerate_and_duplicate(F)
    if F.shape[0] == 0:
        raise MeshError("repair: every face is degenerate or a duplicate; nothing is left to describe")
    V, F, rep.unreferenced_vertices = remove_unreferenced_vertices(V, F)
    flip, patch = _orient_consistently(F)
    G = F.copy()
    G[flip] = G[flip][:, [0, 2, 1]]
    out = _outward(V, G, patch)
    G[out] = G[out][:, [0, 2, 1]]
    rep.flipped_faces = int((flip ^ out).sum())
    return V, G


def _self_intersections(V: np.ndarray, F: np.ndarray) -> int:
    import pymeshfix

    t = pymeshfix.PyTMesh()
    t.set_quiet(True)
    t.load_array(np.ascontiguousarray(V, np.float64), np.ascontiguousarray(F, np.int32))
    return int(t.select_intersecting_triangles().shape[0])


def _drop_tiny_open_pieces(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    labels = connected_components(F, V.shape[0])[F[:, 0]]
    pieces = np.unique(labels)
    if pieces.shape[0] < 2:
        return V, F, 0
    A = face_areas(V, F)
    total = A.sum()
    drop = np.zeros(F.shape[0], dtype=bool)
    n = 0
    for lab in pieces:
        sel = labels == lab
        if A[sel].sum() < TINY_PIECE_AREA * total and edge_manifold_report(F[sel])["boundary_edges"]:
            drop |= sel
            n += 1
    if not n:
        return V, F, 0
    V2, F2, _ = remove_unreferenced_vertices(V, F[~drop])
    return V2, F2, n


def _meshfix(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    try:
        import pymeshfix
    except ImportError:
        raise MeshError("repair='full' needs pymeshfix (pip install 'template-descriptor[repair]' "
                        "or pip install pymeshfix)") from None
    t = pymeshfix.PyTMesh()
    t.set_quiet(True)
    t.load_array(np.ascontiguousarray(V, np.float64), np.ascontiguousarray(F, np.int32))
    t.fill_small_boundaries(0, True)
    t.clean(10, 3)
    P, T = t.return_arrays()
    return np.asarray(P, np.float64), np.asarray(T, np.int64).reshape(-1, 3)


# -------------------------------------------------------------------- entry


def repair_for(mesh: Mesh, level: str, *, needs_closed: bool, label: str | None = None) -> tuple[Mesh, RepairReport]:
    """:func:`repair` as the pipeline uses it: log one line when something changed, then check closedness.

    Parameters
    ----------
    mesh : Mesh
    level : {"none", "basic", "full"}
    needs_closed : bool
        The mapping needs a closed surface (mean-value): raise :class:`MeshError` naming what remains
        and advice that fits ``level`` (see :func:`require_closed`).
    label : str, optional
        How the log line names the model (default: the mesh's name).
    """
    R, rep = repair(mesh, level)
    if rep.changed:
        log.warning("%s: %s", label or mesh.name or "mesh", rep.summary())
    if needs_closed:
        require_closed(R, level)
    return R, rep



def repair(mesh: Mesh, level: str = "basic", *, weld_tolerance: float = WELD_TOLERANCE) -> tuple[Mesh, RepairReport]:
    """Repair a mesh at a level; returns the repaired mesh and what changed.

    Parameters
    ----------
    mesh : Mesh
        The model S.
    level : {"none", "basic", "full"}, default "basic"
        See the module notes.
    weld_tolerance : float, default 1e-6
        Welding distance as a fraction of the bounding-box diagonal ("basic" and "full").

    Returns
    -------
    Mesh
        ``mesh`` itself when nothing needed repair (bit-identical descriptors),
        else a new mesh with the same name.
    RepairReport
        The counts of what changed and the defects that remain.

    Raises
    ------
    ParameterError
        On an unknown level.
    MeshError
        If nothing is left (every face degenerate), or "full" is asked for
        without pymeshfix installed.

    Examples
    --------
    >>> from template_descriptor.mesh import sphere_mesh
    >>> S = sphere_mesh(100)
    >>> T, rep = repair(S.copy_with(faces=S.faces[:, ::-1]), "basic")   # inside out
    >>> rep.flipped_faces == S.n_faces, repair(S)[0] is S
    (True, True)
    """
    if level not in LEVELS:
        raise ParameterError(f"unknown repair level {level!r}; choose one of {', '.join(LEVELS)}")
    if not np.isfinite(weld_tolerance) or weld_tolerance < 0:
        raise ParameterError(f"weld_tolerance must be a finite number >= 0, got {weld_tolerance}")
    rep = RepairReport(level, mesh.n_vertices, mesh.n_faces, mesh.n_vertices, mesh.n_faces)
    needs_basic = level != "none" and _needs_basic(mesh, weld_tolerance)
    if level == "none" or (level == "basic" and not needs_basic):
        rep.remaining = closed_defects(mesh.faces) if level == "none" else []
        return mesh, rep
    V, F = np.array(mesh.vertices), np.array(mesh.faces)
    if needs_basic:
        V, F = _basic(V, F, rep, weld_tolerance)
    if level == "full":
        rep.self_intersections = _self_intersections(V, F)
        if closed_defects(F) or rep.self_intersections:
            V, F, rep.dropped_pieces = _drop_tiny_open_pieces(V, F)
            V, F = _meshfix(V, F)
            if F.shape[0] == 0:
                raise MeshError("repair full: MeshFix left no faces (the mesh is too broken to repair)")
            rep.meshfix = True
            if _needs_basic(Mesh(V, F), weld_tolerance):
                V, F = _basic(V, F, RepairReport(level), weld_tolerance)
    if not rep.changed:
        rep.remaining = closed_defects(mesh.faces)
        return mesh, rep
    out = Mesh(V, F, mesh.name)
    rep.vertices_after, rep.faces_after = out.n_vertices, out.n_faces
    rep.remaining = closed_defects(out.faces)
    return out, rep
