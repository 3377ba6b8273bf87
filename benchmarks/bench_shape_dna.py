"""Shape-DNA on a collection (default the 400 Watertight models), inertia-checked, against main's (30f4c6e) solver.

Run from the repository root::

    python benchmarks/bench_shape_dna.py --data ../shared/data/watertight
    python benchmarks/bench_shape_dna.py --data ../shared/data/shapedb-dev

Each model is read with the package's loader, repaired and normalized as the pipeline gives it to the peers
(:func:`~template_descriptor.pipeline.describe_model`: ``repair="auto"`` with the mean-value blocks, the
soup's remesh where there is one, then :func:`~template_descriptor.mesh.normalize`), once.  Then
:func:`~template_descriptor.peers.shape_dna` (n = 20, the benchmark's) is timed on it with the library's
solver and with main's, which asked ARPACK once, on the generalized pencil (L, M) of all the mesh's
pieces at once, at tolerance 0, and did not check that it had every eigenvalue (kept here, and only here,
for the comparison: the same code with the eigensolver swapped).  The models on which the inertia count
sent ARPACK back are listed.  One BLAS thread, as in the benchmark's workers; the two run alternately on
each model, best of ``--repeat``, timed in CPU seconds of this process (``time.process_time``), which
another process's load disturbs less than wall time does.  The machine may be shared: the load average is printed,
and the ratio is the figure to read.

It prints the total and median times of both, their ratio, and every model whose raw spectrum λ_i·A
changed: bit for bit, and beyond 1e-9 relative (a different set of eigenvalues: main skipped one), with
the eigenvalues that differ; and the Shape-DNA retrieval statistics (index weighting, as the benchmark's
peers) of both.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import time
from functools import partial
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from template_descriptor import peers
from template_descriptor.datasets import Dataset
from template_descriptor.io import load_mesh
from template_descriptor.mesh import normalize
from template_descriptor.repair import prepare, soup_mesh
from template_descriptor.retrieval import STAT_NAMES, distance_matrix, retrieval_stats

#: A spectrum that moved by more than this, relative, is a different set of eigenvalues (not rounding).
CHANGED = 1e-9


def _main_lanczos(L, M, k: int, label: str) -> np.ndarray:
    """main's eigensolver (30f4c6e): one shift-invert ARPACK run, fixed start vector, no completeness check."""
    import scipy.sparse.linalg as sla

    n_v = L.shape[0]
    v0 = np.random.default_rng(0).random(n_v)
    lu = sla.splu((L - peers.SHIFT * M).tocsc(), permc_spec="MMD_AT_PLUS_A", options={"SymmetricMode": True})
    OPinv = sla.LinearOperator((n_v, n_v), matvec=lu.solve, dtype=np.float64)
    return sla.eigsh(L, k=k, M=M, sigma=peers.SHIFT, which="LM", v0=v0, OPinv=OPinv, return_eigenvectors=False)


_COUNTS = [0, 0]  # inertia counts in the current Lanczos solve; solves of the current model that took several


def _counting(f):
    """f, counting its calls in _COUNTS[0] (inertia counts, hence ARPACK runs, of one Lanczos solve)."""
    def g(*a, **kw):
        _COUNTS[0] += 1
        return f(*a, **kw)
    return g


def _per_solve(f):
    """f (the checked Lanczos solve: one per mesh, or per piece of a mesh of several), counting in _COUNTS[1]
    the solves that ARPACK had to be asked again for."""
    def g(*a, **kw):
        _COUNTS[0] = 0
        out = f(*a, **kw)
        _COUNTS[1] += _COUNTS[0] > 1
        return out
    return g


def _main_pencil(L, M, comp, n: int, n_comp: int, label: str) -> np.ndarray:
    """main's solve of the pencil: all pieces at once, k = n + n_comp, densely only below 2k + 2 vertices."""
    import scipy.linalg

    k = n + n_comp
    if L.shape[0] <= 2 * k + 1:
        return scipy.linalg.eigh(L.toarray(), M.toarray(), eigvals_only=True, subset_by_index=[0, k - 1])
    return _main_lanczos(L, M, k, label)


@contextlib.contextmanager
def _main_solver():
    new = peers._pencil_spectrum
    peers._pencil_spectrum = _main_pencil
    try:
        yield
    finally:
        peers._pencil_spectrum = new


def peer_mesh(path: Path):
    """The mesh the pipeline's peers describe for one model file."""
    M = load_mesh(path)
    R, C, rep = prepare(M, "auto", needs_closed=True, needs_open=True, closes_soups=True, label=path.name)
    return normalize(soup_mesh(R, C, rep))


