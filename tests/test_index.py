"""The shape index: build/save/load, queries, refusals, atomic writes, and the `index` / `query` commands."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from template_descriptor.cli import main
from template_descriptor.datasets import read_cla
from template_descriptor.errors import IndexFormatError, IndexMismatchError, TemplateDescriptorError
from template_descriptor.index import FORMAT_VERSION, ShapeIndex
from template_descriptor.io import load_mesh, save_mesh
from template_descriptor.mesh import Mesh, is_closed_manifold
from template_descriptor.search import ExactSearch

SAMPLE = Path(__file__).resolve().parents[1] / "template_descriptor" / "sample"
REPO = Path(__file__).resolve().parents[1]


def sample_paths() -> list[Path]:
    return sorted(SAMPLE.glob("*.off"), key=lambda p: int(p.stem))


def tree_digest(folder: Path) -> dict[str, str]:
    """Name → SHA-256 of every file in a folder (the lock file aside)."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())
            if p.is_file() and p.name != ".lock"}


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("index-cache")


@pytest.fixture(scope="module")
def built(tmp_path_factory, cache) -> Path:
    """The sample's 38 models, sphere template, saved once for the module."""
    out = tmp_path_factory.mktemp("idx") / "sample.index"
    ShapeIndex.build(sample_paths(), templates=["sphere"], families=["template"], cache_dir=cache,
                     verbose=False).save(out)
    return out


@pytest.fixture
def index_copy(built, tmp_path) -> Path:
    dst = tmp_path / "copy.index"
    shutil.copytree(built, dst)
    return dst


def transformed_copy(path: Path, seed: int) -> Mesh:
    """A rotated, rescaled (×1.7), translated and decimated (½ the faces) copy of a model."""
    from scipy.spatial.transform import Rotation

    from template_descriptor.template_make import decimate

    M = load_mesh(path)
    R = Rotation.random(random_state=np.random.default_rng(seed)).as_matrix()
    V, F = decimate(M.vertices @ R.T * 1.7 + np.array([1.0, -2.0, 0.5]), M.faces, M.faces.shape[0] // 2)
    assert is_closed_manifold(F) and F.shape[0] <= M.faces.shape[0] // 2 + 2
    return Mesh(V, F, name=f"{path.stem}-copy")


# ------------------------------------------------------------------ search


def test_exact_search_matches_brute_force_with_ties_in_row_order():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(500, 12))
    X[7] = X[3]  # an exact tie: row 3 must come before row 7
    Q = np.vstack([X[3] + 1e-9, rng.normal(size=(20, 12))])
    dist, idx = ExactSearch(X, block_bytes=8 * 500 * 4).search(Q, 10)  # several query blocks
    D = np.sqrt(((Q[:, None, :] - X[None]) ** 2).sum(-1))
    order = np.argsort(D, axis=1, kind="stable")[:, :10]
    np.testing.assert_array_equal(idx, order)
    np.testing.assert_allclose(dist, np.take_along_axis(D, order, 1), rtol=0, atol=1e-12)
    assert list(idx[0, :2]) == [3, 7]


def test_exact_search_with_fewer_rows_than_k():
    X = np.eye(3)
    dist, idx = ExactSearch(X).search(X[0], 5)
    assert list(idx[0, :3]) == [0, 1, 2] and list(idx[0, 3:]) == [-1, -1] and np.isinf(dist[0, 3:]).all()


def test_faiss_exhaustive_equals_exact():
    pytest.importorskip("faiss")
    from template_descriptor.search import FaissSearch

    rng = np.random.default_rng(0)
    centres = rng.normal(size=(20, 16))
    X = centres[rng.integers(0, 20, 3000)] + 0.05 * rng.normal(size=(3000, 16))
    Q = X[rng.integers(0, 3000, 50)] + 0.01 * rng.normal(size=(50, 16))
    ivf = FaissSearch(X, "ivf", nlist=20, nprobe=20)  # every cell visited: must be exact
    d1, i1 = ivf.search(Q, 10)
    d0, i0 = ExactSearch(X).search(Q, 10)
    np.testing.assert_array_equal(i1, i0)
    np.testing.assert_allclose(d1, d0, rtol=0, atol=1e-12)  # re-scored in float64


