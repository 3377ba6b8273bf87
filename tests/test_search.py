"""The query path: per-family search, fused search without dense matrices, the graph, local diffusion."""

from __future__ import annotations

import tracemalloc

import numpy as np

from template_descriptor.retrieval import FAMILY_WEIGHTS, family_distances, fuse, fusion_weights
from template_descriptor.search import (
    ExactSearch,
    FusedSearch,
    FusionState,
    QueryConfig,
    Retriever,
)


def _blocks(n: int, seed: int = 1, clusters: int = 0) -> dict[str, np.ndarray]:
    """Three families of other scales; with ``clusters``, the rows are noisy copies of that many centres."""
    rng = np.random.default_rng(seed)
    src = rng.integers(0, clusters, n) if clusters else np.arange(n)
    m = clusters or n
    T, S, H = rng.normal(size=(m, 20)), 5 * rng.normal(size=(m, 8)), rng.random((m, 16))
    noise = 0.05 if clusters else 0.0
    return {"template": T[src] + noise * rng.normal(size=(n, 20)),
            "shape-dna": S[src] + 5 * noise * rng.normal(size=(n, 8)),
            "d2": np.abs(H[src] + noise * rng.normal(size=(n, 16)))}


def test_l1_exact_search_is_brute_force():
    rng = np.random.default_rng(0)
    X, Q = rng.random((300, 16)), rng.random((7, 16))
    d, i = ExactSearch(X, "cityblock").search(Q, 5)
    D = np.abs(X[None] - Q[:, None]).sum(axis=2)
    np.testing.assert_array_equal(i, np.argsort(D, axis=1, kind="stable")[:, :5])
    np.testing.assert_allclose(d, np.sort(D, axis=1)[:, :5], rtol=0, atol=1e-12)


def test_fused_search_is_the_dense_fusion_when_candidates_cover_the_collection():
    """The query-adaptive rule with equal fixed weights is retrieval.fuse's, to rounding."""
    B = _blocks(300)
    fs = FusedSearch(B, FusionState.fit(B, weights=[1, 1, 1]), candidates=300, adaptive=True)
    mats = family_distances(B)
    d, i, W = fs.search(B, 300)
    np.testing.assert_allclose(W, fusion_weights(mats), rtol=0, atol=1e-12)  # the same weights, no labels
    H = fuse(mats)
    np.testing.assert_array_equal(i, np.argsort(H, axis=1, kind="stable"))
    np.testing.assert_allclose(d, np.sort(H, axis=1), rtol=0, atol=1e-12)
    np.testing.assert_allclose(fs.state.scales, [np.median(M[~np.eye(300, dtype=bool)]) for M in mats.values()])


