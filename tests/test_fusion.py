"""Tests of late fusion (fuse, fusion_weights) and diffusion re-ranking (rerank, Reranker)."""

from __future__ import annotations

import numpy as np
import pytest

from template_descriptor.errors import RetrievalError, TemplateDescriptorError
from template_descriptor.retrieval import (
    Reranker,
    distance_matrix,
    family_distances,
    fuse,
    fusion_weights,
    rerank,
    retrieval_stats,
    robust_scale,
)


def clusters(n_classes=6, per=10, dim=5, spread=0.3, seed=0):
    """Gaussian clusters: labels and points (class centres on a unit-variance normal)."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(n_classes, dim))
    labels = np.repeat(np.arange(n_classes), per)
    return labels, centres[labels] + spread * rng.normal(size=(labels.size, dim))


def rings(per=60, seed=0):
    """Two concentric noisy circles: by Euclidean distance the far side of a ring is farther than the other ring."""
    rng = np.random.default_rng(seed)
    t = np.tile(np.linspace(0, 2 * np.pi, per, endpoint=False), 2) + 0.02 * rng.normal(size=2 * per)
    r = np.r_[np.full(per, 1.0), np.full(per, 1.6)] + 0.03 * rng.normal(size=2 * per)
    return np.repeat([0, 1], per), np.c_[r * np.cos(t), r * np.sin(t)]


# ---------------------------------------------------------------- family metrics


def test_family_distances_use_each_familys_metric():
    rng = np.random.default_rng(0)
    H = rng.random((7, 16))
    X = rng.normal(size=(7, 4))
    out = family_distances({"d2": H, "template": X})
    np.testing.assert_allclose(out["d2"], np.abs(H[:, None] - H[None]).sum(axis=2), rtol=1e-12)  # L1
    np.testing.assert_allclose(out["template"], np.sqrt(((X[:, None] - X[None]) ** 2).sum(axis=2)), rtol=1e-12)
    with pytest.raises(RetrievalError, match="same models"):
        family_distances({"template": X, "d2": H[:5]})
    with pytest.raises(ValueError, match="metric"):
        distance_matrix(X, metric="cosine")


# ---------------------------------------------------------------------- fusion


def test_robust_scale_is_the_off_diagonal_median():
    D = distance_matrix(np.arange(5.0))
    off = D[~np.eye(5, dtype=bool)]
    assert robust_scale(D) == pytest.approx(np.median(off)) and robust_scale(D, "mean") == pytest.approx(off.mean())
    assert robust_scale(3 * D) == pytest.approx(3 * robust_scale(D))
    with pytest.raises(RetrievalError, match="every distance is zero"):
        robust_scale(np.zeros((4, 4)))
    with pytest.raises(RetrievalError, match="scale rule"):
        robust_scale(D, "max")


def test_fixed_weights_are_the_weighted_sum_of_median_scaled_matrices():
    _, X = clusters(seed=1)
    _, Y = clusters(seed=2)
    A, B = distance_matrix(X), distance_matrix(Y)
    got = fuse({"a": A, "b": B}, weights=[2.0, 1.0])
    np.testing.assert_allclose(got, 2 * A / robust_scale(A) + B / robust_scale(B), rtol=1e-12)
    # units do not matter: rescaling one family changes nothing, fixed or adaptive weights
    np.testing.assert_allclose(fuse([1e4 * A, B], weights=[2.0, 1.0]), got, rtol=1e-10)
    np.testing.assert_allclose(fuse([1e4 * A, B]), fuse([A, B]), rtol=1e-10)


def test_adaptive_weights_favour_the_family_whose_neighbours_stand_out():
    labels, X = clusters(spread=0.15, seed=3)
    noise = np.random.default_rng(4).normal(size=X.shape)  # a family that knows nothing
    D = {"good": distance_matrix(X), "noise": distance_matrix(noise)}
    w = fusion_weights(D)
    assert w.shape == (labels.size, 2)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    assert (w >= 0).all() and (w[:, 0] > w[:, 1]).all()
    good = retrieval_stats(D["good"], labels)["FT"]
    equal = retrieval_stats(fuse(D, weights=[1, 1]), labels)["FT"]
    adaptive = retrieval_stats(fuse(D), labels)["FT"]
    assert equal < good - 5  # an equal sum is dragged down by the noise ...
    assert adaptive >= good - 2  # ... the adaptive weights are not


def test_fuse_rows_of_new_queries_with_the_collection_scales():
    _, X = clusters(seed=5)
    _, Y = clusters(seed=6)
    A, B = distance_matrix(X), distance_matrix(Y)
    scales = [robust_scale(A), robust_scale(B)]
    rows = fuse([A[:3], B[:3]], weights=[1.0, 1.0], scales=scales)
    np.testing.assert_allclose(rows, fuse([A, B], weights=[1.0, 1.0])[:3], rtol=1e-12)


def test_fuse_bad_input():
    A = distance_matrix(np.arange(6.0))
    with pytest.raises(RetrievalError, match="differ in shape"):
        fuse([A, A[:5, :5]])
    bad = A.copy()
    bad[1, 2] = np.nan
    with pytest.raises(RetrievalError, match="NaN"):
        fuse([A, bad])
    with pytest.raises(RetrievalError, match="square"):
        fuse([A[:3]])
    with pytest.raises(RetrievalError, match="negative"):
        fuse([A, -A])
    with pytest.raises(RetrievalError, match="2 weights for 1"):
        fuse([A], weights=[1, 1])
    with pytest.raises(RetrievalError, match="non-negative"):
        fuse([A, A], weights=[1, -1])
    with pytest.raises(RetrievalError, match="at least one"):
        fuse([])
    assert issubclass(RetrievalError, TemplateDescriptorError) and issubclass(RetrievalError, ValueError)


# ------------------------------------------------------------------ re-ranking


def test_rerank_is_distance_like_with_the_diagonal_smallest():
    labels, X = clusters(seed=7)
    R = rerank(distance_matrix(X), k=5, alpha=0.9)
    assert R.shape == (labels.size, labels.size) and np.isfinite(R).all()
    assert np.all(np.diag(R) == 0) and np.all(R >= 0)


def test_rerank_follows_the_manifold():
    labels, X = rings()
    D = distance_matrix(X)
    before = retrieval_stats(D, labels)
    after = retrieval_stats(rerank(D, k=5, alpha=0.9), labels)
    assert before["FT"] < 60 and after["FT"] > 95 and after["NN"] >= before["NN"]


def test_rerank_solves_the_diffusion_system():
    # (I - αS) f = y, checked against a dense solve (fine at this size) through the ranking it implies
    labels, X = clusters(n_classes=3, per=8, seed=8)
    D = distance_matrix(X)
    R = Reranker(k=4, alpha=0.8, tol=1e-12).fit(D)
    A = R.A_.toarray()
    assert np.allclose(A, A.T) and np.linalg.eigvalsh(A).min() > 0  # symmetric positive definite
    Y, _ = R._seeds(D)
    F = np.linalg.solve(A, Y).T  # row q: the scores of query q
    reach = F > 1e-12
    expect = 1 - F / F.max(axis=1, keepdims=True)
    got = R.transform(D)
    off = ~np.eye(D.shape[0], dtype=bool)
    np.testing.assert_allclose(got[off & reach], expect[off & reach], atol=1e-9)
    assert (got[~reach] >= 1).all() and (got[reach] <= 1).all()  # the unreachable come after
    assert R.A_.nnz <= D.shape[0] * (2 * 4 + 1)  # sparse: at most 2k links and the diagonal per model


def test_a_new_query_joins_without_rebuilding_the_graph():
    labels, X = clusters(seed=9)
    D = distance_matrix(X)
    R = Reranker(k=6, alpha=0.9).fit(D)
    full = R.transform(D)
    # a model of the collection asked as a "new" query gets its row of the collection's re-ranking
    q = 13
    row = R.query_distances(D[q])
    others = np.arange(D.shape[0]) != q
    np.testing.assert_allclose(row[others], full[q, others], atol=1e-5)
    idx, val = R.query(D[q], top=D.shape[0])
    np.testing.assert_array_equal(np.sort(val), val)
    # a genuinely new point near class c retrieves class c first
    rng = np.random.default_rng(10)
    new = X[labels == 2].mean(axis=0) + 0.05 * rng.normal(size=X.shape[1])
    top, _ = R.query(distance_matrix(new[None], X)[0], top=10)
    assert (labels[top] == 2).all()
    many = R.query_distances(distance_matrix(X[:4] + 0.01, X))
    assert many.shape == (4, D.shape[0])


def test_unreachable_models_come_last_in_original_order():
    # two far-apart groups with k small: the graph has two components
    X = np.r_[np.arange(5.0), 100 + np.arange(5.0)][:, None]
    D = distance_matrix(X)
    R = rerank(D, k=2, alpha=0.9)
    assert (R[0, 5:] > R[0, :5].max()).all()
    assert np.all(np.diff(R[0, 5:]) > 0)  # ordered by the original distances


@pytest.mark.parametrize(
    "kwargs, match",
    [({"k": 10}, "at least 11 models"), ({"k": 0}, "positive integer"), ({"k": 2.5}, "positive integer"),
     ({"alpha": 0.0}, r"\(0, 1\)"), ({"alpha": 1.0}, r"\(0, 1\)"), ({"alpha": 1.5}, r"\(0, 1\)"),
     ({"alpha": "x"}, "number")],
)
def test_rerank_bad_parameters(kwargs, match):
    D = distance_matrix(np.arange(10.0))
    with pytest.raises(RetrievalError, match=match):
        rerank(D, **kwargs)


def test_rerank_bad_distances():
    D = distance_matrix(np.arange(10.0))
    with pytest.raises(RetrievalError, match="square"):
        rerank(D[:5], k=2)
    bad = D.copy()
    bad[3, 4] = np.nan
    with pytest.raises(RetrievalError, match="NaN"):
        rerank(bad, k=2)
    R = Reranker(k=2)
    with pytest.raises(RetrievalError, match="fit"):
        R.query(D[0])
    R.fit(D)
    with pytest.raises(RetrievalError, match="one distance per model"):
        R.query(D[0, :5])
    with pytest.raises(RetrievalError, match="1-D"):
        R.query(D[:2])
    with pytest.raises(RetrievalError, match="top"):
        R.query(D[0], top=0)
    with pytest.raises(RetrievalError, match="NaN"):
        R.query(np.full(10, np.nan))


# ------------------------------------------- a collection where one family suffices


def _pose_script():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "make_pose_collection.py"
    spec = importlib.util.spec_from_file_location("make_pose_collection", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_fusion_does_not_lose_where_shape_dna_suffices():
    """ARAP poses of bundled sample models: Shape-DNA alone is near perfect, the template descriptor is not;
    the adaptive hybrid + re-ranking must stay within 2 FT points of the best family (issue 10)."""
    from template_descriptor.datasets import Dataset

    mod = _pose_script()
    ds = Dataset.sample()
    pick = [p for p in ds.paths if p.stem in ("1", "81", "181", "381", "121")]
    meshes, labels = mod.build_collection(pick, n_poses=5, seed=0)
    assert len(meshes) == 30
    desc = mod.describe_families(meshes, templates=("sphere", "hand"))
    rows = mod.pipelines(desc, labels)
    sd, tp, hr = rows["shape-dna"]["FT"], rows["template (combined)"]["FT"], rows["hybrid+rerank"]["FT"]
    assert sd > 85 and tp < sd - 10  # the collection is what it claims: bending moves the template descriptor
    assert hr >= max(sd, tp) - 2


def test_knn_euclidean_matches_the_full_distance_matrix_and_feeds_the_reranker():
    from template_descriptor.retrieval import knn_euclidean

    labels, X = clusters(n_classes=5, per=12, dim=7, seed=11)
    D = distance_matrix(X)
    idx, dist = knn_euclidean(X, 6, block=7)  # several blocks, one ragged
    A = D.copy()
    np.fill_diagonal(A, np.inf)
    np.testing.assert_array_equal(idx, np.argsort(A, axis=1, kind="stable")[:, :6])
    np.testing.assert_allclose(dist, np.sort(A, axis=1)[:, :6], rtol=1e-12)
    R1 = Reranker(k=6).fit(D)
    R2 = Reranker(k=6).fit_neighbors(idx, dist)
    np.testing.assert_allclose(R2.A_.toarray(), R1.A_.toarray(), atol=1e-12)
    with pytest.raises(RetrievalError, match="own neighbours"):
        Reranker(k=6).fit_neighbors(np.tile(np.arange(6), (60, 1)), dist)


def test_table3_rows_grid_and_cross_validation():
    from template_descriptor.benchmark import GRID_ALPHA, GRID_K, table3

    labels, X = clusters(n_classes=8, per=12, dim=6, spread=0.6, seed=12)
    rng = np.random.default_rng(13)
    # two families that each see half of what tells the classes apart
    desc = {"template": X[:, :3], "shape-dna": X[:, 3:] + 0.1 * rng.normal(size=(96, 3)), "d2": rng.random((96, 8))}
    t3 = table3(desc, [str(c) for c in labels])
    need = {"combined", "shape-dna", "d2", "hybrid", "combined+rerank", "shape-dna+rerank", "hybrid+rerank"}
    assert need <= set(t3["rows"])
    assert np.array(t3["grid"]["FT"]).shape == (len(GRID_K), len(GRID_ALPHA))
    cv = t3["cv"]
    assert sorted(cv["halves"][0] + cv["halves"][1]) == sorted({str(c) for c in labels})
    assert not set(cv["halves"][0]) & set(cv["halves"][1])
    assert [f["reported_on"] for f in cv["folds"]] == [2, 1] and cv["default"] in [tuple(p) for p in cv["picks"]]
    # the hybrid sees what both families see: better than either alone here
    assert t3["rows"]["hybrid"]["FT"] > max(t3["rows"]["combined"]["FT"], t3["rows"]["shape-dna"]["FT"])
