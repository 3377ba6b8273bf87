"""Templates chosen for a collection from its own models (the paper's §4 future work).

"There does not exist an ideal template that would be optimal for all kinds of shape repositories ...
one can choose optimal templates based on the shape database at hand."  :func:`select_templates`
picks K models of a collection and makes each a template (:func:`~template_descriptor.template_make.make_template`):

* **unsupervised** (no classes), criterion ``"coverage"``: greedy k-medoids in the collection's
  pose-free peer space (Shape-DNA and D2, median-scaled and summed, :func:`peer_distances`).  Step k adds
  the model that most lowers the mean distance from every model to its nearest template, so every model
  gets a template that resembles it and the templates spread over the collection's variety.  The
  greedy choice is nested (the first K of K + 1 are the K-template choice); it is PAM's BUILD step, a
  greedy facility location, with no optimality bound claimed on the mean distance it reports;
* **supervised** (with classes), criterion ``"first-tier"``: a pool of candidates, the
  ``candidates_per_class`` medoids of each class in the same peer space, is described with every
  candidate template, and greedy forward selection adds, step by step, the template whose block most
  raises the leave-one-out first tier of the concatenated template descriptor (paper §3's
  statistic, Euclidean distance as the combined descriptor is compared).

A source model that cannot be made a template (the decimation fails its checks) is skipped with a
log line, and the next best is taken.  ``template-descriptor template select`` is the command line.
How well the choice carries to classes and collections it was not chosen on is measured by
``scripts/template_selection.py`` (results/templates.md).
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ParameterError, TemplateDescriptorError
from .mesh import Mesh
from .params import param
from .template import DEFAULT_N, Template
from .template_make import DEFAULT_VERTICES

log = logging.getLogger(__name__)

__all__ = ["CRITERIA", "CANDIDATES_PER_CLASS", "EMBEDDING_FAMILIES", "TemplateSelection", "select_templates",
           "peer_distances", "greedy_medoids", "squared_distances", "greedy_first_tier"]

#: The selection criteria: without classes, with classes.
CRITERIA = ("coverage", "first-tier")
#: Candidates per class of the supervised pool (medoids of the class in the peer space).
CANDIDATES_PER_CLASS = 2
#: The families whose fused distance places the models before any template exists (pose-free).
EMBEDDING_FAMILIES = ("shape-dna", "d2")


@dataclass
class TemplateSelection:
    """What :func:`select_templates` returns.

    Attributes
    ----------
    templates : list of Template
        The chosen templates, in the order of selection (the first K are the choice for K).
    meshes : list of Mesh
        Their meshes, as :func:`~template_descriptor.template_make.make_template` made them.
    infos : list of dict
        Their records: ``make_template``'s provenance plus ``selection``: ``order`` (1-based),
        ``criterion``, ``value`` (the criterion after adding this template: mean distance to the nearest
        template for ``"coverage"``, lower is better; leave-one-out FT in percent for ``"first-tier"``),
        ``source_index`` (row among the described models) and ``source_class``.
    criterion : str
    seconds : float
        Wall time of the selection (describing included; a warm cache makes it shorter).
    skipped : list of (name, reason)
        Source models that could not be made templates, and models that could not be described.
    """

    templates: list[Template]
    meshes: list[Mesh]
    infos: list[dict]
    criterion: str
    seconds: float
    skipped: list[tuple[str, str]] = field(default_factory=list)

    @property
    def values(self) -> list[float]:
        """The criterion after each step."""
        return [i["selection"]["value"] for i in self.infos]

    def save(self, directory: str | os.PathLike, n_harmonics: int = DEFAULT_N) -> list[Path]:
        """Write each template (``NAME.off``, ``NAME.json``, ``NAME.basis.npz``) and ``selection.json``."""
        from .storage import atomic_write_text
        from .template_make import save_template

        d = Path(directory)
        out = [save_template(d, M, info, n_harmonics=n_harmonics) for M, info in zip(self.meshes, self.infos)]
        summary = {"criterion": self.criterion, "seconds": self.seconds,
                   "templates": [{"name": i["name"], "source": i["source"], **i["selection"]} for i in self.infos],
                   "skipped": [list(s) for s in self.skipped]}
        atomic_write_text(d / "selection.json", json.dumps(summary, indent=2) + "\n")
        return out


def peer_distances(descriptors: dict[str, np.ndarray]) -> np.ndarray:
    """The equal-weight fusion of the peers' distances, each scaled by its median (``fuse(..., weights=1)``)."""
    from .retrieval import family_distances, fuse

    D = family_distances({f: descriptors[f] for f in EMBEDDING_FAMILIES})
    return fuse(D, weights=[1.0] * len(D), prior=False)


def _reasons(skipped: list[tuple[str, str]], n: int = 3) -> str:
    """The first ``n`` skipped models with why, for an error message."""
    if not skipped:
        return "none"
    first = "; ".join(f"{name}: {why}" for name, why in skipped[:n])
    return first + (f"; and {len(skipped) - n} more" if len(skipped) > n else "")


