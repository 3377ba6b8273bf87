"""One parameter object: :class:`TemplateDescriptor`, the single definition of every descriptor parameter.

Each parameter is one :class:`Param` row in :data:`PARAMS`: its default, its check, its help text, its
command-line flag and whether it changes the descriptor.  Everything else is derived from that table:

* the keyword arguments of :class:`TemplateDescriptor` (and of :func:`~template_descriptor.describe`),
  with ``get_params`` / ``set_params`` in scikit-learn's style;
* :meth:`TemplateDescriptor.identity`, the JSON-able parameters that change descriptors -- saved as
  ``params`` in the ``.npz`` files, part of every cache key, compared by a search index;
* the command-line flags of ``describe``, ``benchmark``, ``render``, ``index`` … through
  :meth:`TemplateDescriptor.add_arguments` and :meth:`TemplateDescriptor.from_args`.

A new parameter is one more row here.

Examples
--------
>>> from template_descriptor import TemplateDescriptor
>>> est = TemplateDescriptor(templates=["sphere", "hand"], tolerance=1e-6)
>>> est.get_params()["templates"]
('sphere', 'hand')
>>> est.set_params(mapping="shepard", alpha=3).identity()["alpha"]
3.0
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .batch import BatchResult
    from .mesh import Mesh
    from .template import Template

__all__ = ["Param", "PARAMS", "MAPPINGS", "FAMILIES", "TemplateDescriptor", "param", "block_params"]

#: The mapping schemes (paper §2.2), by the names used in the API and the CLI.
MAPPINGS = ("mean-value", "shepard", "projection")

#: Descriptor families a model can be described by at once: the paper's template descriptor and the peers.
FAMILIES = ("template", "shape-dna", "d2")

#: Shape-DNA weightings (:func:`template_descriptor.peers.reweight_spectrum`), the default first.
SHAPE_DNA_WEIGHTINGS = ("index", "raw", "log")


# ------------------------------------------------------------------ checks


def _finite(name: str, lo: float | None = None, *, strict: bool = False) -> Callable[[Any], float]:
    def check(v: Any) -> float:
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a number, got {v!r}") from None
        if not math.isfinite(x):
            raise ValueError(f"{name} must be finite, got {v!r}")
        if lo is not None and (x <= lo if strict else x < lo):
            raise ValueError(f"{name} must be {'>' if strict else '>='} {lo:g}, got {v!r}")
        return x

    return check


def _integer(name: str, lo: int) -> Callable[[Any], int]:
    def check(v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer, str)):
            if not (isinstance(v, float) and v.is_integer()):
                raise ValueError(f"{name} must be an integer, got {v!r}")
        try:
            x = int(v)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be an integer, got {v!r}") from None
        if x < lo:
            raise ValueError(f"{name} must be at least {lo}, got {v!r}")
        return x

    return check


def _choice(name: str, choices: Sequence[str]) -> Callable[[Any], str]:
    def check(v: Any) -> str:
        if v not in choices:
            raise ValueError(f"unknown {name} {v!r}; choose one of {', '.join(choices)}")
        return str(v)

    return check


def _names(name: str, choices: Sequence[str] | None = None) -> Callable[[Any], tuple]:
    """A non-empty tuple without empty or repeated entries; strings may be comma-separated lists."""

    def check(v: Any) -> tuple:
        items = [v] if isinstance(v, (str, os.PathLike)) or not isinstance(v, Iterable) else list(v)
        out: list = []
        for item in items:
            parts = str(item).split(",") if isinstance(item, str) else [item]
            for part in parts:
                if isinstance(part, str):
                    part = part.strip()
                    if not part:
                        raise ValueError(f"{name}: empty name in {v!r} (a doubled or trailing comma?)")
                if choices is not None and part not in choices:
                    raise ValueError(f"unknown {name} {part!r}; choose from {', '.join(choices)}")
                out.append(part)
        if not out:
            raise ValueError(f"at least one {name} is needed")
        keys = [_template_key(x) for x in out]
        dup = sorted({k for k in keys if keys.count(k) > 1})
        if dup:
            raise ValueError(f"{name} given twice: {', '.join(dup)}")
        return tuple(out)

    return check


def _template_key(t: Any) -> str:
    return getattr(t, "name", None) or str(t)


def _scheduler(v: Any) -> str | None:
    from .cluster import check_scheduler

    return check_scheduler(v)


def _bool(v: Any) -> bool:
    if isinstance(v, (bool, np.bool_)) or v in (0, 1):
        return bool(v)
    raise ValueError(f"expected True or False, got {v!r}")


# ------------------------------------------------------------------ the table


@dataclass(frozen=True)
class Param:
    """One parameter of :class:`TemplateDescriptor`: defined once, used everywhere.

    Attributes
    ----------
    name : str
        Keyword argument (scikit-learn's names where they fit: ``random_state``, ``n_jobs``, ``verbose``).
    default : object
    check : callable
        Returns the validated (normalized) value or raises ``ValueError`` saying what is wrong.
    help : str
        One line, for docs and ``--help``.
    flags : tuple of str
        Command-line spellings, the first being the main one (empty: no flag).
    applies : tuple of str or None
        The mappings or families whose descriptors it changes (None: not part of the identity, e.g. ``n_jobs``).
        Only parameters that apply to the chosen mapping/families enter :meth:`TemplateDescriptor.identity`.
    cli_type : callable, optional
        Parses the flag's string (default: ``check``'s own conversion).
    cli_list : bool
        The flag may be repeated (and comma-separated).
    metavar : str, optional
    """

    name: str
    default: Any
    check: Callable[[Any], Any]
    help: str
    flags: tuple[str, ...] = ()
    applies: tuple[str, ...] | None = None
    cli_type: Callable[[str], Any] | None = None
    cli_list: bool = False
    metavar: str | None = None
    choices: tuple[str, ...] | None = None


_MV, _SH, _PJ = MAPPINGS
_ALL = (*MAPPINGS, "shape-dna", "d2")

#: Every parameter of the descriptor pipeline, once.
PARAMS: tuple[Param, ...] = (
    Param("templates", ("sphere",), _names("template"),
          "template names or mesh files; repeat or comma-separate for several (their blocks are concatenated)",
          ("--template", "-t"), (*MAPPINGS,), cli_list=True, metavar="NAME_OR_FILE"),
    Param("mapping", _MV, _choice("mapping", MAPPINGS), "how f is carried onto the template (paper §2.2)",
          ("--mapping", "-m"), (*MAPPINGS,), choices=MAPPINGS),
    Param("n_coefficients", 20, _integer("n_coefficients", 1), "N, coefficients (harmonics) per template",
          ("--n-coefficients", "-N", "--harmonics"), (*MAPPINGS,), cli_type=int, metavar="N"),
    Param("alpha", 2.0, _finite("alpha", 0.0, strict=True), "Shepard exponent α (weights |p - p_i|^-α)",
          ("--alpha",), (_SH,), cli_type=float),
    Param("samples", 20_000, _integer("samples", 1),
          "area-uniform surface samples per model for Shepard interpolation",
          ("--samples",), (_SH,), cli_type=int),
    Param("tolerance", 1e-4, _finite("tolerance", 0.0),
          "mean-value far-field tolerance, relative; 0 = exact (default 1e-4: Table 1-2 statistics unchanged, "
          "descriptors within 3e-5 of exact; results/tolerance.md)", ("--tolerance",), (_MV,), cli_type=float),
    Param("random_state", 0, _integer("random_state", 0), "seed of every random step (Shepard samples, D2 pairs)",
          ("--random-state", "--seed"), (_SH, "d2"), cli_type=int, metavar="SEED"),
    Param("families", ("template",), _names("family", FAMILIES),
          "descriptor families, each stored under its own key: template (the paper's), shape-dna, d2",
          ("--family",), (*_ALL,), cli_list=True, metavar="FAMILY"),
    Param("n_eigenvalues", 20, _integer("n_eigenvalues", 1), "Shape-DNA: non-zero eigenvalues kept",
          ("--n-eigenvalues",), ("shape-dna",), cli_type=int, metavar="K"),
    Param("shape_dna_weighting", "index", _choice("shape_dna_weighting", SHAPE_DNA_WEIGHTINGS),
          "Shape-DNA: weighting of λ_i·A for the Euclidean distance: index (λ_i·A / i, Reuter et al.), raw, log",
          ("--shape-dna-weighting",), ("shape-dna",), choices=SHAPE_DNA_WEIGHTINGS),
    Param("d2_bins", 64, _integer("d2_bins", 2), "D2: histogram bins", ("--d2-bins",), ("d2",), cli_type=int),
    Param("repair", "basic", _choice("repair", ("none", "basic", "full")),
          "mesh repair before describing: none; basic (weld, drop duplicate/degenerate/unused, orient outward: "
          "what mean-value needs); full (also close holes, non-manifold edges, self-intersections: MeshFix)",
          ("--repair",), (*_ALL,), choices=("none", "basic", "full")),
    Param("n_jobs", 1, _integer("n_jobs", 1),
          "worker processes, one model each (1: one model at a time, all cores in the compiled kernels)",
          ("--workers", "-j", "--n-jobs"), None, cli_type=int, metavar="N"),
    Param("scheduler", None, _scheduler, "Dask: local:N starts N worker processes here, tcp://HOST:8786 uses a "
          "running cluster; one task per model (needs the extra [cluster])", ("--scheduler",), None,
          metavar="ADDRESS"),
    Param("verbose", True, _bool, "progress bars on long work; the flag turns them off", ("--no-progress",)),
)

_BY_NAME = {p.name: p for p in PARAMS}


def param(name: str) -> Param:
    """The :class:`Param` row called ``name``."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ValueError(f"unknown parameter {name!r}; parameters: {', '.join(_BY_NAME)}") from None


