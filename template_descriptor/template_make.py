"""Making templates: decimate a closed model to about 500 vertices, check it, normalize, pose, save.

The paper's templates (§3, Figure 1) are benchmark models simplified with
QSlim to about 500 vertices and normalized like the models.  Here the
decimation is fast-simplification's quadric edge collapse (the QSlim error
metric).  An edge collapse can leave a closed surface non-manifold (the
design notes record a duplicated face pair on ``201.off`` near 1,000 faces),
so every result is checked and, when it fails, a deterministic sequence of
nearby targets is tried.

Typical use::

    from template_descriptor.template_make import make_template, save_template
    T, info = make_template("hand.off", vertices=500, name="hand", rotate="x:90")
    save_template("my_templates/", T, info)

or, from the shell, ``template-descriptor template make hand.off --name hand``.
"""

from __future__ import annotations

import json
import logging
import os
import platform
import re
from importlib import metadata
from pathlib import Path

import numpy as np

from .errors import MeshError, TemplateError
from .io import load_mesh, save_mesh
from .mesh import (
    Mesh,
    connected_components,
    decimate,
    edge_manifold_report,
    face_areas,
    geometry_sha256,
    normalize,
)
from .storage import file_sha256
from .template import DEFAULT_N, Template

log = logging.getLogger(__name__)

__all__ = [
    "make_template",
    "save_template",
    "store_basis",
    "decimate",
    "template_problems",
    "retry_plan",
    "parse_rotation",
    "rotation_matrix",
    "tool_versions",
    "file_sha256",
    "DEFAULT_VERTICES",
    "DEFAULT_TOLERANCE",
    "OFFSETS",
    "AGGRESSIVENESS",
]

#: The paper's template size ("about 500 vertices").
DEFAULT_VERTICES = 500
#: Accepted relative deviation of the achieved vertex count: 500 ± 20 % = 400–600.
DEFAULT_TOLERANCE = 0.2
#: Retry offsets (in vertices) from the target, in the order tried (kept inside the accepted range).
OFFSETS = (0, 1, -1, 2, -2, 5, -5, 10, -10, 20, -20, 50, -50)
#: fast-simplification aggressiveness values tried at each target (7 is its default;
#: lower is slower and closer to the original, and changes the collapse order).
AGGRESSIVENESS = (7.0, 5.0, 3.0)
#: Relative size of the seeded perturbation used by the second round of retries
#: (times the bounding-box diagonal; far below the decimation error).
JITTER = 1e-7
#: A face whose area is below this fraction of the mean face area counts as degenerate.
MIN_RELATIVE_FACE_AREA = 1e-10

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")
_ROTATION_RE = re.compile(r"^\s*([xyzXYZ])\s*:\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*$")


# ------------------------------------------------------------------ rotations


def parse_rotation(spec: str | None) -> list[tuple[str, float]]:
    """Parse a rotation such as ``"x:90"`` or ``"x:90,z:-30"``.

    Parameters
    ----------
    spec : str or None
        Comma-separated ``AXIS:DEGREES`` terms, AXIS one of x, y, z; the
        rotations are applied in the order written (right-hand rule, about
        the coordinate axes of the normalized template).  ``None`` or ``""``
        means no rotation.

    Returns
    -------
    list of (axis, degrees)

    Raises
    ------
    TemplateError
        On a malformed term.

    Examples
    --------
    >>> parse_rotation("x:90, z:-30")
    [('x', 90.0), ('z', -30.0)]
    """
    if spec is None or not str(spec).strip():
        return []
    terms = []
    for part in str(spec).split(","):
        m = _ROTATION_RE.match(part)
        if not m:
            raise TemplateError(
                f"rotation {spec!r}: cannot read {part.strip()!r}; write AXIS:DEGREES with AXIS "
                "one of x, y, z (e.g. 'x:90' or 'x:90,z:-30')"
            )
        deg = float(m.group(2))
        if not np.isfinite(deg):
            raise TemplateError(f"rotation {spec!r}: the angle must be a finite number of degrees")
        terms.append((m.group(1).lower(), deg))
    return terms


