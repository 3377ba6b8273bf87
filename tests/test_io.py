"""Mesh readers (template_descriptor.io): agreement with libigl, every format, and malformed files refused by line."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

import template_descriptor as td
from template_descriptor.errors import MeshError, MeshFormatError
from template_descriptor.io import MESH_SUFFIXES, load_mesh, read_mesh_arrays, save_mesh, weld_exact
from template_descriptor.mesh import edge_manifold_report, is_closed_manifold

SAMPLE = Path(td.__file__).parent / "sample"
SAMPLE_FILES = sorted(SAMPLE.glob("*.off"))
TETRA_V = "0 0 0\n1 0 0\n0 1 0\n0 0 1\n"


def _write(tmp_path: Path, name: str, text: str | bytes) -> Path:
    p = tmp_path / name
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    return p


def test_sample_is_bundled():
    assert len(SAMPLE_FILES) >= 10


@pytest.mark.parametrize("path", SAMPLE_FILES[::4], ids=lambda p: p.name)
def test_off_reader_bit_identical_to_libigl(path):
    """The OFF reader gives the very arrays libigl's reader gave before (descriptors stay bit-identical)."""
    import igl

    V0, F0 = igl.read_triangle_mesh(str(path))
    V1, F1 = read_mesh_arrays(path)
    assert V1.dtype == np.float64 and F1.dtype == np.int64
    assert V0.tobytes() == V1.tobytes() and np.array_equal(F0, F1)


def test_off_comments_colours_and_counts_on_one_line(tmp_path):
    p = _write(tmp_path, "c.off", "OFF 4 4 0 # counts here\n# a comment\n" + TETRA_V.replace("\n", " 0.5 0.5 0.5\n", 1)
               + "3 0 2 1 255 0 0\n3 0 1 3\n3 0 3 2\n3 1 2 3\n")
    M = load_mesh(p)
    assert M.n_faces == 4 and is_closed_manifold(M.F) and M.V[0].tolist() == [0.0, 0.0, 0.0]


