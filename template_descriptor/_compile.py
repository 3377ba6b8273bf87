"""Compilation of the package's kernels: on-disk cache, and one line when it must be filled.

Private module.  Every compiled kernel of the package is a numba dispatcher
with ``cache=True``: the machine code is written next to the sources (in
``__pycache__``, or under ``$NUMBA_CACHE_DIR``) the first time a kernel runs,
and later processes load it instead of compiling (about 15-20 s for the
mean-value kernels on two cores).  :func:`announce` prints one line to stderr,
once per process, when a kernel about to run has no usable cache entry yet
(its cache index is missing or was written for another version of the source),
so that the first run's pause is explained; it never prints when the cache is
warm.  ``tests/test_compile_cache.py`` checks that a second process compiles
nothing.
"""

from __future__ import annotations

import sys
import threading

__all__ = ["cache_is_cold", "announce", "MESSAGE"]

#: The line :func:`announce` prints (once per process, only with a cold cache).
MESSAGE = ("template-descriptor: compiling the kernels once (up to a minute); "
           "later runs load them from numba's on-disk cache")

_lock = threading.Lock()
_announced = False
_checked: set[int] = set()


def cache_is_cold(dispatcher) -> bool:
    """True when ``dispatcher`` (a numba ``@njit(cache=True)`` function) has no fresh on-disk cache index.

    Reads the small index file only (no compilation, no machine code loaded).
    A dispatcher without caching counts as cold; any failure to read the
    index counts as warm (no message rather than a wrong one).
    """
    cache = getattr(dispatcher, "_cache", None)
    cache_file = getattr(cache, "_cache_file", None)
    if cache_file is None:  # NullCache: cache=False
        return True
    try:
        return not cache_file._load_index()
    except Exception:  # noqa: BLE001 -- a private numba API: never let it break a computation
        return False


def announce(*dispatchers) -> None:
    """Print :data:`MESSAGE` to stderr once per process if a dispatcher's on-disk cache is cold.

    Cheap after the first call for the same dispatchers (their state is
    remembered), so it can sit in front of every kernel call.
    """
    global _announced
    if _announced:
        return
    with _lock:
        todo = [d for d in dispatchers if id(d) not in _checked]
        if not todo or _announced:
            return
        cold = any(cache_is_cold(d) for d in todo)
        _checked.update(id(d) for d in todo)
        if cold:
            _announced = True
            print(MESSAGE, file=sys.stderr, flush=True)
