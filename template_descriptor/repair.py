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
``"auto"`` (the default)
    ``basic``; then, only for the families that need a closed surface (the
    mean-value mapping) and only when the mesh is not closed after ``basic``,
    the least invasive step that closes it (:func:`close_surface`): MeshFix's
    hole filling (Attene 2010, through pymeshfix; each open piece on its own)
    for a holed surface (:func:`holed_surface`: a scan with holes, an end cut
    off), else a watertight remesh (Huang, Su, Guibas 2018, through
    point-cloud-utils) for polygon soups, open single-sided surfaces and
    meshes with non-manifold edges.  Every step's result is checked against its input
    (:func:`survival`: the area it keeps, its bounding box, the Hausdorff
    distance); a step that loses the model is not taken, and when none keeps it
    the model is refused.  The other families get the ``basic`` mesh as it is,
    or, where a soup was remeshed, the remesh.
``"full"``
    ``basic``, then, if the mesh is still not closed and edge-manifold or has
    self-intersecting triangles: small open pieces (below
    ``TINY_PIECE_AREA`` of the area) are dropped and MeshFix fills the holes,
    removes non-manifold parts and self-intersections; a result that does not
    keep the model (:func:`survival`) is refused.

A mesh that needs no repair -- closed, edge-manifold, consistently oriented
outward, no degenerate, duplicate or unused elements -- is returned as the
very same object, so its descriptor is bit-identical with or without repair.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from .errors import MeshError, ParameterError
from .families import names
from .mesh import (
    Mesh,
    connected_components,
    decimate,
    edge_manifold_report,
    face_areas,
    normalization_transform,
    remove_unreferenced_vertices,
)

log = logging.getLogger(__name__)

__all__ = [
    "LEVELS",
    "KEPT_AREA",
    "LOST_AREA",
    "BBOX_CHANGE",
    "close_surface",
    "hole_caps",
    "holed_surface",
    "modelled_holes",
    "HOLE_CAP_AREA",
    "OPENING_CAP",
    "SLIT_SHAPE",
    "ROUND_SHAPE",
    "HOLED_MAIN_PIECE",
    "prepare",
    "soup_mesh",
    "survival",
    "WELD_TOLERANCE",
    "TINY_PIECE_AREA",
    "RepairReport",
    "remeshed_shares",
    "repair",
    "repair_for",
    "closed_defects",
    "repair_advice",
    "require_closed",
    "signed_volume",
]

#: Repair levels, from none to most.
LEVELS = ("none", "basic", "auto", "full")

#: Raised whenever a change to the repair code can change what a model is described on; it is part of the
#: descriptor cache's keys, so that cached descriptors of repaired models are never reused across such a
#: change (2: hole filling first, nesting judged on 16 vertices, the remesh in the principal-axes frame;
#: 3: MeshFix's cleaning no longer a step (a mesh that hole filling does not close is remeshed), the
#: remesh at 1,000 faces and decimated with folds dropped or by link-condition collapse; 4: holed surfaces
#: (:func:`holed_surface`) told from soups by their holes' caps: every hole filled, the peers on the mesh as is;
#: 5: the peers of a holed surface whose holes look modelled (:func:`modelled_holes`) on the watertight remesh).
REPAIR_REVISION = 5

#: A repair keeps the model when at least this fraction of the input's area lies near its result...
KEPT_AREA = 0.9
#: ...and its bounding-box diagonal changes by at most this fraction.
BBOX_CHANGE = 0.1
#: A watertight remesh that keeps less than KEPT_AREA but at least this fraction (bounding box kept) is
#: taken as the last step with a warning in the record and the log (the lost part is typically geometry
#: inside the closed hull: interior walls, parts sunk into others); below it the model is refused.
LOST_AREA = 0.5
#: "Near" for MeshFix and for the remesh: these fractions of the input's bounding-box diagonal.
NEAR_MESHFIX = 0.01
NEAR_REMESH = 0.05
#: A *holed surface* -- a scan with holes, a model with an end cut off -- is told from a soup by its holes'
#: caps: with no non-manifold edge, the vector areas ½|Σ p_i × p_(i+1)| of its boundary loops (the area of a
#: flat cap over each hole) add up to at most this fraction of its area.  Its holes are filled for the
#: mean-value mapping, whatever their size, and the peers take it as it is.  An open sheet, a bowl or a cup
#: has caps of a third of its area or more; scans of closed models and holed copies of Watertight with
#: 5-40 holes and a cut-off end at most 0.15 (docs/repair.md, results/holed.md).
HOLE_CAP_AREA = 0.2
#: ...and its holes are in one surface: the largest open piece holds at least this fraction of the open
#: pieces' area (a scan's fragments aside; closed pieces beside it do not count).  A model of many open parts
#: (a table and its legs, glasses and their lenses) is a soup: on shapedb-dev its families retrieve better on
#: the remesh (results/holed.md).
HOLED_MAIN_PIECE = 0.9
#: The holes of a holed surface *look modelled* (:func:`modelled_holes`) -- left by whoever made a web model,
#: not by a scanner -- where one hole's cap is more than this fraction of the area (an opening: the mouth of a
#: cup, a bottle or a vase)...
OPENING_CAP = 0.05
#: ...or the holes' isoperimetric quotient 4π·cap / perimeter², averaged over the loops weighted by their
#: length, is below this (slits: parts that meet along a seam they do not share; a slit's cap is ~0)...
SLIT_SHAPE = 0.1
#: ...or above this (round, regular openings: a regular polygon of 7 sides or more has 0.935 or more; a hexagon,
#: one vertex's ring of faces missing from a regular mesh, 0.907).  The holes a scanner leaves are ragged:
#: 0.22-0.58 on holed copies of Watertight and of the shared-pose humans (5 of 447 models below 0.1, none above
#: 0.9; their largest cap at most 0.048), while 30 of shapedb-dev's 44 holed surfaces fall outside.  The peers
#: of such a model take the watertight remesh, as a soup's do: its classmates are mostly soups and open sheets,
#: remeshed, and on shapedb-dev Shape-DNA and D2 retrieve better so (results/holed.md).
ROUND_SHAPE = 0.93
#: Octree resolution of the watertight remesh (point-cloud-utils' ``make_mesh_watertight``).
REMESH_RESOLUTION = 2_000
#: The remesh is decimated to this many faces, or the input's face count if larger (so only inputs under
#: 1,000 faces get more faces than they had); on shapedb-dev 1,500, 2,500, 4,000 and 10,000 retrieved no
#: better and cost more (docs/repair.md, results/shapedb/auto_repair.md).
REMESH_FACES = 1_000
#: Surface samples of :func:`survival` (seeded).
SURVIVAL_SAMPLES = 4_000

