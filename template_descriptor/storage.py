"""Files: descriptor ``.npz`` output, the per-model descriptor cache, atomic writes.

Everything is written atomically (a temporary file in the same folder, then
``os.replace``), so an interrupted run leaves either nothing or the previous
file.  Nothing is ever loaded with pickles (``allow_pickle=False``), and a
cache entry is used only after its shape, dtype, package version and source
checksum have been checked.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import __version__
from .errors import CacheError

if TYPE_CHECKING:  # pragma: no cover
    from .batch import BatchResult
    from .params import TemplateDescriptor

log = logging.getLogger(__name__)

__all__ = [
    "atomic_savez",
    "check_writable",
    "current_umask",
    "file_sha256",
    "default_cache_dir",
    "save_descriptors",
    "family_key",
    "load_descriptors",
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
    OSError
        Naming the folder and what to do.
    """
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(prefix=f".{p.name}.", suffix=".probe", dir=p.parent):
            pass
    except OSError as exc:
        raise OSError(f"cannot write {p} ({exc.strerror or exc}); choose another output path") from None
    if p.is_dir():
        raise OSError(f"{p} is a folder; give a file name such as {p / 'descriptors.npz'}")
    return p


def atomic_savez(path: str | os.PathLike, **arrays: Any) -> Path:
    """``np.savez`` to ``path`` atomically (temporary file + rename)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        os.fchmod(fd, 0o666 & ~current_umask())  # mkstemp makes 0600; the file gets the user's umask
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return p


def family_key(family: str) -> str:
    """The ``.npz`` key of one family's descriptors: ``family_template``, ``family_shape_dna``, ``family_d2``."""
    return "family_" + family.replace("-", "_")


def save_descriptors(path: str | os.PathLike, result: BatchResult, est: TemplateDescriptor) -> Path:
    """Write a batch's descriptors, readable with ``np.load(path, allow_pickle=False)``.

    Fields: ``descriptors`` (n × d float64, every family concatenated), one ``family_<name>`` array
    per family (:func:`family_key`), ``families``, ``names`` (n, unique, unicode), ``paths`` (n, relative to
    ``root``, the inputs' common folder), ``templates`` (k, unicode),
    ``mapping`` (str), ``N`` (int), ``version`` (str), ``params`` (JSON str of
    :meth:`TemplateDescriptor.identity`), ``failed_names`` and ``failed_reasons`` (unicode, possibly empty),
    ``repairs`` (n, JSON of each row's repair report; ``""`` for rows from the cache).
    """
    failures = result.failures or []
    families = {family_key(f): np.asarray(result.family(f), dtype=np.float64) for f in result.family_columns}
    return atomic_savez(
        path,
        descriptors=np.asarray(result.descriptors, dtype=np.float64),
        **families,
        families=np.array(list(result.family_columns), dtype=np.str_),
        names=np.array(result.names, dtype=np.str_).reshape(-1),
        paths=np.array(result.paths, dtype=np.str_).reshape(-1),
        root=np.array(result.root),
        templates=np.array([t.name for t in est.template_objects()] if "template" in est.families else [],
                           dtype=np.str_),
        mapping=np.array(est.mapping),
        N=np.array(int(est.n_coefficients)),
        version=np.array(__version__),
        params=np.array(json.dumps(est.identity(), sort_keys=True)),
        failed_names=np.array([f[0] for f in failures], dtype=np.str_).reshape(-1),
        failed_reasons=np.array([f[1] for f in failures], dtype=np.str_).reshape(-1),
        repairs=np.array(result.repairs or [""] * len(result.names), dtype=np.str_).reshape(-1),
    )


def load_descriptors(path: str | os.PathLike) -> dict:
    """Read a file written by :func:`save_descriptors` (no pickles)."""
    with np.load(path, allow_pickle=False) as z:
        out = {k: z[k] for k in z.files}
    for k in ("mapping", "version", "params", "root"):
        if k in out:
            out[k] = str(out[k])
    if "N" in out:
        out["N"] = int(out["N"])
    out["names"] = [str(s) for s in out.get("names", [])]
    out["paths"] = [str(s) for s in out.get("paths", [])]
    out["repairs"] = [str(s) for s in out.get("repairs", [])]
    return out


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

    def get(self, key: str, source: Path, N: int) -> np.ndarray | None:
        p = self.path(key)
        if not p.is_file():
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                d = z["descriptor"]
                version, sha = str(z["version"]), str(z["source_sha256"])
            if d.dtype != np.float64 or d.shape != (N,):
                raise CacheError(f"shape {d.shape} / dtype {d.dtype}, expected ({N},) float64")
            if version != __version__:
                raise CacheError(f"written by version {version}, this is {__version__}")
            if sha != self._source_sha(source):
                raise CacheError("source checksum differs")
            if not np.all(np.isfinite(d)):
                raise CacheError("non-finite values")
            return d
        except Exception as exc:  # any unreadable entry (corrupt zip, a pickle, a plain .npy) is recomputed
            log.warning("cache entry %s ignored (%s: %s); recomputing", p.name, type(exc).__name__, exc)
            return None

    def put(self, key: str, descriptor: np.ndarray, source: Path) -> None:
        atomic_savez(
            self.path(key),
            descriptor=np.asarray(descriptor, dtype=np.float64),
            version=np.array(__version__),
            source_sha256=np.array(self._source_sha(source)),
        )
