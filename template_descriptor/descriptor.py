"""The descriptor: selection → mapping → expansion, for one template or several.

For a model S and a template T (paper §2):

1. S' = normalize(S) (centre of mass, continuous PCA, unit variance);
2. f(p) = |p| on S' (selection);
3. f̂ on T's vertices by mean-value interpolation of f's vertex values, by
   Shepard interpolation of f on area-uniform samples, or by ray projection
   (mapping);
4. g = f̂ / f_T, c_i = gᵀ R φ_i for i = 1..N, times T's scale constant so that
   g ≡ 1 gives (1, 0, …, 0) (signal processing).

Descriptors for several templates are concatenated in the given order; the
per-template scale makes their blocks comparable.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .errors import TemplateDescriptorError
from .features import get_feature
from .mesh import Mesh, load_mesh, normalize, require_closed_manifold
from .template import Template

log = logging.getLogger(__name__)

__all__ = [
    "MAPPINGS",
    "DEFAULT_SHEPARD_SAMPLES",
    "map_feature",
    "describe",
    "describe_many",
    "resolve_templates",
    "BatchResult",
]

#: The mapping schemes, by the names used in the API and the CLI.
MAPPINGS = ("mean-value", "shepard", "projection")

#: Area-uniform samples per model for Shepard interpolation (seeded).
DEFAULT_SHEPARD_SAMPLES = 20_000


def _check_mapping(mapping: str) -> str:
    if mapping not in MAPPINGS:
        raise ValueError(f"unknown mapping {mapping!r}; choose one of {', '.join(MAPPINGS)}")
    return mapping


def map_feature(
    S: Mesh,
    template: Template,
    mapping: str = "mean-value",
    *,
    alpha: float = 2.0,
    n_samples: int = DEFAULT_SHEPARD_SAMPLES,
    seed: int = 0,
    tolerance: float = 0.0,
    feature: str = "distance",
) -> np.ndarray:
    """The mapped feature f̂ on the template's vertices.

    Parameters
    ----------
    S : Mesh
        The model, **already normalized** (see :func:`~template_descriptor.mesh.normalize`).
    template : Template
    mapping : {"mean-value", "shepard", "projection"}
        ``"mean-value"``: f at S's vertices, mean-value interpolated at T's
        vertices (S must be closed and edge-manifold).
        ``"shepard"``: f at ``n_samples`` area-uniform samples (seeded by
        ``seed``), Shepard-interpolated with weights |p - p_i|^-alpha.
        ``"projection"``: along the ray from the origin through each template
        vertex, the distance to the farthest intersection with S (0 where the
        ray misses S; Saupe–Vranić 2001).  Uses the feature |p| by definition.
    alpha : float, default 2
        Shepard exponent α.
    n_samples, seed : int
        Shepard sample count and seed.
    tolerance : float, default 0
        Mean-value far-field tolerance (0 = exact).
    feature : str, default "distance"
        Feature name in :data:`template_descriptor.features.FEATURES`.

    Returns
    -------
    f_hat : (n_T,) float64
    """
    from . import mapping as mp

    _check_mapping(mapping)
    f = get_feature(feature)
    P = template.vertices
    if mapping == "mean-value":
        require_closed_manifold(S, purpose="mean-value interpolation")
        return mp.mean_value_interpolation(S.vertices, S.faces, f(S.vertices), P, tolerance=tolerance)
    if mapping == "shepard":
        samples, _ = mp.sample_surface(S.vertices, S.faces, int(n_samples), seed=seed)
        return mp.shepard_interpolation(samples, f(samples), P, alpha=alpha)
    if feature != "distance":
        raise ValueError("mapping='projection' is defined for the distance feature only")
    return mp.ray_projection(S.vertices, S.faces, P)


def resolve_templates(templates: Template | str | Sequence[Template | str]) -> list[Template]:
    """Templates from names, paths or :class:`Template` objects (one or a list)."""
    if isinstance(templates, (Template, str, os.PathLike)):
        templates = [templates]
    out = [t if isinstance(t, Template) else Template.load(t) for t in templates]
    if not out:
        raise ValueError("at least one template is needed")
    return out


def describe(
    mesh: Mesh,
    templates: Template | str | Sequence[Template | str] = "sphere",
    mapping: str = "mean-value",
    *,
    alpha: float = 2.0,
    n_samples: int = DEFAULT_SHEPARD_SAMPLES,
    seed: int = 0,
    tolerance: float = 0.0,
    normalized: bool = False,
) -> np.ndarray:
    """The template based shape descriptor of a model.

    Parameters
    ----------
    mesh : Mesh
        The model S (normalized here unless ``normalized=True``).
    templates : Template, name, path, or a list of them, default "sphere"
        One template gives N coefficients; k templates give their N-blocks
        concatenated in order.
    mapping, alpha, n_samples, seed, tolerance
        See :func:`map_feature`.
    normalized : bool, default False
        Skip normalization because ``mesh`` is already normalized.

    Returns
    -------
    FV : (N·k,) float64
        For each template, scale · (gᵀ R φ_1, …, gᵀ R φ_N) with g = f̂ / f_T.
        The template described against itself gives (1, 0, …, 0).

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
    _check_mapping(mapping)
    if not isinstance(mesh, Mesh):
        raise TypeError(f"describe() needs a Mesh, got {type(mesh).__name__}; use load_mesh(path) or Mesh(V, F)")
    S = mesh if normalized else normalize(mesh)
    blocks = []
    for T in resolve_templates(templates):
        f_hat = map_feature(S, T, mapping, alpha=alpha, n_samples=n_samples, seed=seed, tolerance=tolerance)
        g = f_hat / T.f_T
        blocks.append(T.expand(g))
    return np.concatenate(blocks)


