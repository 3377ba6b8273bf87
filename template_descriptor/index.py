"""A shape index: describe a collection once, then query it with new models.

A :class:`ShapeIndex` holds the descriptors FV(S) of a collection of models
(their names and source paths) together with the parameters that made them,
and answers "which models look like this one?": the query model Q is
described with the *same* parameters and its k nearest descriptors in
Euclidean distance ‖FV(Q) − FV(S)‖₂ (the paper's §3 measure) are returned.

Search
------
Exact search (NumPy/BLAS, :class:`ExactSearch`) is the default.  Above
:data:`FAISS_MIN_SIZE` descriptors, or on request (``search="faiss"``),
approximate search through FAISS (``pip install 'template-descriptor[scale]'``,
:class:`FaissSearch`) is used; its candidates are re-scored exactly, so the
reported distances are always exact float64 distances.  The threshold and the
FAISS configuration come from ``benchmarks/bench_search.py``
(results/search.md).

On-disk format (version :data:`FORMAT_VERSION`)
-----------------------------------------------
An index is a directory::

    INDEX/
      index.json            the manifest (below); the single commit point
      data-<sha12>.npz      descriptors (n, d) float64, names (n,) str,
                            paths (n,) str, sha256 (n,) str (source file checksums)
      faiss-<sha12>.bin     optional: the FAISS index (FAISS's own serialization,
                            ``faiss.serialize_index``), for indexes searched with FAISS
      .lock                 taken (flock) while a process writes the index

``index.json`` holds ``format`` (``"template-descriptor-index"``),
``format_version``, ``package_version``, ``identity`` (the JSON parameters that
change descriptors: templates, mapping, N, …), ``n``, ``dim``, ``data`` (the
data file's name) and ``data_sha256`` (its checksum), ``faiss`` (null, or the
FAISS file's name, checksum and configuration), ``search``, ``created`` and
``updated`` (ISO 8601 UTC).  Nothing is pickled: the ``.npz`` is read with
``allow_pickle=False``.

Saving writes a new data file (named by its content) and then replaces
``index.json`` atomically (``os.replace``); only then are data files that the
manifest no longer names removed.  A save killed at any point therefore leaves
either the previous index or the new one, never a mixture.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .errors import TemplateDescriptorError
from .params import TemplateDescriptor

log = logging.getLogger(__name__)

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "FAISS_MIN_SIZE",
    "ShapeIndexError",
    "IndexFormatError",
    "IndexMismatchError",
    "Hit",
    "ExactSearch",
    "FaissSearch",
    "ShapeIndex",
]

FORMAT = "template-descriptor-index"
FORMAT_VERSION = 1

#: The FAISS configuration of an index (measured: results/search.md).
FAISS_PARAMS = dict(method="ivf", nprobe=16)

#: Re-ranking an index of several descriptor families fuses dense (n, n) matrices: up to this many models.
RERANK_FUSED_MAX = 5_000

#: Collections at least this large are searched with FAISS when it is installed and ``search="auto"``:
#: exact single queries take more than 5 ms from about 3·10⁴ descriptors on, while IVF-Flat with 16 probes
#: keeps recall@10 ≥ 0.99 up to 10⁶ (measured: results/search.md).
FAISS_MIN_SIZE = 50_000


class ShapeIndexError(TemplateDescriptorError):
    """An index cannot be built, read, written or queried."""


class IndexFormatError(ShapeIndexError):
    """An index directory is missing, corrupt, or of another format version."""


class IndexMismatchError(ShapeIndexError):
    """A query (or added model) was described with other parameters than the index."""


# ------------------------------------------------------------------- search


def _as_queries(Q, dim: int) -> np.ndarray:
    Q = np.asarray(Q, dtype=np.float64)
    if Q.ndim == 1:
        Q = Q[None, :]
    if Q.ndim != 2 or Q.shape[1] != dim:
        raise IndexMismatchError(f"query descriptors have shape {Q.shape}, the index holds {dim} values per model")
    if not np.isfinite(Q).all():
        raise ShapeIndexError("a query descriptor holds NaN or infinite values")
    return Q


def _rescore(X: np.ndarray, Q: np.ndarray, cand: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Exact distances ‖q − x_j‖₂ (from differences) for candidate rows, the k best, ties by row order.

    ``cand`` is (m, c) with -1 for missing candidates.
    """
    m = Q.shape[0]
    dist = np.full((m, k), np.inf)
    idx = np.full((m, k), -1, dtype=np.int64)
    for r in range(m):
        c = cand[r]
        c = np.unique(c[c >= 0])  # sorted: ties then go to the earlier row
        if c.size == 0:
            continue
        d = np.sqrt(np.einsum("ij,ij->i", X[c] - Q[r], X[c] - Q[r]))
        o = np.argsort(d, kind="stable")[:k]
        dist[r, :o.size], idx[r, :o.size] = d[o], c[o]
    return dist, idx


