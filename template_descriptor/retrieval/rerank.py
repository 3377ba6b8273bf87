"""Re-ranking by diffusion on a collection's k-nearest-neighbour graph (manifold ranking).

Zhou et al. 2004, "Ranking on data manifolds"; Donoser & Bischof, CVPR 2013; Iscen et al., CVPR 2017:
a sparse symmetric k-NN graph, (I - αS) solved by conjugate gradients, never a dense inverse; a new query
joins through its k nearest models without rebuilding the graph.
"""

from __future__ import annotations

import logging

import numpy as np

from ..errors import RetrievalError
from .fusion import _as_distances, _check_k
from .stats import _as_descriptors

log = logging.getLogger(__name__)


#: Defaults of :func:`rerank` / :class:`Reranker`: chosen by 2-fold cross-validation over the Watertight classes
#: (scripts/fusion_study.py, results/fusion_study.md).
RERANK_K = 5
RERANK_ALPHA = 0.9
#: Nodes of the subgraph a query's diffusion runs on (:meth:`Reranker.query_local`).
LOCAL_NODES = 2_000


def _check_alpha(alpha) -> float:
    try:
        a = float(alpha)
    except (TypeError, ValueError):
        raise RetrievalError(f"alpha must be a number in (0, 1), got {alpha!r}") from None
    if not 0.0 < a < 1.0:
        raise RetrievalError(f"alpha must lie in (0, 1) (the diffusion converges only there), got {alpha!r}")
    return a


def _knn_rows(D: np.ndarray, k: int, exclude_self: bool) -> tuple[np.ndarray, np.ndarray]:
    """The k smallest entries of each row (ascending; ties by column order), optionally without the diagonal."""
    A = D.copy() if exclude_self else D
    if exclude_self:
        np.fill_diagonal(A, np.inf)
    idx = np.argpartition(A, k - 1, axis=1)[:, :k]
    d = np.take_along_axis(A, idx, axis=1)
    o = np.lexsort((idx, d), axis=1)
    return np.take_along_axis(idx, o, axis=1), np.take_along_axis(d, o, axis=1)


def _cg_columns(A, B: np.ndarray, tol: float, maxiter: int) -> np.ndarray:
    """Conjugate gradients on A X = B, each column its own CG (one sparse product per iteration for all)."""
    X = np.zeros_like(B)
    R = B.copy()
    P = R.copy()
    rr = (R * R).sum(axis=0)
    stop = (tol * np.sqrt((B * B).sum(axis=0))) ** 2
    active = rr > stop
    for _ in range(maxiter):
        if not active.any():
            break
        cols = np.flatnonzero(active)
        AP = A @ P[:, cols]
        pAp = (P[:, cols] * AP).sum(axis=0)
        a = rr[cols] / pAp
        X[:, cols] += a * P[:, cols]
        R[:, cols] -= a * AP
        rr_new = (R[:, cols] * R[:, cols]).sum(axis=0)
        P[:, cols] = R[:, cols] + (rr_new / rr[cols]) * P[:, cols]
        rr[cols] = rr_new
        active[cols] = rr_new > stop[cols]
    else:
        if active.any():
            log.warning("re-ranking: conjugate gradients did not reach tol=%g in %d iterations for %d queries",
                        tol, maxiter, int(active.sum()))
    return X


