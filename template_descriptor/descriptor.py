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
from .mesh import Mesh, load_mesh, normalize, require_closed_manifold, warn_if_several_pieces
from .template import Template

log = logging.getLogger(__name__)

__all__ = [
    "MAPPINGS",
    "DEFAULT_SHEPARD_SAMPLES",
    "map_feature",
    "describe",
    "describe_many",
    "resolve_templates",
    "Config",
    "describe_configs",
    "describe_configs_batch",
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
    warn_if_several_pieces(mesh)
    S = mesh if normalized else normalize(mesh)
    configs = [Config(T, mapping, alpha, n_samples, seed, tolerance) for T in resolve_templates(templates)]
    return np.concatenate(describe_configs(S, configs))


# ---------------------------------------------------------------------- batches


@dataclass(frozen=True)
class Config:
    """One descriptor block to compute: a template, a mapping and its parameters."""

    template: Template
    mapping: str = "mean-value"
    alpha: float = 2.0
    n_samples: int = DEFAULT_SHEPARD_SAMPLES
    seed: int = 0
    tolerance: float = 0.0

    def params(self) -> dict:
        """The parameters that identify this block in the cache."""
        from .storage import cache_params

        return cache_params(self.mapping, dict(alpha=self.alpha, n_samples=self.n_samples, seed=self.seed,
                                               tolerance=self.tolerance))

    @property
    def tag(self) -> str:
        return self.template.fingerprint()

    @property
    def width(self) -> int:
        return self.template.n_harmonics

    def compute(self, S: Mesh) -> np.ndarray:
        """The block for a normalized model S: scale · (gᵀ R φ_i), g = f̂ / f_T."""
        f_hat = map_feature(S, self.template, self.mapping, alpha=self.alpha, n_samples=self.n_samples,
                            seed=self.seed, tolerance=self.tolerance)
        return self.template.expand(f_hat / self.template.f_T)


def describe_configs(S: Mesh, configs: Sequence[Config]) -> list[np.ndarray]:
    """Descriptor blocks of a normalized model for several configurations.

    Mean-value configurations with the same tolerance are evaluated in one
    kernel call on the stacked vertices of their templates (the per-vertex
    set-up of the model is then shared); the others go through
    :func:`map_feature`.

    Parameters
    ----------
    S : Mesh
        The model, already normalized.
    configs : sequence of Config
        Or any objects with ``tag``, ``width``, ``params()`` and
        ``compute(S)`` (e.g. the peers of the benchmark).

    Returns
    -------
    list of (N_j,) arrays, one per configuration, in order.
    """
    from . import mapping as mp

    out: list[np.ndarray | None] = [None] * len(configs)
    mv = [i for i, c in enumerate(configs) if isinstance(c, Config) and c.mapping == "mean-value"]
    if mv:
        require_closed_manifold(S, purpose="mean-value interpolation")
        f = get_feature("distance")(S.vertices)
        for tol in sorted({configs[i].tolerance for i in mv}):
            idx = [i for i in mv if configs[i].tolerance == tol]
            P = np.vstack([configs[i].template.vertices for i in idx])
            f_hat = mp.mean_value_interpolation(S.vertices, S.faces, f, P, tolerance=tol)
            start = 0
            for i in idx:
                T = configs[i].template
                out[i] = T.expand(f_hat[start:start + T.n_vertices] / T.f_T)
                start += T.n_vertices
    for i, c in enumerate(configs):
        if out[i] is None:
            out[i] = np.asarray(c.compute(S), dtype=np.float64)
    return out  # type: ignore[return-value]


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
    cached : int
        How many rows came entirely from the cache.
    """

    descriptors: np.ndarray
    names: list[str]
    failures: list[tuple[str, str]] = field(default_factory=list)
    cached: int = 0


def _compute_blocks(item, configs) -> tuple[bool, list[np.ndarray] | str]:
    """Load, check and normalize one model and compute its blocks: (True, blocks) or (False, reason)."""
    try:
        M = item if isinstance(item, Mesh) else load_mesh(item)
        warn_if_several_pieces(M)
        return True, describe_configs(normalize(M), configs)
    except TemplateDescriptorError as exc:
        return False, str(exc)


def _worker_init() -> None:
    """Each worker process computes one model at a time on one thread (no oversubscription)."""
    import numba
    from threadpoolctl import threadpool_limits

    numba.set_num_threads(1)
    threadpool_limits(1)  # BLAS/OpenMP too (the eigensolvers of the peers)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s: %(name)s: %(message)s")


def describe_configs_batch(
    items: Sequence[Mesh | str | os.PathLike],
    configs: Sequence[Config],
    *,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
    on_error: str = "collect",
    desc: str = "describe",
    workers: int = 1,
) -> BatchResult:
    """:func:`describe_configs` over many models, with cache, progress bar and error collection.

    Each row is the concatenation of the configurations' blocks.  A model is
    loaded and normalized at most once, and not at all when every block is
    in the cache.  See :func:`describe_many` for the other parameters.

    Parameters
    ----------
    workers : int, default 1
        1: models one after the other, each using every core in the compiled
        kernels.  k > 1: k processes, one model each on one thread, which also
        spreads loading and normalization over the cores.  Results are
        bit-identical either way (every kernel sums in a fixed order).
    """
    from tqdm.auto import tqdm

    from .storage import DescriptorCache

    if on_error not in ("collect", "raise"):
        raise ValueError(f"on_error must be 'collect' or 'raise', got {on_error!r}")
    if int(workers) < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    items = list(items)
    cache = DescriptorCache(cache_dir) if cache_dir is not None else None
    n = len(items)
    blocks: list[list[np.ndarray | None]] = [[None] * len(configs) for _ in range(n)]
    keys: list[list[str | None]] = [[None] * len(configs) for _ in range(n)]
    if cache is not None:
        for i, item in enumerate(items):
            if isinstance(item, Mesh) or not Path(item).is_file():
                continue
            for j, c in enumerate(configs):
                keys[i][j] = cache.key(Path(item), c.tag, c.params())
                blocks[i][j] = cache.get(keys[i][j], Path(item), c.width)
    todo = {i: [j for j in range(len(configs)) if blocks[i][j] is None] for i in range(n)}
    todo = {i: js for i, js in todo.items() if js}
    n_cached = n - len(todo)
    errors: dict[int, str] = {}

    def store(i: int, result: tuple[bool, list[np.ndarray] | str]) -> None:
        ok, value = result
        if not ok:
            name = items[i].name if isinstance(items[i], Mesh) else Path(items[i]).stem
            if on_error == "raise":
                raise TemplateDescriptorError(f"{name}: {value}")
            log.warning("%s: %s", name, value)
            errors[i] = value  # type: ignore[assignment]
            return
        for j, b in zip(todo[i], value):
            blocks[i][j] = b
            if keys[i][j] is not None:
                cache.put(keys[i][j], b, Path(items[i]))

    bar = tqdm(total=n, initial=n_cached, desc=desc, unit="model", disable=not progress, leave=False)
    order = sorted(todo)
    if int(workers) == 1 or len(order) < 2:
        for i in order:
            store(i, _compute_blocks(items[i], [configs[j] for j in todo[i]]))
            bar.update()
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=int(workers), mp_context=mp.get_context("spawn"),
                                 initializer=_worker_init) as pool:
            futures = [pool.submit(_compute_blocks, items[i], [configs[j] for j in todo[i]]) for i in order]
            for i, fut in zip(order, futures):
                store(i, fut.result())
                bar.update()
    bar.close()

    rows, names, failures = [], [], []
    for i, item in enumerate(items):
        name = item.name if isinstance(item, Mesh) else Path(item).stem
        if i in errors:
            failures.append((name, errors[i]))
        else:
            rows.append(np.concatenate(blocks[i]))
            names.append(name)
    width = sum(c.width for c in configs)
    D = np.vstack(rows) if rows else np.zeros((0, width))
    return BatchResult(D, names, failures, n_cached)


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
    workers: int = 1,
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
        ``"raise"``: raise a :class:`TemplateDescriptorError` naming it.
    workers : int, default 1
        Processes (see :func:`describe_configs_batch`); results do not depend on it.

    Returns
    -------
    BatchResult
        Rows equal ``describe(load_mesh(item), templates, mapping, ...)``.
    """
    _check_mapping(mapping)
    configs = [Config(T, mapping, alpha, n_samples, seed, tolerance) for T in resolve_templates(templates)]
    return describe_configs_batch(list(items), configs, cache_dir=cache_dir, progress=progress,
                                  on_error=on_error, desc=f"describe ({mapping})", workers=workers)
