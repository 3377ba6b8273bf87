"""Nearest-neighbour search over descriptor rows: per family (exact or FAISS), and fused over families.

* :class:`ExactSearch` (NumPy/BLAS) and :class:`FaissSearch` (``pip install 'template-descriptor[scale]'``)
  find one family's nearest rows in that family's metric (:data:`~template_descriptor.retrieval.METRICS`:
  Euclidean, or L1 for D2); FAISS's candidates are re-scored in float64, so the distances reported are
  exact.  :func:`family_search` picks FAISS from :data:`FAISS_MIN_SIZE` rows on (measured by
  ``benchmarks/bench_search.py``, results/search.md).
* :class:`FusedSearch` searches several families at once without an n × n matrix: each family's own
  search gives candidates, their union is re-scored by the fused distance
  ``D(q, j) = Σ_f w_f(q) d_f(q, j) / s_f`` (:func:`~template_descriptor.retrieval.fuse`'s definition), the
  robust scales s_f and the families' fixed weights being set when the collection is indexed
  (:class:`FusionState`); the optional query-adaptive factor of w_f(q) needs only each family's nearest
  rows and a fixed reference sample.

A family may be *missing* for some models (its block NaN: a model no repair closes has no mean-value
blocks, :mod:`template_descriptor.pipeline`), in the collection or in a query.  Each family's search
then holds only the models that have it; a query lacking a family gives it no weight; and the fused
distance of a pair uses the families both have, with the query's weights renormalised over those
(:meth:`FusedSearch.fused_distances`).  Where no family is missing nothing of this runs: the
distances and rankings are bit for bit those of a collection without the notion.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .errors import IndexMismatchError, ParameterError, RetrievalError, ShapeIndexError
from .retrieval import (
    COHERENCE_K,
    FUSION_K,
    LABEL_PENALTY,
    LOCAL_NODES,
    METRICS,
    RERANK_ALPHA,
    RERANK_K,
    class_sizes,
    coherence_of_neighbours,
    coherence_prior,
    family_weights,
    label_order,
    point_family_weights,
    remesh_prior,
)
from .retrieval.stats import DISTANCE_METRICS, metric_orbit

__all__ = ["FAISS_PARAMS", "FAISS_MIN_SIZE", "CANDIDATES", "REFERENCE_SIZE", "ExactSearch", "FaissSearch",
           "FusionState", "FusedSearch", "QueryConfig", "Ranked", "Retriever", "as_queries", "faiss_available",
           "check_missing", "family_search", "resolve_search", "row_distances"]

#: The FAISS configuration of an index (measured: results/search.md).
FAISS_PARAMS = dict(method="ivf", nprobe=16)
#: Collections at least this large are searched with FAISS when it is installed and ``search="auto"``:
#: exact single queries take more than 5 ms from about 3·10⁴ descriptors on, while IVF-Flat with 16 probes
#: keeps recall@10 ≥ 0.99 up to 10⁶ (measured: results/search.md).
FAISS_MIN_SIZE = 50_000
#: Candidates each family contributes to a fused query (at least k + 1 of them), up to CANDIDATES_GROW models;
#: above, the number grows as √n (202 at 10⁶): a denser collection needs a deeper look into each family to hold
#: the fused nearest (benchmarks/bench_fused.py: 64 give fused recall@10 0.77 at 10⁶, 0.97 at 10⁵).
CANDIDATES = 64
CANDIDATES_GROW = 100_000
#: The weight rule: each family's fixed weight (FusionState.weights: retrieval.FAMILY_WEIGHTS, or fitted on labels)...
#: ...times, where adaptive, the query's separation excess max(r_f − 1, 0) in the family: off by default, since
#: with the default families fixed weights retrieved better on every large collection measured
#: (results/fusion_collections.md; without views the adaptive rule did, results/fusion_three_families.md)...
FUSION_ADAPTIVE = False
#: ...raised to this power (1: proportional)...
FUSION_POWER = 1.0
#: ...and divided by 1 + the overlap of its k nearest with each other family's (families that agree share a vote).
FUSION_SHARED_VOTES = False
#: ...and multiplied by the family's collection-level prior (FusionState.prior: neighbourhood coherence).
FUSION_PRIOR = True
#: With re-ranking, the nearest model stays first when nearer than this fraction of the next (QueryConfig)...
CLEAR_MATCH = 0.5
#: ...and so do the nearest g ≤ CLEAR_GROUP models (the largest such g) when the g-th is nearer than that
#: fraction of the next (a copy of a model that the collection holds twice: shapedb-dev has duplicate files).
CLEAR_GROUP = 3
#: A point-cloud query (a scan) has its nearest model by the fused distance of retrieval.POINT_FAMILY_WEIGHTS
#: first (the object scanned); the diffusion ranks the rest, its class: results/point_queries.md.  Where the
#: collection has its models' clouds (Retriever.set_clouds), the scan is compared with those, like with like:
#: ranked by the collection's own weights, its nearest by retrieval.POINT_NEAREST_WEIGHTS first.
POINT_NEAREST_FIRST = True
#: Models of the collection whose distances give each query's typical distance (all of them when fewer).
REFERENCE_SIZE = 1024
#: Up to this many models the fusion scales are the medians of all pairwise distances; above, of a sample.
SCALE_ALL_PAIRS = 2_000
#: Pairs sampled for the scales of a larger collection.
SCALE_PAIRS = 200_000

_METRICS = DISTANCE_METRICS
#: :func:`row_distances` measures at most this many query–row values at a time (64 MiB of differences).
ROW_CHUNK_VALUES = 1 << 23


def as_queries(Q, dim: int, families: Mapping[str, slice] | None = None) -> np.ndarray:
    """Query descriptors as a finite (m, dim) float64 array (one row is made two-dimensional).

    With ``families`` (each family's columns), a family's block may be missing (all NaN,
    :func:`check_missing`); any other non-finite value is refused.
    """
    Q = np.asarray(Q, dtype=np.float64)
    if Q.ndim == 1:
        Q = Q[None, :]
    if Q.ndim != 2 or Q.shape[1] != dim:
        raise IndexMismatchError(f"query descriptors have shape {Q.shape}, the index holds {dim} values per model")
    if families is not None:
        check_missing(Q, families, "a query descriptor")
    elif not np.isfinite(Q).all():
        raise ShapeIndexError("a query descriptor holds NaN or infinite values")
    return Q


def check_missing(D: np.ndarray, families: Mapping[str, slice], what: str = "a descriptor") -> np.ndarray:
    """The (n, F) mask of missing families of descriptor rows, checked: a missing family is a whole block of
    NaN, every row keeps at least one family, and no other value is non-finite.

    Raises
    ------
    ShapeIndexError
        Naming the row and family whose values are partly non-finite, or the row with no family left.
    """
    D = np.asarray(D, dtype=np.float64)
    if np.isfinite(D).all():
        return np.zeros((D.shape[0], len(families)), dtype=bool)
    mask = np.zeros((D.shape[0], len(families)), dtype=bool)
    for k, (f, sl) in enumerate(families.items()):
        B = D[:, sl]
        mask[:, k] = np.isnan(B).all(axis=1) & (B.shape[1] > 0)
        bad = ~mask[:, k] & ~np.isfinite(B).all(axis=1)
        if bad.any():
            raise ShapeIndexError(f"{what} (row {int(np.flatnonzero(bad)[0])}) holds NaN or infinite values in "
                                  f"family {f!r} without the whole block being missing; recompute it")
    empty = mask.all(axis=1)
    if empty.any():
        raise ShapeIndexError(f"{what} (row {int(np.flatnonzero(empty)[0])}) has every family missing: nothing "
                              "to compare it by; describe the model again or leave it out")
    return mask


def _check_metric(metric: str) -> str:
    if metric not in _METRICS:
        raise ParameterError(f"metric must be one of {', '.join(_METRICS)}, got {metric!r}")
    return metric


def row_distances(X: np.ndarray, Q: np.ndarray, rows: np.ndarray, metric: str = "euclidean") -> np.ndarray:
    """Exact distances from each query to some rows of X, from the differences (no cancellation).

    Parameters
    ----------
    X : (n, d) float64
    Q : (m, d) float64
    rows : (m, c) int
        For each query, the rows of X to measure; -1 marks no row (distance ``inf``).
    metric : {"euclidean", "cityblock", "cityblock-axes"} (retrieval.DISTANCE_METRICS)

    Returns
    -------
    (m, c) float64
    """
    base, orbit = metric_orbit(metric, X.shape[1])
    if orbit is not None:  # the minimum over the orderings (retrieval.metric_orbit), the identity first
        d = row_distances(X, Q, rows, base)
        for cols in orbit[1:]:
            np.minimum(d, row_distances(X, np.ascontiguousarray(Q[:, cols]), rows, base), out=d)
        return d
    ok = rows >= 0
    m, c = rows.shape
    d = np.empty((m, c))
    # a few queries at a time: the differences take m · c · dim values (a leave-one-out of a views index, c ≈ n,
    # held 1.5 GB at once); each row's distances are computed alike whatever the chunk, so the result is the same
    step = max(1, ROW_CHUNK_VALUES // max(1, c * X.shape[1]))
    for s in range(0, m, step):
        diff = X[np.where(ok[s:s + step], rows[s:s + step], 0)] - Q[s:s + step, None, :]
        d[s:s + step] = (np.sqrt(np.einsum("mcd,mcd->mc", diff, diff)) if metric == "euclidean"
                         else np.abs(diff).sum(axis=2))
    return np.where(ok, d, np.inf)


def _cdist(Q: np.ndarray, X: np.ndarray, metric: str) -> np.ndarray:
    """(m, n) exact distances between the rows of Q and of X (from differences: scipy's cdist, minimised over the
    metric's orbit where it has one)."""
    from .retrieval.stats import _orbit_cdist

    return _orbit_cdist(Q, X, metric)


def _best(d: np.ndarray, rows: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The k smallest of each row of ``d`` with their ``rows``, ties by row number (then -1 entries last)."""
    key = np.where(rows >= 0, rows, np.iinfo(np.int64).max)
    order = np.lexsort((key, d), axis=1)[:, :k]
    dist, idx = np.take_along_axis(d, order, 1), np.take_along_axis(rows, order, 1)
    if dist.shape[1] < k:  # fewer rows than asked for
        pad = k - dist.shape[1]
        dist = np.pad(dist, ((0, 0), (0, pad)), constant_values=np.inf)
        idx = np.pad(idx, ((0, 0), (0, pad)), constant_values=-1)
    return dist, np.where(np.isfinite(dist), idx, -1)


class ExactSearch:
    """Exact k-nearest-neighbour search (NumPy/BLAS) in Euclidean or L1 distance (or L1 minimised over a views
    block's axis orderings, ``"cityblock-axes"``).

    Euclidean candidates come from the Gram expansion ‖x‖² − 2 x·q (one matrix product per block of
    queries), L1 ones from the distances themselves; the best ``k + 16`` are then re-scored from the
    differences, so the returned distances and their order are exact (the expansion alone loses
    near-equal distances to cancellation).

    Parameters
    ----------
    X : (n, d) array_like of float
        The database descriptors.
    metric : {"euclidean", "cityblock", "cityblock-axes"}, default "euclidean"
    block_bytes : int, default 2**27
        Memory for one block of query-database products.
    """

    name = "exact"

    def __init__(self, X: np.ndarray, metric: str = "euclidean", *, block_bytes: int = 1 << 27) -> None:
        self.X = np.ascontiguousarray(X, dtype=np.float64)
        self.metric = _check_metric(metric)
        self.sq = np.einsum("ij,ij->i", self.X, self.X) if metric == "euclidean" else None
        self.block_bytes = int(block_bytes)
        self._buf: np.ndarray | None = None

    def search(self, Q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The k nearest rows of each query: ``(distances (m, k), indices (m, k))``, nearest first.

        Ties go to the lower row.  With fewer than k rows, the missing entries are ``inf`` / ``-1``.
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
            if self.metric == "euclidean":
                np.matmul(Qb, X.T, out=G)  # ‖x‖² − 2 x·q, in place
                G *= -2.0
                G += self.sq
            else:
                G[:] = _cdist(Qb, X, self.metric)
            if c < n:
                cand = np.argpartition(G, c - 1, axis=1)[:, :c]
            else:
                cand = np.broadcast_to(np.arange(n), (Qb.shape[0], n))
            d, i = _best(row_distances(X, Qb, cand, self.metric), cand, k)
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
        graph with ``M`` links per node (``IndexHNSWFlat``, Euclidean only).
    metric : {"euclidean", "cityblock", "cityblock-axes"}, default "euclidean"
        FAISS's ``METRIC_L2`` or ``METRIC_L1``; candidates are re-scored in this metric.
    nlist : int, optional
        IVF cells; default ``round(sqrt(n))`` (at least 1).
    nprobe : int, default 16
        IVF cells visited per query.
    M, ef_construction, ef_search : int
        HNSW links per node, build-time and query-time beam widths.
    candidates : int, optional
        How many FAISS neighbours to re-score; default ``max(2 k, k + 16)`` (per axis ordering of the query with
        ``"cityblock-axes"``, whose union is re-scored).
    seed : int, default 0
        k-means seed and training sample (IVF), so builds are repeatable.
    threads : int, optional
        OpenMP threads for FAISS; default: FAISS's own.
    prebuilt : bytes, optional
        A serialized FAISS index of these rows (:meth:`to_bytes`), used instead of training one.
    """

    name = "faiss"

    def __init__(self, X: np.ndarray, method: str = "ivf", *, metric: str = "euclidean", nlist: int | None = None,
                 nprobe: int = 16, M: int = 32, ef_construction: int = 80, ef_search: int = 64,
                 candidates: int | None = None, seed: int = 0, threads: int | None = None,
                 prebuilt: bytes | None = None) -> None:
        faiss = _import_faiss()
        if threads is not None:
            faiss.omp_set_num_threads(int(threads))
        self.X = np.ascontiguousarray(X, dtype=np.float64)
        self.metric = _check_metric(metric)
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
        fmetric = faiss.METRIC_L2 if metric == "euclidean" else faiss.METRIC_L1  # an orbit metric: L1 per ordering
        if method == "ivf":
            self.nlist = int(nlist or max(1, round(np.sqrt(n))))
            quantizer = faiss.IndexFlat(d, fmetric)
            index = faiss.IndexIVFFlat(quantizer, d, self.nlist, fmetric)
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
            if metric != "euclidean":
                raise ParameterError("FAISS's HNSW index here is Euclidean; use method='ivf' for L1")
            index = faiss.IndexHNSWFlat(d, int(M), fmetric)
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
        c = max(self.candidates or max(2 * k, k + 16), k)
        _, orbit = metric_orbit(self.metric, self.X.shape[1])
        if orbit is None:
            _, cand = self.index.search(np.ascontiguousarray(Q, dtype=np.float32), c)
        else:  # each ordering of the query finds its candidates; the union is re-scored by the minimum
            cand = np.hstack([self.index.search(np.ascontiguousarray(Q[:, cols], dtype=np.float32), c)[1]
                              for cols in orbit])
            cand = np.sort(cand, axis=1)
            cand[:, 1:][cand[:, 1:] == cand[:, :-1]] = -1  # each model once
        cand = cand.astype(np.int64)
        return _best(row_distances(self.X, Q, cand, self.metric), cand, k)


def resolve_search(search: str, n: int) -> str:
    """The search method used for ``n`` rows: ``auto`` is FAISS from :data:`FAISS_MIN_SIZE` rows (when installed)."""
    if search not in ("auto", "exact", "faiss"):
        raise ParameterError(f"search must be 'auto', 'exact' or 'faiss', got {search!r}")
    if search == "auto":
        return "faiss" if n >= FAISS_MIN_SIZE and faiss_available() else "exact"
    return search


def family_search(X: np.ndarray, metric: str = "euclidean", search: str = "auto", *,
                  prebuilt: bytes | None = None) -> ExactSearch | FaissSearch:
    """The searcher of one family's rows: exact, or FAISS (:data:`FAISS_PARAMS`) as :func:`resolve_search` says."""
    if resolve_search(search, len(X)) == "exact":
        return ExactSearch(X, metric)
    return FaissSearch(X, metric=metric, prebuilt=prebuilt, **FAISS_PARAMS)


# ------------------------------------------------------------------ fused search


def _pair_distances(X: np.ndarray, metric: str) -> np.ndarray:
    """The distances of all pairs of rows of X (scipy's pdist order)."""
    from scipy.spatial.distance import pdist

    if metric_orbit(metric, X.shape[1])[1] is None:
        return pdist(X, metric)
    from .retrieval import distance_matrix

    return distance_matrix(X, metric=metric)[np.triu_indices(len(X), 1)]


def _knn_rows(X: np.ndarray, Q: np.ndarray, rows: np.ndarray, k: int, metric: str) -> np.ndarray:
    """The k nearest rows of X to each query row ``X[rows]`` (given as Q), the row itself left out: (len(Q), k)."""
    D = _cdist(Q, X, metric)
    D[np.arange(len(rows)), rows] = np.inf
    part = np.argpartition(D, k - 1, axis=1)[:, :k]
    order = np.argsort(np.take_along_axis(D, part, 1), axis=1, kind="stable")
    return np.take_along_axis(part, order, 1)


@dataclass(frozen=True)
class FusionState:
    """What a fused search fixes when a collection is indexed, so that every query is measured alike.

    Attributes
    ----------
    families : tuple of str
    metrics : tuple of str
        Each family's metric (:data:`~template_descriptor.retrieval.METRICS`).
    scales : (F,) float64
        s_f, the median of the family's distances between distinct models (of a seeded sample of
        pairs above :data:`SCALE_ALL_PAIRS` models); 1 for a single family, whose fused distance is
        then its own.
    reference : (r,) int64
        The models whose distances give a query's typical distance in each family (all of them up
        to :data:`REFERENCE_SIZE` models, else a seeded sample).
    k : int
        The neighbourhood of the query-adaptive weights (:data:`~template_descriptor.retrieval.FUSION_K`).
    prior : (F,) float64
        Each family's collection-level factor on its weights
        (:func:`~template_descriptor.retrieval.coherence_prior` of the families' coherence on the
        collection, or on a seeded sample of :data:`SCALE_ALL_PAIRS` of its models); ones for one family.
    weights : (F,) float64, optional
        Each family's fixed weight w_f, summing to 1 (:func:`~template_descriptor.retrieval.family_weights`:
        :data:`~template_descriptor.retrieval.FAMILY_WEIGHTS`, or fitted on labelled models by
        :func:`fit_family_weights`).  None (an index saved before fixed weights) counts as equal weights.
    fitted : dict, optional
        How the weights were fitted on labels (:func:`fit_family_weights`'s report), None for the defaults.
    remeshed : (F,) float64, optional
        Each family's share r_f of the collection's models that it described from a watertight remesh (a
        soup's stand-in; :func:`~template_descriptor.repair.remeshed_shares` of the repair records), whose
        :func:`~template_descriptor.retrieval.remesh_prior` multiplies the coherence prior
        (:attr:`priors`).  None (a collection given without its repair records, an index saved before the
        remesh prior) counts as nothing remeshed.
    """

    families: tuple[str, ...]
    metrics: tuple[str, ...]
    scales: np.ndarray
    reference: np.ndarray
    k: int = FUSION_K
    prior: np.ndarray | None = None
    weights: np.ndarray | None = None
    fitted: dict | None = None
    remeshed: np.ndarray | None = None

    @classmethod
    def fit(cls, blocks: Mapping[str, np.ndarray], metrics: Mapping[str, str] | None = None, *,
            k: int = FUSION_K, seed: int = 0, weights: Mapping[str, float] | Sequence[float] | None = None,
            remeshed: Mapping[str, float] | None = None) -> FusionState:
        """The state of a collection: its families' scales, coherence prior and reference sample, the families'
        fixed weights (``weights``, default :data:`~template_descriptor.retrieval.FAMILY_WEIGHTS`) and the
        share of the models each family saw remeshed (``remeshed``: family -> share,
        :func:`~template_descriptor.repair.remeshed_shares`; a family not named: 0)."""
        names = tuple(blocks)
        shares = None
        if remeshed is not None:
            unknown = sorted(set(remeshed) - set(names))
            if unknown:
                raise ShapeIndexError(f"remeshed shares name {unknown[0]!r}, which is not one of the families "
                                      f"{', '.join(names)}")
            shares = np.array([float(remeshed.get(f, 0.0)) for f in names])
            try:
                remesh_prior(shares)
            except RetrievalError as exc:
                raise ShapeIndexError(str(exc)) from None
        table = {**METRICS, **(metrics or {})}
        mets = tuple(_check_metric(table.get(f, "euclidean")) for f in names)
        try:
            fixed = family_weights(names, weights)
        except RetrievalError as exc:
            raise ShapeIndexError(str(exc)) from None
        n = len(next(iter(blocks.values())))
        if n < 2:
            raise ShapeIndexError(f"a fused search needs at least two models, got {n}")
        rng = np.random.default_rng(seed)
        # a family missing for some models (NaN rows) is measured on the models that have it
        have = {f: np.isfinite(np.asarray(blocks[f], np.float64)).all(axis=1) for f in names}
        short = [f for f in names if have[f].sum() < 2]
        if short:
            raise ShapeIndexError(f"family {short[0]!r} describes {int(have[short[0]].sum())} of the {n} models (it is "
                                  "missing for the others); a fused search needs it for at least two: leave the "
                                  "family out (--family) or add models it can describe")
        if len(names) == 1:
            scales = np.ones(1)
        elif n <= SCALE_ALL_PAIRS:
            scales = np.array([np.median(_pair_distances(np.asarray(blocks[f], np.float64)[have[f]], m))
                               for f, m in zip(names, mets)])
        else:
            i = rng.integers(0, n, SCALE_PAIRS)
            j = (i + rng.integers(1, n, SCALE_PAIRS)) % n  # j ≠ i
            sampled = [row_distances(np.asarray(blocks[f], np.float64), np.asarray(blocks[f], np.float64)[i],
                                     j[:, None], m)[:, 0] for f, m in zip(names, mets)]
            scales = np.array([np.median(d[np.isfinite(d)]) if not np.isfinite(d).all() else np.median(d)
                               for d in sampled])
        bad = [f for f, s in zip(names, scales) if not s > 0]
        if bad:
            raise ShapeIndexError(f"family {bad[0]!r}: the median distance between models is 0 (are most of its "
                                  "descriptors identical?), so it cannot be fused")
        reference = np.arange(n) if n <= REFERENCE_SIZE else np.sort(rng.choice(n, REFERENCE_SIZE, replace=False))
        prior = np.ones(len(names))
        if len(names) > 1 and n > 2:
            sample = np.arange(n) if n <= SCALE_ALL_PAIRS else np.sort(rng.choice(n, SCALE_ALL_PAIRS, replace=False))
            kk = min(COHERENCE_K, len(sample) - 1)
            coh = []
            for f, m in zip(names, mets):
                X = np.asarray(blocks[f], np.float64)[sample]
                X = X if have[f][sample].all() else X[have[f][sample]]  # the sampled models that have the family
                kk = min(COHERENCE_K, len(X) - 1)
                N = np.vstack([_knn_rows(X, X[s:s + 256], np.arange(s, min(s + 256, len(X))), kk, m)
                               for s in range(0, len(X), 256)])
                coh.append(coherence_of_neighbours(N))
            prior = coherence_prior(coh)
        return cls(names, mets, np.asarray(scales, np.float64), reference.astype(np.int64), int(k),
                   np.asarray(prior, np.float64), fixed, None, shares)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The state as plain arrays (for an ``.npz``; :attr:`fitted` travels as JSON text)."""
        import json

        out = {"families": np.array(self.families, dtype=np.str_), "metrics": np.array(self.metrics, dtype=np.str_),
               "scales": self.scales, "reference": self.reference, "k": np.array(self.k),
               "prior": np.ones(len(self.families)) if self.prior is None else np.asarray(self.prior, np.float64),
               "weights": self.fixed_weights}
        if self.fitted is not None:
            out["fitted"] = np.array(json.dumps(self.fitted))  # in the families' order, as index info shows it
        if self.remeshed is not None:
            out["remeshed"] = np.asarray(self.remeshed, np.float64)
        return out

    @property
    def priors(self) -> np.ndarray:
        """Each family's collection-level factor on its weights: the coherence prior :attr:`prior` (ones where
        the state has none: an index of format 2) times the remesh prior of :attr:`remeshed`."""
        p = np.ones(len(self.families)) if self.prior is None else np.asarray(self.prior, np.float64)
        return p if self.remeshed is None else p * remesh_prior(self.remeshed)

    @property
    def fixed_weights(self) -> np.ndarray:
        """:attr:`weights`, equal weights where the state has none (an index saved before fixed weights)."""
        F = len(self.families)
        return np.full(F, 1.0 / F) if self.weights is None else np.asarray(self.weights, np.float64)

    def with_weights(self, weights: Mapping[str, float] | Sequence[float], fitted: dict | None = None
                     ) -> FusionState:
        """The same state with other fixed weights (normalised:
        :func:`~template_descriptor.retrieval.family_weights`)."""
        from dataclasses import replace

        try:
            w = family_weights(self.families, weights)
        except RetrievalError as exc:
            raise ShapeIndexError(str(exc)) from None
        return replace(self, weights=w, fitted=fitted)

    @classmethod
    def from_arrays(cls, z: Mapping[str, np.ndarray]) -> FusionState:
        import json

        return cls(tuple(str(s) for s in z["families"]), tuple(str(s) for s in z["metrics"]),
                   np.asarray(z["scales"], np.float64), np.asarray(z["reference"], np.int64), int(z["k"]),
                   np.asarray(z["prior"], np.float64) if "prior" in z else None,
                   np.asarray(z["weights"], np.float64) if "weights" in z else None,
                   json.loads(str(z["fitted"])) if "fitted" in z else None,
                   np.asarray(z["remeshed"], np.float64) if "remeshed" in z else None)


class FusedSearch:
    """Nearest models in the fused distance of several families, without an n × n matrix.

    For a query q with family distances d_f(q, j), the fused distance is

        D(q, j) = Σ_f w_f(q) · d_f(q, j) / s_f,

    with the scales s_f of :class:`FusionState` and w_f(q) ∝ ω_f · π_f, the family's fixed weight ω_f
    (:attr:`FusionState.weights`) times its collection-level prior π_f (:attr:`FusionState.priors`: the
    coherence prior, times the remesh prior where the collection's soups were remeshed).  With
    ``adaptive=True`` the weights also follow the query, as in
    :func:`~template_descriptor.retrieval.fusion_weights` (rule ``"excess"``): times max(r_f − 1, 0) ** power,
    r_f = (median distance from q to the reference models) / (mean distance to its k nearest), an exact
    match (distance 0: q itself, when it is in the collection) left out of both.  The candidates are
    the union of each family's nearest :data:`CANDIDATES` (at least k + 1; more in a collection of over
    :data:`CANDIDATES_GROW` models, :meth:`candidates_for`) models, which are then re-scored exactly.
    With the reference set the whole collection (up to :data:`REFERENCE_SIZE` models) and candidates
    covering it, this is :func:`~template_descriptor.retrieval.fuse` exactly.

    Parameters
    ----------
    blocks : mapping family -> (n, d_f) array
        Each family's descriptors of the same n models.
    state : FusionState, optional
        Default: :meth:`FusionState.fit` of the blocks.
    search : {"auto", "exact", "faiss"}
        Each family's own search (:func:`family_search`).
    candidates : int, default :data:`CANDIDATES`
    prebuilt : mapping family -> bytes, optional
        Serialized FAISS indexes of the families (from a saved index).
    adaptive, power, shared_votes, prior
        The weight rule (:data:`FUSION_ADAPTIVE`, :data:`FUSION_POWER`, :data:`FUSION_SHARED_VOTES`,
        :data:`FUSION_PRIOR`); ``power`` and ``shared_votes`` act only where ``adaptive``.
    """

    def __init__(self, blocks: Mapping[str, np.ndarray], state: FusionState | None = None, *, search: str = "auto",
                 candidates: int = CANDIDATES, prebuilt: Mapping[str, bytes] | None = None,
                 power: float = FUSION_POWER, shared_votes: bool = FUSION_SHARED_VOTES,
                 prior: bool = FUSION_PRIOR, adaptive: bool = FUSION_ADAPTIVE) -> None:
        self.state = state or FusionState.fit(blocks)
        self.adaptive = bool(adaptive)
        self.power = float(power)
        self.shared_votes = bool(shared_votes)
        self.prior = bool(prior)
        if not self.power > 0:
            raise ParameterError(f"the fusion power must be > 0, got {power}")
        if tuple(blocks) != self.state.families:
            raise ShapeIndexError(f"the fusion state is for families {self.state.families}, got {tuple(blocks)}")
        self.X = {f: np.ascontiguousarray(blocks[f], dtype=np.float64) for f in self.state.families}
        self.n = len(self.X[self.state.families[0]])
        self._reference = {f: self.X[f][self.state.reference] for f in self.state.families}  # the weights' r_f
        self.candidates = int(candidates)
        #: Each family's models (rows that have it), None where every model has it.
        self.rows: dict[str, np.ndarray | None] = {}
        for f in self.state.families:
            have = np.isfinite(self.X[f]).all(axis=1)
            self.rows[f] = None if have.all() else np.flatnonzero(have)
        self.searchers = {f: family_search(self.X[f] if self.rows[f] is None else self.X[f][self.rows[f]], m, search,
                                           prebuilt=(prebuilt or {}).get(f))
                          for f, m in zip(self.state.families, self.state.metrics)}

    @property
    def partial(self) -> bool:
        """Whether some family is missing for some model of the collection."""
        return any(r is not None for r in self.rows.values())

    def missing(self) -> np.ndarray:
        """(n, F) bool: the families missing for each model of the collection."""
        out = np.zeros((self.n, len(self.state.families)), dtype=bool)
        for k, f in enumerate(self.state.families):
            if self.rows[f] is not None:
                out[:, k] = True
                out[self.rows[f], k] = False
        return out

    # ------------------------------------------------------------------ pieces
    def candidates_for(self, n: int) -> int:
        """Candidates per family in a collection of n models: ``candidates``, growing as √n above
        :data:`CANDIDATES_GROW` models."""
        return int(round(self.candidates * max(1.0, np.sqrt(n / CANDIDATES_GROW))))

    def family_neighbours(self, Q: Mapping[str, np.ndarray], c: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Each family's c nearest models of each query: family -> (distances (m, c), indices (m, c)).

        A query lacking a family (its block NaN) gets no neighbours in it (``inf`` / ``-1``); the models
        lacking it are not among its neighbours."""
        out = {}
        c = min(c, self.n)
        for f in self.state.families:
            q_ok = np.isfinite(Q[f]).all(axis=1)
            if self.rows[f] is None and q_ok.all():
                out[f] = self.searchers[f].search(Q[f], c)
                continue
            d = np.full((len(q_ok), c), np.inf)
            i = np.full((len(q_ok), c), -1, dtype=np.int64)
            if q_ok.any():
                dq, iq = self.searchers[f].search(Q[f][q_ok], c)
                if self.rows[f] is not None:
                    iq = np.where(iq >= 0, self.rows[f][np.maximum(iq, 0)], -1)
                d[q_ok], i[q_ok] = dq, iq
            out[f] = (d, i)
        return out

    def weights(self, Q: Mapping[str, np.ndarray], near: Mapping[str, np.ndarray],
                near_idx: Mapping[str, np.ndarray] | None = None, points: np.ndarray | None = None,
                fixed: np.ndarray | None = None) -> np.ndarray:
        """(m, F) weights of the queries: the fixed weights times the priors, or, where ``adaptive``, these times
        each query's separation from each family's nearest distances ``near[f]`` (m, c), ascending, and (for
        ``shared_votes``) the models ``near_idx[f]`` they belong to.  ``points`` (m,) bool: the queries whose
        families come from points, whose fixed weights are :func:`~template_descriptor.retrieval.point_family_weights`
        (the index's own, fitted or default, are for its models); ``fixed`` (F,): other fixed weights for every
        query."""
        st = self.state
        if len(st.families) == 1:
            return np.ones((len(near[st.families[0]]), 1))
        m = len(near[st.families[0]])
        fixed = np.broadcast_to(st.fixed_weights if fixed is None else np.asarray(fixed, np.float64),
                                (m, len(st.families))).copy()
        if points is not None and np.any(points):
            fixed[np.asarray(points, bool)] = point_family_weights(st.families)
        if not self.adaptive:
            S = fixed * (st.priors if self.prior else 1.0)
            return self._normalised(Q, S)
        sep, hoods = [], []
        for f, m in zip(st.families, st.metrics):
            d = near[f]
            keep = np.isfinite(d) & (d > 0)  # an exact match is the query itself
            first = keep & (np.cumsum(keep, axis=1) <= st.k)
            if self.shared_votes:
                hoods.append(np.where(first, near_idx[f], -1))
            mean_near = (np.where(first, d, 0.0).sum(axis=1) / np.maximum(first.sum(axis=1), 1))
            R = _cdist(Q[f], self._reference[f], m)
            with warnings.catch_warnings():  # a query lacking the family, or one whose reference is all 0
                warnings.simplefilter("ignore", RuntimeWarning)
                med = np.nanmedian(np.where(R > 0, R, np.nan), axis=1)
            med = np.where(np.isfinite(med), med, 0.0)
            ratio = med / np.maximum(mean_near, 1e-12 * np.maximum(med, 1e-300))
            sep.append(np.maximum(np.minimum(ratio, 1e12) - 1.0, 0.0))
        S = np.stack(sep, axis=1) ** self.power
        if self.prior:
            S = S * st.priors
        if self.shared_votes:  # families whose neighbourhoods coincide share one vote
            F = len(hoods)
            O = np.zeros_like(S)
            for i in range(F):
                for j in range(F):
                    if i != j:
                        both = (hoods[i][:, :, None] == hoods[j][:, None, :]) & (hoods[i][:, :, None] >= 0)
                        O[:, i] += both.any(axis=2).sum(axis=1) / st.k
            S = S / (1.0 + O)
        if st.weights is not None:  # an index saved before fixed weights had none: its queries as they were
            S = S * fixed
        return self._normalised(Q, S)

    def _normalised(self, Q: Mapping[str, np.ndarray], S: np.ndarray) -> np.ndarray:
        """Unnormalised weights S (m, F) → each row summing to 1 (equal where all are 0), a family the query
        lacks given none."""
        st = self.state
        total = S.sum(axis=1, keepdims=True)
        W = np.where(total > 0, S / np.where(total > 0, total, 1.0), 1.0 / len(st.families))
        lacks = np.stack([~np.isfinite(Q[f]).all(axis=1) for f in st.families], axis=1)
        if lacks.any():  # a query lacking a family gives it no weight; the others' are renormalised
            r = lacks.any(axis=1)
            Sr = np.where(lacks[r], 0.0, S[r])
            tot = Sr.sum(axis=1, keepdims=True)
            even = (~lacks[r]) / np.maximum((~lacks[r]).sum(axis=1, keepdims=True), 1)
            W[r] = np.where(tot > 0, Sr / np.where(tot > 0, tot, 1.0), even)
        return W

    def fused_distances(self, Q: Mapping[str, np.ndarray], W: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """D(q, j) for the given rows (m, c) of each query (-1: none, distance inf).

        Where q or j lacks a family, the pair's distance is over the families both have, with q's weights
        renormalised over them (equal weights over them where q gives them none); a pair that shares no
        family is at ``inf``.  Pairs that share every family get exactly the sum of the full collection."""
        st = self.state
        ok = rows >= 0
        out = np.zeros(rows.shape)
        partial = self.partial or any(not np.isfinite(Q[f]).all() for f in st.families)
        if not partial:
            for i, (f, m) in enumerate(zip(st.families, st.metrics)):
                out += W[:, i:i + 1] * np.where(ok, row_distances(self.X[f], Q[f], rows, m), 0.0) / st.scales[i]
            return np.where(ok, out, np.inf)
        wsum, even, shared = np.zeros(rows.shape), np.zeros(rows.shape), np.zeros(rows.shape, dtype=np.int64)
        for i, (f, m) in enumerate(zip(st.families, st.metrics)):
            d = row_distances(self.X[f], Q[f], rows, m)
            both = ok & np.isfinite(d)
            out += W[:, i:i + 1] * np.where(both, d, 0.0) / st.scales[i]
            wsum += np.where(both, W[:, i:i + 1], 0.0)
            even += np.where(both, d, 0.0) / st.scales[i]
            shared += both
        every = shared == len(st.families)
        some = (shared > 0) & ~every
        out = np.where(some & (wsum > 0), out / np.where(wsum > 0, wsum, 1.0), out)
        out = np.where(some & ~(wsum > 0), even / np.maximum(shared, 1), out)
        return np.where(ok & (shared > 0), out, np.inf)

    # ------------------------------------------------------------------ queries
    def search(self, Q: Mapping[str, np.ndarray], k: int, *, batch: int = 256, points: np.ndarray | None = None,
               fixed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The k models nearest to each query in the fused distance.

        Parameters
        ----------
        Q : mapping family -> (m, d_f) array
        k : int
        batch : int
            Queries handled together (memory: about batch · F · candidates · d values).
        points : (m,) bool, optional
            The queries whose families come from points (:meth:`weights`).
        fixed : (F,) array, optional
            Fixed weights in place of the state's (:meth:`weights`).

        Returns
        -------
        distances : (m, k) float64
            Fused distances, ascending (ties: the lower model first); ``inf`` past the collection.
        indices : (m, k) int64
            The models (-1 past the collection).
        weights : (m, F) float64
            Each query's family weights.
        """
        st = self.state
        Q = {f: np.asarray(Q[f], dtype=np.float64) for f in st.families}
        m = len(Q[st.families[0]])
        k = int(k)
        if k < 1:
            raise ParameterError(f"k must be at least 1, got {k}")
        c = max(self.candidates_for(self.n), k + 1, st.k + 1)
        dist, idx, wts, rad = [], [], [], []
        for s in range(0, m, batch):
            Qb = {f: Q[f][s:s + batch] for f in st.families}
            nb = self.family_neighbours(Qb, c)
            W = self.weights(Qb, {f: nb[f][0] for f in st.families}, {f: nb[f][1] for f in st.families},
                             None if points is None else np.asarray(points, bool)[s:s + batch], fixed)
            rows = np.concatenate([nb[f][1] for f in st.families], axis=1)
            rows = np.sort(rows, axis=1)
            rows[:, 1:][rows[:, 1:] == rows[:, :-1]] = -1  # each candidate once
            d, i = _best(self.fused_distances(Qb, W, rows), rows, k)
            dist.append(d)
            idx.append(i)
            wts.append(W)
            rad.append(np.stack([nb[f][0][:, -1] if nb[f][0].shape[1] == c else np.full(len(W), np.inf)
                                 for f in st.families], axis=1))
        self.last_radii = np.vstack(rad)  # each family's c-th candidate distance (inf: every model a candidate)
        return np.vstack(dist), np.vstack(idx), np.vstack(wts)

    def exact_search(self, Q: Mapping[str, np.ndarray], k: int, *, batch: int = 64
                     ) -> tuple[np.ndarray, np.ndarray]:
        """The same fused distance to every model (O(n) per query): the reference the candidates are measured by."""
        st = self.state
        Q = {f: np.asarray(Q[f], dtype=np.float64) for f in st.families}
        m = len(Q[st.families[0]])
        c = max(self.candidates_for(self.n), k + 1, st.k + 1)
        dist, idx = [], []
        for s in range(0, m, batch):
            Qb = {f: Q[f][s:s + batch] for f in st.families}
            nb = self.family_neighbours(Qb, c)
            W = self.weights(Qb, {f: nb[f][0] for f in st.families}, {f: nb[f][1] for f in st.families})
            if self.partial or any(not np.isfinite(Qb[f]).all() for f in st.families):
                rows = np.broadcast_to(np.arange(self.n), (len(W), self.n))
                D = self.fused_distances(Qb, W, np.ascontiguousarray(rows))
            else:
                D = sum(W[:, i:i + 1] * _cdist(Qb[f], self.X[f], met) / st.scales[i]
                        for i, (f, met) in enumerate(zip(st.families, st.metrics)))
                rows = np.broadcast_to(np.arange(self.n), D.shape)
            d, i = _best(D, rows, k)
            dist.append(d)
            idx.append(i)
        return np.vstack(dist), np.vstack(idx)

    def knn_graph(self, k: int, rows: Sequence[int] | np.ndarray | None = None, *, batch: int = 256
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each model's k nearest other models in the fused distance (its own weights): the re-ranking graph.

        Parameters
        ----------
        k : int
        rows : sequence of int, optional
            The models whose neighbours are wanted (default: all).

        Returns
        -------
        indices, distances : (len(rows), k) arrays, nearest first.
        radii : (len(rows), F) float64
            Each family's distance to the model's last candidate: a new model closer than that in
            some family can change the model's neighbours (:meth:`Retriever.extend`).
        """
        rows = np.arange(self.n) if rows is None else np.asarray(rows, dtype=np.int64)
        Q = {f: self.X[f][rows] for f in self.state.families}
        d, i, _ = self.search(Q, k + 1, batch=batch)
        other = i != rows[:, None]
        first = other & (np.cumsum(other, axis=1) <= k)  # drop the model itself, wherever its 0 ranks
        out_i = i[first].reshape(len(rows), k)
        out_d = d[first].reshape(len(rows), k)
        if (out_i < 0).any():
            raise ShapeIndexError(f"the collection has too few models for a {k}-nearest-neighbour graph")
        return out_i, out_d, self.last_radii


# ------------------------------------------------------------------ the query path


@dataclass(frozen=True)
class QueryConfig:
    """How a collection is queried: fused search, then re-ranking.  An index records it (``index.json``).

    Attributes
    ----------
    rerank : bool, default True
        Re-rank by diffusion on the collection's fused k-NN graph (the best measured retrieval).
    rerank_k, rerank_alpha : int, float
        The graph's neighbours per model and the diffusion parameter
        (:data:`~template_descriptor.retrieval.RERANK_K`, :data:`~template_descriptor.retrieval.RERANK_ALPHA`).
    fusion_k : int
        Neighbourhood of the query-adaptive weights (:data:`~template_descriptor.retrieval.FUSION_K`).
    fusion_adaptive, fusion_power, fusion_shared_votes, fusion_prior : bool, float, bool, bool
        The weight rule (:data:`FUSION_ADAPTIVE`, :data:`FUSION_POWER`, :data:`FUSION_SHARED_VOTES`,
        :data:`FUSION_PRIOR`; :class:`FusedSearch`).  An index saved before ``fusion_adaptive`` existed
        reads as adaptive, the rule it was built with.
    candidates : int
        Candidates per family (:data:`CANDIDATES`).
    local_nodes : int
        Subgraph of a query's diffusion (:data:`~template_descriptor.retrieval.LOCAL_NODES`).
    label_penalty : float
        Where some models are labelled (:meth:`Retriever.set_labels`, ``index build --classes``), models of
        another predicted class than the query's move down by this many times the size of the query's predicted
        class (:func:`~template_descriptor.retrieval.label_order`; 0 turns it off).
    clear_match : float
        With re-ranking, the nearest model (after exact matches) stays first when it is nearer than
        this fraction of the next one's distance: a copy of an indexed model (moved, rescaled,
        re-meshed) is not demoted by the diffusion.  So do the nearest two or three
        (:data:`CLEAR_GROUP`) when the last of them is that much nearer than the next (the model
        and its duplicates).  0 turns it off.
    """

    rerank: bool = True
    rerank_k: int = RERANK_K
    rerank_alpha: float = RERANK_ALPHA
    fusion_k: int = FUSION_K
    fusion_adaptive: bool = FUSION_ADAPTIVE
    fusion_power: float = FUSION_POWER
    fusion_shared_votes: bool = FUSION_SHARED_VOTES
    fusion_prior: bool = FUSION_PRIOR
    candidates: int = CANDIDATES
    local_nodes: int = LOCAL_NODES
    clear_match: float = CLEAR_MATCH
    label_penalty: float = LABEL_PENALTY

    def __post_init__(self) -> None:
        if not (np.isfinite(self.label_penalty) and self.label_penalty >= 0):
            raise ParameterError(f"label_penalty must be a finite number >= 0, got {self.label_penalty!r}")

    def to_dict(self) -> dict:
        return {"fusion": "adaptive" if self.fusion_adaptive else "fixed",
                **{k: getattr(self, k) for k in self.__dataclass_fields__}}

    @classmethod
    def from_dict(cls, d: Mapping) -> QueryConfig:
        kw = {k: d[k] for k in cls.__dataclass_fields__ if k in d}
        if "fusion_adaptive" not in d and d.get("fusion") == "adaptive":  # saved before fixed weights
            kw["fusion_adaptive"] = True
        return cls(**kw)


@dataclass(frozen=True)
class Ranked:
    """One query's ranked models: their rows, fused distances and (re-ranked) diffusion scores."""

    indices: np.ndarray
    distances: np.ndarray
    scores: np.ndarray | None = None


class Retriever:
    """A collection's query path: :class:`FusedSearch`, then diffusion on the collection's fused k-NN graph.

    The graph is the sparse k-NN graph of the fused distance (:meth:`FusedSearch.knn_graph`), built with
    the same search as the queries; a query's diffusion runs on the subgraph around its nearest models
    (:meth:`~template_descriptor.retrieval.Reranker.query_local`), so its cost does not grow with the
    collection.  Ranking with re-ranking: exact matches (fused distance 0) first, then the models the
    diffusion reaches by their scores, then the other candidates by fused distance.

    Parameters
    ----------
    blocks : mapping family -> (n, d_f) array
    config : QueryConfig
    state : FusionState, optional
        Fixed scales and reference sample (default: fitted to the blocks).
    graph : (indices, distances, radii), optional
        A stored graph (default: built on first re-ranked query, or by :meth:`ensure_graph`).
    search : {"auto", "exact", "faiss"}
    prebuilt : mapping family -> bytes, optional
        Serialized FAISS indexes.
    """

    def __init__(self, blocks: Mapping[str, np.ndarray], config: QueryConfig = QueryConfig(), *,
                 state: FusionState | None = None, graph: tuple | None = None, search: str = "auto",
                 prebuilt: Mapping[str, bytes] | None = None) -> None:
        self.config = config
        self.search_mode = search
        state = state or FusionState.fit(blocks, k=config.fusion_k)
        self.fused = self._fused(blocks, state, prebuilt)
        self.graph = graph
        self._reranker = None
        #: Each model's label (None: unlabelled) and predicted class (:meth:`set_labels`), or None.
        self.labels: list | None = None
        self.predicted: list | None = None
        self._sizes: dict = {}
        self._cloud_data: tuple[dict, dict, dict] | None = None  # the models' clouds, their metrics and weights
        self._clouds: FusedSearch | None = None  # their state and fused search, made on the first scan query

    @property
    def clouds(self) -> FusedSearch | None:
        """The fused search of the models' clouds (:meth:`set_clouds`; built when first needed), or None."""
        if self._clouds is None and self._cloud_data is not None:
            X, mets, w = self._cloud_data
            self._clouds = self._fused(X, FusionState.fit(X, mets, k=self.state.k, weights=w))
        return self._clouds

    def set_clouds(self, blocks: Mapping[str, np.ndarray] | None) -> None:
        """Each model's blocks of the families that take points, computed from a point cloud of its surface (as a
        scan of it would be: :meth:`ShapeIndex.clouds <template_descriptor.index.ShapeIndex.clouds>`); None: none.

        A point-cloud query is then compared with these, not with the blocks of the meshes: a cloud's views and
        D2 differ from its mesh's (splats against rendered triangles, point pairs against area samples), and
        like with like they do not.  It is ranked with the collection's fixed weights over these families (and
        their own coherence prior), its nearest model by :data:`~template_descriptor.retrieval.POINT_NEAREST_WEIGHTS`
        first, the rest re-ranked by the diffusion on the collection's graph (results/point_queries.md).
        """
        self._clouds = None
        if blocks is None:
            self._cloud_data = None
            return
        st = self.state
        fams = [f for f in st.families if f in blocks]
        if not fams:
            raise ShapeIndexError(f"clouds of {', '.join(blocks) or 'no family'}: none of them is a family of the "
                                  f"collection ({', '.join(st.families)})")
        X = {f: np.asarray(blocks[f], np.float64) for f in fams}
        for f in fams:
            if X[f].shape != (self.n, self.fused.X[f].shape[1]):
                raise ShapeIndexError(f"clouds of family {f!r} have shape {X[f].shape}, expected "
                                      f"({self.n}, {self.fused.X[f].shape[1]})")
        w = {f: float(st.fixed_weights[st.families.index(f)]) for f in fams}
        if not sum(w.values()) > 0:
            w = dict.fromkeys(fams, 1.0)
        mets = {f: st.metrics[st.families.index(f)] for f in fams}  # compared as the collection compares them
        self._cloud_data = (X, mets, w)

    def _fused(self, blocks: Mapping[str, np.ndarray], state: FusionState,
               prebuilt: Mapping[str, bytes] | None = None) -> FusedSearch:
        """The fused search of ``blocks`` with this retriever's search mode and query configuration."""
        c = self.config
        return FusedSearch(blocks, state, search=self.search_mode, candidates=c.candidates, prebuilt=prebuilt,
                           power=c.fusion_power, shared_votes=c.fusion_shared_votes, prior=c.fusion_prior,
                           adaptive=c.fusion_adaptive)

    @property
    def n(self) -> int:
        return self.fused.n

    @property
    def state(self) -> FusionState:
        return self.fused.state

    def ensure_graph(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The fused k-NN graph (built now if missing): ``(indices, distances, radii)``."""
        if self.graph is None:
            self.graph = self.fused.knn_graph(min(self.config.rerank_k, self.n - 1))
            self._reranker = None
        return self.graph

    def reranker(self):
        from .retrieval import Reranker

        if self._reranker is None:
            idx, dist, _ = self.ensure_graph()
            self._reranker = Reranker(idx.shape[1], self.config.rerank_alpha).fit_neighbors(idx, dist)
        return self._reranker

    def query(self, Q: Mapping[str, np.ndarray], k: int, *, rerank: bool | None = None,
              points: np.ndarray | None = None, _skip: np.ndarray | None = None) -> list[Ranked]:
        """The k best models of each query (:class:`Ranked`, one per query row).

        ``points`` (m,) bool: the queries whose families come from points (scans): compared with the models'
        clouds where the collection has them (:meth:`set_clouds`: ranked by the collection's weights, their
        nearest cloud by :data:`~template_descriptor.retrieval.POINT_NEAREST_WEIGHTS` first), else with the
        meshes' blocks, weighted by :func:`~template_descriptor.retrieval.point_family_weights`, their nearest
        model by fused distance first (:data:`POINT_NEAREST_FIRST`).  With labels (:meth:`set_labels`) each ranking
        is then moved towards the query's predicted class (its distances stay the fused ones, so they need not
        grow down the list).
        """
        k = min(int(k), self.n)
        if self.predicted is not None and self.config.label_penalty > 0 and len(self._sizes) > 1:
            reach = int(np.ceil(self.config.label_penalty * max(self._sizes.values(), default=0)))
            ranked = self._query(Q, min(self.n, k + reach + 1), rerank=rerank, points=points)
            return self._labelled(ranked, k, _skip)
        return self._query(Q, k, rerank=rerank, points=points)

    def _query(self, Q: Mapping[str, np.ndarray], k: int, *, rerank: bool | None = None,
               points: np.ndarray | None = None) -> list[Ranked]:
        rerank = self.config.rerank if rerank is None else bool(rerank)
        k = min(int(k), self.n)
        first = Q[self.state.families[0]]
        m = len(first)
        pts = np.zeros(m, bool) if points is None else np.asarray(points, bool).reshape(m)
        kc = max(k, self.config.rerank_k) if rerank else k
        near = {}  # a scan compared with the models' clouds: its nearest by the point weights
        if self._cloud_data is not None and pts.any():
            rows, others = np.flatnonzero(pts), np.flatnonzero(~pts)
            d, i = np.full((m, kc), np.inf), np.full((m, kc), -1, dtype=np.int64)
            W = np.zeros((m, len(self.state.families)))
            if others.size:  # the mesh queries of the batch: the meshes' blocks
                d[others], i[others], W[others] = self.fused.search(
                    {f: np.asarray(Q[f], np.float64)[others] for f in self.state.families}, kc)
            cf = self.clouds.state.families
            Qc = {f: np.asarray(Q[f], np.float64)[rows] for f in cf}
            d[rows], i[rows], Wc = self.clouds.search(Qc, kc)
            _, first, _ = self.clouds.search(Qc, 1, fixed=point_family_weights(cf, nearest=True))
            for j, r in enumerate(rows.tolist()):
                if first[j, 0] >= 0:
                    near[r] = int(first[j, 0])
            cloud_rows = dict(zip(rows.tolist(), range(len(rows))))
        else:
            d, i, W = self.fused.search(Q, kc, points=pts)
        if not rerank:
            out = []
            for r in range(m):
                order, dist = i[r][i[r] >= 0][:k], d[r][i[r] >= 0][:k]
                if r in near and order.size and order[0] != near[r] and POINT_NEAREST_FIRST:
                    j = np.flatnonzero(order == near[r])
                    at = int(j[0]) if j.size else order.size - 1
                    jc = cloud_rows[r]
                    nd = self.clouds.fused_distances({f: Qc[f][jc:jc + 1] for f in cf}, Wc[jc:jc + 1],
                                                     np.array([[near[r]]]))[0, 0]
                    order = np.r_[near[r], np.delete(order, at)][:k]
                    dist = np.r_[nd, np.delete(dist, at)][:k]
                out.append(Ranked(order, dist))
            return out
        R = self.reranker()
        nodes = max(self.config.local_nodes, 2 * k)
        out = []
        for r in range(m):
            ok = i[r] >= 0
            cand, cd = i[r][ok], d[r][ok]
            kk = min(R.k, cand.size)
            sub, f = R.query_local(cand[:kk], cd[:kk], nodes=nodes)
            pos = f > 0
            by_f = sub[pos][np.lexsort((sub[pos], -f[pos]))]
            lead = cand[cd == 0]  # exact matches
            if pts[r] and POINT_NEAREST_FIRST and cand.size:
                lead = np.r_[lead, near.get(r, cand[0])]  # a scan: the object scanned first
            rest = np.flatnonzero(cd > 0)
            for g in range(min(CLEAR_GROUP, rest.size - 1), 0, -1):  # the largest clear nearest group stays first:
                if cd[rest[g - 1]] < self.config.clear_match * cd[rest[g]]:  # a copy of a model (and its
                    lead = np.r_[lead, cand[rest[:g]]]  # duplicates in the collection), by distance
                    break
            ranked = np.concatenate([lead, by_f, cand])  # leading matches, diffused, other candidates
            _, first_seen = np.unique(ranked, return_index=True)
            order = ranked[np.sort(first_seen)][:k]
            dist = np.full(order.size, np.nan)
            known = dict(zip(cand.tolist(), cd.tolist()))
            for j, o in enumerate(order.tolist()):
                dist[j] = known.get(o, np.nan)
            need = np.flatnonzero(np.isnan(dist))
            if need.size and r in near:  # the distances a scan was ranked by: to the models' clouds
                j = cloud_rows[r]
                Qr = {fam: Qc[fam][j:j + 1] for fam in self.clouds.state.families}
                dist[need] = self.clouds.fused_distances(Qr, Wc[j:j + 1], order[need][None, :])[0]
            elif need.size:
                Qr = {fam: Q[fam][r:r + 1] for fam in self.state.families}
                dist[need] = self.fused.fused_distances(Qr, W[r:r + 1], order[need][None, :])[0]
            fmax = float(f.max()) if f.size and f.max() > 0 else 1.0
            score = dict(zip(sub.tolist(), (f / fmax).tolist()))
            out.append(Ranked(order, dist, np.array([max(score.get(o, 0.0), 0.0) for o in order.tolist()])))
        return out

    def set_labels(self, labels: Sequence | None, predicted: Sequence | None = None) -> None:
        """Labels of some models (a class per model, None for the unlabelled; None: no labels).

        Each model's predicted class is its own label, or its nearest labelled model's by the fused distance
        (``predicted``: as found before, e.g. stored with an index); a query's ranking then moves towards the
        class of the first labelled model in its ranking (:attr:`QueryConfig.label_penalty`,
        :func:`~template_descriptor.retrieval.label_order`)."""
        if labels is None:
            self.labels = self.predicted = None
            self._sizes = {}
            return
        labels = [None if c is None else str(c) for c in labels]
        if len(labels) != self.n:
            raise ShapeIndexError(f"{len(labels)} labels for a collection of {self.n} models")
        if not any(c is not None for c in labels):
            self.set_labels(None)
            return
        self.labels = labels
        if predicted is not None and len(predicted) == self.n:
            pred = [None if c is None else str(c) for c in predicted]
            if any(c is not None and p != c for c, p in zip(labels, pred)):
                raise ShapeIndexError("stored predicted classes disagree with the labels; set the labels again")
        else:
            pred = self._predict(labels, np.flatnonzero([c is None for c in labels]), list(labels))
        self.predicted = pred
        self._sizes = class_sizes(pred)

    def _predict(self, labels: list, todo: np.ndarray, pred: list) -> list:
        """``pred`` with the rows ``todo`` given their nearest labelled model's label (by the fused distance)."""
        lab = np.flatnonzero([c is not None for c in labels])
        X = self.fused.X
        c = min(self.n, 64)
        for s in range(0, todo.size, 1024):
            rows = todo[s:s + 1024]
            Q = {f: X[f][rows] for f in self.state.families}
            _, idx, W = self.fused.search(Q, c)
            for r, q in enumerate(rows.tolist()):
                hit = next((j for j in idx[r].tolist() if j >= 0 and j != q and labels[j] is not None), None)
                if hit is None:  # no labelled model among its candidates: all of them measured
                    Qr = {f: Q[f][r:r + 1] for f in self.state.families}
                    d = self.fused.fused_distances(Qr, W[r:r + 1], lab[None, :])[0]
                    hit = int(lab[int(np.argmin(d))])
                pred[q] = labels[hit]
        return pred

    def _labelled(self, ranked: list[Ranked], k: int, skip: np.ndarray | None) -> list[Ranked]:
        """Each ranking moved towards its query's predicted class (the label of the first labelled model in the
        ranking; ``skip``: a model per query whose label it may not use, the query itself in
        :meth:`leave_one_out`), the exact matches and the first hit kept first, cut to k."""
        out = []
        for r, rk in enumerate(ranked):
            own = None if skip is None else int(skip[r])
            qc = next((self.labels[j] for j in rk.indices.tolist() if j != own and self.labels[j] is not None),
                      None)
            keep = int(np.sum(rk.distances == 0)) + 1  # exact matches, then the nearest model, stay first
            order = label_order(rk.indices, qc, self.predicted, self._sizes, self.config.label_penalty, keep)[:k]
            at = {j: p for p, j in enumerate(rk.indices.tolist())}
            sel = np.array([at[j] for j in order.tolist()], dtype=np.int64)
            out.append(Ranked(order, rk.distances[sel], None if rk.scores is None else rk.scores[sel]))
        return out

    def leave_one_out(self, *, rerank: bool | None = None) -> np.ndarray:
        """Each model queried against the others through :meth:`query`: an (n, n) rank matrix.

        ``R[q, j]`` is the position of model j in model q's ranking, the model itself dropped (its own
        entry is 0); :func:`~template_descriptor.retrieval.retrieval_stats` reads it like a distance matrix.
        With labels (:meth:`set_labels`), a labelled query's own label does not choose the class its ranking moves
        towards; the other models' predicted classes were found with it, though, so figures over labelled queries
        are optimistic: score the unlabelled ones (as results/fusion_collections.md does).
        """
        n = self.n
        ranked = self.query({f: X for f, X in self.fused.X.items()}, n, rerank=rerank, _skip=np.arange(n))
        R = np.zeros((n, n))
        for q, r in enumerate(ranked):
            others = r.indices[r.indices != q]
            R[q, others] = np.arange(1, others.size + 1)
            missing = np.setdiff1d(np.arange(n), np.r_[others, q])
            R[q, missing] = others.size + 1 + np.arange(missing.size)
        return R

    def extend(self, blocks: Mapping[str, np.ndarray], labels: Sequence | None = None,
               clouds: Mapping[str, np.ndarray] | None = None) -> np.ndarray:
        """:meth:`_extend`; with labels set, the new models get ``labels`` (default none) and every model's
        predicted class is found again; with clouds set (:meth:`set_clouds`), ``clouds`` are the new models'."""
        old, old_pred = self.labels, self.predicted
        new = len(next(iter(blocks.values())))
        labels = [None] * new if labels is None else [None if c is None else str(c) for c in labels]
        if len(labels) != new:
            raise ShapeIndexError(f"{len(labels)} labels for {new} new models")
        if self._cloud_data is not None:
            X, mets, w = self._cloud_data
            if clouds is None or any(f not in clouds or len(clouds[f]) != new for f in X):
                raise ShapeIndexError(f"the collection has its models' clouds: give the {new} new models' clouds "
                                      f"of {', '.join(X)} too (or set_clouds(None) first)")
            joined = {f: np.vstack([X[f], np.asarray(clouds[f], np.float64)]) for f in X}
        cloud_state = self._clouds.state if self._clouds is not None else None
        rows = self._extend(blocks)
        if self._cloud_data is not None:  # the scales stay as they were fixed, as the collection's do
            self._cloud_data = (joined, mets, w)
            self._clouds = None if cloud_state is None else self._fused(joined, cloud_state)
        if old is None:
            if any(c is not None for c in labels):
                self.set_labels([None] * (self.n - new) + labels)
        elif any(c is not None for c in labels):  # a new labelled model may be any model's nearest: all again
            self.set_labels(list(old) + labels)
        else:  # only the new models need a prediction
            every = list(old) + labels
            self.labels = every
            self.predicted = self._predict(every, np.arange(self.n - new, self.n), list(old_pred) + labels)
            self._sizes = class_sizes(self.predicted)
        return rows

    def _extend(self, blocks: Mapping[str, np.ndarray]) -> np.ndarray:
        """Add models (their blocks, in the state's family order); returns the graph rows recomputed.

        The scales and the reference sample stay as they were fixed.  The graph gains the new models'
        rows, and every old model that a new one comes closer to, in some family, than the old model's
        last candidate gets its row recomputed: the graph is then the one :meth:`ensure_graph` would
        build on the whole collection with the same state.
        """
        st = self.state
        old_n = self.n
        new = {f: np.asarray(blocks[f], dtype=np.float64) for f in st.families}
        joined = {f: np.vstack([self.fused.X[f], new[f]]) for f in st.families}
        had_graph = self.graph is not None
        self.fused = self._fused(joined, st)
        self._reranker = None
        if not had_graph:
            return np.arange(0)
        idx, dist, radii = self.graph
        hit = np.zeros(old_n, dtype=bool)
        for fi, (f, met) in enumerate(zip(st.families, st.metrics)):
            for s in range(0, old_n, 4096):
                e = min(s + 4096, old_n)
                hit[s:e] |= (_cdist(joined[f][s:e], new[f], met) < radii[s:e, fi:fi + 1]).any(axis=1)
        rows = np.concatenate([np.flatnonzero(hit), np.arange(old_n, self.n)])
        kk = idx.shape[1]
        ni, nd, nr = self.fused.knn_graph(kk, rows)
        idx = np.vstack([idx, np.zeros((self.n - old_n, kk), dtype=idx.dtype)])
        dist = np.vstack([dist, np.zeros((self.n - old_n, kk))])
        radii = np.vstack([radii, np.zeros((self.n - old_n, radii.shape[1]))])
        idx[rows], dist[rows], radii[rows] = ni, nd, nr
        self.graph = (idx, dist, radii)
        return rows


# ------------------------------------------------------------------ weights fitted on labels

#: Finest simplex step whose grid of weight vectors stays within this many candidates (:func:`weight_grid`).
WEIGHT_GRID_SIZE = 300
#: :func:`fit_family_weights` scores at most this many labelled models (a seeded sample of them above): each
#: of the grid's vectors re-ranks their (m, m) fused matrix three times.
WEIGHT_FIT_MODELS = 1000
#: Folds of the cross-validated figures of :func:`fit_family_weights`.
WEIGHT_FOLDS = 2
#: Fitted weights count as better than the defaults when their cross-validated FT is at least this many points
#: above (:func:`fit_family_weights`'s ``better``): with a few labels per class the cross-validated gain is noisy,
#: and smaller gains did not carry over to the whole collection (results/fusion_collections.md).
WEIGHT_CV_MARGIN = 2.0


def weight_grid(n_families: int, size: int = WEIGHT_GRID_SIZE) -> tuple[np.ndarray, float]:
    """Every weight vector of ``n_families`` non-negative weights summing to 1 in steps of 1/m, for the
    largest m in (20, 10, 5, 4, 2, 1) whose grid holds at most ``size`` vectors: ``(grid (g, F), step)``.

    >>> weight_grid(2)[0].shape, weight_grid(4)[1]
    ((21, 2), 0.1)
    """
    from itertools import combinations
    from math import comb

    F = int(n_families)
    if F < 1:
        raise ParameterError(f"need at least one family, got {n_families}")
    m = next((m for m in (20, 10, 5, 4, 2, 1) if comb(m + F - 1, F - 1) <= size), 1)
    rows = []
    for bars in combinations(range(m + F - 1), F - 1):  # stars and bars
        edges = (-1, *bars, m + F - 1)
        rows.append([edges[i + 1] - edges[i] - 1 for i in range(F)])
    return np.asarray(rows, np.float64) / m, 1.0 / m


def _labelled(labels, n: int) -> np.ndarray:
    if len(labels) != n:
        raise ShapeIndexError(f"got {len(labels)} labels for {n} models; give one per model (None: unlabelled)")
    return np.array([lab is not None and str(lab) != "" for lab in labels])


def _fused_matrix(Ds: Sequence[np.ndarray], w: np.ndarray) -> np.ndarray:
    """The fused (n, n) distances of fixed weights ``w`` (normalised here) over the families a pair shares: what
    :meth:`FusedSearch.fused_distances` gives with fixed weights (D_f already divided by its scale, NaN where
    the family is missing)."""
    from .retrieval import fuse

    w = np.asarray(w, np.float64)
    # weights that the priors zero out everywhere (every weighted family seen only remeshed): equal weights, as the
    # query path gives them (FusedSearch._normalised)
    w = w / w.sum() if w.sum() > 0 else np.full(len(w), 1.0 / len(w))
    return fuse(list(Ds), weights=w, scales=np.ones(len(Ds)), missing=True)


def _score(D: np.ndarray, labels: Sequence[str], config: QueryConfig) -> tuple[float, float]:
    from .retrieval import rerank, retrieval_stats

    D = np.where(np.isfinite(D), D, np.nanmax(np.where(np.isfinite(D), D, np.nan)) * 10 + 1)
    if config.rerank and len(D) > config.rerank_k:
        D = rerank(D, config.rerank_k, config.rerank_alpha)
    s = retrieval_stats(D, list(labels))
    return float(s["FT"]), float(s["NN"])


def fit_family_weights(blocks: Mapping[str, np.ndarray], labels: Sequence[str | None], *,
                       state: FusionState | None = None, config: QueryConfig | None = None,
                       folds: int = WEIGHT_FOLDS, seed: int = 0) -> tuple[np.ndarray, dict]:
    """Fixed family weights fitted on the labelled models of a collection (supervised fusion).

    Every weight vector of :func:`weight_grid` is tried: the labelled models are queried against each
    other, leave-one-out, with the fused distance Σ_f w_f π_f d_f / s_f (the scales s_f and coherence
    priors π_f of ``state``, the collection's) and, where ``config.rerank``, its diffusion; the vector of
    the highest first tier (FT) wins (ties: the higher NN, then the vector nearer the defaults).  The same
    choice made on each of ``folds`` class-stratified parts of the labelled models, and its queries scored
    over all of them but that part's own queries, gives the cross-validated figures of the fitted and the
    default weights: what to expect on models whose labels were not used.

    Parameters
    ----------
    blocks : mapping family -> (n, d_f) array
    labels : sequence of n class names, None (or "") for an unlabelled model
        Any subset of the models; at least two classes with two labelled models each.  Above
        :data:`WEIGHT_FIT_MODELS` labelled models a seeded sample of them is scored.
    state : FusionState, optional
        The collection's (default: :meth:`FusionState.fit` of the blocks).
    config : QueryConfig, optional
        Its re-ranking parameters are used in the scoring (default: ``QueryConfig()``).
    folds : int, default :data:`WEIGHT_FOLDS`
    seed : int
        Of the folds' split.

    Returns
    -------
    weights : (F,) ndarray, summing to 1
    report : dict
        ``weights`` (family -> weight), ``defaults`` (the state's weights before), ``labelled``,
        ``classes``, ``step`` of the grid, ``fit`` (FT, NN of the fitted and default weights on the
        labelled models, in sample), ``cv`` (the same cross-validated; None with too few labels for
        ``folds`` parts: two labelled models of a class in each part) and ``better``: whether the
        cross-validated FT of the fitted weights is :data:`WEIGHT_CV_MARGIN` points or more above the
        defaults' (False without ``cv``).
    """
    st = state or FusionState.fit(blocks)
    config = config or QueryConfig()
    names = st.families
    n = len(np.asarray(blocks[names[0]]))
    lab = _labelled(labels, n)
    classes = {}
    for i in np.flatnonzero(lab):
        classes.setdefault(str(labels[i]), []).append(int(i))
    pairs = {c: ix for c, ix in classes.items() if len(ix) >= 2}
    if len(pairs) < 2:
        raise ShapeIndexError(f"fitting the family weights needs two labelled models in each of at least two "
                              f"classes; got {int(lab.sum())} labelled models, {len(pairs)} class(es) with two or more")
    L = np.flatnonzero(lab)
    if len(L) > WEIGHT_FIT_MODELS:  # a seeded sample keeps the fit's cost bounded
        L = np.sort(np.random.default_rng(seed).choice(L, WEIGHT_FIT_MODELS, replace=False))
        pairs = {}
        for i in L:
            pairs.setdefault(str(labels[i]), []).append(int(i))
        pairs = {c: ix for c, ix in pairs.items() if len(ix) >= 2}
    from .retrieval import distance_matrix, query_stats, rerank

    Ds = []
    for f, m, s in zip(names, st.metrics, st.scales):
        X = np.asarray(blocks[f], np.float64)[L]
        have = np.isfinite(X).all(axis=1)
        D = np.full((len(L), len(L)), np.nan)
        if have.sum() >= 1:
            D[np.ix_(have, have)] = distance_matrix(X[have], metric=m) / float(s)
        Ds.append(D)
    prior = st.priors if config.fusion_prior else np.ones(len(names))
    grid, step = weight_grid(len(names))
    default = st.fixed_weights
    Ls = [str(labels[i]) for i in L]

    def best(rows: np.ndarray) -> tuple[np.ndarray, tuple[float, float]]:
        sub = [D[np.ix_(rows, rows)] for D in Ds]
        subl = [Ls[i] for i in rows]
        scored = [(_score(_fused_matrix(sub, w * prior), subl, config), -float(np.abs(w - default).sum()), i)
                  for i, w in enumerate(grid)]
        (ft, nn), _, i = max(scored)
        return grid[i], (ft, nn)

    everyone = np.arange(len(L))
    w, (ft, nn) = best(everyone)
    fit = {"fitted": {"FT": ft, "NN": nn},
           "default": dict(zip(("FT", "NN"), _score(_fused_matrix(Ds, default * prior), Ls, config)))}
    cv = None
    per = min(len(ix) for ix in pairs.values())
    if per >= 2 * folds:
        rng = np.random.default_rng(seed)
        part = np.full(len(L), -1)
        pos = {int(i): k for k, i in enumerate(L)}
        for _, ix in sorted(pairs.items()):
            order = rng.permutation(len(ix))
            for r, j in enumerate(order):
                part[pos[ix[j]]] = r % folds
        got = {"fitted": [], "default": []}
        for p in range(folds):
            train = np.flatnonzero((part != p) & (part >= 0))
            wp, _ = best(train)
            test_q = np.flatnonzero(part == p)
            for key, wk in (("fitted", wp), ("default", default)):
                D = _fused_matrix(Ds, wk * prior)
                # the held-out part's queries, ranked over every labelled model (their rankings were not fitted)
                if config.rerank and len(D) > config.rerank_k:
                    D = rerank(np.where(np.isfinite(D), D, 1e12), config.rerank_k, config.rerank_alpha)
                qs = query_stats(D, Ls)
                got[key].append((100.0 * float(np.nanmean(qs["FT"][test_q])),
                                 100.0 * float(np.nanmean(qs["NN"][test_q]))))
        cv = {k: {"FT": float(np.mean([a for a, _ in v])), "NN": float(np.mean([b for _, b in v]))}
              for k, v in got.items()}
        cv["folds"] = folds
    better = cv is not None and cv["fitted"]["FT"] >= cv["default"]["FT"] + WEIGHT_CV_MARGIN
    report = {"weights": dict(zip(names, w.tolist())), "defaults": dict(zip(names, default.tolist())),
              "labelled": int(lab.sum()), "scored": len(L), "classes": len(classes), "step": step, "fit": fit, "cv": cv,
              "better": bool(better), "rule": "grid", "prior": bool(config.fusion_prior),
              "rerank": bool(config.rerank)}
    return w / w.sum(), report
