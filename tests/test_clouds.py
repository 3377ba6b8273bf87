"""The models' clouds of an index: each model's point families described from a point cloud of its surface, which
point-cloud queries are compared with (like with like) instead of the meshes' blocks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from template_descriptor.cli import main
from template_descriptor.errors import ShapeIndexError
from template_descriptor.io import load_mesh
from template_descriptor.mapping import sample_surface
from template_descriptor.repair import repair

SAMPLE = Path(__file__).resolve().parents[1] / "template_descriptor" / "sample"
MODELS = [str(SAMPLE / f"{i}.off") for i in (1, 2, 21, 22, 41, 42)]


@pytest.fixture(scope="module")
def index():
    from template_descriptor.index import ShapeIndex

    return ShapeIndex.build(MODELS, families=("views", "d2"), n_jobs=1)


def test_a_models_cloud_is_its_point_families_of_seeded_surface_samples(index):
    from template_descriptor.index import CLOUD_POINTS, CLOUD_SEED

    assert index.cloud_families() == ["views", "d2"]
    assert index.clouds.shape == (len(MODELS), index.cloud_width()) and index.clouds.dtype == np.float64
    R, _ = repair(load_mesh(MODELS[2]), "basic")
    P, _ = sample_surface(R.vertices, R.faces, CLOUD_POINTS, seed=CLOUD_SEED)
    blocks = {b.family: b for b in index._point_blocks()}
    C = index.cloud_blocks()
    for f in ("views", "d2"):
        np.testing.assert_array_equal(C[f][2], blocks[f].compute_points(P))  # the same computation, same machine
        assert C[f].shape[1] == index.families[f].stop - index.families[f].start
    # a cloud's blocks are not its mesh's: splats and point pairs against triangles
    assert not np.allclose(C["views"][2], index.blocks(index.descriptors)["views"][2], atol=1e-3)


def test_a_scan_is_compared_with_the_clouds_and_its_distances_are_to_them(index):
    """A noisy, rotated cloud of a model: against the clouds its own model is first, and the distances reported
    are the fused distances to the clouds (0 for a query that is a model's cloud itself)."""
    from template_descriptor.index import CLOUD_POINTS, CLOUD_SEED

    r = index.retriever()
    assert r.clouds is not None and r.clouds.state.families == ("views", "d2")
    R, _ = repair(load_mesh(MODELS[3]), "basic")
    P, _ = sample_surface(R.vertices, R.faces, CLOUD_POINTS, seed=CLOUD_SEED)
    blocks = {b.family: b for b in index._point_blocks()}
    Q = {f: blocks[f].compute_points(P)[None] for f in ("views", "d2")}
    hit = r.query(Q, 3, points=np.array([True]))[0]
    assert hit.indices[0] == 3 and hit.distances[0] == 0
    rng = np.random.default_rng(5)
    Rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    P2, _ = sample_surface(R.vertices, R.faces, 8000, seed=11)
    P2 = P2 @ Rot.T + rng.normal(scale=0.003, size=P2.shape)
    Q2 = {f: blocks[f].compute_points(P2)[None] for f in ("views", "d2")}
    hit2 = r.query(Q2, len(MODELS), points=np.array([True]), rerank=False)[0]
    assert hit2.indices[0] == 3
    d = r.clouds.fused_distances(Q2, r.clouds.weights(Q2, {f: np.zeros((1, 1)) for f in ("views", "d2")}),
                                 hit2.indices[None])[0]
    np.testing.assert_allclose(np.sort(hit2.distances[1:]), np.sort(d[1:]), rtol=1e-12)  # the rest: by these weights
    with pytest.raises(ShapeIndexError, match="shape"):
        r.set_clouds({"views": np.zeros((2, 3))})
    with pytest.raises(ShapeIndexError, match="none of them"):
        r.set_clouds({"energy": np.zeros((len(MODELS), 3))})


def test_clouds_survive_saving_and_adding_and_no_clouds_leaves_them_out(tmp_path, index):
    from template_descriptor.index import ShapeIndex

    index.save(tmp_path / "i")
    back = ShapeIndex.load(tmp_path / "i")
    np.testing.assert_array_equal(back.clouds, index.clouds)
    assert back.info()["clouds"]["families"] == ["views", "d2"]
    back.add([str(SAMPLE / "61.off")])
    assert back.clouds.shape[0] == len(MODELS) + 1 and back.retriever().clouds.n == len(MODELS) + 1
    with pytest.raises(ShapeIndexError, match="clouds"):
        back.retriever().extend({f: X[:1] for f, X in back.blocks(back.descriptors).items()})
    bare = ShapeIndex.build(MODELS[:3], families=("views", "d2"), clouds=False)
    assert bare.clouds is None and bare.retriever().clouds is None and bare.info()["clouds"] is None
    with pytest.raises(ShapeIndexError, match="no model clouds"):
        bare.cloud_blocks()
    no_points = ShapeIndex.build(MODELS[:3], families=("shape-dna",))
    assert no_points.clouds is None
    with pytest.raises(ShapeIndexError, match="describes point clouds"):
        no_points.add_clouds()


def test_cli_no_clouds_and_index_clouds(tmp_path, capsys):
    out = tmp_path / "i"
    assert main(["index", "build", *MODELS[:4], "--family", "views,d2", "--out", str(out), "--no-cache", "--quiet",
                 "--no-clouds"]) == 0
    assert main(["index", "info", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["clouds"] is None
    assert main(["index", "clouds", str(out), "--quiet"]) == 0
    assert "point clouds of 4 models" in capsys.readouterr().err
    assert main(["index", "info", str(out)]) == 0
    assert "model clouds: 10000 points a model (views, d2)" in capsys.readouterr().out


def test_a_scans_first_hit_is_its_nearest_cloud_by_the_nearest_weights():
    """Synthetic clouds: the ranking follows the collection's weights (views 6 : D2 1), the first hit is the nearest
    cloud by POINT_NEAREST_WEIGHTS (D2-heavy), which here is another model than the ranking's first."""
    from template_descriptor.retrieval import point_family_weights
    from template_descriptor.search import FusionState, QueryConfig, Retriever

    rng = np.random.default_rng(2)
    blocks = {"views": np.abs(rng.normal(size=(40, 6))), "d2": np.abs(rng.normal(size=(40, 6)))}
    state = FusionState.fit(blocks, metrics={"views": "cityblock"})  # made-up values, not a views block
    R = Retriever(blocks, QueryConfig(), state=state)
    clouds = {f: X + 0.05 * rng.random(X.shape) for f, X in blocks.items()}
    R.set_clouds(clouds)
    Q = {"views": clouds["views"][[7]] + 0.01, "d2": clouds["d2"][[19]] + 0.01}  # views say 7, D2 says 19
    cs = R.clouds.state
    w = point_family_weights(cs.families, nearest=True) * cs.priors
    w = w / w.sum()
    D = sum(w[i] * np.abs(Q[f] - clouds[f]).sum(axis=1) / cs.scales[i] for i, f in enumerate(cs.families))
    ranked = R.query(Q, 5, points=np.array([True]), rerank=False)[0]
    assert ranked.indices[0] == int(np.argmin(D)) == 19
    plain = R.query(Q, 5, rerank=False)[0]  # the same query as a mesh: the meshes' blocks, the index's weights
    assert plain.indices[0] != 19
