"""Descriptors are bit-identical to the pinned reference (tests/data/sample_reference.npz).

The reference was written by ``scripts/make_regression_reference.py`` before the parameter-object
refactor; a refactor must not move a single bit.  A deliberate change of the descriptors reruns that
script and says so in its commit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from template_descriptor.datasets import Dataset

REFERENCE = Path(__file__).with_name("data") / "sample_reference.npz"
CASES = {
    "mean-value_sphere": (["sphere"], "mean-value"),
    "mean-value_six": (["sphere", "plier", "fourleg", "teddy", "fish", "hand"], "mean-value"),
    "shepard_sphere": (["sphere"], "shepard"),
    "projection_sphere": (["sphere"], "projection"),
}


@pytest.fixture(scope="module")
def reference():
    with np.load(REFERENCE, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.parametrize("label", list(CASES))
def test_sample_descriptors_bit_identical(reference, label):
    from template_descriptor import TemplateDescriptor

    templates, mapping = CASES[label]
    ds = Dataset.sample()
    assert [p.stem for p in ds.paths] == list(reference["names"])
    X = TemplateDescriptor(templates=templates, mapping=mapping, tolerance=0.0, verbose=False).transform(ds.paths)
    assert X.dtype == np.float64 and X.shape == reference[label].shape
    assert np.array_equal(X, reference[label]), f"max |diff| {np.abs(X - reference[label]).max():.3g}"
