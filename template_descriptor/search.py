"""Nearest-neighbour search over descriptor rows: exact (NumPy/BLAS) or approximate (FAISS), re-scored exactly.

:class:`ExactSearch` is the default.  Above :data:`FAISS_MIN_SIZE` rows, or on request,
:class:`FaissSearch` (``pip install 'template-descriptor[scale]'``) finds candidates that are then
re-scored in float64, so the distances reported are always exact.  The threshold and the FAISS
configuration were measured by ``benchmarks/bench_search.py`` (results/search.md).
"""

from __future__ import annotations

import numpy as np

from .errors import IndexMismatchError, ParameterError, ShapeIndexError

__all__ = ["FAISS_PARAMS", "FAISS_MIN_SIZE", "ExactSearch", "FaissSearch", "as_queries", "faiss_available",
           "resolve_search"]

#: The FAISS configuration of an index (measured: results/search.md).
FAISS_PARAMS = dict(method="ivf", nprobe=16)
#: Collections at least this large are searched with FAISS when it is installed and ``search="auto"``:
#: exact single queries take more than 5 ms from about 3·10⁴ descriptors on, while IVF-Flat with 16 probes
#: keeps recall@10 ≥ 0.99 up to 10⁶ (measured: results/search.md).
FAISS_MIN_SIZE = 50_000

def as_queries(Q, dim: int) -> np.ndarray:
    """Query descriptors as a finite (m, dim) float64 array (one row is made two-dimensional)."""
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
        Q = as_queries(Q, X.shape[1])
        k = int(k)
        if k < 1:
            raise ParameterError(f"k must be at least 1, got {k}")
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
            raise ParameterError(f"method must be 'ivf' or 'hnsw', got {method!r}")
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
        Q = as_queries(Q, self.X.shape[1])
        k = int(k)
        c = self.candidates or max(2 * k, k + 16)
        _, cand = self.index.search(np.ascontiguousarray(Q, dtype=np.float32), c)
        return _rescore(self.X, Q, cand, k)


def resolve_search(search: str, n: int) -> str:
    """The search method used for ``n`` rows: ``auto`` is FAISS from :data:`FAISS_MIN_SIZE` rows (when installed)."""
    if search not in ("auto", "exact", "faiss"):
        raise ParameterError(f"search must be 'auto', 'exact' or 'faiss', got {search!r}")
    if search == "auto":
        return "faiss" if n >= FAISS_MIN_SIZE and faiss_available() else "exact"
    return search
