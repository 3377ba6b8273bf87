"""Templates chosen for a collection: the greedy criteria on known cases, the library function and the command."""

from __future__ import annotations

import json

import numpy as np
import pytest

from template_descriptor import TemplateDescriptor
from template_descriptor.cli import main
from template_descriptor.datasets import Dataset
from template_descriptor.errors import ParameterError
from template_descriptor.repair import closed_defects
from template_descriptor.retrieval import distance_matrix, retrieval_stats
from template_descriptor.template import Template
from template_descriptor.template_select import greedy_first_tier, greedy_medoids, select_templates


def test_greedy_medoids_covers_the_clusters_and_respects_bans():
    x = np.array([0.0, 0.1, 0.2, 5.0, 5.1, 9.0])
    D = np.abs(np.subtract.outer(x, x))
    meds, costs = greedy_medoids(D, 3)
    assert meds[0] == 3  # 5.0 is the 1-medoid (mean distance 3.7 / 6)
    assert sorted(meds) == [1, 3, 5]  # one per cluster
    assert costs[0] == pytest.approx(D[:, 3].mean()) and costs == sorted(costs, reverse=True)
    assert costs[-1] == pytest.approx((0.1 + 0.1 + 0.1) / 6)
    assert 3 not in greedy_medoids(D, 3, banned=[3])[0]
    assert len(greedy_medoids(D, 10)[0]) == 6  # never more medoids than rows


def test_greedy_first_tier_takes_the_separating_block_first():
    labels = ["a"] * 4 + ["b"] * 4
    rng = np.random.default_rng(0)
    noise = rng.normal(size=(8, 3))
    good = np.r_[np.zeros(4), np.ones(4)][:, None] * 10 + 0.01 * rng.normal(size=(8, 1))
    blocks = [noise, good, rng.normal(size=(8, 2))]
    sq = [distance_matrix(B) ** 2 for B in blocks]
    order, ft = greedy_first_tier(sq, labels, 2)
    assert order[0] == 1 and ft[0] == pytest.approx(100.0)
    # the value reported is the FT of the concatenation, as retrieval_stats computes it
    both = np.hstack([blocks[order[0]], blocks[order[1]]])
    assert ft[1] == pytest.approx(retrieval_stats(distance_matrix(both), labels)["FT"])


def test_select_rejects_bad_arguments():
    paths = Dataset.sample().paths[:4]
    with pytest.raises(ParameterError, match="at least 1"):
        select_templates(paths, 0)
    with pytest.raises(ParameterError, match="labels for"):
        select_templates(paths, 1, ["a", "b"])


@pytest.fixture(scope="module")
def collection():
    ds = Dataset.sample()
    rows = list(range(8))  # four classes, two models each
    return [ds.paths[i] for i in rows], [ds.labels[i] for i in rows]


def test_unsupervised_selection_writes_templates_with_records(collection, tmp_path):
    paths, _ = collection
    sel = select_templates(paths, 2, verbose=False, cache_dir=tmp_path / "cache")
    assert sel.criterion == "coverage" and len(sel.templates) == 2
    assert sel.values[1] <= sel.values[0]  # coverage only improves
    sources = {i["selection"]["source_index"] for i in sel.infos}
    assert len(sources) == 2
    for T, M, info in zip(sel.templates, sel.meshes, sel.infos):
        assert closed_defects(M.faces) == [] and 400 <= M.n_vertices <= 600
        assert info["selection"]["order"] == sel.infos.index(info) + 1 and info["selection"]["source_class"] is None
        assert T.name == info["name"]
    sel.save(tmp_path / "out")
    summary = json.loads((tmp_path / "out" / "selection.json").read_text())
    assert [t["order"] for t in summary["templates"]] == [1, 2] and summary["criterion"] == "coverage"
    T0 = Template.load(str(tmp_path / "out" / f"{sel.infos[0]['name']}.off"))
    np.testing.assert_allclose(T0.mesh.vertices, sel.meshes[0].vertices, atol=1e-9)


def test_supervised_selection_reports_the_first_tier_it_reaches(collection, tmp_path):
    paths, labels = collection
    sel = select_templates(paths, 2, labels, candidates_per_class=1, verbose=False, cache_dir=tmp_path / "cache")
    assert sel.criterion == "first-tier"
    assert all(i["selection"]["source_class"] in set(labels) for i in sel.infos)
    # the reported value is the leave-one-out FT of the chosen templates' descriptor on the collection
    X = TemplateDescriptor(templates=sel.templates, verbose=False).describe_batch(paths).descriptors
    assert sel.values[-1] == pytest.approx(retrieval_stats(distance_matrix(X), labels)["FT"], abs=1e-9)


def test_template_select_command(tmp_path, capsys):
    data = tmp_path / "data"
    data.mkdir()
    for p in Dataset.sample().paths[:6]:
        (data / p.name).write_bytes(p.read_bytes())
    out = tmp_path / "sel"
    assert main(["template", "select", str(data), "--k", "2", "--out", str(out), "--quiet", "--no-cache"]) == 0
    summary = json.loads((out / "selection.json").read_text())
    assert len(summary["templates"]) == 2
    for t in summary["templates"]:
        assert (out / f"{t['name']}.off").is_file() and (out / f"{t['name']}.basis.npz").is_file()
    assert "coverage" in capsys.readouterr().out
