"""Batches: many models through the descriptor blocks, with a per-model cache, worker processes and failures.

:func:`describe_blocks_batch` loads, checks and normalizes each model at most
once (not at all when every block is cached), computes the blocks that are
missing, and collects the models that fail instead of stopping.  Results do
not depend on the number of workers: every kernel sums in a fixed order.
"""

from __future__ import annotations

import functools
import json
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .budget import FACE_BUDGET
from .descriptor import family_columns
from .errors import ParameterError, TemplateDescriptorError, UnknownKeyError
from .mesh import Mesh
from .pipeline import check_blocks, describe_model, is_missing
from .repair import REPAIR_REVISION
from .storage import DescriptorCache

log = logging.getLogger(__name__)

#: The format of a cached block and its record, part of the cache keys: 2 since blocks may be stored
#: missing (NaN, with a ``missing`` reason) and records name each family's mesh (``RepairReport.meshes``);
#: entries of format 1 (records without ``meshes``) are never read as rows of this format.
ROW_FORMAT = 2

__all__ = ["ROW_FORMAT", "BatchResult", "failure_reason", "missing_mask", "record_line", "describe_blocks_batch",
           "model_names", "progress_bar", "repair_steps", "repair_summary"]


@dataclass
class BatchResult:
    """What :func:`describe_blocks_batch` returns.

    Attributes
    ----------
    descriptors : (n_ok, d) ndarray
        One row per model that succeeded, in input order: every block, concatenated.
    names : list of str
        Their names (file stems, or ``mesh.name``).
    failures : list of (name, reason)
        Models that could not be described, with the error message.
    cached : int
        How many rows came entirely from the cache.
    family_columns : dict of str to slice
        The columns of each descriptor family in ``descriptors``.
    paths : list of str
        For each row, the model file's path relative to the inputs' common folder (``""`` for a Mesh).
    warnings : list of (name, message)
        Models described, but whose descriptor looks wrong (all zero or constant: a flat or degenerate model?).
    root : str
        The inputs' common folder, to which ``paths`` are relative.
    repairs : list of str
        For each row, what repair did (:meth:`RepairReport.to_json
        <template_descriptor.repair.RepairReport.to_json>`; a row from the cache has its stored record).
    missing : (n_ok, n_families) bool ndarray
        ``missing[i, f]``: family f (in ``family_columns`` order) could not describe model i (a model no
        repair closes has no mean-value blocks); its columns in ``descriptors`` are NaN and the
        record's ``meshes`` says why.  All False when every family described every model.
    """

    descriptors: np.ndarray
    names: list[str]
    failures: list[tuple[str, str]] = field(default_factory=list)
    cached: int = 0
    family_columns: dict[str, slice] = field(default_factory=dict)
    paths: list[str] = field(default_factory=list)
    warnings: list[tuple[str, str]] = field(default_factory=list)
    root: str = ""
    repairs: list[str] = field(default_factory=list)
    missing: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.missing is None:
            self.missing = missing_mask(self.descriptors, self.family_columns)

    def repair_summary(self) -> str:
        """One line counting the models per repair step (:func:`repair_summary`)."""
        return repair_summary(self.repairs)

    def family(self, name: str) -> np.ndarray:
        """The (n_ok, d_family) descriptors of one family."""
        try:
            return self.descriptors[:, self.family_columns[name]]
        except KeyError:
            raise UnknownKeyError(f"no family {name!r} in this batch; it has "
                                  f"{', '.join(self.family_columns)}") from None


_STEP_WORDS = {"none": "as they were", "basic": "cleaned (basic)", "meshfix": "closed by MeshFix",
               "remesh": "remeshed watertight", "unrecorded": "without a record"}


def missing_mask(descriptors: np.ndarray, family_columns: dict[str, slice]) -> np.ndarray:
    """(n, n_families) bool: which families are missing for each row (their columns all NaN)."""
    D = np.asarray(descriptors, dtype=np.float64)
    if not family_columns:
        return np.zeros((D.shape[0], 0), dtype=bool)
    return np.stack([np.isnan(D[:, sl]).all(axis=1) & (sl.stop > sl.start) for sl in family_columns.values()],
                    axis=1)