def test_faiss_index_is_saved_and_used_after_load(tmp_path):
    pytest.importorskip("faiss")
    from template_descriptor.estimator import TemplateDescriptor
    from template_descriptor.search import FaissSearch

    rng = np.random.default_rng(1)
    X = rng.normal(size=(30, 20))[rng.integers(0, 30, 4000)] + 0.02 * rng.normal(size=(4000, 20))
    idx = ShapeIndex(X, [f"m{i}" for i in range(4000)], [""] * 4000, TemplateDescriptor(), search="faiss")
    idx.save(tmp_path / "f")
    manifest = json.loads((tmp_path / "f" / "index.json").read_text())
    entry = manifest["faiss"]["template"]
    assert entry["method"] == "ivf" and (tmp_path / "f" / entry["file"]).is_file()
    loaded = ShapeIndex.load(tmp_path / "f")
    Q = X[:40] + 1e-4
    got = loaded.query_many(list(Q), 5, rerank=False)
    searcher = loaded.retriever().fused.searchers["template"]
    assert isinstance(searcher, FaissSearch) and searcher.index.ntotal == 4000
    loaded.search, loaded._retriever = "exact", None
    exact = loaded.query_many(list(Q), 5, rerank=False)
    assert [h[0].name for h in got] == [f"m{i}" for i in range(40)]
    assert np.mean([len({a.name for a in g} & {b.name for b in e}) / 5 for g, e in zip(got, exact)]) > 0.9


# ------------------------------------------------------------------ library


def test_build_save_load_round_trip(built):
    idx = ShapeIndex.load(built)
    assert len(idx) == 38 and idx.dim == 20
    assert idx.names == [p.stem for p in sample_paths()]
    assert all(Path(p).is_file() for p in idx.paths)
    assert idx.identity["templates"] == ["sphere"] and idx.identity["n_harmonics"] == 20
    from template_descriptor.estimator import TemplateDescriptor

    ref = TemplateDescriptor(verbose=False).transform(sample_paths()[:3])
    np.testing.assert_array_equal(idx.descriptors[:3], ref)
    manifest = json.loads((built / "index.json").read_text())
    assert manifest["format_version"] == FORMAT_VERSION and manifest["n"] == 38
    with np.load(built / manifest["data"], allow_pickle=False) as z:  # no pickles in the data file
        assert set(z.files) == {"descriptors", "names", "paths", "sha256", "repairs", "missing"}
        assert z["missing"].dtype == bool and not z["missing"].any()  # the sample: no family missing
    with np.load(built / manifest["fusion"]["file"], allow_pickle=False) as z:  # the fusion state and the graph
        assert z["graph_indices"].shape == (38, manifest["query"]["rerank_k"]) and z["scales"].tolist() == [1.0]
    assert manifest["query"]["rerank"] is True and manifest["query"]["fusion"] == "fixed"


@pytest.mark.parametrize("model,seed", [("21", 1), ("242", 2)])
def test_transformed_copy_ranks_its_model_first(built, model, seed):
    idx = ShapeIndex.load(built)
    q = transformed_copy(SAMPLE / f"{model}.off", seed)
    hits = idx.query(q, k=5, rerank=False)
    assert hits[0].name == model
    assert [h.distance for h in hits] == sorted(h.distance for h in hits)
    assert hits[0].distance < 0.5 * hits[1].distance
    assert idx.query(q, k=5)[0].name == model  # re-ranked (the default) too


def test_query_of_an_indexed_model_returns_it_at_distance_zero(built):
    idx = ShapeIndex.load(built)
    for rerank in (False, True):
        hits = idx.query(str(SAMPLE / "101.off"), k=3, rerank=rerank)
        assert hits[0].name == "101" and hits[0].distance == 0.0 and len(hits) == 3
    assert hits[0].score is not None and hits[1].distance > 0  # re-ranked hits show both numbers


def test_query_described_with_other_parameters_is_refused(built):
    idx = ShapeIndex.load(built)
    fv = idx.descriptors[0]
    for other, key in [({**idx.identity, "templates": ["hand"]}, "templates"),
                       ({**idx.identity, "n_harmonics": 30}, "n_harmonics"),
                       ({**idx.identity, "mapping": "shepard"}, "mapping")]:
        with pytest.raises(IndexMismatchError, match=key):
            idx.query(fv, identity=other)
    assert idx.query(fv, identity=dict(idx.identity))[0].name == idx.names[0]  # the same parameters pass
    with pytest.raises(IndexMismatchError, match="20 values"):
        idx.query(np.zeros(40))