class Reranker:
    """Diffusion (manifold ranking) on the symmetric k-NN graph of a collection.

    Parameters
    ----------
    k : int, default :data:`RERANK_K`
        Neighbours per model in the graph, and neighbours through which a
        query enters it.
    alpha : float in (0, 1), default :data:`RERANK_ALPHA`
        Diffusion parameter α: the weight of the graph against the query's
        own seed (α → 1 follows the manifold further).
    tol : float, default 1e-6
        Relative residual at which conjugate gradients stop.
    maxiter : int, default 1000
        Iteration cap of conjugate gradients.

    Notes
    -----
    *Graph* (Zhou, Weston, Gretton, Bousquet, Schölkopf 2004, "Ranking on
    data manifolds"; Iscen, Tolias, Avrithis, Furon, Chum 2017 for large
    collections).  Each model i links to its k nearest neighbours j with the
    self-tuned Gaussian affinity w_ij = exp(−d_ij² / (σ_i σ_j)), σ_i the
    distance from i to its k-th neighbour (Zelnik-Manor & Perona 2004), so no
    global bandwidth is needed; W is symmetrized by W = max(W, Wᵀ) and
    normalized, S = Δ^{-1/2} W Δ^{-1/2} (Δ the degrees).  Only the k·n
    links are stored (a sparse matrix).

    *Query*.  A query with distances d to the n models seeds the diffusion
    at its k nearest models, y_j = exp(−d_j² / (σ_q σ_j)), σ_q the distance
    to its k-th nearest; for a model of the collection, whose row holds its
    own 0, the seed is the same function of its row (so the model itself and
    its k − 1 nearest).  The ranking scores f solve (I − αS) f = y, the
    fixed point of f ← αSf + y, by conjugate gradients (I − αS is symmetric
    positive definite for 0 < α < 1); no dense inverse is formed.

    *Distances*.  f is turned into a distance-like value r_j = 1 − f_j / max f
    ∈ [0, 1]; models in no graph component the seed reaches (f_j = 0 in exact
    arithmetic) come after all others, in the order of the original
    distances: r_j = 1 + d_j / (max d + tiny).  Smaller is more similar.

    Examples
    --------
    >>> from template_descriptor.retrieval import distance_matrix
    >>> X = np.r_[np.arange(5.0), 10 + np.arange(5.0)][:, None]
    >>> R = Reranker(k=2, alpha=0.9).fit(distance_matrix(X))
    >>> sorted(R.query(np.abs(X[:, 0] - 0.4), top=5)[0].tolist())  # the query's own cluster
    [0, 1, 2, 3, 4]
    """

    def __init__(self, k: int = RERANK_K, alpha: float = RERANK_ALPHA, *, tol: float = 1e-6, maxiter: int = 1000):
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            raise RetrievalError(f"k must be a positive integer, got {k!r}")
        self.k = int(k)
        self.alpha = _check_alpha(alpha)
        if not (np.isfinite(tol) and tol > 0):
            raise RetrievalError(f"tol must be a positive number, got {tol!r}")
        self.tol = float(tol)
        self.maxiter = int(maxiter)
        self.n_: int | None = None

    # -- graph
    def fit(self, D: np.ndarray) -> Reranker:
        """Build the graph of a collection from its (n, n) distance matrix D (row i: from model i)."""
        D = _as_distances(D, "D")
        n = D.shape[0]
        _check_k(self.k, n)
        idx, dist = _knn_rows(D, self.k, exclude_self=True)
        return self.fit_neighbors(idx, dist)

    def fit_neighbors(self, indices: np.ndarray, distances: np.ndarray) -> Reranker:
        """Build the graph from precomputed k nearest neighbours (for collections too big for an (n, n) matrix).

        Parameters
        ----------
        indices : (n, k) int array
            ``indices[i]``: the k nearest models of model i (not i itself), nearest first.
        distances : (n, k) float array
            Their distances, ascending along each row.
        """
        import scipy.sparse as sp
        from scipy.sparse.csgraph import connected_components

        idx = np.asarray(indices)
        dist = _as_distances(distances, "neighbour distances", square=False)
        if idx.shape != dist.shape or idx.ndim != 2:
            raise RetrievalError(f"indices {idx.shape} and distances {dist.shape} must both be (n, k)")
        n, k = idx.shape
        if k != self.k:
            raise RetrievalError(f"got {k} neighbours per model for a Reranker with k = {self.k}")
        _check_k(k, n)
        if not np.issubdtype(idx.dtype, np.integer) or idx.min() < 0 or idx.max() >= n:
            raise RetrievalError(f"neighbour indices must be integers in [0, {n})")
        if (idx == np.arange(n)[:, None]).any():
            raise RetrievalError("a model is listed among its own neighbours; give the k nearest *other* models")
        sigma = dist[:, -1].copy()
        pos = dist[dist > 0]
        tiny = 1e-12 * (float(np.median(pos)) if pos.size else 1.0)
        sigma = np.maximum(sigma, tiny)
        rows = np.repeat(np.arange(n), k)
        cols = idx.ravel()
        w = np.exp(-(dist.ravel() ** 2) / (sigma[rows] * sigma[cols]))
        W = sp.csr_matrix((w, (rows, cols)), shape=(n, n))
        W = W.maximum(W.T).tocsr()
        deg = np.asarray(W.sum(axis=1)).ravel()
        inv = np.where(deg > 0, 1.0 / np.sqrt(np.where(deg > 0, deg, 1.0)), 0.0)
        S = sp.diags(inv) @ W @ sp.diags(inv)
        self.A_ = (sp.identity(n, format="csr") - self.alpha * S).tocsr()
        self.adjacency_ = W
        self.sigma_ = sigma
        self.n_ = n
        self.components_ = connected_components(W, directed=False)[1]
        return self

    def query_local(self, seeds: np.ndarray, distances: np.ndarray, *, nodes: int = LOCAL_NODES
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Diffusion scores of one query on the subgraph around its nearest models, in O(nodes).

        Parameters
        ----------
        seeds : (k,) int
            The query's k nearest models, nearest first (for a model of the collection: itself, then
            its k − 1 nearest), as :meth:`query_distances` takes them from a full row.
        distances : (k,) float
            Their distances.
        nodes : int, default :data:`LOCAL_NODES`
            Size of the subgraph: the models reached first by a breadth-first walk of the graph from
            the seeds.  Outside it the scores are taken as 0 (the diffusion is solved with that
            boundary).  A subgraph that holds the seeds' whole connected components gives the full
            diffusion's scores there.

        Returns
        -------
        models : (p,) int64
            The subgraph's models, p ≤ ``nodes`` (more where the seeds alone exceed it).
        scores : (p,) float64
            Their scores f (the solution of (I − αS) f = y on the subgraph); larger is more similar.
        """
        import scipy.sparse.linalg as sla

        self._fitted()
        seeds = np.asarray(seeds, dtype=np.int64)
        d = np.asarray(distances, dtype=np.float64)
        if seeds.ndim != 1 or seeds.shape != d.shape or seeds.size == 0:
            raise RetrievalError(f"seeds {seeds.shape} and distances {d.shape} must be two equal 1-D arrays")
        sq = max(float(d[-1]), float(self.sigma_.min()))
        y = np.exp(-(d ** 2) / (sq * self.sigma_[seeds]))
        start = seeds[y > 0]
        W = self.adjacency_
        seen = np.zeros(self.n_, dtype=bool)
        seen[seeds] = True
        order = [seeds]
        frontier, total = np.unique(start), seeds.size
        while frontier.size and total < nodes:
            nb = np.unique(W[frontier].indices)
            nb = nb[~seen[nb]]
            if nb.size == 0:
                break
            nb = nb[: max(nodes - total, 0)]
            seen[nb] = True
            order.append(nb)
            total += nb.size
            frontier = nb
        sub = np.concatenate(order)
        rhs = np.zeros(sub.size)
        rhs[: seeds.size] = y
        A = self.A_[sub][:, sub]
        f, info = sla.cg(A, rhs, rtol=self.tol, maxiter=self.maxiter)
        if info > 0:
            log.warning("re-ranking: conjugate gradients stopped at %d iterations before tol=%g", info, self.tol)
        return sub, f

    def _fitted(self) -> int:
        if self.n_ is None:
            raise RetrievalError("the Reranker has no graph yet; call fit(D) (or fit_neighbors) first")
        return self.n_

    # -- seeds and scores
    def _seeds(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Seed vectors (n, m) of query rows Q (m, n), and each query's reachable-model mask (m, n)."""
        n = self.n_
        idx, dist = _knn_rows(Q, self.k, exclude_self=False)
        sq = np.maximum(dist[:, -1], self.sigma_.min())
        w = np.exp(-(dist ** 2) / (sq[:, None] * self.sigma_[idx]))
        m = Q.shape[0]
        Y = np.zeros((n, m))
        Y[idx, np.arange(m)[:, None]] = w
        reach = np.zeros((m, n), dtype=bool)
        comp = self.components_
        for q in range(m):
            reach[q] = np.isin(comp, np.unique(comp[idx[q][w[q] > 0]]))
        return Y, reach

    def _distances(self, F: np.ndarray, Q: np.ndarray, reach: np.ndarray) -> np.ndarray:
        """(m, n) distance-like values from scores F (n, m)."""
        F = F.T
        fmax = np.max(np.where(reach, F, -np.inf), axis=1, keepdims=True)
        fmax = np.where(fmax > 0, fmax, 1.0)
        r = np.clip(1.0 - F / fmax, 0.0, 1.0)
        far = 1.0 + Q / (Q.max(axis=1, keepdims=True) + 1e-300)
        return np.where(reach, r, far)

    def _check_rows(self, d) -> np.ndarray:
        n = self._fitted()
        Q = _as_distances(np.atleast_2d(np.asarray(d, dtype=np.float64)), "query distances", square=False)
        if Q.shape[1] != n:
            raise RetrievalError(f"a query needs one distance per model of the collection ({n}), got {Q.shape[1]}")
        return Q

    def query_distances(self, d_new: np.ndarray) -> np.ndarray:
        """Re-ranked distance-like values of new queries to every model.

        Parameters
        ----------
        d_new : (n,) or (m, n) array_like
            Distances from the query (each row one query) to the n models,
            measured like the collection's D (e.g. a row of :func:`fuse` with
            the collection's ``scales``).

        Returns
        -------
        (n,) or (m, n) ndarray: smaller = more similar, in [0, 2].
        """
        Q = self._check_rows(d_new)
        Y, reach = self._seeds(Q)
        if Q.shape[0] == 1:
            import scipy.sparse.linalg as sla

            f, info = sla.cg(self.A_, Y[:, 0], rtol=self.tol, maxiter=self.maxiter)
            if info > 0:
                log.warning("re-ranking: conjugate gradients stopped at %d iterations before tol=%g", info, self.tol)
            F = f[:, None]
        else:
            F = _cg_columns(self.A_, Y, self.tol, self.maxiter)
        R = self._distances(F, Q, reach)
        return R[0] if np.ndim(d_new) == 1 else R

    def query(self, d_new: np.ndarray, top: int = 100) -> tuple[np.ndarray, np.ndarray]:
        """The re-ranked ``top`` models for one new query (not in the collection).

        Parameters
        ----------
        d_new : (n,) array_like
            The query's distances to the n models.
        top : int, default 100
            How many models to return (at most n).

        Returns
        -------
        indices : (top,) int64
            Models, most similar first (ties by index).
        values : (top,) float64
            Their distance-like values (see :meth:`query_distances`).
        """
        if np.ndim(d_new) != 1:
            raise RetrievalError(f"query takes one query's distances, a 1-D array; got shape {np.shape(d_new)} "
                                 "(use query_distances for several)")
        if isinstance(top, bool) or not isinstance(top, (int, np.integer)) or top < 1:
            raise RetrievalError(f"top must be a positive integer, got {top!r}")
        r = self.query_distances(d_new)
        t = min(int(top), r.size)
        part = np.argpartition(r, t - 1)[:t] if t < r.size else np.arange(r.size)
        order = part[np.lexsort((part, r[part]))]
        return order, r[order]

    def transform(self, D: np.ndarray) -> np.ndarray:
        """Re-ranked (n, n) distance-like matrix of the fitted collection, from its distance matrix D."""
        n = self._fitted()
        D = _as_distances(D, "D")
        if D.shape[0] != n:
            raise RetrievalError(f"D is {D.shape} but the graph was built for {n} models")
        Y, reach = self._seeds(D)
        F = _cg_columns(self.A_, Y, self.tol, self.maxiter)
        R = self._distances(F, D, reach)
        np.fill_diagonal(R, 0.0)
        return R


