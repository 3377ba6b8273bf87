"""Batches: many models through the descriptor blocks, with a per-model cache, worker processes and failures.

:func:`describe_blocks_batch` loads, checks and normalizes each model at most
once (not at all when every block is cached), computes the blocks that are
missing, and collects the models that fail instead of stopping.  Results do
not depend on the number of workers: every kernel sums in a fixed order.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import TemplateDescriptorError
from .mesh import Mesh, load_mesh, normalize, warn_if_several_pieces

log = logging.getLogger(__name__)

__all__ = ["BatchResult", "describe_blocks_batch"]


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
    """

    descriptors: np.ndarray
    names: list[str]
    failures: list[tuple[str, str]] = field(default_factory=list)
    cached: int = 0
    family_columns: dict[str, slice] = field(default_factory=dict)

    def family(self, name: str) -> np.ndarray:
        """The (n_ok, d_family) descriptors of one family."""
        try:
            return self.descriptors[:, self.family_columns[name]]
        except KeyError:
            raise KeyError(f"no family {name!r} in this batch; it has {', '.join(self.family_columns)}") from None


def _name(item) -> str:
    return item.name if isinstance(item, Mesh) else Path(item).stem


def _compute_blocks(item, blocks) -> tuple[bool, list[np.ndarray] | str]:
    """Load, check and normalize one model and compute its blocks: (True, blocks) or (False, reason)."""
    from .descriptor import describe_blocks

    try:
        M = item if isinstance(item, Mesh) else load_mesh(item)
        warn_if_several_pieces(M)
        return True, describe_blocks(normalize(M), blocks)
    except TemplateDescriptorError as exc:
        return False, str(exc)


def _worker_init() -> None:
    """Each worker process computes one model at a time on one thread (no oversubscription)."""
    import numba
    from threadpoolctl import threadpool_limits

    numba.set_num_threads(1)
    threadpool_limits(1)  # BLAS/OpenMP too (the eigensolvers of the peers)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s: %(name)s: %(message)s")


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
        A tqdm progress bar.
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

    Returns
    -------
    BatchResult
    """
    from tqdm.auto import tqdm

    from .descriptor import family_columns
    from .storage import DescriptorCache

    if on_error not in ("collect", "raise"):
        raise ValueError(f"on_error must be 'collect' or 'raise', got {on_error!r}")
    if int(workers) < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    items = list(items)
    cache = DescriptorCache(cache_dir) if cache_dir is not None else None
    n, nb = len(items), len(blocks)
    out: list[list[np.ndarray | None]] = [[None] * nb for _ in range(n)]
    keys: list[list[str | None]] = [[None] * nb for _ in range(n)]
    if cache is not None:
        for i, item in enumerate(items):
            if isinstance(item, Mesh) or not Path(item).is_file():
                continue
            for j, b in enumerate(blocks):
                keys[i][j] = cache.key(Path(item), b.tag, b.params())
                out[i][j] = cache.get(keys[i][j], Path(item), b.width)
    todo = {i: [j for j in range(nb) if out[i][j] is None] for i in range(n)}
    todo = {i: js for i, js in todo.items() if js}
    n_cached = n - len(todo)
    errors: dict[int, str] = {}

    def store(i: int, result: tuple[bool, list[np.ndarray] | str]) -> None:
        ok, value = result
        if not ok:
            if on_error == "raise":
                raise TemplateDescriptorError(f"{_name(items[i])}: {value}")
            log.warning("%s: %s", _name(items[i]), value)
            errors[i] = value  # type: ignore[assignment]
            return
        for j, block in zip(todo[i], value):
            out[i][j] = block
            if keys[i][j] is not None:
                cache.put(keys[i][j], block, Path(items[i]))

    bar = tqdm(total=n, initial=n_cached, desc=desc, unit="model", disable=not progress, leave=False)
    order = sorted(todo)
    if int(workers) == 1 or len(order) < 2:
        for i in order:
            store(i, _compute_blocks(items[i], [blocks[j] for j in todo[i]]))
            bar.update()
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=int(workers), mp_context=mp.get_context("spawn"),
                                 initializer=_worker_init) as pool:
            futures = [pool.submit(_compute_blocks, items[i], [blocks[j] for j in todo[i]]) for i in order]
            for i, fut in zip(order, futures):
                store(i, fut.result())
                bar.update()
    bar.close()

    rows, names, failures = [], [], []
    for i, item in enumerate(items):
        if i in errors:
            failures.append((_name(item), errors[i]))
        else:
            rows.append(np.concatenate(out[i]))
            names.append(_name(item))
    width = sum(b.width for b in blocks)
    D = np.vstack(rows) if rows else np.zeros((0, width))
    return BatchResult(D, names, failures, n_cached, family_columns(blocks, families))