# ---------------------------------------------------------------------- batches


@dataclass
class BatchResult:
    """What :func:`describe_many` returns.

    Attributes
    ----------
    descriptors : (n_ok, N·k) ndarray
        One row per model that succeeded, in input order.
    names : list of str
        Their names (file stems, or ``mesh.name``).
    failures : list of (name, reason)
        Models that could not be described, with the error message.
    """

    descriptors: np.ndarray
    names: list[str]
    failures: list[tuple[str, str]] = field(default_factory=list)
    cached: int = 0


def describe_many(
    items: Iterable[Mesh | str | os.PathLike],
    templates: Template | str | Sequence[Template | str] = "sphere",
    mapping: str = "mean-value",
    *,
    alpha: float = 2.0,
    n_samples: int = DEFAULT_SHEPARD_SAMPLES,
    seed: int = 0,
    tolerance: float = 0.0,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
    on_error: str = "collect",
) -> BatchResult:
    """Describe many models, with a progress bar, an optional per-model cache and error collection.

    Parameters
    ----------
    items : iterable of Mesh or paths
    templates, mapping, alpha, n_samples, seed, tolerance
        As in :func:`describe`.
    cache_dir : path, optional
        Folder of per-(model, template, mapping, parameters, version) ``.npz``
        files; models already there are not recomputed (an interrupted run
        resumes).  Entries are checked before use.
    progress : bool, default True
        Show a tqdm progress bar.
    on_error : {"collect", "raise"}
        ``"collect"``: record a failing model in ``failures`` and go on;
        ``"raise"``: re-raise its error.

    Returns
    -------
    BatchResult
    """
    from tqdm.auto import tqdm

    from .storage import DescriptorCache, cache_params

    _check_mapping(mapping)
    if on_error not in ("collect", "raise"):
        raise ValueError(f"on_error must be 'collect' or 'raise', got {on_error!r}")
    Ts = resolve_templates(templates)
    items = list(items)
    params = dict(mapping=mapping, alpha=alpha, n_samples=n_samples, seed=seed, tolerance=tolerance)
    cache = DescriptorCache(cache_dir) if cache_dir is not None else None
    rows: list[np.ndarray] = []
    names: list[str] = []
    failures: list[tuple[str, str]] = []
    n_cached = 0
    bar = tqdm(items, desc=f"describe ({mapping})", unit="model", disable=not progress, leave=False)
    for item in bar:
        name = item.name if isinstance(item, Mesh) else Path(item).stem
        try:
            blocks = []
            S = None
            for T in Ts:
                key = None
                if cache is not None and not isinstance(item, Mesh):
                    key = cache.key(Path(item), T, cache_params(mapping, params))
                    hit = cache.get(key, Path(item), T.n_harmonics)
                    if hit is not None:
                        blocks.append(hit)
                        continue
                if S is None:
                    S = normalize(item if isinstance(item, Mesh) else load_mesh(item))
                FV = describe(S, T, mapping, alpha=alpha, n_samples=n_samples, seed=seed,
                              tolerance=tolerance, normalized=True)
                if key is not None:
                    cache.put(key, FV, Path(item))
                blocks.append(FV)
            if S is None:
                n_cached += 1
            rows.append(np.concatenate(blocks))
            names.append(name)
        except TemplateDescriptorError as exc:
            if on_error == "raise":
                raise
            log.warning("%s: %s", name, exc)
            failures.append((name, str(exc)))
    width = sum(T.n_harmonics for T in Ts)
    D = np.vstack(rows) if rows else np.zeros((0, width))
    return BatchResult(D, names, failures, n_cached)