def failure_reason(item, message: str) -> str:
    """``PATH: reason``: a failed model's message led by its file as given (a Mesh: its name), whatever
    label the message began with (``mesh 'nan': …``, the path, none)."""
    if isinstance(item, Mesh):
        label, heads = item.name or "mesh", [f"mesh {item.name!r}: ", f"{item.name}: "] if item.name else ["mesh: "]
    else:
        label = str(item)
        stem = Path(item).stem
        heads = [f"{label}: ", f"{Path(item).absolute()}: ", f"mesh {stem!r}: ", f"mesh {Path(item).name!r}: ",
                 f"{stem}: "]
    text = str(message)
    stripped = True
    while stripped:  # a message may carry its model's label more than once (``path: mesh 'x': …``)
        stripped = False
        for h in heads:
            if text.startswith(h):
                text, stripped = text[len(h):], True
    return f"{label}: {text}"


def repair_steps(records: Sequence[str]) -> dict[str, int]:
    """How many of the repair records (JSON) took each step: ``{"none": …, "basic": …, "meshfix": …, …}``."""
    from .repair import RepairReport

    out: dict[str, int] = {}
    for r in records:
        step = RepairReport.from_dict(json.loads(r)).step if r else "unrecorded"
        out[step] = out.get(step, 0) + 1
    return out


def record_line(record: str) -> str:
    """One short human line from a model's repair record (JSON): which mesh each family saw
    (``meshes: template remeshed; shape-dna, d2 as is``), else the step taken; ``""`` without a record."""
    from .repair import RepairReport

    if not record:
        return ""
    try:
        rep = RepairReport.from_dict(json.loads(record))
    except (ValueError, TypeError):
        return ""
    return rep.meshes_line() or f"repair: {_STEP_WORDS.get(rep.step, rep.step)}"


def repair_summary(records: Sequence[str]) -> str:
    """``repair: 143 as they were, 35 remeshed watertight, …``: the models per repair step, in one line."""
    from .repair import RepairReport

    steps = repair_steps(records)
    order = [k for k in _STEP_WORDS if k in steps] + sorted(k for k in steps if k not in _STEP_WORDS)
    text = "repair: " + ", ".join(f"{steps[k]} {_STEP_WORDS.get(k, k)}" for k in order)
    lacking: dict[str, int] = {}
    for r in records:
        for fam in (RepairReport.from_dict(json.loads(r)).missing if r else {}):
            lacking[fam] = lacking.get(fam, 0) + 1
    if lacking:
        text += "; kept without a family (no repair closes them): " + ", ".join(
            f"{k} missing for {v}" for k, v in lacking.items())
    return text


def model_names(items: Sequence[Mesh | str | os.PathLike]) -> tuple[list[str], list[str], str]:
    """Unique names and relative paths of a batch's models.

    A file's name is its stem where that stem is unique in the batch, else its path relative to the
    files' common folder (``a/1.off``, ``a/sub/1.off`` and ``a/sub/1.obj`` are ``1.off``, ``sub/1.off``
    and ``sub/1.obj``); a Mesh is named by ``mesh.name`` (or ``mesh-i``), with ``#k`` added to repeats.

    Returns
    -------
    names, paths : list of str
        ``paths[i]`` is the relative path (POSIX), or ``""`` for a Mesh.
    root : str
        The common folder (absolute; ``""`` when there are no files).
    """
    files = [Path(it).absolute() for it in items if not isinstance(it, Mesh)]
    root = Path(os.path.commonpath([str(f.parent) for f in files])) if files else Path()
    stems = [f.stem for f in files]
    names, paths = [], []
    for i, it in enumerate(items):
        if isinstance(it, Mesh):
            names.append(it.name or f"mesh-{i}")
            paths.append("")
            continue
        f = Path(it).absolute()
        rel = f.relative_to(root).as_posix()
        names.append(f.stem if stems.count(f.stem) == 1 else rel)
        paths.append(rel)
    seen: dict[str, int] = {}
    for i, n in enumerate(names):  # the same file given twice, or Meshes with one name
        seen[n] = seen.get(n, 0) + 1
        if seen[n] > 1:
            names[i] = f"{n}#{seen[n]}"
    return names, paths, str(root) if files else ""