def rotation_matrix(spec: str | list[tuple[str, float]] | None) -> np.ndarray:
    """The 3×3 rotation Q of a rotation spec; rotated points are ``V @ Q.T``.

    Parameters
    ----------
    spec : str, list of (axis, degrees) or None
        As for :func:`parse_rotation`.

    Returns
    -------
    (3, 3) float64
        Proper rotation (det +1); the identity for no rotation.

    Examples
    --------
    >>> Q = rotation_matrix("z:90")
    >>> np.round(Q @ [1.0, 0.0, 0.0], 12) + 0.0
    array([0., 1., 0.])
    """
    terms = parse_rotation(spec) if spec is None or isinstance(spec, str) else list(spec)
    Q = np.eye(3)
    for axis, deg in terms:
        t = np.deg2rad(deg)
        c, s = np.cos(t), np.sin(t)
        i = "xyz".index(axis)
        j, k = (i + 1) % 3, (i + 2) % 3
        Rk = np.eye(3)
        Rk[j, j], Rk[j, k], Rk[k, j], Rk[k, k] = c, -s, s, c
        Q = Rk @ Q
    return Q


def _format_rotation(terms: list[tuple[str, float]]) -> str | None:
    if not terms:
        return None
    return ",".join(f"{a}:{d:g}" for a, d in terms)


# ------------------------------------------------------------- provenance


def tool_versions() -> dict[str, str | None]:
    """Versions of the tools that shape a template (None for one not installed)."""

    def version(dist: str) -> str | None:
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            return None

    from . import __version__

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "fast-simplification": version("fast-simplification") or version("fast_simplification"),
        "libigl": version("libigl"),
        "template-descriptor": __version__,
    }


# ----------------------------------------------------------------- checking


def template_problems(
    V: np.ndarray, F: np.ndarray, n_min: int = 1, n_max: int | None = None, *, check_areas: bool = True
) -> list[str]:
    """What keeps a mesh from being a usable template; empty when it is one.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    n_min, n_max : int
        Accepted vertex counts (inclusive); ``n_max=None`` means no upper bound.
    check_areas : bool, default True
        Count faces of near-zero area (below ``MIN_RELATIVE_FACE_AREA`` × the
        mean face area) as a defect: they give zero or negative Voronoi areas
        R in the template's Laplacian.

    Returns
    -------
    list of str
        Each defect in words: boundary / non-manifold / inconsistently
        oriented edges, degenerate or duplicate faces (edge_manifold_report),
        several connected components, unreferenced vertices, near-zero-area
        faces, a vertex count outside [n_min, n_max].

    Examples
    --------
    >>> from template_descriptor.mesh import sphere_mesh
    >>> S = sphere_mesh(100)
    >>> template_problems(S.V, S.F, 80, 120)
    []
    >>> template_problems(S.V, S.F[1:], 80, 120)
    ['3 boundary edges']
    """
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    problems = [f"{v} {k.replace('_', ' ')}" for k, v in edge_manifold_report(F).items() if v]
    n = V.shape[0]
    used = np.zeros(n, dtype=bool)
    used[F.ravel()] = True
    if not used.all():
        problems.append(f"{int((~used).sum())} unreferenced vertices")
    labels = connected_components(F, n)[used]
    n_comp = int(np.unique(labels).size)
    if n_comp != 1:
        problems.append(f"{n_comp} connected components")
    if check_areas:
        A = face_areas(V, F)
        tiny = int((A <= MIN_RELATIVE_FACE_AREA * A.mean()).sum())
        if tiny:
            problems.append(f"{tiny} faces of (near) zero area")
    n_used = int(used.sum())
    if n_used < n_min or (n_max is not None and n_used > n_max):
        hi = "∞" if n_max is None else str(n_max)
        problems.append(f"{n_used} vertices, outside {n_min}–{hi}")
    return problems


# --------------------------------------------------------------- decimation


def _euler_characteristic(F: np.ndarray, n_vertices: int) -> int:
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]], axis=0)
    n_edges = np.unique(np.sort(E, axis=1), axis=0).shape[0]
    return int(n_vertices - n_edges + F.shape[0])


