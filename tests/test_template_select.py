"""Templates chosen for a collection: the greedy criteria on known cases, the library function and the command."""

from __future__ import annotations

import json
from pathlib import Path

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
    x = np.array([0.0, 0.1, 0.2, 5.0, 5.1, 5.2, 9.0])  # three clusters; 5.0 is the unique 1-median
    D = np.abs(np.subtract.outer(x, x))
    meds, costs = greedy_medoids(D, 3)
    assert meds == [3, 1, 6]  # the 1-median, then the middle of the left cluster, then the lone 9.0
    assert costs == pytest.approx([19.0 / 7, (0.1 + 0.1 + 0.1 + 0.2 + 4.0) / 7, (0.1 + 0.1 + 0.1 + 0.2) / 7])
    # greedy keeps its first choice: BUILD alone, not PAM's swaps (5.1 would serve its cluster better)
    meds_b, costs_b = greedy_medoids(D, 3, banned=[3])
    assert meds_b == [4, 1, 6] and costs_b[-1] == pytest.approx(0.4 / 7)
    assert len(greedy_medoids(D, 10)[0]) == 7  # never more medoids than rows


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
    # the recorded values are the mean peer distance to the nearest template, recomputed here
    from template_descriptor.template_select import EMBEDDING_FAMILIES, peer_distances
    peers = TemplateDescriptor(families=EMBEDDING_FAMILIES, verbose=False).describe_batch(
        paths, cache_dir=tmp_path / "cache")
    D = peer_distances({f: peers.family(f) for f in EMBEDDING_FAMILIES})
    src = [i["selection"]["source_index"] for i in sel.infos]
    assert sel.values[0] == pytest.approx(D[:, src[0]].mean(), rel=1e-9)
    assert sel.values[1] == pytest.approx(D[:, src].min(axis=1).mean(), rel=1e-9)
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


def test_a_model_that_cannot_be_made_a_template_is_skipped(collection, tmp_path, monkeypatch):
    """The first medoid's decimation fails: it is recorded in ``skipped`` and the next best takes its place."""
    import template_descriptor.template_make as tm
    from template_descriptor.errors import TemplateError

    paths, _ = collection
    first = select_templates(paths, 1, verbose=False, cache_dir=tmp_path / "cache").infos[0]["source"]
    real = tm.make_template

    def failing(path, *a, **kw):
        if Path(path).name == first:
            raise TemplateError("decimation failed (a test)")
        return real(path, *a, **kw)

    monkeypatch.setattr(tm, "make_template", failing)
    sel = select_templates(paths, 2, verbose=False, cache_dir=tmp_path / "cache")
    assert [s[0] for s in sel.skipped] == [Path(first).stem]
    assert len(sel.templates) == 2 and first not in [i["source"] for i in sel.infos]
    assert [i["selection"]["order"] for i in sel.infos] == [1, 2]
    # no model can be made a template: the error says why (the first reasons) and what to do
    monkeypatch.setattr(tm, "make_template", lambda *a, **kw: (_ for _ in ()).throw(TemplateError("no way")))
    with pytest.raises(ParameterError, match="no way.*make templates by hand"):
        select_templates(paths, 1, verbose=False, cache_dir=tmp_path / "cache")


def test_template_select_command_with_classes(tmp_path, capsys):
    """--classes makes the selection supervised; each template's record names its source's class."""
    from template_descriptor.datasets import write_cla

    ds = Dataset.sample()
    data = tmp_path / "data"
    data.mkdir()
    for p in ds.paths[:4]:
        (data / p.name).write_bytes(p.read_bytes())
    classes = {p.stem: c for p, c in zip(ds.paths[:4], ds.labels[:4])}
    cla = write_cla(tmp_path / "four.cla", classes)
    out = tmp_path / "sel"
    assert main(["template", "select", str(data), "--k", "2", "--classes", str(cla), "--candidates-per-class", "1",
                 "--out", str(out), "--quiet", "--no-cache"]) == 0
    summary = json.loads((out / "selection.json").read_text())
    assert summary["criterion"] == "first-tier" and len(summary["templates"]) == 2
    assert "first-tier" in capsys.readouterr().out
    sources = [json.loads((out / f"{t['name']}.json").read_text()) for t in summary["templates"]]
    assert all(s["selection"]["source_class"] == classes[Path(s["source"]).stem] for s in sources)