def test_default_fixed_weights_are_the_dense_fusion_with_those_weights():
    """The default rule: every query weighs family f by ω_f π_f / Σ (FAMILY_WEIGHTS times the coherence prior),
    which is retrieval.fuse with those fixed weights."""
    B = _blocks(300)
    fs = FusedSearch(B, candidates=300)
    w = np.array([FAMILY_WEIGHTS[f] for f in B]) * fs.state.priors
    d, i, W = fs.search(B, 300)
    np.testing.assert_allclose(W, np.broadcast_to(w / w.sum(), W.shape), rtol=0, atol=1e-15)
    H = fuse(family_distances(B), weights=w / w.sum())
    np.testing.assert_allclose(d, np.sort(H, axis=1), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(i, np.argsort(H, axis=1, kind="stable"))


def test_fused_candidates_find_the_exact_fused_neighbours():
    B = _blocks(3000, clusters=150)
    fs = FusedSearch(B)  # 64 candidates per family
    Q = {f: X[:200] for f, X in B.items()}
    _, i, _ = fs.search(Q, 10)
    _, e = fs.exact_search(Q, 10)
    recall = np.mean([len(set(a) & set(b)) / 10 for a, b in zip(i, e)])
    assert recall >= 0.99, recall


def test_one_family_keeps_its_own_distance():
    X = np.random.default_rng(4).normal(size=(50, 6))
    fs = FusedSearch({"template": X})
    d, i, W = fs.search({"template": X[:3] + 0.01}, 4)
    assert fs.state.scales.tolist() == [1.0] and np.all(W == 1)
    np.testing.assert_allclose(d[:, 0], np.linalg.norm(X[i[:, 0]] - (X[:3] + 0.01), axis=1))


def test_state_round_trips_and_scales_from_a_sample_for_large_collections():
    B = _blocks(2500, clusters=50)
    st = FusionState.fit(B)
    assert st.reference.size == 1024 and np.all(np.diff(st.reference) > 0)
    again = FusionState.from_arrays(st.to_arrays())
    assert again.families == st.families and np.array_equal(again.scales, st.scales)
    exact = [np.median(M[~np.eye(2500, dtype=bool)]) for M in family_distances(B).values()]
    np.testing.assert_allclose(st.scales, exact, rtol=0.02)  # 200,000 sampled pairs


def test_graph_leaves_out_the_model_itself():
    B = _blocks(200, clusters=20)
    fs = FusedSearch(B)
    gi, gd, radii = fs.knn_graph(5)
    assert gi.shape == (200, 5) and not (gi == np.arange(200)[:, None]).any()
    assert np.all(np.diff(gd, axis=1) >= 0) and radii.shape == (200, 3)


def test_adding_models_gives_the_graph_a_rebuild_gives():
    """extend() recomputes exactly the rows a new model can change: the graph equals one built from scratch."""
    B = _blocks(2020, clusters=200, seed=7)
    old = {f: X[:2000] for f, X in B.items()}
    r = Retriever(old)
    r.ensure_graph()
    rows = r.extend({f: X[2000:] for f, X in B.items()})
    assert 20 < rows.size < 2020  # the new rows and the old ones near them (a candidate list each joins)
    fresh = Retriever(B, state=r.state)
    gi, gd, gr = fresh.ensure_graph()
    np.testing.assert_array_equal(r.graph[0], gi)
    np.testing.assert_allclose(r.graph[1], gd, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.graph[2], gr, rtol=0, atol=1e-12)


def test_local_diffusion_is_the_full_one_when_it_covers_the_graph():
    B = _blocks(400, clusters=40, seed=3)
    r = Retriever(B)
    R = r.reranker()
    q = {f: X[5:6] + 0.01 for f, X in B.items()}
    d, i, _ = r.fused.search(q, 400)
    full = R.query_distances(np.asarray(d[0])[np.argsort(i[0])])  # the dense query path, every model
    sub, f = R.query_local(i[0, :5], d[0, :5], nodes=400)
    reached = f > 0  # the seeds' connected component
    order_local = sub[reached][np.lexsort((sub[reached], -f[reached]))]
    assert 5 <= order_local.size < 400
    np.testing.assert_array_equal(order_local, np.argsort(full, kind="stable")[:order_local.size])
    assert np.all(full[order_local] <= 1) and np.all(np.delete(full, order_local) > 1)  # the others: unreached


def test_reranked_query_puts_an_exact_match_first_and_reports_fused_distances():
    B = _blocks(500, clusters=25, seed=2)
    r = Retriever(B)
    for j in (0, 17, 333):
        q = {f: X[j:j + 1] for f, X in B.items()}
        (hit,) = r.query(q, 10)
        assert hit.indices[0] == j and hit.distances[0] == 0.0 and hit.scores is not None
        _, _, W = r.fused.search(q, 1)
        fused = r.fused.fused_distances(q, W, hit.indices[None, :])[0]
        np.testing.assert_allclose(hit.distances, fused, rtol=0, atol=1e-12)


def test_no_n_by_n_matrix_beyond_the_old_limit():
    """Build (state and graph) and a re-ranked query of 6,000 models stay far below one 6000² matrix."""
    n = 6_000
    B = _blocks(n, clusters=300, seed=5)
    tracemalloc.start()
    try:
        r = Retriever(B, QueryConfig())
        r.ensure_graph()
        tracemalloc.reset_peak()
        before, _ = tracemalloc.get_traced_memory()
        r.query({f: X[:3] + 0.001 for f, X in B.items()}, 10)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    dense = n * n * 8
    assert peak - before < dense / 20, peak - before  # what the query itself allocates


def test_build_peak_memory_below_a_dense_matrix():
    n = 6_000
    B = _blocks(n, clusters=300, seed=6)
    tracemalloc.start()
    try:
        Retriever(B).ensure_graph()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < n * n * 8 / 2, peak


def test_query_config_round_trips():
    c = QueryConfig(rerank=False, candidates=32)
    assert QueryConfig.from_dict(c.to_dict()) == c and c.to_dict()["fusion"] == "fixed"
    a = QueryConfig(fusion_adaptive=True)
    assert QueryConfig.from_dict(a.to_dict()) == a and a.to_dict()["fusion"] == "adaptive"
    # an index saved before fixed weights recorded only "fusion": "adaptive": it is queried as it was built
    assert QueryConfig.from_dict({"fusion": "adaptive", "rerank": True}).fusion_adaptive is True


def test_a_copy_of_a_model_held_twice_finds_both_first_despite_the_diffusion(monkeypatch):
    """Clear-match groups: a query about equally near two near-identical models (a model and its duplicate
    file) and far from the rest gets both first, nearest first, whatever the diffusion scores say (here a
    diffusion that prefers other models, as it did for a chess piece of shapedb-dev held twice)."""
    from template_descriptor.search import QueryConfig, Retriever

    rng = np.random.default_rng(3)
    X = np.vstack([rng.normal(size=(30, 6)) * 3, np.zeros((2, 6)) + 5.0])
    X[31] += 1e-3  # model 31: a duplicate of model 30
    blocks = {"a": X, "b": X[:, ::-1] * 2.0}
    q = {f: B[30:31] + 4e-4 for f, B in blocks.items()}  # a copy: about as near 30 as 31
    r = Retriever(blocks, QueryConfig())
    R = r.reranker()

    def others_first(cand, dist, nodes):  # diffusion scores that rank every other model above the pair
        sub = np.arange(32)
        return sub, np.where(sub >= 30, 0.1, 1.0 + sub / 100)

    monkeypatch.setattr(R, "query_local", others_first)
    got = r.query(q, 5)[0]
    assert got.indices[:2].tolist() == [31, 30] or got.indices[:2].tolist() == [30, 31]
    assert got.distances[0] <= got.distances[1]
    r.config = QueryConfig(clear_match=0.0)  # without clear matches: the diffusion's order
    assert set(r.query(q, 5)[0].indices[:2].tolist()).isdisjoint({30, 31})
