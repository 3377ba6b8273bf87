"""benchmark.run_benchmark end to end on the bundled sample: the JSON, the Markdown tables and the figures agree."""

from __future__ import annotations

import json
import re
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from template_descriptor import TemplateDescriptor
from template_descriptor.benchmark import PAPER_TABLE1, PAPER_TABLE2, TABLE2_TEMPLATES, run_benchmark
from template_descriptor.datasets import Dataset
from template_descriptor.retrieval import STAT_NAMES, distance_matrix, retrieval_stats

#: The first 8 sample models: 4 classes of 2 (the sample's names sort as 1, 2, 21, 22, ...).
LIMIT = 8
#: Fewer Shepard samples than the benchmark's 20,000 keep the run short; the pipeline is the same.
SHEPARD_SAMPLES = 2_000


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> dict:
    base = tmp_path_factory.mktemp("benchmark")
    params = TemplateDescriptor(samples=SHEPARD_SAMPLES, n_jobs=1, verbose=False)
    kw = dict(data=Dataset.sample().root, estimator=params, peers=True, cache_dir=base / "cache", limit=LIMIT)
    first = run_benchmark(out=base / "out", **kw)
    again = run_benchmark(out=base / "again", **kw)  # every descriptor from the cache
    return {"out": base / "out", "again": base / "again", "cache": base / "cache", "result": first,
            "rerun": again, "json": json.loads((base / "out" / "benchmark.json").read_text())}


def _rows(result: dict):
    for table in ("table1", "table2", "peers"):
        for name, row in result[table].items():
            yield table, name, row


def test_json_has_every_row_with_five_percentages(run):
    js = run["json"]
    assert list(js["table1"]) == list(PAPER_TABLE1)
    assert list(js["table2"]) == [*TABLE2_TEMPLATES, "combined"] == list(PAPER_TABLE2)
    assert list(js["peers"]) == ["shape-dna", "d2", "views", "shape-dna (raw λ·A)", "d2 (L2)"]
    for table, name, row in _rows(js):
        assert list(row) == list(STAT_NAMES), (table, name)
        assert all(0.0 <= v <= 100.0 for v in row.values()), (table, name, row)
    ds = Dataset.sample().subset(range(LIMIT))
    assert js["meta"]["models"] == LIMIT and js["meta"]["classes"] == len(ds.classes)
    assert js["meta"]["shepard_samples"] == SHEPARD_SAMPLES
    assert js["meta"]["tolerance"] == TemplateDescriptor().tolerance
    # the written file is the returned result, statistics rounded to 3 decimals
    for table, name, row in _rows(run["result"]):
        np.testing.assert_allclose([js[table][name][s] for s in STAT_NAMES], [row[s] for s in STAT_NAMES],
                                   atol=5e-4 + 1e-12)


def test_statistics_are_those_of_the_descriptors(run):
    """Table 1's mean-value row is the retrieval statistics of the default sphere / mean-value descriptors, and
    Table 2's sphere row is the same descriptor."""
    ds = Dataset.sample().subset(range(LIMIT))
    X = TemplateDescriptor(verbose=False).describe_batch(ds.paths, on_error="raise").descriptors
    s = retrieval_stats(distance_matrix(X), list(ds.labels))
    row = run["result"]["table1"]["mean-value"]
    np.testing.assert_allclose([row[k] for k in STAT_NAMES], [s[k] for k in STAT_NAMES], rtol=1e-12)
    assert run["result"]["table2"]["sphere"] == row
    # the classes of figure 2 are the dataset's
    assert set(run["result"]["per_class_adr"]["combined"]) == set(ds.classes)


def test_rerun_from_cache_gives_the_same_numbers(run):
    first, again = run["result"], run["rerun"]
    assert again["meta"]["cached_rows"] == LIMIT
    for key in ("table1", "table2", "peers", "leave_one_template_out", "per_class_adr"):
        assert again[key] == first[key], key