def rerank(D: np.ndarray, k: int = RERANK_K, alpha: float = RERANK_ALPHA, *, tol: float = 1e-6) -> np.ndarray:
    """Re-rank a collection by diffusion on the symmetric k-NN graph of its distances.

    Parameters
    ----------
    D : (n, n) array_like of float
        Distances between the n models (e.g. :func:`fuse` or
        :func:`distance_matrix`); row q from query q.  Need not be symmetric.
    k : int, default :data:`RERANK_K`
        Neighbours per model, ``1 ≤ k < n``.
    alpha : float in (0, 1), default :data:`RERANK_ALPHA`
        Diffusion parameter.
    tol : float, default 1e-6
        Conjugate-gradient tolerance.

    Returns
    -------
    R : (n, n) ndarray of float64
        Distance-like: smaller = more similar, each row's diagonal entry 0 and
        no entry below it; feed it to :func:`retrieval_stats` like a distance
        matrix.  See :class:`Reranker` for the graph, the seeds and the values.

    Raises
    ------
    RetrievalError
        A non-square matrix, NaN or negative distances, ``k ≥ n``, α outside (0, 1).
    """
    D = _as_distances(D, "D")
    return Reranker(k, alpha, tol=tol).fit(D).transform(D)


def knn_euclidean(X: np.ndarray, k: int, *, block: int = 512, dtype=np.float32) -> tuple[np.ndarray, np.ndarray]:
    """Exact k nearest neighbours of every row of X among the other rows, by blocked matrix products.

    Parameters
    ----------
    X : (n, d) array_like of float
        Descriptors of a collection too large for an (n, n) distance matrix.
    k : int
        Neighbours per row, ``1 ≤ k < n``.
    block : int, default 512
        Rows per block: memory is about ``block · n`` values of ``dtype``.
    dtype : numpy dtype, default float32
        Precision of the products (BLAS ``sgemm`` by default); the returned
        distances of the chosen neighbours are recomputed in float64.

    Returns
    -------
    indices : (n, k) int64
        Row i: the k nearest other rows, nearest first (input of
        :meth:`Reranker.fit_neighbors`).
    distances : (n, k) float64
        Their Euclidean distances.

    Notes
    -----
    ‖x − y‖² = ‖x‖² + ‖y‖² − 2 x·y per block (one ``X_b Xᵀ`` product), then
    ``argpartition``; the float32 expansion only *selects* candidates, so a
    neighbour whose distance differs from the k-th by less than float32
    cancellation (~1e-7 of ‖x‖²) may be swapped with it.
    """
    X = _as_descriptors(X, "X")
    n = X.shape[0]
    k = _check_k(k, n)
    Xc = X - X.mean(axis=0)  # centring keeps ‖x‖² small, so the expansion cancels less
    Xt = np.ascontiguousarray(Xc, dtype=dtype)
    sq = (Xt.astype(np.float64) ** 2).sum(axis=1).astype(dtype)
    idx = np.empty((n, k), dtype=np.int64)
    dist = np.empty((n, k))
    topk = _topk_kernel()
    for start in range(0, n, int(block)):
        stop = min(start + int(block), n)
        G = Xt[start:stop] @ Xt.T
        part = topk(G, sq, start, k)
        d = np.sqrt(((Xc[start:stop, None, :] - Xc[part]) ** 2).sum(axis=2))
        o = np.lexsort((part, d), axis=1)
        idx[start:stop] = np.take_along_axis(part, o, axis=1)
        dist[start:stop] = np.take_along_axis(d, o, axis=1)
    return idx, dist


_TOPK = None


def _topk_kernel():
    """numba kernel: per row of a Gram block, the k columns of smallest ‖x_j‖² − 2 x_i·x_j (not the row itself)."""
    global _TOPK
    if _TOPK is None:
        from numba import njit, prange

        @njit(parallel=True, cache=True)
        def topk(G, sq, offset, k):  # pragma: no cover - compiled
            b, n = G.shape
            out = np.empty((b, k), dtype=np.int64)
            for r in prange(b):
                best = np.full(k, np.inf)
                arg = np.full(k, -1, dtype=np.int64)
                worst = np.inf
                self_col = offset + r
                for j in range(n):
                    if j == self_col:
                        continue
                    v = sq[j] - 2.0 * G[r, j]
                    if v < worst or arg[k - 1] < 0:
                        # insert v, keeping best ascending
                        pos = k - 1
                        while pos > 0 and (best[pos - 1] > v or arg[pos - 1] < 0):
                            best[pos] = best[pos - 1]
                            arg[pos] = arg[pos - 1]
                            pos -= 1
                        best[pos] = v
                        arg[pos] = j
                        worst = best[k - 1]
                out[r] = arg
            return out

        _TOPK = topk
    return _TOPK
