"""A shape index: describe a collection once, then query it with new models.

A :class:`ShapeIndex` holds the descriptors FV(S) of a collection of models
(their names and source paths) together with the parameters that made them,
and answers "which models look like this one?": the query model Q is
described with the *same* parameters and its k nearest descriptors in
Euclidean distance ‖FV(Q) − FV(S)‖₂ (the paper's §3 measure) are returned.

Search is :mod:`template_descriptor.search` (exact, or FAISS for large collections); this module
holds the collection, its files and the check that a query was described like the collection.

On-disk format (version :data:`FORMAT_VERSION`)
-----------------------------------------------
An index is a directory::

    INDEX/
      index.json            the manifest (below); the single commit point
      data-<sha12>.npz      descriptors (n, d) float64, names (n,) str,
                            paths (n,) str, sha256 (n,) str (source file checksums),
                            repairs (n,) str (JSON records), missing (n, F) bool: the
                            families missing for each model (their block NaN; optional)
      faiss-<sha12>.bin     optional: the FAISS index (FAISS's own serialization,
                            ``faiss.serialize_index``), for indexes searched with FAISS
      scans-<sha12>.npy     optional (``index build --partial``): (n, directions, width) float32,
                            the views blocks of each model's simulated one-sided scans, which
                            ``query --partial`` compares a one-sided scan with
      clouds-<sha12>.npy    optional (made by default; ``index build --no-clouds`` leaves it out):
                            (n, width) float64, the blocks of the families that take points computed
                            from a point cloud of each model's surface, which a point-cloud query
                            is compared with
      .lock                 taken (flock) while a process writes the index

``index.json`` holds ``format`` (``"template-descriptor-index"``),
``format_version``, ``package_version``, ``identity`` (the JSON parameters that
change descriptors: templates and the checksums of their bases, mapping,
n_harmonics, …), ``template_sources``, ``n``, ``dim``, ``data`` (the
data file's name) and ``data_sha256`` (its checksum), ``faiss`` (null, or the
FAISS file's name, checksum and configuration), ``search``, ``created`` and
``updated`` (ISO 8601 UTC).  Nothing is pickled: the ``.npz`` is read with
``allow_pickle=False``.

Saving writes a new data file (named by its content) and then replaces
``index.json`` atomically (``os.replace``); only then are data files that the
manifest no longer names removed.  A save killed at any point therefore leaves
either the previous index or the new one, never a mixture.  Every file is
written by :func:`template_descriptor.storage.atomic_write` and gets the
permissions of the user's umask.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .batch import model_names
from .errors import IndexFormatError, IndexMismatchError, ShapeIndexError, TemplateDescriptorError
from .estimator import TemplateDescriptor
from .mesh import Mesh
from .params import HYBRID_FAMILIES, HYBRID_TEMPLATES
from .search import (
    FAISS_PARAMS,
    FaissSearch,
    FusionState,
    QueryConfig,
    Retriever,
    as_queries,
    check_missing,
    resolve_search,
)
from .storage import atomic_write, atomic_write_text, file_sha256

log = logging.getLogger(__name__)

__all__ = ["FORMAT", "FORMAT_VERSION", "Hit", "ShapeIndex", "check_identity"]

FORMAT = "template-descriptor-index"
FORMAT_VERSION = 2

# --------------------------------------------------------------- parameters


def _template_sources(estimator: TemplateDescriptor) -> list[str]:
    """The templates as given (names or files), so that a loaded index finds them again."""
    return [str(t) if isinstance(t, (str, os.PathLike)) else t.name for t in estimator.templates]


def check_identity(mine: dict, theirs: dict, what: str = "the query", advice: str = "") -> None:
    """Raise :class:`~template_descriptor.errors.IndexMismatchError` unless two identities agree.

    Parameters
    ----------
    mine : dict
        The index's identity (:meth:`TemplateDescriptor.identity
        <template_descriptor.estimator.TemplateDescriptor.identity>`).
    theirs : dict
        Another's: a query's, a descriptor file's, or the templates' as they load now.
    what : str
        How the message names the other side.
    advice : str
        What to do, ending the message (default: describe with the index's parameters).

    The message names every parameter that differs, with both values.  Keys present on one side only
    are not compared (a descriptor file records only the parameters that change its families).
    """
    out = []
    for key in sorted(set(mine) & set(theirs)):
        if mine[key] != theirs[key]:
            out.append(f"{key}: the index has {mine[key]!r}, {what} {theirs[key]!r}")
            if key == "template_bases":
                out[-1] += (" (the templates' harmonic bases differ, so the descriptors are not comparable: "
                            "load each template with the basis file the index was built with, NAME.basis.npz "
                            "beside NAME.off, or rebuild the index)")
    if out:
        raise IndexMismatchError(f"{what} differs from the index in its descriptor parameters ({'; '.join(out)}); "
                                 + (advice or "describe it with the index's parameters (`template-descriptor "
                                    "index info` lists them), or leave them out to use the index's"))


# -------------------------------------------------------------------- index


@dataclass(frozen=True)
class Hit:
    """One result of :meth:`ShapeIndex.query`: a model of the index, its fused distance and its re-ranking score.

    Attributes
    ----------
    name, path : str
    distance : float
        The fused distance D(Q, S) = Σ_f w_f(Q) d_f(Q, S) / s_f (:class:`~template_descriptor.search.FusedSearch`);
        with one family, that family's own distance (Euclidean for the template descriptor, the paper's §3).
        0 for a model whose descriptor equals the query's.
    index : int
        The model's row in the index.
    score : float or None
        With re-ranking, the model's diffusion score relative to the highest (1 for the highest, 0 for a
        model the diffusion did not reach); None without re-ranking.
    repair : str
        What repair did to the model when it was indexed (JSON of a
        :class:`~template_descriptor.repair.RepairReport`; "" where not recorded).
    """

    name: str
    path: str
    distance: float
    index: int
    score: float | None = None
    repair: str = ""

    def to_dict(self) -> dict:
        out = {"name": self.name, "path": self.path, "distance": self.distance}
        if self.score is not None:
            out["rerank_score"] = self.score
        if self.repair:
            out["repair"] = json.loads(self.repair)
        return out


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


