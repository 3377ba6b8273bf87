"""Point clouds: a vertex-only PLY read as a PointCloud, described by the families that take points (D2, views)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from template_descriptor import views as vw
from template_descriptor.cli import main
from template_descriptor.errors import MeshError, MeshFormatError
from template_descriptor.io import load_mesh, load_model
from template_descriptor.mapping import sample_surface
from template_descriptor.peers import d2_histogram, d2_points
from template_descriptor.pipeline import describe_model
from template_descriptor.points import PointCloud

SAMPLE = Path(__file__).resolve().parents[1] / "template_descriptor" / "sample"


def _write_ascii(path: Path, P: np.ndarray) -> None:
    """ASCII PLY, x y z and an RGB colour per point, no face element."""
    head = (f"ply\nformat ascii 1.0\ncomment a scan\nelement vertex {len(P)}\nproperty float x\nproperty float y\n"
            "property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    rows = P.astype(np.float32).astype(np.float64)  # float32 values, written exactly (repr round-trips)
    path.write_text(head + "".join(f"{x!r} {y!r} {z!r} 200 100 50\n" for x, y, z in rows.tolist()))


def _write_binary(path: Path, P: np.ndarray, order: str = "<") -> None:
    """Binary PLY, normals before the coordinates (the reader finds x, y, z by name)."""
    fmt = "binary_little_endian" if order == "<" else "binary_big_endian"
    head = (f"ply\nformat {fmt} 1.0\nelement vertex {len(P)}\nproperty float nx\nproperty float ny\n"
            "property float nz\nproperty double x\nproperty double y\nproperty double z\nend_header\n")
    rec = np.zeros(len(P), dtype=[("n", order + "f4", (3,)), ("p", order + "f8", (3,))])
    rec["p"] = P
    path.write_bytes(head.encode("ascii") + rec.tobytes())


@pytest.fixture(scope="module")
def cloud() -> tuple[np.ndarray, object]:
    M = load_mesh(SAMPLE / "1.off")
    P, _ = sample_surface(M.vertices, M.faces, 20_000, seed=0)
    return P, M


def test_a_vertex_only_ply_is_a_point_cloud_ascii_and_binary(tmp_path, cloud):
    P, _ = cloud
    a, b, c = tmp_path / "a.ply", tmp_path / "b.ply", tmp_path / "c.ply"
    _write_ascii(a, P)
    _write_binary(b, P)
    _write_binary(c, P, ">")
    A, B, C = load_model(a), load_model(b), load_model(c)
    assert isinstance(A, PointCloud) and A.name == "a" and A.n_points == len(P)
    np.testing.assert_array_equal(A.points, P.astype(np.float32).astype(np.float64))  # repr round-trips float32
    np.testing.assert_array_equal(B.points, P)
    np.testing.assert_array_equal(C.points, P)
    with pytest.raises(MeshFormatError, match="no triangles were read.*point cloud by load_model"):
        load_mesh(a)  # a mesh reader still wants faces
    assert load_model(SAMPLE / "1.off").n_faces > 0  # a mesh file is a mesh


def test_a_point_cloud_is_validated():
    for bad, why in ((np.zeros((3, 3)), "at least 4"), (np.full((5, 3), np.nan), "NaN"),
                     (np.ones((6, 3)), "same point"), (np.zeros((5, 2)), "shape")):
        with pytest.raises(MeshError, match=why):
            PointCloud(bad)


def test_d2_of_points_is_the_pair_distance_distribution():
    """The corners of a regular tetrahedron: a pair is the same corner with probability 1/4 (distance 0, bin 0),
    else at the edge length, 4/3 of the mean distance (bin ⌊4/3 · bins / 4⌋); the fraction of the first within
    five standard deviations of 1/4.  A dense, even cloud has its surface's D2 up to sampling noise."""
    T = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
    n = 100_000
    h = d2_points(T, bins=16, n_pairs=n, seed=3)
    assert h.sum() == pytest.approx(1.0, abs=1e-12) and np.count_nonzero(h) == 2
    assert h[0] == pytest.approx(0.25, abs=5 * np.sqrt(0.25 * 0.75 / n))
    assert h[int(4 / 3 * 16 / 4)] == pytest.approx(1 - h[0], abs=1e-12)
    np.testing.assert_array_equal(h, d2_points(T, bins=16, n_pairs=n, seed=3))  # seeded: the same bits
    M = load_mesh(SAMPLE / "1.off")
    P, _ = sample_surface(M.vertices, M.faces, 50_000, seed=1)
    assert np.abs(d2_points(P, seed=2) - d2_histogram(M, seed=2)).sum() < 0.03  # L1, the family's metric


