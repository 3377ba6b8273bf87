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
                            paths (n,) str, sha256 (n,) str (source file checksums)
      faiss-<sha12>.bin     optional: the FAISS index (FAISS's own serialization,
                            ``faiss.serialize_index``), for indexes searched with FAISS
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

import hashlib
import json
import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__, retrieval
from .batch import model_names
from .errors import IndexFormatError, IndexMismatchError, ShapeIndexError, TemplateDescriptorError
from .estimator import TemplateDescriptor
from .mesh import Mesh
from .search import FAISS_PARAMS, ExactSearch, FaissSearch, as_queries, resolve_search
from .storage import atomic_savez, atomic_write, atomic_write_text, file_sha256

log = logging.getLogger(__name__)

__all__ = ["FORMAT", "FORMAT_VERSION", "Hit", "ShapeIndex", "check_identity"]

FORMAT = "template-descriptor-index"
FORMAT_VERSION = 1

#: Re-ranking an index of several descriptor families fuses dense (n, n) matrices: up to this many models.
RERANK_FUSED_MAX = 5_000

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
    """One result of :meth:`ShapeIndex.query`: a model of the index and its distance ‖FV(Q) − FV(S)‖₂."""

    name: str
    path: str
    distance: float
    index: int

    def to_dict(self) -> dict:
        return {"name": self.name, "path": self.path, "distance": self.distance}


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


