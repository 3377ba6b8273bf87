"""Write tests/data/sample_reference.npz: descriptors of the bundled sample, pinned for tests/test_regression.py.

Run with the code whose output is the reference (``python scripts/make_regression_reference.py``).
The file holds one array per case of :data:`CASES`, the sample's model names, the cases themselves
(``cases``, JSON: the test recomputes exactly these) and the machine that wrote it (``machine``, JSON).
Rerun it only when a change of the descriptors is intended, and say so in the commit message.

The test suite also runs this script in subprocesses under other code paths (another numba CPU
target, another OpenBLAS kernel set, other thread counts) with ``--out`` elsewhere, to compare what
another machine would compute with the pinned reference.
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import numpy as np

from template_descriptor import TemplateDescriptor
from template_descriptor.datasets import Dataset

SIX = ["sphere", "plier", "fourleg", "teddy", "fish", "hand"]

#: label -> TemplateDescriptor parameters: the configurations whose output is pinned.  Exact
#: mean-value (tolerance 0) for the paper's Tables 1-2 configurations, and the Table 3 hybrid's
#: families with the default far-field tolerance.
CASES = {
    "mean-value_sphere": {"templates": ["sphere"], "mapping": "mean-value", "tolerance": 0.0},
    "mean-value_six": {"templates": SIX, "mapping": "mean-value", "tolerance": 0.0},
    "shepard_sphere": {"templates": ["sphere"], "mapping": "shepard", "tolerance": 0.0},
    "projection_sphere": {"templates": ["sphere"], "mapping": "projection", "tolerance": 0.0},
    "hybrid_default": {"templates": SIX, "families": ["template", "shape-dna", "d2"]},
}


def machine() -> dict:
    """What decides the rounding here: CPU, numba's target and threads, the BLAS libraries' kernels."""
    import numba
    import scipy.linalg  # noqa: F401 - load every BLAS before asking threadpoolctl
    import scipy.sparse.linalg  # noqa: F401
    from threadpoolctl import threadpool_info

    return {"processor": platform.processor() or platform.machine(), "machine": platform.machine(),
            "numba_cpu_name": numba.config.CPU_NAME or "host", "numba_threads": numba.get_num_threads(),
            "blas": [{"library": i.get("filepath", "").rsplit("/", 1)[-1], "architecture": i.get("architecture"),
                      "threads": i.get("num_threads")} for i in threadpool_info() if i.get("user_api") == "blas"]}


def describe_cases(cases: dict) -> dict[str, np.ndarray]:
    """The sample's descriptors under each case (one row per model, in the sample's order)."""
    paths = Dataset.sample().paths
    return {label: TemplateDescriptor(**kw, verbose=False).transform(paths) for label, kw in cases.items()}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = Path(__file__).resolve().parents[1] / "tests" / "data" / "sample_reference.npz"
    ap.add_argument("--out", default=str(default))
    ap.add_argument("--cases-from", metavar="NPZ", help="compute the cases recorded in this reference file "
                    "instead of CASES (what the tests do to reproduce it under other code paths)")
    args = ap.parse_args(argv)
    cases = CASES
    if args.cases_from:
        with np.load(args.cases_from, allow_pickle=False) as z:
            cases = json.loads(str(z["cases"]))
    arrays = {"names": np.array([p.stem for p in Dataset.sample().paths]), **describe_cases(cases),
              "cases": np.array(json.dumps(cases)), "machine": np.array(json.dumps(machine()))}
    np.savez(args.out, **arrays)
    print(f"wrote {args.out}: {', '.join(cases)}")


if __name__ == "__main__":
    main()