def retry_plan(
    vertices: int,
    n_min: int,
    n_max: int,
    *,
    offsets: tuple[int, ...] = OFFSETS,
    aggressiveness: tuple[float, ...] = AGGRESSIVENESS,
) -> list[dict]:
    """The deterministic sequence of decimation attempts.

    For each target ``vertices + offset`` (offsets in the order given, kept
    inside [n_min, n_max]) every aggressiveness is tried in turn; then the
    whole sequence is repeated on a copy of the model whose vertices are
    perturbed by a seeded ``JITTER`` × bounding-box diagonal, which changes
    the order of equal-cost collapses (flat or symmetric CAD-like parts) but
    not the shape.

    Returns
    -------
    list of dict
        ``{"target_vertices": int, "agg": float, "jitter": bool}`` in the
        order tried.

    Notes
    -----
    Measured on ``201.off`` (a plier): with the default aggressiveness 7 every
    target from 490 to 1,000 vertices leaves one duplicated face pair, 482 is
    clean, and aggressiveness 3 is clean at 500 -- hence both a range of
    targets and a range of aggressiveness values.

    Examples
    --------
    >>> plan = retry_plan(500, 400, 600, offsets=(0, 1), aggressiveness=(7.0, 3.0))
    >>> [(a["target_vertices"], a["agg"], a["jitter"]) for a in plan][:4]
    [(500, 7.0, False), (500, 3.0, False), (501, 7.0, False), (501, 3.0, False)]
    >>> len(plan)
    8
    """
    targets: list[int] = []
    for d in offsets:
        t = int(vertices + d)
        if n_min <= t <= n_max and t not in targets:
            targets.append(t)
    return [
        {"target_vertices": t, "agg": float(agg), "jitter": j}
        for j in (False, True)
        for t in targets
        for agg in aggressiveness
    ]


def _vertex_range(vertices: int, tolerance: float) -> tuple[int, int]:
    return int(np.ceil(vertices * (1.0 - tolerance))), int(np.floor(vertices * (1.0 + tolerance)))


def _failure_message(label: str, vertices: int, n_min: int, n_max: int, attempts: list[dict]) -> str:
    from collections import Counter

    if not attempts:
        return (f"cannot make a template of about {vertices} vertices from {label}: no target between "
                f"{n_min} and {n_max} vertices is feasible for a model of this size")
    targets = sorted({a["target_vertices"] for a in attempts})
    aggs = sorted({a["agg"] for a in attempts}, reverse=True)
    outcomes = Counter(", ".join(a["problems"]) for a in attempts).most_common()
    shown = "; ".join(f"{what} ({k}x)" for what, k in outcomes[:4])
    if len(outcomes) > 4:
        shown += f"; and {len(outcomes) - 4} other outcomes"
    return (
        f"cannot make a valid template of about {vertices} vertices from {label}: "
        f"{len(attempts)} decimations (targets {targets[0]}–{targets[-1]} vertices, aggressiveness "
        f"{', '.join(f'{g:g}' for g in aggs)}, with and without a seeded perturbation) all failed the "
        f"check (closed, edge-manifold, one component, {n_min}–{n_max} vertices): {shown}. "
        "Try another --vertices or another model, or repair/remesh this one "
        "(the log at INFO level, --debug on the command line, lists every attempt)"
    )


