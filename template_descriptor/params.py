"""Every descriptor parameter, defined once: the :data:`PARAMS` table and the checks of its values.

Each parameter is one :class:`Param` row: its default, its check, its help text, its command-line
flags and the mappings or families whose descriptors it changes.  Everything else is derived from
that table by :class:`~template_descriptor.estimator.TemplateDescriptor`: its keyword arguments,
``get_params`` / ``set_params``, the identity (cache keys, saved metadata, index checks) and the
command-line flags.  A new parameter is one more row here.

This module imports nothing from the package but its errors: every other module may use it.

Examples
--------
>>> param("n_harmonics").default
20
>>> param("mapping").check("shepard")
'shepard'
"""

from __future__ import annotations

import argparse
import math
import os
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import ParameterError

__all__ = ["Param", "PARAMS", "MAPPINGS", "SHAPE_DNA_WEIGHTINGS", "REPAIR_LEVELS", "HYBRID_TEMPLATES",
           "HYBRID_FAMILIES", "INDEX_DEFAULTS", "EVERY", "param",
           "block_params", "check_scheduler", "add_arguments"]

#: The mapping schemes (paper §2.2), by the names used in the API and the CLI.
MAPPINGS = ("mean-value", "shepard", "projection")

#: Shape-DNA weightings (:func:`template_descriptor.peers.reweight_spectrum`), the default first.
SHAPE_DNA_WEIGHTINGS = ("index", "raw", "log")

#: The best measured retrieval (Table 3's best row, results/tables.md): the templates and families an index is
#: built with unless told otherwise, and the hybrid the benchmark reports.
HYBRID_TEMPLATES = ("sphere", "plier", "fourleg", "teddy", "fish", "hand")
#: Not every family (``template_descriptor.families.FAMILIES``): the rotation-invariant "energy" family (issue 24)
#: is opt-in, since adding it did not raise the hybrid's first tier on every held-out class half
#: (results/templates.md, part 2).  The views family joined with the fixed fusion weights, which raised the fused
#: first tier on the large collections measured (results/fusion_collections.md, results/fusion_three_families.md).
HYBRID_FAMILIES = ("template", "shape-dna", "d2", "views")
#: The parameters an index is built with where they are not given (``index build``, ``ShapeIndex.build``).
INDEX_DEFAULTS = {"templates": HYBRID_TEMPLATES, "families": HYBRID_FAMILIES}

#: Mesh repair levels (:func:`template_descriptor.repair.repair`), the least invasive first but "full" last.
REPAIR_LEVELS = ("none", "basic", "auto", "full")


# ------------------------------------------------------------------ checks


def _finite(name: str, lo: float | None = None, *, strict: bool = False) -> Callable[[Any], float]:
    def check(v: Any) -> float:
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise ParameterError(f"{name} must be a number, got {v!r}") from None
        if not math.isfinite(x):
            raise ParameterError(f"{name} must be finite, got {v!r}")
        if lo is not None and (x <= lo if strict else x < lo):
            raise ParameterError(f"{name} must be {'>' if strict else '>='} {lo:g}, got {v!r}")
        return x

    return check


def _integer(name: str, lo: int) -> Callable[[Any], int]:
    def check(v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer, str)):
            if not (isinstance(v, float) and v.is_integer()):
                raise ParameterError(f"{name} must be an integer, got {v!r}")
        try:
            x = int(v)
        except (TypeError, ValueError):
            raise ParameterError(f"{name} must be an integer, got {v!r}") from None
        if x < lo:
            raise ParameterError(f"{name} must be at least {lo}, got {v!r}")
        return x

    return check


