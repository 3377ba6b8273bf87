"""Reading point clouds: text (XYZ, PTS, CSV), PCD and LAS/LAZ files, as ``(n, 3)`` float64 points.

:func:`~template_descriptor.io.load_model` checks the file (it exists, is not empty, is under the size limit)
and calls :func:`read_points`; the vertex-only PLY is read by the mesh reader of :mod:`template_descriptor.io`.
Every reader is strict and bounded as the mesh readers are: at most :data:`~template_descriptor.mesh.MAX_ELEMENTS`
points, one-line :class:`~template_descriptor.errors.MeshFormatError` messages that name the file (and the line,
for text), finite coordinates.

Formats
-------
``.xyz``, ``.pts``, ``.csv``
    One point per line, ``x y z`` then any further columns (normals, colours, intensity), separated by spaces,
    tabs or commas; ``#`` and ``//`` comment lines are skipped.  A PTS file may start with its point count; a
    CSV file may start with a header row of column names, and then its ``x``, ``y``, ``z`` columns are taken
    wherever they are.
``.pcd``
    The Point Cloud Library's format (header version 0.7 and earlier), ``DATA ascii`` or ``DATA binary``.  Its
    ``x``, ``y``, ``z`` fields are taken; points with a NaN coordinate (the invalid pixels of an organized cloud,
    which the format allows when ``is_dense`` is false) are dropped.  ``DATA binary_compressed`` is refused with
    a hint to convert the file.
``.las``, ``.laz``
    ASPRS LiDAR files, read by `laspy <https://laspy.readthedocs.io>`_ (``pip install
    'template-descriptor[points]'``, which brings ``lazrs`` for LAZ); the scaled coordinates are taken.
"""

from __future__ import annotations

import io as _io
import logging
import re
import struct
import warnings
from pathlib import Path

import numpy as np

from .errors import MeshFormatError, TemplateDescriptorError
from .mesh import MAX_ELEMENTS

__all__ = ["TEXT_SUFFIXES", "POINT_SUFFIXES", "read_points"]

log = logging.getLogger(__name__)

#: Text files of points, a point per line.
TEXT_SUFFIXES = (".xyz", ".pts", ".csv")
#: Files that hold points only, read by :func:`read_points` (the vertex-only PLY aside).
POINT_SUFFIXES = TEXT_SUFFIXES + (".pcd", ".las", ".laz")

_SPLIT = re.compile(r"[\s,;]+")


def read_points(p: Path) -> np.ndarray:
    """The ``(n, 3)`` float64 points of a file of one of :data:`POINT_SUFFIXES` (already checked to exist).

    Raises
    ------
    MeshFormatError
        A malformed file, no points, a non-finite coordinate (text), more than ``MAX_ELEMENTS`` points.
    TemplateDescriptorError
        A LAS/LAZ file without laspy installed.
    """
    suffix = p.suffix.lower()
    if suffix in TEXT_SUFFIXES:
        P = _read_text(p, _text(p))
    elif suffix == ".pcd":
        P = _read_pcd(p)
    elif suffix in (".las", ".laz"):
        P = _read_las(p)
    else:
        raise MeshFormatError(f"{p}: not a point file; point formats are {', '.join(POINT_SUFFIXES)}")
    if P.shape[0] == 0:
        raise MeshFormatError(f"{p}: no points were read")
    if P.shape[0] > MAX_ELEMENTS:
        raise MeshFormatError(f"{p}: {P.shape[0]} points exceed the limit of {MAX_ELEMENTS} (MAX_ELEMENTS)")
    return np.ascontiguousarray(P, dtype=np.float64)


# ------------------------------------------------------------------------------------------------ text

def _text(p: Path, data: bytes | None = None) -> str:
    try:
        return (p.read_bytes() if data is None else data).decode("utf-8")
    except UnicodeDecodeError:
        raise MeshFormatError(f"{p}: not a text file of points (it is not UTF-8 text)") from None


def _is_number(t: str) -> bool:
    try:
        float(t)
    except ValueError:
        return False
    return True