def decimate_checked(
    mesh: Mesh,
    vertices: int,
    n_min: int,
    n_max: int,
    *,
    seed: int = 0,
    offsets: tuple[int, ...] = OFFSETS,
    aggressiveness: tuple[float, ...] = AGGRESSIVENESS,
    label: str = "the mesh",
) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """Decimate a closed mesh to about ``vertices`` vertices, checked, retried by :func:`retry_plan`.

    Parameters
    ----------
    mesh : Mesh
        Closed, edge-manifold, connected (checked by the caller).
    vertices : int
        Target vertex count.
    n_min, n_max : int
        Accepted vertex counts.
    seed, offsets, aggressiveness
        See :func:`retry_plan`.
    label : str
        How messages name the mesh.

    Returns
    -------
    V : (n', 3) float64
    F : (m', 3) int64
        The first result that passes :func:`template_problems`.
    attempts : list of dict
        Every try with its outcome.

    Raises
    ------
    TemplateError
        If no attempt passes; the message lists what was tried.
    """
    chi = _euler_characteristic(mesh.F, mesh.n_vertices)
    attempts: list[dict] = []
    result: tuple[np.ndarray, np.ndarray] | None = None
    if mesh.n_vertices <= min(vertices, n_max):
        log.info("%s: %d vertices already within %d–%d; not decimated", label, mesh.n_vertices, n_min, n_max)
        problems = template_problems(mesh.V, mesh.F, n_min, n_max)
        if problems:
            raise TemplateError(
                f"cannot make a template from {label}: it is small enough to use as it is, but has "
                f"{', '.join(problems)}; repair it first"
            )
        attempts.append({"target_vertices": vertices, "target_faces": mesh.n_faces, "agg": None, "jitter": False,
                         "vertices": mesh.n_vertices, "faces": mesh.n_faces, "problems": [],
                         "note": "source already small enough; not decimated"})
        result = (np.array(mesh.V), np.array(mesh.F))
    else:
        V0 = np.array(mesh.V)
        diag = float(np.linalg.norm(V0.max(axis=0) - V0.min(axis=0)))
        V_jit = V0 + np.random.default_rng(seed).uniform(-1.0, 1.0, V0.shape) * (JITTER * diag)
        for step in retry_plan(vertices, n_min, n_max, offsets=offsets, aggressiveness=aggressiveness):
            tv = step["target_vertices"]
            tf = 2 * (tv - chi)
            if not 0 < tf <= mesh.n_faces:
                continue
            Vd, Fd = decimate(V_jit if step["jitter"] else V0, mesh.F, tf, agg=step["agg"])
            problems = template_problems(Vd, Fd, n_min, n_max)
            attempts.append({"target_vertices": tv, "target_faces": tf, "agg": step["agg"],
                             "jitter": step["jitter"], "vertices": int(Vd.shape[0]),
                             "faces": int(Fd.shape[0]), "problems": problems})
            if not problems:
                result = (Vd, Fd)
                break
            log.info("%s: decimation to %d faces (agg %g%s) gave %s; retrying", label, tf, step["agg"],
                     ", jittered" if step["jitter"] else "", ", ".join(problems))
    if result is None:
        raise TemplateError(_failure_message(label, vertices, n_min, n_max, attempts))
    return result[0], result[1], attempts


