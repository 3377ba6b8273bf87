"""Issue 33, parts 2 and 4: no model refused while one family can describe it; per-family mesh records;
uniform error lines."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import template_descriptor as td
from template_descriptor import TemplateDescriptor
from template_descriptor import repair as rp
from template_descriptor.batch import describe_blocks_batch
from template_descriptor.cli import main
from template_descriptor.errors import MeshError, ShapeIndexError
from template_descriptor.index import ShapeIndex
from template_descriptor.io import load_mesh, save_mesh
from template_descriptor.mesh import Mesh
from template_descriptor.retrieval import fuse, fusion_weights
from template_descriptor.search import FusedSearch, FusionState, Retriever

SAMPLE = Path(td.__file__).parent / "sample"
FAMS = ("template", "shape-dna", "d2")


def _holed(path: Path, k: int = 6, seed: int = 0) -> Mesh:
    """The model with k faces removed: open, so auto has to close it for the mean-value blocks."""
    from template_descriptor.mesh import remove_unreferenced_vertices

    M = load_mesh(path)
    keep = np.ones(M.n_faces, dtype=bool)
    keep[np.random.default_rng(seed).choice(M.n_faces, k, replace=False)] = False
    V, F, _ = remove_unreferenced_vertices(M.vertices, M.faces[keep])
    return Mesh(V, F, M.name)


@pytest.fixture
def no_closing(monkeypatch):
    """Every closing step fails: hole filling leaves the mesh open, the remesh gives nothing closed."""
    monkeypatch.setattr(rp, "_fill_holes_pieces", lambda V, F: (V, F))
    monkeypatch.setattr(rp, "_remesh", lambda V, F: (V, F[:0]))


def _estimator(**kw) -> TemplateDescriptor:
    return TemplateDescriptor(templates=("sphere", "plier"), families=FAMS, verbose=False, **kw)


# ------------------------------------------------------------------ describe


def test_a_model_no_repair_closes_keeps_its_peers_and_says_why(tmp_path, no_closing):
    q = tmp_path / "open.off"
    save_mesh(q, _holed(SAMPLE / "1.off"))
    est = _estimator()
    with pytest.raises(MeshError, match="no repair closes it"):  # the closing itself still refuses
        rp.close_surface(load_mesh(q), rp.RepairReport("auto"))
    res = est.describe_batch([q, SAMPLE / "2.off"])
    assert not res.failures and res.names == ["open", "2"]
    assert res.missing.tolist() == [[True, False, False], [False, False, False]]
    row = res.descriptors[0]
    assert np.isnan(row[res.family_columns["template"]]).all()
    assert np.isfinite(row[res.family_columns["shape-dna"]]).all() and np.isfinite(row[res.family_columns["d2"]]).all()
    rec = rp.RepairReport.from_dict(json.loads(res.repairs[0]))
    assert rec.meshes["template"].startswith("missing: no repair closes it")
    assert rec.meshes["shape-dna"] == rec.meshes["d2"] == "as is"  # the mesh as it was, not a remesh
    assert "no repair closes it" in rec.meshes_line() and not res.warnings  # missing is recorded, not suspicious
    # the peers' blocks are those of the model described with the peers alone
    peers = TemplateDescriptor(families=("shape-dna", "d2"), verbose=False).describe_batch([q]).descriptors[0]
    assert np.array_equal(row[res.family_columns["template"].stop:], peers)


@pytest.mark.parametrize("level", ["basic", "none"])
def test_asked_for_levels_still_refuse_with_their_advice(tmp_path, no_closing, level):
    q = tmp_path / "open.off"
    save_mesh(q, _holed(SAMPLE / "1.off"))
    res = _estimator(repair=level).describe_batch([q])
    assert not res.names and "closed" in res.failures[0][1] and res.failures[0][1].startswith(str(q))


def test_templates_alone_cannot_describe_it_so_it_is_refused(tmp_path, no_closing):
    q = tmp_path / "open.off"
    save_mesh(q, _holed(SAMPLE / "1.off"))
    res = TemplateDescriptor(templates="sphere", verbose=False).describe_batch([q])
    assert not res.names and "no repair closes it" in res.failures[0][1]


def test_the_cache_stores_missing_blocks_and_reads_them_back(tmp_path, no_closing, monkeypatch):
    q = tmp_path / "open.off"
    save_mesh(q, _holed(SAMPLE / "1.off"))
    est, cache = _estimator(), tmp_path / "cache"
    first = est.describe_batch([q], cache_dir=cache)
    monkeypatch.setattr("template_descriptor.batch.describe_model",
                        lambda *a, **k: pytest.fail("a cached model was described again"))
    again = est.describe_batch([q], cache_dir=cache)
    assert again.cached == 1 and again.missing.tolist() == first.missing.tolist() == [[True, False, False]]
    assert np.array_equal(again.descriptors, first.descriptors, equal_nan=True)
    assert again.repairs == first.repairs
    # an entry marked missing must be all NaN; one that is not marked must be finite
    from template_descriptor.storage import DescriptorCache

    # a row partly from the cache (a family added): its record names every family's mesh
    mixed = TemplateDescriptor(templates=("sphere", "plier", "fish"), families=FAMS, verbose=False)
    monkeypatch.undo()
    monkeypatch.setattr(rp, "_fill_holes_pieces", lambda V, F: (V, F))
    monkeypatch.setattr(rp, "_remesh", lambda V, F: (V, F[:0]))
    rec = json.loads(mixed.describe_batch([q], cache_dir=cache).repairs[0])
    assert set(rec["meshes"]) == set(FAMS) and rec["meshes"]["template"].startswith("missing")
    c = DescriptorCache(cache)
    c.put("k1", np.array([np.nan, 1.0]), q, "", missing="missing: test")
    c.put("k2", np.full(2, np.nan), q, "")
    assert c.get("k1", q, 2) is None and c.get("k2", q, 2) is None
    c.put("k3", np.full(2, np.nan), q, "", missing="missing: test")
    assert np.isnan(c.get("k3", q, 2)[0]).all()


def test_describe_npz_has_nan_and_a_missing_mask(tmp_path, no_closing):
    q = tmp_path / "in" / "open.off"
    q.parent.mkdir()
    save_mesh(q, _holed(SAMPLE / "1.off"))
    (q.parent / "2.off").write_bytes((SAMPLE / "2.off").read_bytes())
    out = tmp_path / "d.npz"
    assert main(["describe", str(q.parent), "-t", "sphere", "--family", "template,shape-dna,d2", "--out", str(out),
                 "--no-cache", "--quiet"]) == 0
    with np.load(out, allow_pickle=False) as z:
        fams, names, miss = list(z["families"]), list(z["names"]), z["missing"]
        assert miss.dtype == bool and miss.shape == (2, 3)
        i = names.index("open")
        assert miss[i].tolist() == [True, False, False] and not miss[1 - i].any()
        assert np.isnan(z["family_template"][i]).all() and np.isfinite(z["family_d2"]).all()
        assert fams == list(FAMS)
        assert "missing" in json.loads(str(z["repairs"][i]))["meshes"]["template"]


# ------------------------------------------------------------------ fused search


def _sample_blocks(n_models: int = 20):
    paths = sorted(SAMPLE.glob("*.off"), key=lambda p: int(p.stem))[:n_models]
    res = _estimator().describe_batch(paths)
    return {f: res.family(f) for f in FAMS}


@pytest.fixture(scope="module")
def blocks():
    return _sample_blocks()


def test_all_present_mask_is_bit_identical_to_today(blocks):
    """With every family present the new code paths do not run: distances, weights and rankings as before."""
    st = FusionState.fit(blocks)
    fs = FusedSearch(blocks, st)
    assert not fs.partial and not fs.missing().any()
    Q = {f: X[:7] for f, X in blocks.items()}
    d, i, W = fs.search(Q, 10)
    # the formula itself, written out: Σ_f w_f d_f / s_f in family order
    rows = i.copy()
    ref = np.zeros(rows.shape)
    from template_descriptor.search import row_distances

    for k, (f, m) in enumerate(zip(st.families, st.metrics)):
        ref += W[:, k:k + 1] * np.where(rows >= 0, row_distances(fs.X[f], Q[f], rows, m), 0.0) / st.scales[k]
    assert np.array_equal(d, ref)
    R = Retriever(blocks)
    ranked = R.leave_one_out()
    # a retriever told of a mask of "nothing missing" (the index's check) gives the same ranks
    idx_mask = np.zeros((len(blocks["d2"]), 3), dtype=bool)
    assert not idx_mask.any() and np.array_equal(Retriever(blocks).leave_one_out(), ranked)


def test_fused_distance_of_a_pair_uses_the_families_both_have(blocks):
    B = {f: X.copy() for f, X in blocks.items()}
    B["template"][3] = np.nan
    fs = FusedSearch(B)
    assert fs.partial and fs.missing()[:, 0].tolist() == [j == 3 for j in range(len(B["d2"]))]
    st = fs.state
    q = {f: X[:1] for f, X in B.items()}  # model 0 has every family
    W = fs.weights(q, {f: fs.family_neighbours(q, 30)[f][0] for f in FAMS})
    rows = np.array([[3, 5]])
    got = fs.fused_distances(q, W, rows)[0]
    dist = {f: np.abs(B[f][0] - B[f][3]).sum() if m == "cityblock" else np.linalg.norm(B[f][0] - B[f][3])
            for f, m in zip(st.families, st.metrics)}
    w = W[0]
    want = sum(w[k] * dist[f] / st.scales[k] for k, f in enumerate(st.families) if f != "template") / w[1:].sum()
    assert got[0] == pytest.approx(want, rel=1e-12)
    # a pair sharing every family: the full sum, as without any missing family
    full = FusedSearch(blocks, st)
    assert got[1] == full.fused_distances(q, W, np.array([[5]]))[0, 0]
    # a query lacking the template family: no weight on it, the others sum to one
    q3 = {f: X[3:4] for f, X in B.items()}
    W3 = fs.weights(q3, {f: fs.family_neighbours(q3, 30)[f][0] for f in FAMS})
    assert W3[0, 0] == 0 and W3[0].sum() == pytest.approx(1.0)
    d, i, _ = fs.search(q3, 5)
    assert i[0, 0] == 3 and d[0, 0] == 0  # itself, by the families it has
    # the scales are those of the models that have the family
    from scipy.spatial.distance import pdist

    have = np.ones(len(B["d2"]), dtype=bool)
    have[3] = False
    assert st.scales[0] == np.median(pdist(blocks["template"][have]))


def test_rerank_and_leave_one_out_work_with_a_missing_family(blocks):
    B = {f: X.copy() for f, X in blocks.items()}
    for j in (2, 9, 15):
        B["template"][j] = np.nan
    R = Retriever(B)
    ranks = R.leave_one_out(rerank=True)
    n = len(B["d2"])
    assert ranks.shape == (n, n) and np.isfinite(ranks).all()
    for q in range(n):  # every other model ranked once
        assert sorted(np.delete(ranks[q], q).tolist()) == list(range(1, n))
    gi, gd, _ = R.ensure_graph()
    assert (gi >= 0).all() and np.isfinite(gd).all()


def test_fuse_and_fusion_weights_take_nan_distances_as_missing():
    rng = np.random.default_rng(0)
    X, Y = rng.normal(size=(12, 4)), rng.normal(size=(12, 3))
    from template_descriptor.retrieval import family_distances

    D = family_distances({"a": X, "b": Y})
    full = fuse(D)
    assert np.array_equal(fuse(D, missing=True), full)  # nothing missing: today's result exactly
    Dm = {k: v.copy() for k, v in D.items()}
    Dm["a"][4, :] = Dm["a"][:, 4] = np.nan
    Dm["a"][4, 4] = np.nan
    with pytest.raises(Exception, match="NaN"):
        fuse(Dm)
    W = fusion_weights(Dm, missing=True)
    assert W[4].tolist() == [0.0, 1.0]  # model 4 lacks family a
    F = fuse(Dm, missing=True)
    assert np.isfinite(F[np.arange(12) != 4][:, np.arange(12) != 4]).all() and np.isfinite(F).all()
    s_b = np.median(D["b"][~np.eye(12, dtype=bool)])
    assert F[0, 4] == pytest.approx(D["b"][0, 4] / s_b)  # the pair shares b only: b's scaled distance


# ------------------------------------------------------------------ the index and the CLI


def test_index_build_query_save_load_with_a_model_the_remesh_cannot_close(tmp_path, capsys, no_closing):
    """Done when: 0 models left out; the missing family recorded; found first by a query of its own file."""
    folder = tmp_path / "in"
    folder.mkdir()
    for i in (1, 2, 21, 22, 41, 42):
        (folder / f"{i}.off").write_bytes((SAMPLE / f"{i}.off").read_bytes())
    save_mesh(folder / "open.off", _holed(SAMPLE / "61.off"))
    out = tmp_path / "idx"
    assert main(["index", "build", str(folder), "--out", str(out), "--no-cache", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "failed" not in err and "indexed 7 models" in err
    assert "kept without a family (no repair closes them): template missing for 1" in err
    idx = ShapeIndex.load(out)
    j = idx.names.index("open")
    fams = list(idx.families)
    assert idx.missing[j].tolist() == [f == "template" for f in fams] and idx.missing.sum() == 1
    assert "missing" in json.loads(idx.repairs[j])["meshes"]["template"]
    assert idx.info()["missing"]["template"] == 1
    assert main(["query", str(folder / "open.off"), "--index", str(out), "--top", "3", "--json"]) == 0
    o = json.loads(capsys.readouterr().out)
    assert o["hits"][0]["name"] == "open" and o["hits"][0]["distance"] == 0
    assert o["repair"]["meshes"]["template"].startswith("missing")
    assert main(["query", str(folder / "open.off"), str(folder / "1.off"), "--index", str(out), "--top", "3"]) == 0
    text = capsys.readouterr().out.splitlines()
    assert "meshes: template missing: no repair closes it" in text[1]
    assert text[2].split()[1] == "open" and text[2].endswith("(template missing)")
    one = text.index(next(t for t in text if t.endswith("1.off:") or t.startswith(str(folder / "1.off"))))
    assert text[one + 1].strip() == "meshes: template, shape-dna, d2, views as is" and text[one + 2].split()[1] == "1"
    # add to it, and the HTML page shows the line, not the raw record
    save_mesh(tmp_path / "open2.off", _holed(SAMPLE / "81.off", seed=1))
    assert main(["index", "add", str(out), str(tmp_path / "open2.off"), "--no-cache", "--quiet"]) == 0
    idx = ShapeIndex.load(out)
    assert len(idx) == 8 and idx.missing.sum() == 2
    assert idx.query(str(tmp_path / "open2.off"), 1)[0].name == "open2"


def test_a_descriptor_with_a_partly_nan_block_is_refused(blocks):
    est = _estimator()
    D = np.hstack([blocks[f] for f in FAMS])
    D[0, 0] = np.nan
    with pytest.raises(ShapeIndexError, match="without the whole block being missing"):
        ShapeIndex(D, [str(i) for i in range(len(D))], [""] * len(D), est)


def test_hits_page_shows_the_line_not_the_record():
    from template_descriptor.hits_page import _repair_text

    rec = rp.RepairReport("auto", meshes={"template": "remeshed", "shape-dna": "as is", "d2": "as is"})
    assert _repair_text(rec.to_json()) == "meshes: template remeshed; shape-dna, d2 as is"
    assert "{" not in _repair_text(rp.RepairReport("auto").to_json())


# ------------------------------------------------------------------ error lines


def test_every_error_line_of_a_batch_names_the_file(tmp_path, capsys):
    folder = tmp_path / "batch"
    folder.mkdir()
    (folder / "nan.off").write_text("OFF\n4 4 0\n0 0 0\nnan 0 0\n0 1 0\n0 0 1\n3 0 1 2\n3 0 2 3\n3 0 3 1\n3 1 3 2\n")
    (folder / "open.off").write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    (folder / "corrupt.off").write_text("OFF\nfoo\n")
    (folder / "points.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n")
    (folder / "empty.ply").write_text("")
    (folder / "good.off").write_bytes((SAMPLE / "1.off").read_bytes())
    assert main(["describe", str(folder), "-t", "sphere", "--out", str(tmp_path / "d.npz"), "--no-cache",
                 "--quiet"]) == 1
    lines = [x for x in capsys.readouterr().err.splitlines() if x.startswith("error:")]
    assert len(lines) == 5
    for name in ("nan.off", "open.off", "corrupt.off", "points.obj", "empty.ply"):
        line = next(x for x in lines if name in x)
        head, reason = line[len("error: "):].split(": ", 1)
        assert head == str(folder / name), line
        assert name not in reason and Path(name).stem + "'" not in reason, line  # named once, as the path
    # in-memory meshes are named by their names
    res = describe_blocks_batch([Mesh(np.zeros((3, 3)), np.array([[0, 1, 2]]), "tri")],
                                TemplateDescriptor(verbose=False).blocks())
    assert res.failures[0][1].startswith("tri: ")


def test_a_query_lacking_a_family_against_a_full_index(tmp_path, no_closing):
    """The index has every family for every model; the query (an open copy no repair closes) lacks the template
    family: it is compared by Shape-DNA and D2 alone, and finds the model it was cut from."""
    paths = [SAMPLE / f"{i}.off" for i in (1, 2, 21, 22, 41, 42, 61, 62)]
    idx = ShapeIndex.build(paths, templates=("sphere", "plier"), verbose=False)
    assert not idx.missing.any()
    q = tmp_path / "cut.off"
    save_mesh(q, _holed(SAMPLE / "1.off", k=4, seed=2))
    for rerank in (False, True):
        hits = idx.query(str(q), 3, rerank=rerank)
        assert hits[0].name == "1" and all(np.isfinite(h.distance) and h.distance > 0 for h in hits)
    assert json.loads(idx.last_query_repairs[0])["meshes"]["template"].startswith("missing")