def _read_text(p: Path, text: str, *, first_line: int = 1, columns: tuple[int, int, int] | None = None,
               header: bool = True, finite: bool = True) -> np.ndarray:
    """Points of a text body: a fast path for the common file (one C-level parse of every number), and a line
    by line one that finds the line at fault when the fast path does not account for every number.

    ``first_line``: the file's line number of the body's first line; ``columns``: the x, y, z columns (default
    the first three, or those a header row names); ``header``: whether a PTS count or a CSV header row may lead;
    ``finite``: a NaN or infinite coordinate is refused (else returned as it is).
    """
    lines = _Lines(text)
    no, ts = lines.next_content()
    if ts is None:
        raise MeshFormatError(f"{p}: no points were read")
    if header:
        if len(ts) == 1 and ts[0].isdigit() and p.suffix.lower() == ".pts":  # PTS: the point count
            no, ts = lines.next_content()
        elif not all(_is_number(t) for t in ts):  # a header row of column names
            columns = _named_columns(p, ts, no + first_line - 1)
            no, ts = lines.next_content()
        if ts is None:
            raise MeshFormatError(f"{p}: no points were read")
    ncols = len(ts)
    cols = columns or (0, 1, 2)
    if ncols <= max(cols):
        raise MeshFormatError(f"{p}, line {no + first_line - 1}: a point needs x y z, got {' '.join(ts)[:60]!r}")
    body = lines.rest_from(no)
    P = _fast(body, cols, p if first_line == 1 else None, no - 1)
    if P is None:
        P = _slow(p, body, cols, no + first_line - 1)
    ok = np.isfinite(P).all(axis=1)
    if finite and not ok.all():
        bad = _Lines(body).content_line(int(np.flatnonzero(~ok)[0]))
        raise MeshFormatError(f"{p}, line {no + first_line + bad - 2}: a coordinate is not finite")
    return P


class _Lines:
    """The content lines (not blank, not a comment) of a text, read from the top without splitting it all."""

    def __init__(self, text: str) -> None:
        self.text = text
        self.pos = 0
        self.no = 0
        self.starts: dict[int, int] = {}

    def next_content(self) -> tuple[int, list[str] | None]:
        while self.pos < len(self.text):
            end = self.text.find("\n", self.pos)
            end = len(self.text) if end < 0 else end
            self.no += 1
            self.starts[self.no] = self.pos
            s = self.text[self.pos:end].strip()
            self.pos = end + 1
            if s and not s.startswith(("#", "//")):
                return self.no, [t for t in _SPLIT.split(s) if t]
        return self.no, None

    def rest_from(self, no: int) -> str:
        return self.text[self.starts[no]:]

    def content_line(self, row: int) -> int:
        """1-based line of the ``row``-th content line (0-based)."""
        seen = -1
        for k, line in enumerate(self.text.splitlines(), 1):
            s = line.strip()
            if s and not s.startswith(("#", "//")):
                seen += 1
                if seen == row:
                    return k
        return 1


def _named_columns(p: Path, names: list[str], no: int) -> tuple[int, int, int]:
    low = [n.strip().strip('"\'').lower() for n in names]
    if all(a in low for a in "xyz"):
        return tuple(low.index(a) for a in "xyz")
    if len(low) >= 3 and not any(n in ("x", "y", "z") for n in low):
        return (0, 1, 2)  # named otherwise (e.g. "east north up"): the first three columns, as without a header
    raise MeshFormatError(f"{p}, line {no}: the header row {' '.join(names)[:80]!r} names no x, y and z columns")


def _fast(body: str, cols: tuple[int, int, int], path: Path | None, skip: int) -> np.ndarray | None:
    """The x, y, z columns of ``body`` parsed by NumPy's C reader, from ``path`` past its first ``skip`` lines
    where given (faster than from the text, which is known to be UTF-8 with ASCII numbers).

    None where that fails, or where a ``//`` comment is present: the slow path then reads the body, or says which
    line is at fault.
    """
    if "//" in body or body.count("\n") + 1 > MAX_ELEMENTS + 64:
        return None
    head = body.lstrip()[:4096]
    first = head[:head.find("\n")] if "\n" in head else head
    sep = "," if "," in first else (";" if ";" in first else None)
    src = path if path is not None else _io.StringIO(body)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            P = np.loadtxt(src, dtype=np.float64, delimiter=sep, comments="#", ndmin=2, usecols=cols,
                           skiprows=skip if path is not None else 0, encoding="latin1")
    except (ValueError, UserWarning):
        return None
    return P if P.shape[0] <= MAX_ELEMENTS else None


