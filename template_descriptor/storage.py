"""Files: the one atomic writer, checksums, and the per-model descriptor cache.

Everything the package writes goes through :func:`atomic_write` (a temporary
file in the same folder, synced, then ``os.replace``), so an interrupted run
leaves either nothing or the previous file, and every file gets the
permissions the user's umask gives (``mkstemp`` alone would make them 0600).
Nothing is ever loaded with pickles (``allow_pickle=False``), and a cache entry
is used only after its shape, dtype, package version and source checksum have
been checked.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

from . import __version__
from .errors import CacheError, OutputError

log = logging.getLogger(__name__)

__all__ = [
    "atomic_write",
    "atomic_savez",
    "atomic_write_text",
    "check_writable",
    "current_umask",
    "file_sha256",
    "fsync_dir",
    "default_cache_dir",
    "DescriptorCache",
]


def default_cache_dir() -> Path:
    """Where the CLI caches descriptors: ``$TEMPLATE_DESCRIPTOR_CACHE``, else
    ``$XDG_CACHE_HOME/template-descriptor``, else ``~/.cache/template-descriptor``."""
    env = os.environ.get("TEMPLATE_DESCRIPTOR_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "template-descriptor"


def file_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def current_umask() -> int:
    """The process's umask (read by setting it and putting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def check_writable(path: str | os.PathLike) -> Path:
    """Fail now, before any computing, if a file cannot be written at ``path`` (its folder is created).

    Raises
    ------
    OutputError
        Naming the folder and what to do.
    """
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(prefix=f".{p.name}.", suffix=".probe", dir=p.parent):
            pass
    except OSError as exc:
        raise OutputError(f"cannot write {p} ({exc.strerror or exc}); choose another output path") from None
    if p.is_dir():
        raise OutputError(f"{p} is a folder; give a file name such as {p / 'descriptors.npz'}")
    return p


def fsync_dir(folder: str | os.PathLike) -> None:
    """Flush a folder's entries to disk (after a rename in it), where the system allows it."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: str | os.PathLike, write: Callable[[IO[bytes]], Any], *, sync_dir: bool = False) -> Path:
    """Write a file atomically: ``write(fh)`` fills a temporary file beside ``path``, which then replaces it.

    The file gets mode ``0o666 & ~umask``, as ``open`` would give it.  With ``sync_dir`` the folder is
    synced after the rename too (a commit point that must survive a power cut).
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        os.fchmod(fd, 0o666 & ~current_umask())  # mkstemp makes 0600; the file gets the user's umask
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    if sync_dir:
        fsync_dir(p.parent)
    return p


def atomic_savez(path: str | os.PathLike, **arrays: Any) -> Path:
    """``np.savez`` to ``path`` atomically (:func:`atomic_write`)."""
    return atomic_write(path, lambda fh: np.savez(fh, **arrays))


def atomic_write_text(path: str | os.PathLike, text: str, *, sync_dir: bool = False) -> Path:
    """UTF-8 text to ``path`` atomically (:func:`atomic_write`)."""
    return atomic_write(path, lambda fh: fh.write(text.encode("utf-8")), sync_dir=sync_dir)


class DescriptorCache:
    """Per-(model, template, mapping, parameters, version) descriptor cache in a folder.

    Parameters
    ----------
    folder : path
        Created if missing.

    Notes
    -----
    The key hashes the model file's SHA-256, the template's geometry and N,
    the mapping parameters and the package version; an entry stores the
    descriptor block with the version and the source checksum, and is used
    only when all of these check out (else it is recomputed and replaced).
    A block that could not be computed (a family missing for the model) is stored as NaNs with a
    non-empty ``missing`` reason; an entry is read as missing only then (a version without that key
    rejects it as non-finite and recomputes it, never reads NaNs as a descriptor).
    """

    def __init__(self, folder: str | os.PathLike) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._sha: dict[tuple, str] = {}

    def _source_sha(self, source: Path) -> str:
        p = source.resolve()
        st = p.stat()
        k = (p, st.st_mtime_ns, st.st_size)
        if k not in self._sha:
            self._sha[k] = file_sha256(p)
        return self._sha[k]

    def key(self, source: Path, tag: str, params: dict) -> str:
        """Cache key of a model file, a block tag (a template fingerprint, a peer's name) and parameters."""
        payload = json.dumps(
            {"source": self._source_sha(source), "tag": tag, "params": params,
             "version": __version__},
            sort_keys=True,
        )
        return hashlib.sha256(payload.encode()).hexdigest()[:32]

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.npz"

    def get(self, key: str, source: Path, N: int) -> tuple[np.ndarray, str] | None:
        """The cached block ``(descriptor, repair record JSON)`` of a key, or None when missing or unusable."""
        p = self.path(key)
        if not p.is_file():
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                d = z["descriptor"]
                version, sha = str(z["version"]), str(z["source_sha256"])
                repair = str(z["repair"]) if "repair" in z.files else ""
                missing = str(z["missing"]) if "missing" in z.files else ""
            if d.dtype != np.float64 or d.shape != (N,):
                raise CacheError(f"shape {d.shape} / dtype {d.dtype}, expected ({N},) float64")
            if version != __version__:
                raise CacheError(f"written by version {version}, this is {__version__}")
            if sha != self._source_sha(source):
                raise CacheError("source checksum differs")
            if missing and not np.isnan(d).all():
                raise CacheError(f"marked missing ({missing}) but holds values")
            if not missing and not np.all(np.isfinite(d)):
                raise CacheError("non-finite values")
            return d, repair
        except Exception as exc:  # any unreadable entry (corrupt zip, a pickle, a plain .npy) is recomputed
            log.warning("cache entry %s ignored (%s: %s); recomputing", p.name, type(exc).__name__, exc)
            return None

    def put(self, key: str, descriptor: np.ndarray, source: Path, repair: str = "", missing: str = "") -> None:
        """Store one block of a model with the model's repair record (JSON); ``missing``: why the block is
        missing (its values are then NaN)."""
        extra = {"missing": np.array(missing)} if missing else {}
        atomic_savez(
            self.path(key),
            descriptor=np.asarray(descriptor, dtype=np.float64),
            version=np.array(__version__),
            source_sha256=np.array(self._source_sha(source)),
            repair=np.array(repair),
            **extra,
        )