def test_views_of_points_find_their_frame_and_their_mesh(cloud):
    """The views block of a cloud does not change when the cloud is turned and shifted (its frame is its own; the
    signs of its axes may change, which permutes the four diagonal spectra among themselves), and the cloud sampled
    from a sample model is nearer, by the family's L1, to that model's mesh block than to any other sample
    model's."""
    import itertools

    P, M = cloud
    q, _ = np.linalg.qr(np.random.default_rng(0).standard_normal((3, 3)))
    x = vw.points_block(P)
    y = vw.points_block(P @ q.T * 2.5 + [1.0, -2.0, 3.0])
    ax = vw.width() - 4 * (vw.KMAX + 1)  # the axis spectra, then the four diagonal ones
    np.testing.assert_allclose(y[:ax], x[:ax], atol=1e-3)
    X, Y = x[ax:].reshape(4, -1), y[ax:].reshape(4, -1)
    assert min(np.abs(Y[list(p)] - X).max() for p in itertools.permutations(range(4))) < 1e-3
    names = sorted(p.stem for p in SAMPLE.glob("*.off"))
    d = {n: np.abs(vw.views_block(*(lambda m: (m.vertices, m.faces))(load_mesh(SAMPLE / f"{n}.off"))) - x).sum()
         for n in names}
    assert min(d, key=d.get) == "1", sorted(d.items(), key=lambda kv: kv[1])[:3]


def test_describe_takes_a_point_cloud_for_views_and_d2_and_leaves_the_others_missing(tmp_path, cloud):
    from template_descriptor import TemplateDescriptor

    P, _ = cloud
    f = tmp_path / "scan.ply"
    _write_binary(f, P)
    est = TemplateDescriptor(families=("views", "d2"), verbose=False)
    vals, rep = describe_model(f, est.blocks())
    assert [v.shape for v in vals] == [(b.width,) for b in est.blocks()]
    assert rep.meshes == {"views": "points", "d2": "points"}
    both = TemplateDescriptor(families=("shape-dna", "d2"), verbose=False).blocks()
    with pytest.raises(MeshError, match=r"point cloud \(20000 points.*shape-dna famil.*--family d2,views"):
        describe_model(f, both, "basic")  # a repair level that does not leave families missing
    with pytest.raises(MeshError, match=r"the shape-dna family needs a surface"):
        describe_model(f, both[:1])  # no family left to describe it
    vals, rep = describe_model(f, both)  # under "auto": Shape-DNA missing, D2 from the points
    assert np.isnan(vals[0]).all() and np.isfinite(vals[1]).all()
    assert rep.meshes == {"shape-dna": "missing: a point cloud has no surface", "d2": "points"}
    # the command line: describe, an index of meshes, and the cloud as a query finds its own model first
    out = tmp_path / "scan.npz"
    assert main(["describe", str(f), "--family", "views,d2", "--out", str(out), "--quiet"]) == 0
    assert main(["index", "build", str(SAMPLE), "--family", "views,d2", "--out", str(tmp_path / "i"),
                 "--no-cache", "--quiet"]) == 0
    assert main(["query", str(f), "-i", str(tmp_path / "i"), "--top", "1", "--json"]) == 0


