"""The coherence prior of the fusion: a family that is sharp about the wrong grouping, or noise, does not pull the
fused search away from the family whose neighbourhoods hold together (issue: fusion that never loses to its best
part)."""

from __future__ import annotations

import numpy as np
import pytest

from template_descriptor.errors import RetrievalError
from template_descriptor.retrieval import (
    coherence,
    coherence_of_neighbours,
    coherence_prior,
    distance_matrix,
    fuse,
    rerank,
    retrieval_stats,
)
from template_descriptor.search import QueryConfig, Retriever


def two_groupings(seed: int = 0):
    """60 models: 12 identities × 5 poses.  'intrinsic' clusters tightly by identity; 'extrinsic-a' and
    'extrinsic-b' cluster loosely by pose (the shared-pose collection in miniature)."""
    rng = np.random.default_rng(seed)
    ident, pose = np.repeat(np.arange(12), 5), np.tile(np.arange(5), 12)
    C_id, C_pose = rng.normal(size=(12, 8)), rng.normal(size=(5, 8))
    blocks = {"intrinsic": C_id[ident] + 0.05 * rng.normal(size=(60, 8)),
              "extrinsic-a": C_pose[pose] + 0.45 * rng.normal(size=(60, 8)) + 0.1 * C_id[ident],
              "extrinsic-b": C_pose[pose][:, ::-1] + 0.45 * rng.normal(size=(60, 8)) + 0.1 * C_id[ident]}
    return blocks, ident


def test_coherence_of_cliques_noise_and_lists():
    rng = np.random.default_rng(1)
    X = np.repeat(rng.normal(size=(20, 3)) * 10, 6, axis=0) + 0.01 * rng.normal(size=(120, 3))
    assert coherence(distance_matrix(X), k=5) == pytest.approx(4 / 5)  # cliques of 6: (k − 1) / k
    noise = coherence(distance_matrix(rng.normal(size=(120, 40))), k=5)
    assert noise < 0.35
    D = distance_matrix(X)
    np.fill_diagonal(D, np.inf)
    assert coherence_of_neighbours(np.argsort(D, axis=1)[:, :5]) == coherence(distance_matrix(X), k=5)


def test_prior_keeps_comparable_families_and_discounts_a_clearly_less_coherent_one():
    np.testing.assert_array_equal(coherence_prior([0.45, 0.43, 0.40]), [1.0, 1.0, 1.0])  # within 0.8 of the best
    p = coherence_prior([0.68, 0.46, 0.44])
    assert p[0] == 1.0 and (p[1:] < 0.1).all()
    assert coherence_prior([0.0, 0.0]).tolist() == [1.0, 1.0]
    with pytest.raises(RetrievalError):
        coherence_prior([0.5, float("nan")])


def test_families_sharp_about_another_grouping_do_not_outvote_the_coherent_one():
    blocks, ident = two_groupings()
    D = {f: distance_matrix(X) for f, X in blocks.items()}
    alone = retrieval_stats(rerank(D["intrinsic"]), ident)["FT"]
    with_prior = retrieval_stats(rerank(fuse(D)), ident)["FT"]
    without = retrieval_stats(rerank(fuse(D, prior=False)), ident)["FT"]
    assert without < alone - 10  # the failure the prior fixes
    assert with_prior >= alone - 1
    r = Retriever(blocks, QueryConfig())  # the query path: the same prior, fixed at build
    assert r.state.priors[0] == 1.0 and (r.state.priors[1:] < 0.5).all()
    assert retrieval_stats(r.leave_one_out(rerank=True), ident)["FT"] >= alone - 1


@pytest.mark.slow
def test_a_noise_family_costs_watertight_at_most_half_a_point_and_the_defaults_hold(watertight):
    """Through the query path on a class half of Watertight (the half ``watertight/h0`` of
    results/fusion_collections.md: 10 of the 20 classes, 200 models): the default families and fusion give the
    published hybrid+rerank NN and FT (within one query's flip of NN, 0.5, and 0.3 of FT: descriptors move by
    rounding across machines, tests/test_regression.py), and a fifth family of seeded Gaussian noise lowers FT
    by at most 0.5.  (Half the collection keeps ``make test`` short; ``make benchmark`` gives all 400.)"""
    import json
    from pathlib import Path

    from template_descriptor import TemplateDescriptor
    from template_descriptor.datasets import Dataset
    from template_descriptor.params import INDEX_DEFAULTS

    published = json.loads((Path(__file__).resolve().parents[1] / "results" / "fusion_collections.json").read_text())
    want = published["sets"]["watertight/h0"]["default"]
    ds = Dataset.from_folder(watertight)
    classes = sorted(set(ds.labels))
    np.random.default_rng(0).shuffle(classes)  # scripts/fusion_collections.py's split
    ds = ds.subset([i for i, lab in enumerate(ds.labels) if lab in set(classes[::2])])
    est = TemplateDescriptor(**INDEX_DEFAULTS, n_jobs=2, verbose=False)
    res = est.describe_batch(ds.paths, on_error="raise")
    blocks = {f: res.family(f) for f in INDEX_DEFAULTS["families"]}
    labels = list(ds.labels)
    assert len(labels) == published["sets"]["watertight/h0"]["models"]
    base = retrieval_stats(Retriever(blocks).leave_one_out(rerank=True), labels)
    assert base["NN"] >= want["NN"] - 0.5 and base["FT"] >= want["FT"] - 0.3, (base, want)
    noisy = {**blocks, "noise": np.random.default_rng(0).standard_normal((len(labels), 40))}
    r = Retriever(noisy)
    assert r.state.priors[-1] < 0.01
    assert retrieval_stats(r.leave_one_out(rerank=True), labels)["FT"] >= base["FT"] - 0.5