def _timed(f):
    """The CPU time of f() (this process, one thread: less at the mercy of a shared machine than wall time)."""
    t = time.process_time()
    out = f()
    return time.process_time() - t, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=Path("../shared/data/watertight"),
                    help="a collection: a folder of meshes (or its off/, obj/) with one .cla class file")
    ap.add_argument("--n", type=int, default=20, help="eigenvalues (the benchmark's n_eigenvalues)")
    ap.add_argument("--repeat", type=int, default=1, help="timings per model and solver (the best is kept)")
    ap.add_argument("--models", nargs="*", help="model names (default: every model of the collection)")
    args = ap.parse_args()
    ds = Dataset.from_folder(args.data)
    if ds.labels is None:
        raise SystemExit(f"{args.data}: no class file; the retrieval statistics need one")
    labels = dict(zip(ds.names, ds.labels))
    path_of = dict(zip(ds.names, ds.paths))
    ids = [str(m) for m in args.models] if args.models else list(ds.names)
    threadpool_limits(1)
    peers._count_below = _counting(peers._count_below)
    peers._lanczos_counted = _per_solve(peers._lanczos_counted)
    retried = []
    t_new, t_old, changed, bits = [], [], [], 0
    spectra = {"new": [], "main": []}
    for j, mid in enumerate(ids):
        S = peer_mesh(path_of[mid])
        if j == 0:
            peers.shape_dna(S, n=args.n)  # warm-up: imports
        best = {"new": np.inf, "main": np.inf}
        for r in range(args.repeat):
            for which in (("new", "main") if (j + r) % 2 == 0 else ("main", "new")):
                _COUNTS[1] = 0
                with _main_solver() if which == "main" else contextlib.nullcontext():
                    t, lam = _timed(partial(peers.shape_dna, S, n=args.n, weighting="raw"))
                if which == "new" and r == 0 and _COUNTS[1]:
                    retried.append(mid)
                best[which] = min(best[which], t)
                if r == 0:
                    spectra[which].append(lam)
        t_new.append(best["new"])
        t_old.append(best["main"])
        a, b = spectra["main"][-1], spectra["new"][-1]
        if not np.array_equal(a, b):
            bits += 1
        rel = np.abs(a - b) / np.abs(b)
        if rel.max() > CHANGED:
            i = np.flatnonzero(rel > CHANGED)
            changed.append((mid, S.n_vertices, i, a[i], b[i]))
        print(f"{mid:>4} {S.n_vertices:>6} vertices  new {best['new']:.3f} s  main {best['main']:.3f} s"
              f"  max rel. change {rel.max():.1e}", flush=True)
    t_new, t_old = np.array(t_new), np.array(t_old)
    print(f"\nShape-DNA (n = {args.n}) on {len(ids)} models of {args.data}, one thread, CPU s, best of {args.repeat}; "
          f"load average {os.getloadavg()[0]:.2f} at the end")
    print("| solver | total (s) | median (s) |\n|---|---|---|")
    print(f"| main (30f4c6e), unchecked | {t_old.sum():.2f} | {np.median(t_old):.4f} |")
    print(f"| inertia-checked (this branch) | {t_new.sum():.2f} | {np.median(t_new):.4f} |")
    print(f"ratio of totals {t_new.sum() / t_old.sum():.3f}, median of per-model ratios "
          f"{np.median(t_new / t_old):.3f}")
    print(f"\nARPACK asked again (the inertia count found a skipped eigenvalue) on {len(retried)} models: "
          f"{' '.join(retried) or '-'}")
    print(f"{bits} spectra differ in some bit; {len(changed)} by more than {CHANGED:g} relative "
          "(not rounding: main skipped an eigenvalue, or its solve of all pieces at once erred):")
    for mid, nv, i, a, b in changed:
        print(f"  {mid} ({labels[mid]}, {nv} vertices): index {(i + 1).tolist()} main {np.round(a, 6).tolist()} "
              f"now {np.round(b, 6).tolist()}")
    y = [labels[m] for m in ids]
    for name in ("main", "new"):
        X = peers.reweight_spectrum(np.array(spectra[name]), "index")
        s = retrieval_stats(distance_matrix(X), y)
        print(f"Shape-DNA retrieval, {name}: " + ", ".join(f"{k} {float(s[k]):.4f}" for k in STAT_NAMES))


if __name__ == "__main__":
    main()
