"""The paper's experiments (§3): Tables 1 and 2, Figure 2, precision–recall, and peers.

:func:`run_benchmark` describes every model of a benchmark (the Watertight
models by default) under every configuration the paper reports, computes the
leave-one-out statistics, and writes

* ``benchmark.json`` -- ``{"table1": {...}, "table2": {...}, "peers": {...}, "table3": {...}, "meta": {...}}``,
  each row ``{NN, FT, ST, DCG, ADR}`` in percent;
* ``tables.md`` -- both tables beside the paper's numbers, the difference per
  cell, the peers, Table 3 (fusion and re-ranking) and the checks of
  the paper's claims;
* ``figure2.png`` -- per-class ADR by template (the paper's Figure 2);
* ``precision_recall.png``.

Every descriptor block is cached per (model, template, mapping, parameters,
version) so a rerun only computes what changed.
"""

from __future__ import annotations

import json
import logging
import os
import platform
import resource
import time
from collections.abc import Mapping, Sequence
from functools import partial
from pathlib import Path

import numpy as np

from . import __version__
from .batch import describe_blocks_batch, repair_steps
from .datasets import Dataset
from .descriptor import D2Block, ShapeDNABlock, TemplateBlock, ViewsBlock
from .errors import MeshError, ParameterError
from .estimator import TemplateDescriptor
from .params import HYBRID_FAMILIES, HYBRID_TEMPLATES, param
from .repair import remeshed_shares
from .retrieval import (
    METRICS,
    STAT_NAMES,
    distance_matrix,
    fuse,
    precision_recall,
    rerank,
    retrieval_stats,
)
from .search import FusionState, QueryConfig, Retriever
from .template import Template

log = logging.getLogger(__name__)

__all__ = ["PAPER_TABLE1", "PAPER_TABLE2", "TABLE2_TEMPLATES", "GRID_K", "GRID_ALPHA", "run_benchmark", "table3",
           "rerank_grid", "cross_validate_rerank"]


def _row(*v: float) -> dict:
    return dict(zip(STAT_NAMES, v))


#: Table 1 of the paper (sphere template; 400 models, 20 classes).
PAPER_TABLE1 = {
    "projection": _row(76.8, 31.4, 45.6, 68.3, 55.5),
    "mean-value": _row(73.5, 32.3, 45.2, 68.0, 55.7),
    "shepard-1": _row(61.0, 25.0, 39.3, 61.5, 46.3),
    "shepard-2": _row(71.3, 26.9, 41.8, 64.8, 50.4),
    "shepard-3": _row(72.0, 27.3, 40.7, 65.0, 50.8),
}

#: Table 2 of the paper (mean-value; the paper's Pliers, Horse, Teddy-bear, Fish, Hand).
PAPER_TABLE2 = {
    "sphere": _row(73.5, 32.3, 45.2, 68.0, 55.7),
    "plier": _row(72.5, 34.5, 49.6, 68.6, 55.6),
    "fourleg": _row(78.8, 34.8, 48.4, 70.0, 57.9),
    "teddy": _row(77.0, 35.1, 49.2, 69.7, 58.0),
    "fish": _row(78.8, 35.8, 49.9, 70.5, 58.3),
    "hand": _row(80.5, 35.6, 49.6, 70.9, 58.3),
    "combined": _row(81.3, 39.0, 55.1, 73.3, 61.6),
}

#: The bundled templates of Table 2, in the paper's order.
TABLE2_TEMPLATES = HYBRID_TEMPLATES


#: Sensitivity grid of the re-ranking parameters.
GRID_K = (5, 10, 15, 20)
GRID_ALPHA = (0.7, 0.8, 0.9, 0.95, 0.99)

#: The families fused into the hybrid of Table 3 (the index defaults).
HYBRID = HYBRID_FAMILIES


def _stat_row(D: np.ndarray, labels) -> dict:
    s = retrieval_stats(D, labels)
    return {k: float(s[k]) for k in STAT_NAMES}


def _sub(D: dict, idx: np.ndarray) -> dict:
    return {k: v[np.ix_(idx, idx)] for k, v in D.items()}


#: Selection criteria of :func:`cross_validate_rerank`: FT alone, or the mean of the four statistics
#: the targets are stated in (NN, FT, ST, DCG); the second is the default.
CRITERIA = {"mean4": ("NN", "FT", "ST", "DCG"), "FT": ("FT",)}


