"""Write tests/data/sample_reference.npz: descriptors of the bundled sample, for the bit-identity test.

Run with the code whose output is the reference (``python scripts/make_regression_reference.py``);
``tests/test_regression.py`` then checks that later code gives the same float64 bits.  Rerun it only
when a change of the descriptors is intended, and say so in the commit message.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from template_descriptor import TemplateDescriptor
from template_descriptor.datasets import Dataset

#: (label, templates, mapping): the configurations whose output is pinned.
CASES = (
    ("mean-value_sphere", ["sphere"], "mean-value"),
    ("mean-value_six", ["sphere", "plier", "fourleg", "teddy", "fish", "hand"], "mean-value"),
    ("shepard_sphere", ["sphere"], "shepard"),
    ("projection_sphere", ["sphere"], "projection"),
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = Path(__file__).resolve().parents[1] / "tests" / "data" / "sample_reference.npz"
    ap.add_argument("--out", default=str(default))
    args = ap.parse_args()
    ds = Dataset.sample()
    arrays = {"names": np.array([p.stem for p in ds.paths])}
    for label, templates, mapping in CASES:
        # exact mean-value (tolerance 0), as tests/test_regression.py computes them
        arrays[label] = TemplateDescriptor(templates=templates, mapping=mapping, tolerance=0.0,
                                           verbose=False).transform(ds.paths)
    np.savez(args.out, **arrays)
    print(f"wrote {args.out}: {', '.join(k for k in arrays if k != 'names')}")


if __name__ == "__main__":
    main()
