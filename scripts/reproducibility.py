#!/usr/bin/env python
"""How far the sample's descriptors move on other machines: results/reproducibility.md.

Each configuration runs in a subprocess whose environment makes this machine compute as another one
would (numba's CPU target, OpenBLAS's kernel set, thread counts).  The child computes the pinned
cases of tests/data/sample_reference.npz, the same cases with each template's basis recomputed by
the eigensolver instead of loaded (what every machine did before bases were stored), and a fresh
solve of every bundled basis.  The parent compares with the reference exactly as
tests/test_regression.py does (differences relative to each model's block scale; the Tables 1-3
statistics of the sample) and writes one table.

    python scripts/reproducibility.py --out results/reproducibility.md
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "scripts"))

from make_regression_reference import describe_cases, machine  # noqa: E402

from test_regression import CONFIGS, REFERENCE, TOLERANCE, block_widths, differences, sample_statistics  # noqa: E402

#: This machine as it is, the test suite's configurations, and two more: OpenBLAS's oldest kernels with
#: numba's generic code (the farthest from this machine), and one thread everywhere (same machine).
ALL_CONFIGS = {
    "this machine": {},
    **CONFIGS,
    "katmai-blas-numba-generic": {"OPENBLAS_CORETYPE": "Katmai", "NUMBA_CPU_NAME": "generic"},
    "1-thread": {"NUMBA_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"},
}


def child(out: Path) -> None:
    """Compute everything of one configuration (in the subprocess) into ``out``."""
    from template_descriptor.basis import Basis
    from template_descriptor.template import Template

    with np.load(REFERENCE, allow_pickle=False) as z:
        cases = json.loads(str(z["cases"]))
    arrays = describe_cases(cases)
    names = [t["name"] for t in Template.available()]
    fresh = {}
    for name in names:
        T = Template.load(name)
        b = Basis.compute(T.vertices, T.faces, T.n_harmonics)
        fresh[f"basis/{name}/eigenvalues"], fresh[f"basis/{name}/eigenvectors"] = b.eigenvalues, b.eigenvectors
    recomputed = {label: {**case, "templates": [Template.load(t, stored_basis=False) for t in case["templates"]]}
                  for label, case in cases.items() if label.startswith("mean-value")}
    arrays.update({f"recomputed/{k}": v for k, v in describe_cases(recomputed).items()})
    np.savez(out, **arrays, **fresh, machine=np.array(json.dumps(machine())))


def run(env: dict, out: Path) -> dict:
    r = subprocess.run([sys.executable, __file__, "--child", str(out)], env={**os.environ, **env},
                       capture_output=True, text=True, timeout=1800)
    if r.returncode != 0:
        raise SystemExit(f"child failed under {env}:\n{r.stderr[-3000:]}")
    with np.load(out, allow_pickle=False) as z:
        got = {k: z[k] for k in z.files}
    got["machine"] = json.loads(str(got["machine"]))
    return got


def basis_angles(got: dict, name: str) -> tuple[float, float, float]:
    """A fresh solve against the stored basis: the largest relative eigenvalue difference, the largest principal
    angle between the spans of all N eigenvectors, the largest entry difference."""
    from scipy.linalg import subspace_angles

    from template_descriptor.template import Template

    stored = Template.load(name).basis
    lam, phi = got[f"basis/{name}/eigenvalues"], got[f"basis/{name}/eigenvectors"]
    dlam = float(np.max(np.abs(lam - stored.eigenvalues) / np.maximum(np.abs(stored.eigenvalues), 1e-12)))
    w = np.sqrt(stored.areas)[:, None]
    diff = float(np.abs(phi - stored.eigenvectors).max())
    angle = float(subspace_angles(w * phi, w * stored.eigenvectors).max())
    return dlam, max(angle, 0.0), diff


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "reproducibility.md")
    ap.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(args.child)
        return 0

    from template_descriptor.datasets import Dataset

    with np.load(REFERENCE, allow_pickle=False) as z:
        ref = {k: z[k] for k in z.files}
    cases = json.loads(str(ref["cases"]))
    writer = json.loads(str(ref["machine"]))
    labels = Dataset.sample().labels
    pinned_stats = sample_statistics(ref, labels)
    tmp = args.out.parent / ".reproducibility"
    tmp.mkdir(parents=True, exist_ok=True)
    rows, basis_rows = [], []
    for cfg, env in ALL_CONFIGS.items():
        print(f"{cfg} ...", file=sys.stderr)
        got = run(env, tmp / "child.npz")
        m = got["machine"]
        arch = ",".join(sorted({b["architecture"] for b in m["blas"]}))
        worst = {label: float(differences(got[label], ref[label], block_widths(case)).max())
                 for label, case in cases.items()}
        rec = {label: float(differences(got[f"recomputed/{label}"], ref[label], block_widths(cases[label])).max())
               for label in cases if label.startswith("mean-value")}
        ours = sample_statistics(got, labels)
        moved = max(abs(ours[r][s] - v) for r, st in pinned_stats.items() for s, v in st.items() if s != "per_class")
        rows.append((cfg, m["numba_cpu_name"], arch, m["numba_threads"], worst, rec, moved))
        for name in ("sphere", "plier", "fourleg", "teddy", "fish", "hand"):
            basis_rows.append((cfg, name, *basis_angles(got, name)))
    (tmp / "child.npz").unlink(missing_ok=True)
    tmp.rmdir()

    labels_order = list(cases)
    L = ["# Reproducibility across machines", "",
         "Written by `python scripts/reproducibility.py --out results/reproducibility.md`.", "",
         f"The reference (`tests/data/sample_reference.npz`) was written on: numba `{writer['numba_cpu_name']}`, "
         f"OpenBLAS kernels `{','.join(sorted({b['architecture'] for b in writer['blas']}))}`, "
         f"{writer['numba_threads']} threads ({writer['processor']}).  Each row below recomputes the bundled "
         "sample's pinned cases on this machine under an environment that makes it compute as another machine "
         "would.  A difference is |FV − FV_ref| divided by the largest |FV_ref| of the same model and block "
         f"(a template's N coefficients, Shape-DNA, D2); the test tolerance is {TOLERANCE:.2g} "
         "(tests/test_regression.py derives it).", "",
         "## Descriptors, bases stored with the templates (as shipped)", "",
         "| configuration | numba CPU | OpenBLAS kernels | threads | " + " | ".join(labels_order)
         + " | Tables 1-3 moved by |",
         "|---|---|---|---:|" + "---:|" * len(labels_order) + "---:|"]
    for cfg, cpu, arch, thr, worst, _, moved in rows:
        L.append(f"| {cfg} | {cpu} | {arch} | {thr} | " + " | ".join(f"{worst[k]:.2g}" for k in labels_order)
                 + f" | {moved:.2g} |")
    mv = [k for k in labels_order if k.startswith("mean-value")]
    L += ["", "## The same mean-value cases with each basis recomputed by the eigensolver", "",
          "What every machine computed before the bases were stored (Template.load(..., stored_basis=False)).", "",
          "| configuration | " + " | ".join(mv) + " |", "|---|" + "---:|" * len(mv)]
    for cfg, _, _, _, _, rec, _ in rows:
        L.append(f"| {cfg} | " + " | ".join(f"{rec[k]:.2g}" for k in mv) + " |")
    L += ["", "## A fresh eigensolve against the stored basis", "",
          "Largest relative eigenvalue difference, largest principal angle between the spans of all N "
          "eigenvectors (radians, R inner product), largest entry difference |φ − φ_stored|.", "",
          "| configuration | template | eigenvalues | angle | entries |", "|---|---|---:|---:|---:|"]
    for cfg, name, dlam, angle, diff in basis_rows:
        L.append(f"| {cfg} | {name} | {dlam:.2g} | {angle:.2g} | {diff:.2g} |")
    largest = max(max(w.values()) for _, _, _, _, w, _, _ in rows)
    L += ["", f"Largest descriptor difference over every configuration and case: **{largest:.2g}** of the block "
          f"scale ({TOLERANCE / max(largest, 1e-300):.0f}× below the tolerance).  Tables 1-3 on the sample moved by "
          f"at most {max(r[-1] for r in rows):.2g} points.", ""]
    args.out.write_text("\n".join(L))
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
