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

Beyond one descriptor (issue 10), the module also

* compares each descriptor family with its own metric (:func:`family_distances`),
* fuses the families' distance matrices with per-query weights (:func:`fuse`,
  :func:`fusion_weights`), and
* re-ranks a collection by diffusion on its k-nearest-neighbour graph
  (:func:`rerank`, :class:`Reranker`, which also takes new queries).
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Mapping, Sequence

import numpy as np

from .errors import RetrievalError

log = logging.getLogger(__name__)

#: The statistics :func:`retrieval_stats` returns, in the paper's order.
STAT_NAMES = ("NN", "FT", "ST", "DCG", "ADR")

#: Default recall levels of :func:`precision_recall`: 0.05, 0.10, ..., 1.00.
RECALL_LEVELS = np.round(np.arange(1, 21) * 0.05, 10)

__all__ = [
    "STAT_NAMES",
    "RECALL_LEVELS",
    "distance_matrix",
    "ranked_lists",
    "query_stats",
    "retrieval_stats",
    "precision_recall",
    "METRICS",
    "family_distances",
    "robust_scale",
    "fusion_weights",
    "fuse",
    "Reranker",
    "rerank",
    "knn_euclidean",
]

#: Metrics :func:`distance_matrix` accepts (scipy.spatial.distance names).
DISTANCE_METRICS = ("euclidean", "cityblock")


# ------------------------------------------------------------------ distances