def greedy_medoids(D: np.ndarray, k: int, *, banned: Sequence[int] = ()) -> tuple[list[int], list[float]]:
    """Greedy k-medoids (PAM's BUILD): each step adds the row that most lowers the mean distance to the nearest.

    Parameters
    ----------
    D : (n, n) distance matrix
    k : int
        Medoids wanted (fewer when fewer rows are allowed).
    banned : rows never chosen

    Returns
    -------
    medoids : list of int, in the order chosen
    costs : list of float, the mean distance of every row to its nearest medoid after each step

    Examples
    --------
    >>> D = np.abs(np.subtract.outer([0.0, 0.1, 5.0, 5.2, 5.1], [0.0, 0.1, 5.0, 5.2, 5.1]))
    >>> greedy_medoids(D, 2)[0]
    [2, 0]
    """
    D = np.asarray(D, np.float64)
    n = D.shape[0]
    allowed = np.ones(n, bool)
    allowed[list(banned)] = False
    nearest = np.full(n, np.inf)
    medoids: list[int] = []
    costs: list[float] = []
    for _ in range(int(k)):
        if not allowed.any():
            break
        cost = np.minimum(nearest[:, None], D).mean(axis=0)
        cost[~allowed] = np.inf
        j = int(np.argmin(cost))
        medoids.append(j)
        costs.append(float(cost[j]))
        nearest = np.minimum(nearest, D[:, j])
        allowed[j] = False
    return medoids, costs


def squared_distances(B: np.ndarray) -> np.ndarray:
    """Squared Euclidean distances between the rows of a block, (n, n): what :func:`greedy_first_tier` sums."""
    G = np.einsum("ij,ij->i", B, B)
    return np.maximum(G[:, None] + G[None, :] - 2.0 * B @ B.T, 0.0)


def greedy_first_tier(squared: Sequence[np.ndarray], labels: Sequence, k: int) -> tuple[list[int], list[float]]:
    """Greedy forward selection of blocks on the leave-one-out first tier of their concatenation.

    Parameters
    ----------
    squared : sequence of (n, n) arrays
        Each candidate block's squared Euclidean distances; a set of blocks compares models by the root of
        their sum (the concatenated descriptor's Euclidean distance).
    labels : n class labels
    k : int
        Blocks wanted (at most the candidates).

    Returns
    -------
    order : list of int, the candidates in the order chosen
    first_tier : list of float, FT (percent) of the first 1, 2, ... chosen
    """
    from .retrieval import retrieval_stats

    total = np.zeros_like(np.asarray(squared[0], np.float64))
    order: list[int] = []
    values: list[float] = []
    for _ in range(min(int(k), len(squared))):
        best, best_ft = -1, -np.inf
        for j, S in enumerate(squared):
            if j in order:
                continue
            ft = retrieval_stats(np.sqrt(total + S), labels)["FT"]
            if ft > best_ft + 1e-12:
                best, best_ft = j, ft
        order.append(best)
        values.append(float(best_ft))
        total = total + squared[best]
    return order, values


