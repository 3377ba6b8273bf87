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
