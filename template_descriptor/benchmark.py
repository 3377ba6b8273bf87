"""The paper's experiments (§3): Tables 1 and 2, Figure 2, precision–recall, and peers.

:func:`run_benchmark` describes every model of a benchmark (the Watertight
models by default) under every configuration the paper reports, computes the
leave-one-out statistics, and writes

* ``benchmark.json`` -- ``{"table1": {...}, "table2": {...}, "peers": {...}, "meta": {...}}``,
  each row ``{NN, FT, ST, DCG, ADR}`` in percent;
* ``tables.md`` -- both tables beside the paper's numbers, the difference per
  cell, the peers, and the checks of the paper's claims;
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
from pathlib import Path

import numpy as np

from . import __version__
from .batch import describe_blocks_batch
from .datasets import Dataset
from .descriptor import PeerBlock, TemplateBlock
from .params import TemplateDescriptor
from .retrieval import STAT_NAMES, distance_matrix, precision_recall, retrieval_stats
from .template import Template

log = logging.getLogger(__name__)

__all__ = ["PAPER_TABLE1", "PAPER_TABLE2", "TABLE2_TEMPLATES", "run_benchmark"]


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
TABLE2_TEMPLATES = ("sphere", "plier", "fourleg", "teddy", "fish", "hand")


def _peak_rss_mib() -> float:
    """Peak resident memory of this process and of its largest finished worker (MiB)."""
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, child) / 1024.0


def run_benchmark(
    data: str | os.PathLike | None = None,
    out: str | os.PathLike = "results",
    *,
    params: TemplateDescriptor | None = None,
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
    params : TemplateDescriptor, optional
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
        raise ValueError(f"{data}: the benchmark needs a .cla class file beside the meshes")
    labels = list(ds.labels)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    est = params or TemplateDescriptor()
    tolerance, seed = est.tolerance, est.random_state
    batch = dict(cache_dir=cache_dir, progress=est.verbose, on_error="raise", workers=est.n_jobs)
    templates = {name: Template.load(name, n_harmonics=est.n_coefficients) for name in TABLE2_TEMPLATES}
    sphere = templates["sphere"]

    table1_cfg = {
        "projection": TemplateBlock(sphere, "projection"),
        "mean-value": TemplateBlock(sphere, "mean-value", tolerance=tolerance),
        **{f"shepard-{a}": TemplateBlock(sphere, "shepard", alpha=float(a), samples=est.samples, random_state=seed)
           for a in (1, 2, 3)},
    }
    table2_cfg = {name: TemplateBlock(T, "mean-value", tolerance=tolerance) for name, T in templates.items()}
    configs = list(table1_cfg.values()) + [c for n, c in table2_cfg.items() if n != "sphere"]
    names = list(table1_cfg) + [f"mv-{n}" for n in table2_cfg if n != "sphere"]

    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    res = describe_blocks_batch(ds.paths, configs, desc="tables 1-2", **batch)
    timings["tables_s"] = time.perf_counter() - t0
    blocks = _split(res.descriptors, configs, names)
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
        pcfg = [PeerBlock("shape-dna", est.n_eigenvalues), PeerBlock("d2", est.d2_bins, seed)]
        t1 = time.perf_counter()
        pres = describe_blocks_batch(ds.paths, pcfg, desc="peers", **batch)
        timings["peers_s"] = time.perf_counter() - t1
        peer_desc = _split(pres.descriptors, pcfg, [c.family for c in pcfg])
        peer_rows = {k: _stats(v, labels) for k, v in peer_desc.items()}
    timings["total_s"] = time.perf_counter() - t0

    meta = {
        "models": len(ds),
        "classes": len(set(labels)),
        "data": str(ds.root) if getattr(ds, "root", None) else str(data),
        "tolerance": tolerance,
        "shepard_samples": est.samples,
        "random_state": seed,
        "projection_rays": sphere.n_vertices,
        "N": sphere.n_harmonics,
        "version": __version__,
        "cached_rows": res.cached,
        "timings": {k: round(v, 2) for k, v in timings.items()},
        "peak_rss_mib": round(_peak_rss_mib(), 1),
        "cpu_count": os.cpu_count(),
        "workers": est.n_jobs,
        "python": platform.python_version(),
    }
    result = {"table1": rows1, "table2": rows2, "peers": peer_rows, "leave_one_template_out": loo,
              "per_class_adr": per_class_adr, "meta": meta}
    (out / "benchmark.json").write_text(json.dumps(_rounded(result), indent=1) + "\n")
    (out / "tables.md").write_text(_tables_md(result))
    _figure2(per_class_adr, out / "figure2.png")
    _pr_figure({**{f"T1 {k}": blocks[k] for k in table1_cfg},
                **{f"T2 {k}": v for k, v in desc2.items() if k != "sphere"},
                **{f"peer {k}": v for k, v in peer_desc.items()}}, labels, out / "precision_recall.png")
    return result


def _split(D: np.ndarray, configs, names) -> dict[str, np.ndarray]:
    out, start = {}, 0
    for name, c in zip(names, configs):
        out[name] = D[:, start:start + c.width]
        start += c.width
    return out


def _stats(X: np.ndarray, labels) -> dict:
    s = retrieval_stats(distance_matrix(X), labels)
    return {k: float(s[k]) for k in STAT_NAMES}


def _rounded(obj):
    """Statistics to 3 decimals (metadata such as the tolerance is kept exact)."""
    if isinstance(obj, dict):
        return {k: (v if k == "meta" else _rounded(v)) for k, v in obj.items()}
    if isinstance(obj, float):
        return round(obj, 3)
    return obj


# ------------------------------------------------------------------ reports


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
        f"Produced by `template-descriptor benchmark --data ../shared/data/watertight --out results/` "
        f"(version {m['version']}); every number below comes from `benchmark.json`.",
        "",
        f"**Data.** {m['models']} models in {m['classes']} classes ({m['data']}). The paper used the 400 "
        "models in 20 classes of the SHREC 2007 Watertight track; where the data here is that set, every "
        "cell compares like with like. Cells marked **!** differ from the paper by more than 5 points.",
        "",
        f"**Set-up.** N = {m['N']} coefficients per template; Euclidean distance; leave-one-out queries. "
        f"Projection: {m['projection_rays']} rays (the sphere template's vertices), a missed ray gets 0 "
        f"(Saupe–Vranić). Shepard: {m['shepard_samples']} area-uniform samples per model (seed {m['random_state']}). "
        f"Mean-value: {'exact' if not m['tolerance'] else 'far-field, tolerance ' + str(m['tolerance'])}.",
        "",
    ]
    lines += _table(result["table1"], PAPER_TABLE1, "Table 1: mapping methods on the sphere", "mapping")
    lines += _table(result["table2"], PAPER_TABLE2, "Table 2: templates, mean-value", "template")
    if result["peers"]:
        lines += _table(result["peers"], {}, "Peers on the same models and statistics", "descriptor")
        lines += ["Shape-DNA: the first 20 non-zero Laplace–Beltrami eigenvalues of the model (cotangent/Voronoi, "
                  "scaled by the surface area). D2: Osada et al. 2002 shape distribution, 64-bin histogram of "
                  "distances between seeded random surface point pairs.", ""]
    loo = result["leave_one_template_out"]
    lines += ["### Combination without one template", "",
              "| left out | " + " | ".join(STAT_NAMES) + " |", "|---|" + "---:|" * len(STAT_NAMES)]
    for k, r in loo.items():
        lines.append(f"| {k} | " + " | ".join(f"{r[s]:.1f}" for s in STAT_NAMES) + " |")
    lines.append("")
    lines += _claims(result)
    t = m["timings"]
    lines += ["## Run", "",
              f"Wall time: tables 1–2 {t['tables_s']:.0f} s"
              + (f", peers {t['peers_s']:.0f} s" if "peers_s" in t else "")
              + f", total {t['total_s']:.0f} s ({m['cached_rows']} of {m['models']} models fully from the cache); "
              f"peak memory {m['peak_rss_mib']:.0f} MiB; {m['cpu_count']} CPUs; Python {m['python']}.", ""]
    notes = Path(__file__).with_name("benchmark_notes.md")
    if notes.is_file():
        lines += [notes.read_text()]
    return "\n".join(lines)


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


def _pr_figure(descs: dict, labels, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5.5))
    for k, X in descs.items():
        r, p = precision_recall(distance_matrix(X), labels)
        ax.plot(r, p, label=k, lw=1.8 if "combined" in k else 1.0, ls="--" if k.startswith("peer") else "-")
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
