"""The descriptor file: what ``describe`` writes and ``query`` reads, an ``.npz`` without pickles.

Fields: ``descriptors`` (n × d float64, every family concatenated), one ``family_<name>`` array per
family (:func:`family_key`), ``families``, ``names`` (n, unique, unicode), ``paths`` (n, relative to
``root``, the inputs' common folder), ``templates`` (k, unicode), ``mapping`` (str), ``n_harmonics``
(int), ``version`` (str), ``params`` (JSON str of
:meth:`TemplateDescriptor.identity <template_descriptor.estimator.TemplateDescriptor.identity>`),
``failed_names`` and ``failed_reasons`` (unicode, possibly empty), ``repairs`` (n, JSON of each
row's repair report; ``""`` for rows from the cache), ``missing`` (n × len(families) bool: the families
that could not describe each model, e.g. the template family of a model no repair closes; their columns
are NaN in ``descriptors`` and ``family_<name>``, and the row's repair record says why under ``meshes``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from . import __version__
from .batch import BatchResult
from .estimator import TemplateDescriptor
from .storage import atomic_savez

__all__ = ["family_key", "save_descriptors", "load_descriptors"]


def family_key(family: str) -> str:
    """The ``.npz`` key of one family's descriptors: ``family_template``, ``family_shape_dna``, ``family_d2``."""
    return "family_" + family.replace("-", "_")


def save_descriptors(path: str | os.PathLike, result: BatchResult, estimator: TemplateDescriptor) -> Path:
    """Write a batch's descriptors (atomically), readable with ``np.load(path, allow_pickle=False)``."""
    failures = result.failures or []
    families = {family_key(f): np.asarray(result.family(f), dtype=np.float64) for f in result.family_columns}
    names = [t.name for t in estimator.template_objects()] if "template" in estimator.families else []
    return atomic_savez(
        path,
        descriptors=np.asarray(result.descriptors, dtype=np.float64),
        **families,
        families=np.array(list(result.family_columns), dtype=np.str_),
        names=np.array(result.names, dtype=np.str_).reshape(-1),
        paths=np.array(result.paths, dtype=np.str_).reshape(-1),
        root=np.array(result.root),
        templates=np.array(names, dtype=np.str_),
        mapping=np.array(estimator.mapping),
        n_harmonics=np.array(int(estimator.n_harmonics)),
        version=np.array(__version__),
        params=np.array(json.dumps(estimator.identity(), sort_keys=True)),
        failed_names=np.array([f[0] for f in failures], dtype=np.str_).reshape(-1),
        failed_reasons=np.array([f[1] for f in failures], dtype=np.str_).reshape(-1),
        repairs=np.array(result.repairs or [""] * len(result.names), dtype=np.str_).reshape(-1),
        missing=np.asarray(result.missing, dtype=bool).reshape(len(result.names), len(result.family_columns)),
    )


def load_descriptors(path: str | os.PathLike) -> dict:
    """Read a file written by :func:`save_descriptors` (no pickles): arrays, with strings and ints unwrapped."""
    with np.load(path, allow_pickle=False) as z:
        out = {k: z[k] for k in z.files}
    for k in ("mapping", "version", "params", "root"):
        if k in out:
            out[k] = str(out[k])
    if "n_harmonics" in out:
        out["n_harmonics"] = int(out["n_harmonics"])
    for k in ("names", "paths", "repairs"):
        out[k] = [str(s) for s in out.get(k, [])]
    return out
