"""The estimator :class:`TemplateDescriptor`: the parameters, the API and the orchestration of describing.

Every parameter is a row of :data:`~template_descriptor.params.PARAMS`; this class derives from that
table its keyword arguments (with ``get_params`` / ``set_params`` in scikit-learn's style), its
:meth:`~TemplateDescriptor.identity` (the JSON-able parameters that change descriptors: saved as
``params`` in the ``.npz`` files, part of every cache key, compared by a search index) and the
command-line flags (:meth:`~TemplateDescriptor.add_arguments`, :meth:`~TemplateDescriptor.from_args`).
One model is described by :mod:`template_descriptor.pipeline`, many by :mod:`template_descriptor.batch`.

Examples
--------
>>> from template_descriptor import TemplateDescriptor
>>> estimator = TemplateDescriptor(templates=["sphere", "hand"], tolerance=1e-6)
>>> estimator.get_params()["templates"]
('sphere', 'hand')
>>> estimator.set_params(mapping="shepard", alpha=3).identity()["alpha"]
3.0
"""

from __future__ import annotations

import argparse
import copy
import os
from collections.abc import Iterable
from typing import Any

import numpy as np

from . import __version__
from .batch import BatchResult, describe_blocks_batch
from .descriptor import family_blocks, family_columns, family_identity_tags
from .errors import ArgumentTypeError, ParameterError
from .families import check_families
from .mesh import Mesh
from .params import EVERY, PARAMS, Param, add_arguments, block_params, param
from .pipeline import check_blocks, describe_model
from .template import Template

__all__ = ["TemplateDescriptor", "describe"]

_BY_NAME = {p.name: p for p in PARAMS}


def _check(p: Param, value: Any) -> Any:
    """The row's check, and for ``families`` that each is a row of :data:`template_descriptor.families.FAMILIES`
    (``params`` cannot know the families: they import it)."""
    v = p.check(value)
    return check_families(v) if p.name == "families" else v


def _parameters_doc() -> str:
    """The Parameters section of :class:`TemplateDescriptor`'s docstring, written from the table."""
    lines = ["Parameters", "----------"]
    for p in PARAMS:
        d = p.default
        shown = "(" + ", ".join(map(repr, d)) + ")" if isinstance(d, tuple) else repr(d)
        lines += [f"{p.name} : default {shown}", f"    {p.help[0].upper()}{p.help[1:]}."]
    return "\n    ".join(lines)


