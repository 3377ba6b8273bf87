"""Retrieval: distance matrices, leave-one-out statistics and precision–recall.

The paper (§3) compares descriptors FV(S) by Euclidean distance and scores a
benchmark with "leave-one-out" queries: every model is queried against all the
*other* models, and the ranked lists give five statistics, nearest neighbour
(NN), first tier (FT), second tier (ST), discounted cumulative gain (DCG) and
average dynamic recall (ADR).  This module computes them from any square
distance matrix ``D`` and the models' class labels.

Definitions (one query q of class K, ranked list of the n - 1 other models,
``rel_i = 1`` when the model at rank i belongs to K, ``C = |K| - 1``):

* NN  = rel_1 (precision at rank 1);
* FT  = (Σ_{i ≤ C} rel_i) / C (recall in the first C);
* ST  = (Σ_{i ≤ 2C} rel_i) / C (recall in the first 2C);
* DCG = (rel_1 + Σ_{i=2}^{n-1} rel_i / log2 i) / (1 + Σ_{i=2}^{C} 1 / log2 i),
  i.e. the discounted gain of the whole list over that of the ideal list;
* ADR = (1/C) Σ_{i=1}^{C} R_i / i, with R_i = Σ_{j ≤ i} rel_j (relevant
  among the first i; Giorgi, Biasotti, Paraboschi 2007).

Every statistic is reported in percent and averaged over queries (each query
weighs the same; per-class values average a class's queries).

*Ties* are broken by database order: among models at equal distance from the
query, the one that comes first in ``D``'s row order ranks first (a stable
sort).  The query itself is removed from its list before ranking, even when
another model lies at distance 0.

*Single-member classes*: a query whose class has no other member (C = 0) has
no relevant model, so FT, ST, DCG and ADR are 0/0.  Such queries are left out
of every average (with a :class:`RuntimeWarning`); the model still takes part
as a non-relevant item in the other queries' lists, and its class's
per-class entry holds NaN.

"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Sequence

import numpy as np

from ..errors import RetrievalError

log = logging.getLogger(__name__)

#: The statistics :func:`retrieval_stats` returns, in the paper's order.
STAT_NAMES = ("NN", "FT", "ST", "DCG", "ADR")

#: Default recall levels of :func:`precision_recall`: 0.05, 0.10, ..., 1.00.
RECALL_LEVELS = np.round(np.arange(1, 21) * 0.05, 10)

__all__ = [
    "STAT_NAMES",
    "RECALL_LEVELS",
    "DISTANCE_METRICS",
    "metric_orbit",
    "distance_matrix",
    "ranked_lists",
    "query_stats",
    "retrieval_stats",
    "precision_recall",
]

#: Metrics :func:`distance_matrix` accepts: scipy.spatial.distance's ``"euclidean"`` and ``"cityblock"`` (L1), and
#: ``"cityblock-axes"``, the L1 distance minimised over the six orderings of the principal axes of a views block
#: (:func:`template_descriptor.views.symmetry_columns`): min_G Σ |x_G(k) − y_k|.
DISTANCE_METRICS = ("euclidean", "cityblock", "cityblock-axes")


def metric_orbit(metric: str, dim: int) -> tuple[str, np.ndarray | None]:
    """A metric as (the plain metric it minimises, the (g, dim) column permutations it minimises over, or None).

    ``"cityblock-axes"`` is ``("cityblock", views.symmetry_columns())``; the other metrics have no orbit.
    """
    if metric != "cityblock-axes":
        return metric, None
    from ..views import symmetry_columns, width

    if dim != width():
        raise RetrievalError(f"metric 'cityblock-axes' compares views blocks of {width()} values, got rows of {dim}")
    return "cityblock", symmetry_columns()


def _orbit_cdist(X: np.ndarray, Y: np.ndarray, metric: str) -> np.ndarray:
    """(n, m) distances of ``metric`` between the rows of X and Y (:func:`metric_orbit` minimised)."""
    from scipy.spatial.distance import cdist

    base, cols = metric_orbit(metric, X.shape[1])
    if cols is None:
        return cdist(X, Y, base)
    D = cdist(X, Y, base)  # the identity first
    for c in cols[1:]:
        np.minimum(D, cdist(X[:, c], Y, base), out=D)
    return D


# ------------------------------------------------------------------ distances


def _as_descriptors(X, what: str) -> np.ndarray:
    try:
        A = np.asarray(X, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise RetrievalError(f"{what} must be a numeric (n, d) array ({exc})") from None
    if A.ndim == 1:
        A = A[:, None]
    if A.ndim != 2:
        raise RetrievalError(f"{what} must be a 2-D array of descriptor rows, got shape {A.shape}")
    if not np.isfinite(A).all():
        bad = np.flatnonzero(~np.isfinite(A).all(axis=1))
        raise RetrievalError(
            f"{what}: {bad.size} descriptor rows hold NaN or infinite values (first: row {int(bad[0])}); "
            "recompute or drop those models"
        )
    return A


def distance_matrix(X: np.ndarray, Y: np.ndarray | None = None, metric: str = "euclidean") -> np.ndarray:
    """Euclidean (or L1) distances between descriptor rows.

    Parameters
    ----------
    X : (n, d) array_like of float
        One descriptor FV(S) per row (a 1-D array is read as n scalars).
    Y : (m, d) array_like of float, optional
        A second set of rows; when omitted, ``Y = X``.
    metric : {"euclidean", "cityblock", "cityblock-axes"}, default "euclidean"
        ``"cityblock"`` is the L1 distance Σ |x_k − y_k| (D2 histograms,
        see :data:`METRICS`); ``"cityblock-axes"`` the L1 distance minimised over the orderings of a views block's
        principal axes (:data:`DISTANCE_METRICS`).

    Returns
    -------
    D : (n, m) ndarray of float64
        ``D[i, j] = ‖X[i] - Y[j]‖₂`` (or ‖·‖₁).  For ``Y is None`` the matrix is
        exactly symmetric with an exactly zero diagonal.

    Raises
    ------
    RetrievalError
        If the rows hold NaN/inf or the two sets differ in dimension.

    Notes
    -----
    Each entry is computed from the differences (``scipy.spatial.distance``),
    not from the Gram expansion ‖x‖² + ‖y‖² − 2 x·y, which loses the small
    distances between near-duplicate descriptors to cancellation.

    Examples
    --------
    >>> distance_matrix([[0.0, 0.0], [3.0, 4.0]])
    array([[0., 5.],
           [5., 0.]])
    """
    from scipy.spatial.distance import pdist, squareform

    if metric not in DISTANCE_METRICS:
        raise RetrievalError(f"metric must be one of {', '.join(DISTANCE_METRICS)}, got {metric!r}")
    X = _as_descriptors(X, "X")
    if Y is None:
        if X.shape[0] < 2:
            return np.zeros((X.shape[0], X.shape[0]))
        if metric_orbit(metric, X.shape[1])[1] is not None:
            D = _orbit_cdist(X, X, metric)
            D = np.minimum(D, D.T)  # symmetric up to rounding already (the orderings are a group); exactly now
            np.fill_diagonal(D, 0.0)
            return D
        return squareform(pdist(X, metric))
    Y = _as_descriptors(Y, "Y")
    if X.shape[1] != Y.shape[1]:
        raise RetrievalError(f"X has {X.shape[1]}-dimensional rows but Y has {Y.shape[1]}-dimensional rows")
    return _orbit_cdist(X, Y, metric)


# ---------------------------------------------------------------- rankings


def _check_inputs(D, labels) -> tuple[np.ndarray, np.ndarray, list]:
    """Validate ``D`` and ``labels``; return D, integer class codes and the classes in first-seen order."""
    D = np.asarray(D, dtype=np.float64)
    if D.ndim != 2 or D.shape[0] != D.shape[1]:
        raise RetrievalError("D must be a square (n, n) distance matrix for leave-one-out queries, "
                             f"got shape {D.shape}")
    n = D.shape[0]
    if n < 2:
        raise RetrievalError(f"leave-one-out retrieval needs at least 2 models, got {n}")
    if not np.isfinite(D).all():
        raise RetrievalError("D holds NaN or infinite distances; recompute the descriptors of the affected models")
    labels = list(labels.tolist() if isinstance(labels, np.ndarray) else labels)
    if len(labels) != n:
        raise RetrievalError(f"got {len(labels)} labels for a {n} x {n} distance matrix; give one label per model")
    classes: dict = {}
    codes = np.empty(n, dtype=np.int64)
    for i, lab in enumerate(labels):
        codes[i] = classes.setdefault(lab, len(classes))
    return D, codes, list(classes)


def ranked_lists(D: np.ndarray) -> np.ndarray:
    """Leave-one-out ranked lists.

    Parameters
    ----------
    D : (n, n) array_like of float
        Distances, row q from query q to every model.

    Returns
    -------
    order : (n, n - 1) ndarray of int64
        ``order[q]`` lists the models other than q from nearest to farthest;
        ties keep database order (stable sort).
    """
    D = np.asarray(D, dtype=np.float64)
    n = D.shape[0]
    off = ~np.eye(n, dtype=bool)
    others = np.broadcast_to(np.arange(n), (n, n))[off].reshape(n, n - 1)
    d_others = D[off].reshape(n, n - 1)
    pos = np.argsort(d_others, axis=1, kind="stable")
    return np.take_along_axis(others, pos, axis=1)


def _relevance(D, labels) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
    D, codes, classes = _check_inputs(D, labels)
    order = ranked_lists(D)
    rel = codes[order] == codes[:, None]  # (n, n-1) bool
    C = np.bincount(codes)[codes] - 1  # (n,)
    return rel, C, codes, classes


def query_stats(D: np.ndarray, labels: Sequence) -> dict[str, np.ndarray]:
    """Per-query leave-one-out statistics (fractions in [0, 1], not percent).

    Parameters
    ----------
    D : (n, n) array_like of float
        Square distance matrix between the models (e.g. :func:`distance_matrix`).
    labels : sequence of length n
        Class of each model (strings, ints, any hashable).

    Returns
    -------
    dict
        ``"NN"``, ``"FT"``, ``"ST"``, ``"DCG"``, ``"ADR"``: (n,) float64 arrays,
        NaN for queries whose class has a single member; ``"C"``: (n,) int,
        the number of relevant models per query.

    Notes
    -----
    See the module docstring for the definitions and the tie rule.
    """
    return _query_stats(D, labels)[0]


def _query_stats(D, labels) -> tuple[dict[str, np.ndarray], np.ndarray, list]:
    rel, C, codes, classes = _relevance(D, labels)
    n, L = rel.shape
    valid = C > 0
    Cs = np.maximum(C, 1)
    ranks = np.arange(1, L + 1)
    hits = np.cumsum(rel, axis=1)  # R_i
    idx_C = np.minimum(Cs, L) - 1
    idx_2C = np.minimum(2 * Cs, L) - 1
    rows = np.arange(n)
    nn = rel[:, 0].astype(np.float64)
    ft = hits[rows, idx_C] / Cs
    st = hits[rows, idx_2C] / Cs
    discount = np.ones(L)
    discount[1:] = 1.0 / np.log2(ranks[1:])
    dcg_ideal = np.cumsum(discount)[idx_C]
    dcg = (rel * discount).sum(axis=1) / dcg_ideal
    within = ranks[None, :] <= Cs[:, None]
    adr = np.where(within, hits / ranks, 0.0).sum(axis=1) / Cs
    out = {"NN": nn, "FT": ft, "ST": st, "DCG": dcg, "ADR": adr}
    for key in STAT_NAMES:
        out[key] = np.where(valid, out[key], np.nan)
    out["C"] = C
    return out, codes, classes


def _warn_singletons(C: np.ndarray, codes: np.ndarray, classes: list) -> np.ndarray:
    valid = C > 0
    if not valid.all():
        lone = sorted({str(classes[c]) for c in codes[~valid]})
        msg = (
            f"{int((~valid).sum())} queries belong to single-member classes ({', '.join(lone[:5])}"
            f"{', ...' if len(lone) > 5 else ''}) and have no relevant model; they are left out of the averages"
        )
        log.warning(msg)
        warnings.warn(msg, RuntimeWarning, stacklevel=3)
    if not valid.any():
        raise RetrievalError("every class has a single member, so no query has a relevant model; check the labels")
    return valid


def retrieval_stats(D: np.ndarray, labels: Sequence, *, per_class: bool = False) -> dict:
    """NN, FT, ST, DCG and ADR in percent over leave-one-out queries.

    Parameters
    ----------
    D : (n, n) array_like of float
        Square distance matrix between the n models, e.g.
        ``distance_matrix(descriptors)``; only the ordering of each row matters.
    labels : sequence of length n
        Class of each model (strings or ints).
    per_class : bool, default False
        Also return ``"per_class"``: class -> {NN, FT, ST, DCG, ADR}, the
        averages over the queries of that class, classes in order of first
        appearance in ``labels``.

    Returns
    -------
    dict
        ``{"NN": float, "FT": float, "ST": float, "DCG": float, "ADR": float}``
        in percent (0–100), averaged over all queries with equal weight, plus
        ``"per_class"`` when asked.

    Raises
    ------
    RetrievalError
        For a non-square or non-finite ``D``, a wrong number of labels, or labels
        in which every class has a single member.

    Warns
    -----
    RuntimeWarning
        When some classes have a single member: their queries are left out of
        the averages (their per-class entries are NaN).

    Notes
    -----
    Definitions, the tie rule (database order) and the single-member rule are
    in the module docstring.  With C = |K| − 1, a perfect ranking scores 100 on
    every statistic; NN, FT, ST, DCG are those of the Princeton Shape Benchmark
    (Shilane et al. 2004), with the whole ranked list in DCG.

    Examples
    --------
    >>> X = [[0.0], [0.1], [5.0], [5.2]]
    >>> s = retrieval_stats(distance_matrix(X), ["a", "a", "b", "b"])
    >>> [round(s[k], 1) for k in STAT_NAMES]
    [100.0, 100.0, 100.0, 100.0, 100.0]
    """
    q, codes, classes = _query_stats(D, labels)
    valid = _warn_singletons(q["C"], codes, classes)
    out: dict = {k: float(100.0 * q[k][valid].mean()) for k in STAT_NAMES}
    if per_class:
        table = {}
        for c, name in enumerate(classes):
            members = (codes == c) & valid
            if members.any():
                table[name] = {k: float(100.0 * q[k][members].mean()) for k in STAT_NAMES}
            else:
                table[name] = {k: float("nan") for k in STAT_NAMES}
        out["per_class"] = table
    return out


# ---------------------------------------------------------- precision–recall


def precision_recall(
    D: np.ndarray, labels: Sequence, levels: Sequence[float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Interpolated precision at fixed recall levels, averaged over leave-one-out queries.

    Parameters
    ----------
    D : (n, n) array_like of float
        Square distance matrix.
    labels : sequence of length n
        Class of each model.
    levels : sequence of float in (0, 1], optional
        Recall levels; default :data:`RECALL_LEVELS` = 0.05, 0.10, ..., 1.00.

    Returns
    -------
    recall : (k,) ndarray of float64
        The recall levels.
    precision : (k,) ndarray of float64
        Mean over queries (fractions in [0, 1]) of the interpolated precision
        P(r) = max { j / rank_j : j / C ≥ r }, where rank_j is the rank of the
        j-th relevant model in the query's list and C the class size − 1
        (the usual "max precision at any recall ≥ r" interpolation, which
        makes each curve non-increasing).

    Notes
    -----
    Queries of single-member classes are left out, as in
    :func:`retrieval_stats` (with a warning).  Ties rank by database order.

    Examples
    --------
    >>> X = [[0.0], [0.1], [5.0], [5.2]]
    >>> r, p = precision_recall(distance_matrix(X), [0, 0, 1, 1], levels=[0.5, 1.0])
    >>> p.tolist()
    [1.0, 1.0]
    """
    levels_arr = RECALL_LEVELS.copy() if levels is None else np.asarray(levels, dtype=np.float64).ravel()
    if levels_arr.size == 0 or np.any(levels_arr <= 0) or np.any(levels_arr > 1):
        raise RetrievalError(f"recall levels must lie in (0, 1], got {levels_arr.tolist()}")
    rel, C, codes, classes = _relevance(D, labels)
    valid = _warn_singletons(C, codes, classes)
    L = rel.shape[1]
    ranks = np.arange(1, L + 1)
    total = np.zeros(levels_arr.size)
    for q in np.flatnonzero(valid):
        rank_j = ranks[rel[q]]  # ranks of the relevant models, (C,)
        prec_j = np.arange(1, rank_j.size + 1) / rank_j
        interp = np.maximum.accumulate(prec_j[::-1])[::-1]  # max over j' >= j
        # smallest j with j / C >= r  ->  j = ceil(r C), with a guard for r C = integer + 1e-16
        j = np.ceil(levels_arr * C[q] - 1e-9).astype(np.int64)
        j = np.clip(j, 1, C[q])
        total += interp[j - 1]
    return levels_arr, total / valid.sum()