class ShapeIndex:
    """Descriptors of a collection of models, their names and paths, and the parameters that made them.

    Build one with :meth:`build` (or :meth:`load` a saved one), grow it with
    :meth:`add`, search it with :meth:`query`, write it with :meth:`save`.  A query is answered by the
    collection's query path (:class:`~template_descriptor.search.Retriever`): the families' own searches,
    fused with query-adaptive weights, then re-ranked by diffusion on the collection's fused k-NN graph,
    as ``config`` says.

    Parameters
    ----------
    descriptors : (n, d) array_like of float
        FV(S) of each model, one per row (every family, concatenated).
    names, paths : sequences of str
        Each model's name (file stem) and source path ("" for in-memory meshes).
    estimator : TemplateDescriptor
        The parameters that made the descriptors.
    sha256 : sequence of str, optional
        Checksums of the source files ("" for in-memory meshes).
    search : {"auto", "exact", "faiss"}, default "auto"
        Each family's search; ``"auto"``: FAISS from :data:`~template_descriptor.search.FAISS_MIN_SIZE`
        models on when installed, else exact.
    config : QueryConfig, optional
        How the index is queried (default: fused, re-ranked).
    repairs : sequence of str, optional
        Each model's repair record (JSON), as ``describe`` wrote it.

    Examples
    --------
    >>> from template_descriptor.index import ShapeIndex
    >>> idx = ShapeIndex.build(paths)                             # doctest: +SKIP
    >>> idx.save("shapes.index")                                  # doctest: +SKIP
    >>> [h.name for h in ShapeIndex.load("shapes.index").query("chair.off", k=3)]  # doctest: +SKIP
    """

    def __init__(self, descriptors, names: Sequence[str], paths: Sequence[str], estimator: TemplateDescriptor, *,
                 sha256: Sequence[str] | None = None, search: str = "auto", identity: dict | None = None,
                 created: str | None = None, config: QueryConfig | None = None,
                 repairs: Sequence[str] | None = None) -> None:
        D = np.asarray(descriptors, dtype=np.float64)
        self.estimator = estimator
        self.identity = identity if identity is not None else estimator.identity()
        width = sum(b.width for b in estimator.blocks())
        if D.size == 0:
            D = D.reshape(0, width)
        if D.ndim != 2 or D.shape[1] != width:
            raise ShapeIndexError(f"descriptors have shape {D.shape}, expected (n, {width}) for these parameters")
        check_missing(D, estimator.family_slices(), "an indexed descriptor")  # a missing family: a NaN block
        self.descriptors = D
        self.names = [str(s) for s in names]
        self.paths = [str(s) for s in paths]
        self.sha256 = [str(s) for s in sha256] if sha256 is not None else [""] * len(self.names)
        self.repairs = [str(s) for s in repairs] if repairs is not None else [""] * len(self.names)
        if not (len(self.names) == len(self.paths) == len(self.sha256) == len(self.repairs) == D.shape[0]):
            raise ShapeIndexError("descriptors, names, paths, checksums and repairs must have one entry per model")
        resolve_search(search, 0)
        self.search = search
        self.config = config or QueryConfig()
        self.created = created or _now()
        self.failures: list[tuple[str, str]] = []
        self._retriever: Retriever | None = None
        self._stored: dict = {}  # what a loaded index brings: fusion state, graph, FAISS indexes
        self._describers: dict[str, TemplateDescriptor] = {}  # describe queries (by repair level), built once
        self.last_query_repairs: list[str] = []
        #: (n, directions, width) float32: the views blocks of each model's simulated one-sided scans
        #: (:meth:`add_scans`), or None.
        self.scans: np.ndarray | None = None
        #: (n, width) float64: each model's point-cloud blocks (:meth:`add_clouds`, :meth:`cloud_blocks`), or None.
        self.clouds: np.ndarray | None = None
        #: Labels of some models, by name (:meth:`fit_weights`, ``index build --classes``): the query path
        #: moves each ranking towards the query's predicted class (``QueryConfig.label_penalty``).
        self.classes: dict[str, str] = {}

    # ------------------------------------------------------------ building

    def __len__(self) -> int:
        return self.descriptors.shape[0]

    @property
    def dim(self) -> int:
        return self.descriptors.shape[1]

    @property
    def families(self) -> dict[str, slice]:
        """The columns of each descriptor family."""
        return self.estimator.family_slices()

    @property
    def missing(self) -> np.ndarray:
        """(n, F) bool: the families (in :attr:`families` order) missing for each model (a model no repair
        closes has no mean-value blocks: NaN in ``descriptors``; its record's ``meshes`` says why)."""
        return check_missing(self.descriptors, self.families)

    def blocks(self, rows: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Each family's descriptors (of some rows)."""
        D = self.descriptors if rows is None else np.atleast_2d(rows)
        return {f: D[:, sl] for f, sl in self.families.items()}

    @staticmethod
    def _sources(items) -> tuple[list[str], list[str]]:
        paths, shas = [], []
        for it in items:
            if isinstance(it, Mesh):
                paths.append("")
                shas.append("")
            else:
                p = Path(it)
                paths.append(str(p.resolve()) if p.exists() else str(p))
                shas.append(file_sha256(p) if p.is_file() else "")
        return paths, shas

    @classmethod
    def build(cls, paths_or_meshes, templates: Any = HYBRID_TEMPLATES, families: Sequence[str] = HYBRID_FAMILIES, *,
              estimator: TemplateDescriptor | None = None, cache_dir: str | os.PathLike | None = None,
              on_error: str = "collect", search: str = "auto", config: QueryConfig | None = None,
              classes: Mapping[str, str] | str | os.PathLike | None = None, partial: bool = False,
              clouds: bool = True, **params: Any) -> ShapeIndex:
        """Describe a collection and index it: its descriptors, fusion state and re-ranking graph.

        Parameters
        ----------
        paths_or_meshes : iterable of paths or Mesh
        templates, families, **params
            The descriptor parameters (:class:`~template_descriptor.estimator.TemplateDescriptor`'s:
            ``mapping``, ``n_harmonics``, ``tolerance``, …, and the run-time ``n_jobs``,
            ``scheduler``, ``verbose``), or give ``estimator`` (with run-time settings in ``params``).
            The defaults are the best measured retrieval: the six bundled templates and the template,
            Shape-DNA and D2 families (:data:`~template_descriptor.params.HYBRID_TEMPLATES`,
            :data:`~template_descriptor.params.HYBRID_FAMILIES`; Table 3's best row).
        cache_dir : path, optional
            Per-model descriptor cache (a rerun resumes).
        on_error : {"collect", "raise"}
            Models that fail are left out and listed in ``index.failures`` (or raise).
        search : {"auto", "exact", "faiss"}
        config : QueryConfig, optional
            How the index is meant to be queried (default: fused, re-ranked).
        classes : mapping model name -> class, or path of a ``.cla`` file, optional
            Labels of some of the models: the families' fusion weights are then fitted on them
            (:meth:`fit_weights`) instead of the defaults.
        partial : bool, default False
            Also simulate one-sided scans of every model (:meth:`add_scans`), so that :meth:`query_partial`
            can match one-sided scans.
        clouds : bool, default True
            Also describe a point cloud of every model's surface with the families that take points
            (:meth:`add_clouds`), which point-cloud queries are compared with (about 0.1 to 0.2 s a model).

        Returns
        -------
        ShapeIndex
        """
        if estimator is None:
            estimator = TemplateDescriptor(templates=templates, families=families, **params)
        elif params:
            estimator = estimator.with_runtime(**params)
        idx = cls(np.zeros((0, sum(b.width for b in estimator.blocks()))), [], [], estimator, search=search,
                  config=config)
        if partial:
            idx.scans = np.zeros((0, *_scan_shape()), np.float32)
        if clouds and idx.cloud_families():
            idx.clouds = np.zeros((0, idx.cloud_width()))
        idx.add(paths_or_meshes, cache_dir=cache_dir, on_error=on_error)
        if classes is not None:
            idx.fit_weights(classes)
        return idx

    def fit_weights(self, classes: Mapping[str, str] | str | os.PathLike, *, use: str = "auto") -> dict:
        """Fit the families' fusion weights on labelled models (supervised fusion).

        Parameters
        ----------
        classes : mapping model name -> class, or path of a ``.cla`` file
            Any subset of the index's models (by :attr:`names`); names the index does not hold are
            ignored (their count is reported), unlabelled models stay out of the fit.
        use : {"auto", "fitted"}, default "auto"
            ``"auto"``: the fitted weights replace the defaults only where their cross-validated first tier
            is clearly above the defaults' (the report's ``better``, by
            :data:`~template_descriptor.search.WEIGHT_CV_MARGIN`; fits on few labels are noisy:
            results/fusion_collections.md);
            ``"fitted"``: always.

        Returns
        -------
        dict
            :func:`~template_descriptor.search.fit_family_weights`'s report (the weights, the in-sample and
            cross-validated FT and NN of the fitted and default weights), plus ``unknown``, the labels
            of models the index does not hold, and ``applied`` ("fitted" or "defaults").  It is saved with
            the index and shown by ``index info``.

        Raises
        ------
        ShapeIndexError
            With fewer than two labelled models in each of two classes, or a single family.
        """
        from .datasets import read_cla
        from .search import fit_family_weights

        if not isinstance(classes, Mapping):
            classes = read_cla(classes)
        if len(self.families) < 2:
            raise ShapeIndexError(f"the index has one family ({next(iter(self.families))}); there are no weights "
                                  "to fit")
        r = self.retriever()
        names = {n: i for i, n in enumerate(self.names)}
        labels: list[str | None] = [None] * len(self)
        for name, c in classes.items():
            if str(name) in names:
                labels[names[str(name)]] = str(c)
        unknown = sum(str(name) not in names for name in classes)
        blocks = self.blocks(self.descriptors)
        if use not in ("auto", "fitted"):
            raise ShapeIndexError(f"use must be 'auto' or 'fitted', got {use!r}")
        w, report = fit_family_weights(blocks, labels, state=r.state, config=self.config)
        report["unknown"] = int(unknown)
        report["applied"] = "fitted" if use == "fitted" or report["better"] else "defaults"
        if report["applied"] == "defaults":
            w = r.state.fixed_weights
        self._retriever = Retriever(blocks, self.config, state=r.state.with_weights(w, fitted=report),
                                    search=self.search)
        if self.config.rerank:
            self._retriever.ensure_graph()
        self.classes = {str(k): str(v) for k, v in classes.items()}  # a model added later under one of these names
        self._retriever.set_labels(labels)                          # gets its label
        return report

    def add(self, paths_or_meshes, *, cache_dir: str | os.PathLike | None = None, on_error: str = "collect",
            n_jobs: int | None = None, scheduler: str | None = None, verbose: bool | None = None) -> list[str]:
        """Describe more models with the index's parameters and append them.

        Files already in the index (same path and checksum) are skipped.  The fusion state (scales,
        reference sample) stays as it was fixed; the re-ranking graph gains the new models and is
        updated where they change a model's neighbours (:meth:`Retriever.extend
        <template_descriptor.search.Retriever.extend>`).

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
        estimator = self.estimator.with_runtime(n_jobs=n_jobs, scheduler=scheduler, verbose=verbose)
        items = list(paths_or_meshes)
        paths, shas = self._sources(items)
        have = set(zip(self.paths, self.sha256))
        keep = [i for i in range(len(items)) if isinstance(items[i], Mesh) or (paths[i], shas[i]) not in have]
        if len(keep) < len(items):
            log.info("%d models are already in the index and were skipped", len(items) - len(keep))
        items = [items[i] for i in keep]
        paths, shas = [paths[i] for i in keep], [shas[i] for i in keep]
        res = estimator.describe_batch(items, cache_dir=cache_dir, on_error=on_error, desc="index")
        sel = self._succeeded(items, res)
        self.failures = list(res.failures)
        scans = clouds = None
        if self.scans is not None and len(sel):
            scans = _simulated_scans([items[i] for i in sel], n_jobs=estimator.n_jobs, verbose=estimator.verbose)
        if self.clouds is not None and len(sel):
            clouds = _model_clouds([items[i] for i in sel], self._point_blocks(), n_jobs=estimator.n_jobs,
                                   verbose=estimator.verbose)
        self.append(res.descriptors, res.names, [paths[i] for i in sel], [shas[i] for i in sel], res.repairs,
                    scans=scans, clouds=clouds)
        return list(res.names)

    # ------------------------------------------------------------ the models' clouds

    def _point_blocks(self) -> list:
        """The index's blocks that take points, in the index's family order."""
        from .descriptor import family_blocks

        return [b for b in family_blocks(self.estimator) if getattr(b, "takes_points", False)]

    def cloud_families(self) -> list[str]:
        """The families of the index that describe points (whose blocks :attr:`clouds` holds)."""
        return [b.family for b in self._point_blocks()]

    def cloud_width(self) -> int:
        """Values of a model's cloud: the widths of the blocks that take points."""
        return sum(b.width for b in self._point_blocks())

    def cloud_blocks(self, n: int | None = None) -> dict[str, np.ndarray]:
        """:attr:`clouds` of the first n models (default all) as family -> (n, d_f) float64 blocks."""
        if self.clouds is None:
            raise ShapeIndexError("this index has no model clouds; add them with `index clouds INDEX` "
                                  "(ShapeIndex.add_clouds)")
        C = np.asarray(self.clouds[:len(self) if n is None else n], np.float64)
        out, at = {}, 0
        for b in self._point_blocks():
            out[b.family] = C[:, at:at + b.width]
            at += b.width
        return out

    def add_clouds(self, *, n_jobs: int | None = None, verbose: bool | None = None) -> None:
        """Describe a point cloud of every model's surface (:data:`CLOUD_POINTS` area-uniform samples, seeded,
        of the mesh after basic repair; a point cloud in the index is its own) with the index's families that
        take points, for point-cloud queries (:meth:`query`).  Later :meth:`add` calls keep them up to date.

        Raises
        ------
        ShapeIndexError
            If no family of the index takes points, or a model's file cannot be read (it moved, or the index
            was built from meshes in memory).
        """
        if not self.cloud_families():
            raise ShapeIndexError(f"no family of this index ({', '.join(self.families)}) describes point clouds; "
                                  "the families that do: d2, views")
        e = self.estimator
        self.clouds = _model_clouds(self.paths, self._point_blocks(), n_jobs=e.n_jobs if n_jobs is None else n_jobs,
                                    verbose=e.verbose if verbose is None else verbose)
        if self._retriever is not None and len(self) >= 2:
            self._retriever.set_clouds(self.cloud_blocks())

    def add_scans(self, *, n_jobs: int | None = None, verbose: bool | None = None) -> None:
        """Simulate one-sided scans of every model (from its file), for :meth:`query_partial`.

        Each mesh is seen from :data:`~template_descriptor.views.SCAN_DIRECTIONS` directions spread over the
        sphere (:func:`~template_descriptor.views.scan_blocks`: the surface samples a camera sees, in their
        own frame, as views blocks); a point cloud in the index is a scan already (its views block stands for
        every direction).  Later :meth:`add` calls keep them up to date.

        Raises
        ------
        ShapeIndexError
            If a model's file cannot be read (it moved, or the index was built from meshes in memory).
        """
        e = self.estimator
        self.scans = _simulated_scans(self.paths, n_jobs=e.n_jobs if n_jobs is None else n_jobs,
                                      verbose=e.verbose if verbose is None else verbose)

    def append(self, descriptors, names: Sequence[str], paths: Sequence[str], sha256: Sequence[str] | None = None,
               repairs: Sequence[str] | None = None, *, scans: np.ndarray | None = None,
               clouds: np.ndarray | None = None) -> None:
        """Append described models (rows of this index's width) and bring the query path up to date.

        ``scans``: their simulated scans, where the index has them (default: simulated from ``paths``);
        ``clouds``: their point-cloud blocks, where the index has them (default: described from ``paths``)."""
        D = np.asarray(descriptors, dtype=np.float64).reshape(-1, self.dim)
        if len(D) == 0:
            return
        k = len(D)
        if self.scans is not None:
            S = _simulated_scans(list(paths), n_jobs=1, verbose=False) if scans is None else \
                np.asarray(scans, np.float32)
            if S.shape != (k, *self.scans.shape[1:]):
                raise ShapeIndexError(f"scans of shape {S.shape} for {k} models, expected "
                                      f"({k}, {', '.join(map(str, self.scans.shape[1:]))})")
            self.scans = np.concatenate([self.scans, S])
        new_clouds = None
        if self.clouds is not None:
            C = _model_clouds(list(paths), self._point_blocks()) if clouds is None else np.asarray(clouds, np.float64)
            if C.shape != (k, self.clouds.shape[1]):
                raise ShapeIndexError(f"clouds of shape {C.shape} for {k} models, expected "
                                      f"({k}, {self.clouds.shape[1]})")
            self.clouds = np.concatenate([self.clouds, C])
        self.descriptors = np.vstack([self.descriptors, D])
        self.names += [str(s) for s in names]
        self.paths += [str(s) for s in paths]
        self.sha256 += [str(s) for s in sha256] if sha256 is not None else [""] * k
        self.repairs += [str(s) for s in repairs] if repairs else [""] * k
        new_labels = [self.classes.get(str(s)) for s in names]
        if self.clouds is not None:
            new_clouds = {f: X[len(self) - k:] for f, X in self.cloud_blocks().items()}
        if self._retriever is not None:
            self._retriever.extend(self.blocks(D), new_labels, clouds=new_clouds)
        elif self._stored:  # a loaded index: its state and graph, then the new rows
            self._retriever = self._make_retriever(len(self) - k)
            self._retriever.extend(self.blocks(D), new_labels, clouds=new_clouds)
        if len(self) >= 2:
            r = self.retriever()
            if self.config.rerank:
                r.ensure_graph()

    @staticmethod
    def _succeeded(items, res) -> list[int]:
        """Positions of the items whose rows ``res`` holds (a batch returns the successes' rows in order,
        under the unique names of :func:`~template_descriptor.batch.model_names`)."""
        failed = {name for name, _ in res.failures}
        sel = [i for i, name in enumerate(model_names(items)[0]) if name not in failed]
        if len(sel) != res.descriptors.shape[0]:
            raise ShapeIndexError(f"internal: {len(sel)} models succeeded but the batch holds "
                                  f"{res.descriptors.shape[0]} rows")
        return sel

    # ------------------------------------------------------------ the query path

    def _make_retriever(self, n: int | None = None) -> Retriever:
        """The query path of the first n rows, from what a loaded index stored (else fitted now)."""
        from .repair import remeshed_shares

        n = len(self) if n is None else n
        st = self._stored
        self._stored = {}
        blocks = self.blocks(self.descriptors[:n])
        state = st.get("state")
        if state is None:  # fitted now: the remesh prior from what repair did to the models
            state = FusionState.fit(blocks, k=self.config.fusion_k,
                                    remeshed=remeshed_shares(self.repairs[:n], list(self.families)))
        r = Retriever(blocks, self.config, state=state, graph=st.get("graph"), search=self.search,
                      prebuilt=st.get("faiss"))
        if self.clouds is not None and n >= 2:
            r.set_clouds(self.cloud_blocks(n))
        if self.classes:
            pred = st.get("predicted")
            r.set_labels(self._row_labels(n), predicted=pred if pred is not None and len(pred) == n else None)
        return r

    def _row_labels(self, n: int | None = None) -> list[str | None]:
        """:attr:`classes` as a label per row (None: unlabelled), for the first n rows."""
        return [self.classes.get(name) for name in self.names[:len(self) if n is None else n]]

    def retriever(self) -> Retriever:
        """The collection's query path, built once (the fusion state is fitted then, unless stored)."""
        if len(self) < 2:
            raise ShapeIndexError(f"the index holds {len(self)} model(s); a search needs at least two")
        if self._retriever is None:
            self._retriever = self._make_retriever()
        return self._retriever

    def describe(self, mesh_or_path, *, repair: str | None = None) -> np.ndarray:
        """FV of one model with the index's parameters (:meth:`describe_with_record`)."""
        return self.describe_with_record(mesh_or_path, repair=repair)[0]

    def describe_with_record(self, mesh_or_path, *, repair: str | None = None) -> tuple[np.ndarray, str]:
        """FV of one model with the index's parameters, and its repair record (JSON).

        Parameters
        ----------
        repair : str, optional
            The repair level for this model (default: the index's).  Repair prepares the input; it is
            not part of the descriptor's identity, so a query may be repaired more than the index's
            models were.

        Raises
        ------
        TemplateDescriptorError
            If the model cannot be read or described.
        """
        level = repair or self.estimator.repair
        if level not in self._describers:  # one per level for the index's lifetime: templates load once
            self._describers[level] = self.estimator.with_runtime(n_jobs=1, verbose=False,
                                                                  repair=level).set_params(scheduler=None)
        res = self._describers[level].describe_batch([mesh_or_path], on_error="raise")
        return res.descriptors[0], res.repairs[0] if res.repairs else ""

    def query(self, query, k: int = 10, *, rerank: bool | None = None,
              identity: dict | TemplateDescriptor | None = None, repair: str | None = None) -> list[Hit]:
        """The k models nearest to a query model.

        Parameters
        ----------
        query : Mesh, PointCloud, path, or (d,) array_like
            A model (described here with the index's parameters) or a descriptor.  A point cloud (a scan) is
            compared with the models' clouds where the index has them (:meth:`add_clouds`), else with the
            meshes' blocks, over the families that take points (:meth:`Retriever.query
            <template_descriptor.search.Retriever.query>`).
        k : int, default 10
        rerank : bool, optional
            Re-rank by diffusion on the collection's fused k-NN graph (default: as the index's
            ``config`` says, which is yes unless it was built otherwise).
        identity : dict or TemplateDescriptor, optional
            What a given descriptor was made with (an identity, or the estimator that made it); refused
            when it differs from the index's (:func:`check_identity`).
        repair : str, optional
            The repair level of a query model (default: the index's; see :meth:`describe_with_record`).

        Returns
        -------
        list of Hit
            Best first: without re-ranking by fused distance (ties in index order); with it, models
            whose descriptor equals the query's first, then by diffusion score.

        Raises
        ------
        IndexMismatchError
            If ``identity`` differs from the index's (the message names the parameter) or the
            descriptor has another length.
        TemplateDescriptorError
            If the query model cannot be read or described.
        """
        return self.query_many([query], k, rerank=rerank, identity=identity, repair=repair)[0]

    def query_many(self, queries: Sequence, k: int = 10, *, rerank: bool | None = None,
                   identity: dict | TemplateDescriptor | None = None, repair: str | None = None) -> list[list[Hit]]:
        """:meth:`query` for several queries (one batched search)."""
        if identity is not None:
            check_identity(self.identity, identity.identity() if isinstance(identity, TemplateDescriptor)
                           else dict(identity), "the query", "describe it with the index's parameters "
                           "(`template-descriptor index info` lists them), or query with the mesh itself")
        if len(self) == 0:
            raise ShapeIndexError("the index is empty; add models with ShapeIndex.add or `index add`")
        if int(k) < 1:
            raise ShapeIndexError(f"k must be at least 1, got {k}")
        rows, shas, records = [], [], []
        for q in queries:
            if isinstance(q, (Mesh, str, os.PathLike)):
                row, record = self.describe_with_record(q, repair=repair)
                rows.append(row)
                records.append(record)
            else:
                rows.append(np.asarray(q, dtype=np.float64).reshape(-1))
                records.append("")
            shas.append(file_sha256(q) if isinstance(q, (str, os.PathLike)) and Path(q).is_file() else "")
        stacked = np.vstack([r[None, :] if r.ndim == 1 else r for r in rows]) if rows else np.zeros((0, self.dim))
        Q = as_queries(stacked, self.dim, self.families)  # a family may be missing for a query too
        self.last_query_repairs = records  # what repair did to each query model ("" for a descriptor)
        if len(self) == 1:  # nothing to fuse or diffuse: the one model
            d = [float(np.linalg.norm(q - self.descriptors[0])) for q in Q]
            return [[Hit(self.names[0], self.paths[0], x, 0)] for x in d]
        own = [sum(1 for x in self.sha256 if x == sha) if sha else 0 for sha in shas]  # the query's own file(s)
        points = np.array([_from_points(r) for r in records], bool)  # scans: weighted and ranked as scans
        ranked = self.retriever().query(self.blocks(Q), int(k) + max(own, default=0), rerank=rerank, points=points)
        out = []
        for r, sha in zip(ranked, shas):
            hits = [Hit(self.names[j], self.paths[j], float(d), int(j), None if r.scores is None else float(s),
                        self.repairs[j])
                    for j, d, s in zip(r.indices, r.distances,
                                       r.scores if r.scores is not None else np.zeros(r.indices.size))]
            same = [i for i, h in enumerate(hits) if h.distance == 0 and sha and self.sha256[h.index] == sha]
            if same:  # the query's own file first among the models with its very descriptor (identical files)
                hits.insert(0, hits.pop(same[0]))
            out.append(hits[:int(k)])
        return out

    def query_partial(self, query, k: int = 10) -> list[Hit]:
        """The k models a one-sided scan (a point cloud, or a partial mesh) most likely shows.

        The query's views block (of its points, or of area-uniform samples of a mesh:
        :func:`~template_descriptor.views.points_block`) is compared by the family's distance (L1 minimised over
        the axis orderings) with each model's simulated one-sided
        scans (:meth:`add_scans`), and the models ranked by the nearest of them
        (:func:`~template_descriptor.views.partial_distances`): a scan shows a part of a model, which the
        model's whole views do not look like.  No fusion and no re-ranking: the other families describe whole
        models.

        Raises
        ------
        ShapeIndexError
            If the index has no simulated scans (build it with ``partial=True``, CLI ``index build --partial``,
            or call :meth:`add_scans`), or is empty.
        """
        from . import views
        from .io import load_model
        from .mapping import sample_surface
        from .points import PointCloud

        if self.scans is None:
            raise ShapeIndexError("this index has no simulated one-sided scans; build it with `index build "
                                  "--partial` (ShapeIndex.build(..., partial=True)) or add them with "
                                  "`index scans INDEX` (ShapeIndex.add_scans)")
        if len(self) == 0:
            raise ShapeIndexError("the index is empty; add models with ShapeIndex.add or `index add`")
        if int(k) < 1:
            raise ShapeIndexError(f"k must be at least 1, got {k}")
        M = load_model(query) if isinstance(query, (str, os.PathLike)) else query
        if isinstance(M, PointCloud):
            P = M.points
        elif isinstance(M, Mesh):
            P, _ = sample_surface(M.vertices, M.faces, views.SCAN_SAMPLES, seed=0)
        else:
            raise ShapeIndexError("a partial query is a path, a Mesh or a PointCloud (not a descriptor)")
        d = views.partial_distances(views.points_block(P), self.scans)
        order = np.argsort(d, kind="stable")[:int(k)]
        return [Hit(self.names[j], self.paths[j], float(d[j]), int(j), None, self.repairs[j]) for j in order]

    def leave_one_out(self, *, rerank: bool | None = None) -> np.ndarray:
        """Each model queried with its own descriptor against the others: an (n, n) rank matrix
        (:meth:`Retriever.leave_one_out <template_descriptor.search.Retriever.leave_one_out>`), the path of
        :meth:`query` for descriptors.  ``benchmark`` computes Table 3 this way."""
        return self.retriever().leave_one_out(rerank=rerank)

    # ------------------------------------------------------------ files

    def info(self) -> dict:
        """What ``index info`` prints: size, parameters, format, how it is queried."""
        out = {
            "format": FORMAT, "format_version": FORMAT_VERSION, "package_version": __version__,
            "n": len(self), "dim": self.dim, "identity": self.identity,
            "template_sources": _template_sources(self.estimator),
            "search": self.search, "search_used": resolve_search(self.search, len(self)),
            "query": self.config.to_dict(), "created": self.created,
            "missing": dict(zip(self.families, self.missing.sum(axis=0).tolist())),
            "scans": None if self.scans is None else {"directions": int(self.scans.shape[1]), "tag": _scan_tag()},
            "clouds": None if self.clouds is None else {"points": CLOUD_POINTS, "families": self.cloud_families(),
                                                        "tag": _cloud_tag()},
            "labelled": sum(name in self.classes for name in self.names), "label_penalty": self.config.label_penalty,
        }
        st = self._retriever.state if self._retriever is not None else self._stored.get("state")
        if st is not None:
            out["fusion_scales"] = dict(zip(st.families, st.scales.tolist()))
            out["fusion_prior"] = dict(zip(st.families, st.priors.tolist()))
            out["fusion_remeshed"] = None if st.remeshed is None else dict(zip(st.families, st.remeshed.tolist()))
            out["fusion_weights"] = dict(zip(st.families, st.fixed_weights.tolist()))
            out["fusion_fit"] = st.fitted  # None: the default weights
        return out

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

    def _content_file(self, p: Path, stem: str, write) -> tuple[str, str]:
        """Write a file named by its content (``stem-<sha12><suffix>``); returns (name, sha256)."""
        tmp = atomic_write(p / f".{stem}.new", write)
        sha = file_sha256(tmp)
        name = f"{stem.split('.')[0]}-{sha[:12]}.{stem.split('.', 1)[1]}"
        os.replace(tmp, p / name)  # named by its content: an older manifest never names it
        return name, sha

    def save(self, path: str | os.PathLike) -> Path:
        """Write the index to a directory (see the module docstring), atomically.

        The data files are written first under names derived from their content,
        then ``index.json`` is replaced in one ``os.replace``; a save that is
        killed leaves the previous index readable.
        """
        p = self.check_target(path)
        p.mkdir(parents=True, exist_ok=True)
        with _Lock(p):
            data, sha = self._content_file(p, "data.npz", lambda fh: np.savez(
                fh, descriptors=self.descriptors, names=np.array(self.names, dtype=np.str_).reshape(-1),
                paths=np.array(self.paths, dtype=np.str_).reshape(-1),
                sha256=np.array(self.sha256, dtype=np.str_).reshape(-1),
                repairs=np.array(self.repairs, dtype=np.str_).reshape(-1), missing=self.missing))
            fusion_entry, faiss_entries = None, {}
            if len(self) >= 2:
                r = self.retriever()
                arrays = r.state.to_arrays()
                if r.graph is not None:
                    gi, gd, gr = r.graph
                    arrays.update(graph_indices=gi, graph_distances=gd, graph_radii=gr)
                name, fsha = self._content_file(p, "fusion.npz", lambda fh: np.savez(fh, **arrays))
                fusion_entry = {"file": name, "sha256": fsha}
                for fam, searcher in r.fused.searchers.items():
                    if isinstance(searcher, FaissSearch):
                        blob = searcher.to_bytes()
                        name, bsha = self._content_file(p, f"faiss.{fam}.bin", lambda fh, b=blob: fh.write(b))
                        faiss_entries[fam] = {"file": name, "sha256": bsha, "metric": searcher.metric,
                                              **FAISS_PARAMS, "faiss_version": __import__("faiss").__version__}
            scans_entry = clouds_entry = None
            if self.scans is not None:
                name, ssha = self._content_file(p, "scans.npy", lambda fh: np.save(fh, self.scans))
                scans_entry = {"file": name, "sha256": ssha, "tag": _scan_tag()}
            if self.clouds is not None:
                name, csha = self._content_file(p, "clouds.npy", lambda fh: np.save(fh, self.clouds))
                clouds_entry = {"file": name, "sha256": csha, "tag": _cloud_tag()}
            manifest = {
                "format": FORMAT, "format_version": FORMAT_VERSION, "package_version": __version__,
                "scans": scans_entry, "clouds": clouds_entry,
                "identity": self.identity, "template_sources": _template_sources(self.estimator),
                "n": len(self), "dim": self.dim, "search": self.search, "query": self.config.to_dict(),
                "data": data, "data_sha256": sha, "fusion": fusion_entry, "faiss": faiss_entries or None,
                "created": self.created, "updated": _now(), "classes": self.classes or None,
                "predicted": (self._retriever.predicted if self._retriever is not None
                              else self._stored.get("predicted")) if self.classes else None,
            }
            atomic_write_text(p / "index.json", json.dumps(manifest, indent=1, sort_keys=True) + "\n",
                              sync_dir=True)  # the commit point
            keep = {data, *(e["file"] for e in faiss_entries.values()), fusion_entry["file"] if fusion_entry else None,
                    scans_entry["file"] if scans_entry else None, clouds_entry["file"] if clouds_entry else None}
            for q in p.iterdir():  # data of earlier versions, leftovers of killed saves
                if q.name not in keep and (q.name.startswith(("data-", "fusion-")) and q.suffix == ".npz"
                                           or q.name.startswith(("scans-", "clouds-")) and q.suffix == ".npy"
                                           or q.name.startswith("faiss-") and q.suffix == ".bin"
                                           or q.name.startswith(".") and q.suffix in (".tmp", ".new")):
                    q.unlink(missing_ok=True)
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

        def checked(entry: dict, what: str) -> Path:
            f = p / str(entry["file"])
            problem = (f"{what} file name {entry['file']!r}" if Path(entry["file"]).name != entry["file"]
                       else f"its {what} file {f.name} is missing" if not f.is_file()
                       else f"{f.name} does not match its checksum" if file_sha256(f) != entry["sha256"] else "")
            if problem:
                raise IndexFormatError(f"{p}: corrupt index ({problem}); rebuild it with `index build`")
            return f

        def stored_array(key: str, dtype, ndim: int, tag: str, what: str, command: str) -> np.ndarray | None:
            """A per-model array the manifest names (n rows), None where it names none or one made otherwise."""
            if not m.get(key):
                return None
            A = np.load(checked(m[key], key), allow_pickle=False)
            if A.dtype != dtype or A.ndim != ndim or A.shape[0] != n:
                raise IndexFormatError(f"{p}: corrupt index ({key} of shape {A.shape}, dtype {A.dtype}, expected "
                                       f"{n} rows of {ndim - 1} dimension(s), {np.dtype(dtype).name}); rebuild it "
                                       "with `index build`")
            if m[key].get("tag") != tag:
                log.warning("%s: its %s were made otherwise (%s; this version: %s) and are left out; add them again "
                            "with `%s %s`", p, what, m[key].get("tag"), tag, command, p)
                return None
            return A

        stored: dict = {}
        try:
            ident = m["identity"]
            n, dim = int(m["n"]), int(m["dim"])
            with np.load(checked({"file": m["data"], "sha256": m["data_sha256"]}, "data"), allow_pickle=False) as z:
                D, names, paths, shas = z["descriptors"], z["names"], z["paths"], z["sha256"]
                repairs = z["repairs"] if "repairs" in z.files else None
                stored_missing = z["missing"] if "missing" in z.files else None
            if D.dtype != np.float64 or D.shape != (n, dim):
                raise ValueError(f"descriptors of shape {D.shape}, dtype {D.dtype}, expected ({n}, {dim}) float64")
            if m.get("fusion"):
                with np.load(checked(m["fusion"], "fusion"), allow_pickle=False) as z:
                    stored["state"] = FusionState.from_arrays(z)
                    if "graph_indices" in z.files:
                        stored["graph"] = (z["graph_indices"], z["graph_distances"], z["graph_radii"])
            stored["faiss"] = {fam: checked(e, "FAISS").read_bytes() for fam, e in (m.get("faiss") or {}).items()}
            scans = stored_array("scans", np.float32, 3, _scan_tag(), "simulated scans", "index scans")
            clouds = stored_array("clouds", np.float64, 2, _cloud_tag(), "model clouds", "index clouds")
            sources = m.get("template_sources") or ident["templates"]
            estimator = TemplateDescriptor.from_identity({**ident, "templates": sources})
            config = QueryConfig.from_dict(m.get("query") or {})
            mask = check_missing(D, estimator.family_slices(), "a stored descriptor")  # finite but whole NaN blocks
            if (stored_missing if stored_missing is not None else np.zeros_like(mask)).tolist() != mask.tolist():
                raise ValueError("its missing mask does not match the NaN blocks of its descriptors")
        except IndexFormatError:
            raise
        except (KeyError, TypeError, ValueError, OSError, TemplateDescriptorError) as exc:
            raise IndexFormatError(f"{p}: corrupt index ({type(exc).__name__}: {exc}); "
                                   "rebuild it with `index build`") from None
        idx = cls(D, names.tolist(), paths.tolist(), estimator, sha256=shas.tolist(), search=m.get("search", "auto"),
                  identity=ident, created=m.get("created"), config=config,
                  repairs=None if repairs is None else repairs.tolist())
        idx._stored = stored
        idx.scans = scans
        if clouds is not None and clouds.shape[1] != idx.cloud_width():
            raise IndexFormatError(f"{p}: corrupt index (clouds of width {clouds.shape[1]}, its families that take "
                                   f"points have {idx.cloud_width()}); rebuild it with `index build`")
        idx.clouds = clouds
        idx.classes = {str(k): str(v) for k, v in (m.get("classes") or {}).items()}
        if m.get("predicted") is not None:
            stored["predicted"] = list(m["predicted"])
        return idx

    def check_templates(self) -> None:
        """Raise :class:`~template_descriptor.errors.IndexMismatchError` if a template now loads with other
        geometry or another basis than at build time."""
        check_identity(self.identity, self.estimator.identity(), "the templates as they load now",
                       "rebuild the index with `index build`, or restore the templates it was built with")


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


def _scan_tag() -> str:
    """What identifies the simulated scans (they must be made as a query's views block is)."""
    from . import views

    return f"{views.tag()}:scans{views.SCAN_DIRECTIONS}:fibonacci:{views.SCAN_SAMPLES}:vis{views.VISIBLE_RESOLUTION}" \
           f":{views.VISIBLE_TOLERANCE:g}"


def _scan_shape() -> tuple[int, int]:
    from . import views

    return views.SCAN_DIRECTIONS, views.width()


def _load_item(item, what: str):
    """A model of the index (path, Mesh or PointCloud) for the per-model arrays (``what``: what is made of it)."""
    from .io import load_model

    if isinstance(item, (str, os.PathLike)) and not str(item):
        raise ShapeIndexError(f"a model of the index has no file (it was given in memory); {what} cannot be made")
    try:
        return load_model(item) if isinstance(item, (str, os.PathLike)) else item
    except TemplateDescriptorError as exc:
        raise ShapeIndexError(f"cannot make {what} of {item}: {exc}") from None


def _per_model(items: Sequence, fn, empty: tuple[tuple[int, ...], type], desc: str, *, n_jobs: int = 1,
               verbose: bool = False) -> np.ndarray:
    """``fn(item)`` of each model (paths or meshes), stacked, in parallel where ``n_jobs`` says, with a progress
    bar; ``empty``: the (shape, dtype) of one row, for no models."""
    from .batch import progress_bar

    items = list(items)
    if not items:
        return np.zeros((0, *empty[0]), empty[1])
    if n_jobs and n_jobs != 1 and len(items) > 1:
        from joblib import Parallel, delayed

        done = Parallel(n_jobs=n_jobs, return_as="generator")(delayed(fn)(it) for it in items)
    else:
        done = map(fn, items)
    out = []
    with progress_bar(len(items), desc=desc, progress=verbose) as bar:
        for r in done:
            out.append(r)
            bar.update(1)
    return np.stack(out)


def _model_scans(item) -> np.ndarray:
    """One model's simulated scans (:func:`~template_descriptor.views.scan_blocks`) as float32; a point cloud's
    views block repeated (a cloud is a scan already)."""
    from . import views
    from .points import PointCloud
    from .repair import repair

    M = _load_item(item, "its one-sided scans")
    if isinstance(M, PointCloud):
        return np.repeat(views.points_block(M.points)[None].astype(np.float32), views.SCAN_DIRECTIONS, axis=0)
    R, _ = repair(M, "basic")  # the mesh as the views family takes it
    return views.scan_blocks(R.vertices, R.faces).astype(np.float32)


def _simulated_scans(items: Sequence, *, n_jobs: int = 1, verbose: bool = False) -> np.ndarray:
    """(len(items), directions, width) float32 simulated scans of models (paths or meshes), with a progress bar."""
    return _per_model(items, _model_scans, (_scan_shape(), np.float32), "one-sided scans", n_jobs=n_jobs,
                      verbose=verbose)


#: A model's cloud (:meth:`ShapeIndex.add_clouds`): this many area-uniform samples of its surface...
CLOUD_POINTS = 10_000
#: ...drawn with this seed (one for every model: a model's cloud depends on its surface alone).
CLOUD_SEED = 20_261_224


def _cloud_tag() -> str:
    """What identifies the models' clouds (the families' own parameters are in the index's identity)."""
    from . import views

    return f"{views.tag()}:clouds{CLOUD_POINTS}:area-uniform:seed{CLOUD_SEED}:basic"


def _model_cloud(item, blocks: Sequence) -> np.ndarray:
    """One model's point-cloud blocks (``blocks``: those that take points), concatenated (float64)."""
    from .mapping import sample_surface
    from .points import PointCloud
    from .repair import repair

    M = _load_item(item, "its cloud")
    if isinstance(M, PointCloud):
        P = M.points
    else:
        R, _ = repair(M, "basic")  # the mesh as the views family takes it
        P, _ = sample_surface(R.vertices, R.faces, CLOUD_POINTS, seed=CLOUD_SEED)
    return np.concatenate([np.asarray(b.compute_points(P), np.float64).ravel() for b in blocks])


def _model_clouds(items: Sequence, blocks: Sequence, *, n_jobs: int = 1, verbose: bool = False) -> np.ndarray:
    """(len(items), width) float64 point-cloud blocks of models (paths or meshes), with a progress bar."""
    from functools import partial

    return _per_model(items, partial(_model_cloud, blocks=blocks), ((sum(b.width for b in blocks),), np.float64),
                      "model clouds", n_jobs=n_jobs, verbose=verbose)


def _from_points(record: str) -> bool:
    """Whether a query's repair record says its families came from points (a point cloud: a scan)."""
    from .repair import RepairReport

    if not record:
        return False
    try:
        return RepairReport.from_dict(json.loads(record)).from_points
    except (ValueError, TypeError, AttributeError):
        return False
