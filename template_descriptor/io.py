"""Mesh files: strict readers for OFF, OBJ, PLY and STL, glTF/GLB through trimesh, writing through libigl.

Every reader validates what it reads before any array is built from it:

* counts in headers are checked against the limits and against the file size
  before anything is allocated (an OFF header announcing 10⁹ faces is refused,
  not attempted);
* every face index is parsed as an arbitrary-precision integer and checked
  against the vertex count, so an index of 2⁴⁰ is an error, not a silent 0;
  negative indices are refused (OBJ's relative indices ``f -3 -2 -1`` are
  resolved as the format defines them);
* a line that does not parse -- a face with fewer than 3 vertices, a vertex
  with two coordinates, an unknown OBJ statement, junk -- is an error naming
  the file and the line.  Nothing is dropped silently.

Polygons are fan-triangulated (v0, v_i, v_i+1), as libigl does.  STL and
glTF/GLB store vertices per triangle or per primitive, so their exactly
coincident vertices are welded on load (:func:`weld_exact`); the other formats
are taken as written.

The readers are plain Python/NumPy (no native code prints to the process's
stdout/stderr, so no file-descriptor redirection is needed).  glTF/GLB is read
with trimesh (pure Python, NumPy only), which resolves buffers, accessors and
node transforms; the scene's triangle primitives are concatenated.  Writing
goes through libigl's writers (OFF, OBJ, PLY, STL).
"""

from __future__ import annotations

import logging
import os
import re
import struct
from pathlib import Path

import numpy as np

from .errors import MeshError, MeshFormatError
from .mesh import MAX_ELEMENTS, Mesh, face_areas, remove_unreferenced_vertices
from .point_io import POINT_SUFFIXES, read_points
from .points import PointCloud

log = logging.getLogger(__name__)

#: File suffixes :func:`load_mesh` reads.
MESH_SUFFIXES = (".off", ".obj", ".ply", ".stl", ".glb", ".gltf")

#: Every suffix :func:`load_model` reads: meshes and point clouds (what a folder of models is searched for).
MODEL_SUFFIXES = MESH_SUFFIXES + POINT_SUFFIXES

#: File suffixes :func:`save_mesh` writes (through libigl).
WRITE_SUFFIXES = (".off", ".obj", ".ply", ".stl")

#: Mesh files larger than this (bytes) are refused before reading.
MAX_FILE_BYTES = 4 * 1024**3

#: Formats whose vertices are stored per face (or per primitive) and are welded on load.
WELDED_ON_LOAD = (".stl", ".glb", ".gltf")

__all__ = [
    "MESH_SUFFIXES",
    "POINT_SUFFIXES",
    "MODEL_SUFFIXES",
    "WRITE_SUFFIXES",
    "MAX_ELEMENTS",
    "MAX_FILE_BYTES",
    "WELDED_ON_LOAD",
    "load_mesh",
    "load_model",
    "read_mesh_arrays",
    "save_mesh",
    "weld_exact",
]


# ----------------------------------------------------------------- entry point


def load_mesh(path: str | os.PathLike, *, drop_unreferenced: bool = True) -> Mesh:
    """Read a triangle mesh from an OFF, OBJ, PLY, STL, GLB or glTF file.

    Parameters
    ----------
    path : str or path-like
        The mesh file; the format is chosen by the suffix (case-insensitive).
    drop_unreferenced : bool, default True
        Remove vertices that no face uses (with a warning in the log).

    Returns
    -------
    Mesh
        With ``name`` set to the file stem.  Polygons are fan-triangulated;
        STL and glTF/GLB vertices are welded where they coincide exactly.

    Raises
    ------
    MeshFormatError
        If the file is missing, empty, of an unknown format, truncated, or
        holds a line that does not parse (the message names the line).
    MeshError
        If it parses but is not a valid mesh (NaN, no faces, every face of
        zero area, ...).
    """
    p = Path(path)
    V, F = read_mesh_arrays(p)
    if drop_unreferenced:
        V, F, n_drop = remove_unreferenced_vertices(V, F)
        if n_drop:
            log.warning("%s: dropped %d unreferenced vertices", p, n_drop)
    mesh = Mesh(V, F, name=p.stem)
    if not _some_area(mesh):
        raise MeshError(f"{p}: every face has zero area (all triangles are degenerate); nothing to describe")
    return mesh


def _some_area(mesh: Mesh, chunk: int = 1 << 16) -> bool:
    """Whether some face has an area, looked for a chunk of faces at a time (a big mesh's first chunk says so)."""
    for start in range(0, mesh.n_faces, chunk):
        if (face_areas(mesh.vertices, mesh.faces[start:start + chunk]) > 0).any():
            return True
    return False


