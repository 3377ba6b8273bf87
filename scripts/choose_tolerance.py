#!/usr/bin/env python
"""Choose the default mean-value tolerance by measurement; writes results/tolerance.md.

Describes all 400 Watertight models with the six bundled templates exactly (tolerance 0) and at each
candidate tolerance, then reports, per tolerance:

* the relative descriptor error against exact, ‖FV_tol − FV_0‖₂ / ‖FV_0‖₂ per model (max and median over
  the models), for the six templates concatenated and for the sphere alone;
* the Table 1–2 style retrieval statistics (NN, FT, ST, DCG, ADR in percent, Euclidean distances,
  leave-one-out over the 400 models) for the sphere alone and for the six concatenated, and their largest
  change against exact.

The chosen tolerance is the largest candidate whose statistics all stay within 0.1 point of exact.

    nice -n 10 python scripts/choose_tolerance.py --cache-dir /work/plan/bcache --workers 2 \\
        --out results/tolerance.md

The exact blocks come from (and go to) ``--cache-dir``.  Far-field blocks go to ``--far-cache-dir``
(default: a folder under the system temp named after a hash of the mapping sources), so that a change
of the far-field kernel never reads blocks computed by another version of it.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from template_descriptor.datasets import Dataset  # noqa: E402
from template_descriptor.estimator import TemplateDescriptor  # noqa: E402
from template_descriptor.retrieval import distance_matrix, retrieval_stats  # noqa: E402

TEMPLATES = ("sphere", "hand", "fish", "fourleg", "plier", "teddy")
STATS = ("NN", "FT", "ST", "DCG", "ADR")
#: Largest change of a retrieval statistic (points) that counts as unchanged.
UNCHANGED = 0.1


def mapping_source_hash() -> str:
    """Hash of the mapping package's sources (names the far-field cache folder)."""
    h = hashlib.sha256()
    for p in sorted((REPO / "template_descriptor" / "mapping").glob("*.py")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


def describe(paths, tol: float, cache_dir: Path, workers: int) -> np.ndarray:
    est = TemplateDescriptor(templates=TEMPLATES, tolerance=tol, n_jobs=workers, verbose=False)
    t0 = time.perf_counter()
    res = est.describe_batch(paths, cache_dir=cache_dir)
    if res.failures:
        raise SystemExit(f"tolerance {tol:g}: {len(res.failures)} models failed, e.g. {res.failures[0]}")
    print(f"tolerance {tol:g}: {len(res.names)} models in {time.perf_counter() - t0:.0f} s "
          f"({res.cached} from the cache)", flush=True)
    return res.family("template")


def rel_errors(D: np.ndarray, D0: np.ndarray) -> np.ndarray:
    return np.linalg.norm(D - D0, axis=1) / np.linalg.norm(D0, axis=1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tolerances", type=float, nargs="+", default=[1e-4, 1e-5, 1e-6])
    ap.add_argument("--cache-dir", type=Path, required=True, help="descriptor cache of the exact blocks")
    ap.add_argument("--far-cache-dir", type=Path, default=None, help="descriptor cache of the far-field blocks")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None, help="write the report as Markdown (results/tolerance.md)")
    args = ap.parse_args(argv)
    far_cache = args.far_cache_dir or Path(tempfile.gettempdir()) / f"td-tolerance-{mapping_source_hash()}"

    ds = Dataset.watertight()
    paths, labels = list(ds.paths), list(ds.labels)
    t_start = time.perf_counter()
    D0 = describe(paths, 0.0, args.cache_dir, args.workers)
    n = len(TEMPLATES)
    width = D0.shape[1] // n
    sphere = slice(0, width)  # TEMPLATES[0]

    def stats(D):
        return {"sphere": retrieval_stats(distance_matrix(D[:, sphere]), labels),
                "six templates": retrieval_stats(distance_matrix(D), labels)}

    base = stats(D0)
    rows = []
    for tol in sorted(args.tolerances, reverse=True):
        D = describe(paths, tol, far_cache, args.workers)
        e_all = rel_errors(D, D0)
        e_sph = rel_errors(D[:, sphere], D0[:, sphere])
        st = stats(D)
        delta = max(abs(st[k][s] - base[k][s]) for k in st for s in STATS)
        rows.append((tol, e_all, e_sph, st, delta))

    lines = ["# Default mean-value tolerance, chosen by measurement", "",
             f"Produced by `python scripts/choose_tolerance.py {' '.join(argv if argv is not None else sys.argv[1:])}` "
             f"on {datetime.date.today().isoformat()} ({os.cpu_count()} CPUs, shared; "
             f"{time.perf_counter() - t_start:.0f} s).  All {len(paths)} Watertight models, templates "
             f"{', '.join(TEMPLATES)} (N = {width} each); descriptors at each tolerance against exact "
             "(tolerance 0).  Relative error per model: ‖FV_tol − FV_0‖₂ / ‖FV_0‖₂.", "",
             "## Descriptor error against exact", "",
             "| tolerance | six templates: max | median | sphere: max | median |",
             "|---:|---:|---:|---:|---:|"]
    for tol, e_all, e_sph, _, _ in rows:
        lines.append(f"| {tol:.0e} | {e_all.max():.2e} | {np.median(e_all):.2e} | {e_sph.max():.2e} | "
                     f"{np.median(e_sph):.2e} |")
    lines += ["", "## Retrieval statistics (percent; Euclidean distances, leave-one-out)", "",
              "| tolerance | descriptor | " + " | ".join(STATS) + " | max \\|Δ\\| vs exact |",
              "|---:|---|" + "---:|" * (len(STATS) + 1)]
    for k in base:
        lines.append(f"| 0 (exact) | {k} | " + " | ".join(f"{base[k][s]:.2f}" for s in STATS) + " | – |")
    for tol, _, _, st, _ in rows:
        for k in st:
            d = max(abs(st[k][s] - base[k][s]) for s in STATS)
            lines.append(f"| {tol:.0e} | {k} | " + " | ".join(f"{st[k][s]:.2f}" for s in STATS) + f" | {d:.3f} |")
    ok = [r for r in rows if r[4] <= UNCHANGED]
    lines.append("")
    if ok:
        tol, e_all, e_sph, _, delta = max(ok, key=lambda r: r[0])
        bound = max(e_all.max(), e_sph.max())
        lines.append(f"**Chosen: tolerance {tol:g}**, the largest candidate whose statistics all stay within "
                     f"{UNCHANGED} point of exact (largest change {delta:.3f}).  Its descriptors are within "
                     f"{bound:.1e} relative (2-norm) of exact on all {len(paths)} models "
                     f"(median {np.median(e_all):.1e}).")
    else:
        lines.append(f"No candidate keeps every statistic within {UNCHANGED} point of exact: keep tolerance 0.")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