def default_fusion(distances: dict, families: Sequence[str], remeshed: Mapping[str, float] | None = None
                   ) -> np.ndarray:
    """The dense form of the index's default fusion: each family's distances over its scale, weighed by its fixed
    weight (:func:`~template_descriptor.retrieval.family_weights`) times its coherence prior and, where
    ``remeshed`` gives the share of the models each family saw remeshed, its remesh prior."""
    from .retrieval import COHERENCE_K, coherence, coherence_prior, family_weights, remesh_prior

    mats = {f: distances[f] for f in families}
    n = len(next(iter(mats.values())))
    w = family_weights(list(mats))
    if len(mats) > 1 and n > 2:
        w = w * coherence_prior([coherence(D, min(COHERENCE_K, n - 1)) for D in mats.values()])
        if remeshed:
            w = w * remesh_prior([remeshed.get(f, 0.0) for f in mats])
    return fuse(mats, weights=w / w.sum())


def adaptive_fusion(distances: dict, families: Sequence[str]) -> np.ndarray:
    """The dense query-adaptive fusion (:func:`~template_descriptor.retrieval.fuse`'s default), the rule before
    fixed weights; for the studies of that rule (scripts/fusion_study.py, scripts/make_pose_collection.py)."""
    return fuse({f: distances[f] for f in families})


def rerank_grid(distances: dict, labels, families=HYBRID, grid_k=GRID_K, grid_alpha=GRID_ALPHA, *,
                fusion=default_fusion) -> dict:
    """Statistics of the re-ranked fusion of ``families`` (``fusion``: :func:`default_fusion`, or
    :func:`adaptive_fusion`) for every (k, α) of the grid.

    Returns
    -------
    dict
        statistic name -> (len(grid_k), len(grid_alpha)) array (NaN where k ≥ the collection size).
    """
    F = fusion(distances, families)
    G = {s: np.full((len(grid_k), len(grid_alpha)), np.nan) for s in STAT_NAMES}
    for i, k in enumerate(grid_k):
        if k >= len(labels):
            continue
        for j, a in enumerate(grid_alpha):
            r = retrieval_stats(rerank(F, k=k, alpha=a), labels)
            for st in STAT_NAMES:
                G[st][i, j] = r[st]
    return G


def _criterion(G: dict, criterion: str) -> np.ndarray:
    return np.mean([G[s] for s in CRITERIA[criterion]], axis=0)


def cross_validate_rerank(distances: dict, labels, *, seed: int = 0, families=HYBRID,
                          criterion: str = "mean4", fusion=default_fusion) -> dict:
    """2-fold cross-validation of (k, α) over classes.

    The classes are split in two halves by a seeded permutation; each half is a collection of its
    own (fusion scales, weights and graph recomputed on it).  On each half the grid point with the
    best ``criterion`` (default: the mean of NN, FT, ST and DCG of the re-ranked hybrid) is picked, and
    the statistics of that pick are reported on the *other* half, beside Shape-DNA's there.  The rule
    for a default: the two folds' pick when they agree, otherwise the grid point with the larger of the
    two halves' minimum criterion.

    Returns
    -------
    dict
        ``halves`` (two lists of classes), ``grids`` (per half, statistic -> array), ``picks`` (two
        (k, α)), ``folds`` (per fold: chosen on, reported on, k, alpha, hybrid+rerank row, shape-dna
        row), ``default`` ((k, α) by the rule above), ``criterion``; None when a half of the classes has
        too few models for every k of the grid (a small collection).
    """
    labels = np.asarray(labels)
    classes = list(dict.fromkeys(labels.tolist()))
    perm = np.random.default_rng(seed).permutation(len(classes))
    h = len(classes) // 2
    halves = [sorted(classes[i] for i in perm[:h]), sorted(classes[i] for i in perm[h:])]
    idx = [np.flatnonzero(np.isin(labels, half)) for half in halves]
    grids = [rerank_grid(_sub(distances, ix), labels[ix], families, fusion=fusion) for ix in idx]
    crit = [_criterion(G, criterion) for G in grids]
    if any(np.all(np.isnan(C)) for C in crit):  # a half has no more models than the grid's smallest k
        return None
    picks = [np.unravel_index(np.nanargmax(C), C.shape) for C in crit]
    if picks[0] == picks[1]:
        best = picks[0]
    else:
        best = max(picks, key=lambda p: min(crit[0][p], crit[1][p]))
    folds = []
    for a in (0, 1):
        b = 1 - a
        k, alpha = GRID_K[picks[a][0]], GRID_ALPHA[picks[a][1]]
        Ds = _sub(distances, idx[b])
        folds.append({"chosen_on": a + 1, "reported_on": b + 1, "k": k, "alpha": alpha,
                      "hybrid+rerank": _stat_row(rerank(fusion(Ds, families), k=k, alpha=alpha),
                                                 labels[idx[b]]),
                      "shape-dna": _stat_row(Ds["shape-dna"], labels[idx[b]])})
    return {"seed": seed, "criterion": criterion, "halves": halves,
            "grids": [{st: G[st].tolist() for st in STAT_NAMES} for G in grids],
            "picks": [(GRID_K[p[0]], GRID_ALPHA[p[1]]) for p in picks], "folds": folds,
            "default": (GRID_K[best[0]], GRID_ALPHA[best[1]])}