def test_a_point_cloud_query_finds_its_model_first(tmp_path, cloud, capsys):
    P, _ = cloud
    f = tmp_path / "scan.ply"
    _write_ascii(f, P)
    assert main(["index", "build", str(SAMPLE), "--family", "views,d2", "--out", str(tmp_path / "i"),
                 "--no-cache", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["query", str(f), "-i", str(tmp_path / "i"), "--top", "3", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["hits"][0]["name"] == "1"


def test_a_default_index_takes_a_point_cloud_and_a_cloud_query_fuses_over_d2(tmp_path, cloud, capsys):
    """The default families: a point cloud enters the index with the template and Shape-DNA blocks missing (the
    record says why) and D2 and the views from its points; queried with the same cloud, the index finds that entry
    first (distance 0, D2 and views fused) and the mesh the cloud was sampled from next."""
    P, _ = cloud
    f = tmp_path / "scan.ply"
    _write_binary(f, P)
    models = [str(SAMPLE / f"{i}.off") for i in (1, 2, 21, 22, 41, 42)]
    assert main(["index", "build", *models, str(f), "--out", str(tmp_path / "i"), "-t", "sphere", "--no-cache",
                 "--quiet"]) == 0
    capsys.readouterr()
    assert main(["query", str(f), "-i", str(tmp_path / "i"), "--top", "2", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [h["name"] for h in res["hits"]] == ["scan", "1"] and res["hits"][0]["distance"] == 0
    page = tmp_path / "hits.html"  # the page: a view of each, the clouds (query and hit) as dots, and the images
    assert main(["query", str(f), "-i", str(tmp_path / "i"), "--top", "2", "--html", str(page), "--views"]) == 0
    text = page.read_text()
    assert text.count(f"a point cloud, {len(P)} points") == 2 and text.count("<img class='views'") == 3
    assert text.count("class='view'") == 3 and "file missing" not in text
    assert text.count('"points": true') == 2  # the cloud, embedded once as the query and once as a hit


def test_xyz_and_pts_text_files_are_point_clouds(tmp_path, cloud):
    """One point per line, x y z first: spaces, tabs or commas, extra columns read past, comments skipped, a PTS
    count line skipped; a bad line is refused with its number; a mesh reader refuses them with a hint."""
    P, _ = cloud
    Q = P[:500]
    a = tmp_path / "a.xyz"
    a.write_text("# x y z\n" + "\n".join(f"{x:.17g} {y:.17g}\t{z:.17g}" for x, y, z in Q) + "\n")
    b = tmp_path / "b.xyz"
    b.write_text("\n".join(f"{x:.17g},{y:.17g},{z:.17g},0.5,255,0,0" for x, y, z in Q))
    c = tmp_path / "c.pts"
    c.write_text(f"{len(Q)}\n" + "\n".join(f"{x:.17g} {y:.17g} {z:.17g} -1200 10 20 30" for x, y, z in Q) + "\n\n")
    for f in (a, b, c):
        C = load_model(f)
        assert isinstance(C, PointCloud) and C.name == f.stem
        np.testing.assert_array_equal(C.points, Q)
    for text, why in (("1 2 3\n4 5\n", "line 2: a point needs x y z"), ("1 2 3\n1 x 3\n", "line 2: x y z must be"),
                      ("1 2 3\n1 nan 3\n", "line 2: a coordinate is not finite"), ("# only\n", "no points were read")):
        bad = tmp_path / "bad.xyz"
        bad.write_text(text)
        with pytest.raises(MeshFormatError, match=why):
            load_model(bad)
    with pytest.raises(MeshFormatError, match="holds points, not triangles.*load_model"):
        load_mesh(a)
    with pytest.raises(MeshFormatError, match="no such file"):
        load_model(tmp_path / "missing.xyz")


def test_a_folder_with_xyz_scans_is_indexed_and_queried(tmp_path, cloud, capsys):
    P, _ = cloud
    folder = tmp_path / "scans"
    folder.mkdir()
    for i in (1, 2, 21, 22):
        (folder / f"{i}.off").write_bytes((SAMPLE / f"{i}.off").read_bytes())
    (folder / "scan.xyz").write_text("\n".join(f"{x:.17g} {y:.17g} {z:.17g}" for x, y, z in P))
    assert main(["index", "build", str(folder), "--family", "views,d2", "--out", str(tmp_path / "i"), "--no-cache",
                 "--quiet"]) == 0
    capsys.readouterr()
    assert main(["query", str(folder / "scan.xyz"), "-i", str(tmp_path / "i"), "--top", "2", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [h["name"] for h in res["hits"]] == ["scan", "1"] and res["hits"][0]["distance"] == 0


def test_a_scan_is_weighted_as_a_scan_and_its_nearest_model_leads(tmp_path, cloud):
    """A point-cloud query gets retrieval.POINT_FAMILY_WEIGHTS (times the priors) instead of the index's weights,
    and with re-ranking its nearest model by fused distance first; a mesh query keeps the index's weights."""
    from template_descriptor.index import ShapeIndex
    from template_descriptor.retrieval import POINT_FAMILY_WEIGHTS, point_family_weights

    np.testing.assert_allclose(point_family_weights(["views", "d2"]), [0.5, 0.5])
    w = point_family_weights(["template", "shape-dna", "d2", "views"])
    assert w.sum() == pytest.approx(1) and w[2] == w[3] == pytest.approx(POINT_FAMILY_WEIGHTS["views"] / 1.3)
    P, _ = cloud
    f = tmp_path / "scan.xyz"
    f.write_text("".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in P.tolist()))
    models = [str(SAMPLE / f"{i}.off") for i in (1, 2, 21, 22, 41, 42, 61, 62)]
    idx = ShapeIndex.build(models, families=("views", "d2"))
    fs = idx.retriever().fused
    Q = idx.blocks(idx.describe(str(f))[None, :])
    near = {fam: np.zeros((1, 3)) + 1.0 for fam in fs.state.families}
    as_mesh, as_scan = fs.weights(Q, near), fs.weights(Q, near, points=np.array([True]))
    prior = fs.state.priors
    np.testing.assert_allclose(as_scan[0], point_family_weights(fs.state.families) * prior
                               / (point_family_weights(fs.state.families) * prior).sum())
    np.testing.assert_allclose(as_mesh[0], fs.state.fixed_weights * prior / (fs.state.fixed_weights * prior).sum())
    plain = idx.query(str(f), k=4, rerank=False)
    ranked = idx.query(str(f), k=4)
    assert ranked[0].name == plain[0].name == "1" and ranked[0].score is not None


def test_with_re_ranking_a_scans_nearest_model_stays_first():
    """Retriever.query(points=True): the first hit is the nearest model by fused distance, where the diffusion
    alone (points=False) puts another model first for some queries."""
    from template_descriptor.search import FusionState, QueryConfig, Retriever

    rng = np.random.default_rng(0)
    centres = rng.normal(size=(6, 8))
    X = np.repeat(centres, 10, axis=0) + 0.6 * rng.normal(size=(60, 8))
    blocks = {"views": np.abs(X), "d2": np.abs(X[:, ::-1] + 0.3 * rng.normal(size=(60, 8)))}
    state = FusionState.fit(blocks, metrics={"views": "cityblock"})  # 8 made-up values, not a views block
    R = Retriever(blocks, QueryConfig(), state=state)
    Q = {f: np.abs(B[rng.integers(0, 60, 40)] + 0.5 * rng.normal(size=(40, 8))) for f, B in blocks.items()}
    nearest = [r.indices[0] for r in R.query(Q, 5, rerank=False, points=np.ones(40, bool))]
    as_scan = [r.indices[0] for r in R.query(Q, 5, points=np.ones(40, bool))]
    assert as_scan == nearest
    plain_nearest = [r.indices[0] for r in R.query(Q, 5, rerank=False)]
    as_mesh = [r.indices[0] for r in R.query(Q, 5)]
    assert as_mesh != plain_nearest  # the rule changes something here