# ------------------------------------------------------------------ the remesh prior


def test_remesh_prior_discounts_a_family_by_the_share_it_saw_remeshed():
    from template_descriptor.retrieval import REMESH_POWER, remesh_prior

    np.testing.assert_allclose(remesh_prior([0.0, 0.5, 1.0], power=2), [1.0, 0.25, 0.0])
    assert remesh_prior([0.2, 0.6])[1] == pytest.approx(0.5 ** REMESH_POWER)  # relative to the least remeshed
    assert remesh_prior([0.3, 0.8], power=0).tolist() == [1.0, 1.0]
    assert remesh_prior([1.0, 1.0]).tolist() == [1.0, 1.0]  # every family saw only remeshes: no preference
    for bad in ([1.5], [-0.1], [float("nan")]):
        with pytest.raises(RetrievalError, match=r"\[0, 1\]"):
            remesh_prior(bad)


def test_remeshed_shares_read_the_repair_records():
    from template_descriptor.repair import RepairReport, remeshed_shares

    soup = RepairReport("auto", meshes={"template": "remeshed", "shape-dna": "remeshed", "views": "as is"})
    holed = RepairReport("auto", meshes={"template": "holes filled", "shape-dna": "holes filled", "views": "as is"})
    records = [soup.to_json(), holed.to_json(), "", soup.to_dict()]
    assert remeshed_shares(records, ["template", "shape-dna", "d2", "views"]) == {
        "template": 0.5, "shape-dna": 0.5, "d2": 0.0, "views": 0.0}
    assert remeshed_shares([], ["views"]) == {"views": 0.0}


def test_state_priors_are_coherence_times_remesh_and_survive_saving():
    from template_descriptor.errors import ShapeIndexError
    from template_descriptor.retrieval import remesh_prior
    from template_descriptor.search import FusionState

    blocks, _ = two_groupings()
    plain = FusionState.fit(blocks)
    st = FusionState.fit(blocks, remeshed={"extrinsic-a": 0.6})
    np.testing.assert_array_equal(st.remeshed, [0.0, 0.6, 0.0])
    np.testing.assert_allclose(st.priors, plain.priors * remesh_prior([0.0, 0.6, 0.0]))
    back = FusionState.from_arrays(st.to_arrays())
    np.testing.assert_array_equal(back.priors, st.priors)
    assert FusionState.from_arrays(plain.to_arrays()).remeshed is None  # an index saved without shares
    np.testing.assert_array_equal(st.with_weights([1, 1, 1]).remeshed, st.remeshed)
    with pytest.raises(ShapeIndexError, match="not one of the families"):
        FusionState.fit(blocks, remeshed={"views": 0.5})
    with pytest.raises(ShapeIndexError, match=r"\[0, 1\]"):
        FusionState.fit(blocks, remeshed={"intrinsic": 2.0})


def test_an_index_of_soups_fits_its_state_with_the_remeshed_shares():
    """An index whose repair records say the template family saw remeshed soups discounts it in every query."""
    from template_descriptor import TemplateDescriptor
    from template_descriptor.index import ShapeIndex
    from template_descriptor.repair import RepairReport
    from template_descriptor.retrieval import remesh_prior

    est = TemplateDescriptor(families=("shape-dna", "d2"), n_jobs=1, verbose=False)
    widths = [b.width for b in est.blocks()]
    rng = np.random.default_rng(3)
    D = rng.random((12, sum(widths)))
    soup = RepairReport("auto", meshes={"shape-dna": "remeshed", "d2": "remeshed"}).to_json()
    closed = RepairReport("auto", meshes={"shape-dna": "as is", "d2": "as is"}).to_json()
    repairs = [soup] * 3 + [closed] * 9
    idx = ShapeIndex(D, [f"m{i}" for i in range(12)], [f"m{i}.off" for i in range(12)], est, repairs=repairs)
    st = idx.retriever().state
    np.testing.assert_allclose(st.remeshed, [0.25, 0.25])
    bare = ShapeIndex(D, idx.names, idx.paths, est).retriever().state
    np.testing.assert_allclose(st.priors, bare.priors)  # both families alike: the prior prefers neither
    assert idx.info()["fusion_remeshed"] == {"shape-dna": 0.25, "d2": 0.25}
    idx.repairs = [soup.replace('"d2": "remeshed"', '"d2": "as is"')] * 3 + [closed] * 9
    idx._retriever = None
    np.testing.assert_allclose(idx.retriever().state.priors, bare.priors * remesh_prior([0.25, 0.0]))
    assert idx.info()["fusion_remeshed"] == {"shape-dna": 0.25, "d2": 0.0}


def test_weights_the_priors_zero_everywhere_fall_back_to_equal_weights():
    """Every weighted family seen only remeshed (prior 0): the grid's fused matrix takes equal weights, as the
    query path does, instead of failing."""
    from template_descriptor.search import _fused_matrix

    rng = np.random.default_rng(0)
    Ds = [distance_matrix(rng.random((10, 3))) for _ in range(2)]
    np.testing.assert_allclose(_fused_matrix(Ds, np.zeros(2)), _fused_matrix(Ds, np.ones(2)))