def _loo(descriptors: dict, families: Sequence[str], reranked: bool, config: QueryConfig,
         remeshed: Mapping[str, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Leave-one-out through the index's query path (the :class:`~template_descriptor.search.Retriever` a
    :class:`~template_descriptor.index.ShapeIndex` answers with): each model queried with its own descriptor,
    itself dropped from its hits; ``remeshed``: each family's share of models it saw remeshed (the index's
    remesh prior).  Returns (rank matrix, the queries' family weights)."""
    blocks = {f: descriptors[f] for f in families}
    state = None
    if remeshed:
        state = FusionState.fit(blocks, k=config.fusion_k, remeshed={f: remeshed.get(f, 0.0) for f in families})
    r = Retriever(blocks, config, state=state)
    _, _, W = r.fused.search(r.fused.X, 1)
    return r.leave_one_out(rerank=reranked), W


def table3(descriptors: dict, labels, *, config: QueryConfig | None = None, seed: int = 0,
           remeshed: Mapping[str, float] | None = None) -> dict:
    """Table 3: each family, the fused hybrid, and their re-ranked forms, as ``query`` returns them.

    Every row is leave-one-out through :meth:`ShapeIndex.query <template_descriptor.index.ShapeIndex.query>`'s
    path (:meth:`~template_descriptor.index.ShapeIndex.leave_one_out`): the table is what a user of the index
    gets.  The sensitivity grid and the cross-validation of (k, α) re-rank dense matrices of the
    collection's halves (:func:`rerank_grid`, :func:`cross_validate_rerank`).

    Parameters
    ----------
    descriptors : dict
        ``{"template": (n, 120), "shape-dna": (n, 20), "d2": (n, 64), "views": (n, d)}``: the 6-template
        combined descriptor and the peers (the hybrid fuses those of the index defaults that are given).
    labels : sequence of n class labels
    config : QueryConfig, optional
        The query path's settings (default: the index defaults).
    seed : seed of the class split of :func:`cross_validate_rerank`.
    remeshed : mapping family -> float, optional
        The share of the models each family saw remeshed (:func:`~template_descriptor.repair.remeshed_shares`
        of the batch's repair records), for the remesh prior an index of these models would have.

    Returns
    -------
    dict
        ``rows`` (name -> statistics), ``distances`` (name -> (n, n) rank matrix, not written to JSON),
        ``grid`` (FT over GRID_K × GRID_ALPHA), ``cv`` (:func:`cross_validate_rerank`),
        ``weights`` (class -> mean adaptive weight per hybrid family), ``k``, ``alpha``.
    """
    config = config or QueryConfig()
    hybrid = tuple(f for f in HYBRID if f in descriptors)  # the index defaults that were described
    rows_cfg = {"combined": (("template",), False), "shape-dna": (("shape-dna",), False), "d2": (("d2",), False),
                **({"views": (("views",), False)} if "views" in descriptors else {}),
                "hybrid": (hybrid, False), "combined+rerank": (("template",), True),
                "shape-dna+rerank": (("shape-dna",), True),
                **({"views+rerank": (("views",), True)} if "views" in descriptors else {}),
                "hybrid+rerank": (hybrid, True),
                # earlier hybrids, shown for comparison: three families, two
                **({"template+shape-dna+d2+rerank": (("template", "shape-dna", "d2"), True)}
                   if "views" in descriptors else {}),
                "template+shape-dna+rerank": (("template", "shape-dna"), True)}
    dists, W = {}, None
    for name, (fams, rr) in rows_cfg.items():
        dists[name], w = _loo(descriptors, fams, rr, config, remeshed)
        if fams == hybrid:
            W = w
    rows = {name: _stat_row(M, labels) for name, M in dists.items()}
    per_class = {name: {c: {s: float(v[s]) for s in ("NN", "FT")} for c, v in
                        retrieval_stats(dists[name], labels, per_class=True)["per_class"].items()}
                 for name in ("combined", "shape-dna", "d2", "hybrid+rerank")}
    lab = np.asarray(labels)
    weights = {c: {f: float(W[lab == c, i].mean()) for i, f in enumerate(hybrid)} for c in dict.fromkeys(lab.tolist())}
    D = {f: distance_matrix(X, metric=METRICS.get(f, "euclidean")) for f, X in descriptors.items()}
    fusion = partial(default_fusion, remeshed=remeshed)
    grid = rerank_grid(D, labels, hybrid, fusion=fusion)
    return {"rows": rows, "distances": dists, "grid": {st: grid[st].tolist() for st in ("NN", "FT")},
            "cv": cross_validate_rerank(D, labels, seed=seed, families=hybrid, fusion=fusion), "weights": weights,
            "per_class": per_class, "families": list(hybrid),
            "k": config.rerank_k, "alpha": config.rerank_alpha}


def _family_seconds(paths, estimator: TemplateDescriptor, n: int = 10) -> dict:
    """Wall seconds per model of each family, on ``n`` models spread over the benchmark, one process, no cache."""
    pick = [paths[i] for i in np.linspace(0, len(paths) - 1, min(n, len(paths))).round().astype(int)]
    out = {}
    for fam in ("template", "shape-dna", "d2", "views"):
        e = TemplateDescriptor(**{**estimator.get_params(), "templates": TABLE2_TEMPLATES, "mapping": "mean-value",
                                  "families": (fam,), "n_jobs": 1, "verbose": False})
        t = time.perf_counter()
        e.describe_batch(pick, cache_dir=None, on_error="raise")
        out[fam] = (time.perf_counter() - t) / len(pick)
    return out


def _peak_rss_mib() -> float:
    """Peak resident memory of this process and of its largest finished worker (MiB)."""
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, child) / 1024.0


