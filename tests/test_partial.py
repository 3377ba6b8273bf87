"""One-sided scans (issue 36): visibility, simulated scans, and `query --partial` against an index that holds them."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from template_descriptor import views as vw
from template_descriptor.cli import main
from template_descriptor.errors import ShapeIndexError
from template_descriptor.index import ShapeIndex
from template_descriptor.io import load_mesh
from template_descriptor.mapping import sample_surface
from template_descriptor.template import Template

SAMPLE = Path(__file__).resolve().parents[1] / "template_descriptor" / "sample"
MODELS = [SAMPLE / f"{i}.off" for i in (1, 2, 21, 22, 41, 42)]


def test_fibonacci_directions_are_unit_and_spread_evenly():
    D = vw.fibonacci_directions(32)
    np.testing.assert_allclose(np.linalg.norm(D, axis=1), 1, atol=1e-12)
    cos = D @ D.T
    np.fill_diagonal(cos, -1)
    nearest = np.degrees(np.arccos(cos.max(axis=1)))
    assert 20 < nearest.min() and nearest.max() < 45  # no two alike, no direction far from the others
    np.testing.assert_allclose(D.mean(axis=0), 0, atol=0.02)


def test_a_camera_sees_the_near_half_of_a_sphere():
    """Looking along d at the unit sphere: the points with p·d < -0.3 are seen, those with p·d > 0.1 are not (near
    the rim, where the depth changes by more than the tolerance across a pixel, either may happen)."""
    S = Template.load("sphere")
    V, F = S.vertices / np.linalg.norm(S.vertices, axis=1).max(), S.faces
    P, _ = sample_surface(V, F, 20_000, seed=0)
    for d in vw.fibonacci_directions(5):
        seen = vw.visible(V, F, P, d)
        h = P @ d
        assert seen[h < -0.3].all() and not seen[h > 0.1].any()
        assert 0.45 < seen.mean() < 0.55


def test_a_scan_of_a_model_is_nearest_to_its_own_simulated_scans():
    """A one-sided scan from a direction between the lattice's, its points rotated and noisy, is nearest (by
    ``partial_distances``) to the simulated scans of a model of its class (the sample's models go by pairs:
    1, 2 human; 21, 22 cup; 41, 42 glasses), its own model first or second."""
    meshes = [load_mesh(p) for p in MODELS]
    blocks = np.stack([vw.scan_blocks(M.vertices, M.faces) for M in meshes])
    assert blocks.shape == (len(MODELS), vw.SCAN_DIRECTIONS, vw.width()) and np.isfinite(blocks).all()
    rng = np.random.default_rng(3)
    for i, M in enumerate(meshes):
        P = vw.scan_points(M.vertices, M.faces, rng.normal(size=3), seed=11)
        Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        P = P @ Q.T + rng.normal(scale=0.002 * np.ptp(M.vertices, axis=0).max(), size=P.shape)
        d = vw.partial_distances(vw.points_block(P), blocks)
        assert d.argmin() // 2 == i // 2 and i in np.argsort(d)[:2], (i, d)


def test_an_index_with_scans_saves_them_grows_them_and_answers_partial_queries(tmp_path, caplog):
    idx = ShapeIndex.build([str(p) for p in MODELS[:4]], families=("views", "d2"), partial=True)
    assert idx.scans.shape == (4, vw.SCAN_DIRECTIONS, vw.width()) and idx.scans.dtype == np.float32
    idx.add([str(p) for p in MODELS[4:]])
    assert idx.scans.shape[0] == 6
    M = load_mesh(MODELS[5])
    np.testing.assert_array_equal(idx.scans[5], vw.scan_blocks(M.vertices, M.faces).astype(np.float32))
    idx.save(tmp_path / "i")
    back = ShapeIndex.load(tmp_path / "i")
    assert back.scans.tobytes() == idx.scans.tobytes() and back.info()["scans"]["directions"] == vw.SCAN_DIRECTIONS
    scan = tmp_path / "scan.xyz"
    P = vw.scan_points(M.vertices, M.faces, [0.2, 1.0, -0.4], seed=2)
    scan.write_text("".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in P.tolist()))
    hits = back.query_partial(str(scan), k=3)
    assert hits[0].name == "42" and hits[0].score is None and hits[0].distance <= hits[1].distance
    # the stored scans of another recipe are left out with a warning, and a partial query then says what to do
    man = json.loads((tmp_path / "i" / "index.json").read_text())
    man["scans"]["tag"] = "views:other"
    (tmp_path / "i" / "index.json").write_text(json.dumps(man))
    with caplog.at_level(logging.WARNING):
        old = ShapeIndex.load(tmp_path / "i")
    assert old.scans is None and "made otherwise" in caplog.text
    with pytest.raises(ShapeIndexError, match="no simulated one-sided scans.*index scans INDEX"):
        old.query_partial(str(scan))


def test_the_cli_builds_adds_and_queries_one_sided_scans(tmp_path, capsys):
    models = [str(p) for p in MODELS]
    assert main(["index", "build", *models[:5], "--family", "views,d2", "--out", str(tmp_path / "i"), "--no-cache",
                 "--quiet"]) == 0
    M = load_mesh(MODELS[2])
    scan = tmp_path / "scan.xyz"
    P = vw.scan_points(M.vertices, M.faces, [1.0, 0.3, 0.1], seed=4)
    scan.write_text("".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in P.tolist()))
    capsys.readouterr()
    assert main(["query", str(scan), "-i", str(tmp_path / "i"), "--partial"]) == 2  # no scans yet
    assert "index scans" in capsys.readouterr().err
    assert main(["index", "scans", str(tmp_path / "i"), "--quiet"]) == 0
    assert main(["index", "add", str(tmp_path / "i"), models[5], "--no-cache", "--quiet"]) == 0
    assert main(["index", "info", str(tmp_path / "i")]) == 0
    assert "one-sided scans: 32 directions" in capsys.readouterr().out
    assert main(["query", str(scan), "-i", str(tmp_path / "i"), "--partial", "--top", "3", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["hits"][0]["name"] == "21" and len(res["hits"]) == 3
    assert ShapeIndex.load(tmp_path / "i").scans.shape[0] == 6