def _compute_blocks(item, blocks, repair: str = "auto", missing_ok: bool | None = None
                    ) -> tuple[bool, list[np.ndarray] | str, str]:
    """:func:`~template_descriptor.pipeline.describe_model` for a batch: never raises.

    Returns ``(True, blocks, repair report as JSON)`` or ``(False, reason, "")``, the reason led by the
    model's file (:func:`failure_reason`).  Every exception is caught, including those of native code raised
    into Python (libigl's ``MemoryError: std::bad_alloc`` on a malformed file), so one bad model never ends
    a batch.
    """
    try:
        values, report = describe_model(item, blocks, repair, missing_ok=missing_ok)
        return True, values, report.to_json()
    except TemplateDescriptorError as exc:
        return False, failure_reason(item, str(exc)), ""
    except Exception as exc:  # noqa: BLE001 - reported per model, with its type
        return False, failure_reason(item, f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__), ""


def progress_bar(total: int, *, initial: int = 0, desc: str = "", unit: str = "model", progress: bool = True):
    """A tqdm bar on stderr, shown only when ``progress`` and stderr is a terminal (never in logs)."""
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit=unit, leave=False,
                disable=None if progress else True)  # None: tqdm's own check for a terminal


def _exit_with_parent(parent: int) -> None:
    """End this worker when the process that started it dies (even by SIGKILL)."""
    import signal
    import threading

    try:  # Linux: the kernel sends SIGKILL when the parent exits
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        pass

    def watch() -> None:  # elsewhere, and as a second line: poll the parent
        import time

        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


#: The blocks of the batch a worker process serves (sent once per worker by :func:`_worker_init`).
_WORKER_BLOCKS: list = []


def one_thread() -> None:
    """Limit this process's compiled kernels, BLAS and OpenMP to one thread (a worker among several).

    SciPy ships its own OpenBLAS, loaded with ``scipy.sparse.linalg``: it is imported first so
    that ``threadpool_limits`` (threadpoolctl >= 3.5 knows these builds) reaches it too;
    otherwise ARPACK's BLAS calls in the Shape-DNA eigensolver start a second, spinning thread
    in every worker.
    """
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"  # for any BLAS or OpenMP library not loaded yet
    import numba
    import scipy.linalg  # noqa: F401 - load every BLAS before limiting them
    import scipy.sparse.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    numba.set_num_threads(1)
    threadpool_limits(1)  # the BLAS / OpenMP libraries already loaded


def prepare_blocks(blocks: Sequence) -> list:
    """The blocks with their templates' bases computed, so that sending them to workers sends the bases.

    A :class:`~template_descriptor.template.Template` computes its Laplace–Beltrami basis on first
    use and caches it on the object; a copy made before that (a pickle for a worker process or a
    Dask worker) would compute it again, once per model.  A template whose basis cannot be
    computed therefore fails the batch up front (with one worker, at its first model).
    """
    for b in blocks:
        T = getattr(b, "template", None)
        if T is not None:
            T.scale, T.f_T  # noqa: B018 - computes and caches the basis, its areas and f_T
    return list(blocks)


def _worker_init(parent: int, blocks: Sequence = ()) -> None:
    """Each worker process computes one model at a time on one thread, and ends with its parent."""
    global _WORKER_BLOCKS
    _exit_with_parent(parent)
    one_thread()
    _WORKER_BLOCKS = list(blocks)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s: %(name)s: %(message)s")


def _compute_in_worker(item, which: list[int], repair: str):
    """:func:`_compute_blocks` with the worker's blocks ``which`` (missing closed blocks allowed where the
    row has a block that takes an open mesh)."""
    return _compute_blocks(item, [_WORKER_BLOCKS[j] for j in which], repair,
                           any(not b.needs_closed for b in _WORKER_BLOCKS))