def test_rerank_is_the_full_diffusion_of_the_retrieval_reranker(built):
    """One family, 38 models: the local diffusion covers the graph, so it is the dense Reranker's ranking."""
    from template_descriptor import retrieval
    from template_descriptor.search import QueryConfig

    idx = ShapeIndex.load(built)
    q = transformed_copy(SAMPLE / "21.off", 1)
    assert idx.query(q, k=8)[0].name == "21"  # the copy's model, kept first as a clear match
    idx.config, idx._retriever = QueryConfig(clear_match=0.0), None  # the diffusion's own order
    hits = idx.query(q, k=8)
    fv = idx.describe(q)
    X = idx.descriptors
    d = np.sqrt(((X - fv) ** 2).sum(axis=1))
    ref = retrieval.Reranker(retrieval.RERANK_K, retrieval.RERANK_ALPHA).fit(retrieval.distance_matrix(X))
    order, _ = ref.query(d, top=8)
    assert [h.index for h in hits] == order.tolist()
    np.testing.assert_allclose([h.distance for h in hits], d[order], rtol=0, atol=1e-12)  # plain distances
    scores = [h.score for h in hits]
    assert scores[0] == 1.0 and scores == sorted(scores, reverse=True) and min(scores) >= 0


def test_rerank_fuses_several_families(tmp_path, cache):
    paths = sample_paths()[:16]
    idx = ShapeIndex.build(paths, families=["template", "d2"], cache_dir=cache, verbose=False)
    assert idx.dim == 6 * 20 + 64  # six templates: the default
    hits = idx.query(paths[5], k=4)
    assert hits[0].name == paths[5].stem and hits[0].distance == 0.0
    scales = idx.retriever().state.scales
    assert len(scales) == 2 and all(s > 0 for s in scales)


def test_add_appends_and_skips_models_already_there(tmp_path, cache):
    paths = sample_paths()
    idx = ShapeIndex.build(paths[:5], cache_dir=cache, verbose=False)
    assert idx.add(paths[3:8], cache_dir=cache, verbose=False) == [p.stem for p in paths[5:8]]
    assert idx.names == [p.stem for p in paths[:8]]
    idx.save(tmp_path / "i")
    idx2 = ShapeIndex.load(tmp_path / "i")
    np.testing.assert_array_equal(idx2.descriptors, idx.descriptors)


def test_failed_models_are_listed_and_left_out(tmp_path, cache):
    bad = tmp_path / "broken.off"
    bad.write_text("OFF\n3 1 0\n0 0 0\n")
    idx = ShapeIndex.build([SAMPLE / "1.off", bad, SAMPLE / "2.off"], cache_dir=cache, verbose=False)
    assert idx.names == ["1", "2"] and [n for n, _ in idx.failures] == ["broken"]


def test_same_name_in_two_folders_with_one_failure(tmp_path, cache):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    shutil.copy(SAMPLE / "21.off", tmp_path / "a" / "x.off")
    (tmp_path / "b" / "x.off").write_text("OFF\nnot a mesh\n")
    idx = ShapeIndex.build([tmp_path / "b" / "x.off", tmp_path / "a" / "x.off"], cache_dir=cache, verbose=False)
    assert len(idx) == 1 and idx.paths == [str((tmp_path / "a" / "x.off").resolve())]


# ------------------------------------------------------------------ bad indexes


def test_missing_and_non_index_directories(tmp_path):
    with pytest.raises(IndexFormatError, match="no index there"):
        ShapeIndex.load(tmp_path / "nothing")
    with pytest.raises(IndexFormatError, match="no index.json"):
        ShapeIndex.load(tmp_path)


def _edit_manifest(folder: Path, **changes) -> None:
    m = json.loads((folder / "index.json").read_text())
    m.update(changes)
    (folder / "index.json").write_text(json.dumps(m))