MALFORMED = {
    # name: (file name, text, message fragment)
    "off-2^40": ("a.off", f"OFF\n4 4 0\n{TETRA_V}3 0 2 1\n3 0 1 3\n3 0 3 {2**40}\n3 1 2 3\n", str(2**40)),
    "off-2^64": ("a.off", f"OFF\n4 4 0\n{TETRA_V}3 0 2 1\n3 0 1 3\n3 0 3 {2**64}\n3 1 2 3\n", "face indices"),
    "off-negative": ("a.off", f"OFF\n4 4 0\n{TETRA_V}3 0 2 1\n3 0 1 3\n3 0 3 -2\n3 1 2 3\n", "found -2"),
    "off-two-vertex-face": ("a.off", f"OFF\n4 4 0\n{TETRA_V}3 0 2 1\n2 0 1\n3 0 3 2\n3 1 2 3\n", "at least 3"),
    "off-3-1-0-four-vertices": ("a.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n", "line 6: a face needs"),
    "off-fewer-indices": ("a.off", f"OFF\n4 4 0\n{TETRA_V}3 0 2 1\n4 0 1 3\n3 0 3 2\n3 1 2 3\n", "announces 4"),
    "off-two-coordinates": ("a.off", "OFF\n4 4 0\n0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n",
                            "3 coordinates"),
    "off-float-index": ("a.off", f"OFF\n4 4 0\n{TETRA_V}3 0 2 1\n3 0 1 3\n3 0 3 2.5\n3 1 2 3\n", "not an integer"),
    "off-underscore": ("a.off", "OFF\n4 4 0\n0 0 1_0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n",
                       "not a number"),
    "off-huge-counts": ("a.off", "OFF\n900000000 1 0\n0 0 0\n", "limit"),
    "off-truncated": ("a.off", "OFF\n4 4 0\n0 0 0\n1 0 0\n", "truncated"),
    "off-garbage": ("a.off", "garbage\n1 2 3\n", "'OFF'"),
    "off-binary": ("a.off", b"OFF\n\x00\x01\x02" * 10, "binary"),
    "obj-two-vertex-face": ("a.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2\n", "line 5: a face needs at least 3"),
    "obj-2^40": ("a.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 1099511627776\n", "refers to no vertex"),
    "obj-relative-out-of-range": ("a.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -1 -2 -4\n", "refers to no vertex"),
    "obj-zero-index": ("a.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "start at 1"),
    "obj-junk-statement": ("a.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nhello world\nf 1 2 3\n", "unknown OBJ statement"),
    "ply-2^40": ("a.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                 "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
                 f"0 0 0\n1 0 0\n0 1 0\n3 0 1 {2**40}\n", "line 13"),
    "ply-two-vertex-face": ("a.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                            "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
                            "0 0 0\n1 0 0\n0 1 0\n2 0 1\n", "at least 3"),
    "ply-no-header-end": ("a.ply", "ply\nformat ascii 1.0\nelement vertex 3\n", "end_header"),
    "stl-garbage": ("a.stl", "this is no stl\n", "not an STL"),
    "stl-ascii-two-vertex-facet": ("a.stl", "solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n"
                                   "endloop\nendfacet\nendsolid x\n", "2 vertices"),
    "glb-garbage": ("a.glb", b"glTF\x02\x00\x00\x00garbage-garbage", "cannot be read as GLB"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_files_are_refused_with_the_reason(tmp_path, case):
    name, text, fragment = MALFORMED[case]
    p = _write(tmp_path, name, text)
    with pytest.raises(MeshFormatError) as info:
        load_mesh(p)
    msg = str(info.value)
    assert str(p) in msg and fragment in msg


def test_binary_ply_index_checked_and_truncation(tmp_path):
    head = (b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            b"property float z\nelement face 1\nproperty list uchar uint vertex_indices\nend_header\n")
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], "<f4").tobytes()
    good = head + verts + struct.pack("<BIII", 3, 0, 1, 2)
    M = load_mesh(_write(tmp_path, "g.ply", good))
    assert M.F.tolist() == [[0, 1, 2]]
    with pytest.raises(MeshFormatError, match="outside 0..2"):
        load_mesh(_write(tmp_path, "b.ply", head + verts + struct.pack("<BIII", 3, 0, 1, 7)))
    with pytest.raises(MeshFormatError, match="truncated"):
        load_mesh(_write(tmp_path, "t.ply", good[:-3]))
    # A quad in a binary file takes the general path and is fan-triangulated.
    quad = head.replace(b"vertex 3", b"vertex 4") + np.vstack([np.frombuffer(verts, "<f4").reshape(3, 3),
                                                                [[1, 1, 0]]]).astype("<f4").tobytes()
    M = load_mesh(_write(tmp_path, "q.ply", quad + struct.pack("<BIIII", 4, 0, 1, 3, 2)))
    assert M.F.tolist() == [[0, 1, 3], [0, 3, 2]]


def test_unknown_format_names_the_file(tmp_path):
    p = _write(tmp_path, "m.dae", "1 2 3\n")
    with pytest.raises(MeshFormatError, match=r"m\.dae: unknown mesh format '\.dae'.*point clouds: \.xyz, \.pts"):
        load_mesh(p)
    assert ".glb" in MESH_SUFFIXES and ".gltf" in MESH_SUFFIXES


CUBE_QUADS = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
CUBE_V = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]]


def _cube_files(tmp_path: Path) -> list[Path]:
    vtext = "".join(f"{x} {y} {z}\n" for x, y, z in CUBE_V)
    off = "OFF\n8 6 0\n" + vtext + "".join("4 " + " ".join(map(str, q)) + "\n" for q in CUBE_QUADS)
    obj = "".join(f"v {x} {y} {z}\n" for x, y, z in CUBE_V) + "".join(
        "f " + " ".join(f"{i + 1}/{i + 1}" for i in q) + "\n" for q in CUBE_QUADS)
    ply = ("ply\nformat ascii 1.0\nelement vertex 8\nproperty float x\nproperty float y\nproperty float z\n"
           "element face 6\nproperty list uchar int vertex_indices\nend_header\n" + vtext
           + "".join("4 " + " ".join(map(str, q)) + "\n" for q in CUBE_QUADS))
    return [_write(tmp_path, "c.off", off), _write(tmp_path, "c.obj", obj), _write(tmp_path, "c.ply", ply)]