def _choice(name: str, choices: Sequence[str]) -> Callable[[Any], str]:
    def check(v: Any) -> str:
        if v not in choices:
            raise ParameterError(f"unknown {name} {v!r}; choose one of {', '.join(choices)}")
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
                        raise ParameterError(f"{name}: empty name in {v!r} (a doubled or trailing comma?)")
                if choices is not None and part not in choices:
                    raise ParameterError(f"unknown {name} {part!r}; choose from {', '.join(choices)}")
                out.append(part)
        if not out:
            raise ParameterError(f"at least one {name} is needed")
        keys = [_template_key(x) for x in out]
        dup = sorted({k for k in keys if keys.count(k) > 1})
        if dup:
            raise ParameterError(f"{name} given twice: {', '.join(dup)}")
        return tuple(out)

    return check


def _template_key(t: Any) -> str:
    return getattr(t, "name", None) or str(t)


_LOCAL = re.compile(r"^local:(\d+)$")
_ADDRESS = re.compile(r"^(tcp|tls|ws|wss|inproc|ucx)://[^\s/]+(:\d+)?/?$")


def check_scheduler(v: Any) -> str | None:
    """``None``, ``"local:N"`` (N ≥ 1) or a Dask scheduler address ``PROTOCOL://HOST[:PORT]``."""
    if v is None or v == "":
        return None
    s = str(v).strip()
    m = _LOCAL.match(s)
    if m:
        if int(m.group(1)) < 1:
            raise ParameterError(f"scheduler {s!r}: local:N needs at least one worker")
        return s
    if _ADDRESS.match(s):
        return s
    raise ParameterError(f"scheduler must be local:N or a Dask scheduler address such as tcp://HOST:8786, got {v!r}")


