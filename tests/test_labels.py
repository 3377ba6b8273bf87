"""Labels where the user has them: predicted classes and rankings moved towards them (retrieval.labels,
Retriever.set_labels, ShapeIndex.classes and index build --classes)."""

from __future__ import annotations

import numpy as np
import pytest

from template_descriptor.errors import RetrievalError, ShapeIndexError
from template_descriptor.retrieval import class_sizes, label_order, query_stats
from template_descriptor.search import FusionState, QueryConfig, Retriever


def blobs(n_classes: int = 6, per: int = 10, spread: float = 0.9, seed: int = 0):
    """Two families of overlapping class blobs (so that the fused distance alone mixes classes)."""
    rng = np.random.default_rng(seed)
    labels = np.repeat(np.arange(n_classes), per)
    centres = rng.normal(size=(n_classes, 4))
    blocks = {"a": centres[labels] + spread * rng.normal(size=(len(labels), 4)),
              "b": centres[labels][:, ::-1] + spread * rng.normal(size=(len(labels), 4))}
    return blocks, [f"c{c}" for c in labels]


def test_label_order_moves_other_classes_down_by_the_penalty_and_keeps_the_first():
    pred = ["a", "b", "b", "a", "a", "b", None]
    order = np.array([5, 1, 2, 3, 6, 4])
    assert label_order(order, None, pred).tolist() == order.tolist()
    assert label_order(order, "a", pred, penalty=0.0).tolist() == order.tolist()
    # size of "a" is 3: with penalty 1 a model of another class (or none) moves 3 places down
    assert label_order(order, "a", pred, penalty=1.0).tolist() == [5, 3, 1, 2, 4, 6]  # ties: the old order
    # a large penalty: the nearest, then the predicted class in its order, then the others in theirs
    assert label_order(order, "a", pred, penalty=100.0).tolist() == [5, 3, 4, 1, 2, 6]
    assert label_order(order, "a", pred, penalty=100.0, keep=2).tolist() == [5, 1, 3, 4, 2, 6]
    assert class_sizes(pred) == {"a": 3, "b": 3}
    with pytest.raises(RetrievalError, match=">= 0"):
        label_order(order, "a", pred, penalty=-1.0)


def test_predicted_classes_are_the_labels_or_the_nearest_labelled_model_by_fused_distance():
    blocks, labels = blobs()
    n = len(labels)
    part = [c if i % 5 == 0 else None for i, c in enumerate(labels)]
    r = Retriever(blocks, QueryConfig(), state=FusionState.fit(blocks))
    r.set_labels(part)
    lab = np.flatnonzero([c is not None for c in part])
    for q in range(n):
        if part[q] is not None:
            assert r.predicted[q] == part[q]
            continue
        Q = {f: X[q:q + 1] for f, X in r.fused.X.items()}
        W = r.fused.weights(Q, {f: np.zeros((1, 1)) for f in r.state.families})
        d = r.fused.fused_distances(Q, W, lab[None, :])[0]
        assert r.predicted[q] == part[int(lab[np.argmin(d)])]
    with pytest.raises(ShapeIndexError, match="labels for a collection"):
        r.set_labels(part[:-1])
    r.set_labels([None] * n)  # no label at all: no prediction, rankings as they were
    assert r.predicted is None


def test_labels_raise_the_first_tier_of_unlabelled_queries_keep_their_nearest_and_never_use_their_own():
    """With every other model labelled (so every other prediction is its label), a query whose predicted class is
    right can only gain first-tier hits, and its nearest model stays first; a labelled query's own label is not
    used for its ranking."""
    blocks, labels = blobs(spread=0.7)
    n = len(labels)
    st = FusionState.fit(blocks)
    R0 = Retriever(blocks, QueryConfig(), state=st).leave_one_out()
    ft0 = query_stats(R0, labels)["FT"]
    gains = []
    for q in range(0, n, 6):
        part = list(labels)
        part[q] = None
        r = Retriever(blocks, QueryConfig(), state=st)
        r.set_labels(part)
        R1 = r.leave_one_out()
        assert np.argmin(np.where(np.arange(n) == q, np.inf, R1[q])) == np.argmin(np.where(np.arange(n) == q,
                                                                                            np.inf, R0[q]))
        if r.predicted[q] == labels[q]:
            ft1 = query_stats(R1, labels)["FT"][q]
            assert ft1 >= ft0[q]
            gains.append(ft1 - ft0[q])
    assert len(gains) >= 5 and max(gains) > 0
    # a labelled query ranks by its nearest *other* labelled model's class, not by its own label: relabel a
    # labelled model (one no other model takes its prediction from) into a class of its own, and its ranking
    # does not change (a penalty so large that the class sizes do not matter: the nearest, the predicted class,
    # the others)
    big = QueryConfig(label_penalty=1e6)
    part = [c if i % 3 else None for i, c in enumerate(labels)]
    r = Retriever(blocks, big, state=st)
    r.set_labels(part)
    R = r.leave_one_out()
    tried = 0
    for q in [i for i in range(n) if i % 3]:
        other = list(part)
        other[q] = "a class of its own"
        r2 = Retriever(blocks, big, state=st)
        r2.set_labels(other)
        if [c for i, c in enumerate(r2.predicted) if i != q] != [c for i, c in enumerate(r.predicted) if i != q]:
            continue  # some model's prediction came from q's label
        assert r2.predicted[q] == "a class of its own"
        np.testing.assert_array_equal(r2.leave_one_out()[q], R[q])
        tried += 1
    assert tried >= 2
    # label_penalty 0 in the configuration: the rankings of the plain query path
    part = [c if i % 5 == 0 else None for i, c in enumerate(labels)]
    r0 = Retriever(blocks, QueryConfig(label_penalty=0.0), state=st)
    r0.set_labels(part)
    np.testing.assert_array_equal(r0.leave_one_out(), R0)