def test_quads_and_polygons_are_triangulated(tmp_path):
    for p in _cube_files(tmp_path):
        M = load_mesh(p)
        assert M.n_faces == 12 and is_closed_manifold(M.F), p
        assert M.area == pytest.approx(6.0)
    # A hexagon (polygon with 6 corners) in OBJ gives 4 triangles of the fan from its first corner.
    hexa = "".join(f"v {np.cos(t):.6f} {np.sin(t):.6f} 0\n" for t in np.linspace(0, 2 * np.pi, 7)[:-1])
    M = load_mesh(_write(tmp_path, "h.obj", hexa + "f 1 2 3 4 5 6\n"))
    assert M.F.tolist() == [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]]


def test_obj_relative_indices(tmp_path):
    M = load_mesh(_write(tmp_path, "r.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\n"))
    assert M.F.tolist() == [[0, 1, 2]]


@pytest.fixture(scope="module")
def model():
    return load_mesh(SAMPLE / "1.off")


@pytest.mark.parametrize("fmt", ["glb", "gltf", "ply-binary", "stl-binary", "stl-ascii", "obj", "ply", "stl"])
def test_other_formats_read_back_closed(tmp_path, model, fmt):
    """Every format gives the same closed mesh back (STL and glTF welded), up to float32 rounding."""
    trimesh = pytest.importorskip("trimesh")
    t = trimesh.Trimesh(model.V, model.F, process=False)
    if fmt in ("glb", "gltf"):
        p = tmp_path / f"m.{fmt}"
        t.export(p)
    elif fmt == "ply-binary":
        p = tmp_path / "m.ply"
        t.export(p, encoding="binary")
    elif fmt == "stl-binary":
        p = tmp_path / "m.stl"
        t.export(p)
    elif fmt == "stl-ascii":
        p = tmp_path / "m.stl"
        t.export(p, file_type="stl_ascii")
    else:
        p = save_mesh(tmp_path / f"m.{fmt}", model)  # libigl's writers
    M = load_mesh(p)
    assert M.n_vertices == model.n_vertices and M.n_faces == model.n_faces
    assert not any(edge_manifold_report(M.F).values())
    if not fmt.startswith("stl"):  # STL orders vertices by first use, the others keep the file's order
        assert np.array_equal(M.F, model.F)
        assert np.abs(M.V - model.V).max() < 1e-6 * np.abs(model.V).max()


def test_stl_is_welded_on_load(tmp_path, model):
    p = save_mesh(tmp_path / "m.stl", model)
    V, F = read_mesh_arrays(p)
    assert V.shape[0] == model.n_vertices and is_closed_manifold(F)


def test_weld_exact_properties():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [-0.0, 0, 0], [0, 1, 0]], float)
    F = np.array([[0, 1, 2], [4, 3, 5]])
    W, G, n = weld_exact(V, F)
    assert n == 3 and W.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0]] and G.tolist() == [[0, 1, 2], [0, 1, 2]]
    np.testing.assert_array_equal(W[G], V[F] + 0.0)  # every corner keeps its position
    V2, F2, n2 = weld_exact(W, G)
    assert n2 == 0 and V2 is W and F2 is G  # nothing to weld: the same arrays back


def test_zero_area_mesh_refused(tmp_path):
    p = _write(tmp_path, "z.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n2 0 0\n3 0 1 2\n")
    with pytest.raises(MeshError, match="zero area"):
        load_mesh(p)


def test_folder_files_of_other_formats_are_named_not_skipped_silently(tmp_path, caplog, model):
    from template_descriptor.datasets import collect_mesh_paths

    save_mesh(tmp_path / "a.off", model)
    (tmp_path / "b.glb").write_bytes(b"")  # a readable suffix: kept, the batch reports it if it fails
    (tmp_path / "c.xyz").write_text("1 2 3\n")  # a point cloud: kept too
    (tmp_path / "d.dae").write_text("1 2 3\n")
    with caplog.at_level("WARNING"):
        found = collect_mesh_paths([str(tmp_path)])
    assert [p.name for p in found] == ["a.off", "b.glb", "c.xyz"]
    assert "left out 1 files" in caplog.text and ".dae 1" in caplog.text