def _bool(v: Any) -> bool:
    if isinstance(v, (bool, np.bool_)) or v in (0, 1):
        return bool(v)
    raise ParameterError(f"expected True or False, got {v!r}")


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
        Returns the validated (normalized) value or raises :class:`~template_descriptor.errors.ParameterError`
        saying what is wrong.
    help : str
        One line, for docs and ``--help``.
    flags : tuple of str
        Command-line spellings, the first being the main one (empty: no flag).
    applies : tuple of str or None
        The mappings or families whose descriptors it changes (None: not part of the identity, e.g. ``n_jobs``;
        :data:`EVERY`: every descriptor's).  Only parameters that apply to the chosen mapping/families enter
        :meth:`TemplateDescriptor.identity`; a family's row lists them
        (:attr:`template_descriptor.families.Family.params`).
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
#: ``applies`` of a parameter that every descriptor's identity holds (``families``).
EVERY = "*"

#: Every parameter of the descriptor pipeline, once.
PARAMS: tuple[Param, ...] = (
    Param("templates", ("sphere",), _names("template"),
          "template names or mesh files; repeat or comma-separate for several (their blocks are concatenated)",
          ("--template", "-t"), (*MAPPINGS,), cli_list=True, metavar="NAME_OR_FILE"),
    Param("mapping", _MV, _choice("mapping", MAPPINGS), "how f is carried onto the template (paper §2.2)",
          ("--mapping", "-m"), (*MAPPINGS,), choices=MAPPINGS),
    Param("n_harmonics", 20, _integer("n_harmonics", 1),
          "N, the manifold harmonics per template: the coefficients each template gives",
          ("--n-harmonics",), (*MAPPINGS,), cli_type=int, metavar="N"),
    Param("alpha", 2.0, _finite("alpha", 0.0, strict=True), "Shepard exponent α (weights |p - p_i|^-α)",
          ("--alpha",), (_SH,), cli_type=float),
    Param("samples", 20_000, _integer("samples", 1),
          "area-uniform surface samples per model for Shepard interpolation",
          ("--samples",), (_SH,), cli_type=int),
    Param("tolerance", 1e-4, _finite("tolerance", 0.0),
          "mean-value far-field tolerance, relative (0: exact; docs/mapping.md says how the default was chosen)",
          ("--tolerance",), (_MV, "energy"), cli_type=float),
    Param("random_state", 0, _integer("random_state", 0), "seed of every random step (Shepard samples, D2 pairs)",
          ("--random-state", "--seed"), (_SH, "d2"), cli_type=int, metavar="SEED"),
    Param("families", ("template",), _names("family"),
          "descriptor families, each stored under its own key (`template-descriptor families` lists them: what "
          "each takes, its distance, its parameters)",
          ("--family",), (EVERY,), cli_list=True, metavar="FAMILY"),
    Param("n_eigenvalues", 20, _integer("n_eigenvalues", 1), "Shape-DNA: non-zero eigenvalues kept",
          ("--n-eigenvalues",), ("shape-dna",), cli_type=int, metavar="K"),
    Param("shape_dna_weighting", "index", _choice("shape_dna_weighting", SHAPE_DNA_WEIGHTINGS),
          "Shape-DNA: weighting of λ_i·A for the Euclidean distance: index (λ_i·A / i, Reuter et al.), raw, log",
          ("--shape-dna-weighting",), ("shape-dna",), choices=SHAPE_DNA_WEIGHTINGS),
    Param("d2_bins", 64, _integer("d2_bins", 2), "D2: histogram bins", ("--d2-bins",), ("d2",), cli_type=int),
    Param("repair", "auto", _choice("repair", REPAIR_LEVELS),
          "mesh repair before describing: none; basic (weld, drop duplicate/degenerate/unused, orient outward); "
          "auto (basic, then for mean-value only, where still open: MeshFix's hole filling for a holed "
          "surface (a scan with holes; the peers take it as it is), else a watertight remesh (soups), each "
          "checked to keep the model); "
          "full (basic, then MeshFix on anything open). "
          "Repair prepares the input and is not part of the descriptor's identity",
          ("--repair",), None, choices=REPAIR_LEVELS),
    Param("n_jobs", 1, _integer("n_jobs", 1),
          "worker processes, one model each (1: one model at a time, all cores in the compiled kernels)",
          ("--workers", "-j", "--n-jobs"), None, cli_type=int, metavar="N"),
    Param("scheduler", None, check_scheduler, "Dask: local:N starts N worker processes here, tcp://HOST:8786 uses a "
          "running cluster; one task per model (needs the extra [cluster])", ("--scheduler",), None,
          metavar="ADDRESS"),
    Param("verbose", True, _bool, "progress bars on long work (shown on a terminal only); the flag turns them off",
          ("--quiet", "-q")),
)

_BY_NAME = {p.name: p for p in PARAMS}


def param(name: str) -> Param:
    """The :class:`Param` row called ``name``."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ParameterError(f"unknown parameter {name!r}; parameters: {', '.join(_BY_NAME)}") from None


def block_params(kind: str, values: dict[str, Any]) -> dict[str, Any]:
    """The parameters among ``values`` that change one block of kind ``kind`` (a mapping or a family).

    They, with the block's tag, make the block's cache key.  Left out are those the kind or the tag
    already says: the mapping and family (the kind), the templates and N (the tag is the template's
    fingerprint, of its geometry and N), and the repair level, which prepares the model for every
    block alike (a batch adds it to each cache key).
    """
    implied = ("templates", "families", "mapping", "n_harmonics", "repair")
    return {"kind": kind, **{p.name: values[p.name] for p in PARAMS
                             if p.applies is not None and kind in p.applies and p.name not in implied}}


def add_arguments(parser: argparse.ArgumentParser, only: Sequence[str] | None = None,
                  defaults: dict[str, Any] | None = None) -> None:
    """Add the flags of the parameters ``only`` (default: every parameter with a flag) to a parser.

    Each flag's destination is the parameter's name, its help the table's with the default, and its
    type the parameter's; the values are checked by :class:`~template_descriptor.estimator.TemplateDescriptor`
    (``from_args``).  ``defaults`` overrides a parameter's default for one command (e.g.
    ``benchmark --workers 2``).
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
        if isinstance(p.default, bool):  # a switch that turns the default off (--quiet)
            kw = dict(dest=p.name, action="store_false", default=default, help=p.help)
        elif p.cli_list:
            kw.update(action="append", default=None)
        else:
            kw.update(type=p.cli_type or str, default=default)
        parser.add_argument(*p.flags, **kw)
