"""repair="auto", the default: meshes as the world has them are described, each family on the mesh it can use."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import template_descriptor as td
from template_descriptor import TemplateDescriptor
from template_descriptor import repair as rp
from template_descriptor.cli import main
from template_descriptor.errors import MeshError
from template_descriptor.io import load_mesh, save_mesh
from template_descriptor.mesh import Mesh, is_closed_manifold, normalize, sphere_mesh
from template_descriptor.peers import d2_histogram, shape_dna
from template_descriptor.repair import RepairReport, prepare, survival

SAMPLE = Path(td.__file__).parent / "sample"
SIX = ("sphere", "plier", "fourleg", "teddy", "fish", "hand")


#: The 12 triangles of the unit cube whose corners are (x, y, z) for x, y, z in (0, 1), in that order.
BOX_FACES = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])


def holed(M: Mesh, k: int, seed: int = 0) -> Mesh:
    """The mesh with k faces removed (small holes), unreferenced vertices kept out."""
    from template_descriptor.mesh import remove_unreferenced_vertices

    keep = np.ones(M.n_faces, dtype=bool)
    keep[np.random.default_rng(seed).choice(M.n_faces, k, replace=False)] = False
    V, F, _ = remove_unreferenced_vertices(M.vertices, M.faces[keep])
    return Mesh(V, F, M.name)


def soup(seed: int = 0) -> Mesh:
    """A polygon soup: two open hemispheres apart, a flat sheet between them, each piece its own vertices."""
    rng = np.random.default_rng(seed)
    S = sphere_mesh(400)
    top = S.faces[(S.vertices[S.faces].mean(axis=1)[:, 2] > 0.1)]
    V1 = S.vertices.copy()
    parts_V, parts_F, off = [], [], 0
    for shift in ((-1.6, 0, 0), (1.6, 0, 0)):
        parts_V.append(V1 + shift)
        parts_F.append(top + off)
        off += V1.shape[0]
    g = np.linspace(-0.6, 0.6, 8)
    X, Y = np.meshgrid(g, g)
    Vs = np.column_stack([X.ravel(), Y.ravel(), 0.05 * rng.standard_normal(X.size)])
    idx = np.arange(64).reshape(8, 8)
    Fs = np.vstack([np.column_stack([idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel()]),
                    np.column_stack([idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()])])
    parts_V.append(Vs)
    parts_F.append(Fs + off)
    from template_descriptor.mesh import remove_unreferenced_vertices

    V, F, _ = remove_unreferenced_vertices(np.vstack(parts_V), np.vstack(parts_F))
    return Mesh(V, F, "soup")


@pytest.fixture(scope="module")
def model() -> Mesh:
    return load_mesh(SAMPLE / "1.off")


def test_auto_is_the_default_and_not_part_of_the_identity():
    est = TemplateDescriptor()
    assert est.repair == "auto" and "repair" not in est.identity()
    assert TemplateDescriptor(repair="full").identity() == est.identity()


@pytest.mark.parametrize("name", ["1.off", "101.off", "201.off", "281.off", "341.off"])
def test_clean_models_are_described_bit_identically_under_auto_and_basic(name):
    paths = [SAMPLE / name]
    kw = dict(templates=SIX, families=("template", "shape-dna", "d2"), verbose=False)
    a = TemplateDescriptor(repair="auto", **kw).transform(paths)
    b = TemplateDescriptor(repair="basic", **kw).transform(paths)
    assert a.tobytes() == b.tobytes()


def test_small_holes_are_filled_for_every_family(model):
    """A holed surface's filled surface is every family's mesh: the peers take it too (Shape-DNA on holed copies
    of Watertight retrieves as the closed originals do only filled; results/holed.md)."""
    M = holed(model, 6)
    R, C, rep = prepare(M, "auto", needs_closed=True)
    assert rep.step == "meshfix" and rep.closed_by == "meshfix" and rep.holed and is_closed_manifold(C.faces)
    assert R is M and not is_closed_manifold(R.faces) and rp.soup_mesh(R, C, rep) is C
    assert rep.kept_area >= 0.99 and rep.bbox_change < 0.01 and rep.hausdorff < 0.05
    est = TemplateDescriptor(families=("template", "shape-dna", "d2"), verbose=False)
    res = est.describe_batch([M], on_error="raise")
    S = normalize(C)  # the filled surface
    np.testing.assert_array_equal(res.family("shape-dna")[0], shape_dna(S, n=20))
    np.testing.assert_array_equal(res.family("d2")[0], d2_histogram(S, bins=64, seed=0))
    record = json.loads(res.repairs[0])
    assert record["step"] == "meshfix" and record["closed_faces"] == C.n_faces


def test_small_holes_are_filled_without_moving_a_vertex(model):
    """The least invasive step first: MeshFix's hole filling alone keeps every vertex where it was and adds
    only the patches (its cleaning, which deletes and refills regions around self-intersections, is not run)."""
    M = holed(model, 6)
    _, C, rep = prepare(M, "auto", needs_closed=True)
    assert rep.closed_by == "meshfix" and not rep.meshfix_cleaned and not rep.tried
    assert "hole filling" in rep.summary() and is_closed_manifold(C.faces)
    kept = {tuple(v) for v in C.vertices}
    assert all(tuple(v) in kept for v in M.vertices)  # bit for bit
    assert np.isclose(C.area, model.area, rtol=0.02) and C.n_faces >= M.n_faces


def test_the_remesh_follows_where_filling_leaves_the_mesh_open(model, monkeypatch):
    """MeshFix's cleaning is not a step of "auto": where hole filling leaves the mesh open, the remesh runs."""
    M = holed(model, 6)
    monkeypatch.setattr(rp, "_fill_holes_pieces", lambda V, F: (V, F))  # filling "fails": still open
    monkeypatch.setattr(rp, "_meshfix", lambda V, F: pytest.fail("MeshFix's cleaning ran under auto"))
    _, C, rep = prepare(M, "auto", needs_closed=True)
    assert rep.closed_by == "remesh" and not rep.meshfix and not rep.meshfix_cleaned and is_closed_manifold(C.faces)
    assert rep.tried == ["MeshFix's hole filling: left the mesh open"]
    assert "remesh" in rep.summary() and "MeshFix" not in rep.summary()