#: Vertices closer than this fraction of the bounding-box diagonal are welded by "basic".
WELD_TOLERANCE = 1e-6

#: "full" drops open pieces whose area is below this fraction of the mesh's area before MeshFix.
TINY_PIECE_AREA = 0.01

#: Nesting (cavity) tests are skipped for meshes with more closed pieces than this.
MAX_NESTING_PIECES = 50
#: A closed piece lies inside another when most of this many of its vertices (spread over it) do: one
#: probe point would call a part that merely pokes into another (a table leg into its top) a cavity.
NEST_PROBES = 16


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
        Whether MeshFix was run ("full", or "auto" for the closed surface).
    self_intersections : int
        Intersecting triangles found before MeshFix (-1: not checked).
    remaining : list of str
        Defects still present (empty when the mesh is closed and edge-manifold).
    closed_by : str
        How the closed surface of the mean-value mapping was made: ``""`` (the mesh itself, or none
        needed), ``"meshfix"`` or ``"remesh"`` (``"auto"``).
    meshfix_cleaned : bool
        MeshFix also ran its cleaning (removal of self-intersections and degeneracies), not only its
        hole filling (``"full"``; ``"auto"`` fills holes only).
    closed_faces : int
        Faces of that closed surface (0 when it is the mesh itself).
    holed : bool
        The mesh after ``basic`` is a holed surface (:func:`holed_surface`: a scan with holes, an end cut
        off), not a soup: its holes are filled for the mean-value mapping and the peers take it as it is.
    modelled : bool
        A holed surface whose holes look modelled rather than scanned (:func:`modelled_holes`: an opening,
        slits, round cut-outs): the peers take its watertight remesh, as a soup's do (:func:`soup_mesh`).
    kept_area, bbox_change, hausdorff : float
        :func:`survival` of the closed surface against its input (NaN when no step ran); the
        Hausdorff distance as a fraction of the input's bounding-box diagonal.
    tried : list of str
        Steps tried and not taken, with the reason.
    warnings : list of str
        What a user should know about a step taken (a remesh that kept less than :data:`KEPT_AREA`).
    meshes : dict of str to str
        Per descriptor family, the mesh it was computed on (filled by
        :func:`~template_descriptor.pipeline.describe_model`): ``"as is"``, ``"cleaned"`` (``basic``),
        ``"repaired by MeshFix"`` (``full``), ``"holes filled"``, ``"remeshed"``, or ``"missing: <why>"`` for a
        family that could not describe the model (its block is NaN, marked missing; :meth:`meshes_line`).
    decimated_from : int
        Faces of the mesh as read, where it was above the face budget and decimated to it before repair
        (:func:`~template_descriptor.budget.within_budget`; the counts above are then the decimated mesh's);
        0 when it was within the budget.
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
    meshfix_cleaned: bool = False
    self_intersections: int = -1
    remaining: list[str] = field(default_factory=list)
    closed_by: str = ""
    closed_faces: int = 0
    holed: bool = False
    modelled: bool = False
    kept_area: float = float("nan")
    bbox_change: float = float("nan")
    hausdorff: float = float("nan")
    tried: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    meshes: dict[str, str] = field(default_factory=dict)
    decimated_from: int = 0

    _COUNTS = ("welded_vertices", "degenerate_faces", "duplicate_faces", "unreferenced_vertices",
               "flipped_faces", "dropped_pieces")

    @property
    def changed(self) -> bool:
        """True when the mesh was modified (or a closed surface made for the mean-value mapping)."""
        return (self.meshfix or bool(self.closed_by) or self.decimated_from > 0
                or any(getattr(self, k) for k in self._COUNTS))

    @property
    def step(self) -> str:
        """The most invasive step taken: ``"none"`` (unchanged), ``"basic"``, ``"meshfix"`` or ``"remesh"``."""
        if self.closed_by:
            return self.closed_by
        if self.meshfix:
            return "meshfix"
        return "basic" if any(getattr(self, k) for k in self._COUNTS) else "none"

    def summary(self) -> str:
        """One line naming what changed (and what remains)."""
        parts = [f"{getattr(self, k)} {k.replace('_', ' ')}" for k in self._COUNTS if getattr(self, k)]
        if self.decimated_from:
            parts.insert(0, f"decimated from {self.decimated_from} faces to {self.faces_before} (the face budget)")
        if self.meshfix and not self.closed_by:
            parts.append(f"MeshFix ({self.vertices_after} vertices, {self.faces_after} faces)")
        if self.closed_by:
            how = "a watertight remesh" if self.closed_by == "remesh" else "MeshFix's hole filling"
            parts.append(f"closed for mean-value by {how} ({self.closed_faces} faces, "
                         f"{100 * self.kept_area:.0f} % of the area kept, "
                         f"Hausdorff {100 * self.hausdorff:.1f} % of the diagonal)")
        text = f"repair {self.level}: " + (", ".join(parts) if parts else "nothing to repair")
        if self.remaining:
            text += f"; still {', '.join(self.remaining)}"
        if self.warnings:
            text += f"; warning: {'; '.join(self.warnings)}"
        return text

    @property
    def missing(self) -> dict[str, str]:
        """The families that could not describe the model, with why (from :attr:`meshes`)."""
        return {f: m.split(": ", 1)[1] if ": " in m else m for f, m in self.meshes.items() if m.startswith("missing")}

    @property
    def from_points(self) -> bool:
        """Whether some family saw points (the model was a point cloud: a scan), from :attr:`meshes`."""
        return any(m == "points" for m in self.meshes.values())

    def meshes_line(self) -> str:
        """One short line: which mesh each family saw, families with the same mesh together, e.g.
        ``meshes: template remeshed; shape-dna, d2 as is`` (``""`` for a record without :attr:`meshes`)."""
        groups: dict[str, list[str]] = {}
        order = names()  # the records' JSON sorts the keys: the families table's order
        for fam, what in sorted(self.meshes.items(), key=lambda kv: (order.index(kv[0]) if kv[0] in order
                                                                      else len(order), kv[0])):
            groups.setdefault(what, []).append(fam)
        return ("meshes: " + "; ".join(f"{', '.join(fams)} {what}" for what, fams in groups.items())
                if groups else "")

    def to_dict(self) -> dict:
        """A JSON-able dict of every field (NaN as None), with the step taken."""
        d = {k: (None if isinstance(v, float) and v != v else v) for k, v in asdict(self).items()}
        d["step"] = self.step
        return d

    @classmethod
    def from_dict(cls, d: dict) -> RepairReport:
        """The report of :meth:`to_dict` (keys of other versions ignored)."""
        names = {f for f in cls.__dataclass_fields__}
        return cls(**{k: (float("nan") if v is None and k in ("kept_area", "bbox_change", "hausdorff") else v)
                      for k, v in d.items() if k in names})

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)