def _as_descriptors(X, what: str) -> np.ndarray:
    try:
        A = np.asarray(X, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be a numeric (n, d) array ({exc})") from None
    if A.ndim == 1:
        A = A[:, None]
    if A.ndim != 2:
        raise ValueError(f"{what} must be a 2-D array of descriptor rows, got shape {A.shape}")
    if not np.isfinite(A).all():
        bad = np.flatnonzero(~np.isfinite(A).all(axis=1))
        raise ValueError(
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
    metric : {"euclidean", "cityblock"}, default "euclidean"
        ``"cityblock"`` is the L1 distance Σ |x_k − y_k| (D2 histograms,
        see :data:`METRICS`).

    Returns
    -------
    D : (n, m) ndarray of float64
        ``D[i, j] = ‖X[i] - Y[j]‖₂`` (or ‖·‖₁).  For ``Y is None`` the matrix is
        exactly symmetric with an exactly zero diagonal.

    Raises
    ------
    ValueError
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
    from scipy.spatial.distance import cdist, pdist, squareform

    if metric not in DISTANCE_METRICS:
        raise ValueError(f"metric must be one of {', '.join(DISTANCE_METRICS)}, got {metric!r}")
    X = _as_descriptors(X, "X")
    if Y is None:
        if X.shape[0] < 2:
            return np.zeros((X.shape[0], X.shape[0]))
        return squareform(pdist(X, metric))
    Y = _as_descriptors(Y, "Y")
    if X.shape[1] != Y.shape[1]:
        raise ValueError(f"X has {X.shape[1]}-dimensional rows but Y has {Y.shape[1]}-dimensional rows")
    return cdist(X, Y, metric)


# ---------------------------------------------------------------- rankings


def _check_inputs(D, labels) -> tuple[np.ndarray, np.ndarray, list]:
    """Validate ``D`` and ``labels``; return D, integer class codes and the classes in first-seen order."""
    D = np.asarray(D, dtype=np.float64)
    if D.ndim != 2 or D.shape[0] != D.shape[1]:
        raise ValueError(f"D must be a square (n, n) distance matrix for leave-one-out queries, got shape {D.shape}")
    n = D.shape[0]
    if n < 2:
        raise ValueError(f"leave-one-out retrieval needs at least 2 models, got {n}")
    if not np.isfinite(D).all():
        raise ValueError("D holds NaN or infinite distances; recompute the descriptors of the affected models")
    labels = list(labels.tolist() if isinstance(labels, np.ndarray) else labels)
    if len(labels) != n:
        raise ValueError(f"got {len(labels)} labels for a {n} x {n} distance matrix; give one label per model")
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
        raise ValueError("every class has a single member, so no query has a relevant model; check the labels")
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
    ValueError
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
        raise ValueError(f"recall levels must lie in (0, 1], got {levels_arr.tolist()}")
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


# ------------------------------------------------------------------ families

#: The distance each descriptor family is compared with, as its authors recommend:
#: the template descriptor and Shape-DNA (reweighted, see :func:`template_descriptor.peers.shape_dna`)
#: by Euclidean distance, D2 histograms by the L1 distance of the PDFs (Osada et al. 2002).
METRICS: dict[str, str] = {"template": "euclidean", "shape-dna": "euclidean", "d2": "cityblock"}


def family_distances(descriptors: Mapping[str, np.ndarray], metrics: Mapping[str, str] | None = None
                     ) -> dict[str, np.ndarray]:
    """One distance matrix per descriptor family, each with the family's metric.

    Parameters
    ----------
    descriptors : mapping name -> (n, d_f) array_like
        The families' descriptors of the same n models, in the same order
        (e.g. ``{"template": X, "shape-dna": Y, "d2": H}``).
    metrics : mapping name -> metric, optional
        Overrides of :data:`METRICS`; a name in neither is compared by
        Euclidean distance.

    Returns
    -------
    dict name -> (n, n) ndarray
    """
    table = {**METRICS, **(metrics or {})}
    out: dict[str, np.ndarray] = {}
    n = None
    for name, X in descriptors.items():
        D = distance_matrix(X, metric=table.get(name, "euclidean"))
        if n is not None and D.shape[0] != n:
            raise RetrievalError(f"family {name!r} describes {D.shape[0]} models but the first family {n}; "
                                 "give every family the same models in the same order")
        n = D.shape[0]
        out[name] = D
    return out


# -------------------------------------------------------------------- fusion

#: Scale rules of :func:`robust_scale`.
SCALES = ("median", "mean")

#: Per-query separation rules of :func:`fusion_weights`.
WEIGHT_RULES = ("excess", "ratio", "log")

#: Default neighbourhood size of the query-adaptive fusion weights.
FUSION_K = 10


def _as_distances(D, what: str, *, square: bool = True) -> np.ndarray:
    try:
        A = np.asarray(D, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise RetrievalError(f"{what} must be a numeric distance matrix ({exc})") from None
    if A.ndim != 2 or (square and A.shape[0] != A.shape[1]):
        raise RetrievalError(f"{what} must be a {'square (n, n)' if square else '2-D (m, n)'} distance matrix, "
                             f"got shape {A.shape}")
    if not np.isfinite(A).all():
        i, j = np.argwhere(~np.isfinite(A))[0]
        raise RetrievalError(f"{what} holds NaN or infinite distances (first at [{i}, {j}]); "
                             "recompute the descriptors of the affected models or drop them")
    if (A < 0).any():
        raise RetrievalError(f"{what} holds negative distances (min {A.min():g}); give distances, not similarities")
    return A


def _off_diagonal(D: np.ndarray) -> np.ndarray:
    n, m = D.shape
    if n != m:
        return D.ravel()
    return D[~np.eye(n, dtype=bool)]


def robust_scale(D: np.ndarray, rule: str = "median") -> float:
    """A robust scale of a distance matrix: the median (or mean) of its off-diagonal entries.

    Parameters
    ----------
    D : (n, n) array_like of float
        A distance matrix (the diagonal, a model's distance to itself, is left out).
        A rectangular (m, n) block is read as distances from m queries to n
        models, all entries counted.
    rule : {"median", "mean"}, default "median"

    Returns
    -------
    float
        Positive scale; dividing by it makes families with different units
        (eigenvalues, harmonic coefficients, histogram fractions) comparable.

    Raises
    ------
    RetrievalError
        If every off-diagonal distance is zero (the scale would be 0).
    """
    D = _as_distances(D, "D", square=False)
    if rule not in SCALES:
        raise RetrievalError(f"scale rule must be one of {', '.join(SCALES)}, got {rule!r}")
    off = _off_diagonal(D)
    if off.size == 0:
        raise RetrievalError("a distance matrix of one model has no off-diagonal entries to take a scale from")
    s = float(np.median(off) if rule == "median" else off.mean())
    if not s > 0:
        s = float(off.max())  # more than half the distances are 0: fall back to the largest
    if not s > 0:
        raise RetrievalError("every distance is zero, so the matrix has no scale; are all models identical?")
    return s


def _stack(distances, square: bool) -> tuple[list[str], list[np.ndarray]]:
    if isinstance(distances, Mapping):
        names, mats = list(distances), list(distances.values())
    else:
        mats = list(distances) if not isinstance(distances, np.ndarray) or distances.ndim == 3 else [distances]
        names = [f"family {i}" for i in range(len(mats))]
    if not mats:
        raise RetrievalError("give at least one distance matrix to fuse")
    out = [_as_distances(D, names[i] if isinstance(distances, Mapping) else f"distance matrix {i}",
                         square=square) for i, D in enumerate(mats)]
    shape = out[0].shape
    for name, D in zip(names, out):
        if D.shape != shape:
            raise RetrievalError(f"the distance matrices differ in shape: {names[0]} is {shape}, {name} is {D.shape}; "
                                 "fuse matrices of the same models in the same order")
    return names, out


def _separation(Dn: np.ndarray, k: int, rule: str, square: bool) -> np.ndarray:
    """Per row: how far the k nearest stand out, median / mean(k nearest), mapped by ``rule``."""
    n, m = Dn.shape
    A = Dn.copy()
    if square:
        np.fill_diagonal(A, np.inf)
        m_eff = m - 1
    else:
        m_eff = m
    kk = min(k, m_eff)
    near = np.partition(A, kk - 1, axis=1)[:, :kk].mean(axis=1)
    if square:
        np.fill_diagonal(A, np.nan)
        med = np.nanmedian(A, axis=1)
    else:
        med = np.median(A, axis=1)
    ratio = med / np.maximum(near, 1e-12 * np.maximum(med, 1e-300))
    ratio = np.minimum(ratio, 1e12)
    if rule == "ratio":
        return ratio
    if rule == "log":
        return np.log(np.maximum(ratio, 1.0))
    return np.maximum(ratio - 1.0, 0.0)


def _check_k(k, n: int, what: str = "k") -> int:
    try:
        kk = int(k)
    except (TypeError, ValueError):
        raise RetrievalError(f"{what} must be a positive integer, got {k!r}") from None
    if kk != k or kk < 1:
        raise RetrievalError(f"{what} must be a positive integer, got {k!r}")
    if kk >= n:
        raise RetrievalError(f"{what} = {kk} neighbours need at least {kk + 1} models, got {n}; use a smaller {what}")
    return kk


def fusion_weights(
    distances: Mapping[str, np.ndarray] | Sequence[np.ndarray],
    *,
    k: int = FUSION_K,
    scale: str = "median",
    rule: str = "excess",
    scales: Sequence[float] | None = None,
) -> np.ndarray:
    """Unsupervised query-adaptive weights of the families, one row per query.

    Parameters
    ----------
    distances : mapping name -> (n, n) array, or sequence of them
        One distance matrix D_f per family f over the same n models; or, with
        ``scales`` given, (m, n) blocks of distances from m new queries to the
        n models of a collection.
    k : int, default :data:`FUSION_K` = 10
        How many nearest neighbours of a query define its "neighbourhood".
    scale : {"median", "mean"}, default "median"
        :func:`robust_scale` rule used to bring the families to one unit.
    rule : {"excess", "ratio", "log"}, default "excess"
        How the separation r_f(q) maps to an unnormalized weight (see Notes).
    scales : sequence of float, optional
        The families' scales s_f (default: ``robust_scale(D_f, scale)``); give
        the collection's scales when the rows are new queries.

    Returns
    -------
    w : (n, n_families) ndarray of float64
        ``w[q, f] ≥ 0``, each row sums to 1.

    Notes
    -----
    For query q and family f, with the scaled distances d = D_f[q, j] / s_f to
    the other models j ≠ q,

        r_f(q) = median_j d / mean(d of the k nearest j),

    how many times farther the typical model lies than q's k nearest
    neighbours.  A family in which q's nearest neighbours stand out sharply
    from the rest of the collection (an "L-shaped" sorted distance curve) is
    informative for q; a flat curve means the family cannot tell q's
    neighbours from the crowd.  This is the distance form of the
    query-adaptive late fusion of Zheng, Wang, Tian, He, Liu, Tian (CVPR
    2015), who weigh each feature per query by the inverse area under its
    normalized score curve.  The unnormalized weight is
    ``"excess"``: max(r − 1, 0) (default), ``"ratio"``: r, or
    ``"log"``: log r; the weights of q are then divided by their sum (equal
    weights where every family has r ≤ 1).  No label is used.
    """
    if rule not in WEIGHT_RULES:
        raise RetrievalError(f"weight rule must be one of {', '.join(WEIGHT_RULES)}, got {rule!r}")
    square = scales is None
    names, mats = _stack(distances, square=square)
    n_models = mats[0].shape[1]
    kk = _check_k(k, n_models if not square else n_models, "k")
    if scales is None:
        scales = [robust_scale(D, scale) for D in mats]
    elif len(scales) != len(mats):
        raise RetrievalError(f"got {len(scales)} scales for {len(mats)} families")
    sep = np.stack([_separation(D / float(s), kk, rule, square) for D, s in zip(mats, scales)], axis=1)
    total = sep.sum(axis=1, keepdims=True)
    flat = ~(total[:, 0] > 0)
    w = np.where(total > 0, sep / np.where(total > 0, total, 1.0), 0.0)
    w[flat] = 1.0 / len(mats)
    return w


def fuse(
    distances: Mapping[str, np.ndarray] | Sequence[np.ndarray],
    weights: Sequence[float] | np.ndarray | None = None,
    *,
    k: int = FUSION_K,
    scale: str = "median",
    rule: str = "excess",
    scales: Sequence[float] | None = None,
) -> np.ndarray:
    """Late fusion of several families' distance matrices into one.

    Parameters
    ----------
    distances : mapping name -> (n, n) array, or sequence of them
        One distance matrix D_f per family, the same n models in the same
        order (e.g. :func:`family_distances`).  With ``scales``, (m, n) blocks
        from m new queries to the n models of a collection.
    weights : None, sequence of n_families floats, or (n, n_families) array
        None (default): per-query adaptive weights from :func:`fusion_weights`
        (unsupervised).  A sequence: the same fixed weights for every query
        (e.g. ``[1, 1]`` for an equal-weight sum).  An array: given per-query
        weights.  Weights must be non-negative and not all zero.
    k, scale, rule, scales
        See :func:`fusion_weights`.

    Returns
    -------
    D : (n, n) ndarray of float64
        ``D[q, j] = Σ_f w_f(q) · D_f[q, j] / s_f``, with s_f the robust scale
        (:func:`robust_scale`, the median of D_f's off-diagonal entries by
        default).  With adaptive weights row q uses q's own weights, so the
        matrix is in general not symmetric; its diagonal is Σ_f w_f(q) D_f[q, q]
        (0 for distance matrices).

    Raises
    ------
    RetrievalError
        Mismatched shapes, NaN or negative distances, bad weights.

    Examples
    --------
    >>> A = np.array([[0, 1, 4], [1, 0, 4], [4, 4, 0]], float)
    >>> B = np.array([[0, 2, 2], [2, 0, 2], [2, 2, 0]], float)
    >>> fuse([A, B], weights=[1, 1], k=1).round(2).tolist()
    [[0.0, 1.25, 2.0], [1.25, 0.0, 2.0], [2.0, 2.0, 0.0]]
    """
    square = scales is None
    names, mats = _stack(distances, square=square)
    if scales is None:
        scales = [robust_scale(D, scale) for D in mats]
    elif len(scales) != len(mats):
        raise RetrievalError(f"got {len(scales)} scales for {len(mats)} families")
    n_q = mats[0].shape[0]
    if weights is None:
        W = fusion_weights(mats, k=k, scale=scale, rule=rule, scales=None if square else scales)
    else:
        W = np.asarray(weights, dtype=np.float64)
        if W.ndim == 1:
            if W.shape[0] != len(mats):
                raise RetrievalError(f"got {W.shape[0]} weights for {len(mats)} families ({', '.join(names)})")
            W = np.broadcast_to(W, (n_q, len(mats)))
        elif W.shape != (n_q, len(mats)):
            raise RetrievalError(f"per-query weights must have shape {(n_q, len(mats))}, got {W.shape}")
        if not np.isfinite(W).all() or (W < 0).any() or not (W.sum(axis=1) > 0).all():
            raise RetrievalError("weights must be finite, non-negative and not all zero for any query")
    out = np.zeros(mats[0].shape)
    for f, (D, s) in enumerate(zip(mats, scales)):
        out += W[:, f:f + 1] * (D / float(s))
    return out


# ---------------------------------------------------------------- re-ranking

#: Defaults of :func:`rerank` / :class:`Reranker`: chosen by 2-fold cross-validation over the Watertight classes
#: (scripts/fusion_study.py, results/fusion_study.md).
RERANK_K = 5
RERANK_ALPHA = 0.9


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
        self.sigma_ = sigma
        self.n_ = n
        self.components_ = connected_components(W, directed=False)[1]
        return self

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
