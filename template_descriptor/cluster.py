"""Descriptor extraction on a Dask cluster (``dask.distributed``): one task per model.

``scheduler`` (the ``--scheduler`` flag, a :class:`~template_descriptor.estimator.TemplateDescriptor`
parameter, checked by :func:`~template_descriptor.params.check_scheduler`) names where the tasks run:

* ``local:N`` -- a :class:`distributed.LocalCluster` of N worker processes on this machine,
  one thread each, started for the batch and closed after it;
* ``tcp://HOST:8786`` (or any address ``distributed.Client`` takes: ``tls://…``, ``ws://…``) --
  an existing cluster's scheduler, e.g. one started by dask-jobqueue on SLURM or by the Dask
  Kubernetes operator.  The model files must be readable at the same paths on the workers
  (a shared file system), and the workers need the same template-descriptor version.

Descriptors are bit-identical to a single process: every kernel sums in a fixed order, and each
task runs on one thread.  The batch around it (cache, failures, progress bar) is
:func:`template_descriptor.batch.describe_blocks_batch`'s.

Needs the optional extra ``cluster``: ``pip install 'template-descriptor[cluster]'``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from .errors import ParameterError, TemplateDescriptorError
from .params import check_scheduler

log = logging.getLogger(__name__)

__all__ = ["DaskExecutor"]

def _task(fn: Callable, item: Any, blocks: list, which: list[int]):
    """One model on a worker, on one thread (numba's thread count is per calling thread)."""
    import numba
    import scipy.linalg  # noqa: F401 - SciPy's own OpenBLAS is loaded with these: limit it too
    import scipy.sparse.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    numba.set_num_threads(1)
    with threadpool_limits(1):
        return fn(item, [blocks[j] for j in which])


class DaskExecutor:
    """A Dask client (and, for ``local:N``, its cluster) that runs one task per model.

    Parameters
    ----------
    scheduler : str
        ``local:N`` or a scheduler address (see the module docstring).
    timeout : float, default 30
        Seconds to wait for a remote scheduler.

    Raises
    ------
    TemplateDescriptorError
        If dask.distributed is not installed or the scheduler cannot be reached.
    """

    def __init__(self, scheduler: str, *, timeout: float = 30.0) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise TemplateDescriptorError("--scheduler needs dask.distributed: "
                                          "pip install 'template-descriptor[cluster]'") from None
        spec = check_scheduler(scheduler)
        if spec is None:
            raise ParameterError("no scheduler given")
        self.spec = spec
        self.cluster = None
        local = spec.startswith("local:")
        try:
            if not log.isEnabledFor(logging.DEBUG):  # Dask's own INFO lines (scheduler, nannies) only with --debug
                logging.getLogger("distributed").setLevel(logging.WARNING)
            if local:
                self.cluster = LocalCluster(n_workers=int(spec.split(":", 1)[1]), threads_per_worker=1, processes=True,
                                            dashboard_address=":0", silence_logs=logging.WARNING)
                self.client = Client(self.cluster)
            else:
                self.client = Client(spec, timeout=timeout)
        except (OSError, TimeoutError) as exc:
            self.close()
            raise TemplateDescriptorError(f"cannot reach the Dask scheduler at {spec} ({exc}); "
                                          "is the cluster running, and is the address right?") from None

    def __enter__(self) -> DaskExecutor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for obj in (getattr(self, "client", None), self.cluster):
            if obj is not None:
                try:
                    obj.close()
                except Exception as exc:  # noqa: BLE001 - closing must not hide the batch's own outcome
                    log.debug("closing %s: %s", obj, exc)

    def share(self, obj: Any):
        """Send ``obj`` to every worker once (the blocks); returns what to pass to :meth:`submit`."""
        return self.client.scatter(obj, broadcast=True, hash=False)

    def submit(self, fn: Callable, item: Any, blocks: Any, which: list[int]):
        """A task computing ``fn(item, [blocks[j] for j in which])`` on a worker."""
        return self.client.submit(_task, fn, item, blocks, list(which), pure=False)

    def as_completed(self, futures: Iterable) -> Iterator[tuple[Any, Any]]:
        """``(future, result)`` as tasks finish; a task that raised gives ``(False, reason)``
        (a model that kills its worker, a lost worker), so the batch records it and goes on."""
        from distributed import as_completed

        for fut in as_completed(list(futures)):
            try:
                result = fut.result()
            except Exception as exc:  # noqa: BLE001 - any task failure is that model's failure
                result = (False, f"the task failed on the cluster ({type(exc).__name__}: {exc})")
            yield fut, result