def remeshed_shares(records: Sequence[str | dict | RepairReport | None], families: Sequence[str]) -> dict[str, float]:
    """Per family, the share of the models it described from a watertight remesh (:attr:`RepairReport.meshes`
    ``"remeshed"``): the input of :func:`~template_descriptor.retrieval.remesh_prior`.

    Parameters
    ----------
    records : sequence of JSON str, dict, RepairReport or None
        One repair record per model (:meth:`RepairReport.to_json`, as a batch and an index keep them); an empty
        or missing record (a descriptor given without its mesh, an index of an older format) counts as not
        remeshed.
    families : sequence of str

    Examples
    --------
    >>> soup = RepairReport(level="auto", meshes={"template": "remeshed", "views": "as is"}).to_json()
    >>> remeshed_shares([soup, "", None, soup], ["template", "views"])
    {'template': 0.5, 'views': 0.0}
    """
    counts = dict.fromkeys(families, 0)
    for r in records:
        if not r:
            continue
        meshes = (r.meshes if isinstance(r, RepairReport) else
                  (r if isinstance(r, dict) else json.loads(r)).get("meshes") or {})
        for f in counts:
            counts[f] += meshes.get(f) == "remeshed"
    n = len(records)
    return {f: (c / n if n else 0.0) for f, c in counts.items()}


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
    faces = {lab: F[patch == lab] for lab in np.unique(patch)}
    closed = {lab: Fp for lab, Fp in faces.items()
              if all_closed or not edge_manifold_report(Fp)["boundary_edges"]}
    if not closed:
        return np.zeros(F.shape[0], dtype=bool)
    vols = {lab: signed_volume(V, Fp) for lab, Fp in closed.items()}
    depth = dict.fromkeys(closed, 0)
    if 1 < len(closed) <= MAX_NESTING_PIECES:
        depth = _nesting_depths(V, closed)
    flip = np.zeros(F.shape[0], dtype=bool)
    for lab in closed:
        want = 1.0 if depth[lab] % 2 == 0 else -1.0
        if vols[lab] * want < 0:
            flip |= patch == lab
    return flip