_OFF_BODY = "0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n"


@pytest.mark.parametrize("text", [
    "OFF\n4 4 0\n" + _OFF_BODY,
    "OFF 4 4 0\n" + _OFF_BODY,
    "OFF4 4 0\n" + _OFF_BODY,
    "OFF\r\n4 4 0\r\n" + _OFF_BODY.replace("\n", "\r\n"),
    "OFF\n\n4 4 0\n\n" + _OFF_BODY.replace("1 0 0\n", "1 0 0\n\n  \n"),
    "OFF\n4 4 0\n" + _OFF_BODY.replace("0 1 0", "0.0e0 1.0E+00 -0."),
    "\n  \nOFF\n4 4 0\n" + _OFF_BODY,  # blank lines before the header
    "OFF\n4 4 0\n" + _OFF_BODY.rstrip("\n"),  # no newline at the end
    "OFF\n4\t4 0\n" + _OFF_BODY.replace(" ", "\t") + "\n \n\n",  # tabs, trailing blank lines
])
def test_off_fast_path_reads_what_the_line_reader_reads(tmp_path, text):
    from template_descriptor.io import _off_fast, _off_slow

    p = tmp_path / "t.off"
    p.write_text(text)
    fast = _off_fast(p, text)
    assert fast is not None
    slow = _off_slow(p, text)
    np.testing.assert_array_equal(fast[0], slow[0])
    np.testing.assert_array_equal(fast[1], slow[1])


@pytest.mark.parametrize("body", [
    _OFF_BODY.replace("1 0 0\n", "1 0 0 5\n"),  # 4 numbers on a vertex line
    _OFF_BODY.replace("1 0 0\n", "1 0\n"),  # 2
    _OFF_BODY.replace("3 0 2 1", "4 0 2 1"),  # not a triangle
    _OFF_BODY.replace("3 0 2 1", "3 0 2"),  # too short
    _OFF_BODY.replace("3 0 2 1", "3 0 2 9"),  # index out of range
    _OFF_BODY.replace("3 0 2 1", "3 0 -2 1"),  # negative
    _OFF_BODY.replace("3 0 2 1", "3 0 2 1099511627776"),  # 2^40
    _OFF_BODY.replace("0 0 1", "0 0 x"),  # not a number
    _OFF_BODY + "3 0 1 2\n",  # more faces than the header says
    _OFF_BODY.rsplit("3 1 2 3", 1)[0],  # fewer
])
def test_off_fast_path_leaves_malformed_files_to_the_line_reader(tmp_path, body):
    from template_descriptor.io import _off_fast

    text = "OFF\n4 4 0\n" + body
    p = tmp_path / "t.off"
    p.write_text(text)
    assert _off_fast(p, text) is None


def test_obj_fast_path_matches_line_reader(tmp_path, monkeypatch):
    """The NumPy OBJ reader gives the line reader's bits (CRLF, tabs, vt/vn, i/t/n indices, groups, comments)."""
    from template_descriptor import io as tio

    rng = np.random.default_rng(0)
    V = rng.normal(size=(50, 3))
    F = rng.integers(1, 51, size=(80, 3))
    lines = ["# made here", "mtllib m.mtl", "o thing"]
    lines += [f"v\t{float(x)!r} {y:.17g}  {z:.6e}" for x, y, z in V]
    lines += ["vt 0.5 0.5", "vn 0 0 1", "", "g part", "usemtl a"]
    lines += [f"f {a}/1/1 {b}//1 {c}" for a, b, c in F]
    path = _write(tmp_path, "f.obj", "\r\n".join(lines) + "\r\n")
    text = tio._text(path, "OBJ")
    fast = tio._obj_fast(path, text)
    assert fast is not None
    monkeypatch.setattr(tio, "_obj_fast", lambda p, t: None)
    slow = tio._read_obj(path)
    assert np.array_equal(fast[0], slow[0]) and np.array_equal(fast[1], slow[1]) and fast[1].dtype == slow[1].dtype
    assert np.array_equal(fast[1], F - 1)