@pytest.mark.parametrize("breakage,message", [
    (lambda p: (p / "index.json").write_text("{ not json"), "corrupt manifest"),
    (lambda p: _edit_manifest(p, format_version=FORMAT_VERSION + 1), "format version"),
    (lambda p: _edit_manifest(p, package_version="0.0.1"), "built by template-descriptor 0.0.1"),
    (lambda p: _edit_manifest(p, format="something-else"), "not a template-descriptor index"),
    (lambda p: [q.write_bytes(q.read_bytes()[:-100]) for q in p.glob("data-*.npz")], "checksum"),
    (lambda p: [q.unlink() for q in p.glob("data-*.npz")], "missing"),
    (lambda p: _edit_manifest(p, n=37), "corrupt index"),
])
def test_corrupt_or_foreign_index_is_refused(index_copy, breakage, message):
    breakage(index_copy)
    with pytest.raises(IndexFormatError, match=message):
        ShapeIndex.load(index_copy)


def test_other_package_version_is_readable_for_inspection(index_copy):
    _edit_manifest(index_copy, package_version="0.0.1")
    assert len(ShapeIndex.load(index_copy, allow_other_version=True)) == 38


def test_changed_template_is_refused(index_copy):
    _edit_manifest(index_copy, identity={**json.loads((index_copy / "index.json").read_text())["identity"],
                                         "template_fingerprints": ["0000000000000000"]})
    with pytest.raises(IndexMismatchError, match="template_fingerprints"):
        ShapeIndex.load(index_copy).check_templates()


def test_unreadable_query_mesh_is_a_clear_error(built, tmp_path):
    (tmp_path / "bad.off").write_text("OFF\n4 2 0\n0 0 0\n")
    with pytest.raises(TemplateDescriptorError, match="bad"):
        ShapeIndex.load(built).query(tmp_path / "bad.off")