def _nesting_depths(V: np.ndarray, closed: dict) -> dict:
    """How many other closed pieces each closed piece (``closed``: label -> its faces) lies inside: inside
    one when most of its :data:`NEST_PROBES` vertices have |winding number| > 1/2 with respect to it.

    One winding-number call per piece, for the probes of every other piece within its bounding box (a
    point outside a closed surface's bounding box has winding number 0).
    """
    import igl

    probes, owner = [], []
    for k, Fp in enumerate(closed.values()):
        used = np.unique(Fp)
        pick = np.linspace(0, used.size - 1, min(NEST_PROBES, used.size)).astype(int)
        probes.append(V[used[pick]])
        owner.append(np.full(pick.size, k))
    P, owner = np.ascontiguousarray(np.vstack(probes), np.float64), np.concatenate(owner)
    Vc = np.ascontiguousarray(V, np.float64)
    inside = np.zeros((P.shape[0], len(closed)), dtype=bool)
    for k, Fp in enumerate(closed.values()):
        Fo = np.ascontiguousarray(Fp, np.int64)
        Vo = V[Fo.ravel()]
        sel = (owner != k) & np.all((P >= Vo.min(axis=0)) & (P <= Vo.max(axis=0)), axis=1)
        if sel.any():
            w = np.abs(np.asarray(igl.winding_number(Vc, Fo, np.ascontiguousarray(P[sel])), np.float64).ravel())
            inside[sel, k] = w > 0.5
    depth = {}
    for k, lab in enumerate(closed):
        frac = inside[owner == k].mean(axis=0)  # per other piece: the share of this piece's probes inside it
        depth[lab] = int(np.sum(frac > 0.5))
    return depth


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
    return int(_tmesh(V, F).select_intersecting_triangles().shape[0])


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


def _tmesh(V: np.ndarray, F: np.ndarray):
    try:
        import pymeshfix
    except ImportError:
        raise MeshError("repair='auto'/'full' needs pymeshfix, a dependency of template-descriptor: "
                        "reinstall the package or run pip install pymeshfix") from None
    t = pymeshfix.PyTMesh()
    t.set_quiet(True)
    t.load_array(np.ascontiguousarray(V, np.float64), np.ascontiguousarray(F, np.int32))
    return t


