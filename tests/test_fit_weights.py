"""Fusion weights fitted on labelled models (search.fit_family_weights; ShapeIndex.fit_weights and index build
--classes are in tests/test_index.py)."""

from __future__ import annotations

from math import comb

import numpy as np
import pytest

from template_descriptor.errors import ShapeIndexError
from template_descriptor.retrieval import family_weights, retrieval_stats
from template_descriptor.search import FusionState, QueryConfig, Retriever, fit_family_weights, weight_grid


def three_families(n_classes: int = 10, per: int = 8, seed: int = 0):
    """'good' separates the classes, 'weak' barely, 'noise' not at all."""
    rng = np.random.default_rng(seed)
    labels = np.repeat(np.arange(n_classes), per)
    centres = rng.normal(size=(n_classes, 6))
    blocks = {"good": centres[labels] + 0.35 * rng.normal(size=(len(labels), 6)),
              "weak": centres[labels][:, :2] + 1.5 * rng.normal(size=(len(labels), 2)),
              "noise": rng.normal(size=(len(labels), 6))}
    return blocks, [f"c{c}" for c in labels]


@pytest.mark.parametrize("F", [1, 2, 3, 4, 5, 7])
def test_weight_grid_is_the_whole_simplex_at_its_step(F):
    G, step = weight_grid(F)
    m = round(1 / step)
    assert len(G) == comb(m + F - 1, F - 1) <= 300 or m == 1
    np.testing.assert_allclose(G.sum(axis=1), 1.0, atol=1e-12)
    assert (G >= 0).all() and len(np.unique(np.round(G * m).astype(int), axis=0)) == len(G)
    np.testing.assert_allclose(np.round(G * m), G * m, atol=1e-9)  # on the lattice


def test_family_weights_defaults_normalise_and_refuse_bad_input():
    from template_descriptor.errors import RetrievalError

    w = family_weights(["views", "template", "mine"])
    assert w.sum() == pytest.approx(1.0) and w[0] > w[1]
    with pytest.raises(RetrievalError, match="not among the families"):
        family_weights(["d2"], {"views": 1.0})
    with pytest.raises(RetrievalError, match="non-negative"):
        family_weights(["d2", "views"], [1.0, -1.0])
    with pytest.raises(RetrievalError, match="2 weights for 1"):
        family_weights(["d2"], [1.0, 1.0])


def test_labels_move_the_weight_to_the_family_that_separates_the_classes():
    blocks, labels = three_families()
    lab = np.array(labels)
    part = [lab[i] if i % 8 < 5 else None for i in range(len(lab))]  # five labelled models per class
    st = FusionState.fit(blocks, weights=[1, 1, 1])
    w, rep = fit_family_weights(blocks, part, state=st)
    eff = w * st.priors / (w * st.priors).sum()  # the noise family's coherence prior already silences it
    assert w.sum() == pytest.approx(1.0) and eff[0] >= 0.6 and eff[2] <= 0.01, (w, st.priors)
    assert rep["labelled"] == 50 and rep["classes"] == 10 and rep["step"] == pytest.approx(0.05)
    assert rep["fit"]["fitted"]["FT"] >= rep["fit"]["default"]["FT"]
    assert rep["cv"] is not None and rep["better"] and rep["cv"]["fitted"]["FT"] > rep["cv"]["default"]["FT"] + 2
    # and the whole collection, unlabelled models included, retrieves better with them
    got = {name: retrieval_stats(Retriever(blocks, QueryConfig(), state=s).leave_one_out(rerank=True), labels)["FT"]
           for name, s in (("equal", st), ("fitted", st.with_weights(w, fitted=rep)))}
    assert got["fitted"] > got["equal"] + 5, got


def test_too_few_labels_are_refused_and_two_per_class_fit_without_cross_validation():
    blocks, labels = three_families()
    one_each = [lab if i % 8 == 0 else None for i, lab in enumerate(labels)]
    with pytest.raises(ShapeIndexError, match="two labelled models in each of at least two classes"):
        fit_family_weights(blocks, one_each)
    two_each = [lab if i % 8 < 2 else None for i, lab in enumerate(labels)]
    w, rep = fit_family_weights(blocks, two_each)
    assert rep["cv"] is None and rep["labelled"] == 20
    with pytest.raises(ShapeIndexError, match="labels for"):
        fit_family_weights(blocks, labels[:-1])


def test_fitted_weights_travel_with_the_state():
    blocks, labels = three_families()
    st = FusionState.fit(blocks)
    w, rep = fit_family_weights(blocks, labels, state=st)
    st2 = FusionState.from_arrays(st.with_weights(w, fitted=rep).to_arrays())
    np.testing.assert_array_equal(st2.fixed_weights, w)
    assert st2.fitted == rep
    old = {k: v for k, v in st.to_arrays().items() if k != "weights"}  # a state saved before fixed weights
    np.testing.assert_array_equal(FusionState.from_arrays(old).fixed_weights, np.full(3, 1 / 3))


def test_many_labels_are_sampled_to_bound_the_fit(monkeypatch):
    import template_descriptor.search as search

    blocks, labels = three_families()
    monkeypatch.setattr(search, "WEIGHT_FIT_MODELS", 40)
    w, rep = fit_family_weights(blocks, labels)
    assert rep["labelled"] == 80 and rep["scored"] == 40 and w.sum() == pytest.approx(1.0)