def test_build_checks_the_output_before_describing(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    assert main(["index", "build", str(SAMPLE / "1.off"), "--out", str(tmp_path / "file"), "--quiet",
                 "--cache", str(tmp_path / "c")]) == 2
    assert "is a file" in capsys.readouterr().err and not (tmp_path / "c").exists()  # nothing was described


def test_save_refuses_a_folder_of_other_files(tmp_path, built):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(TemplateDescriptorError, match="not an index"):
        ShapeIndex.load(built).save(tmp_path)
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


# ------------------------------------------------------------------ atomic writes

_KILL_IN_SAVE = r"""
import os, sys, time
from pathlib import Path
from template_descriptor.index import ShapeIndex
idx = ShapeIndex.load(sys.argv[1])
idx.add([sys.argv[2]], cache_dir=sys.argv[3], verbose=False)
real_replace = os.replace
def replace(src, dst):
    if Path(dst).name == "index.json":  # the new data file is written; the manifest is not yet replaced
        Path(sys.argv[4]).write_text("ready")
        time.sleep(600)
    return real_replace(src, dst)
os.replace = replace
idx.save(sys.argv[1])
"""


def _wait_for(path: Path, proc: subprocess.Popen, limit: float = 300) -> None:
    t0 = time.monotonic()
    while not path.exists():
        if proc.poll() is not None:
            raise AssertionError(f"the child ended early: {proc.stderr.read().decode()}")
        if time.monotonic() - t0 > limit:
            proc.kill()
            raise AssertionError("the child never reached the point to kill it at")
        time.sleep(0.05)


def test_sigkill_between_data_and_manifest_leaves_the_previous_index(index_copy, tmp_path, cache):
    before = tree_digest(index_copy)
    marker = tmp_path / "ready"
    extra = tmp_path / "extra.off"
    save_mesh(extra, transformed_copy(SAMPLE / "21.off", 5))
    proc = subprocess.Popen([sys.executable, "-c", _KILL_IN_SAVE, str(index_copy), str(extra), str(cache), str(marker)],
                            stderr=subprocess.PIPE, cwd=REPO)
    _wait_for(marker, proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    after = tree_digest(index_copy)
    assert after["index.json"] == before["index.json"]
    assert set(before) < set(after)  # the killed save had written its (now orphaned) data file
    idx = ShapeIndex.load(index_copy)
    assert len(idx) == 38
    idx.add([extra], cache_dir=cache, verbose=False)
    idx.save(index_copy)  # the next save removes the orphan
    assert len(list(index_copy.glob("data-*.npz"))) == 1 and len(ShapeIndex.load(index_copy)) == 39


def test_sigkill_during_index_add_leaves_the_index_intact(index_copy, tmp_path):
    before = tree_digest(index_copy)
    extra = tmp_path / "more"
    extra.mkdir()
    for i in range(4):
        save_mesh(extra / f"c{i}.off", transformed_copy(SAMPLE / "242.off", 10 + i))
    env = {**os.environ, "TEMPLATE_DESCRIPTOR_CACHE": str(tmp_path / "fresh-cache")}
    proc = subprocess.Popen([sys.executable, "-m", "template_descriptor", "index", "add", str(index_copy), str(extra)],
                            stderr=subprocess.PIPE, cwd=REPO, env=env)
    _wait_for(tmp_path / "fresh-cache", proc)  # the add is under way (describing)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert tree_digest(index_copy) == before
    assert len(ShapeIndex.load(index_copy)) == 38


# ------------------------------------------------------------------ Dask


def test_scheduler_local_2_is_bit_identical_resumes_and_reports_failures(built, tmp_path, capsys):
    pytest.importorskip("distributed")
    bad = tmp_path / "broken.off"
    bad.write_text("OFF\n3 1 0\n0 0 0\n")
    out, cache = tmp_path / "dask.index", tmp_path / "dask-cache"
    argv = ["index", "build", str(SAMPLE), str(bad), "--out", str(out), "--scheduler", "local:2",
            "-t", "sphere", "--family", "template", "--cache", str(cache), "--quiet"]
    assert main(argv) == 1  # one model failed, the others are indexed
    assert "broken" in capsys.readouterr().err
    ref, got = ShapeIndex.load(built), ShapeIndex.load(out)
    assert got.names == ref.names
    assert np.array_equal(got.descriptors, ref.descriptors)  # bit-identical to one process (fresh cache)
    assert len(list(cache.glob("*.npz"))) == 38  # every model cached: a rerun resumes
    d1, d2 = tmp_path / "one.npz", tmp_path / "dask.npz"
    five = [str(p) for p in sample_paths()[:5]]
    assert main(["describe", *five, "--no-cache", "--quiet", "--out", str(d1)]) == 0
    assert main(["describe", *five, "--no-cache", "--quiet", "--scheduler", "local:2", "--out", str(d2)]) == 0
    with np.load(d1) as a, np.load(d2) as b:
        assert np.array_equal(a["descriptors"], b["descriptors"])


def test_bad_scheduler_address_is_refused_before_work(tmp_path, capsys):
    assert main(["index", "build", str(SAMPLE), "--out", str(tmp_path / "i"), "--scheduler", "nowhere"]) == 2
    assert "local:N" in capsys.readouterr().err and not (tmp_path / "i").exists()


# ------------------------------------------------------------------ CLI


def test_cli_build_info_add(tmp_path, capsys, cache):
    """`index build` defaults to the best measured retrieval: the six templates and three families, fused, re-ranked."""
    from template_descriptor.params import HYBRID_FAMILIES, HYBRID_TEMPLATES

    out = tmp_path / "cli.index"
    assert main(["index", "build", str(SAMPLE / "1.off"), str(SAMPLE / "2.off"), "--out", str(out),
                 "--cache", str(cache), "--quiet"]) == 0
    assert main(["index", "build", str(SAMPLE / "1.off"), "--out", str(out), "--quiet"]) == 2  # exists
    assert main(["index", "add", str(out), str(SAMPLE / "21.off"), "--cache", str(cache), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["index", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["n"] == 3 and info["identity"]["templates"] == list(HYBRID_TEMPLATES)
    assert info["identity"]["families"] == list(HYBRID_FAMILIES) and info["query"]["rerank"] is True
    assert set(info["fusion_scales"]) == set(HYBRID_FAMILIES)


def test_cli_build_with_a_bad_model_exits_1_and_indexes_the_rest(tmp_path, cache, capsys):
    bad = tmp_path / "bad.off"
    bad.write_text("garbage")
    out = tmp_path / "i"
    assert main(["index", "build", str(SAMPLE / "1.off"), str(bad), "--out", str(out), "--cache", str(cache),
                 "--quiet"]) == 1
    assert "bad" in capsys.readouterr().err and ShapeIndex.load(out).names == ["1"]


def test_query_json(built, capsys):
    assert main(["query", str(SAMPLE / "21.off"), str(SAMPLE / "341.off"), "--index", str(built),
                 "--top", "4", "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    objs = [json.loads(s) for s in lines]
    assert [o["query"] for o in objs] == [str(SAMPLE / "21.off"), str(SAMPLE / "341.off")]
    for o, name in zip(objs, ["21", "341"]):
        assert len(o["hits"]) == 4 and set(o["hits"][0]) == {"name", "path", "distance", "rerank_score", "repair"}
        assert o["repair"]["step"] == "none" and o["hits"][0]["repair"]["step"] == "none"
        assert o["hits"][0]["name"] == name and o["hits"][0]["distance"] == 0.0
        s = [h["rerank_score"] for h in o["hits"][1:]]
        assert s == sorted(s, reverse=True)  # re-ranked by default: by score after the exact match
    assert main(["query", str(SAMPLE / "21.off"), "--index", str(built), "--top", "4", "--json", "--no-rerank"]) == 0
    (o,) = [json.loads(s) for s in capsys.readouterr().out.strip().splitlines()]
    d = [h["distance"] for h in o["hits"]]
    assert d == sorted(d) and "rerank_score" not in o["hits"][0]


def test_query_accepts_a_describe_file_and_refuses_other_parameters(built, tmp_path, capsys):
    same, other = tmp_path / "same.npz", tmp_path / "other.npz"
    assert main(["describe", str(SAMPLE / "22.off"), "--out", str(same), "--quiet"]) == 0
    assert main(["describe", str(SAMPLE / "22.off"), "--n-harmonics", "12", "--out", str(other), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["query", str(same), "--index", str(built), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["hits"][0]["name"] == "22"
    assert main(["query", str(other), "--index", str(built)]) == 2
    assert "n_harmonics" in capsys.readouterr().err


def test_query_render_writes_a_png(built, tmp_path, capsys):
    png = tmp_path / "hits.png"
    save_mesh(tmp_path / "q.off", transformed_copy(SAMPLE / "21.off", 1))
    assert main(["query", str(tmp_path / "q.off"), "--index", str(built), "--top", "3", "--render", str(png)]) == 0
    from PIL import Image

    with Image.open(png) as im:
        w, h = im.size
    assert w > 3 * h  # one row: the query and its three hits


@pytest.mark.parametrize("case", ["missing-index", "corrupt-index", "other-templates", "unreadable-mesh",
                                  "other-version"])
def test_cli_errors_exit_2_and_leave_the_index_untouched(index_copy, tmp_path, case, capsys):
    target = index_copy
    argv = ["query", str(SAMPLE / "1.off"), "--index", str(index_copy)]
    if case == "missing-index":
        argv[3] = str(tmp_path / "nope")
    elif case == "corrupt-index":
        (index_copy / "index.json").write_text("][")
    elif case == "other-templates":
        argv += ["--template", "hand"]
    elif case == "unreadable-mesh":
        (tmp_path / "bad.off").write_text("OFF\n1 2\n")
        argv[1] = str(tmp_path / "bad.off")
    elif case == "other-version":
        _edit_manifest(index_copy, package_version="9.9")
    before = tree_digest(target)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1
    add = ["index", "add", argv[3], str(SAMPLE / "2.off"), "--quiet"]
    if case in ("missing-index", "corrupt-index", "other-version"):
        assert main(add) == 2
    assert tree_digest(target) == before


def test_index_files_get_the_umask_like_descriptor_files(tmp_path, cache):
    """Every file of an index is created with the mode the umask gives, like a describe output."""
    old = os.umask(0o027)
    try:
        idx = ShapeIndex.build(sample_paths()[:3], templates=["sphere"], cache_dir=cache, verbose=False,
                               search="faiss" if _has_faiss() else "exact")
        out = idx.save(tmp_path / "perm.index")
        assert main(["describe", str(sample_paths()[0]), "--out", str(tmp_path / "d.npz"), "--quiet",
                     "--cache", str(cache)]) == 0
    finally:
        os.umask(old)
    modes = {p.name: p.stat().st_mode & 0o777 for p in out.iterdir() if p.name != ".lock"}
    assert len(modes) >= 2 and set(modes.values()) == {0o640}, modes
    assert (tmp_path / "d.npz").stat().st_mode & 0o777 == 0o640


def _has_faiss() -> bool:
    from template_descriptor.search import faiss_available

    return faiss_available()


def test_the_index_loads_its_templates_once_for_every_query(built, monkeypatch):
    """Queries reuse one describer: its templates (and their bases) are loaded for the first query only."""
    from template_descriptor.template import Template

    idx = ShapeIndex.load(built)
    calls = []
    real = Template.load.__func__

    def counting(cls, *a, **k):
        calls.append(a[0] if a else k)
        return real(cls, *a, **k)

    monkeypatch.setattr(Template, "load", classmethod(counting))
    mesh = load_mesh(sample_paths()[5])
    first = idx.query(mesh, k=3)
    n_first = len(calls)
    assert [idx.query(mesh, k=3) for _ in range(3)] == [first] * 3
    assert len(calls) == n_first <= 1


def test_build_with_classes_fits_the_weights_and_info_shows_them(tmp_path, cache, capsys):
    """index build --classes: the fit's report is printed, kept in the index, shown by index info; with two labels
    per class there is no cross-validation, so use="auto" keeps the default weights (and says so)."""
    out = tmp_path / "i"
    args = ["index", "build", str(SAMPLE), "--out", str(out), "-t", "sphere", "--family", "template,d2",
            "--cache", str(cache), "--quiet"]
    assert main([*args, "--classes", str(SAMPLE / "sample.cla")]) == 0
    printed = capsys.readouterr().out
    assert "fusion weights fitted on 38 labelled models of 19 classes" in printed
    assert "not cross-validated" in printed and "keeps the default weights" in printed
    assert "rankings move towards the class of their first labelled model (38 labelled" in printed
    idx = ShapeIndex.load(out)
    assert idx.classes == read_cla(SAMPLE / "sample.cla") and idx.retriever().labels == [idx.classes[m]
                                                                                          for m in idx.names]
    info = idx.info()
    assert info["labelled"] == 38
    assert info["fusion_fit"]["labelled"] == 38 and info["fusion_fit"]["applied"] == "defaults"
    assert info["fusion_weights"] == pytest.approx({"template": 0.5, "d2": 0.5})  # FAMILY_WEIGHTS, renormalised
    assert main(["index", "info", str(out)]) == 0
    shown = capsys.readouterr().out
    assert "fusion: fixed weights template 0.50, d2 0.50" in shown and "fitted on 38 labelled models" in shown
    assert "labels: 38 models labelled" in shown
    # the fitted weights themselves, where asked for: saved and loaded with the index, the graph rebuilt
    rep = idx.fit_weights(SAMPLE / "sample.cla", use="fitted")
    want = [rep["weights"][f] for f in idx.families]
    idx.save(tmp_path / "j")
    again = ShapeIndex.load(tmp_path / "j")
    np.testing.assert_allclose(again.retriever().state.fixed_weights, np.array(want) / sum(want))
    assert again.info()["fusion_fit"]["applied"] == "fitted"
    hits = again.query(SAMPLE / "1.off", k=3)
    assert hits[0].name == "1" and hits[0].distance == 0.0
    bad = tmp_path / "bad.cla"
    bad.write_text("not a class file\n")
    capsys.readouterr()
    assert main(["index", "build", str(SAMPLE), "--out", str(tmp_path / "k"), *args[5:], "--classes", str(bad)]) == 2
    assert "header must be 'PSB 1'" in capsys.readouterr().err and not (tmp_path / "k").exists()  # before any work


def test_build_with_adaptive_fusion_is_stored_and_queried_so(tmp_path, cache, capsys):
    out = tmp_path / "a"
    assert main(["index", "build", str(SAMPLE), "--out", str(out), "-t", "sphere", "--family", "template,d2",
                 "--cache", str(cache), "--quiet", "--fusion", "adaptive"]) == 0
    manifest = json.loads((out / "index.json").read_text())
    assert manifest["query"]["fusion"] == "adaptive" and manifest["query"]["fusion_adaptive"] is True
    idx = ShapeIndex.load(out)
    assert idx.config.fusion_adaptive and idx.retriever().fused.adaptive
    capsys.readouterr()
    assert main(["index", "info", str(out)]) == 0
    assert "fusion: adaptive weights" in capsys.readouterr().out
    # the per-query weights differ from query to query; fixed ones would not
    d, i, W = idx.retriever().fused.search(idx.retriever().fused.X, 3)
    assert np.ptp(W[:, 0]) > 0