def _run_in_workers(order, items, todo, blocks, repair, workers, store, bar, names) -> None:
    """The models ``order`` in ``workers`` loky processes (joblib's), one model each at a time.

    loky starts its workers without re-running the caller's script, so a script without an
    ``if __name__ == "__main__":`` guard works; a worker that dies (killed, a crash in native code) ends
    the batch with an error naming the model, never a wait for ever.  The blocks (templates and
    their bases) go to each worker once, not with every model.
    """
    from concurrent.futures import as_completed

    from joblib.externals.loky import ProcessPoolExecutor
    from joblib.externals.loky.process_executor import BrokenProcessPool, TerminatedWorkerError

    with ProcessPoolExecutor(max_workers=workers, initializer=_worker_init,
                             initargs=(os.getpid(), prepare_blocks(blocks))) as pool:
        futures = {pool.submit(_compute_in_worker, items[i], todo[i], repair): i for i in order}
        try:
            for fut in as_completed(futures):
                store(futures[fut], fut.result())
                bar.update()
        except (BrokenProcessPool, TerminatedWorkerError) as exc:
            busy = [names[futures[f]] for f in futures if not f.done() or f.exception() is not None][:3]
            for f in futures:
                f.cancel()
            raise TemplateDescriptorError(
                f"a worker process died while describing {', '.join(busy) or 'a model'} ({type(exc).__name__}: "
                f"{str(exc).splitlines()[0] if str(exc) else 'no message'}); the models finished before are "
                "kept in the cache; rerun with one worker (--workers 1) to see that model's own error") from None