def select_templates(items: Sequence[str | os.PathLike], k: int, labels: Sequence | None = None, *,
                     candidates_per_class: int = CANDIDATES_PER_CLASS, vertices: int = DEFAULT_VERTICES,
                     n_harmonics: int = DEFAULT_N, repair: str | None = None, n_jobs: int = 1,
                     cache_dir: str | os.PathLike | None = None, verbose: bool = True,
                     prefix: str = "sel") -> TemplateSelection:
    """Choose K templates for a collection from its own models.

    Parameters
    ----------
    items : sequence of mesh files
        The collection (its models are described by Shape-DNA and D2, and with classes by every candidate).
    k : int
        Templates wanted (K ≥ 1).
    labels : sequence of class labels, optional
        One per item.  None: unsupervised (``"coverage"``); given: supervised (``"first-tier"``).
    candidates_per_class : int, default 2
        Supervised only: the medoids of each class that make the candidate pool.
    vertices : int, default 500
        Template size (the paper's "about 500 vertices").
    n_harmonics : int, default 20
        N of each template.
    repair : str, optional
        As in :class:`~template_descriptor.estimator.TemplateDescriptor` (None: its default), for the
        describing and for the templates' sources (an open source is closed as ``repair`` says).
    n_jobs, verbose
        As in :class:`~template_descriptor.estimator.TemplateDescriptor`.
    cache_dir : path, optional
        Descriptor cache shared with ``describe`` and ``benchmark``.
    prefix : str, default "sel"
        Template names are ``{prefix}{order}-{source stem}``.

    Returns
    -------
    TemplateSelection

    Raises
    ------
    ParameterError
        K < 1, labels of another length, or fewer usable candidates than K.
    """
    from .estimator import TemplateDescriptor
    from .template_make import make_template

    t0 = time.perf_counter()
    paths = [str(p) for p in items]
    k = int(k)
    if k < 1:
        raise ParameterError(f"k must be at least 1, got {k}")
    if labels is not None and len(labels) != len(paths):
        raise ParameterError(f"{len(labels)} labels for {len(paths)} models; give one class per model")
    if int(candidates_per_class) < 1:
        raise ParameterError(f"candidates_per_class must be at least 1, got {candidates_per_class}")
    if repair is None:
        repair = param("repair").default
    common = dict(repair=repair, n_jobs=n_jobs, verbose=verbose)
    peers = TemplateDescriptor(families=EMBEDDING_FAMILIES, **common).describe_batch(
        paths, cache_dir=cache_dir, on_error="collect")
    skipped = list(peers.failures)
    by_name = {Path(p).stem: i for i, p in enumerate(paths)}
    rows = [by_name[n] for n in peers.names]
    if len(rows) <= k:
        raise ParameterError(f"only {len(rows)} of the {len(paths)} models could be described "
                             f"({len(skipped)} failed: {_reasons(skipped)}); K = {k} templates need at least "
                             f"{k + 1}: lower K, or repair the models that failed")
    D = peer_distances({f: peers.family(f) for f in EMBEDDING_FAMILIES})
    lab = None if labels is None else np.asarray([str(labels[i]) for i in rows])
    stems = [Path(paths[i]).stem for i in rows]
    made: dict[int, tuple[Mesh, dict] | None] = {}

    def make(j: int, order: int) -> tuple[Mesh, dict] | None:
        if j not in made:
            try:
                made[j] = make_template(paths[rows[j]], vertices=vertices, name=f"{prefix}{order}-{stems[j]}",
                                        repair=repair)
            except TemplateDescriptorError as exc:
                log.warning("%s: not usable as a template (%s); the next best is taken", stems[j], exc)
                skipped.append((stems[j], str(exc)))
                made[j] = None
        return made[j]

    chosen: list[tuple[int, float]] = []
    if lab is None:
        criterion, banned = CRITERIA[0], []
        while len(chosen) < k:
            meds, costs = greedy_medoids(D, k, banned=banned)
            chosen = []
            for j, c in zip(meds, costs):
                if make(j, len(chosen) + 1) is None:
                    banned.append(j)
                    break
                chosen.append((j, c))
            else:
                if len(meds) < k:
                    what = (f"lower K to {len(meds)} or fewer" if meds else
                            "repair the models, or make templates by hand (template make)")
                    raise ParameterError(f"only {len(meds)} of the models can be made templates (the others: "
                                         f"{_reasons(skipped)}); {what}")
    else:
        criterion = CRITERIA[1]
        pool: list[int] = []
        for c in dict.fromkeys(lab.tolist()):
            members = np.flatnonzero(lab == c)
            meds, _ = greedy_medoids(D[np.ix_(members, members)], min(candidates_per_class, members.size))
            pool += [int(members[m]) for m in meds]
        pool = [j for j in pool if make(j, 0) is not None]
        if len(pool) < k:
            raise ParameterError(f"{len(pool)} usable candidate templates (the medoids of each class, "
                                 f"candidates_per_class = {candidates_per_class}; skipped: {_reasons(skipped)}); "
                                 f"K = {k} needs at least {k}: raise candidates_per_class "
                                 "(--candidates-per-class) or lower K")
        cand = [Template(made[j][0], stems[j], n_harmonics, made[j][1]) for j in pool]
        res = TemplateDescriptor(templates=cand, families=("template",), n_harmonics=n_harmonics,
                                 **common).describe_batch([paths[i] for i in rows], cache_dir=cache_dir,
                                                          on_error="collect")
        row_of = {n: j for j, n in enumerate(stems)}
        keep = [row_of[n] for n in res.names]
        X = res.descriptors
        sq = [squared_distances(X[:, b * n_harmonics:(b + 1) * n_harmonics]) for b in range(len(cand))]
        order, values = greedy_first_tier(sq, lab[keep], k)
        chosen = [(pool[o], v) for o, v in zip(order, values)]
    meshes, infos, templates = [], [], []
    for order, (j, value) in enumerate(chosen, start=1):
        M, info = made[j]  # type: ignore[misc]
        name = f"{prefix}{order}-{stems[j]}"
        M = Mesh(M.vertices, M.faces, name)
        info = {**info, "name": name, "selection": {
            "order": order, "criterion": criterion, "value": float(value), "source_index": int(rows[j]),
            "source_class": None if lab is None else str(lab[j])}}
        meshes.append(M)
        infos.append(info)
        templates.append(Template(M, name, n_harmonics, info))
    return TemplateSelection(templates, meshes, infos, criterion, time.perf_counter() - t0, skipped)
