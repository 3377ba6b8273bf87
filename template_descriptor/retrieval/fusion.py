"""Fusion of descriptor families: each family's own metric, robust scales, query-adaptive weights.

Each family is compared as its authors recommend (:data:`METRICS`), each distance matrix is divided by a
robust scale of its off-diagonal entries, and the families are summed with per-query weights that measure,
without labels, how sharply a query's nearest neighbours stand out from the rest of its distances (in the
spirit of Zheng et al., CVPR 2015, "Query-adaptive late fusion").
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence

import numpy as np

from ..errors import RetrievalError
from ..families import metrics
from .stats import distance_matrix

log = logging.getLogger(__name__)


# ------------------------------------------------------------------ families

#: The distance each descriptor family is compared with, as its authors recommend, by family name: the ``metric``
#: of its row in :data:`template_descriptor.families.FAMILIES`.  The template descriptor and Shape-DNA (reweighted,
#: see :func:`template_descriptor.peers.shape_dna`) by Euclidean distance, D2 histograms by the L1 distance of the
#: PDFs (Osada et al. 2002), the sphere energies (:mod:`template_descriptor.invariant`) by L1, which retrieved best
#: of L1 and L2 (results/templates.md), and the view spectra (:mod:`template_descriptor.views`) by L1, which
#: retrieved better than L2, minimised over the orderings of the principal axes, which retrieved better than the
#: plain L1 on both held-out class halves (results/views.md).
METRICS: dict[str, str] = metrics()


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


#: Each family's fixed weight in the default fusion of a collection (before the coherence prior): fitted over the
#: collections of results/fusion_collections.md (``scripts/fusion_collections.py``), where the fixed weights
#: retrieved better than the query-adaptive ones with the views family among them.  A family not named here gets
#: :data:`OTHER_FAMILY_WEIGHT`.
FAMILY_WEIGHTS: dict[str, float] = {"template": 0.1, "shape-dna": 0.2, "d2": 0.1, "views": 0.6}
#: The fixed weight of a family :data:`FAMILY_WEIGHTS` does not name (the energy family, a user's own).
OTHER_FAMILY_WEIGHT = 0.25
#: The weights of a point-cloud query (a scan: its families come from points), in place of :data:`FAMILY_WEIGHTS`
#: for its families: the views of a scan's splats and its D2 weigh alike.  Chosen on Watertight's scans and
#: checked on shapedb-dev's (results/point_queries.md, ``scripts/point_queries.py``): a scan's own model is
#: found first more often than with the meshes' weights (views 6 : D2 1), at the same class first.
POINT_FAMILY_WEIGHTS: dict[str, float] = {"views": 0.5, "d2": 0.5}
#: Where the collection has its models' clouds (``search.Retriever.set_clouds``), a scan is ranked by the
#: collection's own weights over its families, and the model it is a scan of (ranked first) is its nearest cloud by
#: these weights: D2 of point pairs tells one object's cloud from another's best, the views its class.  Of views : D2
#: at 0.5 : 0.5, 0.2 : 0.8 and 0 : 1, 0.2 : 0.8 found the own model first most often on the scans of both
#: Watertight and shapedb-dev (results/point_queries.md, scripts/point_queries.py).
POINT_NEAREST_WEIGHTS: dict[str, float] = {"views": 0.2, "d2": 0.8}


def point_family_weights(families: Sequence[str], *, nearest: bool = False) -> np.ndarray:
    """The fixed weights of a point-cloud query over ``families``: :data:`POINT_FAMILY_WEIGHTS` (``nearest``:
    :data:`POINT_NEAREST_WEIGHTS`) where it names the family, :data:`FAMILY_WEIGHTS` otherwise, summing to 1."""
    table = POINT_NEAREST_WEIGHTS if nearest else POINT_FAMILY_WEIGHTS
    return family_weights(families, {f: table[f] for f in families if f in table})


def family_weights(families: Sequence[str], weights: Mapping[str, float] | Sequence[float] | None = None
                   ) -> np.ndarray:
    """The fixed weights w_f of some families, summing to 1.

    Parameters
    ----------
    families : sequence of str
    weights : mapping name -> weight, or sequence of one weight per family, optional
        Default :data:`FAMILY_WEIGHTS` (:data:`OTHER_FAMILY_WEIGHT` for a family it does not name).  A mapping
        may leave families out (they get the default).

    Returns
    -------
    (F,) ndarray of float64, non-negative, summing to 1

    Examples
    --------
    >>> family_weights(["template", "shape-dna", "d2"]).round(3).tolist()
    [0.25, 0.5, 0.25]
    >>> family_weights(["views", "d2"], {"views": 3, "d2": 1}).tolist()
    [0.75, 0.25]
    """
    names = list(families)
    if weights is None or isinstance(weights, Mapping):
        given = dict(weights or {})
        unknown = sorted(set(given) - set(names))
        if unknown:
            raise RetrievalError(f"weights given for {', '.join(map(repr, unknown))}, which is not among the "
                                 f"families ({', '.join(names)})")
        w = [given.get(f, FAMILY_WEIGHTS.get(f, OTHER_FAMILY_WEIGHT)) if weights is not None
             else FAMILY_WEIGHTS.get(f, OTHER_FAMILY_WEIGHT) for f in names]
    else:
        w = list(weights)
        if len(w) != len(names):
            raise RetrievalError(f"got {len(w)} weights for {len(names)} families ({', '.join(names)})")
    try:
        a = np.asarray(w, dtype=np.float64)
    except (TypeError, ValueError):
        raise RetrievalError(f"family weights must be numbers, got {w!r}") from None
    if not np.isfinite(a).all() or (a < 0).any() or not a.sum() > 0:
        raise RetrievalError(f"family weights must be finite, non-negative and not all zero, got {a.tolist()}")
    return a / a.sum()


# -------------------------------------------------------------------- fusion

#: Scale rules of :func:`robust_scale`.
SCALES = ("median", "mean")

#: Per-query separation rules of :func:`fusion_weights`.
WEIGHT_RULES = ("excess", "ratio", "log")

#: Default neighbourhood size of the query-adaptive fusion weights.
FUSION_K = 10

#: Neighbourhood of a family's coherence (:func:`coherence`).
COHERENCE_K = 5
#: A family whose coherence is below this fraction of the most coherent family's is discounted...
PRIOR_RATIO = 0.8
#: ...by (its fraction / PRIOR_RATIO) to this power (:func:`coherence_prior`; 32 since the fixed weights: with them
#: 16 let the extrinsic families cost the shared-pose collection 1.5 FT; 64 since the views are compared over the
#: orderings of their axes: with that stronger family 32 let it cost shared-pose 1.5 NN and 0.6 FT, and 64 moves no
#: other collection measured, results/fusion_collections.md).
PRIOR_POWER = 64


def coherence(D: np.ndarray, k: int = COHERENCE_K) -> float:
    """How consistent a family's neighbourhoods are: the mean fraction of a model's k nearest that each of them
    has among its own k nearest (shared nearest neighbours), over the models of a distance matrix.

    Parameters
    ----------
    D : (n, n) array
        One family's distances between the models of a collection (its diagonal is ignored).
    k : int, default :data:`COHERENCE_K`

    Returns
    -------
    float in [0, 1)
        (k − 1) / k when the k-NN lists fall into cliques of k + 1 models (every neighbour of q has q's
        other neighbours as its own, as a family that finds tight groups does); about k / n for a family
        of noise.  No label is used.

    Examples
    --------
    >>> D = np.array([[0, 1, 1, 9, 9, 9], [1, 0, 1, 9, 9, 9], [1, 1, 0, 9, 9, 9],
    ...               [9, 9, 9, 0, 1, 1], [9, 9, 9, 1, 0, 1], [9, 9, 9, 1, 1, 0]], float)
    >>> coherence(D, k=2)
    0.5
    """
    A = np.array(D, dtype=np.float64)
    k = _check_k(k, A.shape[0], "k")
    np.fill_diagonal(A, np.inf)
    return coherence_of_neighbours(np.argsort(A, axis=1, kind="stable")[:, :k])


def coherence_of_neighbours(N: np.ndarray) -> float:
    """:func:`coherence` from the k-NN lists ``N`` (n, k) of the models (indices into the same n, self left out)."""
    N = np.asarray(N, dtype=np.int64)
    NN = N[N]  # (n, k, k): the lists of q's neighbours
    shared = (NN[:, :, :, None] == N[:, None, None, :]).any(axis=3).sum(axis=2)  # |kNN(j) ∩ kNN(q)|
    return float(shared.mean() / N.shape[1])


def coherence_prior(coherences: Sequence[float], *, ratio: float = PRIOR_RATIO,
                    power: float = PRIOR_POWER) -> np.ndarray:
    """A collection-level factor on each family's fusion weights, from the families' :func:`coherence`.

    π_f = min(1, (c_f / max_g c_g) / ratio) ** power: a family about as coherent as the best (within
    ``ratio``) keeps its query-adaptive weight; a clearly less coherent one is discounted steeply.  It
    guards the fusion against a family that is sharp for each query but sharp about something other
    than what the most coherent family groups (the extrinsic families on a collection of bodies in the
    same poses, results/fusion_rules.md), and against noise.

    Examples
    --------
    >>> coherence_prior([0.45, 0.43, 0.40]).round(3).tolist()   # comparable families: unchanged
    [1.0, 1.0, 1.0]
    >>> float(coherence_prior([0.68, 0.46])[1]) < 0.1             # one clearly less coherent
    True
    """
    c = np.asarray(coherences, dtype=np.float64)
    if c.size == 0 or not np.all(np.isfinite(c)) or (c < 0).any():
        raise RetrievalError(f"coherences must be finite and >= 0, got {c.tolist()}")
    if not c.max() > 0:
        return np.ones_like(c)
    return np.minimum(1.0, (c / c.max()) / float(ratio)) ** float(power)


#: A family that described a larger share r_f of the collection's models from a watertight remesh (a soup's
#: stand-in, not the surface the user gave) than the least remeshed family has its fusion weights times
#: ((1 − r_f) / (1 − r_min)) to this power (:func:`remesh_prior`; 1.5 is the least that clears every collection
#: measured, results/fusion_collections.md).
REMESH_POWER = 1.5


def remesh_prior(shares: Sequence[float], *, power: float = REMESH_POWER) -> np.ndarray:
    """A collection-level factor on each family's fusion weights, from what the family saw of the models.

    π'_f = ((1 − r_f) / max_g (1 − r_g)) ** power, with r_f the share of the collection's models that family f
    described from the watertight remesh that repair made of a polygon soup (the repair record's ``meshes``:
    ``"remeshed"``; :func:`template_descriptor.repair.remeshed_shares`).  A family that sees the models as the
    user gave them as often as the best (closed meshes, scans whose holes were filled, a family that takes
    soups as they are) keeps its weight; one that saw stand-ins more often is discounted.  Ones where every
    family saw every model remeshed.  No label is used: it is what repair did.

    Examples
    --------
    >>> remesh_prior([0.0, 0.5, 1.0]).round(3).tolist()
    [1.0, 0.354, 0.0]
    >>> remesh_prior([0.5, 0.5]).tolist()   # every family alike: nothing to prefer
    [1.0, 1.0]
    """
    r = np.asarray(shares, dtype=np.float64)
    if not np.all(np.isfinite(r)) or (r < 0).any() or (r > 1).any():
        raise RetrievalError(f"remeshed shares must lie in [0, 1], got {r.tolist()}")
    if not float(power) >= 0:
        raise RetrievalError(f"the remesh prior's power must be >= 0, got {power}")
    kept = 1.0 - r
    if r.size == 0 or not kept.max() > 0:
        return np.ones_like(r)
    return (kept / kept.max()) ** float(power)


def _as_distances(D, what: str, *, square: bool = True, missing: bool = False) -> np.ndarray:
    try:
        A = np.asarray(D, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise RetrievalError(f"{what} must be a numeric distance matrix ({exc})") from None
    if A.ndim != 2 or (square and A.shape[0] != A.shape[1]):
        raise RetrievalError(f"{what} must be a {'square (n, n)' if square else '2-D (m, n)'} distance matrix, "
                             f"got shape {A.shape}")
    if not np.isfinite(A).all() and not (missing and not np.isinf(A).any()):
        i, j = np.argwhere(~np.isfinite(A))[0]
        raise RetrievalError(f"{what} holds NaN or infinite distances (first at [{i}, {j}]); "
                             "recompute the descriptors of the affected models or drop them, or give missing=True "
                         "where NaN marks a family missing for a model")
    if (np.nan_to_num(A, nan=0.0) < 0).any():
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


def _stack(distances, square: bool, missing: bool = False) -> tuple[list[str], list[np.ndarray]]:
    if isinstance(distances, Mapping):
        names, mats = list(distances), list(distances.values())
    else:
        mats = list(distances) if not isinstance(distances, np.ndarray) or distances.ndim == 3 else [distances]
        names = [f"family {i}" for i in range(len(mats))]
    if not mats:
        raise RetrievalError("give at least one distance matrix to fuse")
    out = [_as_distances(D, names[i] if isinstance(distances, Mapping) else f"distance matrix {i}",
                         square=square, missing=missing) for i, D in enumerate(mats)]
    shape = out[0].shape
    for name, D in zip(names, out):
        if D.shape != shape:
            raise RetrievalError(f"the distance matrices differ in shape: {names[0]} is {shape}, {name} is {D.shape}; "
                                 "fuse matrices of the same models in the same order")
    return names, out


def _finite_scale(D: np.ndarray, rule: str) -> float:
    """:func:`robust_scale` of the finite entries (a family missing for some models: NaN rows and columns)."""
    if np.isfinite(D).all():
        return robust_scale(D, rule)
    off = _off_diagonal(D)
    off = off[np.isfinite(off)]
    if off.size == 0:
        raise RetrievalError("a family is missing for all but one model: its distances have no scale")
    return robust_scale(off[None, :], rule)


def _separation_missing(Dn: np.ndarray, k: int, rule: str, square: bool) -> np.ndarray:
    """:func:`_separation` where NaN marks missing pairs: over each row's finite entries; 0 for a row with
    fewer than two (a query lacking the family)."""
    out = np.zeros(Dn.shape[0])
    for q in range(Dn.shape[0]):
        row = Dn[q].copy()
        if square:
            row[q] = np.nan
        row = row[np.isfinite(row)]
        if row.size < 2:
            continue
        kk = min(k, row.size - 1) if row.size > 1 else 1
        near = np.partition(row, kk - 1)[:kk].mean()
        med = np.median(row)
        ratio = min(med / max(near, 1e-12 * max(med, 1e-300)), 1e12)
        out[q] = ratio if rule == "ratio" else np.log(max(ratio, 1.0)) if rule == "log" else max(ratio - 1.0, 0.0)
    return out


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
    k: int | None = None,
    scale: str = "median",
    rule: str = "excess",
    scales: Sequence[float] | None = None,
    prior: bool | Sequence[float] = True,
    missing: bool = False,
) -> np.ndarray:
    """Unsupervised query-adaptive weights of the families, one row per query.

    Parameters
    ----------
    distances : mapping name -> (n, n) array, or sequence of them
        One distance matrix D_f per family f over the same n models; or, with
        ``scales`` given, (m, n) blocks of distances from m new queries to the
        n models of a collection.
    k : int, optional
        Default: :data:`FUSION_K` = 10, or n − 1 in a collection of n ≤ 10 models.
        How many nearest neighbours of a query define its "neighbourhood".
    scale : {"median", "mean"}, default "median"
        :func:`robust_scale` rule used to bring the families to one unit.
    rule : {"excess", "ratio", "log"}, default "excess"
        How the separation r_f(q) maps to an unnormalized weight (see Notes).
    scales : sequence of float, optional
        The families' scales s_f (default: ``robust_scale(D_f, scale)``); give
        the collection's scales when the rows are new queries.
    prior : bool or sequence of float, default True
        The collection-level factor of each family (:func:`coherence_prior`): True computes it from
        the (n, n) matrices (ones for the rows of new queries: give the collection's instead), False
        leaves it out, a sequence gives it.
    missing : bool, default False
        NaN distances mark a family missing for a model (its row and column NaN): the family's scale,
        separation and coherence are taken over the models that have it, and a query lacking it gives it
        weight 0.  Where no distance is NaN the result is exactly that of ``missing=False``.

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
    ``"log"``: log r, times the family's collection-level prior π_f
    (:func:`coherence_prior`: 1 unless the family's neighbourhoods are clearly
    less coherent than the most coherent family's); the weights of q are then
    divided by their sum (equal weights where every family has r ≤ 1).  No
    label is used.
    """
    if rule not in WEIGHT_RULES:
        raise RetrievalError(f"weight rule must be one of {', '.join(WEIGHT_RULES)}, got {rule!r}")
    square = scales is None
    names, mats = _stack(distances, square=square, missing=missing)
    n_models = mats[0].shape[1]
    kk = _check_k(min(FUSION_K, n_models - 1) if k is None else k, n_models, "k")
    if missing and not all(np.isfinite(D).all() for D in mats):
        return _weights_missing(mats, kk, scale, rule, scales, prior, square)
    if scales is None:
        scales = [robust_scale(D, scale) for D in mats]
    elif len(scales) != len(mats):
        raise RetrievalError(f"got {len(scales)} scales for {len(mats)} families")
    sep = np.stack([_separation(D / float(s), kk, rule, square) for D, s in zip(mats, scales)], axis=1)
    if prior is True:
        if square and len(mats) > 1 and n_models > 2:
            sep = sep * coherence_prior([coherence(D, min(COHERENCE_K, n_models - 1)) for D in mats])
    elif prior is not False:
        pri = np.asarray(prior, dtype=np.float64)
        if pri.shape != (len(mats),) or not np.all(pri >= 0):
            raise RetrievalError(f"prior must hold {len(mats)} non-negative numbers, got {pri.tolist()}")
        sep = sep * pri
    total = sep.sum(axis=1, keepdims=True)
    flat = ~(total[:, 0] > 0)
    w = np.where(total > 0, sep / np.where(total > 0, total, 1.0), 0.0)
    w[flat] = 1.0 / len(mats)
    return w


def _weights_missing(mats, kk, scale, rule, scales, prior, square) -> np.ndarray:
    """:func:`fusion_weights` with NaN distances (missing families)."""
    if scales is None:
        scales = [_finite_scale(D, scale) for D in mats]
    elif len(scales) != len(mats):
        raise RetrievalError(f"got {len(scales)} scales for {len(mats)} families")
    has = np.stack([np.isfinite(D).any(axis=1) for D in mats], axis=1)  # the query has the family
    sep = np.stack([_separation_missing(D / float(s), kk, rule, square) for D, s in zip(mats, scales)], axis=1)
    n_models = mats[0].shape[1]
    if prior is True:
        if square and len(mats) > 1 and n_models > 2:
            coh = []
            for D in mats:
                keep = np.isfinite(D).sum(axis=1) > 1
                sub = D[np.ix_(keep, keep)]
                coh.append(coherence(sub, min(COHERENCE_K, sub.shape[0] - 1)) if sub.shape[0] > 2 else 0.0)
            sep = sep * coherence_prior(coh)
    elif prior is not False:
        pri = np.asarray(prior, dtype=np.float64)
        if pri.shape != (len(mats),) or not np.all(pri >= 0):
            raise RetrievalError(f"prior must hold {len(mats)} non-negative numbers, got {pri.tolist()}")
        sep = sep * pri
    sep = np.where(has, sep, 0.0)
    total = sep.sum(axis=1, keepdims=True)
    even = has / np.maximum(has.sum(axis=1, keepdims=True), 1)
    return np.where(total > 0, sep / np.where(total > 0, total, 1.0), even)


def fuse(
    distances: Mapping[str, np.ndarray] | Sequence[np.ndarray],
    weights: Sequence[float] | np.ndarray | None = None,
    *,
    k: int | None = None,
    scale: str = "median",
    rule: str = "excess",
    scales: Sequence[float] | None = None,
    prior: bool | Sequence[float] = True,
    missing: bool = False,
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
    k, scale, rule, scales, prior
        See :func:`fusion_weights`.
    missing : bool, default False
        NaN distances mark a family missing for a model: the fused distance of a pair is over the
        families both have, with the query's weights renormalised over them (equal weights over them
        where the query gives them none; ``inf`` where they share none).  Where no distance is NaN the
        result is exactly that of ``missing=False``.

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
    names, mats = _stack(distances, square=square, missing=missing)
    partial = missing and not all(np.isfinite(D).all() for D in mats)
    if scales is None:
        scales = [(_finite_scale if partial else robust_scale)(D, scale) for D in mats]
    elif len(scales) != len(mats):
        raise RetrievalError(f"got {len(scales)} scales for {len(mats)} families")
    n_q = mats[0].shape[0]
    if weights is None:
        W = fusion_weights(mats, k=k, scale=scale, rule=rule, scales=None if square else scales, prior=prior,
                           missing=missing)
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
    if not partial:
        for f, (D, s) in enumerate(zip(mats, scales)):
            out += W[:, f:f + 1] * (D / float(s))
        return out
    wsum, even, shared = np.zeros(out.shape), np.zeros(out.shape), np.zeros(out.shape, dtype=np.int64)
    for f, (D, s) in enumerate(zip(mats, scales)):
        both = np.isfinite(D)
        out += W[:, f:f + 1] * np.where(both, D, 0.0) / float(s)
        wsum += np.where(both, W[:, f:f + 1], 0.0)
        even += np.where(both, D, 0.0) / float(s)
        shared += both
    some = (shared > 0) & (shared < len(mats))
    out = np.where(some & (wsum > 0), out / np.where(wsum > 0, wsum, 1.0), out)
    out = np.where(some & ~(wsum > 0), even / np.maximum(shared, 1), out)
    return np.where(shared > 0, out, np.inf)


# ---------------------------------------------------------------- re-ranking
