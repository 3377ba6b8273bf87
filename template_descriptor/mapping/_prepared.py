"""Mesh structures shared by the exact and far-field mean-value kernels.

Private module.  :func:`prepare` turns a validated (V, F) into the face order,
normals, centroids and scale that both :mod:`~template_descriptor.mapping.mean_value`
(exact mode) and :mod:`~template_descriptor.mapping._bvh` (far-field mode) use,
and caches them per mesh; :func:`make_ranges` cuts the Morton-ordered faces
into the ranges the compiled kernels evaluate.  It imports only
:mod:`~template_descriptor.mapping._mvc_kernels`, so the two front modules can
import it without a cycle.
"""

from __future__ import annotations

import hashlib
import logging
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..errors import MeshError
from . import _mvc_kernels as K

log = logging.getLogger(__name__)

__all__ = [
    "EPS_VERTEX",
    "EPS_SNAP",
    "EPS_DEGENERATE",
    "EXACT_CHUNK_FACES",
    "Ranges",
    "Prepared",
    "scale",
    "prepare",
    "make_ranges",
    "exact_ranges",
]

#: A point within ``EPS_VERTEX * L`` of a vertex (L: bounding-box diagonal of
#: the model) takes that vertex's value (Lagrange property).
EPS_VERTEX = 1e-12

#: A point within ``EPS_SNAP * L`` of a face takes the face's linear
#: interpolant (compiled path).
EPS_SNAP = 1e-12

#: Faces with doubled area |(v_2 - v_1) × (v_3 - v_1)| at most
#: ``EPS_DEGENERATE * (longest edge)²`` (collinear vertices, up to rounding)
#: are zero-area faces and are skipped.  Rounding alone makes that ratio about
#: 1e-14 on a collinear triple of model 351; a face just above the threshold
#: contributes at most about 1e-10 of the total weight even for a point next
#: to it, so skipping it is harmless, while keeping rounding-noise faces gave
#: them a random plane (an error of 3e-4 on 351, found by the cross-check).
EPS_DEGENERATE = 1e-10

#: Faces per cache-sized chunk in exact mode (consecutive along a Morton curve).
EXACT_CHUNK_FACES = 384

#: Meshes kept in the cache of :func:`prepare`.
CACHE_SIZE = 4


def scale(V: np.ndarray) -> float:
    """Diagonal L of the bounding box of the vertices (> 0 for a real mesh)."""
    L = float(K.extent(np.ascontiguousarray(V, dtype=np.float64))) if V.shape[0] else 0.0
    if not L > 0.0:
        raise MeshError("mean-value interpolation: all vertices coincide; the mesh has no extent")
    return L


class Ranges(NamedTuple):
    """Faces cut into ranges, each with private vertex and edge lists (passed whole to the kernels).

    Range r holds the faces ``order[f_ptr[r]:f_ptr[r+1]]`` (``order``: the
    Morton order of :class:`Prepared`), the local vertices
    ``v_gid[v_ptr[r]:v_ptr[r+1]]`` (global ids; coordinates in the same
    columns of ``P``) and the local edges ``e_ptr[r]:e_ptr[r+1]`` with end
    points ``e_a``, ``e_b`` (indices into the range's vertex block).
    ``fl_v[j]``, ``fl_e[j]``: corners and opposite edges of face ``order[j]``
    as local indices.  The vertex values go to the kernels separately, as
    ``f[v_gid]``.
    """

    f_ptr: np.ndarray  # (R+1,) int64
    v_ptr: np.ndarray  # (R+1,) int64
    v_gid: np.ndarray  # (Σ range vertices,) int64
    e_ptr: np.ndarray  # (R+1,) int64
    e_a: np.ndarray  # (Σ range edges,) int32
    e_b: np.ndarray  # (Σ range edges,) int32
    fl_v: np.ndarray  # (m, 3) int32
    fl_e: np.ndarray  # (m, 3) int32
    fN: np.ndarray  # (3, m) in ``order``: Ñ = (v2 - v1) x (v3 - v1), zero for zero-area faces
    P: np.ndarray  # (3, Σ range vertices) coordinates, copied per range