def _slow(p: Path, body: str, cols: tuple[int, int, int], first: int) -> np.ndarray:
    """The x, y, z columns of ``body`` line by line (``first``: the file's line number of its first line)."""
    out = []
    need = max(cols) + 1
    for k, line in enumerate(body.splitlines()):
        s = line.strip()
        if not s or s.startswith(("#", "//")):
            continue
        ts = [t for t in _SPLIT.split(s) if t]
        if len(ts) < need:
            raise MeshFormatError(f"{p}, line {first + k}: a point needs x y z (column{'s' if need > 1 else ''} "
                                  f"{', '.join(str(c + 1) for c in cols)}), got {s[:60]!r}")
        try:
            out.append([float(ts[c]) for c in cols])
        except ValueError:
            raise MeshFormatError(f"{p}, line {first + k}: x y z must be numbers, got {s[:60]!r}") from None
        if len(out) > MAX_ELEMENTS:
            raise MeshFormatError(f"{p}: more than {MAX_ELEMENTS} points (MAX_ELEMENTS)")
    return np.asarray(out, np.float64).reshape(-1, 3)


# ------------------------------------------------------------------------------------------------ PCD

_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
              ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}
_PCD_HEADER_BYTES = 1 << 16


def _read_pcd(p: Path) -> np.ndarray:
    data = p.read_bytes()
    head: dict[str, list[str]] = {}
    pos = 0
    no = 0
    while "DATA" not in head:
        end = data.find(b"\n", pos)
        if end < 0 or end > _PCD_HEADER_BYTES:
            raise MeshFormatError(f"{p}: not a PCD file (no 'DATA' line in its header)")
        no += 1
        try:
            line = data[pos:end].decode("ascii").strip()
        except UnicodeDecodeError:
            raise MeshFormatError(f"{p}: not a PCD file (line {no} of the header is not text, and no 'DATA' line "
                                  "came before it)") from None
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        if key.upper() not in _PCD_KEYS:
            raise MeshFormatError(f"{p}, line {no}: {key[:30]!r} is not a PCD header entry "
                                  f"({', '.join(_PCD_KEYS)})")
        head[key.upper()] = vals
    fields = head.get("FIELDS", [])
    if not fields:
        raise MeshFormatError(f"{p}: the PCD header has no FIELDS")
    n_f = len(fields)
    sizes = _pcd_ints(p, head, "SIZE", n_f, None)
    types = head.get("TYPE", ["F"] * n_f)
    counts = _pcd_ints(p, head, "COUNT", n_f, 1)
    if len(types) != n_f:
        raise MeshFormatError(f"{p}: the PCD header has {len(types)} TYPE entries for {n_f} FIELDS")
    n = _pcd_points(p, head)
    try:
        ix = [fields.index(a) for a in "xyz"]
    except ValueError:
        raise MeshFormatError(f"{p}: the PCD fields {' '.join(fields)!r} have no x, y and z") from None
    if any(counts[i] != 1 for i in ix):
        raise MeshFormatError(f"{p}: the PCD fields x, y, z must have COUNT 1")
    mode = (head["DATA"] or [""])[0].lower()
    if mode == "ascii":
        start = [sum(counts[:i]) for i in range(n_f)]
        P = _read_text(p, _text(p, data[pos:]), first_line=no + 1, columns=tuple(start[i] for i in ix),
                       header=False, finite=False)
        if P.shape[0] != n:
            raise MeshFormatError(f"{p}: the PCD header says {n} points, the data has {P.shape[0]}")
    elif mode == "binary":
        dt = []
        for i, (f, t, s, c) in enumerate(zip(fields, types, sizes, counts)):
            code = _PCD_TYPES.get((t.upper(), s))
            if code is None:
                raise MeshFormatError(f"{p}: PCD field {f!r} has TYPE {t} SIZE {s}, which PCD does not define")
            dt.append((f"f{i}", "<" + code, (c,)) if c > 1 else (f"f{i}", "<" + code))
        dtype = np.dtype(dt)
        need = n * dtype.itemsize
        if len(data) - pos < need:
            raise MeshFormatError(f"{p}: the binary PCD data holds {len(data) - pos} bytes, {n} points of "
                                  f"{dtype.itemsize} bytes need {need}")
        rec = np.frombuffer(data, dtype=dtype, count=n, offset=pos)
        P = np.column_stack([rec[f"f{i}"].astype(np.float64) for i in ix])
    elif mode == "binary_compressed":
        raise MeshFormatError(f"{p}: 'DATA binary_compressed' PCD files are not read; convert it to binary or "
                              "ascii first (PCL: pcl_convert_pcd_ascii_binary IN OUT 1; Open3D: write_point_cloud "
                              "with compressed=False)")
    else:
        raise MeshFormatError(f"{p}: PCD 'DATA {mode[:20]}' is not one of ascii, binary, binary_compressed")
    ok = np.isfinite(P).all(axis=1)
    if not ok.all():
        log.info("%s: dropped %d points with a NaN or infinite coordinate", p, int((~ok).sum()))
        P = P[ok]
    return P