def block_params(kind: str, values: dict[str, Any]) -> dict[str, Any]:
    """The parameters among ``values`` that change one block of kind ``kind`` (a mapping or a family).

    They, with the block's tag, make the block's cache key.  Left out are those the kind or the tag
    already says: the mapping and family (the kind), the templates and N (the tag is the template's
    fingerprint, of its geometry and N), and the repair level, which prepares the model for every
    block alike (a batch adds it to each cache key).
    """
    implied = ("templates", "families", "mapping", "n_coefficients", "repair")
    return {"kind": kind, **{p.name: values[p.name] for p in PARAMS
                             if p.applies is not None and kind in p.applies and p.name not in implied}}


# ------------------------------------------------------------------ the object


class TemplateDescriptor:
    """The template based shape descriptor as a transformer: parameters in, one row per model out.

    Parameters
    ----------
    templates : name, path, Template, or a sequence of them, default ("sphere",)
        The templates T_1 … T_k; each gives N coefficients, concatenated in order.
    mapping : {"mean-value", "shepard", "projection"}, default "mean-value"
        How f(p) = |p| is carried onto T's vertices (see :func:`~template_descriptor.descriptor.map_feature`).
    n_coefficients : int, default 20
        N, the harmonics per template named by a string or path (a :class:`Template` object keeps its own N).
    alpha : float, default 2
        Shepard exponent α.
    samples : int, default 20000
        Shepard's area-uniform surface samples per model.
    tolerance : float, default 1e-4
        Mean-value far-field tolerance (0: exact).  The default keeps the Table 1-2 statistics unchanged
        and the descriptors within 3e-5 (relative, 2-norm) of exact (``results/tolerance.md``).
    random_state : int, default 0
        Seed of every random step (Shepard samples, D2 point pairs).
    families : sequence of {"template", "shape-dna", "d2"}, default ("template",)
        The descriptor families computed, each stored under its own key.
    n_eigenvalues : int, default 20
        Shape-DNA length.
    d2_bins : int, default 64
        D2 histogram bins.
    repair : {"none", "basic", "full"}, default "basic"
        Mesh repair before normalization (:func:`~template_descriptor.repair.repair`); a mesh that needs
        none is used as it is (bit-identical descriptors).  Changes are logged in one line per model.
    n_jobs : int, default 1
        Worker processes for batches (results do not depend on it).
    scheduler : str, optional
        Run batches on Dask instead: ``local:N`` or a scheduler address (:mod:`template_descriptor.cluster`);
        results do not depend on it.
    verbose : bool, default True
        Progress bars.

    Notes
    -----
    Every parameter is one row of :data:`PARAMS`; this class, :meth:`identity` (cache keys, saved
    metadata, index checks) and the CLI flags are derived from that table.  Values are checked when set.
    """

    def __init__(self, **params: Any) -> None:
        unknown = sorted(set(params) - set(_BY_NAME))
        if unknown:
            raise TypeError(f"TemplateDescriptor got unknown parameters {', '.join(unknown)}; "
                            f"parameters: {', '.join(_BY_NAME)}")
        for p in PARAMS:
            setattr(self, p.name, p.check(params.get(p.name, p.default)))
        self._resolved: dict = {}

    # ---------------------------------------------------------- sklearn API
    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The parameters, by name (as scikit-learn's ``get_params``)."""
        return {p.name: getattr(self, p.name) for p in PARAMS}

    def set_params(self, **params: Any) -> TemplateDescriptor:
        """Set parameters (checked); returns ``self``."""
        for k, v in params.items():
            setattr(self, k, param(k).check(v))
        self._resolved = {}
        return self

    def __repr__(self) -> str:
        changed = {p.name: getattr(self, p.name) for p in PARAMS if getattr(self, p.name) != p.default}
        return "TemplateDescriptor(" + ", ".join(f"{k}={v!r}" for k, v in changed.items()) + ")"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, TemplateDescriptor) and self.identity() == other.identity()

    __hash__ = None  # type: ignore[assignment]  # mutable

    # ---------------------------------------------------------- derived
    def template_objects(self) -> list[Template]:
        """The templates: names and files loaded with N = ``n_coefficients``; a :class:`Template` object
        keeps its own N.  Cached until a parameter changes."""
        from .template import Template

        if "templates" not in self._resolved:
            self._resolved["templates"] = [t if isinstance(t, Template) else Template.load(t, self.n_coefficients)
                                           for t in self.templates]
        return self._resolved["templates"]

    def _applies(self, p: Param) -> bool:
        if p.applies is None:
            return False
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
        from . import __version__

        out["version"] = __version__
        return out

    def block_params(self, kind: str) -> dict[str, Any]:
        """The parameters that change one block of kind ``kind`` (a mapping or a family): see :func:`block_params`."""
        return block_params(kind, self.get_params())

    @classmethod
    def from_identity(cls, identity: dict, **runtime: Any) -> TemplateDescriptor:
        """The object whose :meth:`identity` is ``identity`` (templates by name; fingerprints are not checked)."""
        kw = {k: v for k, v in identity.items() if k in _BY_NAME}
        return cls(**kw, **runtime)

    # ---------------------------------------------------------- work
    def blocks(self) -> list:
        """The descriptor blocks, in output order (see :mod:`template_descriptor.descriptor`)."""
        from .descriptor import family_blocks

        return family_blocks(self)

    def family_slices(self) -> dict[str, slice]:
        """Columns of each family in the rows of :meth:`transform`."""
        from .descriptor import family_columns

        return family_columns(self.blocks(), self.families)

    def describe_one(self, mesh: Mesh, *, normalized: bool = False) -> np.ndarray:
        """The descriptor row of one model (normalized here unless ``normalized``)."""
        from .batch import check_blocks
        from .descriptor import describe_blocks
        from .mesh import Mesh, normalize, warn_if_several_pieces

        if not isinstance(mesh, Mesh):
            raise TypeError(f"need a Mesh, got {type(mesh).__name__}; use load_mesh(path) or Mesh(V, F)")
        blocks = self.blocks()
        mesh = self.repaired(mesh, blocks)[0]
        warn_if_several_pieces(mesh)
        S = mesh if normalized else normalize(mesh)
        out = describe_blocks(S, blocks)
        check_blocks(mesh.name or "mesh", blocks, out)
        return np.concatenate(out)

    def repaired(self, mesh: Mesh, blocks: Sequence | None = None):
        """``(mesh, RepairReport)``: the mesh repaired at this object's level, checked closed if mean-value needs it."""
        from .repair import repair_for

        blocks = self.blocks() if blocks is None else blocks
        return repair_for(mesh, self.repair, needs_closed=any(b.mean_value_tolerance is not None for b in blocks))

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
        from .batch import describe_blocks_batch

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
    @staticmethod
    def add_arguments(parser: argparse.ArgumentParser, only: Sequence[str] | None = None,
                      defaults: dict[str, Any] | None = None) -> None:
        """Add the flags of the parameters ``only`` (default: every descriptor parameter with a flag).

        ``defaults`` overrides a parameter's default for this command (e.g. ``benchmark --workers 2``).
        """
        names = [p.name for p in PARAMS if p.flags] if only is None else list(only)
        for name in names:
            p = param(name)
            if not p.flags:
                continue
            default = (defaults or {}).get(name, p.default)
            shown = ",".join(map(str, default)) if isinstance(default, tuple) else default
            kw: dict[str, Any] = dict(dest=p.name, metavar=p.metavar, help=f"{p.help} (default: {shown})")
            if p.choices:
                kw.update(choices=p.choices, metavar=None)
            if isinstance(p.default, bool):  # a switch that turns the default off (--no-progress)
                kw = dict(dest=p.name, action="store_false", default=default, help=p.help)
            elif p.cli_list:
                kw.update(action="append", default=None)
            else:
                kw.update(type=p.cli_type or str, default=default)
            parser.add_argument(*p.flags, **kw)

    @classmethod
    def from_args(cls, args: argparse.Namespace, **overrides: Any) -> TemplateDescriptor:
        """The object from parsed flags (those :meth:`add_arguments` added); invalid values raise ``ValueError``."""
        kw = {p.name: getattr(args, p.name) for p in PARAMS if getattr(args, p.name, None) is not None}
        kw.update(overrides)
        return cls(**kw)