def read_mesh_arrays(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """The checked (V, F) arrays of a mesh file, before :class:`Mesh` validation.

    Same checks and errors as :func:`load_mesh`; unreferenced vertices are kept.
    """
    return _read_arrays(Path(path), points_ok=False)


def load_model(path: str | os.PathLike) -> Mesh | PointCloud:
    """A model file as a :class:`Mesh`, or as a :class:`~template_descriptor.points.PointCloud` where it holds
    points only: a PLY file with a vertex element and no face element (ASCII or binary; other properties of the
    vertices, normals and colours, are read past), or a point file (:data:`POINT_SUFFIXES`: ``.xyz``, ``.pts``,
    ``.csv`` text, PCD, LAS/LAZ; :mod:`template_descriptor.point_io` says how each is read).

    Raises
    ------
    MeshFormatError, MeshError
        As :func:`load_mesh`; a file of another format with no faces is refused as there ("no triangles were
        read").
    """
    p = Path(path)
    if p.suffix.lower() in POINT_SUFFIXES:
        _check_file(p)
        return _cloud(p, read_points(p))
    V, F = _read_arrays(p, points_ok=True)
    if F.shape[0] == 0:
        return _cloud(p, V)
    return load_mesh(p)


def _cloud(p: Path, V: np.ndarray) -> PointCloud:
    try:
        return PointCloud(V, name=p.stem)
    except MeshError as exc:  # the file named, as the mesh readers' errors do
        raise type(exc)(f"{p}: {exc}") from None


def _check_file(p: Path) -> None:
    if not p.exists():
        raise MeshFormatError(f"{p}: no such file")
    if p.is_dir():
        raise MeshFormatError(f"{p}: is a folder, not a mesh file")
    size = p.stat().st_size
    if size == 0:
        raise MeshFormatError(f"{p}: the file is empty")
    if size > MAX_FILE_BYTES:
        raise MeshFormatError(f"{p}: {size} bytes is above the limit of {MAX_FILE_BYTES} bytes (MAX_FILE_BYTES)")


def _read_arrays(p: Path, *, points_ok: bool) -> tuple[np.ndarray, np.ndarray]:
    suffix = p.suffix.lower()
    if suffix in POINT_SUFFIXES and p.is_file():
        raise MeshFormatError(f"{p}: a {suffix} file holds points, not triangles; it is read as a point cloud by "
                              "load_model (families views, d2)")
    if not p.exists():
        raise MeshFormatError(f"{p}: no such file")
    if p.is_dir():
        raise MeshFormatError(f"{p}: is a folder, not a mesh file")
    if suffix not in MESH_SUFFIXES:
        raise MeshFormatError(f"{p}: unknown mesh format {suffix!r}; readable formats are {', '.join(MESH_SUFFIXES)}"
                              f" (point clouds: {', '.join(POINT_SUFFIXES)}, read by load_model)")
    _check_file(p)
    reader = _READERS[suffix]
    try:
        V, F = reader(p)
    except MeshError:
        raise
    except (MemoryError, OverflowError) as exc:  # a count that passed the checks but still cannot be allocated
        raise MeshFormatError(f"{p}: too large to read ({type(exc).__name__}: {exc})") from None
    if V.shape[0] == 0 or (F.shape[0] == 0 and not (points_ok and suffix == ".ply")):
        hint = ("; a PLY file of points alone is read as a point cloud by load_model (families views, d2)"
                if suffix == ".ply" and V.shape[0] else "")
        raise MeshFormatError(f"{p}: no triangles were read (the file holds {V.shape[0]} vertices, "
                              f"{F.shape[0]} faces){hint}")
    if suffix in WELDED_ON_LOAD:
        V, F, n_welded = weld_exact(V, F)
        if n_welded:
            log.info("%s: welded %d coincident vertices", p, n_welded)
    return V, F


def weld_exact(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Merge vertices with bit-identical coordinates (STL-style unwelded meshes).

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    V : (n', 3) float64
        The distinct vertices, in order of first occurrence.
    F : (m, 3) int64
        Reindexed faces.
    n_merged : int
        n - n'.  When it is 0 the input arrays are returned unchanged.

    Notes
    -----
    -0.0 and +0.0 are merged (they are the same point).
    """
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    if V.shape[0] == 0:
        return V, F, 0
    key = np.ascontiguousarray(V + 0.0)  # + 0.0 turns -0.0 into +0.0
    _, first, inverse = np.unique(key.view(np.dtype((np.void, 24))).ravel(), return_index=True,
                                  return_inverse=True)
    if first.shape[0] == V.shape[0]:
        return V, F, 0
    order = np.argsort(first, kind="stable")  # keep the order of first occurrence
    rank = np.empty_like(order)
    rank[order] = np.arange(order.shape[0])
    return V[first[order]], rank[inverse.ravel()][F], int(V.shape[0] - first.shape[0])


# --------------------------------------------------------------------- helpers


def _limit(p: Path, what: str, n: int) -> None:
    if n < 0:
        raise MeshFormatError(f"{p}: negative {what} count ({n})")
    if n > MAX_ELEMENTS:
        raise MeshFormatError(f"{p}: the file announces {n} {what}, above the limit of {MAX_ELEMENTS} (MAX_ELEMENTS)")


def _text(p: Path, fmt: str) -> str:
    data = p.read_bytes()
    if b"\0" in data:
        raise MeshFormatError(f"{p}: not a text {fmt} file (it holds binary data)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise MeshFormatError(f"{p}: not a text {fmt} file (it is not ASCII/UTF-8 text)") from None


_NUMBER = re.compile(r"^[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?$|^[-+]?(?:nan|inf|infinity)$", re.IGNORECASE)


def _floats(p: Path, tokens: list[str], lineno: int, fmt: str) -> list[float]:
    try:
        if any("_" in t for t in tokens):  # float() accepts "1_0"; no mesh format does
            raise ValueError
        return [float(t) for t in tokens]
    except ValueError:
        bad = next((t for t in tokens if not _NUMBER.match(t)), tokens[0] if tokens else "")
        raise MeshFormatError(f"{p}: line {lineno}: {bad[:30]!r} is not a number "
                              f"(cannot be read as {fmt})") from None


def _int(p: Path, token: str, lineno: int, what: str) -> int:
    if not token.lstrip("+-").isdigit() or not token.isascii():
        raise MeshFormatError(f"{p}: line {lineno}: {what} {token[:30]!r} is not an integer")
    return int(token)


def _check_index(p: Path, i: int, n: int, lineno: int) -> None:
    if i < 0 or i >= n:
        raise MeshFormatError(f"{p}: line {lineno}: face indices must lie in 0..{n - 1} (the file has {n} "
                              f"vertices), found {i}; the file is corrupt")


def _fan(polys: list[list[int]]) -> np.ndarray:
    """Fan triangulation (v0, v_i, v_i+1) of polygons given as index lists (all have >= 3 entries)."""
    tris = [(q[0], q[i], q[i + 1]) for q in polys for i in range(1, len(q) - 1)]
    return np.array(tris, dtype=np.int64).reshape(-1, 3)


# ------------------------------------------------------------------------- OFF


def _content_lines(text: str) -> list[tuple[int, list[str]]]:
    """(line number, tokens) of the non-empty lines, comments (#...) removed."""
    out = []
    for no, line in enumerate(text.split("\n"), 1):
        if "#" in line:
            line = line.split("#", 1)[0]
        t = line.split()
        if t:
            out.append((no, t))
    return out


def _off_header(p: Path) -> None:
    """Validate the OFF header and counts from the first bytes, before the file is read whole."""
    with open(p, "rb") as fh:
        head = fh.read(4096)
    try:
        if b"\0" in head:
            raise UnicodeDecodeError("ascii", head, 0, 1, "NUL byte")
        text = head.decode("ascii")
    except UnicodeDecodeError:
        raise MeshFormatError(f"{p}: not an ASCII OFF file (binary or non-text content)") from None
    tokens: list[str] = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            tokens.extend(line.split())
        if len(tokens) >= 4:
            break
    if not tokens:
        raise MeshFormatError(f"{p}: the file holds no OFF header")
    nv, nf, _ = _off_counts(p, tokens)
    # Each vertex line needs at least 6 bytes ("0 0 0\n"), each face at least 8 ("3 0 1 2\n").
    if 6 * nv + 8 * nf > p.stat().st_size:
        raise MeshFormatError(f"{p}: truncated: the header announces {nv} vertices and {nf} faces "
                              "but the file is too short")


def _off_counts(p: Path, tokens: list[str]) -> tuple[int, int, int]:
    """(n_vertices, n_faces, number of header tokens) from the first tokens of an OFF file."""
    first = tokens[0].upper()
    rest = tokens[1:]
    used = 1
    if first.startswith("OFF") and len(first) > 3 and first[3:].isdigit():  # "OFF8 6 0" written without a space
        rest = [tokens[0][3:]] + rest
        used = 0
    elif first not in ("OFF", "COFF", "NOFF", "CNOFF", "STOFF", "STCOFF", "STNOFF", "STCNOFF"):
        raise MeshFormatError(f"{p}: first token must be 'OFF', got {tokens[0][:20]!r}")
    if len(rest) < 2:
        raise MeshFormatError(f"{p}: OFF header must give vertex and face counts")
    nv = _header_int(p, rest[0])
    nf = _header_int(p, rest[1])
    _limit(p, "vertices", nv)
    _limit(p, "faces", nf)
    return nv, nf, used


def _header_int(p: Path, token: str) -> int:
    if not token.lstrip("+-").isdigit() or not token.isascii():
        raise MeshFormatError(f"{p}: OFF header must give vertex and face counts as integers, got {token[:20]!r}")
    return int(token)


def _read_off(p: Path) -> tuple[np.ndarray, np.ndarray]:
    _off_header(p)
    text = _text(p, "OFF")
    if "#" not in text:
        fast = _off_fast(p, text)
        if fast is not None:
            return fast
    return _off_slow(p, text)


_WS = np.zeros(256, dtype=np.bool_)
_WS[[9, 10, 11, 12, 13, 32]] = True
_FLOAT_CHARS = np.zeros(256, dtype=np.bool_)
_FLOAT_CHARS[np.frombuffer(b"0123456789+-.eEnaNAifIFtyTY", np.uint8)] = True


def _off_fast(p: Path, text: str) -> tuple[np.ndarray, np.ndarray] | None:
    """The common OFF file (no comments, 3 numbers per vertex line, '3 i j k' per face line), fast.

    One compiled pass over the bytes checks the layout line by line and reads the face
    indices; the vertex block is parsed by NumPy (``np.fromstring``, correctly rounded as
    libigl's reader is: the same bits on all 400 benchmark models).  Returns None whenever
    the file is not exactly of that shape; the line-by-line reader then reads it, or names
    the line that is wrong.
    """
    import warnings

    data = text.encode("utf-8")
    head = data[:4096].split(None, 4)[:4]  # the header's first tokens
    if len(head) < 3:
        return None
    try:
        nv, nf, used = _off_counts(p, [t.decode() for t in head])
    except UnicodeDecodeError:
        return None
    if nv == 0 or nf == 0:
        return None
    first_line = next((ln for ln in data[:4096].split(b"\n") if ln.strip()), b"")  # the first non-empty line
    n_head = 1 if len(first_line.split()) - used >= 2 else 2
    from . import _compile, _kernels

    _compile.announce(_kernels.off_scan)  # the first kernel a new installation meets
    F = np.empty((nf, 3), dtype=np.int64)
    status, v0, v1 = _kernels.off_scan(np.frombuffer(data, np.uint8), n_head, nv, nf, _WS, _FLOAT_CHARS, F)
    if status != 0:
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            V = np.fromstring(data[v0:v1], dtype=np.float64, sep=" ")
    except ValueError:  # a token that is not a number
        return None
    if V.shape[0] != 3 * nv:
        return None
    return V.reshape(nv, 3), F


def _off_slow(p: Path, text: str) -> tuple[np.ndarray, np.ndarray]:
    lines = _content_lines(text)
    # Header: 'OFF' then counts, on one line or the next.
    head_tokens = [t for _, ts in lines[:2] for t in ts]
    nv, nf, used = _off_counts(p, head_tokens)
    n_head = 1 if len(lines[0][1]) - used >= 2 else 2  # counts on the 'OFF' line or on the next
    body = lines[n_head:]
    if len(body) < nv + nf:
        have_v = min(len(body), nv)
        raise MeshFormatError(f"{p}: truncated: the header announces {nv} vertices and {nf} faces, the file "
                              f"holds {have_v} vertex lines and {max(0, len(body) - nv)} face lines")
    if len(body) > nv + nf:
        raise MeshFormatError(f"{p}: the header announces {nv} vertices and {nf} faces ({nv + nf} lines), the "
                              f"file holds {len(body)} lines after the header; the counts or the file are wrong")
    # Vertices: the first three numbers of each line (colours or normals may follow).
    vlines = body[:nv]
    V = None
    if all(len(ts) == 3 for _, ts in vlines):
        try:
            V = np.array(_floats(p, [t for _, ts in vlines for t in ts], 0, "OFF"), dtype=np.float64).reshape(nv, 3)
        except MeshFormatError:
            V = None  # the loop below names the line
    if V is None:
        rows = []
        for no, ts in vlines:
            if len(ts) < 3:
                raise MeshFormatError(f"{p}: line {no}: a vertex needs 3 coordinates, got {len(ts)} "
                                      f"({' '.join(ts)[:40]!r})")
            rows.append(_floats(p, ts[:3], no, "OFF"))
        V = np.array(rows, dtype=np.float64).reshape(nv, 3)
    # Faces: 'k i_1 ... i_k' (a colour may follow).
    flines = body[nv:nv + nf]
    tri = [ts for _, ts in flines if len(ts) == 4 and ts[0] == "3"]
    if len(tri) == nf and nf:
        F = _checked_indices(p, [t for ts in tri for t in ts[1:]], nv, flines).reshape(nf, 3)
    else:
        polys = []
        for no, ts in flines:
            k = _int(p, ts[0], no, "face vertex count")
            if k < 3:
                hint = "; is it a vertex line? then the header's counts are wrong" if k < 2 else ""
                raise MeshFormatError(f"{p}: line {no}: a face needs at least 3 vertices, this one has {k} "
                                      f"({' '.join(ts)[:40]!r}){hint}")
            if len(ts) < k + 1:
                raise MeshFormatError(f"{p}: line {no}: the face announces {k} vertices but lists {len(ts) - 1}")
            idx = [_int(p, t, no, "face index") for t in ts[1:k + 1]]
            for i in idx:
                _check_index(p, i, nv, no)
            polys.append(idx)
        F = _fan(polys)
    return V, F


def _checked_indices(p: Path, tokens: list[str], nv: int, flines) -> np.ndarray:
    """Face indices from decimal tokens, refusing non-integers, negatives and values >= nv (any size)."""
    ok = all(t.isdigit() and t.isascii() for t in tokens)
    if ok:
        longest = max(map(len, tokens))
        if longest <= 18:  # fits int64 without overflow
            F = np.array(tokens, dtype=np.int64)
            if F.max() < nv:
                return F
    # Slow path: name the first bad line.
    out = []
    for no, ts in flines:
        for t in ts[1:4]:
            i = _int(p, t, no, "face index")
            _check_index(p, i, nv, no)
            out.append(i)
    return np.array(out, dtype=np.int64)


# ------------------------------------------------------------------------- OBJ

#: OBJ statements that do not define triangles and are skipped (materials, groups, normals, curves, ...).
_OBJ_SKIP = frozenset(
    "vt vn vp g o s usemtl mtllib l p cstype deg bmat step curv curv2 surf parm trim hole scrv sp end con mg "
    "bevel c_interp d_interp lod usemap maplib shadow_obj trace_obj ctech stech".split()
)


def _read_obj(p: Path) -> tuple[np.ndarray, np.ndarray]:
    text = _text(p, "OBJ")
    if "\\\n" in text:
        text = text.replace("\\\n", " ")  # line continuation
    else:
        fast = _obj_fast(p, text)
        if fast is not None:
            return fast
    verts: list[list[float]] = []
    polys: list[list[int]] = []
    for no, ts in _content_lines(text):
        key = ts[0]
        if key == "v":
            if len(ts) < 4:
                raise MeshFormatError(f"{p}: line {no}: a vertex needs 3 coordinates, got {len(ts) - 1}")
            verts.append(_floats(p, ts[1:4], no, "OBJ"))
            if len(verts) > MAX_ELEMENTS:
                _limit(p, "vertices", len(verts))
        elif key == "f":
            if len(ts) < 4:
                raise MeshFormatError(f"{p}: line {no}: a face needs at least 3 vertices, this one has "
                                      f"{len(ts) - 1} ({' '.join(ts)[:40]!r})")
            n = len(verts)
            idx = []
            for t in ts[1:]:
                i = _int(p, t.split("/", 1)[0], no, "face index")
                if i == 0:
                    raise MeshFormatError(f"{p}: line {no}: face index 0 (OBJ indices start at 1)")
                j = i - 1 if i > 0 else n + i  # negative: relative to the vertices defined so far
                if j < 0 or j >= n:
                    raise MeshFormatError(f"{p}: line {no}: face index {i} refers to no vertex (only {n} "
                                          "vertices are defined before this line); the file is corrupt")
                idx.append(j)
            polys.append(idx)
            if len(polys) > MAX_ELEMENTS:
                _limit(p, "faces", len(polys))
        elif key not in _OBJ_SKIP:
            raise MeshFormatError(f"{p}: line {no}: unknown OBJ statement {key[:20]!r} "
                                  "(not an OBJ file, or a corrupt one)")
    V = np.array(verts, dtype=np.float64).reshape(-1, 3)
    return V, _fan(polys)


def _obj_fast(p: Path, text: str) -> tuple[np.ndarray, np.ndarray] | None:
    """The common OBJ file, read by NumPy without a Python object per line: 'v x y z' and 'f i j k' lines
    (positive indices, each maybe with '/vt/vn'; no comment after them), texture and normal lines, comments,
    blank lines and a few other statements of :data:`_OBJ_SKIP`.

    Returns None whenever the file is not exactly of that shape (a polygon, a relative or out-of-range index,
    a fourth coordinate, a token that is not a number, ...); the line-by-line reader then reads it, or names
    the line that is wrong.  The coordinates are correctly rounded, as ``float`` rounds them.
    """
    import warnings

    b = np.frombuffer(text.encode("utf-8"), np.uint8).copy()
    b[(b == 9) | (b == 13)] = 32  # tabs, carriage returns: spaces
    ws = _WS[b]
    newline = b == 10
    line = np.cumsum(newline) - newline  # the line of each byte (a newline belongs to the line it ends)
    starts = np.r_[0, np.flatnonzero(newline) + 1]
    n_lines = starts.size
    ends = np.r_[np.flatnonzero(newline), b.size]  # one past each line's last byte
    c = [np.where(starts + i < ends, b[np.minimum(starts + i, b.size - 1)], 32) for i in range(3)]
    blank = np.bincount(line, weights=~ws, minlength=n_lines) == 0
    is_v = (c[0] == ord("v")) & _WS[c[1]]
    is_f = (c[0] == ord("f")) & _WS[c[1]]
    skip = blank | (c[0] == ord("#")) | ((c[0] == ord("v")) & np.isin(c[1], np.frombuffer(b"tnp", np.uint8))
                                         & _WS[c[2]])
    other = np.flatnonzero(~(is_v | is_f | skip))
    if not is_v.any() or not is_f.any() or other.size > 10_000:
        return None
    if any(text[starts[i]:ends[i]].split()[0] not in _OBJ_SKIP for i in other):
        return None
    nv, nf = int(is_v.sum()), int(is_f.sum())
    _limit(p, "vertices", nv)
    _limit(p, "faces", nf)
    b[starts[is_v | is_f]] = 32  # the statement letters
    vm, fm = is_v[line], is_f[line]
    vb, fb = b[vm], b[fm]
    if not (_FLOAT_CHARS[vb] | _WS[vb]).all():
        return None
    idx = np.arange(fb.size)
    slash = fb == ord("/")
    in_slash = np.maximum.accumulate(np.where(slash, idx, -1)) > np.maximum.accumulate(np.where(_WS[fb], idx, -1))
    fb[in_slash] = 32  # '/vt/vn' after an index
    if not (((fb >= 48) & (fb <= 57)) | _WS[fb]).all():
        return None
    for sel, part, want in ((vm, vb, 3), (fm, fb, 3)):  # exactly three tokens on each line
        w = _WS[part]
        tok = np.flatnonzero(~w & np.r_[True, w[:-1]])
        per_line = np.bincount(line[np.flatnonzero(sel)][tok], minlength=n_lines)
        if not (per_line[is_v if part is vb else is_f] == want).all():
            return None
        if part is fb:
            tok_end = np.flatnonzero(~w & np.r_[w[1:], True])
            if (tok_end - tok).max() >= 18:  # more digits than int64 holds: the line reader says which
                return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", DeprecationWarning)  # a token numpy stops at
            V = np.fromstring(vb.tobytes(), dtype=np.float64, sep=" ")
            F = np.fromstring(fb.tobytes(), dtype=np.int64, sep=" ")
    except (ValueError, DeprecationWarning):
        return None
    if V.size != 3 * nv or F.size != 3 * nf:
        return None
    F = F.reshape(nf, 3)
    defined = np.cumsum(is_v)[is_f]  # vertices defined before each face line
    if F.min() < 1 or (F.max(axis=1) > defined).any():
        return None
    return V.reshape(nv, 3), F - 1


# ------------------------------------------------------------------------- PLY

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8", "long": "i8", "int64": "i8",
    "ulong": "u8", "uint64": "u8",
}


def _ply_type(p: Path, name: str) -> str:
    if name not in _PLY_TYPES:
        raise MeshFormatError(f"{p}: unknown PLY property type {name!r}")
    return _PLY_TYPES[name]


def _read_ply(p: Path) -> tuple[np.ndarray, np.ndarray]:
    data = p.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise MeshFormatError(f"{p}: not a PLY file (no 'ply' magic or no 'end_header')")
    nl = data.find(b"\n", end)
    body = data[nl + 1:] if nl >= 0 else b""
    try:
        header = data[:end].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise MeshFormatError(f"{p}: the PLY header is not ASCII text") from None
    fmt = None
    elements: list[dict] = []
    for no, line in enumerate(header, 1):
        ts = line.split()
        if not ts or ts[0] in ("ply", "comment", "obj_info"):
            continue
        if ts[0] == "format":
            fmt = ts[1] if len(ts) > 1 else None
        elif ts[0] == "element":
            if len(ts) != 3:
                raise MeshFormatError(f"{p}: header line {no}: 'element NAME COUNT' expected")
            n = _int(p, ts[2], no, "element count")
            _limit(p, ts[1], n)
            elements.append({"name": ts[1], "count": n, "props": []})
        elif ts[0] == "property":
            if not elements:
                raise MeshFormatError(f"{p}: header line {no}: a property before any element")
            if len(ts) == 5 and ts[1] == "list":
                elements[-1]["props"].append((ts[4], _ply_type(p, ts[2]), _ply_type(p, ts[3])))
            elif len(ts) == 3:
                elements[-1]["props"].append((ts[2], _ply_type(p, ts[1]), None))
            else:
                raise MeshFormatError(f"{p}: header line {no}: malformed property {line.strip()[:40]!r}")
        else:
            raise MeshFormatError(f"{p}: header line {no}: unknown PLY header statement {ts[0][:20]!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise MeshFormatError(f"{p}: unknown PLY format {fmt!r}")
    names = [e["name"] for e in elements]
    if "vertex" not in names:
        raise MeshFormatError(f"{p}: a PLY file needs a 'vertex' element, found {names}")
    vprops = [q[0] for q in elements[names.index("vertex")]["props"]]
    if not all(c in vprops for c in "xyz"):
        raise MeshFormatError(f"{p}: the PLY vertex element lacks x, y or z")
    if "face" in names:
        fe = elements[names.index("face")]
        flist = [q for q in fe["props"] if q[2] is not None and q[0] in ("vertex_indices", "vertex_index")]
        if not flist:
            raise MeshFormatError(f"{p}: the PLY face element has no vertex_indices list")
    if fmt == "ascii":
        V, F = _ply_ascii(p, body, elements, data[:nl + 1].count(b"\n"))
    else:
        V, F = _ply_binary(p, body, elements, "<" if fmt == "binary_little_endian" else ">")
    return V, np.zeros((0, 3), np.int64) if F is None else F  # no face element: a point cloud


def _ply_ascii(p: Path, body: bytes, elements: list[dict], n_header: int) -> tuple[np.ndarray, np.ndarray]:
    try:
        text = body.decode("ascii")
    except UnicodeDecodeError:
        raise MeshFormatError(f"{p}: the ASCII PLY body holds non-text bytes") from None
    lines = [(n_header + no, ls.split()) for no, ls in enumerate(text.split("\n"), 1)]
    lines = [(no, ts) for no, ts in lines if ts]
    pos = 0
    V = F = None
    for e in elements:
        rows = lines[pos:pos + e["count"]]
        if len(rows) < e["count"]:
            raise MeshFormatError(f"{p}: truncated: the header announces {e['count']} {e['name']} elements, "
                                  f"the file holds {len(rows)}")
        pos += e["count"]
        if e["name"] == "vertex":
            cols = [i for i, q in enumerate(e["props"]) if q[0] in "xyz" and q[2] is None]
            order = [next(i for i, q in enumerate(e["props"]) if q[0] == c) for c in "xyz"]
            if any(q[2] is not None for q in e["props"]) or len(cols) < 3:
                raise MeshFormatError(f"{p}: PLY vertex elements with list properties are not supported")
            n_props = len(e["props"])
            out = []
            for no, ts in rows:
                if len(ts) != n_props:
                    raise MeshFormatError(f"{p}: line {no}: a vertex needs {n_props} values, got {len(ts)}")
                out.append(_floats(p, [ts[i] for i in order], no, "PLY"))
            V = np.array(out, dtype=np.float64).reshape(-1, 3)
        elif e["name"] == "face":
            polys = []
            nv = 0 if V is None else V.shape[0]
            if V is None:
                raise MeshFormatError(f"{p}: the PLY face element comes before the vertex element")
            for no, ts in rows:
                idx = _ply_ascii_face(p, e["props"], ts, no)
                for i in idx:
                    _check_index(p, i, nv, no)
                polys.append(idx)
            F = _fan(polys)
    if pos < len(lines):
        raise MeshFormatError(f"{p}: line {lines[pos][0]}: more lines than the header's elements announce")
    return V, F


def _ply_ascii_face(p: Path, props, ts: list[str], no: int) -> list[int]:
    k = 0
    idx: list[int] | None = None
    for name, _t_count, t_item in props:
        if k >= len(ts):
            raise MeshFormatError(f"{p}: line {no}: the face line ends early")
        if t_item is None:
            k += 1
            continue
        n = _int(p, ts[k], no, "list length")
        if n < 0 or k + 1 + n > len(ts):
            raise MeshFormatError(f"{p}: line {no}: the list announces {n} entries, the line holds fewer")
        vals = ts[k + 1:k + 1 + n]
        k += 1 + n
        if name in ("vertex_indices", "vertex_index"):
            if n < 3:
                raise MeshFormatError(f"{p}: line {no}: a face needs at least 3 vertices, this one has {n}")
            idx = [_int(p, t, no, "face index") for t in vals]
    if k != len(ts):
        raise MeshFormatError(f"{p}: line {no}: {len(ts) - k} values more than the face element declares")
    return idx  # type: ignore[return-value]


def _ply_binary(p: Path, body: bytes, elements: list[dict], bo: str) -> tuple[np.ndarray, np.ndarray]:
    pos = 0
    V = F = None
    for e in elements:
        n = e["count"]
        props = e["props"]
        if all(q[2] is None for q in props):  # fixed-size records
            dt = np.dtype([(f"p{i}", bo + q[1]) for i, q in enumerate(props)])
            need = dt.itemsize * n
            if pos + need > len(body):
                raise MeshFormatError(f"{p}: truncated: the {e['name']} element needs {need} bytes, "
                                      f"{len(body) - pos} are left")
            rec = np.frombuffer(body, dtype=dt, count=n, offset=pos)
            pos += need
            if e["name"] == "vertex":
                names = [q[0] for q in props]
                V = np.column_stack([rec[f"p{names.index(c)}"].astype(np.float64) for c in "xyz"])
            elif e["name"] == "face":
                raise MeshFormatError(f"{p}: the PLY face element has no vertex_indices list")
            continue
        if e["name"] != "face" or V is None:
            raise MeshFormatError(f"{p}: PLY element {e['name']!r} with list properties is not supported "
                                  "(only faces may hold lists, after the vertices)")
        F, pos = _ply_binary_faces(p, body, pos, n, props, bo, V.shape[0])
    if pos != len(body):
        raise MeshFormatError(f"{p}: {len(body) - pos} bytes after the elements the header announces")
    return V, F


def _ply_binary_faces(p: Path, body: bytes, pos: int, n: int, props, bo: str, nv: int):
    # Fast path: every face a triangle -> one structured dtype for the whole element.
    fields = []
    for i, (_, t_count, t_item) in enumerate(props):
        if t_item is None:
            fields.append((f"p{i}", bo + t_count))
        else:
            fields += [(f"n{i}", bo + t_count), (f"l{i}", bo + t_item, (3,))]
    dt = np.dtype(fields)
    li = next(i for i, q in enumerate(props) if q[0] in ("vertex_indices", "vertex_index"))
    if pos + dt.itemsize * n <= len(body):
        rec = np.frombuffer(body, dtype=dt, count=n, offset=pos)
        counts_ok = all((rec[f"n{i}"] == 3).all() for i, q in enumerate(props) if q[2] is not None)
        if counts_ok:
            F = rec[f"l{li}"].astype(np.int64)
            _check_binary_indices(p, F, nv)
            return F, pos + dt.itemsize * n
    # General path: one face at a time.
    polys = []
    for f in range(n):
        idx = None
        for name, t_count, t_item in props:
            if t_item is None:
                pos += np.dtype(t_count).itemsize
                continue
            c_dt = np.dtype(bo + t_count)
            if pos + c_dt.itemsize > len(body):
                raise MeshFormatError(f"{p}: truncated in face {f} of {n}")
            k = int(np.frombuffer(body, dtype=c_dt, count=1, offset=pos)[0])
            pos += c_dt.itemsize
            i_dt = np.dtype(bo + t_item)
            if k < 0 or pos + k * i_dt.itemsize > len(body):
                raise MeshFormatError(f"{p}: truncated in face {f} of {n}")
            vals = np.frombuffer(body, dtype=i_dt, count=k, offset=pos).astype(np.int64)
            pos += k * i_dt.itemsize
            if name in ("vertex_indices", "vertex_index"):
                if k < 3:
                    raise MeshFormatError(f"{p}: face {f}: a face needs at least 3 vertices, this one has {k}")
                idx = vals.tolist()
        polys.append(idx)
    F = _fan(polys)
    _check_binary_indices(p, F, nv)
    return F, pos


def _check_binary_indices(p: Path, F: np.ndarray, nv: int) -> None:
    if F.size and (F.min() < 0 or F.max() >= nv):
        bad = int(np.flatnonzero((F < 0).any(axis=1) | (F >= nv).any(axis=1))[0])
        raise MeshFormatError(f"{p}: face {bad}: index {F[bad].tolist()} outside 0..{nv - 1} "
                              f"(the file has {nv} vertices); the file is corrupt")


# ------------------------------------------------------------------------- STL


def _read_stl(p: Path) -> tuple[np.ndarray, np.ndarray]:
    data = p.read_bytes()
    if len(data) >= 84:
        (n,) = struct.unpack("<I", data[80:84])
        if 84 + 50 * n == len(data):
            _limit(p, "triangles", n)
            dt = np.dtype([("normal", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])
            tri = np.frombuffer(data, dtype=dt, count=n, offset=84)["v"].astype(np.float64).reshape(-1, 3)
            return tri, np.arange(3 * n, dtype=np.int64).reshape(-1, 3)
    if not data.lstrip().lower().startswith(b"solid"):
        if len(data) >= 84:
            (n,) = struct.unpack("<I", data[80:84])
            raise MeshFormatError(f"{p}: a binary STL announcing {n} triangles needs {84 + 50 * n} bytes, "
                                  f"the file has {len(data)} (truncated or not an STL file)")
        raise MeshFormatError(f"{p}: not an STL file (too short for binary STL, no 'solid' for ASCII STL)")
    text = _text(p, "STL")
    verts: list[list[float]] = []
    state = 0  # vertices seen in the current loop
    for no, ts in _content_lines(text):
        key = ts[0].lower()
        if key == "vertex":
            if len(ts) != 4:
                raise MeshFormatError(f"{p}: line {no}: 'vertex x y z' expected")
            verts.append(_floats(p, ts[1:], no, "STL"))
            state += 1
        elif key == "endloop":
            if state != 3:
                raise MeshFormatError(f"{p}: line {no}: a facet has {state} vertices; ASCII STL facets have 3")
            state = 0
        elif key not in ("solid", "endsolid", "facet", "outer", "endfacet"):
            raise MeshFormatError(f"{p}: line {no}: unknown ASCII STL statement {ts[0][:20]!r}")
    if state:
        raise MeshFormatError(f"{p}: truncated: the last facet is not closed")
    V = np.array(verts, dtype=np.float64).reshape(-1, 3)
    return V, np.arange(V.shape[0], dtype=np.int64).reshape(-1, 3)


# ------------------------------------------------------------------ glTF / GLB


def _read_gltf(p: Path) -> tuple[np.ndarray, np.ndarray]:
    try:
        import trimesh
    except ImportError:  # pragma: no cover - trimesh is a dependency
        raise MeshFormatError(f"{p}: reading {p.suffix} needs trimesh (pip install trimesh)") from None
    try:
        scene = trimesh.load(str(p), force="scene", process=False)
    except Exception as exc:  # trimesh raises many types on junk (ValueError, KeyError, JSONDecodeError, ...)
        raise MeshFormatError(f"{p}: cannot be read as {p.suffix[1:].upper()} "
                              f"({type(exc).__name__}: {str(exc)[:120]})") from None
    Vs, Fs, offset = [], [], 0
    skipped = 0
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        g = scene.geometry[geom_name]
        if not isinstance(g, trimesh.Trimesh):
            skipped += 1
            continue
        V = np.asarray(g.vertices, np.float64)
        V = V @ transform[:3, :3].T + transform[:3, 3]
        F = np.asarray(g.faces, np.int64)
        if F.size and (F.min() < 0 or F.max() >= V.shape[0]):
            raise MeshFormatError(f"{p}: primitive {geom_name!r} has face indices outside its {V.shape[0]} vertices")
        if np.linalg.det(transform[:3, :3]) < 0:
            F = F[:, ::-1]
        Vs.append(V)
        Fs.append(F + offset)
        offset += V.shape[0]
    if skipped:
        log.warning("%s: %d primitives that are not triangles (points, lines) were left out", p, skipped)
    if not Vs:
        raise MeshFormatError(f"{p}: the scene holds no triangles")
    return np.vstack(Vs), np.vstack(Fs)


_READERS = {".off": _read_off, ".obj": _read_obj, ".ply": _read_ply, ".stl": _read_stl,
            ".glb": _read_gltf, ".gltf": _read_gltf}


# ---------------------------------------------------------------------- writing


def save_mesh(path: str | os.PathLike, mesh: Mesh | tuple[np.ndarray, np.ndarray]) -> Path:
    """Write a mesh (format from the suffix: OFF, OBJ, PLY, STL) through libigl; returns the path."""
    import igl

    V, F = (mesh.vertices, mesh.faces) if isinstance(mesh, Mesh) else mesh
    p = Path(path)
    if p.suffix.lower() not in WRITE_SUFFIXES:
        raise MeshFormatError(f"{p}: cannot write format {p.suffix!r}; use one of {', '.join(WRITE_SUFFIXES)}")
    p.parent.mkdir(parents=True, exist_ok=True)
    ok = igl.write_triangle_mesh(str(p), np.ascontiguousarray(V, np.float64), np.ascontiguousarray(F, np.int64))
    if ok is False:
        raise MeshFormatError(f"{p}: libigl could not write the mesh")
    return p
