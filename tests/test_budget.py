"""The face budget (template_descriptor.budget): a mesh above it is decimated before repair, and says so; one within
it is untouched."""

from __future__ import annotations

import numpy as np
import pytest

from template_descriptor import TemplateDescriptor, budget
from template_descriptor.mesh import Mesh, icosphere, is_closed_manifold
from template_descriptor.pipeline import describe_model
from template_descriptor.repair import RepairReport


def _shape(level: int = 4) -> Mesh:
    """A closed, lopsided blob (no symmetry for the normalization to trip on): 20·4^level faces."""
    S = icosphere(level)
    V = S.vertices * np.array([1.0, 0.6, 0.35])
    V = V + 0.15 * V[:, [0]] ** 2 * np.array([0.0, 1.0, 0.5]) + 0.1 * np.sin(3 * V[:, [1]])
    return Mesh(V, S.faces, "blob")


@pytest.fixture(scope="module")
def estimator():
    return TemplateDescriptor(templates=("sphere",), families=("template", "shape-dna", "d2"))


def test_above_budget_is_decimated_and_recorded(monkeypatch, estimator):
    M = _shape()  # 5,120 faces
    full, _ = describe_model(M, estimator.blocks())
    monkeypatch.setattr(budget, "FACE_BUDGET", 1_500)
    D, n = budget.within_budget(M)
    assert n == M.n_faces and D.n_faces <= 1_500 and is_closed_manifold(D.faces)
    small, rep = describe_model(M, estimator.blocks())
    assert rep.decimated_from == M.n_faces and rep.faces_before == D.n_faces and rep.changed
    assert f"decimated from {M.n_faces} faces to {D.n_faces}" in rep.summary()
    assert RepairReport.from_dict(rep.to_dict()).decimated_from == M.n_faces  # kept in the JSON record
    for a, b in zip(full, small):  # each family's block moves little
        assert not np.array_equal(a, b)
        assert np.linalg.norm(a - b) < 0.05 * np.linalg.norm(a)


def test_within_budget_is_untouched(monkeypatch, estimator):
    M = _shape(3)
    assert budget.within_budget(M) == (M, 0)
    assert budget.within_budget(M, M.n_faces) == (M, 0)  # at the budget: still untouched
    before, rep = describe_model(M, estimator.blocks())
    monkeypatch.setattr(budget, "FACE_BUDGET", 10**9)
    after, _ = describe_model(M, estimator.blocks())
    assert rep.decimated_from == 0 and "decimated" not in rep.summary()
    assert all(np.array_equal(a, b) for a, b in zip(before, after))  # bit-identical


def test_locality_order_is_the_same_mesh_in_another_order():
    """The reordering before the edge collapse permutes vertices and faces and changes nothing else: the same
    triangles (as vertex triples, each with its winding), vertices in Z-curve order (so their Morton codes
    ascend), faces by smallest vertex index."""
    M = _shape(3)
    rng = np.random.default_rng(0)
    p = rng.permutation(M.n_vertices)
    V, F = M.vertices[p], np.argsort(p)[M.faces][rng.permutation(M.n_faces)]
    V2, F2 = budget.locality_order(V, F)
    assert V2.shape == V.shape and F2.shape == F.shape

    o, o2 = np.lexsort(V.T[::-1]), np.lexsort(V2.T[::-1])  # the vertices are distinct: match them by position
    np.testing.assert_array_equal(V[o], V2[o2])
    back = np.empty(len(V), np.int64)
    back[o2] = o  # V2[i] == V[back[i]]

    def rotated(F):  # each face turned to start at its smallest index (the winding kept), rows sorted
        r = np.argmin(F, axis=1)[:, None]
        F = np.take_along_axis(F, (r + np.arange(3)) % 3, axis=1)
        return F[np.lexsort(F.T[::-1])]

    np.testing.assert_array_equal(rotated(F), rotated(back[F2]))  # the same faces, wound the same way
    assert np.all(np.diff(F2.min(axis=1)) >= 0)
    q = ((V2 - V2.min(0)) * ((2**21 - 1) / np.ptp(V2, axis=0).max())).astype(np.uint64)
    code = sum(budget._spread_bits(q[:, d]) << np.uint64(d) for d in range(3))
    assert np.all(np.diff(code.astype(np.float64)) >= 0)
    bits = np.random.default_rng(1).integers(0, 2**21, 500).astype(np.uint64)
    slow = sum(((bits >> np.uint64(b)) & np.uint64(1)) << np.uint64(3 * b) for b in range(21))
    np.testing.assert_array_equal(budget._spread_bits(bits), slow)  # bit i goes to bit 3i