def test_a_non_manifold_edge_sends_the_mesh_to_the_remesh_for_every_family(model):
    """A closed model with a fin (a third face on one edge) and 6 faces removed is not a few missing faces: it is
    remeshed, and its peers take the remesh whether or not a mean-value block is asked for, so a family's block
    does not depend on the others."""
    M = holed(model, 6)
    a, b = M.faces[0, :2]
    c = int(np.argmax(np.linalg.norm(M.vertices - M.vertices[a], axis=1)))
    M = M.copy_with(faces=np.vstack([M.faces, [[a, b, c]]]))
    assert not rp.holed_surface(M.vertices, M.faces)
    _, C, rep = prepare(M, "auto", needs_closed=True)
    assert rep.step == "remesh" and is_closed_manifold(C.faces) and not rep.tried
    S = normalize(C)
    kw = dict(templates=["sphere"], verbose=False)
    alone = TemplateDescriptor(families=("shape-dna",), **kw).describe_batch([M], on_error="raise")
    both = TemplateDescriptor(families=("template", "shape-dna"), **kw).describe_batch([M], on_error="raise")
    np.testing.assert_array_equal(alone.family("shape-dna")[0], shape_dna(S, n=20))
    np.testing.assert_array_equal(both.family("shape-dna")[0], alone.family("shape-dna")[0])


def test_a_missing_face_in_a_small_closed_part_is_a_hole_not_a_soup():
    """Holes are weighed over the model: a closed body with a 12-face box beside it, one face of the box removed
    (3 open edges, a sixth of the box's edges), has its hole filled and is described as the closed model is;
    twelve such boxes are a model of many parts (the body holds under 90 % of the area): a soup, remeshed."""
    S = sphere_mesh(300)
    bV = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float) * 0.3 + (2.0, 0, 0)
    bF = BOX_FACES
    full = Mesh(np.vstack([S.vertices, bV]), np.vstack([S.faces, bF + S.n_vertices]), "body+box")
    assert is_closed_manifold(full.faces) and prepare(full, "auto", needs_closed=True)[2].step == "none"
    M = full.copy_with(faces=full.faces[:-1])  # one face of the box gone
    assert rp.holed_surface(M.vertices, M.faces)
    _, C, rep = prepare(M, "auto", needs_closed=True)
    assert rep.step == "meshfix" and not rep.meshfix_cleaned and is_closed_manifold(C.faces)
    np.testing.assert_allclose(C.area, full.area, rtol=1e-9)  # the filled hole is the missing face's triangle
    kw = dict(templates=["sphere"], families=("template",), verbose=False)
    np.testing.assert_allclose(TemplateDescriptor(**kw).describe_one(M), TemplateDescriptor(**kw).describe_one(full),
                               rtol=1e-6, atol=1e-9)
    many = Mesh(np.vstack([S.vertices] + [bV + (0, 2 * k, 0) for k in range(12)]),
                np.vstack([S.faces] + [bF[:-1] + S.n_vertices + 8 * k for k in range(12)]))
    assert rp.hole_caps(many.vertices, many.faces)[1] < rp.HOLE_CAP_AREA  # small holes...
    assert not rp.holed_surface(many.vertices, many.faces)  # ...but 13 parts, the body 66 % of the area


