"""Retrieval (paper §3, and past it): distances, leave-one-out statistics, fusion of families, re-ranking.

* :mod:`.stats` -- distance matrices, ranked lists, NN / FT / ST / DCG / ADR, precision–recall;
* :mod:`.fusion` -- each family's own metric, robust scales, fixed and query-adaptive fusion weights;
* :mod:`.rerank` -- diffusion on the collection's k-nearest-neighbour graph, new queries included;
* :mod:`.labels` -- a ranking moved towards the query's predicted class, where some models are labelled.

Every public name is importable from here (``from template_descriptor.retrieval import fuse``).
"""

from __future__ import annotations

from .fusion import (
    COHERENCE_K,
    FAMILY_WEIGHTS,
    FUSION_K,
    METRICS,
    OTHER_FAMILY_WEIGHT,
    POINT_FAMILY_WEIGHTS,
    POINT_NEAREST_WEIGHTS,
    PRIOR_POWER,
    PRIOR_RATIO,
    REMESH_POWER,
    SCALES,
    WEIGHT_RULES,
    coherence,
    coherence_of_neighbours,
    coherence_prior,
    family_distances,
    family_weights,
    fuse,
    fusion_weights,
    point_family_weights,
    remesh_prior,
    robust_scale,
)
from .labels import LABEL_PENALTY, class_sizes, label_order
from .rerank import LOCAL_NODES, RERANK_ALPHA, RERANK_K, Reranker, knn_euclidean, rerank
from .stats import (
    DISTANCE_METRICS,
    RECALL_LEVELS,
    STAT_NAMES,
    distance_matrix,
    metric_orbit,
    precision_recall,
    query_stats,
    ranked_lists,
    retrieval_stats,
)

__all__ = [
    "STAT_NAMES",
    "RECALL_LEVELS",
    "DISTANCE_METRICS",
    "distance_matrix",
    "metric_orbit",
    "ranked_lists",
    "query_stats",
    "retrieval_stats",
    "precision_recall",
    "METRICS",
    "SCALES",
    "WEIGHT_RULES",
    "FUSION_K",
    "family_distances",
    "robust_scale",
    "fusion_weights",
    "fuse",
    "FAMILY_WEIGHTS",
    "POINT_FAMILY_WEIGHTS",
    "POINT_NEAREST_WEIGHTS",
    "OTHER_FAMILY_WEIGHT",
    "family_weights",
    "point_family_weights",
    "coherence",
    "coherence_of_neighbours",
    "coherence_prior",
    "COHERENCE_K",
    "PRIOR_RATIO",
    "PRIOR_POWER",
    "remesh_prior",
    "REMESH_POWER",
    "RERANK_K",
    "RERANK_ALPHA",
    "LOCAL_NODES",
    "Reranker",
    "rerank",
    "knn_euclidean",
    "LABEL_PENALTY",
    "class_sizes",
    "label_order",
]