@dataclass
class Prepared:
    """Per-mesh structures (faces in Morton order); ``exact`` and ``tree`` are filled on first use."""

    V: np.ndarray
    F: np.ndarray
    L: float
    order: np.ndarray
    codes: np.ndarray
    ok: np.ndarray
    fN: np.ndarray  # (3, m) in ``order``: Ñ = (v2 - v1) x (v3 - v1), zero for zero-area faces
    centroids: np.ndarray  # (m, 3) in ``order``
    exact: Ranges | None = None
    tree: object | None = None


def make_ranges(prep: Prepared, f_ptr: np.ndarray) -> Ranges:
    """Ranges of the faces ``prep.order[f_ptr[r]:f_ptr[r+1]]``."""
    v_ptr, v_gid, e_ptr, e_a, e_b, fl_v, fl_e = K.build_ranges(prep.F, prep.order, f_ptr, prep.V.shape[0])
    return Ranges(
        f_ptr=f_ptr, v_ptr=v_ptr, v_gid=v_gid, e_ptr=e_ptr, e_a=e_a, e_b=e_b, fl_v=fl_v, fl_e=fl_e,
        fN=prep.fN, P=np.ascontiguousarray(prep.V[v_gid].T),
    )


_cache: OrderedDict[bytes, Prepared] = OrderedDict()
_cache_lock = threading.Lock()


def _key(V: np.ndarray, F: np.ndarray, Vs: np.ndarray, Fs: np.ndarray) -> bytes:
    """Cache key of the mesh (V, F) from the rows ``Vs``, ``Fs`` (all of V and F, or a sample)."""
    h = hashlib.sha256()
    h.update(np.asarray(V.shape + F.shape + (Vs.shape[0], Fs.shape[0]), np.int64).tobytes())
    h.update(np.ascontiguousarray(Vs))
    h.update(np.ascontiguousarray(Fs))
    return h.digest()


def prepare(V: np.ndarray, F: np.ndarray) -> Prepared:
    """Mesh structures shared by all calls on the same (V, F) (small LRU cache).

    ``V`` and ``F`` must be private float64 / int64 C-contiguous copies (as made
    by ``mean_value._check_inputs``); they are kept.
    """
    # The key hashes 1024-2047 rows of each array, and a hit is confirmed by comparing the arrays whole
    # (several times cheaper than hashing all of them).  Meshes that differ only in unsampled rows share
    # that key; the second one is then keyed on all of its bytes.
    key = _key(V, F, V[:: max(1, V.shape[0] // 1024)], F[:: max(1, F.shape[0] // 1024)])
    with _cache_lock:
        prep = _cache.get(key)
    if prep is not None and not (np.array_equal(prep.V, V) and np.array_equal(prep.F, F)):
        key = _key(V, F, V, F)
        with _cache_lock:
            prep = _cache.get(key)
    if prep is not None:
        with _cache_lock:
            if key in _cache:
                _cache.move_to_end(key)
        return prep
    codes, fN, ok, cen = K.face_data(V, F, EPS_DEGENERATE)
    if not ok.any():
        raise MeshError(
            f"mean-value interpolation: all {F.shape[0]} faces have zero area (collinear vertices); "
            "the surface is degenerate"
        )
    log.debug("mean value: preparing a mesh of %d faces (%d of zero area)", F.shape[0], int((~ok).sum()))
    order, codes, fN, cen = K.sort_faces(codes, fN, cen)  # Morton order (a stable sort)
    prep = Prepared(V=V, F=F, L=scale(V), order=order, codes=codes, ok=ok, fN=fN, centroids=cen)
    with _cache_lock:
        _cache.pop(key, None)  # a replaced entry moves to the end too
        _cache[key] = prep
        while len(_cache) > CACHE_SIZE:
            _cache.popitem(last=False)
    return prep


def exact_ranges(prep: Prepared) -> Ranges:
    """The exact mode's ranges: chunks of :data:`EXACT_CHUNK_FACES` consecutive faces (built once per mesh)."""
    if prep.exact is None:
        m = prep.F.shape[0]
        f_ptr = np.unique(np.r_[np.arange(0, m, EXACT_CHUNK_FACES), m]).astype(np.int64)
        prep.exact = make_ranges(prep, f_ptr)
    return prep.exact