def test_a_part_poking_into_another_is_not_a_cavity():
    """Nesting is judged on most of a piece, not one point: a box half sunk into a sphere (a table leg in its
    top) stays outward, a box wholly inside it is a cavity and turns inward."""
    S = sphere_mesh(300)
    cube = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    bF = BOX_FACES
    for corner, cavity in (((0.8, -0.1, -0.1), False), ((-0.2, -0.2, -0.2), True)):
        bV = cube * (0.8 if not cavity else 0.4) + corner
        M = Mesh(np.vstack([S.vertices, bV]), np.vstack([S.faces, bF + S.n_vertices]))
        inside = np.mean(np.linalg.norm(bV, axis=1) < 1.0)
        assert (inside == 1.0) == cavity and (cavity or 0 < inside < 0.5)
        R, _ = rp.repair(M, "basic")
        vol = rp.signed_volume(R.vertices, R.faces[S.n_faces:])
        assert (vol < 0) == cavity and rp.signed_volume(R.vertices, R.faces[:S.n_faces]) > 0


def test_a_polygon_soup_is_remeshed_watertight_for_mean_value(monkeypatch):
    M = soup()
    R, C, rep = prepare(M, "auto", needs_closed=True)
    # decimated towards the face budget (the decimation may stop above it rather than break the surface)
    with monkeypatch.context() as m:
        m.setattr(rp, "REMESH_FACES", 10**9)
        whole = rp._remesh(M.vertices, M.faces)[1].shape[0]
    assert rep.step == "remesh" and is_closed_manifold(C.faces) and C.n_faces < whole / 4
    assert rep.kept_area >= rp.KEPT_AREA and rep.bbox_change <= rp.BBOX_CHANGE
    assert not rep.tried  # no missing faces to fill: straight to the remesh
    FV = TemplateDescriptor(templates=["sphere"], verbose=False).describe_one(M)
    assert np.isfinite(FV).all() and FV[0] > 0


def other_machine(M: Mesh, seed: int) -> Mesh:
    """The mesh as another machine's rounding might hand it over: the vertices in another order and, for odd
    seeds, the coordinates off by 1e-12 relative (tests/test_peers.py's perturbations, without ARPACK's)."""
    rng = np.random.default_rng(seed)
    p = rng.permutation(M.n_vertices)
    V = M.vertices[p]
    if seed % 2:
        V = V * (1.0 + 1e-12 * rng.standard_normal(V.shape))
    return Mesh(V, np.argsort(p)[M.faces], M.name)


def test_a_rotated_soup_gets_the_same_remesh_turned(monkeypatch):
    """The remesh is made in the model's principal-axes frame: a rotated copy's remesh is the original's remesh,
    rotated, and it is outward; made in the file's axes (the octree aligned with them) the two differ.  On this
    machine and 20 others (:func:`other_machine`).

    The bounds are in the remesh's own resolution, its mean edge length ē (about one octree leaf).  In the
    principal frame a rotated copy's coordinates differ from the original's by rounding (~1e-16 of the
    diagonal); the octree and the projection onto the soup are the same but where rounding decides a leaf,
    which moves the surface by at most that leaf: so the Hausdorff distance ``near`` is below ē (measured
    0.002–0.004 ē).  In the file's axes the octree is another grid, and the surface differs by about a leaf
    where the open pieces are thickened (``far``, measured 1.3 ē, 300 times ``near``): ``far > 3 near`` holds
    with a margin of 100.  Compared undecimated, at resolution 1,000 (6,920 faces; the frame does not depend on
    it, and it costs a tenth of the default's): decimated to 2,500 faces, both distances were the
    decimation's choices (0.016 of the diagonal between the remesh and its decimation), and the old bound
    ``near < 0.01 and far > 3 near`` held on some machines (0.0067 and 0.0154 on others)."""
    from scipy.spatial.transform import Rotation

    monkeypatch.setattr(rp, "REMESH_RESOLUTION", 1_000)
    monkeypatch.setattr(rp, "REMESH_FACES", 10**9)
    R = Rotation.from_euler("xyz", (33, -71, 12), degrees=True).as_matrix()
    bad = {}
    for seed in [None, *range(20)]:  # this machine, then the others
        M = soup() if seed is None else other_machine(soup(), seed)
        A = Mesh(*rp._remesh(M.vertices, M.faces))
        B = Mesh(*rp._remesh(M.vertices @ R.T, M.faces))
        assert is_closed_manifold(A.faces) and rp.signed_volume(A.vertices, A.faces) > 0
        assert rp.signed_volume(B.vertices, B.faces) > 0
        turned = Mesh(A.vertices @ R.T, A.faces)
        near = survival(turned, B, 0.005)[2]
        with monkeypatch.context() as m:
            m.setattr(rp, "normalization_transform", lambda V, F: (np.zeros(3), np.eye(3), 1.0))
            far = survival(turned, Mesh(*rp._remesh(M.vertices @ R.T, M.faces)), 0.005)[2]
        E = A.vertices[A.faces] - A.vertices[np.roll(A.faces, 1, axis=1)]
        edge = float(np.linalg.norm(E, axis=2).mean() / np.linalg.norm(np.ptp(A.vertices, axis=0)))
        if not (near < edge and far > 3 * near):
            bad[seed] = (near, far, edge)
    assert not bad, f"(near, far, mean edge) on {len(bad)} of 21 machines (None: this one): {bad}"