def make_template(
    mesh: Mesh | str | os.PathLike,
    vertices: int = DEFAULT_VERTICES,
    name: str | None = None,
    rotate: str | None = None,
    seed: int = 0,
    *,
    tolerance: float = DEFAULT_TOLERANCE,
    offsets: tuple[int, ...] = OFFSETS,
    aggressiveness: tuple[float, ...] = AGGRESSIVENESS,
    repair: str = "basic",
) -> tuple[Mesh, dict]:
    """Make a template T from a closed model: decimate, check, normalize, then rotate.

    Parameters
    ----------
    mesh : Mesh or path
        The source model S (closed, edge-manifold, one component).  A path is
        loaded with :func:`~template_descriptor.io.load_mesh` and its
        SHA-256 recorded.
    vertices : int, default 500
        Target vertex count (the paper's templates have about 500).
    name : str, optional
        Template name (file stem of ``NAME.off``); defaults to the model's name.
    rotate : str, optional
        Pose applied *after* normalization, e.g. ``"x:90"`` or ``"x:90,z:30"``
        (see :func:`parse_rotation`).  The paper notes that differently posed
        templates should give more independent descriptors.
    seed : int, default 0
        Seed of the perturbation used by the second round of retries
        (:func:`retry_plan`); the decimation itself is deterministic.
    tolerance : float, default 0.2
        Accepted relative deviation of the achieved vertex count:
        ``[ceil(v (1 - tol)), floor(v (1 + tol))]``, i.e. 400–600 for 500.
    offsets : tuple of int, default OFFSETS
        Target offsets (vertices) tried by the retries, in order.
    aggressiveness : tuple of float, default (7.0, 5.0, 3.0)
        fast-simplification aggressiveness values tried at each target.
    repair : {"none", "basic", "auto", "full"}, default "basic"
        Repair of the source before it is checked (:func:`~template_descriptor.repair.prepare`;
        ``"auto"`` closes an open source by MeshFix or a watertight remesh); a source that needs none is
        used as it is.  What was repaired is recorded as ``repair``.

    Returns
    -------
    T : Mesh
        The template mesh: normalized (centre of mass at the origin, PCA axes,
        unit variance) and then rotated; named ``name``.
    info : dict
        Provenance, as written to ``NAME.json`` by :func:`save_template`:
        ``name``, ``source`` (file name), ``source_sha256`` (of the file, or
        None for an in-memory mesh), ``source_geometry_sha256``,
        ``source_vertices``/``source_faces``, ``target_vertices``,
        ``achieved_vertices``/``achieved_faces``, ``accepted_vertices``
        ([lo, hi]), ``attempts`` (every try with its problems), ``rotation``
        (canonical spec or None) and ``rotation_matrix``, ``normalized``
        (True: the stored mesh is normalized, then rotated; loaders must not
        normalize it again or the pose is lost), ``min_distance_to_origin``
        (min |v|, where f_T is small and g = f_hat / f_T is sensitive),
        ``decimation``, ``seed``, ``tool_versions``, and ``repair`` (the
        :class:`~template_descriptor.repair.RepairReport` as a dict) when the source was repaired.

    Raises
    ------
    TemplateError
        If the source is not closed, edge-manifold and connected, has fewer
        vertices than accepted, or no attempt of the retry plan gives a valid
        template (the message lists every attempt and its defects).

    Notes
    -----
    Target faces follow from Euler's formula for a closed surface,
    F = 2 (V − χ), with χ the source's Euler characteristic (so a genus-g
    source asks for 2 (V − 2 + 2g) faces).  A source that already has an
    accepted vertex count no larger than the target is used without
    decimation.

    Examples
    --------
    >>> from template_descriptor.mesh import sphere_mesh
    >>> T, info = make_template(sphere_mesh(2000), vertices=500, name="ball")
    >>> T.n_vertices, info["achieved_vertices"], info["rotation"]
    (500, 500, None)
    """
    source_path: Path | None = None
    if not isinstance(mesh, Mesh):
        source_path = Path(mesh)
        try:
            mesh = load_mesh(source_path)
        except MeshError as exc:
            raise TemplateError(f"cannot make a template: {exc}") from None
    vertices = int(vertices)
    if vertices < 4:
        raise TemplateError(f"a template needs at least 4 vertices; got vertices={vertices}")
    if not 0.0 <= tolerance < 1.0:
        raise TemplateError(f"tolerance must be in [0, 1), got {tolerance}")
    name = name or mesh.name or (source_path.stem if source_path else "")
    if not name or not _NAME_RE.match(name):
        raise TemplateError(
            f"template name {name!r} is not usable as a file name; use letters, digits, '_', '-', '.' "
            "(starting with a letter or digit)"
        )
    terms = parse_rotation(rotate)  # fail on a bad spec before any work
    n_min, n_max = _vertex_range(vertices, tolerance)
    label = str(source_path) if source_path else (f"mesh {mesh.name!r}" if mesh.name else "the mesh")
    from .repair import LEVELS, prepare, repair_advice

    if repair not in LEVELS:
        raise TemplateError(f"unknown repair level {repair!r}; choose one of {', '.join(LEVELS)}")
    try:
        repaired, closed, report = prepare(mesh, repair, needs_closed=repair == "auto", needs_open=False,
                                           label=label)
        mesh = closed if closed is not None else repaired
    except MeshError as exc:
        raise TemplateError(f"cannot make a template from {label}: {exc}") from None
    if report.changed:
        log.warning("%s: %s", label, report.summary())

    src_problems = template_problems(mesh.V, mesh.F, check_areas=False)
    if src_problems:
        after = "" if repair == "none" else f" after repair {repair!r}"
        advice = repair_advice(src_problems, repair, mapping=None)
        raise TemplateError(
            f"cannot make a template from {label}: it is not a single closed edge-manifold surface{after} "
            f"({', '.join(src_problems)}); decimation keeps such defects: {advice}"
            + ("" if repair == "full" else ", or repair the model by hand (close holes, keep its largest component)")
        )
    if mesh.n_vertices < n_min:
        raise TemplateError(
            f"cannot make a template from {label}: it has {mesh.n_vertices} vertices, fewer than the "
            f"{n_min} accepted for --vertices {vertices}; subdivide it first or ask for fewer vertices"
        )
    chi = _euler_characteristic(mesh.F, mesh.n_vertices)

    Vd, Fd, attempts = decimate_checked(mesh, vertices, n_min, n_max, seed=seed, offsets=offsets,
                                        aggressiveness=aggressiveness, label=label)
    T = normalize(Mesh(Vd, Fd, name=name))
    Q = rotation_matrix(terms)
    if terms:
        T = Mesh(T.V @ Q.T, T.F, name=name)
    info = {
        "name": name,
        "source": source_path.name if source_path else (mesh.name or None),
        "source_sha256": file_sha256(source_path) if source_path else None,
        "source_geometry_sha256": geometry_sha256(mesh.V, mesh.F),
        "source_vertices": mesh.n_vertices,
        "source_faces": mesh.n_faces,
        "source_euler_characteristic": chi,
        "target_vertices": vertices,
        "accepted_vertices": [n_min, n_max],
        "achieved_vertices": T.n_vertices,
        "achieved_faces": T.n_faces,
        "attempts": attempts,
        "rotation": _format_rotation(terms),
        "rotation_matrix": Q.tolist(),
        "normalized": True,
        "min_distance_to_origin": float(np.linalg.norm(T.V, axis=1).min()),
        "decimation": {
            "tool": "fast-simplification (quadric edge collapse)",
            "agg": attempts[-1]["agg"],
            "target_faces": attempts[-1]["target_faces"],
            "jitter": attempts[-1]["jitter"],
        },
        "seed": int(seed),
        "tool_versions": tool_versions(),
    }
    if report.changed:
        info["repair"] = report.to_dict()
    log.info("template %r: %d vertices from %s after %d attempt(s)", name, T.n_vertices, label, len(attempts))
    return T, info