class ExactSearch:
    """Exact k-nearest-neighbour search in Euclidean distance (NumPy/BLAS).

    Candidates come from the Gram expansion ‖x‖² − 2 x·q (one matrix product
    per block of queries); the best ``k + 16`` are then re-scored from the
    differences, so the returned distances and their order are exact (the
    expansion alone loses near-equal distances to cancellation).

    Parameters
    ----------
    X : (n, d) array_like of float
        The database descriptors.
    block_bytes : int, default 2**27
        Memory for one block of query-database products.
    """

    name = "exact"

    def __init__(self, X: np.ndarray, *, block_bytes: int = 1 << 27) -> None:
        self.X = np.ascontiguousarray(X, dtype=np.float64)
        self.sq = np.einsum("ij,ij->i", self.X, self.X)
        self.block_bytes = int(block_bytes)
        self._buf: np.ndarray | None = None

    def search(self, Q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The k nearest rows of each query: ``(distances (m, k), indices (m, k))``, nearest first.

        With fewer than k rows, the missing entries are ``inf`` / ``-1``.
        """
        X = self.X
        n = X.shape[0]
        Q = _as_queries(Q, X.shape[1])
        k = int(k)
        if k < 1:
            raise ValueError(f"k must be at least 1, got {k}")
        if n == 0:
            return np.full((Q.shape[0], k), np.inf), np.full((Q.shape[0], k), -1, dtype=np.int64)
        c = min(n, k + 16)
        step = max(1, min(Q.shape[0], self.block_bytes // (8 * n)))
        if self._buf is None or self._buf.shape[0] < step or self._buf.shape[1] != n:
            self._buf = np.empty((step, n))  # kept: fresh pages for every call cost more than the product
        dists, idxs = [], []
        for s in range(0, Q.shape[0], step):
            Qb = Q[s:s + step]
            G = self._buf[:Qb.shape[0]]
            np.matmul(Qb, X.T, out=G)  # ‖x‖² − 2 x·q, in place
            G *= -2.0
            G += self.sq
            if c < n:
                cand = np.argpartition(G, c - 1, axis=1)[:, :c]
            else:
                cand = np.broadcast_to(np.arange(n), (Qb.shape[0], n))
            d, i = _rescore(X, Qb, cand, k)
            dists.append(d)
            idxs.append(i)
        return np.vstack(dists), np.vstack(idxs)


def faiss_available() -> bool:
    try:
        import faiss  # noqa: F401
    except ImportError:
        return False
    return True


def _import_faiss():
    try:
        import faiss
    except ImportError:
        raise ShapeIndexError("approximate search needs FAISS: pip install 'template-descriptor[scale]' "
                              "(faiss-cpu), or use search='exact'") from None
    return faiss


class FaissSearch:
    """Approximate k-nearest-neighbour search through FAISS, re-scored exactly.

    Parameters
    ----------
    X : (n, d) array_like of float
        The database descriptors (FAISS holds a float32 copy; re-scoring uses ``X``).
    method : {"ivf", "hnsw"}, default "ivf"
        ``"ivf"``: an inverted file of ``nlist`` k-means cells with flat
        (uncompressed) lists, ``nprobe`` cells visited per query
        (``IndexIVFFlat``).  ``"hnsw"``: a hierarchical navigable small-world
        graph with ``M`` links per node (``IndexHNSWFlat``).
    nlist : int, optional
        IVF cells; default ``round(sqrt(n))`` (at least 1).
    nprobe : int, default 16
        IVF cells visited per query.
    M, ef_construction, ef_search : int
        HNSW links per node, build-time and query-time beam widths.
    candidates : int, optional
        How many FAISS neighbours to re-score; default ``max(2 k, k + 16)``.
    seed : int, default 0
        k-means seed and training sample (IVF), so builds are repeatable.
    threads : int, optional
        OpenMP threads for FAISS; default: FAISS's own.
    """

    name = "faiss"

    def __init__(self, X: np.ndarray, method: str = "ivf", *, nlist: int | None = None, nprobe: int = 16,
                 M: int = 32, ef_construction: int = 80, ef_search: int = 64, candidates: int | None = None,
                 seed: int = 0, threads: int | None = None, prebuilt: bytes | None = None) -> None:
        faiss = _import_faiss()
        if threads is not None:
            faiss.omp_set_num_threads(int(threads))
        self.X = np.ascontiguousarray(X, dtype=np.float64)
        n, d = self.X.shape
        self.method = method
        self.candidates = candidates
        if prebuilt is not None:
            index = faiss.deserialize_index(np.frombuffer(prebuilt, dtype=np.uint8))
            if index.ntotal != n or index.d != d:
                raise ShapeIndexError(f"the stored FAISS index holds {index.ntotal} × {index.d} vectors, "
                                      f"the descriptors {n} × {d}")
            self.index = index
            self.nlist = int(getattr(index, "nlist", 0))
            self.set_search_params(nprobe=nprobe, ef_search=ef_search)
            return
        X32 = np.ascontiguousarray(self.X, dtype=np.float32)
        if method == "ivf":
            self.nlist = int(nlist or max(1, round(np.sqrt(n))))
            quantizer = faiss.IndexFlatL2(d)
            index = faiss.IndexIVFFlat(quantizer, d, self.nlist, faiss.METRIC_L2)
            index.cp.seed = int(seed)
            rng = np.random.default_rng(seed)
            n_train = min(n, 64 * self.nlist)
            train = X32 if n_train == n else X32[np.sort(rng.choice(n, n_train, replace=False))]
            if n < self.nlist:
                raise ShapeIndexError(f"IVF with {self.nlist} cells needs at least that many descriptors, got {n}")
            index.train(train)
            index.add(X32)
            index.nprobe = int(nprobe)
        elif method == "hnsw":
            index = faiss.IndexHNSWFlat(d, int(M), faiss.METRIC_L2)
            index.hnsw.efConstruction = int(ef_construction)
            index.add(X32)
            index.hnsw.efSearch = int(ef_search)
        else:
            raise ValueError(f"method must be 'ivf' or 'hnsw', got {method!r}")
        self.index = index

    def to_bytes(self) -> bytes:
        """FAISS's own serialization of the index (``faiss.serialize_index``; not a pickle)."""
        faiss = _import_faiss()
        return faiss.serialize_index(self.index).tobytes()

    def set_search_params(self, *, nprobe: int | None = None, ef_search: int | None = None) -> None:
        """Change the query-time effort (IVF ``nprobe`` or HNSW ``efSearch``)."""
        if nprobe is not None and self.method == "ivf":
            self.index.nprobe = int(nprobe)
        if ef_search is not None and self.method == "hnsw":
            self.index.hnsw.efSearch = int(ef_search)

    def search(self, Q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`ExactSearch.search`, over FAISS's candidates."""
        Q = _as_queries(Q, self.X.shape[1])
        k = int(k)
        c = self.candidates or max(2 * k, k + 16)
        _, cand = self.index.search(np.ascontiguousarray(Q, dtype=np.float32), c)
        return _rescore(self.X, Q, cand, k)


def _resolve_search(search: str, n: int) -> str:
    if search not in ("auto", "exact", "faiss"):
        raise ValueError(f"search must be 'auto', 'exact' or 'faiss', got {search!r}")
    if search == "auto":
        return "faiss" if n >= FAISS_MIN_SIZE and faiss_available() else "exact"
    return search


# --------------------------------------------------------------- parameters


def _runtime(est: TemplateDescriptor, **overrides: Any) -> TemplateDescriptor:
    """A copy of ``est`` with other run-time settings (``n_jobs``, ``scheduler``, ``verbose``)."""
    return TemplateDescriptor(**{**est.get_params(), **{k: v for k, v in overrides.items() if v is not None}})


def _template_sources(est: TemplateDescriptor) -> list[str]:
    """The templates as given (names or files), so that a loaded index finds them again."""
    return [str(t) if isinstance(t, (str, os.PathLike)) else t.name for t in est.templates]


def identity_differences(mine: dict, theirs: dict) -> list[str]:
    """``"key: index has A, query has B"`` for each descriptor parameter that differs (keys in both)."""
    out = []
    for key in sorted(set(mine) & set(theirs)):
        if mine[key] != theirs[key]:
            out.append(f"{key}: the index has {mine[key]!r}, the query {theirs[key]!r}")
            if key == "template_bases":
                out[-1] += (" (the templates' harmonic bases differ, so the descriptors are not comparable: "
                            "load each template with the basis file the index was built with, NAME.basis.npz "
                            "beside NAME.off, or rebuild the index)")
    return out


# -------------------------------------------------------------------- index


@dataclass(frozen=True)
class Hit:
    """One result of :meth:`ShapeIndex.query`: a model of the index and its distance ‖FV(Q) − FV(S)‖₂."""

    name: str
    path: str
    distance: float
    index: int

    def to_dict(self) -> dict:
        return {"name": self.name, "path": self.path, "distance": self.distance}


def _sha256_file(p: Path) -> str:
    from .storage import file_sha256

    return file_sha256(p)


def _fsync_dir(p: Path) -> None:
    try:
        fd = os.open(p, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


class ShapeIndex:
    """Descriptors of a collection of models, their names and paths, and the parameters that made them.

    Build one with :meth:`build` (or :meth:`load` a saved one), grow it with
    :meth:`add`, search it with :meth:`query`, write it with :meth:`save`.

    Parameters
    ----------
    descriptors : (n, d) array_like of float
        FV(S) of each model, one per row.
    names, paths : sequences of str
        Each model's name (file stem) and source path ("" for in-memory meshes).
    estimator : TemplateDescriptor
        The parameters that made the descriptors.
    sha256 : sequence of str, optional
        Checksums of the source files ("" for in-memory meshes).
    search : {"auto", "exact", "faiss"}, default "auto"
        ``"auto"``: FAISS from :data:`FAISS_MIN_SIZE` models on when installed, else exact.

    Examples
    --------
    >>> from template_descriptor.index import ShapeIndex
    >>> idx = ShapeIndex.build(paths, templates=["sphere"])      # doctest: +SKIP
    >>> idx.save("shapes.index")                                  # doctest: +SKIP
    >>> [h.name for h in ShapeIndex.load("shapes.index").query("chair.off", k=3)]  # doctest: +SKIP
    """

    def __init__(self, descriptors, names: Sequence[str], paths: Sequence[str], estimator: TemplateDescriptor, *,
                 sha256: Sequence[str] | None = None, search: str = "auto", identity: dict | None = None,
                 created: str | None = None) -> None:
        D = np.asarray(descriptors, dtype=np.float64)
        self.estimator = estimator
        self.identity = identity if identity is not None else estimator.identity()
        width = sum(b.width for b in estimator.blocks())
        if D.size == 0:
            D = D.reshape(0, width)
        if D.ndim != 2 or D.shape[1] != width:
            raise ShapeIndexError(f"descriptors have shape {D.shape}, expected (n, {width}) for these parameters")
        self.descriptors = D
        self.names = [str(s) for s in names]
        self.paths = [str(s) for s in paths]
        self.sha256 = [str(s) for s in sha256] if sha256 is not None else [""] * len(self.names)
        if not (len(self.names) == len(self.paths) == len(self.sha256) == D.shape[0]):
            raise ShapeIndexError("descriptors, names, paths and checksums must have one entry per model")
        _resolve_search(search, 0)
        self.search = search
        self.created = created or _now()
        self.failures: list[tuple[str, str]] = []
        self._searcher: Any = None
        self._rr: Any = None  # the re-ranking graph, built on first use
        self._faiss_stored: tuple[Path, dict] | None = None  # (file, manifest entry) of a saved FAISS index

    # ------------------------------------------------------------ building

    def __len__(self) -> int:
        return self.descriptors.shape[0]

    @property
    def dim(self) -> int:
        return self.descriptors.shape[1]

    @staticmethod
    def _sources(items) -> tuple[list[str], list[str]]:
        from .mesh import Mesh

        paths, shas = [], []
        for it in items:
            if isinstance(it, Mesh):
                paths.append("")
                shas.append("")
            else:
                p = Path(it)
                paths.append(str(p.resolve()) if p.exists() else str(p))
                shas.append(_sha256_file(p) if p.is_file() else "")
        return paths, shas

    @classmethod
    def build(cls, paths_or_meshes, templates: Any = ("sphere",), families: Sequence[str] = ("template",), *,
              estimator: TemplateDescriptor | None = None, cache_dir: str | os.PathLike | None = None,
              on_error: str = "collect", search: str = "auto", **params: Any) -> ShapeIndex:
        """Describe a collection and index it.

        Parameters
        ----------
        paths_or_meshes : iterable of paths or Mesh
        templates, families, **params
            The descriptor parameters (:class:`~template_descriptor.params.TemplateDescriptor`'s:
            ``mapping``, ``n_coefficients``, ``tolerance``, …, and the run-time ``n_jobs``,
            ``scheduler``, ``verbose``), or give ``estimator``.
        cache_dir : path, optional
            Per-model descriptor cache (a rerun resumes).
        on_error : {"collect", "raise"}
            Models that fail are left out and listed in ``index.failures`` (or raise).
        search : {"auto", "exact", "faiss"}

        Returns
        -------
        ShapeIndex
        """
        if estimator is None:
            estimator = TemplateDescriptor(templates=templates, families=families, **params)
        elif params:
            estimator = _runtime(estimator, **params)
        idx = cls(np.zeros((0, sum(b.width for b in estimator.blocks()))), [], [], estimator, search=search)
        idx.add(paths_or_meshes, cache_dir=cache_dir, on_error=on_error)
        return idx

    def add(self, paths_or_meshes, *, cache_dir: str | os.PathLike | None = None, on_error: str = "collect",
            n_jobs: int | None = None, scheduler: str | None = None, verbose: bool | None = None) -> list[str]:
        """Describe more models with the index's parameters and append them.

        Files already in the index (same path and checksum) are skipped.

        Parameters
        ----------
        cache_dir, on_error
            As in :meth:`build`.
        n_jobs, scheduler, verbose : optional
            Run-time settings for this call (default: the index's estimator's).

        Returns
        -------
        list of str
            The names added.  Models that failed are in ``self.failures``.
        """
        from .mesh import Mesh

        est = _runtime(self.estimator, n_jobs=n_jobs, scheduler=scheduler, verbose=verbose)
        items = list(paths_or_meshes)
        paths, shas = self._sources(items)
        have = set(zip(self.paths, self.sha256))
        keep = [i for i in range(len(items)) if isinstance(items[i], Mesh) or (paths[i], shas[i]) not in have]
        if len(keep) < len(items):
            log.info("%d models are already in the index and were skipped", len(items) - len(keep))
        items = [items[i] for i in keep]
        paths, shas = [paths[i] for i in keep], [shas[i] for i in keep]
        res = est.describe_batch(items, cache_dir=cache_dir, on_error=on_error, desc="index")
        sel = self._succeeded(items, res)
        self.failures = list(res.failures)
        self.descriptors = np.vstack([self.descriptors, res.descriptors]) if sel else self.descriptors
        self.names += list(res.names)
        self.paths += [paths[i] for i in sel]
        self.sha256 += [shas[i] for i in sel]
        self._searcher = None
        self._rr = None
        self._faiss_stored = None
        return list(res.names)

    @staticmethod
    def _succeeded(items, res) -> list[int]:
        """Positions of the items whose rows ``res`` holds (a batch returns the successes' rows in order,
        under the unique names of :func:`~template_descriptor.batch.model_names`)."""
        from .batch import model_names

        failed = {name for name, _ in res.failures}
        sel = [i for i, name in enumerate(model_names(items)[0]) if name not in failed]
        if len(sel) != res.descriptors.shape[0]:
            raise ShapeIndexError(f"internal: {len(sel)} models succeeded but the batch holds "
                                  f"{res.descriptors.shape[0]} rows")
        return sel

    # ------------------------------------------------------------ queries

    def describe(self, mesh_or_path) -> np.ndarray:
        """FV of one model with the index's parameters.

        Raises
        ------
        TemplateDescriptorError
            If the model cannot be read or described.
        """
        est = TemplateDescriptor(**{**self.estimator.get_params(), "n_jobs": 1, "scheduler": None, "verbose": False})
        return est.describe_batch([mesh_or_path], on_error="raise").descriptors[0]

    def _get_searcher(self, search: str | None = None):
        mode = _resolve_search(search or self.search, len(self))
        if self._searcher is None or self._searcher.name != mode:
            if mode == "exact":
                self._searcher = ExactSearch(self.descriptors)
            else:
                prebuilt = None
                if self._faiss_stored is not None:
                    f, entry = self._faiss_stored
                    if f.is_file() and _sha256_file(f) == entry.get("sha256"):
                        prebuilt = f.read_bytes()
                    else:
                        log.warning("%s: the stored FAISS index is missing or corrupt; rebuilding it in memory", f)
                self._searcher = FaissSearch(self.descriptors, prebuilt=prebuilt, **FAISS_PARAMS)
        return self._searcher

    def query(self, query, k: int = 10, *, rerank: bool = False, params: dict | TemplateDescriptor | None = None,
              search: str | None = None) -> list[Hit]:
        """The k models nearest to a query model.

        Parameters
        ----------
        query : Mesh, path, or (d,) array_like
            A model (described here with the index's parameters) or a descriptor.
        k : int, default 10
        rerank : bool, default False
            Re-rank by diffusion on the k-NN graph of the collection
            (:class:`template_descriptor.retrieval.Reranker`, built on first use from the index's own
            search; with several descriptor families, on their fused distances, ``retrieval.fuse``).
            The hits' ``distance`` is then the re-ranked distance-like value in [0, 2]
            (smaller = more similar), not a Euclidean distance.  Raises
            :class:`ShapeIndexError` where :mod:`~template_descriptor.retrieval` has no re-ranking.
        params : dict or TemplateDescriptor, optional
            The parameters a given descriptor was made with; refused when they differ from the index's.
        search : {"auto", "exact", "faiss"}, optional
            Override the index's search mode for this query.

        Returns
        -------
        list of Hit
            Nearest first; ties in database order.

        Raises
        ------
        IndexMismatchError
            If ``params`` differ from the index's (the message names the parameter) or the
            descriptor has another length.
        TemplateDescriptorError
            If the query model cannot be read or described.
        """
        return self.query_many([query], k, rerank=rerank, params=params, search=search)[0]

    def query_many(self, queries: Sequence, k: int = 10, *, rerank: bool = False,
                   params: dict | TemplateDescriptor | None = None, search: str | None = None) -> list[list[Hit]]:
        """:meth:`query` for several queries (one batched search)."""
        from .mesh import Mesh

        if params is not None:
            theirs = params.identity() if isinstance(params, TemplateDescriptor) else dict(params)
            diff = identity_differences(self.identity, theirs)
            if diff:
                raise IndexMismatchError("the query was described with other parameters than the index ("
                                         + "; ".join(diff) + "); describe it with the index's parameters "
                                         "(see `template-descriptor index info`) or query with the mesh itself")
        if len(self) == 0:
            raise ShapeIndexError("the index is empty; add models with ShapeIndex.add or `index add`")
        rows = []
        for q in queries:
            if isinstance(q, (Mesh, str, os.PathLike)):
                rows.append(self.describe(q))
            else:
                rows.append(np.asarray(q, dtype=np.float64).reshape(-1))
        stacked = np.vstack([r[None, :] if r.ndim == 1 else r for r in rows]) if rows else np.zeros((0, self.dim))
        Q = _as_queries(stacked, self.dim)
        if rerank:
            return [self._reranked(q, int(k), search) for q in Q]
        dist, idx = self._get_searcher(search).search(Q, min(int(k), len(self)))
        return [[Hit(self.names[j], self.paths[j], float(d), int(j)) for d, j in zip(dr, ir) if j >= 0]
                for dr, ir in zip(dist, idx)]

    def _reranker(self, search: str | None):
        """The diffusion re-ranker on the collection's k-NN graph, built once.

        One family: the neighbours come from the index's own (Euclidean) search.  Several families:
        each family's distance matrix with its metric (``retrieval.METRICS``), fused with
        query-adaptive weights (``retrieval.fuse``), then the graph of the fused matrix; this is
        dense, so for at most :data:`RERANK_FUSED_MAX` models.
        """
        from . import retrieval

        if not hasattr(retrieval, "Reranker"):
            raise ShapeIndexError("rerank=True needs the diffusion re-ranking of template_descriptor.retrieval "
                                  "(Reranker), which this version does not have; query without re-ranking")
        if self._rr is None:
            kk = min(int(retrieval.RERANK_K), len(self) - 1)
            if kk < 1:
                raise ShapeIndexError("re-ranking needs at least two models in the index")
            slices = self.estimator.family_slices()
            if len(slices) > 1:
                if len(self) > RERANK_FUSED_MAX:
                    raise ShapeIndexError(f"re-ranking fused families needs dense {len(self)}² distance matrices; "
                                          f"it is limited to {RERANK_FUSED_MAX} models (query without rerank)")
                mats = retrieval.family_distances({f: self.descriptors[:, sl] for f, sl in slices.items()})
                scales = [retrieval.robust_scale(D) for D in mats.values()]
                self._rr = (retrieval.Reranker(kk, retrieval.RERANK_ALPHA).fit(retrieval.fuse(mats)), scales)
                return self._rr
            dist, idx = self._get_searcher(search).search(self.descriptors, kk + 1)
            keep = (idx != np.arange(len(self))[:, None]) & (idx >= 0)
            order = np.argsort(~keep, axis=1, kind="stable")[:, :kk]  # each row's first kk others, in order
            nb_idx, nb_dist = np.take_along_axis(idx, order, 1), np.take_along_axis(dist, order, 1)
            if (nb_idx < 0).any():
                raise ShapeIndexError("the search returned fewer neighbours than the re-ranking graph needs")
            self._rr = (retrieval.Reranker(kk, retrieval.RERANK_ALPHA).fit_neighbors(nb_idx, nb_dist), None)
        return self._rr

    def _reranked(self, q: np.ndarray, k: int, search: str | None) -> list[Hit]:
        from . import retrieval

        rr, scales = self._reranker(search)
        if scales is None:
            d = np.sqrt(np.einsum("ij,ij->i", self.descriptors - q, self.descriptors - q))  # to every model, exact
        else:
            slices = self.estimator.family_slices()
            blocks = {f: retrieval.distance_matrix(q[None, sl], self.descriptors[:, sl],
                                                   metric=retrieval.METRICS.get(f, "euclidean"))
                      for f, sl in slices.items()}
            d = retrieval.fuse(blocks, scales=scales)[0]
        order, values = rr.query(d, top=min(k, len(self)))
        return [Hit(self.names[j], self.paths[j], float(v), int(j)) for j, v in zip(order, values)]

    # ------------------------------------------------------------ files

    def info(self) -> dict:
        """What ``index info`` prints: size, parameters, format."""
        return {
            "format": FORMAT, "format_version": FORMAT_VERSION, "package_version": __version__,
            "n": len(self), "dim": self.dim, "identity": self.identity,
            "template_sources": _template_sources(self.estimator),
            "search": self.search, "search_used": _resolve_search(self.search, len(self)),
            "created": self.created,
        }

    @staticmethod
    def check_target(path: str | os.PathLike) -> Path:
        """Raise :class:`ShapeIndexError` unless an index can be written at ``path`` (checked before any work)."""
        p = Path(path)
        if p.exists() and not p.is_dir():
            raise ShapeIndexError(f"{p} is a file; an index is a directory: give a new or empty folder")
        if p.is_dir() and not (p / "index.json").is_file() and any(p.iterdir()):
            raise ShapeIndexError(f"{p} is a folder that holds other files, not an index; give a new or empty folder")
        parent = p if p.is_dir() else next((q for q in p.parents if q.exists()), Path("."))
        if not os.access(parent, os.W_OK | os.X_OK):
            raise ShapeIndexError(f"{parent} is not writable; choose another place for the index")
        return p

    def save(self, path: str | os.PathLike) -> Path:
        """Write the index to a directory (see the module docstring), atomically.

        The data file is written first under a name derived from its content,
        then ``index.json`` is replaced in one ``os.replace``; a save that is
        killed leaves the previous index readable.
        """
        p = self.check_target(path)
        p.mkdir(parents=True, exist_ok=True)
        with _Lock(p):
            fd, tmp = tempfile.mkstemp(prefix=".data.", suffix=".tmp", dir=p)
            try:
                with os.fdopen(fd, "wb") as fh:
                    np.savez(fh, descriptors=self.descriptors,
                             names=np.array(self.names, dtype=np.str_).reshape(-1),
                             paths=np.array(self.paths, dtype=np.str_).reshape(-1),
                             sha256=np.array(self.sha256, dtype=np.str_).reshape(-1))
                    fh.flush()
                    os.fsync(fh.fileno())
                sha = _sha256_file(Path(tmp))
                data = f"data-{sha[:12]}.npz"
                os.replace(tmp, p / data)
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
            faiss_entry = None
            if _resolve_search(self.search, len(self)) == "faiss":
                blob = self._get_searcher("faiss").to_bytes()
                fsha = hashlib.sha256(blob).hexdigest()
                faiss_entry = {"file": f"faiss-{fsha[:12]}.bin", "sha256": fsha, **FAISS_PARAMS,
                               "faiss_version": __import__("faiss").__version__}
                fd, tmp = tempfile.mkstemp(prefix=".data.", suffix=".tmp", dir=p)
                try:
                    with os.fdopen(fd, "wb") as fh:
                        fh.write(blob)
                        fh.flush()
                        os.fsync(fh.fileno())
                    os.replace(tmp, p / faiss_entry["file"])
                except BaseException:
                    Path(tmp).unlink(missing_ok=True)
                    raise
            manifest = {
                "format": FORMAT, "format_version": FORMAT_VERSION, "package_version": __version__,
                "identity": self.identity, "template_sources": _template_sources(self.estimator),
                "n": len(self), "dim": self.dim, "search": self.search,
                "data": data, "data_sha256": sha, "faiss": faiss_entry, "created": self.created, "updated": _now(),
            }
            fd, tmp = tempfile.mkstemp(prefix=".index.", suffix=".tmp", dir=p)
            try:
                with os.fdopen(fd, "w", encoding="utf-8") as fh:
                    json.dump(manifest, fh, indent=1, sort_keys=True)
                    fh.write("\n")
                    fh.flush()
                    os.fsync(fh.fileno())
                _fsync_dir(p)
                os.replace(tmp, p / "index.json")  # the commit point
                _fsync_dir(p)
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
            keep = {data, faiss_entry["file"] if faiss_entry else None}
            for q in p.iterdir():  # data of earlier versions, leftovers of killed saves
                if q.name not in keep and (q.name.startswith("data-") and q.suffix == ".npz"
                                           or q.name.startswith("faiss-") and q.suffix == ".bin"
                                           or q.name.startswith((".data.", ".index.")) and q.suffix == ".tmp"):
                    q.unlink(missing_ok=True)
            if faiss_entry:
                self._faiss_stored = (p / faiss_entry["file"], faiss_entry)
        return p

    @classmethod
    def load(cls, path: str | os.PathLike, *, allow_other_version: bool = False) -> ShapeIndex:
        """Read an index written by :meth:`save`.

        Parameters
        ----------
        allow_other_version : bool, default False
            Read an index written by another package version (whose descriptors a query
            described by this version may not match); for inspection only.

        Raises
        ------
        IndexFormatError
            If the directory is missing, is not an index, is corrupt, or is of another format or
            package version.
        """
        p = Path(path)
        man = p / "index.json"
        if not p.is_dir():
            raise IndexFormatError(f"{p}: no index there (not a directory); build one with "
                                   f"`template-descriptor index build MESH_OR_DIR... --out {p}`")
        if not man.is_file():
            raise IndexFormatError(f"{p}: not an index (no index.json); build one with "
                                   f"`template-descriptor index build MESH_OR_DIR... --out {p}`")
        try:
            m = json.loads(man.read_text(encoding="utf-8"))
            if not isinstance(m, dict):
                raise ValueError("not a JSON object")
        except (ValueError, UnicodeDecodeError) as exc:
            raise IndexFormatError(f"{man}: corrupt manifest ({exc}); rebuild the index") from None
        if m.get("format") != FORMAT:
            raise IndexFormatError(f"{p}: not a template-descriptor index (format {m.get('format')!r})")
        if m.get("format_version") != FORMAT_VERSION:
            raise IndexFormatError(f"{p}: index format version {m.get('format_version')!r}, this template-descriptor "
                                   f"{__version__} reads version {FORMAT_VERSION}; rebuild the index with "
                                   "`index build`")
        if m.get("package_version") != __version__ and not allow_other_version:
            raise IndexFormatError(f"{p}: built by template-descriptor {m.get('package_version')}, "
                                   f"this is {__version__}, "
                                   "whose descriptors may differ; rebuild the index with `index build` "
                                   "(the per-model cache is per version too)")
        try:
            data = p / str(m["data"])
            ident = m["identity"]
            n, dim = int(m["n"]), int(m["dim"])
            if Path(m["data"]).name != m["data"]:
                raise ValueError(f"data file name {m['data']!r}")
            if not data.is_file():
                raise ValueError(f"its data file {data.name} is missing")
            if _sha256_file(data) != m["data_sha256"]:
                raise ValueError(f"{data.name} does not match its checksum")
            with np.load(data, allow_pickle=False) as z:
                D, names, paths, shas = z["descriptors"], z["names"], z["paths"], z["sha256"]
            if D.dtype != np.float64 or D.shape != (n, dim) or not np.isfinite(D).all():
                raise ValueError(f"descriptors of shape {D.shape}, dtype {D.dtype}, "
                                 f"expected ({n}, {dim}) float64, finite")
            sources = m.get("template_sources") or ident["templates"]
            est = TemplateDescriptor.from_identity({**ident, "templates": sources})
        except IndexFormatError:
            raise
        except (KeyError, TypeError, ValueError, OSError, TemplateDescriptorError) as exc:
            raise IndexFormatError(f"{p}: corrupt index ({type(exc).__name__}: {exc}); "
                                   "rebuild it with `index build`") from None
        idx = cls(D, names.tolist(), paths.tolist(), est, sha256=shas.tolist(), search=m.get("search", "auto"),
                  identity=ident, created=m.get("created"))
        entry = m.get("faiss")
        if isinstance(entry, dict) and Path(str(entry.get("file", ""))).name == entry.get("file"):
            idx._faiss_stored = (p / entry["file"], entry)
        return idx

    def check_templates(self) -> None:
        """Raise :class:`IndexMismatchError` if a template now loads with other geometry than at build time."""
        now = self.estimator.identity()
        diff = identity_differences(self.identity, now)
        if diff:
            raise IndexMismatchError(f"the index's templates changed since it was built ({'; '.join(diff)}); "
                                     "rebuild the index with `index build`")


class _Lock:
    """An exclusive ``flock`` on INDEX/.lock while the index is written (released when the process dies)."""

    def __init__(self, folder: Path) -> None:
        self.path = folder / ".lock"
        self.fh = None

    def __enter__(self) -> _Lock:
        import fcntl

        self.fh = open(self.path, "a+")
        try:
            fcntl.flock(self.fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.fh.close()
            raise ShapeIndexError(f"{self.path.parent}: another process is writing this index; "
                                  "try again when it ends") from None
        return self

    def __exit__(self, *exc) -> None:
        import fcntl

        fcntl.flock(self.fh, fcntl.LOCK_UN)
        self.fh.close()