class TemplateDescriptor:
    """The template based shape descriptor as a transformer: parameters in, one row per model out.

    {parameters}

    Notes
    -----
    Templates named by a string or path are loaded with N = ``n_harmonics``; a :class:`Template` object keeps
    its own N.  Every parameter is one row of :data:`~template_descriptor.params.PARAMS`: this class,
    :meth:`identity` (cache keys, saved metadata, index checks) and the CLI flags are derived from that
    table.  Values are checked when set; ``n_jobs``, ``scheduler`` and ``verbose`` change how the work
    runs, never its result.
    """

    __doc__ = __doc__.replace("{parameters}", _parameters_doc())

    def __init__(self, **params: Any) -> None:
        unknown = sorted(set(params) - set(_BY_NAME))
        if unknown:
            raise ArgumentTypeError(f"TemplateDescriptor got unknown parameters {', '.join(unknown)}; "
                                    f"parameters: {', '.join(_BY_NAME)}")
        for p in PARAMS:
            setattr(self, p.name, _check(p, params.get(p.name, p.default)))
        self._resolved: dict = {}

    # ---------------------------------------------------------- sklearn API
    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The parameters, by name (as scikit-learn's ``get_params``)."""
        return {p.name: getattr(self, p.name) for p in PARAMS}

    def set_params(self, **params: Any) -> TemplateDescriptor:
        """Set parameters (checked); returns ``self``."""
        for k, v in params.items():
            setattr(self, k, _check(param(k), v))
        if any(param(k).applies is not None for k in params):
            self._resolved = {}  # the templates may change; run-time settings keep them
        return self

    def with_runtime(self, **runtime: Any) -> TemplateDescriptor:
        """A copy with other run-time settings (``n_jobs``, ``scheduler``, ``verbose``; None keeps a value).

        The copy shares this object's loaded templates, so nothing is loaded again.
        """
        wrong = sorted(k for k in runtime if param(k).applies is not None)
        if wrong:
            raise ParameterError(f"with_runtime changes how the work runs, not the descriptors; "
                                 f"{', '.join(wrong)} would change them")
        other = copy.copy(self)
        other._resolved = dict(self._resolved)
        return other.set_params(**{k: v for k, v in runtime.items() if v is not None})

    def __repr__(self) -> str:
        changed = {p.name: getattr(self, p.name) for p in PARAMS if getattr(self, p.name) != p.default}
        return "TemplateDescriptor(" + ", ".join(f"{k}={v!r}" for k, v in changed.items()) + ")"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, TemplateDescriptor) and self.identity() == other.identity()

    __hash__ = None  # type: ignore[assignment]  # mutable

    # ---------------------------------------------------------- derived
    def template_objects(self) -> list[Template]:
        """The templates: names and files loaded with N = ``n_harmonics``; a :class:`Template` object
        keeps its own N.  Cached until a parameter changes."""
        if "templates" not in self._resolved:
            self._resolved["templates"] = [t if isinstance(t, Template) else Template.load(t, self.n_harmonics)
                                           for t in self.templates]
        return self._resolved["templates"]

    def _applies(self, p: Param) -> bool:
        if p.applies is None:
            return False
        if EVERY in p.applies:
            return True
        kinds = set(self.families) - {"template"}
        if "template" in self.families:
            kinds.add(self.mapping)
        return bool(kinds & set(p.applies))

    def identity(self) -> dict[str, Any]:
        """The JSON-able parameters that change the descriptors, and only those.

        Templates are named and fingerprinted (geometry and N), so two templates of the same name but
        other meshes differ, and the checksums of their harmonic bases are listed (``template_bases``),
        so descriptors expanded in another basis (one computed on another machine) are told apart.
        Used as the ``.npz`` ``params``, in cache keys and by the search index.
        """
        out: dict[str, Any] = {}
        for p in PARAMS:
            if not self._applies(p):
                continue
            if p.name == "templates":
                T = self.template_objects()
                out["templates"] = [t.name for t in T]
                out["template_fingerprints"] = [t.fingerprint() for t in T]
                out["template_bases"] = [t.basis.checksum for t in T]
            else:
                v = getattr(self, p.name)
                out[p.name] = list(v) if isinstance(v, tuple) else v
        for name, tag in family_identity_tags(self.families).items():  # a family's constants (views: its recipe)
            out[name] = tag
        out["version"] = __version__
        return out

    def block_params(self, kind: str) -> dict[str, Any]:
        """The parameters that change one block of kind ``kind`` (a mapping or a family): see
        :func:`~template_descriptor.params.block_params`."""
        return block_params(kind, self.get_params())

    @classmethod
    def from_identity(cls, identity: dict, **runtime: Any) -> TemplateDescriptor:
        """The object whose :meth:`identity` is ``identity`` (templates by name; fingerprints are not checked)."""
        kw = {k: v for k, v in identity.items() if k in _BY_NAME}
        return cls(**kw, **runtime)

    # ---------------------------------------------------------- work
    def blocks(self) -> list:
        """The descriptor blocks, in output order (see :mod:`template_descriptor.descriptor`)."""
        return family_blocks(self)

    def family_slices(self) -> dict[str, slice]:
        """Columns of each family in the rows of :meth:`transform`."""
        return family_columns(self.blocks(), self.families)

    def describe_one(self, mesh: Mesh, *, normalized: bool = False) -> np.ndarray:
        """The descriptor row of one model (repaired at ``repair``, normalized here unless ``normalized``).

        Under ``repair="auto"`` a model that no repair closes has NaN in the columns of the families that
        need a closed surface (the mean-value template blocks; :func:`~template_descriptor.pipeline.describe_model`).
        """
        if not isinstance(mesh, Mesh):
            raise ArgumentTypeError(f"need a Mesh, got {type(mesh).__name__}; use load_mesh(path) or Mesh(V, F)")
        blocks = self.blocks()
        out, _ = describe_model(mesh, blocks, self.repair, normalized=normalized)
        check_blocks(mesh.name or "mesh", blocks, out)
        return np.concatenate(out)

    def describe_batch(
        self,
        items: Iterable[Mesh | str | os.PathLike],
        *,
        cache_dir: str | os.PathLike | None = None,
        on_error: str = "collect",
        desc: str | None = None,
    ) -> BatchResult:
        """Describe many models with this object's parameters (cache, progress bar, failures collected).

        See :func:`template_descriptor.batch.describe_blocks_batch`.
        """
        return describe_blocks_batch(list(items), self.blocks(), cache_dir=cache_dir, progress=self.verbose,
                                     on_error=on_error, desc=desc or f"describe ({self.mapping})",
                                     workers=self.n_jobs, families=self.families, scheduler=self.scheduler,
                                     repair=self.repair)

    def transform(self, meshes: Iterable[Mesh | str | os.PathLike]) -> np.ndarray:
        """(n, d) descriptors of meshes or mesh files; raises on the first model that fails."""
        return self.describe_batch(meshes, on_error="raise").descriptors

    def fit(self, meshes: Any = None, y: Any = None) -> TemplateDescriptor:
        """Nothing to learn (scikit-learn compatibility); returns ``self``."""
        return self

    def fit_transform(self, meshes: Iterable, y: Any = None) -> np.ndarray:
        return self.transform(meshes)

    # ---------------------------------------------------------- CLI
    #: Add the flags of some parameters to an argparse parser: :func:`template_descriptor.params.add_arguments`.
    add_arguments = staticmethod(add_arguments)

    @classmethod
    def from_args(cls, args: argparse.Namespace, *, defaults: dict[str, Any] | None = None,
                  **overrides: Any) -> TemplateDescriptor:
        """The object from parsed flags (those :func:`~template_descriptor.params.add_arguments` added).

        ``defaults`` stand for parameters not given (a command's own defaults, e.g.
        :data:`~template_descriptor.params.INDEX_DEFAULTS`), ``overrides`` replace given ones.
        Invalid values raise :class:`~template_descriptor.errors.ParameterError`."""
        kw = dict(defaults or {})
        kw.update({p.name: getattr(args, p.name) for p in PARAMS if getattr(args, p.name, None) is not None})
        kw.update(overrides)
        return cls(**kw)