def describe_blocks_batch(
    items: Sequence[Mesh | str | os.PathLike],
    blocks: Sequence,
    *,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
    on_error: str = "collect",
    desc: str = "describe",
    workers: int = 1,
    families: Sequence[str] | None = None,
    scheduler: str | None = None,
    repair: str = "auto",
) -> BatchResult:
    """Blocks (:func:`~template_descriptor.descriptor.describe_blocks`) of many models.

    Parameters
    ----------
    items : sequence of Mesh or paths
    blocks : sequence
        The descriptor blocks (``TemplateDescriptor.blocks()``); each row concatenates them.
    cache_dir : path, optional
        Folder of per-(model file, block tag, block parameters, version) ``.npz`` files; blocks
        already there are not recomputed (an interrupted run resumes).  Entries are checked before use.
    progress : bool, default True
        A tqdm progress bar, on a terminal (:func:`progress_bar`).
    on_error : {"collect", "raise"}
        ``"collect"``: record a failing model in ``failures`` and go on;
        ``"raise"``: raise a :class:`TemplateDescriptorError` naming it.
    desc : str
        The progress bar's label.
    workers : int, default 1
        1: models one after the other, each using every core in the compiled
        kernels.  k > 1: k processes, one model each on one thread, which also
        spreads loading and normalization over the cores.  Results are
        bit-identical either way.
    families : sequence of str, optional
        Family names in block order, for ``BatchResult.family_columns`` (default: from the blocks).
    scheduler : str, optional
        ``local:N`` or a Dask scheduler address: one task per model on a Dask cluster instead of
        ``workers`` (:mod:`template_descriptor.cluster`); results are bit-identical.
    repair : {"none", "basic", "auto", "full"}, default "auto"
        Mesh repair before normalization (:func:`~template_descriptor.pipeline.describe_model`).

    Returns
    -------
    BatchResult
    """
    if on_error not in ("collect", "raise"):
        raise ParameterError(f"on_error must be 'collect' or 'raise', got {on_error!r}")
    if int(workers) < 1:
        raise ParameterError(f"workers must be at least 1, got {workers}")
    items = list(items)
    cache = DescriptorCache(cache_dir) if cache_dir is not None else None
    n, nb = len(items), len(blocks)
    cached_reports: dict[int, str] = {}
    out: list[list[np.ndarray | None]] = [[None] * nb for _ in range(n)]
    keys: list[list[str | None]] = [[None] * nb for _ in range(n)]
    if cache is not None:
        for i, item in enumerate(items):
            if isinstance(item, Mesh) or not Path(item).is_file():
                continue
            for j, b in enumerate(blocks):
                keys[i][j] = cache.key(Path(item), b.tag, {**b.params(), "repair": repair,
                                                           "repair_revision": REPAIR_REVISION,
                                                           "row_format": ROW_FORMAT,
                                                           "face_budget": FACE_BUDGET})
                hit = cache.get(keys[i][j], Path(item), b.width)
                if hit is not None:
                    out[i][j] = hit[0]
                    cached_reports.setdefault(i, hit[1])
    todo = {i: [j for j in range(nb) if out[i][j] is None] for i in range(n)}
    todo = {i: js for i, js in todo.items() if js}
    n_cached = n - len(todo)
    errors: dict[int, str] = {}
    reports: dict[int, str] = {i: r for i, r in cached_reports.items() if i not in todo}

    names, rel_paths, root = model_names(items)

    def store(i: int, result: tuple[bool, list[np.ndarray] | str, str]) -> None:
        ok, value, *report = result  # a task lost on a cluster gives (False, reason)
        reports[i] = report[0] if report else ""
        if not ok:
            value = failure_reason(items[i], str(value))  # a task lost on a cluster: led by the file too
            if on_error == "raise":
                raise TemplateDescriptorError(str(value))  # led by the model's file (failure_reason)
            log.info("%s: %s", names[i], value)  # reported once, in BatchResult.failures
            errors[i] = value  # type: ignore[assignment]
            return
        if reports[i] and cached_reports.get(i):  # some blocks from the cache: their families' meshes too
            rec, had = json.loads(reports[i]), json.loads(cached_reports[i]).get("meshes", {})
            if any(k not in rec.get("meshes", {}) for k in had):
                rec["meshes"] = {**had, **rec.get("meshes", {})}
                reports[i] = json.dumps(rec, sort_keys=True)
        meshes = json.loads(reports[i]).get("meshes", {}) if reports[i] else {}
        for j, block in zip(todo[i], value):
            out[i][j] = block
            if keys[i][j] is not None:
                why = (meshes.get(blocks[j].family) or "missing") if is_missing(block) else ""
                cache.put(keys[i][j], block, Path(items[i]), reports[i], missing=why)

    open_row = any(not b.needs_closed for b in blocks)  # a row keeps a family when its closed blocks are missing
    bar = progress_bar(n, initial=n_cached, desc=desc, progress=progress)
    order = sorted(todo)
    if scheduler and order:
        from .cluster import DaskExecutor

        with DaskExecutor(scheduler) as ex:
            shared = ex.share(prepare_blocks(blocks))
            task = functools.partial(_compute_blocks, repair=repair, missing_ok=open_row)
            futures = {ex.submit(task, items[i], shared, todo[i]): i for i in order}
            for fut, result in ex.as_completed(futures):
                store(futures[fut], result)
                bar.update()
    elif int(workers) == 1 or len(order) < 2:
        for i in order:
            store(i, _compute_blocks(items[i], [blocks[j] for j in todo[i]], repair, open_row))
            bar.update()
    else:
        _run_in_workers(order, items, todo, blocks, repair, int(workers), store, bar, names)
    bar.close()

    rows, ok_names, ok_paths, failures, warnings, ok_repairs = [], [], [], [], [], []
    for i in range(n):
        if i in errors:
            failures.append((names[i], errors[i]))
            continue
        rows.append(np.concatenate(out[i]))
        ok_names.append(names[i])
        ok_paths.append(rel_paths[i])
        ok_repairs.append(reports.get(i, ""))
        warnings += [(names[i], w) for w in check_blocks(names[i], blocks, out[i])]
    width = sum(b.width for b in blocks)
    D = np.vstack(rows) if rows else np.zeros((0, width))
    cols = family_columns(blocks, families)
    return BatchResult(D, ok_names, failures, n_cached, cols, ok_paths, warnings, root, ok_repairs,
                       missing_mask(D, cols))