class ShapeIndex:
    """Descriptors of a collection of models, their names and paths, and the parameters that made them.

    Build one with :meth:`build` (or :meth:`load` a saved one), grow it with
    :meth:`add`, search it with :meth:`query`, write it with :meth:`save`.

    Parameters
    ----------
    descriptors : (n, d) array_like of float
        FV(S) of each model, one per row.
    names, paths : sequences of str
        Each model's name (file stem) and source path ("" for in-memory meshes).
    estimator : TemplateDescriptor
        The parameters that made the descriptors.
    sha256 : sequence of str, optional
        Checksums of the source files ("" for in-memory meshes).
    search : {"auto", "exact", "faiss"}, default "auto"
        ``"auto"``: FAISS from :data:`FAISS_MIN_SIZE` models on when installed, else exact.

    Examples
    --------
    >>> from template_descriptor.index import ShapeIndex
    >>> idx = ShapeIndex.build(paths, templates=["sphere"])      # doctest: +SKIP
    >>> idx.save("shapes.index")                                  # doctest: +SKIP
    >>> [h.name for h in ShapeIndex.load("shapes.index").query("chair.off", k=3)]  # doctest: +SKIP
    """

    def __init__(self, descriptors, names: Sequence[str], paths: Sequence[str], estimator: TemplateDescriptor, *,
                 sha256: Sequence[str] | None = None, search: str = "auto", identity: dict | None = None,
                 created: str | None = None) -> None:
        D = np.asarray(descriptors, dtype=np.float64)
        self.estimator = estimator
        self.identity = identity if identity is not None else estimator.identity()
        width = sum(b.width for b in estimator.blocks())
        if D.size == 0:
            D = D.reshape(0, width)
        if D.ndim != 2 or D.shape[1] != width:
            raise ShapeIndexError(f"descriptors have shape {D.shape}, expected (n, {width}) for these parameters")
        self.descriptors = D
        self.names = [str(s) for s in names]
        self.paths = [str(s) for s in paths]
        self.sha256 = [str(s) for s in sha256] if sha256 is not None else [""] * len(self.names)
        if not (len(self.names) == len(self.paths) == len(self.sha256) == D.shape[0]):
            raise ShapeIndexError("descriptors, names, paths and checksums must have one entry per model")
        resolve_search(search, 0)
        self.search = search
        self.created = created or _now()
        self.failures: list[tuple[str, str]] = []
        self._searcher: Any = None
        self._rr: Any = None  # the re-ranking graph, built on first use
        self._faiss_stored: tuple[Path, dict] | None = None  # (file, manifest entry) of a saved FAISS index
        self._describer: TemplateDescriptor | None = None  # describes queries; its templates load once

    # ------------------------------------------------------------ building

    def __len__(self) -> int:
        return self.descriptors.shape[0]

    @property
    def dim(self) -> int:
        return self.descriptors.shape[1]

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
    def build(cls, paths_or_meshes, templates: Any = ("sphere",), families: Sequence[str] = ("template",), *,
              estimator: TemplateDescriptor | None = None, cache_dir: str | os.PathLike | None = None,
              on_error: str = "collect", search: str = "auto", **params: Any) -> ShapeIndex:
        """Describe a collection and index it.

        Parameters
        ----------
        paths_or_meshes : iterable of paths or Mesh
        templates, families, **params
            The descriptor parameters (:class:`~template_descriptor.estimator.TemplateDescriptor`'s:
            ``mapping``, ``n_harmonics``, ``tolerance``, …, and the run-time ``n_jobs``,
            ``scheduler``, ``verbose``), or give ``estimator`` (with run-time settings in ``params``).
        cache_dir : path, optional
            Per-model descriptor cache (a rerun resumes).
        on_error : {"collect", "raise"}
            Models that fail are left out and listed in ``index.failures`` (or raise).
        search : {"auto", "exact", "faiss"}

        Returns
        -------
        ShapeIndex
        """
        if estimator is None:
            estimator = TemplateDescriptor(templates=templates, families=families, **params)
        elif params:
            estimator = estimator.with_runtime(**params)
        idx = cls(np.zeros((0, sum(b.width for b in estimator.blocks()))), [], [], estimator, search=search)
        idx.add(paths_or_meshes, cache_dir=cache_dir, on_error=on_error)
        return idx

    def add(self, paths_or_meshes, *, cache_dir: str | os.PathLike | None = None, on_error: str = "collect",
            n_jobs: int | None = None, scheduler: str | None = None, verbose: bool | None = None) -> list[str]:
        """Describe more models with the index's parameters and append them.

        Files already in the index (same path and checksum) are skipped.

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
        self.descriptors = np.vstack([self.descriptors, res.descriptors]) if sel else self.descriptors
        self.names += list(res.names)
        self.paths += [paths[i] for i in sel]
        self.sha256 += [shas[i] for i in sel]
        self._searcher = None
        self._rr = None
        self._faiss_stored = None
        return list(res.names)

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

    # ------------------------------------------------------------ queries

    def describe(self, mesh_or_path) -> np.ndarray:
        """FV of one model with the index's parameters.

        Raises
        ------
        TemplateDescriptorError
            If the model cannot be read or described.
        """
        if self._describer is None:  # one for the index's lifetime: templates and bases load once
            self._describer = self.estimator.with_runtime(n_jobs=1, verbose=False).set_params(scheduler=None)
        return self._describer.describe_batch([mesh_or_path], on_error="raise").descriptors[0]

    def _get_searcher(self, search: str | None = None):
        mode = resolve_search(search or self.search, len(self))
        if self._searcher is None or self._searcher.name != mode:
            if mode == "exact":
                self._searcher = ExactSearch(self.descriptors)
            else:
                prebuilt = None
                if self._faiss_stored is not None:
                    f, entry = self._faiss_stored
                    if f.is_file() and file_sha256(f) == entry.get("sha256"):
                        prebuilt = f.read_bytes()
                    else:
                        log.warning("%s: the stored FAISS index is missing or corrupt; rebuilding it in memory", f)
                self._searcher = FaissSearch(self.descriptors, prebuilt=prebuilt, **FAISS_PARAMS)
        return self._searcher

    def query(self, query, k: int = 10, *, rerank: bool = False, identity: dict | TemplateDescriptor | None = None,
              search: str | None = None) -> list[Hit]:
        """The k models nearest to a query model.

        Parameters
        ----------
        query : Mesh, path, or (d,) array_like
            A model (described here with the index's parameters) or a descriptor.
        k : int, default 10
        rerank : bool, default False
            Re-rank by diffusion on the k-NN graph of the collection
            (:class:`template_descriptor.retrieval.Reranker`, built on first use from the index's own
            search; with several descriptor families, on their fused distances, ``retrieval.fuse``).
            The hits' ``distance`` is then the re-ranked distance-like value in [0, 2]
            (smaller = more similar), not a Euclidean distance.  Raises
            :class:`ShapeIndexError` where :mod:`~template_descriptor.retrieval` has no re-ranking.
        identity : dict or TemplateDescriptor, optional
            What a given descriptor was made with (an identity, or the estimator that made it); refused
            when it differs from the index's (:func:`check_identity`).
        search : {"auto", "exact", "faiss"}, optional
            Override the index's search mode for this query.

        Returns
        -------
        list of Hit
            Nearest first; ties in database order.

        Raises
        ------
        IndexMismatchError
            If ``identity`` differs from the index's (the message names the parameter) or the
            descriptor has another length.
        TemplateDescriptorError
            If the query model cannot be read or described.
        """
        return self.query_many([query], k, rerank=rerank, identity=identity, search=search)[0]

    def query_many(self, queries: Sequence, k: int = 10, *, rerank: bool = False,
                   identity: dict | TemplateDescriptor | None = None, search: str | None = None) -> list[list[Hit]]:
        """:meth:`query` for several queries (one batched search)."""
        if identity is not None:
            check_identity(self.identity, identity.identity() if isinstance(identity, TemplateDescriptor)
                           else dict(identity), "the query", "describe it with the index's parameters "
                           "(`template-descriptor index info` lists them), or query with the mesh itself")
        if len(self) == 0:
            raise ShapeIndexError("the index is empty; add models with ShapeIndex.add or `index add`")
        rows = []
        for q in queries:
            if isinstance(q, (Mesh, str, os.PathLike)):
                rows.append(self.describe(q))
            else:
                rows.append(np.asarray(q, dtype=np.float64).reshape(-1))
        stacked = np.vstack([r[None, :] if r.ndim == 1 else r for r in rows]) if rows else np.zeros((0, self.dim))
        Q = as_queries(stacked, self.dim)
        if rerank:
            return [self._reranked(q, int(k), search) for q in Q]
        dist, idx = self._get_searcher(search).search(Q, min(int(k), len(self)))
        return [[Hit(self.names[j], self.paths[j], float(d), int(j)) for d, j in zip(dr, ir) if j >= 0]
                for dr, ir in zip(dist, idx)]

    def _reranker(self, search: str | None):
        """The diffusion re-ranker on the collection's k-NN graph, built once.

        One family: the neighbours come from the index's own (Euclidean) search.  Several families:
        each family's distance matrix with its metric (``retrieval.METRICS``), fused with
        query-adaptive weights (``retrieval.fuse``), then the graph of the fused matrix; this is
        dense, so for at most :data:`RERANK_FUSED_MAX` models.
        """
        if self._rr is None:
            kk = min(int(retrieval.RERANK_K), len(self) - 1)
            if kk < 1:
                raise ShapeIndexError("re-ranking needs at least two models in the index")
            slices = self.estimator.family_slices()
            if len(slices) > 1:
                if len(self) > RERANK_FUSED_MAX:
                    raise ShapeIndexError(f"re-ranking fused families needs dense {len(self)}² distance matrices; "
                                          f"it is limited to {RERANK_FUSED_MAX} models (query without rerank)")
                mats = retrieval.family_distances({f: self.descriptors[:, sl] for f, sl in slices.items()})
                scales = [retrieval.robust_scale(D) for D in mats.values()]
                self._rr = (retrieval.Reranker(kk, retrieval.RERANK_ALPHA).fit(retrieval.fuse(mats)), scales)
                return self._rr
            dist, idx = self._get_searcher(search).search(self.descriptors, kk + 1)
            keep = (idx != np.arange(len(self))[:, None]) & (idx >= 0)
            order = np.argsort(~keep, axis=1, kind="stable")[:, :kk]  # each row's first kk others, in order
            nb_idx, nb_dist = np.take_along_axis(idx, order, 1), np.take_along_axis(dist, order, 1)
            if (nb_idx < 0).any():
                raise ShapeIndexError("the search returned fewer neighbours than the re-ranking graph needs")
            self._rr = (retrieval.Reranker(kk, retrieval.RERANK_ALPHA).fit_neighbors(nb_idx, nb_dist), None)
        return self._rr

    def _reranked(self, q: np.ndarray, k: int, search: str | None) -> list[Hit]:
        rr, scales = self._reranker(search)
        if scales is None:
            d = np.sqrt(np.einsum("ij,ij->i", self.descriptors - q, self.descriptors - q))  # to every model, exact
        else:
            slices = self.estimator.family_slices()
            blocks = {f: retrieval.distance_matrix(q[None, sl], self.descriptors[:, sl],
                                                   metric=retrieval.METRICS.get(f, "euclidean"))
                      for f, sl in slices.items()}
            d = retrieval.fuse(blocks, scales=scales)[0]
        order, values = rr.query(d, top=min(k, len(self)))
        return [Hit(self.names[j], self.paths[j], float(v), int(j)) for j, v in zip(order, values)]

    # ------------------------------------------------------------ files

    def info(self) -> dict:
        """What ``index info`` prints: size, parameters, format."""
        return {
            "format": FORMAT, "format_version": FORMAT_VERSION, "package_version": __version__,
            "n": len(self), "dim": self.dim, "identity": self.identity,
            "template_sources": _template_sources(self.estimator),
            "search": self.search, "search_used": resolve_search(self.search, len(self)),
            "created": self.created,
        }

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

    def save(self, path: str | os.PathLike) -> Path:
        """Write the index to a directory (see the module docstring), atomically.

        The data file is written first under a name derived from its content,
        then ``index.json`` is replaced in one ``os.replace``; a save that is
        killed leaves the previous index readable.
        """
        p = self.check_target(path)
        p.mkdir(parents=True, exist_ok=True)
        with _Lock(p):
            tmp = atomic_savez(p / ".data.npz.new", descriptors=self.descriptors,
                               names=np.array(self.names, dtype=np.str_).reshape(-1),
                               paths=np.array(self.paths, dtype=np.str_).reshape(-1),
                               sha256=np.array(self.sha256, dtype=np.str_).reshape(-1))
            sha = file_sha256(tmp)
            data = f"data-{sha[:12]}.npz"
            os.replace(tmp, p / data)  # named by its content: an older manifest never names it
            faiss_entry = None
            if resolve_search(self.search, len(self)) == "faiss":
                blob = self._get_searcher("faiss").to_bytes()
                fsha = hashlib.sha256(blob).hexdigest()
                faiss_entry = {"file": f"faiss-{fsha[:12]}.bin", "sha256": fsha, **FAISS_PARAMS,
                               "faiss_version": __import__("faiss").__version__}
                atomic_write(p / faiss_entry["file"], lambda fh: fh.write(blob))
            manifest = {
                "format": FORMAT, "format_version": FORMAT_VERSION, "package_version": __version__,
                "identity": self.identity, "template_sources": _template_sources(self.estimator),
                "n": len(self), "dim": self.dim, "search": self.search,
                "data": data, "data_sha256": sha, "faiss": faiss_entry, "created": self.created, "updated": _now(),
            }
            atomic_write_text(p / "index.json", json.dumps(manifest, indent=1, sort_keys=True) + "\n",
                              sync_dir=True)  # the commit point
            keep = {data, faiss_entry["file"] if faiss_entry else None}
            for q in p.iterdir():  # data of earlier versions, leftovers of killed saves
                if q.name not in keep and (q.name.startswith("data-") and q.suffix == ".npz"
                                           or q.name.startswith("faiss-") and q.suffix == ".bin"
                                           or q.name.startswith(".") and q.suffix in (".tmp", ".new")):
                    q.unlink(missing_ok=True)
            if faiss_entry:
                self._faiss_stored = (p / faiss_entry["file"], faiss_entry)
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
        try:
            data = p / str(m["data"])
            ident = m["identity"]
            n, dim = int(m["n"]), int(m["dim"])
            if Path(m["data"]).name != m["data"]:
                raise ValueError(f"data file name {m['data']!r}")
            if not data.is_file():
                raise ValueError(f"its data file {data.name} is missing")
            if file_sha256(data) != m["data_sha256"]:
                raise ValueError(f"{data.name} does not match its checksum")
            with np.load(data, allow_pickle=False) as z:
                D, names, paths, shas = z["descriptors"], z["names"], z["paths"], z["sha256"]
            if D.dtype != np.float64 or D.shape != (n, dim) or not np.isfinite(D).all():
                raise ValueError(f"descriptors of shape {D.shape}, dtype {D.dtype}, "
                                 f"expected ({n}, {dim}) float64, finite")
            sources = m.get("template_sources") or ident["templates"]
            estimator = TemplateDescriptor.from_identity({**ident, "templates": sources})
        except IndexFormatError:
            raise
        except (KeyError, TypeError, ValueError, OSError, TemplateDescriptorError) as exc:
            raise IndexFormatError(f"{p}: corrupt index ({type(exc).__name__}: {exc}); "
                                   "rebuild it with `index build`") from None
        idx = cls(D, names.tolist(), paths.tolist(), estimator, sha256=shas.tolist(), search=m.get("search", "auto"),
                  identity=ident, created=m.get("created"))
        entry = m.get("faiss")
        if isinstance(entry, dict) and Path(str(entry.get("file", ""))).name == entry.get("file"):
            idx._faiss_stored = (p / entry["file"], entry)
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
