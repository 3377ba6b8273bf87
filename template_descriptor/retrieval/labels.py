"""Labels where the user has them: a ranking moved towards the query's predicted class.

With some models of a collection labelled (``index build --classes FILE.cla``), each model has a *predicted
class*: its own label, or the label of its nearest labelled model (by the fused distance).  A query's predicted
class is the label of the first labelled model in its ranking.  Its ranking then moves every model of another
predicted class down by :data:`LABEL_PENALTY` times the number of models of the query's predicted class
(:func:`label_order`): a model of the predicted class passes that many others, so the class fills the first
tier where the fused distance alone left members of it further down.  The ranking's first hit (after exact
matches) stays first, so the nearest neighbour is the query path's (:meth:`template_descriptor.search.Retriever.query`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import RetrievalError

__all__ = ["LABEL_PENALTY", "class_sizes", "label_order"]

#: How far a model of another predicted class moves down a query's ranking, in units of the size of the query's
#: predicted class.  Chosen from 0.5, 1, 2 and 4 in an exploration on Watertight, shapedb-dev, the shared-pose
#: collection and the holed copies (2 and 5 labels per class), which is not in results/; the figures of the
#: value chosen, through the query path, are in results/fusion_collections.md.
LABEL_PENALTY = 2.0


def class_sizes(predicted: Sequence) -> dict:
    """The number of models of each predicted class (None: no prediction, not counted)."""
    out: dict = {}
    for c in predicted:
        if c is not None:
            out[c] = out.get(c, 0) + 1
    return out


def label_order(order: np.ndarray, query_class, predicted: Sequence, sizes: dict | None = None,
                penalty: float = LABEL_PENALTY, keep: int = 1) -> np.ndarray:
    """A ranking moved towards the query's predicted class.

    Parameters
    ----------
    order : (L,) int
        The query's ranked models, best first.
    query_class : hashable or None
        The query's predicted class (None: the ranking is returned as it is).
    predicted : sequence
        Each model's predicted class (indexed by model), None where there is none.
    sizes : dict, optional
        :func:`class_sizes` of ``predicted`` (computed here when not given).
    penalty : float
        A model of another predicted class (or of none) moves ``penalty · sizes[query_class]`` places down.
    keep : int
        The first ``keep`` models stay where they are (the nearest model).

    Returns
    -------
    (L,) int
        The same models, reordered: by position plus the penalty, ties in the old order.

    Examples
    --------
    >>> label_order(np.array([5, 1, 2, 3, 4]), "a", ["a", "b", "b", "a", "a", "b"], penalty=1.0).tolist()
    [5, 3, 1, 4, 2]
    """
    order = np.asarray(order)
    if query_class is None or order.size <= keep:
        return order
    if not penalty >= 0:
        raise RetrievalError(f"the label penalty must be >= 0, got {penalty}")
    size = (sizes if sizes is not None else class_sizes(predicted)).get(query_class, 0)
    other = np.array([predicted[int(j)] != query_class for j in order[keep:]], dtype=bool)
    key = np.arange(keep, order.size) + penalty * size * other
    return np.concatenate([order[:keep], order[keep:][np.argsort(key, kind="stable")]])