def test_the_peers_of_a_soup_take_its_remesh_with_or_without_the_template_family():
    """A soup's Shape-DNA and D2 are those of the watertight remesh (results/shapedb/peer_meshes.md), the same
    whether or not a mean-value block asked for the remesh; under "basic" they take the soup as it is."""
    M = soup()
    _, C, rep = prepare(M, "auto", needs_closed=True)
    S = normalize(C)
    want = {"shape-dna": shape_dna(S, n=20), "d2": d2_histogram(S, bins=64, seed=0)}
    for fams in (("template", "shape-dna", "d2"), ("shape-dna", "d2")):
        res = TemplateDescriptor(families=fams, templates=["sphere"], verbose=False).describe_batch([M])
        for f in ("shape-dna", "d2"):
            np.testing.assert_array_equal(res.family(f)[0], want[f])
        assert json.loads(res.repairs[0])["step"] == "remesh"
    res = TemplateDescriptor(families=("shape-dna",), repair="basic", verbose=False).describe_batch([M])
    np.testing.assert_array_equal(res.family("shape-dna")[0], shape_dna(normalize(rp.repair(M, "basic")[0]), n=20))


def test_survival_sees_a_repair_that_keeps_a_fragment(model):
    """The guitar case: a result that keeps one piece of the model is caught by the kept area and the bounding box."""
    keep = model.vertices[model.faces].mean(axis=1)[:, 0] > np.quantile(model.vertices[:, 0], 0.8)
    from template_descriptor.mesh import remove_unreferenced_vertices

    V, F, _ = remove_unreferenced_vertices(model.vertices, model.faces[keep])
    kept, change, haus = survival(model, Mesh(V, F), rp.NEAR_MESHFIX)
    assert kept < 0.5 and change > rp.BBOX_CHANGE and haus > 0.2
    kept, change, haus = survival(model, model, rp.NEAR_MESHFIX)
    assert kept == 1.0 and change == 0.0 and haus < 1e-9


def test_a_repair_that_loses_the_model_is_an_error_never_a_description(model, monkeypatch):
    """MeshFix and the remesh both return a fragment (as MeshFix did to a guitar soup): the model is refused."""
    M = holed(model, 6)
    small = sphere_mesh(200)
    frag = Mesh(small.vertices * 0.05 + model.vertices.mean(axis=0), small.faces, "frag")
    for step in ("_fill_holes", "_meshfix", "_remesh"):
        monkeypatch.setattr(rp, step, lambda V, F: (frag.vertices, frag.faces))
    with pytest.raises(MeshError, match="without losing the model") as exc:
        prepare(M, "auto", needs_closed=True)
    assert all(f"{what}: kept" in str(exc.value) for what in ("hole filling", "remesh"))
    res = TemplateDescriptor(verbose=False).describe_batch([M])
    assert not res.names and "losing the model" in res.failures[0][1]
    with pytest.raises(MeshError, match="did not keep the model"):
        rp.repair(M, "full")  # "full" refuses too


def test_a_remesh_that_keeps_most_of_the_area_is_described_loudly(model, monkeypatch, caplog):
    """Between LOST_AREA and KEPT_AREA (e.g. interior walls that a hull drops) the remesh is taken, never silently."""
    M = holed(model, 6)
    S = sphere_mesh(300)
    hull = Mesh(S.vertices * 0.5 * np.ptp(model.vertices, axis=0) + model.vertices.mean(axis=0), S.faces, "hull")
    monkeypatch.setattr(rp, "holed_surface", lambda V, F: False)
    monkeypatch.setattr(rp, "_remesh", lambda V, F: (hull.vertices, hull.faces))
    monkeypatch.setattr(rp, "survival", lambda a, b, near: (0.7, 0.01, 0.08))
    with caplog.at_level("WARNING", logger="template_descriptor.repair"):
        _, closed, rep = prepare(M, "auto", needs_closed=True)
    assert closed.n_faces == hull.n_faces and rep.step == "remesh" and rep.kept_area == 0.7
    assert rep.warnings and "70 %" in rep.warnings[0] and "warning" in rep.summary()
    assert any("70 %" in r.getMessage() for r in caplog.records if r.levelname == "WARNING")
    assert RepairReport.from_dict(json.loads(rep.to_json())).warnings == rep.warnings
    monkeypatch.setattr(rp, "survival", lambda a, b, near: (rp.LOST_AREA - 0.01, 0.01, 0.08))
    with pytest.raises(MeshError, match="without losing the model"):
        prepare(M, "auto", needs_closed=True)


def test_the_shrunken_bounding_box_alone_is_refused(model, monkeypatch):
    """A closed result covering the input's area but 20 % larger (a bad remesh) is caught by the bounding box."""
    M = holed(model, 6)
    big = Mesh((model.vertices - model.vertices.mean(0)) * 1.2 + model.vertices.mean(0), model.faces)
    for step in ("_fill_holes", "_remesh"):
        monkeypatch.setattr(rp, step, lambda V, F: (big.vertices, big.faces))
    with pytest.raises(MeshError, match="bounding box"):
        prepare(M, "auto", needs_closed=True)


