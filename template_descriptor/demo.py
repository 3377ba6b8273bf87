"""``make demo``: describe the bundled sample and print a leave-one-out nearest-neighbour table."""

from __future__ import annotations

import sys
import time

import numpy as np

from .datasets import Dataset
from .estimator import TemplateDescriptor
from .retrieval import distance_matrix, retrieval_stats

__all__ = ["run_demo"]


def run_demo(estimator: TemplateDescriptor | None = None, out=None) -> int:
    """Describe the bundled sample (2 models per Watertight class) and print LOO retrieval.

    Parameters
    ----------
    estimator : TemplateDescriptor, optional
        The descriptor's parameters (default: the sphere template, mean-value).
    out : text stream, default sys.stdout

    Returns 0 (the exit status of ``template-descriptor demo``).
    """
    out = sys.stdout if out is None else out
    estimator = estimator or TemplateDescriptor()
    templates, mapping = [t.name for t in estimator.template_objects()], estimator.mapping
    ds = Dataset.sample()
    t0 = time.perf_counter()
    res = estimator.describe_batch(ds.paths, on_error="raise")
    dt = time.perf_counter() - t0
    labels = list(ds.labels)
    D = distance_matrix(res.descriptors)
    Dq = D + np.diag(np.full(len(D), np.inf))
    nn = np.argmin(Dq, axis=1)
    print(f"Bundled sample: {len(ds)} models, {len(set(labels))} classes; templates: {', '.join(templates)}; "
          f"mapping: {mapping}; {dt:.1f} s ({dt / len(ds) * 1000:.0f} ms per model)", file=out)
    print("", file=out)
    print(f"{'query':>6} {'class':<10} {'nearest':>7} {'its class':<10} {'distance':>9}  hit", file=out)
    for i, j in enumerate(nn):
        hit = "yes" if labels[i] == labels[j] else "-"
        print(f"{res.names[i]:>6} {labels[i]:<10} {res.names[j]:>7} {labels[j]:<10} {D[i, j]:9.4f}  {hit}", file=out)
    stats = retrieval_stats(D, labels)
    print("", file=out)
    print("leave-one-out (%): " + "  ".join(f"{k} {stats[k]:.1f}" for k in ("NN", "FT", "ST", "DCG", "ADR")), file=out)
    return 0