def run_benchmark(
    data: str | os.PathLike | None = None,
    out: str | os.PathLike = "results",
    *,
    estimator: TemplateDescriptor | None = None,
    cache_dir: str | os.PathLike | None = ".cache/benchmark",
    peers: bool = True,
    limit: int | None = None,
) -> dict:
    """Run the paper's experiments and write the result files.

    Parameters
    ----------
    data : path, optional
        A benchmark folder with meshes and a ``.cla`` file (default: the
        Watertight models beside the repository).
    out : path, default "results"
        Output folder.
    estimator : TemplateDescriptor, optional
        Supplies the parameters the paper leaves open: ``tolerance`` (mean-value far field, 0 = exact),
        ``samples`` (Shepard), ``random_state``, ``n_jobs`` (processes; results do not depend on it)
        and ``verbose``.  Templates and mappings are the paper's.
    cache_dir : path or None, default ".cache/benchmark"
        Descriptor cache (None: no cache).
    peers : bool, default True
        Also compute Shape-DNA and D2.
    limit : int, optional
        Use only the first ``limit`` models (smoke tests).

    Returns
    -------
    dict
        What ``benchmark.json`` holds.
    """
    ds = Dataset.watertight(data) if data is None else Dataset.from_folder(data)
    if limit is not None:
        ds = ds.subset(range(min(limit, len(ds))))
    if ds.labels is None:
        raise ParameterError(f"{data}: the benchmark needs a .cla class file beside the meshes")
    labels = list(ds.labels)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    estimator = estimator or TemplateDescriptor()
    tolerance, seed = estimator.tolerance, estimator.random_state
    batch = dict(cache_dir=cache_dir, progress=estimator.verbose, on_error="collect", workers=estimator.n_jobs,
                 repair=estimator.repair)
    templates = {name: Template.load(name, n_harmonics=estimator.n_harmonics) for name in TABLE2_TEMPLATES}
    sphere = templates["sphere"]

    table1_cfg = {
        "projection": TemplateBlock(sphere, "projection"),
        "mean-value": TemplateBlock(sphere, "mean-value", tolerance=tolerance),
        **{f"shepard-{a}": TemplateBlock(sphere, "shepard", alpha=float(a), samples=estimator.samples,
                                         random_state=seed) for a in (1, 2, 3)},
    }
    table2_cfg = {name: TemplateBlock(T, "mean-value", tolerance=tolerance) for name, T in templates.items()}
    configs = list(table1_cfg.values()) + [c for n, c in table2_cfg.items() if n != "sphere"]
    names = list(table1_cfg) + [f"mv-{n}" for n in table2_cfg if n != "sphere"]

    pcfg = [ShapeDNABlock(estimator.n_eigenvalues, estimator.shape_dna_weighting),
            D2Block(estimator.d2_bins, seed), ViewsBlock()] if peers else []
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    # one pass over the models for every block: each file is read, repaired and normalized once
    res = describe_blocks_batch(ds.paths, configs + pcfg, desc="descriptors", **batch)
    if res.failures:  # every model or none: the statistics are over the whole collection
        raise MeshError(f"{len(res.failures)} of {len(ds)} models could not be described, so the benchmark "
                        "stops:\n" + "\n".join(f"  {n}: {why}" for n, why in res.failures))
    timings["descriptors_s"] = time.perf_counter() - t0
    n_table = sum(c.width for c in configs)
    blocks = _split(res.descriptors[:, :n_table], configs, names)
    blocks["mv-sphere"] = blocks["mean-value"]

    rows1 = {k: _stats(blocks[k], labels) for k in table1_cfg}
    desc2 = {k: blocks[f"mv-{k}"] for k in table2_cfg}
    desc2["combined"] = np.hstack([desc2[k] for k in table2_cfg])
    full2 = {k: retrieval_stats(distance_matrix(v), labels, per_class=True) for k, v in desc2.items()}
    rows2 = {k: {s: float(r[s]) for s in STAT_NAMES} for k, r in full2.items()}
    per_class_adr = {k: {c: v["ADR"] for c, v in r["per_class"].items()} for k, r in full2.items()}
    # Leave-one-template-out: is every template useful in the combination?
    loo = {}
    for k in table2_cfg:
        rest = np.hstack([desc2[j] for j in table2_cfg if j != k])
        loo[k] = _stats(rest, labels)

    peer_rows: dict[str, dict] = {}
    peer_desc: dict[str, np.ndarray] = {}
    if peers:
        peer_desc = _split(res.descriptors[:, n_table:], pcfg, [c.family for c in pcfg])
        peer_rows = {k: _stats(v, labels, METRICS.get(k, "euclidean")) for k, v in peer_desc.items()}
        if estimator.shape_dna_weighting == "index":  # beside the raw spectrum, which Euclidean distance swamps
            raw = peer_desc["shape-dna"] * np.arange(1, estimator.n_eigenvalues + 1)
            peer_rows["shape-dna (raw λ·A)"] = _stats(raw, labels)
        peer_rows["d2 (L2)"] = _stats(peer_desc["d2"], labels)
    t3: dict = {}
    if peers:
        t2 = time.perf_counter()
        t3 = table3({"template": desc2["combined"], **peer_desc}, labels, seed=seed,
                    remeshed=remeshed_shares(res.repairs, ["template", *peer_desc]))
        timings["table3_s"] = time.perf_counter() - t2
        t3["seconds_per_model"] = _family_seconds(ds.paths, estimator)
        t3["seconds_fuse_rerank"] = timings["table3_s"]
    timings["total_s"] = time.perf_counter() - t0

    meta = {
        "models": len(ds),
        "classes": len(set(labels)),
        "data": str(ds.root) if getattr(ds, "root", None) else str(data),
        "tolerance": tolerance,
        "shepard_samples": estimator.samples,
        "random_state": seed,
        "projection_rays": sphere.n_vertices,
        "N": sphere.n_harmonics,
        "version": __version__,
        "cached_rows": res.cached,
        "repair_steps": repair_steps(res.repairs),
        "paper_data": _is_paper_data(ds, labels),
        "timings": {k: round(v, 2) for k, v in timings.items()},
        "peak_rss_mib": round(_peak_rss_mib(), 1),
        "cpu_count": os.cpu_count(),
        "workers": estimator.n_jobs,
        "python": platform.python_version(),
    }
    result = {"table1": rows1, "table2": rows2, "peers": peer_rows, "leave_one_template_out": loo,
              "per_class_adr": per_class_adr, "meta": meta}
    if t3:
        result["table3"] = {k: v for k, v in t3.items() if k != "distances"}
    (out / "benchmark.json").write_text(json.dumps(_rounded(result), indent=1) + "\n")
    (out / "tables.md").write_text(_tables_md(result))
    _figure2(per_class_adr, out / "figure2.png")
    curves = {**{f"T1 {k}": distance_matrix(blocks[k]) for k in table1_cfg},
              **{f"T2 {k}": distance_matrix(v) for k, v in desc2.items() if k != "sphere"}}
    if t3:  # the peers and the fused / re-ranked rows of Table 3
        curves.update({f"T3 {k}": v for k, v in t3["distances"].items() if k != "combined"})
    _pr_figure(curves, labels, out / "precision_recall.png")
    return result