def _md_rows(text: str) -> dict[str, dict[str, list[str]]]:
    """Markdown tables under '### title' headings: title -> row name -> cells."""
    tables: dict[str, dict[str, list[str]]] = {}
    title = None
    for line in text.splitlines():
        if line.startswith("### "):
            title = line[4:]
            tables[title] = {}
        elif title and line.startswith("| ") and not line.startswith("|---"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            tables[title][cells[0]] = cells[1:]
    return tables


def _num(cell: str) -> float:
    return float(cell.replace("**!**", "").strip())


def test_tables_md_numbers_match_the_json(run):
    js = run["json"]
    md = _md_rows((run["out"] / "tables.md").read_text())
    sections = {"table1": ("Table 1", PAPER_TABLE1), "table2": ("Table 2", PAPER_TABLE2), "peers": ("Peers", {})}
    assert js["meta"]["paper_data"] is False  # 8 models: the paper's figures do not apply, and are not shown
    for table, (prefix, paper) in sections.items():
        paper = paper if js["meta"]["paper_data"] else {}
        (title,) = [t for t in md if t.startswith(prefix)]
        rows = md[title]
        assert [r for r in rows if r not in ("mapping", "template", "descriptor")] == list(js[table])
        for name, row in js[table].items():
            cells = rows[name]
            assert len(cells) == 3 * len(STAT_NAMES), (table, name, cells)
            for k, stat in enumerate(STAT_NAMES):
                ours, theirs, delta = cells[3 * k: 3 * k + 3]
                assert _num(ours) == pytest.approx(row[stat], abs=0.05 + 1e-9), (table, name, stat)
                if name in paper:
                    assert _num(theirs) == paper[name][stat]
                    assert _num(delta) == pytest.approx(row[stat] - paper[name][stat], abs=0.05 + 1e-9)
                    assert ("**!**" in delta) == (abs(row[stat] - paper[name][stat]) > 5)
                else:
                    assert theirs == delta == "–"
    (loo,) = [t for t in md if t.startswith("Combination without")]
    for name, row in js["leave_one_template_out"].items():
        assert [_num(c) for c in md[loo][name]] == pytest.approx([row[s] for s in STAT_NAMES], abs=0.05 + 1e-9)
    text = (run["out"] / "tables.md").read_text()
    assert re.search(rf"\b{LIMIT} models in {js['meta']['classes']} classes", text)


@pytest.mark.parametrize("name", ["figure2.png", "precision_recall.png"])
def test_figures_are_real_pictures(run, name):
    path = run["out"] / name
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
    img = mpimg.imread(path)[..., :3]
    assert img.shape[0] > 200 and img.shape[1] > 300
    assert (img < 0.9).any(axis=-1).mean() > 0.02, "the figure is (almost) blank"
    rgb = (img * 255).astype(np.uint32)
    assert np.unique(rgb[..., 0] << 16 | rgb[..., 1] << 8 | rgb[..., 2]).size > 20, "too few colours for a plot"
    assert Path(run["again"] / name).is_file()


def test_table3_is_what_the_index_query_returns(run):
    """Table 3's hybrid rows are leave-one-out through ShapeIndex.query: the same NN, FT, ST, DCG as querying an
    index of the same models with each model's own file (itself dropped from its hits)."""
    from template_descriptor.index import ShapeIndex

    paths = Dataset.sample().paths[:LIMIT]
    labels = list(Dataset.sample().labels)[:LIMIT]
    idx = ShapeIndex.build(paths, verbose=False, cache_dir=run["cache"])  # the defaults: the hybrid
    n = len(idx)
    for rerank, row in ((False, "hybrid"), (True, "hybrid+rerank")):
        hits = idx.query_many([str(p) for p in paths], k=n, rerank=rerank)
        R = np.zeros((n, n))
        for q, hs in enumerate(hits):
            assert hs[0].index == q  # each model first in its own hits
            R[q, [h.index for h in hs[1:]]] = np.arange(1, n)
        got = retrieval_stats(R, labels)
        want = run["json"]["table3"]["rows"][row]
        for stat in ("NN", "FT", "ST", "DCG"):
            assert got[stat] == pytest.approx(want[stat], abs=0.051), (row, stat)


def test_paper_columns_give_the_difference_and_flag_large_ones():
    from template_descriptor.benchmark import _table

    ours = {"mean-value": {**PAPER_TABLE1["mean-value"], "NN": PAPER_TABLE1["mean-value"]["NN"] + 6.0}}
    (row,) = [ln for ln in _table(ours, PAPER_TABLE1, "Table 1", "mapping") if ln.startswith("| mean-value")]
    cells = [c.strip() for c in row.strip("|").split("|")][1:]
    assert cells[:3] == [f"{ours['mean-value']['NN']:.1f}", f"{PAPER_TABLE1['mean-value']['NN']:.1f}", "+6.0 **!**"]
    assert cells[3:6] == [f"{PAPER_TABLE1['mean-value']['FT']:.1f}"] * 2 + ["+0.0"]