def _fill_holes(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MeshFix's hole filling alone: every hole triangulated and refined; no vertex moves and no face is
    removed."""
    t = _tmesh(V, F)
    t.fill_small_boundaries(0, True)
    P, T = t.return_arrays()
    return np.asarray(P, np.float64), np.asarray(T, np.int64).reshape(-1, 3)


def _meshfix(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MeshFix: hole filling, then its cleaning (self-intersections and degeneracies removed, iteratively)."""
    t = _tmesh(V, F)
    t.fill_small_boundaries(0, True)
    t.clean(10, 3)
    P, T = t.return_arrays()
    return np.asarray(P, np.float64), np.asarray(T, np.int64).reshape(-1, 3)


# ------------------------------------------------------------- closing ("auto")


def _surface_samples(V: np.ndarray, F: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """n area-uniform samples of a triangle mesh (seeded)."""
    A = face_areas(V, F)
    rng = np.random.default_rng(seed)
    t = rng.choice(F.shape[0], n, p=A / A.sum())
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    a, b, c = V[F[t, 0]], V[F[t, 1]], V[F[t, 2]]
    return (1 - r1)[:, None] * a + (r1 * (1 - r2))[:, None] * b + (r1 * r2)[:, None] * c


def _distances_to(P: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    import igl

    d2, _, _ = igl.point_mesh_squared_distance(np.ascontiguousarray(P, np.float64), np.ascontiguousarray(V, np.float64),
                                               np.ascontiguousarray(F, np.int64))
    return np.sqrt(np.maximum(np.asarray(d2, np.float64), 0.0))


def survival(before: Mesh, after: Mesh, near: float) -> tuple[float, float, float]:
    """How much of a mesh a repair kept: ``(kept area, bounding-box change, Hausdorff)``.

    Parameters
    ----------
    before, after : Mesh
    near : float
        A fraction of ``before``'s bounding-box diagonal.

    Returns
    -------
    kept_area : float
        The fraction of ``before``'s area within ``near`` × diagonal of ``after``'s surface
        (:data:`SURVIVAL_SAMPLES` area-uniform samples, seeded).
    bbox_change : float
        |diag(after) / diag(before) − 1|.
    hausdorff : float
        The symmetric Hausdorff distance of the two surfaces' samples, over ``before``'s diagonal.
    """
    diag = float(np.linalg.norm(np.ptp(before.vertices, axis=0)))
    Pb = _surface_samples(before.vertices, before.faces, SURVIVAL_SAMPLES)
    Pa = _surface_samples(after.vertices, after.faces, SURVIVAL_SAMPLES, seed=1)
    db = _distances_to(Pb, after.vertices, after.faces)
    da = _distances_to(Pa, before.vertices, before.faces)
    kept = float(np.mean(db <= near * diag))
    change = abs(float(np.linalg.norm(np.ptp(after.vertices, axis=0))) / diag - 1.0)
    return kept, change, float(max(db.max(), da.max()) / diag)


def _kept(rep: RepairReport, before: Mesh, after: Mesh, near: float, what: str, *, last: bool = False,
          record: bool = True) -> bool:
    """Whether a step's result keeps the model (:func:`survival`); ``last``: the last step, taken with a
    warning when it keeps at least :data:`LOST_AREA` of the area and the bounding box.  ``record``: a kept
    result's survival figures become the report's (those of the closed surface)."""
    kept, change, haus = survival(before, after, near)
    lower = LOST_AREA if last else KEPT_AREA
    if kept >= lower and change <= BBOX_CHANGE:
        if record:
            rep.kept_area, rep.bbox_change, rep.hausdorff = kept, change, haus
        if kept < KEPT_AREA:
            rep.warnings.append(f"{what} kept only {100 * kept:.0f} % of the area within "
                                f"{100 * near:.0f} % of the diagonal (the rest is likely inside the closed "
                                "hull); check the model")
        return True
    rep.tried.append(f"{what}: kept {100 * kept:.0f} % of the area and changed the bounding box by "
                     f"{100 * change:.0f} % (needs >= {100 * lower:.0f} % and <= {100 * BBOX_CHANGE:.0f} %)")
    return False


def _remesh(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A watertight manifold remesh (point-cloud-utils' ``make_mesh_watertight``), decimated to the face budget.

    The remesh is made in the model's principal-axes frame (:func:`~template_descriptor.mesh.normalization_transform`)
    and mapped back, so that its octree follows the shape rather than the file's axes: a rotated copy of a
    model gets (nearly) the same remesh, turned.
    """
    try:
        import point_cloud_utils as pcu
    except ImportError:
        raise MeshError("closing a polygon soup needs point-cloud-utils (pip install point-cloud-utils)") from None
    c, R, _ = normalization_transform(V, F)
    if np.linalg.det(R) < 0:  # keep the frame right-handed: the remesh's orientation then survives the way back
        R = R * np.array([1.0, 1.0, -1.0])
    Vw, Fw = pcu.make_mesh_watertight(np.ascontiguousarray((V - c) @ R, np.float64),
                                      np.ascontiguousarray(F, np.int32), resolution=REMESH_RESOLUTION, seed=0)
    Vw, Fw = np.asarray(Vw, np.float64) @ R.T + c, np.asarray(Fw, np.int64)
    budget = max(REMESH_FACES, F.shape[0])
    if Fw.shape[0] > budget:
        Vw, Fw = _decimate_closed(Vw, Fw, budget)
    return Vw, Fw


def _decimate_closed(V: np.ndarray, F: np.ndarray, budget: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed manifold mesh decimated to ``budget`` faces, still closed and edge-manifold.

    fast-simplification's quadric collapse first.  It can fold a few faces onto each other (pairs of faces on
    the same three vertices, which make their edges non-manifold); such folds have no area and are dropped.
    Where the result is still not closed and manifold, libigl's ``decimate`` (shortest-edge collapse, which
    checks the link condition and so keeps a closed manifold closed and manifold) is used instead.
    """
    import igl

    Vd, Fd = decimate(V, F, budget)
    if closed_defects(Fd):
        key = np.sort(Fd, axis=1)
        _, inv, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        Vd, Fd, _ = remove_unreferenced_vertices(Vd, Fd[count[inv.ravel()] == 1])
    if not closed_defects(Fd):
        return Vd, Fd
    Vd, Fd, _, _ = igl.decimate(np.asfortranarray(V, np.float64), np.asfortranarray(F, np.int32), budget)
    return remove_unreferenced_vertices(np.asarray(Vd, np.float64), np.asarray(Fd, np.int64))[:2]


def _boundary_edges(F: np.ndarray, n: int) -> np.ndarray:
    """The (b, 2) edges of one face each, in their face's direction."""
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = np.minimum(E[:, 0], E[:, 1]) * n + np.maximum(E[:, 0], E[:, 1])
    _, inv, count = np.unique(key, return_inverse=True, return_counts=True)
    return E[count[inv.ravel()] == 1]


def _loops(V: np.ndarray, F: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per boundary loop (a connected component of the boundary edges B): its cap, the vector area
    ½|Σ p_i × p_(i+1)|, and its perimeter."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as cc

    if B.shape[0] == 0:
        return np.zeros(0), np.zeros(0)
    n = V.shape[0]
    _, loop = cc(coo_matrix((np.ones(B.shape[0]), (B[:, 0], B[:, 1])), shape=(n, n)), directed=False)
    labels, per_edge = np.unique(loop[B[:, 0]], return_inverse=True)
    per_edge = per_edge.ravel()
    S = np.zeros((labels.size, 3))
    np.add.at(S, per_edge, np.cross(V[B[:, 0]], V[B[:, 1]]))
    length = np.bincount(per_edge, weights=np.linalg.norm(V[B[:, 1]] - V[B[:, 0]], axis=1), minlength=labels.size)
    return 0.5 * np.linalg.norm(S, axis=1), length


def _caps(V: np.ndarray, F: np.ndarray, B: np.ndarray) -> tuple[int, float]:
    cap, _ = _loops(V, F, B)
    if cap.size == 0:
        return 0, 0.0
    return int(cap.size), float(cap.sum() / face_areas(V, F).sum())


def hole_caps(V: np.ndarray, F: np.ndarray) -> tuple[int, float]:
    """The boundary loops of a mesh and their caps: ``(number of loops, Σ cap area / surface area)``.

    A loop is a connected component of the boundary edges (edges of one face); its cap area is its vector
    area ½|Σ p_i × p_(i+1)| over its edges in the faces' direction, the area of the flattest surface it bounds
    (a hole's patch, or a sheet's own area for an open sheet).  ``(0, 0.0)`` for a closed mesh.
    """
    return _caps(V, F, _boundary_edges(F, V.shape[0]))


def holed_surface(V: np.ndarray, F: np.ndarray) -> bool:
    """Whether an open mesh is a *holed surface* (a scan with holes, an end cut off) rather than a soup: no
    non-manifold edge, its holes' caps (:func:`hole_caps`) at most :data:`HOLE_CAP_AREA` of its area, and its
    holes in one surface (the largest open piece at least :data:`HOLED_MAIN_PIECE` of the open pieces' area)."""
    if F.shape[0] == 0 or edge_manifold_report(F)["nonmanifold_edges"]:
        return False
    B = _boundary_edges(F, V.shape[0])
    loops, caps = _caps(V, F, B)
    if loops == 0 or caps > HOLE_CAP_AREA:
        return False
    comp = connected_components(F, V.shape[0])
    area = np.bincount(comp[F[:, 0]], weights=face_areas(V, F))
    open_area = area[np.unique(comp[B[:, 0]])]
    return bool(open_area.max() >= HOLED_MAIN_PIECE * open_area.sum())


def modelled_holes(V: np.ndarray, F: np.ndarray) -> bool:
    """Whether the holes of an open mesh look modelled rather than scanned: one hole's cap above
    :data:`OPENING_CAP` of the area (an opening), or the loops' length-weighted isoperimetric quotient
    4π·cap / perimeter² below :data:`SLIT_SHAPE` (slits) or above :data:`ROUND_SHAPE` (round openings).
    False for a closed mesh."""
    cap, length = _loops(V, F, _boundary_edges(F, V.shape[0]))
    if cap.size == 0:
        return False
    if cap.max() > OPENING_CAP * face_areas(V, F).sum():
        return True
    shape = float((4.0 * np.pi * cap / np.maximum(length, 1e-300)).sum() / max(float(length.sum()), 1e-300))
    return not SLIT_SHAPE <= shape <= ROUND_SHAPE


def _fan_fill(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every hole closed by a fan: one new vertex at the centroid of each boundary loop, joined to its edges.

    The loops are traced along the boundary half-edges (an edge of one face, in that face's direction), so a
    vertex where two holes touch (two boundary edges in, two out) starts one loop per pair, and every new
    edge has two faces.  The new faces turn the other way round the loop than the surface's, so the result is
    consistently oriented.  For holes MeshFix's filling leaves open (it leaves a hole through such a vertex).
    """
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    n = V.shape[0]
    fwd = E[:, 0] * n + E[:, 1]
    B = E[~np.isin(fwd, E[:, 1] * n + E[:, 0])]  # half-edges without a twin
    if B.shape[0] == 0:
        return V, F
    out: dict[int, list[int]] = {}
    for k, a in enumerate(B[:, 0].tolist()):
        out.setdefault(a, []).append(k)
    used = np.zeros(B.shape[0], dtype=bool)
    new_V, new_F = [], []
    for start in range(B.shape[0]):
        if used[start]:
            continue
        path, at, k = [], {}, start  # the half-edges walked, and where each vertex was reached on them
        while True:
            used[k] = True
            a, b = int(B[k, 0]), int(B[k, 1])
            at.setdefault(a, len(path))
            path.append(k)
            if b in at:  # back at a vertex of this walk: the half-edges since then are one simple loop
                loop = path[at[b]:]
                del path[at[b]:]
                for j in loop:
                    at.pop(int(B[j, 0]), None)
                c = n + len(new_V)
                new_V.append(V[B[loop, 0]].mean(axis=0))
                new_F.extend([int(B[j, 1]), int(B[j, 0]), c] for j in loop)
                if not path:
                    break
            nxt = [j for j in out.get(b, []) if not used[j]]
            if not nxt:
                break  # an open walk (not on an edge-manifold mesh): what is left of it stays open
            k = nxt[0]
    if not new_V:
        return V, F
    return np.vstack([V, np.array(new_V)]), np.vstack([F, np.array(new_F, dtype=F.dtype)])


def _fill_holes_pieces(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_fill_holes` on each open piece alone (MeshFix keeps one component per call); closed pieces
    pass unchanged.  A piece MeshFix leaves open (a vertex where two holes touch) is closed by
    :func:`_fan_fill` instead."""
    comp = connected_components(F, V.shape[0])
    Vs, Fs, off = [], [], 0
    for c in np.unique(comp[F[:, 0]]):
        P = F[comp[F[:, 0]] == c]
        Vp, Fp, _ = remove_unreferenced_vertices(V, P)
        if closed_defects(Fp):
            Vf, Ff = _fill_holes(Vp, Fp)
            if Ff.shape[0] and closed_defects(Ff):  # the holes MeshFix left, fanned
                Vf, Ff = _fan_fill(Vf, Ff)
            Vp, Fp = (Vf, Ff) if Ff.shape[0] and not closed_defects(Ff) else _fan_fill(Vp, Fp)
        Vs.append(Vp)
        Fs.append(Fp + off)
        off += Vp.shape[0]
    return np.vstack(Vs), np.vstack(Fs)


def _oriented(V: np.ndarray, F: np.ndarray, name: str) -> Mesh:
    """A closed result with each piece turned outward and each cavity inward, as ``basic`` turns closed
    pieces (MeshFix and the remesh do not know which pieces lie inside others)."""
    patch = connected_components(F, V.shape[0])[F[:, 0]]
    out = _outward(V, F, patch, all_closed=True)
    if out.any():
        F = F.copy()
        F[out] = F[out][:, [0, 2, 1]]
    return Mesh(V, F, name)


def close_surface(mesh: Mesh, rep: RepairReport) -> Mesh:
    """A closed, edge-manifold surface of a mesh that ``basic`` left open, by the least invasive step that keeps it.

    The ladder:

    1. MeshFix's hole filling alone, each open piece on its own, for a holed surface (:func:`holed_surface`:
       no non-manifold edge, the holes' caps at most :data:`HOLE_CAP_AREA` of the area; every hole is filled,
       whatever its size; no vertex of the input moves and no face is removed);
    2. the watertight remesh (:func:`_remesh`), for everything else and for a mesh whose holes are not all
       filled.  (MeshFix's cleaning, which deletes and refills regions around self-intersections, is not
       a step: it lost most models it was given, and the remesh retrieves better; docs/repair.md.)

    Each result is turned outward (:func:`_oriented`) and must keep the model (:func:`survival`:
    :data:`KEPT_AREA` of the area within :data:`NEAR_MESHFIX` or :data:`NEAR_REMESH` of the diagonal, the
    bounding box within :data:`BBOX_CHANGE`).  The remesh, the last step, is also taken when it keeps
    between :data:`LOST_AREA` and :data:`KEPT_AREA` of the area, with a warning in ``rep.warnings`` and the log.
    ``rep`` records the step taken, the steps refused and the survival figures.

    Raises
    ------
    MeshError
        When no step keeps the model, naming what each step lost.
    """
    if not closed_defects(mesh.faces):
        return mesh
    V, F = mesh.vertices, mesh.faces
    rep.holed = holed_surface(V, F)
    if rep.holed:
        rep.modelled = modelled_holes(V, F)
        what = "MeshFix's hole filling"
        V2, F2 = _fill_holes_pieces(V, F)
        if F2.shape[0] and not closed_defects(F2):
            out = _oriented(V2, F2, mesh.name)
            if _kept(rep, mesh, out, NEAR_MESHFIX, what):
                rep.closed_by, rep.closed_faces, rep.meshfix = "meshfix", out.n_faces, True
                return out
        else:
            rep.tried.append(f"{what}: left the mesh open")
    V2, F2 = _remesh(V, F)
    if F2.shape[0] and not closed_defects(F2):
        out = _oriented(V2, F2, mesh.name)
        if _kept(rep, mesh, out, NEAR_REMESH, "the watertight remesh", last=True):
            rep.closed_by, rep.closed_faces = "remesh", out.n_faces
            return out
    else:
        rep.tried.append("the watertight remesh: no closed surface came out")
    label = f"mesh {mesh.name!r}" if mesh.name else "mesh"
    raise MeshError(f"{label}: no repair closes it without losing the model ({'; '.join(rep.tried)}), and the "
                    "mean-value mapping needs a closed surface; fix the model in a mesh editor, or describe it "
                    "with families and mappings that take open meshes (--family shape-dna,d2, or -m shepard)")


# -------------------------------------------------------------------- entry


def prepare(mesh: Mesh, level: str, *, needs_closed: bool, needs_open: bool = True, closes_soups: bool = False,
            label: str | None = None) -> tuple[Mesh, Mesh | None, RepairReport]:
    """What the pipeline describes: the repaired mesh, the closed surface of the mean-value blocks, the report.

    Parameters
    ----------
    mesh : Mesh
    level : {"none", "basic", "auto", "full"}
    needs_closed : bool
        Some block needs a closed surface (the mean-value mapping).
    needs_open : bool
        Some block takes the mesh as it is (Shape-DNA, D2, Shepard, projection).
    closes_soups : bool, default False
        Some block takes the watertight remesh where ``"auto"`` remeshes the model (:func:`soup_mesh`),
        else the mesh as it is (the peers); the mesh is then closed as for ``needs_closed``, so that these
        blocks see the same mesh whether or not a block needs a closed surface.  Without such a block, a
        model whose remesh does not keep it is passed on as it is rather than refused.
    label : str, optional
        How messages name the model (default: the mesh's name).

    Returns
    -------
    mesh : Mesh
        The mesh after :func:`repair` (``"auto"``: after ``"basic"``), for the blocks that take open meshes.
    closed : Mesh or None
        For the blocks that need a closed surface: the mesh itself where it is closed, else (``"auto"``)
        :func:`close_surface`'s; None when no block needs one.
    report : RepairReport

    Raises
    ------
    MeshError
        If the model cannot be made usable: degenerate (fewer than 4 faces, or no area), or not
        closed where it must be (with advice that fits ``level``).
    """
    R, rep = repair(mesh, level)
    name = label or mesh.name or "mesh"
    if R.n_faces < 4 or not R.area > 0:
        raise MeshError(f"{name}: {R.n_faces} faces of total area {R.area:.3g} after repair; a model needs a "
                        "surface (at least 4 faces with area): is it a point set, a single triangle or a line?")
    closed = None
    if needs_closed:
        if level == "auto":
            closed = close_surface(R, rep)
        else:
            require_closed(R, level)
            closed = R
    elif closes_soups and level == "auto" and closed_defects(R.faces):
        try:
            closed = close_surface(R, rep)
        except MeshError:
            rep.tried.append("the soup's peers take it as it is")
    if rep.warnings:
        log.warning("%s: %s", name, rep.summary())
    elif rep.changed:
        log.info("%s: %s", name, rep.summary())
    return R, closed, rep


def soup_mesh(mesh: Mesh, closed: Mesh | None, rep: RepairReport) -> Mesh:
    """The mesh of the peers (``closes_soups``: Shape-DNA, D2), from :func:`prepare`'s results.

    * A soup (a polygon soup, an open sheet, a mesh with non-manifold edges) that ``"auto"`` remeshed: the
      watertight remesh (results/shapedb/peer_meshes.md).
    * A holed surface (:func:`holed_surface`: a scan with holes, an end cut off) whose holes were filled: the
      filled surface, whose spectrum is the closed model's (Shape-DNA on holed copies of Watertight: FT 48.9
      filled, 46.5 as it is, 49.6 for the closed originals; results/holed.md).  Where filling did not close
      it, the surface as it is (Shape-DNA with a Neumann boundary at the holes).
    * A holed surface whose holes look modelled (``rep.modelled``, :func:`modelled_holes`: a web model's
      opening or slits): the watertight remesh of ``mesh``, made here, as for a soup; where the remesh does not
      keep the model (:data:`KEPT_AREA` within :data:`NEAR_REMESH`), the filled surface, and ``rep.tried`` says
      why.
    * Otherwise (closed, or not repaired by ``"auto"``) the repaired mesh as it is.
    """
    if closed is None or (rep.holed and rep.closed_by != "meshfix"):
        return mesh
    if rep.holed and rep.modelled:
        remeshed = _peers_remesh(mesh, rep)
        if remeshed is not None:
            return remeshed
    return closed if rep.closed_by in ("remesh", "meshfix") else mesh


def _peers_remesh(mesh: Mesh, rep: RepairReport) -> Mesh | None:
    """The watertight remesh of a holed surface with modelled holes, for its peers; None (and a line in
    ``rep.tried``) where it does not come out closed or does not keep the model.  The closed surface's
    survival figures in ``rep`` stay those of the hole filling."""
    what = "the peers' watertight remesh"
    V2, F2 = _remesh(mesh.vertices, mesh.faces)
    if not F2.shape[0] or closed_defects(F2):
        rep.tried.append(f"{what}: no closed surface came out")
        return None
    out = _oriented(V2, F2, mesh.name)
    return out if _kept(rep, mesh, out, NEAR_REMESH, what, record=False) else None


def repair_for(mesh: Mesh, level: str, *, needs_closed: bool, label: str | None = None) -> tuple[Mesh, RepairReport]:
    """:func:`repair` with one line logged when something changed, then closedness checked.

    ``"auto"`` closes the mesh where it must be (:func:`prepare`); the closed mesh is returned then.
    """
    R, closed, rep = prepare(mesh, level, needs_closed=needs_closed, label=label)
    return (closed if closed is not None else R), rep


def repair(mesh: Mesh, level: str = "basic", *, weld_tolerance: float = WELD_TOLERANCE) -> tuple[Mesh, RepairReport]:
    """Repair a mesh at a level; returns the repaired mesh and what changed.

    Parameters
    ----------
    mesh : Mesh
        The model S.
    level : {"none", "basic", "auto", "full"}, default "basic"
        See the module notes (``"auto"`` repairs as ``"basic"`` here; :func:`prepare` closes the
        surface where a mapping needs it).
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
    if level == "none" or (level in ("basic", "auto") and not needs_basic):
        rep.remaining = closed_defects(mesh.faces) if level == "none" else []
        return mesh, rep
    V, F = np.array(mesh.vertices), np.array(mesh.faces)
    if needs_basic:
        V, F = _basic(V, F, rep, weld_tolerance)
    if level == "full":
        rep.self_intersections = _self_intersections(V, F)
        if closed_defects(F) or rep.self_intersections:
            V, F, rep.dropped_pieces = _drop_tiny_open_pieces(V, F)
            before = Mesh(V, F, mesh.name)
            V, F = _meshfix(V, F)
            if F.shape[0] == 0:
                raise MeshError("repair full: MeshFix left no faces (the mesh is too broken to repair)")
            rep.meshfix = rep.meshfix_cleaned = True
            if not _kept(rep, before, Mesh(V, F, mesh.name), NEAR_MESHFIX, "MeshFix"):
                raise MeshError(f"repair full: MeshFix did not keep the model ({rep.tried[-1]}); "
                                "use repair='auto', which remeshes polygon soups instead")
            if _needs_basic(Mesh(V, F), weld_tolerance):
                V, F = _basic(V, F, RepairReport(level), weld_tolerance)
    if not rep.changed:
        rep.remaining = closed_defects(mesh.faces)
        return mesh, rep
    out = Mesh(V, F, mesh.name)
    rep.vertices_after, rep.faces_after = out.n_vertices, out.n_faces
    rep.remaining = closed_defects(out.faces)
    return out, rep