def _split(D: np.ndarray, configs, names) -> dict[str, np.ndarray]:
    out, start = {}, 0
    for name, c in zip(names, configs):
        out[name] = D[:, start:start + c.width]
        start += c.width
    return out


def _stats(X: np.ndarray, labels, metric: str = "euclidean") -> dict:
    s = retrieval_stats(distance_matrix(X, metric=metric), labels)
    return {k: float(s[k]) for k in STAT_NAMES}


def _rounded(obj):
    """Statistics to 3 decimals (metadata such as the tolerance, and the grid's α, are kept exact)."""
    if isinstance(obj, dict):
        return {k: (v if k in ("meta", "picks", "default", "alpha") else _rounded(v)) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_rounded(v) for v in obj]
    if isinstance(obj, float):
        return round(obj, 3) if np.isfinite(obj) else None
    return obj


# ------------------------------------------------------------------ reports


def _is_paper_data(ds, labels) -> bool:
    """Whether the benchmark runs on the paper's set (400 models, the Watertight classes), so its numbers apply."""
    names = set(labels)
    return len(labels) == 400 and {"Human", "Cup", "Octopus", "Bearing", "Fourleg"} <= names


def _table(rows: dict, paper: dict, title: str, label: str) -> list[str]:
    lines = [f"### {title}", "",
             f"| {label} | " + " | ".join(f"{s} ours | paper | Δ" for s in STAT_NAMES) + " |",
             "|---|" + "---:|---:|---:|" * len(STAT_NAMES)]
    for name, r in rows.items():
        p = paper.get(name)
        cells = []
        for s in STAT_NAMES:
            if p is None:
                cells.append(f"{r[s]:.1f} | – | –")
            else:
                d = r[s] - p[s]
                flag = " **!**" if abs(d) > 5 else ""
                cells.append(f"{r[s]:.1f} | {p[s]:.1f} | {d:+.1f}{flag}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines + [""]


def _claims(result: dict) -> list[str]:
    t1, t2, loo = result["table1"], result["table2"], result["leave_one_template_out"]
    mv, pj = t1["mean-value"], t1["projection"]
    diff = max(abs(mv[s] - pj[s]) for s in STAT_NAMES)
    shep = {k: v for k, v in t1.items() if k.startswith("shepard")}
    shep_worse = all(v[s] < mv[s] for v in shep.values() for s in ("FT", "ST", "DCG", "ADR"))
    worst = min(shep, key=lambda k: shep[k]["ADR"])
    singles = {k: v for k, v in t2.items() if k != "combined"}
    best_single = max(singles, key=lambda k: singles[k]["ADR"])
    comb = t2["combined"]
    comb_best = all(comb[s] >= max(v[s] for v in singles.values()) for s in STAT_NAMES)
    useful = [k for k in loo if loo[k]["ADR"] < comb["ADR"]]

    def yes(b):
        return "holds" if b else "does **not** hold"

    return [
        "## The paper's claims, checked",
        "",
        f"1. *Mean-value ≈ projection*: the largest difference over the five statistics is {diff:.1f} points "
        f"(mean-value ADR {mv['ADR']:.1f}, projection ADR {pj['ADR']:.1f}); the claim {yes(diff <= 5)} "
        "at a 5-point margin.",
        f"2. *Shepard clearly worse than mean-value* (FT, ST, DCG, ADR for every α): {yes(shep_worse)}.",
        f"3. *α = 1 worst*: the lowest Shepard ADR is {worst}'s; the claim {yes(worst == 'shepard-1')}.",
        f"4. *Every template useful*: removing a template from the combination lowers ADR for "
        f"{len(useful)} of {len(loo)} templates ({', '.join(useful) or 'none'}); the claim "
        f"{yes(len(useful) == len(loo))}.",
        f"5. *Combined best*: the concatenation is at least as good as the best single template "
        f"({best_single}) on every statistic: {yes(comb_best)} (combined ADR {comb['ADR']:.1f}, "
        f"{best_single} {singles[best_single]['ADR']:.1f}).",
        "",
    ]


def _tables_md(result: dict) -> str:
    m = result["meta"]
    lines = [
        "# Tables 1–2 of Rustamov (2009), reproduced",
        "",
        (("Produced by `make benchmark` (`template-descriptor benchmark --data ../shared/data/watertight "
          "--out results/ --workers 2 --clean-cache`, then `python scripts/investigate.py --out results/`)"
          if m.get("paper_data", True) else
          f"Produced by `template-descriptor benchmark --data {m['data']} --workers {m.get('workers', 2)} "
          "--clean-cache` (the defaults)")
         if m["tolerance"] == param("tolerance").default and "table3" in result else
         "Produced by `template-descriptor benchmark` with the tolerance and options below (`make benchmark-exact`, "
         "`make far-field`)")
        + f" (version {m['version']}); every number below comes from `benchmark.json`.",
        "",
        f"**Data.** {m['models']} models in {m['classes']} classes ({m['data']}). The paper used the 400 "
        "models in 20 classes of the SHREC 2007 Watertight track; where the data here is that set, every "
        "cell compares like with like. Cells marked **!** differ from the paper by more than 5 points.",
        "",
        f"**Set-up.** N = {m['N']} coefficients per template; Euclidean distance; leave-one-out queries. "
        f"Projection: {m['projection_rays']} rays (the sphere template's vertices), a missed ray gets 0 "
        f"(Saupe–Vranić). Shepard: {m['shepard_samples']} area-uniform samples per model (seed {m['random_state']}). "
        f"Mean-value: {_mean_value_mode(m['tolerance'])}.",
        "",
    ]
    on_paper = m.get("paper_data", True)
    lines += _table(result["table1"], PAPER_TABLE1 if on_paper else {}, "Table 1: mapping methods on the sphere",
                    "mapping")
    lines += _table(result["table2"], PAPER_TABLE2 if on_paper else {}, "Table 2: templates, mean-value",
                    "template")
    if result["peers"]:
        lines += _table(result["peers"], {}, "Peers on the same models and statistics", "descriptor")
        lines += ["Shape-DNA: the first 20 non-zero Laplace–Beltrami eigenvalues λ_i of the model (cotangent/Voronoi), "
                  "times the surface area A, compared as Reuter et al. recommend: Euclidean distance of λ_i·A / i "
                  "(lapy's `reweight_ev`); 'raw λ·A' is the unweighted spectrum, whose largest eigenvalues swamp "
                  "a Euclidean distance. "
                  "D2: Osada et al. 2002 shape distribution, 64-bin histogram of distances between seeded random "
                  "surface point pairs, compared by the L1 distance of the histograms as Osada et al. do "
                  "('L2': Euclidean).", ""]
    if result.get("table3"):
        lines += _table3_md(result["table3"], m["tolerance"])
    loo = result["leave_one_template_out"]
    lines += ["### Combination without one template", "",
              "| left out | " + " | ".join(STAT_NAMES) + " |", "|---|" + "---:|" * len(STAT_NAMES)]
    for k, r in loo.items():
        lines.append(f"| {k} | " + " | ".join(f"{r[s]:.1f}" for s in STAT_NAMES) + " |")
    lines.append("")
    if result.get("table3", {}).get("per_class"):
        pc = result["table3"]["per_class"]
        cols = list(pc)
        lines += ["### Per class (FT)", "", "| class | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
        for c in next(iter(pc.values())):
            lines.append(f"| {c} | " + " | ".join(f"{pc[k][c]['FT']:.1f}" for k in cols) + " |")
        lines.append("")
    if m.get("repair_steps"):
        lines += ["### Repair", "", "`repair=\"auto\"` (the default), per model: "
                  + ", ".join(f"{v} {k}" for k, v in sorted(m["repair_steps"].items()))
                  + " (none: used as it was; basic: welded or cleaned; meshfix: closed by MeshFix for the "
                  "mean-value mapping, the other families on the mesh as it was; remesh: a polygon soup, whose "
                  "watertight remesh every family but the Shepard and projection mappings takes; docs/repair.md).",
                  ""]
    if on_paper:
        lines += _claims(result)
    t = m["timings"]
    what = "tables 1–3, peers included" if "table3" in result else "tables 1–2"
    lines += ["## Run", "",
              f"Wall time: descriptors of every model ({what}) {t['descriptors_s']:.0f} s"
              + (f", fusion and re-ranking {t['table3_s']:.0f} s" if "table3_s" in t else "")
              + f", total {t['total_s']:.0f} s ({m['cached_rows']} of {m['models']} models fully from the cache); "
              f"peak memory {m['peak_rss_mib']:.0f} MiB; {m['cpu_count']} CPUs; Python {m['python']}.", ""]
    notes = Path(__file__).with_name("benchmark_notes.md")
    if notes.is_file():
        lines += [notes.read_text()]
    return "\n".join(lines)


def _mean_value_mode(tolerance: float) -> str:
    return "exact" if not tolerance else f"far field, tolerance {tolerance:g}"


def _table3_md(t3: dict, m_tol: float) -> list[str]:
    rows, cv = t3["rows"], t3["cv"]
    hr, sd = rows["hybrid+rerank"], rows["shape-dna"]
    beats = all(hr[s] > sd[s] for s in STAT_NAMES)
    lines = ["### Table 3: fusion and re-ranking", "",
             "Every row is computed by the search `query` runs (`ShapeIndex` / `search.Retriever`, leave-one-out: "
             "each model queried against the others). combined: the six templates' descriptor (Table 2); hybrid: "
             f"{', '.join(t3.get('families', HYBRID))} fused (each family's distances divided by its median "
             "distance, weighed by the family's fixed weight (retrieval.FAMILY_WEIGHTS) times its coherence "
             "prior; no labels; results/fusion_collections.md); "
             f"+rerank: diffusion on the symmetric fused k-NN graph, k = {t3['k']}, α = {t3['alpha']} "
             "(the library defaults, chosen by the cross-validation below in scripts/fusion_study.py); "
             "template+shape-dna+d2+rerank and template+shape-dna+rerank: earlier hybrids, for comparison.", "",
             "| descriptor | " + " | ".join(STAT_NAMES) + " |", "|---|" + "---:|" * len(STAT_NAMES)]
    for name, r in rows.items():
        lines.append(f"| {name} | " + " | ".join(f"{r[s]:.1f}" for s in STAT_NAMES) + " |")
    lines += ["", "hybrid+rerank against Shape-DNA: " + ", ".join(f"{s} {hr[s] - sd[s]:+.1f}" for s in STAT_NAMES)
              + f" (beats it on every statistic: {'yes' if beats else '**no**'}).", ""]
    lines += ["**Sensitivity** (NN / FT of hybrid+rerank):", "",
              "| k \\ α | " + " | ".join(str(a) for a in GRID_ALPHA) + " |", "|---|" + "---:|" * len(GRID_ALPHA)]
    for i, k in enumerate(GRID_K):
        cells = []
        for j in range(len(GRID_ALPHA)):
            nn, ft = t3["grid"]["NN"][i][j], t3["grid"]["FT"][i][j]
            cells.append("–" if nn is None or ft is None else f"{nn:.1f} / {ft:.1f}")
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    if cv is None:
        lines += ["", "**2-fold cross-validation over classes**: not run, a half of the classes has too few "
                  "models for the grid's k.", ""]
        return lines + _weights_md(t3, m_tol)
    crit = " + ".join(CRITERIA[cv["criterion"]])
    lines += ["", f"**2-fold cross-validation over classes** (seed {cv['seed']}; each half a collection of its own; "
              f"(k, α) picked by the mean of {crit} on one half, reported on the other). Half 1: "
              + ", ".join(cv["halves"][0])
              + ". Half 2: " + ", ".join(cv["halves"][1]) + ".", "",
              "| fold | k | α | " + " | ".join(f"{s} hybrid+rerank" for s in STAT_NAMES) + " | FT Shape-DNA |",
              "|---|---:|---:|" + "---:|" * (len(STAT_NAMES) + 1)]
    for f in cv["folds"]:
        r = f["hybrid+rerank"]
        lines.append(f"| chosen on {f['chosen_on']}, reported on {f['reported_on']} | {f['k']} | {f['alpha']} | "
                     + " | ".join(f"{r[s]:.1f}" for s in STAT_NAMES) + f" | {f['shape-dna']['FT']:.1f} |")
    dk, da = cv["default"]
    lines += ["", "The rule (the folds' common pick, else the larger minimum of the criterion over the halves) "
              f"gives k = {dk}, "
              f"α = {da}; this run used k = {t3['k']}, α = {t3['alpha']}.", ""]
    return lines + _weights_md(t3, m_tol)


def _weights_md(t3: dict, m_tol: float) -> list[str]:
    lines: list[str] = []
    w = t3["weights"]
    fams = list(next(iter(w.values()))) if w else list(HYBRID)
    lines += ["**Fusion weights per class** (mean over the class's queries; the same for every query under "
              "fixed weights):", "",
              "| class | " + " | ".join(f"w {f}" for f in fams) + " |", "|---|" + "---:|" * len(fams)]
    for c, ws in w.items():
        lines.append(f"| {c} | " + " | ".join(f"{ws[f]:.2f}" for f in fams) + " |")
    sec = t3.get("seconds_per_model", {})
    if sec:
        lines += ["", "**Time per model** (one process, no cache, 10 models spread over the benchmark): "
                  + ", ".join(f"{f} {v:.2f} s" for f, v in sec.items())
                  + f" (template: six templates, mean-value {_mean_value_mode(m_tol)}); fusion and re-ranking of "
                  "the whole collection, "
                  f"with the grid and the cross-validation: {t3['seconds_fuse_rerank']:.0f} s."]
    return lines + [""]


def _figure2(per_class_adr: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(per_class_adr)
    classes = list(next(iter(per_class_adr.values())))
    x = np.arange(len(classes))
    w = 0.8 / len(keys)
    fig, ax = plt.subplots(figsize=(14, 4.5))
    for i, k in enumerate(keys):
        ax.bar(x + (i - (len(keys) - 1) / 2) * w, [per_class_adr[k][c] for c in classes], w, label=k)
    ax.set_xticks(x, classes, rotation=45, ha="right")
    ax.set_ylabel("ADR (%)")
    ax.set_ylim(0, 112)  # room for the legend above the bars
    ax.set_yticks(range(0, 101, 20))
    ax.set_title("Average dynamic recall per class, by template (mean-value)")
    ax.legend(ncol=len(keys), fontsize=8, loc="upper center")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _pr_figure(dists: dict, labels, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 6))
    for k, D in dists.items():
        r, p = precision_recall(D, labels)
        t3 = k.startswith("T3")
        ax.plot(r, p, label=k, lw=2.2 if k.endswith("hybrid+rerank") else 1.8 if "combined" in k else 1.0,
                ls="--" if t3 and "rerank" not in k else ":" if t3 and "hybrid" not in k else "-",
                color="black" if k.endswith("hybrid+rerank") else None)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("Precision–recall, leave-one-out")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