# ------------------------------------------------------------------- saving


def save_template(directory: str | os.PathLike, mesh: Mesh, info: dict | None = None, *,
                  n_harmonics: int = DEFAULT_N) -> Path:
    """Write ``NAME.off``, ``NAME.json`` and ``NAME.basis.npz`` (its first N harmonics) into a folder.

    Parameters
    ----------
    directory : path
        Created if missing.  Existing files of the same name are replaced.
    mesh : Mesh
        The template (as returned by :func:`make_template`).
    info : dict, optional
        The record to store; ``name`` defaults to ``mesh.name``.
    n_harmonics : int, default 20
        K, the harmonics stored in the basis file; a template loaded with N ≤ K uses the first N.

    Returns
    -------
    Path
        The ``.off`` file; the ``.json`` and the ``.basis.npz`` lie beside it.

    Notes
    -----
    The mesh is written with libigl (:func:`~template_descriptor.io.save_mesh`)
    and read back to check that the stored file is still a valid template
    (its vertex count is recorded as ``achieved_vertices``); the basis is
    computed on the mesh as read back (:func:`store_basis`).
    """
    info = dict(info or {})
    name = info.get("name") or mesh.name
    if not name or not _NAME_RE.match(str(name)):
        raise TemplateError(f"template name {name!r} is not usable as a file name")
    info["name"] = name
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    off = save_mesh(d / f"{name}.off", mesh)
    back = load_mesh(off)
    problems = template_problems(back.V, back.F)
    if problems or back.n_vertices != mesh.n_vertices:
        raise TemplateError(f"{off}: the written template does not read back as valid ({', '.join(problems)})")
    info["achieved_vertices"] = back.n_vertices
    info["achieved_faces"] = back.n_faces
    (d / f"{name}.json").write_text(json.dumps(info, indent=2, ensure_ascii=False) + "\n")
    store_basis(off, n_harmonics)
    return off


def store_basis(path: str | os.PathLike, n_harmonics: int = DEFAULT_N) -> Path:
    """Compute a template file's first K harmonics here and store them beside it (``NAME.basis.npz``).

    The template is loaded as :meth:`Template.load <template_descriptor.template.Template.load>`
    loads it (normalized unless its record says it is), ignoring any basis file already there, which
    is replaced.  Every machine that loads the template afterwards expands in these harmonics.

    Returns
    -------
    Path
        The basis file.
    """
    from .basis import Basis, basis_path, save_basis

    T = Template.load(path, n_harmonics, stored_basis=False)
    return save_basis(basis_path(path), Basis.compute(T.vertices, T.faces, n_harmonics))