@pytest.mark.parametrize("what, write, message", [
    ("a single triangle", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "at least 4 faces"),
    ("a line of collinear faces", "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 0 0\nv 4 0 0\nv 5 0 0\n"
     "f 1 2 3\nf 2 3 4\nf 3 4 5\nf 4 5 6\nf 1 3 5\n", "area"),
    ("a point set", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n", "face"),
])
def test_models_no_step_can_use_are_refused_clearly(tmp_path, what, write, message):
    p = tmp_path / "bad.obj"
    p.write_text(write)
    res = TemplateDescriptor(families=("template", "shape-dna", "d2"), verbose=False).describe_batch([p])
    assert not res.names, what
    assert message in res.failures[0][1], (what, res.failures[0][1])


def test_a_holed_query_runs_against_a_default_index_from_the_command_line(tmp_path, capsys, model):
    models = [str(SAMPLE / f"{i}.off") for i in (1, 2, 21, 22, 41, 42)]
    out = tmp_path / "i"
    assert main(["index", "build", *models, "--out", str(out), "--no-cache", "--quiet"]) == 0
    q = tmp_path / "q.off"
    save_mesh(q, holed(model, 5, seed=3))
    capsys.readouterr()
    assert main(["query", str(q), "--index", str(out), "--top", "3", "--json"]) == 0
    o = json.loads(capsys.readouterr().out)
    assert o["hits"][0]["name"] == "1" and o["repair"]["step"] == "meshfix"
    assert o["hits"][0]["repair"]["step"] == "none"  # the indexed model: as it was
    assert main(["query", str(q), "--index", str(out), "--top", "3", "--repair", "full"]) == 0  # accepted


def test_a_script_without_a_main_guard_finishes_with_two_workers(tmp_path):
    script = tmp_path / "noguard.py"
    script.write_text(textwrap.dedent(f"""
        from template_descriptor import TemplateDescriptor
        paths = {[str(SAMPLE / f"{i}.off") for i in (1, 2, 21, 22)]!r}
        X = TemplateDescriptor(n_jobs=2, verbose=False).describe_batch(paths).descriptors
        print("rows", X.shape[0])
    """))
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0 and "rows 4" in r.stdout, r.stderr[-2000:]


def test_a_worker_that_dies_is_an_error_not_a_hang(tmp_path, monkeypatch):
    """A model that kills its worker process ends the batch with a message naming the models, promptly."""
    script = tmp_path / "crash.py"
    script.write_text(textwrap.dedent(f"""
        import os, sys
        from template_descriptor import TemplateDescriptor, batch
        from template_descriptor.errors import TemplateDescriptorError
        def crash(item, which, repair):
            if str(item).endswith("21.off"):
                os._exit(3)
            return batch._compute_blocks(item, [batch._WORKER_BLOCKS[j] for j in which], repair)
        batch._compute_in_worker = crash
        paths = {[str(SAMPLE / f"{i}.off") for i in (1, 2, 21, 22)]!r}
        try:
            TemplateDescriptor(n_jobs=2, verbose=False).describe_batch(paths)
        except TemplateDescriptorError as exc:
            print("error:", exc)
            sys.exit(0)
        sys.exit(1)
    """))
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0 and "worker process died" in r.stdout, (r.stdout, r.stderr[-2000:])


def test_the_report_round_trips_and_names_its_step():
    rep = RepairReport("auto", closed_by="remesh", closed_faces=9000, kept_area=0.97, bbox_change=0.01,
                       hausdorff=0.03)
    d = json.loads(rep.to_json())
    assert d["step"] == "remesh" and RepairReport.from_dict(d) == rep
    assert "watertight remesh" in rep.summary()
    assert RepairReport("auto").step == "none" and RepairReport.from_dict(RepairReport("auto").to_dict()).step == "none"


def test_a_closed_model_of_several_pieces_with_small_holes_is_closed_piece_by_piece(model):
    """Two copies of a model apart, one with 5 faces removed: MeshFix on the open piece only; both pieces kept."""
    far = Mesh(model.vertices + [3 * np.ptp(model.vertices[:, 0]), 0, 0], model.faces)
    holes = holed(far, 5)
    M = Mesh(np.vstack([model.vertices, holes.vertices]),
             np.vstack([model.faces, holes.faces + model.n_vertices]), "two")
    _, C, rep = prepare(M, "auto", needs_closed=True)
    assert rep.step == "meshfix" and is_closed_manifold(C.faces) and rep.kept_area >= 0.99
    np.testing.assert_array_equal(C.vertices[:model.n_vertices], model.vertices)  # the closed piece untouched
    np.testing.assert_array_equal(C.faces[:model.n_faces], model.faces)


def test_a_few_missing_faces_of_a_small_mesh_are_holes_not_a_soup():
    """A 320-face closed mesh with 5 faces removed has its holes filled (a few missing faces, not a soup)."""
    S = sphere_mesh(162)
    M = holed(S, 5, seed=3)
    assert M.n_faces < 400
    _, C, rep = prepare(M, "auto", needs_closed=True)
    assert rep.step == "meshfix" and is_closed_manifold(C.faces)


def test_nesting_depth_counts_every_enclosing_piece():
    """Three concentric spheres and one beside them: depths 0, 1, 2 and 0, so "basic" turns the outer sphere
    and the inner one outward and the middle one (a cavity wall) inward, whatever their input orientation."""
    parts = [(1.0, (0, 0, 0)), (0.6, (0, 0, 0)), (0.3, (0, 0, 0)), (0.3, (3.0, 0, 0))]
    Vs, Fs, off = [], [], 0
    for k, (r, c) in enumerate(parts):
        S = sphere_mesh(200 + 10 * k, radius=r)
        Vs.append(S.vertices + c)
        Fs.append((S.faces[:, ::-1] if k % 2 == 0 else S.faces) + off)  # some pieces inside out
        off += S.n_vertices
    V, F = np.vstack(Vs), np.vstack(Fs)
    patch = np.repeat(np.arange(len(parts)), [f.shape[0] for f in Fs])
    assert rp._nesting_depths(V, {k: F[patch == k] for k in range(len(parts))}) == {0: 0, 1: 1, 2: 2, 3: 0}
    R, _ = rp.repair(Mesh(V, F), "basic")
    vols = [rp.signed_volume(R.vertices, R.faces[patch == k]) for k in range(len(parts))]
    assert vols[0] > 0 and vols[1] < 0 and vols[2] > 0 and vols[3] > 0


def test_the_decimated_remesh_stays_closed_and_manifold(monkeypatch):
    """Where the quadric decimation folds two faces onto the same three vertices, the fold (no area) is dropped and
    the rest kept as it came; where it leaves another non-manifold edge, libigl's link-condition collapse is used."""
    S = sphere_mesh(600)
    a, b = S.faces[0, :2]
    far = int(np.argmax(np.linalg.norm(S.vertices - S.vertices[a], axis=1)))
    fold = np.array([[a, b, far], [a, far, b]])  # edge a-b gets four faces; b-far and far-a two each
    monkeypatch.setattr(rp, "decimate", lambda V, F, n: (S.vertices, np.vstack([S.faces, fold])))
    V, F = rp._decimate_closed(S.vertices, S.faces, 1000)
    np.testing.assert_array_equal(F, S.faces)
    fin = np.array([[a, b, far]])  # a third face on edge a-b, not a fold: the fallback decimates the input
    monkeypatch.setattr(rp, "decimate", lambda V, F, n: (S.vertices, np.vstack([S.faces, fin])))
    V, F = rp._decimate_closed(S.vertices, S.faces, 500)
    assert is_closed_manifold(F) and F.shape[0] <= 500 and rp.signed_volume(V, F) > 0


# ------------------------------------------------------------ holed surfaces and soups


def _cut(M: Mesh, keep_face) -> Mesh:
    from template_descriptor.mesh import remove_unreferenced_vertices

    V, F, _ = remove_unreferenced_vertices(M.vertices, M.faces[keep_face])
    return Mesh(V, F, M.name)


def test_hole_caps_are_the_flat_caps_over_the_boundary_loops():
    """Exact values: the unit cube less one triangle (area 1/2) has one loop, caps 0.5 / 5.5; the unit square
    (two triangles) is all cap; two opposite triangles removed are two loops; a closed mesh has none."""
    V = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    assert rp.hole_caps(V, BOX_FACES) == (0, 0.0)
    loops, caps = rp.hole_caps(V, BOX_FACES[1:])
    assert loops == 1 and caps == pytest.approx(0.5 / 5.5, rel=1e-12)
    loops, caps = rp.hole_caps(V, np.delete(BOX_FACES, [0, 2], axis=0))
    assert loops == 2 and caps == pytest.approx(1.0 / 5.0, rel=1e-12)
    assert rp.hole_caps(V, BOX_FACES[:2]) == (1, pytest.approx(1.0, rel=1e-12))  # a sheet: its own area


def test_a_holed_surface_is_told_from_a_soup_by_its_caps():
    """Holes and a cut-off end are a holed surface; a bowl (a hemisphere: caps half its area), an open sheet, a
    soup and a mesh with a non-manifold edge are not."""
    S = sphere_mesh(800)
    z = S.vertices[S.faces].mean(axis=1)[:, 2]
    rng = np.random.default_rng(0)
    holes = np.ones(S.n_faces, dtype=bool)
    holes[rng.choice(S.n_faces, 20, replace=False)] = False
    scan = _cut(S, holes & (z < 0.9))  # 20 holes and the top cut off
    assert rp.holed_surface(scan.vertices, scan.faces)
    loops, caps = rp.hole_caps(scan.vertices, scan.faces)
    assert loops >= 15 and caps < rp.HOLE_CAP_AREA
    bowl = _cut(S, z < 0)
    assert rp.hole_caps(bowl.vertices, bowl.faces)[1] == pytest.approx(0.5, abs=0.02)  # π r² over 2π r²
    assert not rp.holed_surface(bowl.vertices, bowl.faces)
    M = soup()
    assert not rp.holed_surface(M.vertices, M.faces)
    fin = scan.copy_with(faces=np.vstack([scan.faces, [[*scan.faces[0, :2], int(np.argmin(scan.vertices[:, 2]))]]]))
    assert not rp.holed_surface(fin.vertices, fin.faces)


def test_a_scan_with_many_holes_keeps_its_intrinsic_descriptor():
    """A holed surface with more open edges than the old "few missing faces" line (30): every hole is filled, for
    the mean-value mapping and for the peers, never remeshed (the remesh is for soups).  Left open, without the
    cut-off top, the holes alone (3 % of the faces, one face each) lower the 20 eigenvalues (free boundaries
    lower a spectrum) by under 8 % each, 5 % on average (6.4 % and 4 % here)."""
    S = sphere_mesh(1500)
    z = S.vertices[S.faces].mean(axis=1)[:, 2]
    keep = np.ones(S.n_faces, dtype=bool)
    keep[np.random.default_rng(1).choice(S.n_faces, 90, replace=False)] = False
    scan = _cut(S, keep & (z < 0.95))
    n_open = td.mesh.edge_manifold_report(scan.faces)["boundary_edges"]
    assert n_open > 100
    R, C, rep = prepare(scan, "auto", needs_closed=True, closes_soups=True)
    assert rep.holed and rep.closed_by == "meshfix" and is_closed_manifold(C.faces) and not rep.tried
    assert rp.soup_mesh(R, C, rep) is C
    res = TemplateDescriptor(families=("template", "shape-dna", "d2"), templates=["sphere"],
                             verbose=False).describe_batch([scan], on_error="raise")
    np.testing.assert_array_equal(res.family("shape-dna")[0], shape_dna(normalize(C), n=20))
    np.testing.assert_array_equal(res.family("d2")[0], d2_histogram(normalize(C), bins=64, seed=0))
    assert json.loads(res.repairs[0])["holed"] is True
    holes = _cut(S, keep)
    change = shape_dna(holes, weighting="raw") / shape_dna(S, weighting="raw") - 1
    assert np.all(change < 0) and -change.min() < 0.08 and -change.mean() < 0.05, change


def test_the_peers_of_a_holed_surface_take_it_as_it_is_where_filling_fails(monkeypatch):
    """Where hole filling cannot close a holed surface, the mean-value mapping gets the remesh, but the peers
    take the scan as it is (Shape-DNA with a Neumann boundary at the holes): the remesh is for soups."""
    S = sphere_mesh(600)
    keep = np.ones(S.n_faces, dtype=bool)
    keep[np.random.default_rng(2).choice(S.n_faces, 40, replace=False)] = False
    scan = _cut(S, keep)
    monkeypatch.setattr(rp, "_fill_holes_pieces", lambda V, F: (V, F))  # filling "fails"
    for needs_closed in (True, False):  # the peers' mesh is the same with or without a mean-value block
        R, C, rep = prepare(scan, "auto", needs_closed=needs_closed, closes_soups=True)
        assert rep.holed and rep.closed_by == "remesh" and rp.soup_mesh(R, C, rep) is R


def test_holes_meshfix_leaves_open_are_fanned():
    """Two holes that touch at a vertex (two boundary edges in and two out there): each loop gets its own fan, so
    the result is closed, edge-manifold and consistently oriented, with the input's faces and vertices kept."""
    S = sphere_mesh(400)
    v = int(np.argmax(S.vertices[:, 2]))
    ring = np.flatnonzero((S.faces == v).any(axis=1))  # the faces around the top vertex
    drop = ring[[0, len(ring) // 2]]  # two of them, opposite: two holes through v
    M = _cut(S, ~np.isin(np.arange(S.n_faces), drop))
    assert not is_closed_manifold(M.faces)
    V, F = rp._fan_fill(M.vertices, M.faces)
    assert is_closed_manifold(F) and V.shape[0] == M.n_vertices + 2 and F.shape[0] == M.n_faces + 6
    np.testing.assert_array_equal(F[:M.n_faces], M.faces)
    assert rp.signed_volume(V, F) == pytest.approx(rp.signed_volume(S.vertices, S.faces), rel=0.01)


def _slit_torus(nu: int = 32, nv: int = 12, slit: tuple[int, int] = (2, 7)) -> Mesh:
    """A closed grid torus cut open along part of one seam: the faces of its last column use copies of the seam
    vertices strictly inside rows ``slit`` (the same positions), so the boundary is one slit whose two sides
    coincide (cap exactly 0)."""
    u, v = np.meshgrid(np.arange(nu) / nu, np.arange(nv) / nv, indexing="ij")
    r = 2 + 0.7 * np.cos(2 * np.pi * v)
    V = np.column_stack([(r * np.cos(2 * np.pi * u)).ravel(), (r * np.sin(2 * np.pi * u)).ravel(),
                         (0.7 * np.sin(2 * np.pi * v)).ravel()])
    i = np.arange(nu * nv).reshape(nu, nv)
    a, b = i, np.roll(i, -1, axis=0)
    c, d = np.roll(a, -1, axis=1), np.roll(b, -1, axis=1)
    F = np.vstack([np.column_stack([a.ravel(), b.ravel(), d.ravel()]), np.column_stack([a.ravel(), d.ravel(),
                                                                                           c.ravel()])])
    inner = np.arange(slit[0] + 1, slit[1])  # seam rows whose vertex gets a copy
    copy = np.arange(nu * nv, nu * nv + inner.size)
    last = np.isin(F, i[nu - 1]).any(axis=1)  # faces of the last column (they meet the seam column 0)
    Fl = F[last]
    for j, k in zip(inner, copy):
        Fl[Fl == i[0, j]] = k
    F[last] = Fl
    return Mesh(np.vstack([V, V[i[0, inner]]]), F)


def test_modelled_holes_are_openings_slits_and_round_cutouts_not_a_scanners():
    """A cup's mouth (one cap over 5 % of the area) and a slit (a seam left open: its quotient 4π·cap / length²
    is 0) look modelled; single missing faces and a ragged cut-off end, as a scanner leaves them, do not.  The
    loops' caps and perimeters are exact on the cube less one triangle."""
    V = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    B = rp._boundary_edges(BOX_FACES[1:], 8)
    cap, length = rp._loops(V, BOX_FACES[1:], B)
    np.testing.assert_allclose(cap, [0.5], rtol=1e-12)
    np.testing.assert_allclose(length, [2 + np.sqrt(2)], rtol=1e-12)
    assert not rp.modelled_holes(V, BOX_FACES)  # closed
    S = sphere_mesh(800)
    z = S.vertices[S.faces].mean(axis=1)[:, 2]
    cup = _cut(S, z < 0.6)  # the mouth: π·0.8² over 4π, 16 % of the area
    assert rp.holed_surface(cup.vertices, cup.faces) and rp.modelled_holes(cup.vertices, cup.faces)
    torus = _slit_torus()
    assert td.mesh.edge_manifold_report(torus.faces)["boundary_edges"] == 2 * 5  # 5 seam edges, both sides
    assert rp.hole_caps(torus.vertices, torus.faces) == (1, pytest.approx(0.0, abs=1e-12))
    assert rp.holed_surface(torus.vertices, torus.faces) and rp.modelled_holes(torus.vertices, torus.faces)
    keep = np.ones(S.n_faces, dtype=bool)
    keep[np.random.default_rng(0).choice(S.n_faces, 20, replace=False)] = False
    scan = _cut(S, keep & (z < 0.9))  # 20 single-face holes and a ragged cut-off top
    assert rp.holed_surface(scan.vertices, scan.faces) and not rp.modelled_holes(scan.vertices, scan.faces)


def test_the_peers_of_a_surface_with_modelled_holes_take_its_remesh():
    """A cup: the mean-value mapping gets its mouth filled; its peers the watertight remesh, as a soup's peers
    (on shapedb-dev they retrieve better so: results/holed.md); the record says so per family."""
    S = sphere_mesh(800)
    cup = _cut(S, S.vertices[S.faces].mean(axis=1)[:, 2] < 0.6)
    R, C, rep = prepare(cup, "auto", needs_closed=True, closes_soups=True)
    assert rep.holed and rep.modelled and rep.closed_by == "meshfix" and is_closed_manifold(C.faces)
    P = rp.soup_mesh(R, C, rep)
    assert P is not C and P is not R and is_closed_manifold(P.faces)
    assert survival(R, P, rp.NEAR_REMESH)[0] >= rp.KEPT_AREA
    res = TemplateDescriptor(families=("template", "shape-dna", "d2"), templates=["sphere"],
                             verbose=False).describe_batch([cup], on_error="raise")
    rec = RepairReport.from_dict(json.loads(res.repairs[0]))
    assert rec.modelled and rec.meshes == {"template": "holes filled", "shape-dna": "remeshed", "d2": "remeshed"}
    np.testing.assert_array_equal(res.family("shape-dna")[0], shape_dna(normalize(P), n=20))


def test_the_peers_remesh_is_made_only_for_the_peers(monkeypatch):
    """Described with the template family alone, a surface with modelled holes gets its holes filled and no
    remesh is made (the remesh is the peers' mesh only)."""
    S = sphere_mesh(800)
    cup = _cut(S, S.vertices[S.faces].mean(axis=1)[:, 2] < 0.6)

    def no_remesh(V, F):
        raise AssertionError("the remesh was made for a family that does not take it")

    monkeypatch.setattr(rp, "_remesh", no_remesh)
    res = TemplateDescriptor(families=("template",), templates=["sphere"], verbose=False).describe_batch(
        [cup], on_error="raise")
    rec = RepairReport.from_dict(json.loads(res.repairs[0]))
    assert rec.modelled and rec.meshes == {"template": "holes filled"}