def _pcd_ints(p: Path, head: dict, key: str, n_f: int, default: int | None) -> list[int]:
    vals = head.get(key)
    if vals is None:
        if default is None:
            raise MeshFormatError(f"{p}: the PCD header has no {key}")
        return [default] * n_f
    if len(vals) != n_f or not all(v.isdigit() and int(v) > 0 for v in vals):
        raise MeshFormatError(f"{p}: the PCD {key} line {' '.join(vals)[:60]!r} must give a positive integer "
                              f"for each of the {n_f} FIELDS")
    return [int(v) for v in vals]


def _pcd_points(p: Path, head: dict) -> int:
    def one(key):
        v = head.get(key)
        if v is None:
            return None
        if len(v) != 1 or not v[0].isdigit():
            raise MeshFormatError(f"{p}: the PCD {key} line {' '.join(v)[:40]!r} must be one integer")
        return int(v[0])

    n = one("POINTS")
    w, h = one("WIDTH"), one("HEIGHT")
    if n is None:
        if w is None:
            raise MeshFormatError(f"{p}: the PCD header gives neither POINTS nor WIDTH")
        n = w * (h or 1)
    if n > MAX_ELEMENTS:
        raise MeshFormatError(f"{p}: the PCD header says {n} points, above the limit of {MAX_ELEMENTS}")
    return n


# ------------------------------------------------------------------------------------------------ LAS/LAZ

def _read_las(p: Path) -> np.ndarray:
    try:
        import laspy
    except ImportError:
        raise TemplateDescriptorError(f"{p}: reading LAS/LAZ files needs laspy: "
                                      "pip install 'template-descriptor[points]'") from None
    try:
        with laspy.open(_io.BytesIO(p.read_bytes())) as f:
            n = int(f.header.point_count)
            if n > MAX_ELEMENTS:
                raise MeshFormatError(f"{p}: the LAS header says {n} points, above the limit of {MAX_ELEMENTS}")
            las = f.read()
    except MeshFormatError:
        raise
    except laspy.errors.LaspyException as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if "backend" in msg.lower() or "laz" in msg.lower() and "lazrs" not in msg.lower():
            msg += " (LAZ needs a backend: pip install 'template-descriptor[points]', which brings lazrs)"
        raise MeshFormatError(f"{p}: not a readable LAS/LAZ file ({msg[:200]})") from None
    except (ValueError, OSError, EOFError, IndexError, KeyError, struct.error) as exc:
        raise MeshFormatError(f"{p}: not a readable LAS/LAZ file ({type(exc).__name__}: {str(exc)[:160]})") from None
    return np.column_stack([np.asarray(las.x, np.float64), np.asarray(las.y, np.float64),
                            np.asarray(las.z, np.float64)])