def test_extend_keeps_the_labels_and_predicts_the_new_models():
    blocks, labels = blobs()
    part = [c if i % 5 == 0 else None for i, c in enumerate(labels)]
    head = {f: X[:50] for f, X in blocks.items()}
    r = Retriever(head, QueryConfig(), state=FusionState.fit(head))
    r.set_labels(part[:50])
    r.extend({f: X[50:] for f, X in blocks.items()}, part[50:])
    assert len(r.labels) == len(r.predicted) == len(labels) and r.labels == part
    whole = Retriever(blocks, QueryConfig(), state=r.state)
    whole.set_labels(part)
    assert whole.predicted == r.predicted


def test_one_labelled_class_changes_nothing():
    blocks, labels = blobs()
    st = FusionState.fit(blocks)
    r = Retriever(blocks, QueryConfig(), state=st)
    r.set_labels([labels[0]] + [None] * (len(labels) - 1))
    assert set(r.predicted) == {labels[0]}
    np.testing.assert_array_equal(r.leave_one_out(), Retriever(blocks, QueryConfig(), state=st).leave_one_out())


def test_a_label_penalty_must_be_finite_and_not_negative():
    from template_descriptor.errors import ParameterError

    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ParameterError, match="label_penalty"):
            QueryConfig(label_penalty=bad)


def test_an_index_keeps_its_labels_and_predictions_through_save_load_and_add(tmp_path):
    from template_descriptor import TemplateDescriptor
    from template_descriptor.datasets import Dataset, read_cla
    from template_descriptor.index import ShapeIndex

    ds = Dataset.sample()
    paths = list(ds.paths)
    est = TemplateDescriptor(families=("d2", "views"), verbose=False)
    idx = ShapeIndex.build(paths[:30], estimator=est)
    cla = read_cla(ds.root / "sample.cla")
    idx.fit_weights(cla)  # every name of the sample, the ten not yet indexed too
    assert idx.info()["labelled"] == 30 and len(idx.classes) == len(cla)
    idx.save(tmp_path / "a")
    loaded = ShapeIndex.load(tmp_path / "a")
    assert loaded.retriever().predicted == idx.retriever().predicted == [cla[m] for m in idx.names]
    loaded.add(paths[30:])  # models whose names the labels hold: they get their labels
    assert loaded.retriever().labels == [cla[m] for m in loaded.names] and loaded.info()["labelled"] == len(paths)
    loaded.save(tmp_path / "b")
    again = ShapeIndex.load(tmp_path / "b")
    assert again.retriever().predicted == loaded.retriever().predicted
    hits = again.query(paths[3], k=3)
    assert hits[0].name == again.names[3] and hits[0].distance == 0.0


def test_models_added_without_labels_are_predicted_as_a_whole_collection_would_be(tmp_path):
    from template_descriptor import TemplateDescriptor
    from template_descriptor.datasets import Dataset, read_cla
    from template_descriptor.index import ShapeIndex

    ds = Dataset.sample()
    paths = list(ds.paths)
    cla = read_cla(ds.root / "sample.cla")
    some = {m: c for m, c in cla.items() if m in {p.stem for p in paths[:20]}}
    idx = ShapeIndex.build(paths[:30], estimator=TemplateDescriptor(families=("d2", "views"), verbose=False))
    idx.fit_weights(some)
    idx.save(tmp_path / "a")
    loaded = ShapeIndex.load(tmp_path / "a")
    loaded.add(paths[30:])  # no label among the new ones: only they are predicted
    r = loaded.retriever()
    whole = Retriever(loaded.blocks(loaded.descriptors), loaded.config, state=r.state)
    whole.set_labels([some.get(m) for m in loaded.names])
    assert r.predicted == whole.predicted and sum(c is None for c in r.labels) == len(paths) - 20
