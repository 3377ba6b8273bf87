"""Descriptors of the bundled sample against the pinned reference (tests/data/sample_reference.npz).

The reference was written by ``scripts/make_regression_reference.py`` on one machine (its ``machine``
entry says which).  Another machine computes other bits: OpenBLAS picks other kernels, numba other
instructions (FMA, vector width), so sums are taken in another order.  The tests therefore compare
within a tolerance derived from the numerics, and reproduce other machines in subprocesses.

The tolerance
-------------
Every coefficient is a sum of products taken over the model: mean-value interpolation sums over the
model's m faces, Shepard interpolation over its s = 20,000 samples, D2 over point pairs, and the
expansion c_i = gᵀ R φ_i over T's 500 vertices (the basis φ, R is stored with the template, so it
is the same bits everywhere).  Reordering a sum of m terms, or fusing its products into FMAs, moves
it by at most about 2·m·u·Σ|terms| (u = 2⁻⁵³, the unit round-off; Higham, *Accuracy and Stability
of Numerical Algorithms*, §4.2), and Σ|terms| ≤ κ·|sum| where κ measures cancellation.  Mean-value
weights change sign outside non-convex surfaces, so κ > 1; we allow κ ≤ 100.  With m ≤ 20,000 (the
longest sum: the sample's models have at most 2,200 faces) the bound is

    |ΔFV| ≤ 2 · 20,000 · 2⁻⁵³ · 100 · max|FV_block| ≈ 4.4e-10 · max|FV_block|,

per model and per block (a template's N coefficients, Shape-DNA, D2), max|FV_block| being the
block's largest reference coefficient (about 1 for a template block, c_1 ≈ 1 by the scaling).  The
same bound covers the PCA rotation of normalization (its rounding is of order u·κ_PCA, far smaller
for the sample's well-separated variances) and Shape-DNA's eigenvalues (ARPACK's residuals are at
round-off).  Measured across the configurations below the largest difference is about 1e-12
(results/reproducibility.md), several hundred times below the bound; a real change of the method
(a far-field tolerance, a kernel edit) moves descriptors by 1e-7 or more, a hundred times above it.

Two discrete decisions could, with a probability of order 1e-9 per model, still change beyond the
bound: a D2 pair distance within rounding of a bin edge (one count moves to the next bin), and a
far-field opening test at exactly its threshold.  Neither has been seen.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from template_descriptor.datasets import Dataset

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = Path(__file__).with_name("data") / "sample_reference.npz"
SCRIPT = ROOT / "scripts" / "make_regression_reference.py"

#: u = 2⁻⁵³, the longest sum (Shepard's samples), the allowed cancellation: see the module docstring.
UNIT_ROUNDOFF = 2.0 ** -53
LONGEST_SUM = 20_000
CANCELLATION = 100
TOLERANCE = 2 * LONGEST_SUM * UNIT_ROUNDOFF * CANCELLATION  # ≈ 4.4e-10, relative to each block's scale


@pytest.fixture(scope="module")
def reference() -> dict:
    with np.load(REFERENCE, allow_pickle=False) as z:
        out = {k: z[k] for k in z.files}
    out["cases"] = json.loads(str(out["cases"]))
    return out


def block_widths(case: dict) -> list[int]:
    from template_descriptor import TemplateDescriptor

    return [b.width for b in TemplateDescriptor(**case, verbose=False).blocks()]


def differences(X: np.ndarray, ref: np.ndarray, widths: list[int]) -> np.ndarray:
    """|X − ref| per entry, divided by the largest |ref| of the same model and block."""
    X, ref = np.asarray(X, np.float64), np.asarray(ref, np.float64)
    if X.shape != ref.shape:
        raise AssertionError(f"shape {X.shape}, the reference has {ref.shape}")
    edges = np.cumsum([0, *widths])
    assert edges[-1] == ref.shape[1], (widths, ref.shape)
    scale = np.empty_like(ref)
    for a, b in zip(edges[:-1], edges[1:]):
        scale[:, a:b] = np.abs(ref[:, a:b]).max(axis=1, keepdims=True)
    return np.abs(X - ref) / np.where(scale > 0, scale, 1.0)


def within_tolerance(X: np.ndarray, ref: np.ndarray, widths: list[int]) -> str | None:
    """None when every entry agrees within :data:`TOLERANCE`, else what differs."""
    d = differences(X, ref, widths)
    if not np.isfinite(d).all() or d.max() > TOLERANCE:
        r, c = np.unravel_index(np.nanargmax(np.where(np.isfinite(d), d, np.inf)), d.shape)
        return (f"model {r}, column {c}: {X[r, c]!r} against the reference's {ref[r, c]!r}, "
                f"{d[r, c]:.3g} of the block's scale (tolerance {TOLERANCE:.3g})")
    return None


def test_tolerance_is_the_documented_bound():
    assert TOLERANCE == pytest.approx(4.44e-10, rel=1e-3)


@pytest.mark.parametrize("label", ["mean-value_sphere", "mean-value_six", "shepard_sphere", "projection_sphere",
                                   "hybrid_default"])
def test_sample_descriptors_match_the_reference(reference, label):
    """In this process, on this machine: within the rounding bound of the machine that wrote the reference."""
    from template_descriptor import TemplateDescriptor

    case = reference["cases"][label]
    ds = Dataset.sample()
    assert [p.stem for p in ds.paths] == list(reference["names"])
    X = TemplateDescriptor(**case, verbose=False).transform(ds.paths)
    assert X.dtype == np.float64
    problem = within_tolerance(X, reference[label], block_widths(case))
    assert problem is None, problem


def test_a_change_of_ten_tolerances_in_one_descriptor_fails(reference):
    """The mutation check: one pinned value moved by 10× the tolerance (of its block's scale) is caught."""
    label = "mean-value_six"
    ref = reference[label]
    widths = block_widths(reference["cases"][label])
    assert within_tolerance(ref.copy(), ref, widths) is None
    for r, c in [(0, 0), (17, 45), (37, 119)]:
        moved = ref.copy()
        block = slice(20 * (c // 20), 20 * (c // 20 + 1))
        moved[r, c] += 10 * TOLERANCE * np.abs(ref[r, block]).max()
        problem = within_tolerance(moved, ref, widths)
        assert problem is not None and problem.startswith(f"model {r}, column {c}:")
        moved[r, c] = np.nan
        assert within_tolerance(moved, ref, widths) is not None


# ------------------------------------------------------------------ other machines, in subprocesses

X86 = platform.machine().lower() in ("x86_64", "amd64")

#: Environments that make this machine compute as another one would: numba's code for a generic CPU (no FMA,
#: no wide vectors) with OpenBLAS's Sandybridge kernels (AVX without FMA) on one thread; an AVX2 + FMA machine
#: without AVX-512 (numba for Haswell, OpenBLAS's Haswell kernels).  The first is one subprocess, not two: each
#: subprocess compiles the kernels afresh for its CPU (most of its minute), and the two changes are independent.
CONFIGS = {
    "generic-numba-sandybridge-blas-1-thread": {"NUMBA_CPU_NAME": "generic", "OPENBLAS_CORETYPE": "Sandybridge",
                                                "NUMBA_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                                                "OMP_NUM_THREADS": "1"},
    "avx2-fma": {"NUMBA_CPU_NAME": "haswell", "OPENBLAS_CORETYPE": "Haswell"},
}


def this_machine(env: dict) -> dict:
    """``env`` without what this machine cannot do: off x86-64, numba's x86 CPU names and OpenBLAS's x86 kernel
    sets are dropped (numba's generic CPU and the thread counts stay)."""
    if X86:
        return dict(env)
    return {k: v for k, v in env.items()
            if k != "OPENBLAS_CORETYPE" and not (k == "NUMBA_CPU_NAME" and v != "generic")}


def run_reference_script(tmp_path: Path, env: dict) -> dict:
    """The reference's cases computed by scripts/make_regression_reference.py in a subprocess under ``env``."""
    out = tmp_path / "descriptors.npz"
    r = subprocess.run([sys.executable, str(SCRIPT), "--cases-from", str(REFERENCE), "--out", str(out)],
                       env={**os.environ, **env}, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    with np.load(out, allow_pickle=False) as z:
        got = {k: z[k] for k in z.files}
    got["machine"] = json.loads(str(got["machine"]))
    return got


def sample_statistics(arrays: dict, labels) -> dict:
    """Tables 1-3 on the sample from the pinned cases: the statistics a user reads."""
    from template_descriptor.benchmark import table3
    from template_descriptor.retrieval import distance_matrix, retrieval_stats

    def stats(X):
        return retrieval_stats(distance_matrix(X), labels)

    rows = {f"table1/{k}": stats(arrays[k]) for k in ("projection_sphere", "mean-value_sphere", "shepard_sphere")}
    six = arrays["mean-value_six"]
    rows.update({f"table2/{i}": stats(six[:, 20 * i:20 * i + 20]) for i in range(6)})
    rows["table2/combined"] = stats(six)
    H = arrays["hybrid_default"]
    t3 = table3({"template": H[:, :120], "shape-dna": H[:, 120:140], "d2": H[:, 140:]}, labels)
    rows.update({f"table3/{k}": v for k, v in t3["rows"].items()})
    return rows


@pytest.mark.slow
@pytest.mark.parametrize("config", list(CONFIGS))
def test_other_code_paths_agree_with_the_reference(reference, tmp_path, config):
    env = this_machine(CONFIGS[config])
    if not {"NUMBA_CPU_NAME", "OPENBLAS_CORETYPE"} & env.keys():
        pytest.skip(f"{config} names x86-64 targets only; this is {platform.machine()}")
    got = run_reference_script(tmp_path, env)
    m = got["machine"]
    if "OPENBLAS_CORETYPE" in env:
        arch = {b["architecture"] for b in m["blas"]}
        if arch != {env["OPENBLAS_CORETYPE"]}:
            # A BLAS build that ignores the kernel choice still lets the numba half of the config be checked.
            if "NUMBA_CPU_NAME" not in env:
                pytest.skip(f"this BLAS build ignores OPENBLAS_CORETYPE={env['OPENBLAS_CORETYPE']} (kernels {arch})")
            warnings.warn(f"this BLAS build ignores OPENBLAS_CORETYPE={env['OPENBLAS_CORETYPE']} (kernels {arch}); "
                          "only numba's code path is checked", stacklevel=1)
    if "NUMBA_CPU_NAME" in env:
        assert m["numba_cpu_name"] == env["NUMBA_CPU_NAME"]
    if "NUMBA_NUM_THREADS" in env:
        assert m["numba_threads"] == 1 and all(b["threads"] == 1 for b in m["blas"])
    for label, case in reference["cases"].items():
        problem = within_tolerance(got[label], reference[label], block_widths(case))
        assert problem is None, f"{label}: {problem}"
    labels = Dataset.sample().labels
    ours = sample_statistics(got, labels)
    pinned = sample_statistics(reference, labels)
    for row, s in pinned.items():
        for stat, v in s.items():
            if stat != "per_class":
                assert ours[row][stat] == pytest.approx(v, abs=1e-9), (row, stat)


@pytest.mark.slow
def test_thread_count_does_not_change_a_bit(reference, tmp_path):
    """Same machine, same session: one thread everywhere gives the bits of this process (which has its own)."""
    from template_descriptor import TemplateDescriptor

    got = run_reference_script(tmp_path, {"NUMBA_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                                          "OMP_NUM_THREADS": "1"})
    assert got["machine"]["numba_threads"] == 1
    paths = Dataset.sample().paths
    for label, case in reference["cases"].items():
        here = TemplateDescriptor(**case, verbose=False).transform(paths)
        assert here.tobytes() == got[label].tobytes(), label
