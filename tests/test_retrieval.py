"""Tests of template_descriptor.retrieval against hand-computed cases and a plain reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from template_descriptor.retrieval import (
    RECALL_LEVELS,
    STAT_NAMES,
    distance_matrix,
    precision_recall,
    query_stats,
    ranked_lists,
    retrieval_stats,
)

# Five models, classes a a a b b, with ties in every row.
#        0  1  2  3  4
D5 = np.array(
    [
        [0, 1, 2, 1, 3],
        [1, 0, 2, 2, 1],
        [2, 2, 0, 1, 1],
        [1, 2, 1, 0, 2],
        [3, 1, 1, 2, 0],
    ],
    dtype=float,
)
LAB5 = ["a", "a", "a", "b", "b"]
L3 = 1.0 / math.log2(3)  # discount of rank 3

# Worked by hand (stable ties, query removed):
#  q0 (a, C=2): others 1,2,3,4 at 1,2,1,3 -> 1,3,2,4 ; rel 1 0 1 0
#  q1 (a, C=2): others 0,2,3,4 at 1,2,2,1 -> 0,4,2,3 ; rel 1 0 1 0
#  q2 (a, C=2): others 0,1,3,4 at 2,2,1,1 -> 3,4,0,1 ; rel 0 0 1 1
#  q3 (b, C=1): others 0,1,2,4 at 1,2,1,2 -> 0,2,1,4 ; rel 0 0 0 1
#  q4 (b, C=1): others 0,1,2,3 at 3,1,1,2 -> 1,2,3,0 ; rel 0 0 1 0
ORDER5 = [[1, 3, 2, 4], [0, 4, 2, 3], [3, 4, 0, 1], [0, 2, 1, 4], [1, 2, 3, 0]]
NN5 = [1, 1, 0, 0, 0]
FT5 = [0.5, 0.5, 0, 0, 0]  # relevant in first C, over C
ST5 = [1, 1, 1, 0, 0]  # relevant in first 2C, over C
DCG5 = [(1 + L3) / 2, (1 + L3) / 2, (L3 + 0.5) / 2, 0.5 / 1, L3 / 1]  # ideal: 1 + 1 (C=2), 1 (C=1)
ADR5 = [(1 / 1 + 1 / 2) / 2, (1 / 1 + 1 / 2) / 2, 0.0, 0.0, 0.0]


def test_distance_matrix_exact_and_symmetric():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(30, 7)) * 1e3 + 1e6  # large offset: the Gram trick would lose digits
    D = distance_matrix(X)
    assert D.shape == (30, 30) and D.dtype == np.float64
    assert np.all(np.diag(D) == 0.0)
    assert np.array_equal(D, D.T)
    ref = np.sqrt(((X[:, None, :] - X[None, :, :]) ** 2).sum(-1))
    np.testing.assert_allclose(D, ref, rtol=1e-12)
    Y = rng.normal(size=(4, 7))
    np.testing.assert_allclose(distance_matrix(X, Y), np.sqrt(((X[:, None] - Y[None]) ** 2).sum(-1)), rtol=1e-12)
    assert distance_matrix([[0.0, 0.0], [3.0, 4.0]])[0, 1] == 5.0


def test_distance_matrix_errors():
    with pytest.raises(ValueError, match="NaN"):
        distance_matrix([[0.0, np.nan], [1.0, 2.0]])
    with pytest.raises(ValueError, match="dimensional"):
        distance_matrix(np.zeros((3, 2)), np.zeros((3, 4)))


def test_ranked_lists_stable_ties_and_query_removed():
    assert ranked_lists(D5).tolist() == ORDER5
    # a duplicate at distance 0 before the query does not displace it
    D = np.array([[0, 0, 1], [0, 0, 1], [1, 1, 0]], float)
    assert ranked_lists(D).tolist() == [[1, 2], [0, 2], [0, 1]]


def test_query_stats_hand_computed():
    q = query_stats(D5, LAB5)
    for key, expected in zip(STAT_NAMES, (NN5, FT5, ST5, DCG5, ADR5)):
        np.testing.assert_allclose(q[key], expected, rtol=0, atol=1e-12, err_msg=key)
    assert q["C"].tolist() == [2, 2, 2, 1, 1]


def test_retrieval_stats_hand_computed():
    s = retrieval_stats(D5, LAB5, per_class=True)
    assert s["NN"] == pytest.approx(40.0)
    assert s["FT"] == pytest.approx(20.0)
    assert s["ST"] == pytest.approx(60.0)
    assert s["DCG"] == pytest.approx(100 * (0.35 + 0.5 * L3))  # = 66.5465
    assert s["DCG"] == pytest.approx(66.5465, abs=1e-4)
    assert s["ADR"] == pytest.approx(30.0)
    pa, pb = s["per_class"]["a"], s["per_class"]["b"]
    assert list(s["per_class"]) == ["a", "b"]
    assert pa["NN"] == pytest.approx(200 / 3) and pa["FT"] == pytest.approx(100 / 3)
    assert pa["ST"] == pytest.approx(100.0) and pa["ADR"] == pytest.approx(50.0)
    assert pa["DCG"] == pytest.approx(100 * (1.25 + 1.5 * L3) / 3)
    assert pb["NN"] == 0 and pb["FT"] == 0 and pb["ST"] == 0 and pb["ADR"] == 0
    assert pb["DCG"] == pytest.approx(100 * (0.5 + L3) / 2)


def test_ties_follow_database_order():
    # All four models are equidistant: each query's list is the others in database order.
    D = 1.0 - np.eye(4)
    assert retrieval_stats(D, list("aabb"))["NN"] == pytest.approx(50.0)  # q0 -> 1 hit, q1 -> 0 hit, q2, q3 -> 0 miss
    assert retrieval_stats(D, list("abab"))["NN"] == pytest.approx(25.0)  # only q2 -> 0 hits
    assert retrieval_stats(D, list("aabb"))["FT"] == pytest.approx(50.0)


def test_labels_strings_or_ints_and_numpy():
    s_str = retrieval_stats(D5, LAB5)
    s_int = retrieval_stats(D5, np.array([7, 7, 7, 3, 3]))
    assert s_str == s_int
    pc = retrieval_stats(D5, np.array([7, 7, 7, 3, 3]), per_class=True)["per_class"]
    assert list(pc) == [7, 3]


def test_perfect_retrieval_is_100():
    rng = np.random.default_rng(0)
    labels = np.repeat(np.arange(4), [3, 5, 2, 6])
    X = labels[:, None] * 100.0 + rng.normal(size=(labels.size, 3))
    D = distance_matrix(X)
    s = retrieval_stats(D, labels, per_class=True)
    for k in STAT_NAMES:
        assert s[k] == pytest.approx(100.0)
        for row in s["per_class"].values():
            assert row[k] == pytest.approx(100.0)
    r, p = precision_recall(D, labels)
    np.testing.assert_allclose(r, RECALL_LEVELS)
    np.testing.assert_allclose(p, 1.0)


def test_worst_retrieval_dcg_and_ft():
    # Two classes of two; every query ranks the other class first.
    D = np.array([[0, 2, 1, 1], [2, 0, 1, 1], [1, 1, 0, 2], [1, 1, 2, 0]], float)
    s = retrieval_stats(D, list("aabb"))
    assert s["NN"] == 0 and s["FT"] == 0 and s["ADR"] == 0
    assert s["ST"] == 0  # 2C = 2 first: both of the other class
    assert s["DCG"] == pytest.approx(100 / math.log2(3))  # relevant at rank 3, ideal 1


def test_single_member_class_excluded_with_warning():
    labels = ["a", "a", "a", "b", "c"]  # c is alone; b is alone
    with pytest.warns(RuntimeWarning, match="single-member"):
        s = retrieval_stats(D5, labels, per_class=True)
    # Only queries 0, 1, 2 count (classes b and c have no other member).
    assert s["NN"] == pytest.approx(100 * 2 / 3)
    assert s["ADR"] == pytest.approx(50.0)
    assert math.isnan(s["per_class"]["c"]["NN"]) and math.isnan(s["per_class"]["b"]["ADR"])
    q = query_stats(D5, labels)
    assert np.isnan(q["FT"][3]) and np.isnan(q["FT"][4])
    with pytest.raises(ValueError, match="single member"):
        with pytest.warns(RuntimeWarning):
            retrieval_stats(D5, list("abcde"))


def test_input_errors():
    with pytest.raises(ValueError, match="square"):
        retrieval_stats(np.zeros((3, 4)), [0, 0, 1])
    with pytest.raises(ValueError, match="labels"):
        retrieval_stats(np.zeros((3, 3)), [0, 0])
    with pytest.raises(ValueError, match="NaN"):
        retrieval_stats(np.full((3, 3), np.nan), [0, 0, 1])
    with pytest.raises(ValueError, match="recall levels"):
        precision_recall(D5, LAB5, levels=[0.0, 0.5])


def test_precision_recall_hand_computed():
    # Relevant ranks per query: q0, q1: 1, 3 ; q2: 3, 4 ; q3: 4 ; q4: 3.
    # Interpolated precision at r = 0.5 (j = 1) and r = 1 (j = C):
    #   q0, q1: max(1, 2/3) = 1 , 2/3 ; q2: max(1/3, 1/2) = 1/2 , 1/2 ; q3: 1/4 , 1/4 ; q4: 1/3 , 1/3
    r, p = precision_recall(D5, LAB5, levels=[0.5, 1.0])
    assert r.tolist() == [0.5, 1.0]
    np.testing.assert_allclose(p, [(1 + 1 + 0.5 + 0.25 + 1 / 3) / 5, (2 / 3 + 2 / 3 + 0.5 + 0.25 + 1 / 3) / 5])
    r, p = precision_recall(D5, LAB5)
    assert r.shape == p.shape == (20,)
    assert np.all(np.diff(p) <= 1e-15)  # interpolated curves do not increase
    np.testing.assert_allclose(p[:10], p[0])  # j = 1 for all r <= 0.5 here (C <= 2)


def _reference_stats(D, labels):
    """Plain per-query loop written straight from the definitions in issue 4."""
    labels = list(labels)
    n = len(labels)
    rows = []
    for q in range(n):
        others = [j for j in range(n) if j != q]
        ranked = sorted(others, key=lambda j: (D[q, j], j))
        rel = [1 if labels[j] == labels[q] else 0 for j in ranked]
        C = labels.count(labels[q]) - 1
        if C == 0:
            continue
        nn = rel[0]
        ft = sum(rel[:C]) / C
        st = sum(rel[: 2 * C]) / C
        dcg = rel[0] + sum(rel[i - 1] / math.log2(i) for i in range(2, len(rel) + 1))
        ideal = 1 + sum(1 / math.log2(i) for i in range(2, C + 1))
        adr = sum(sum(rel[:i]) / i for i in range(1, C + 1)) / C
        rows.append((nn, ft, st, dcg / ideal, adr))
    return dict(zip(STAT_NAMES, (100 * np.mean(col) for col in zip(*rows))))


def test_matches_plain_reference_on_random_data_with_ties():
    rng = np.random.default_rng(3)
    n = 40
    labels = rng.integers(0, 6, size=n)
    X = rng.integers(0, 4, size=(n, 2)).astype(float)  # integer grid: many ties
    D = distance_matrix(X)
    got = retrieval_stats(D, labels)
    ref = _reference_stats(D, labels)
    for k in STAT_NAMES:
        assert got[k] == pytest.approx(ref[k], abs=1e-10), k
