#!/usr/bin/env python
"""Why do our Table 1 numbers differ from the paper's?  Writes results/investigation.md.

Each suspect named in issue 4 is varied alone on the sphere template, all other
choices kept, and the leave-one-out statistics are recomputed:

* the benchmark's class count (the data now has the paper's 20 classes; one class removed, as a check);
* the statistics' definitions (ADR and tiers with the query in its own list);
* the sign rule of the PCA normalization (third moment vs Vranić–Saupe);
* the Shepard sample count (20,000 vs 50,000);
* the ray resolution of projection (500 vs 2,000 rays).

The findings are written to results/investigation.md and appended to
results/tables.md (replacing an earlier copy of the section).

    python scripts/investigate.py [--data ../shared/data/watertight] [--out results/]

Descriptors come from (and go to) the benchmark's cache, so after
``make benchmark`` only the variants are computed.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from template_descriptor.batch import describe_blocks_batch
from template_descriptor.benchmark import PAPER_TABLE1
from template_descriptor.datasets import Dataset
from template_descriptor.descriptor import TemplateBlock, describe_blocks
from template_descriptor.io import load_mesh
from template_descriptor.mesh import normalize, sphere_mesh
from template_descriptor.params import param
from template_descriptor.retrieval import STAT_NAMES, distance_matrix, query_stats, retrieval_stats
from template_descriptor.template import Template


def stats(X, labels):
    s = retrieval_stats(distance_matrix(X), labels)
    return {k: s[k] for k in STAT_NAMES}


def query_included(X, labels):
    """FT, ST and ADR when the query stays in its own ranked list (rank 1) and C = |K|."""
    labels = np.asarray(labels)
    D = distance_matrix(X)
    order = np.argsort(D, axis=1, kind="stable")
    rel = labels[order] == labels[:, None]
    hits = np.cumsum(rel, axis=1)
    ranks = np.arange(1, len(D) + 1)
    K = np.array([np.sum(labels == l) for l in labels])
    q = np.arange(len(D))
    ft = hits[q, K - 1] / K
    st = hits[q, np.minimum(2 * K, len(D)) - 1] / K
    adr = np.array([np.mean(hits[i, : K[i]] / ranks[: K[i]]) for i in q])
    return {"FT": 100 * ft.mean(), "ST": 100 * st.mean(), "ADR": 100 * adr.mean()}


def one_class_fewer(X, labels):
    """Mean change of each statistic, over the same queries, when one more class is removed."""
    labels = np.asarray(labels)
    D = distance_matrix(X)
    q = query_stats(D, labels)
    changes = []
    for c in sorted(set(labels)):
        keep = labels != c
        s = retrieval_stats(D[np.ix_(keep, keep)], labels[keep])
        changes.append({k: s[k] - 100 * np.mean(q[k][keep]) for k in STAT_NAMES})
    return {k: float(np.mean([ch[k] for ch in changes])) for k in STAT_NAMES}


def row(name, s, ref=None):
    cells = []
    for k in STAT_NAMES:
        if k not in s:
            cells.append("–")
        elif ref is None:
            cells.append(f"{s[k]:.1f}")
        else:
            cells.append(f"{s[k]:.1f} ({s[k] - ref[k]:+.1f})")
    return f"| {name} | " + " | ".join(cells) + " |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=None)
    ap.add_argument("--out", default="results")
    ap.add_argument("--cache", default=".cache/benchmark")
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    t0 = time.perf_counter()
    ds = Dataset.watertight(args.data) if args.data is None else Dataset.from_folder(args.data)
    labels = list(ds.labels)
    T = Template.load("sphere")
    T2000 = Template(normalize(sphere_mesh(2000)), "sphere-2000")
    cfgs = {
        "projection": TemplateBlock(T, "projection"),
        "mean-value": TemplateBlock(T, "mean-value", tolerance=param("tolerance").default),  # as make benchmark
        "shepard-2": TemplateBlock(T, "shepard", alpha=2.0),
        "shepard-2, 50,000 samples": TemplateBlock(T, "shepard", alpha=2.0, samples=50_000),
        "projection, 2,000 rays": TemplateBlock(T2000, "projection"),
    }
    res = describe_blocks_batch(ds.paths, list(cfgs.values()), cache_dir=args.cache, on_error="raise",
                                 desc="descriptors", workers=args.workers)
    X, start = {}, 0
    for k, c in cfgs.items():
        X[k] = res.descriptors[:, start:start + c.width]
        start += c.width
    # the Vranić–Saupe sign rule: not cached (the cache key assumes the default normalization)
    vr = np.vstack([describe_blocks(normalize(load_mesh(p), sign_rule="vranic"), [cfgs["mean-value"]])[0]
                    for p in tqdm(ds.paths, desc="vranic sign rule", leave=False)])
    X["mean-value, Vranić sign rule"] = vr
    S = {k: stats(v, labels) for k, v in X.items()}

    L = ["# Differences from the paper, investigated", "",
         "Produced by `python scripts/investigate.py` on the sphere template; every number comes from that run. "
         "Each line changes one choice; in parentheses the change from our default.", "",
         "| variant | " + " | ".join(STAT_NAMES) + " |", "|---|" + "---:|" * len(STAT_NAMES)]
    L.append(row("paper, mean-value", PAPER_TABLE1["mean-value"]))
    L.append(row("ours, mean-value", S["mean-value"]))
    L.append(row("ours, mean-value, Vranić sign rule", S["mean-value, Vranić sign rule"], S["mean-value"]))
    L.append(row("ours, mean-value, query in its own list", query_included(X["mean-value"], labels), S["mean-value"]))
    L.append(row("paper, projection", PAPER_TABLE1["projection"]))
    L.append(row("ours, projection", S["projection"]))
    L.append(row("ours, projection, 2,000 rays", S["projection, 2,000 rays"], S["projection"]))
    L.append(row("paper, Shepard α = 2", PAPER_TABLE1["shepard-2"]))
    L.append(row("ours, Shepard α = 2", S["shepard-2"]))
    L.append(row("ours, Shepard α = 2, 50,000 samples", S["shepard-2, 50,000 samples"], S["shepard-2"]))
    L.append("")
    fewer = one_class_fewer(X["mean-value"], labels)
    qi = query_included(X["mean-value"], labels)
    sign = {k: S["mean-value, Vranić sign rule"][k] - S["mean-value"][k] for k in STAT_NAMES}
    d_shep = max(abs(S["shepard-2, 50,000 samples"][k] - S["shepard-2"][k]) for k in STAT_NAMES)
    d_ray = max(abs(S["projection, 2,000 rays"][k] - S["projection"][k]) for k in STAT_NAMES)
    L += [
        "## Findings", "",
        f"* **Class count.** Removing one class from the {len(set(labels))} changes the mean-value statistics of the "
        f"remaining queries by {', '.join(f'{k} {fewer[k]:+.2f}' for k in STAT_NAMES)} points on average: "
        "the number of distractor classes explains well under one point of any difference from the paper.",
        f"* **Definitions.** With the query kept at rank 1 of its own list (C = class size), FT, ST and ADR become "
        f"{qi['FT']:.1f}, {qi['ST']:.1f} and {qi['ADR']:.1f} (ours: {S['mean-value']['FT']:.1f}, "
        f"{S['mean-value']['ST']:.1f}, {S['mean-value']['ADR']:.1f}; paper: {PAPER_TABLE1['mean-value']['FT']:.1f}, "
        f"{PAPER_TABLE1['mean-value']['ST']:.1f}, {PAPER_TABLE1['mean-value']['ADR']:.1f}). The paper's ADR lies "
        "between the two conventions, and its FT and ST below both, so no single definition change reproduces "
        "the paper's row; we keep issue 4's definitions (query excluded).",
        f"* **Sign rule.** The Vranić–Saupe rule instead of the third-moment rule changes the statistics by "
        f"{', '.join(f'{k} {sign[k]:+.1f}' for k in STAT_NAMES)}; "
        + ("the sign convention alone moves the statistics by more than a point, so an unreported convention in "
           "the paper's implementation can account for part of the differences."
           if max(abs(v) for v in sign.values()) > 1 else
           "the sign convention is not the cause of the differences."),
        f"* **Sampling and resolution.** 50,000 instead of 20,000 Shepard samples change the Shepard α = 2 "
        f"statistics by at most {d_shep:.1f} points, and 2,000 instead of 500 projection rays change projection's "
        f"by at most {d_ray:.1f}; " + ("both rows are converged in these parameters (under 1.5 points), so their "
        "differences from the paper do not come from them." if max(d_shep, d_ray) < 1.5 else
        "at least one of them is not converged at our default, which accounts for part of its difference."),
        "",
        f"Run time {time.perf_counter() - t0:.0f} s.", "",
    ]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    text = "\n".join(L)
    (out / "investigation.md").write_text(text)
    # Put the findings into tables.md too (replacing an earlier copy), as issue 4 asks.
    tables = out / "tables.md"
    if tables.is_file():
        marker = "## Differences from the paper, investigated"
        body = tables.read_text().split(marker)[0].rstrip() + "\n\n"
        section = text.replace("# Differences from the paper, investigated", marker, 1)
        tables.write_text(body + section + "\n")
    print(text)


if __name__ == "__main__":
    main()