def describe(mesh: Mesh, templates: Any = "sphere", mapping: str = "mean-value", *, normalized: bool = False,
             **params: Any) -> np.ndarray:
    """The template based shape descriptor of a model: the one-call form of :class:`TemplateDescriptor`.

    Parameters
    ----------
    mesh : Mesh
        The model S (normalized here unless ``normalized=True``).
    templates : Template, name, path, or a list of them, default "sphere"
        One template gives N coefficients; k templates give their N-blocks
        concatenated in order.
    mapping : {"mean-value", "shepard", "projection"}
    normalized : bool, default False
        Skip normalization because ``mesh`` is already normalized.
    **params
        Any other parameter of :class:`TemplateDescriptor` (``alpha``, ``samples``, ``tolerance``,
        ``random_state``, ``families``, …).

    Returns
    -------
    FV : (d,) float64
        For each template, scale · (gᵀ R φ_1, …, gᵀ R φ_N) with g = f̂ / f_T
        (then the other families, if asked for).  The template described
        against itself gives (1, 0, …, 0).

    Notes
    -----
    The paper divides plainly by f_T, and so do we, also where a template
    vertex lies close to the origin (f_T small), which amplifies f̂ there.

    Examples
    --------
    >>> from template_descriptor import Template, describe
    >>> T = Template.load("sphere")
    >>> FV = describe(T.mesh, T)
    >>> bool(abs(FV[0] - 1) < 1e-9 and abs(FV[1:]).max() < 1e-9)
    True
    """
    estimator = TemplateDescriptor(templates=templates, mapping=mapping, verbose=False, **params)
    return estimator.describe_one(mesh, normalized=normalized)
