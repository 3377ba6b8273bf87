"""Point files (template_descriptor.point_io): CSV, XYZ and PTS text, PCD (ASCII, binary), LAS and LAZ."""

from __future__ import annotations

import builtins

import numpy as np
import pytest

from template_descriptor.datasets import collect_mesh_paths
from template_descriptor.errors import MeshFormatError, TemplateDescriptorError
from template_descriptor.io import MODEL_SUFFIXES, load_model
from template_descriptor.point_io import POINT_SUFFIXES
from template_descriptor.points import PointCloud

RNG = np.random.default_rng(7)
P = RNG.normal(size=(300, 3))


def _pcd_header(fields, sizes, types, counts, n, data, width=None, height=1):
    return (f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {' '.join(fields)}\n"
            f"SIZE {' '.join(map(str, sizes))}\nTYPE {' '.join(types)}\nCOUNT {' '.join(map(str, counts))}\n"
            f"WIDTH {width or n}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n")


def test_every_point_suffix_is_a_model_suffix_and_a_folder_finds_them(tmp_path):
    assert set(POINT_SUFFIXES) >= {".xyz", ".pts", ".csv", ".pcd", ".las", ".laz"}
    assert set(POINT_SUFFIXES) <= set(MODEL_SUFFIXES)
    for suffix in (".csv", ".pcd", ".xyz"):
        (tmp_path / f"a{suffix}").write_text("1 2 3\n")
    (tmp_path / "notes.txt").write_text("not a model")
    assert sorted(p.suffix for p in collect_mesh_paths([tmp_path])) == [".csv", ".pcd", ".xyz"]


def test_csv_with_a_header_takes_the_named_columns(tmp_path):
    f = tmp_path / "scan.csv"
    f.write_text("id,intensity,X,Y,Z,label\n" + "".join(f"{i},0.5,{x!r},{y!r},{z!r},wall\n"
                                                         for i, (x, y, z) in enumerate(P.tolist())))
    C = load_model(f)
    assert isinstance(C, PointCloud) and C.name == "scan"
    np.testing.assert_array_equal(C.points, P)
    # no header: the first three columns; semicolons too
    g = tmp_path / "plain.csv"
    g.write_text("".join(f"{x!r};{y!r};{z!r}\n" for x, y, z in P.tolist()))
    np.testing.assert_array_equal(load_model(g).points, P)
    # a header naming other columns: the first three, as without a header
    h = tmp_path / "enu.csv"
    h.write_text("east,north,up\n" + "".join(f"{x!r},{y!r},{z!r}\n" for x, y, z in P.tolist()))
    np.testing.assert_array_equal(load_model(h).points, P)


@pytest.mark.parametrize("text, why", [
    ("x,y\n1,2\n3,4\n5,6\n7,8\n", "line 1: the header row 'x y' names no x, y and z"),
    ("x,y,z\n1,2,3\n1,2\n", "line 3: a point needs x y z"),
    ("x,y,z\n1,2,3\n1,b,3\n", "line 3: x y z must be numbers"),
    ("x,y,z\n1,2,3\n1,2,inf\n", "line 3: a coordinate is not finite"),
    ("x,y,z\n", "no points were read"),
    ("x,y,z\n1,2,3\n// a comment\n1,2,nan\n", "line 4: a coordinate is not finite"),
])
def test_a_bad_csv_is_refused_with_its_line(tmp_path, text, why):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(MeshFormatError, match=f"bad.csv.*{why}"):
        load_model(f)


def test_the_fast_and_the_line_by_line_text_paths_agree(tmp_path):
    """A ``//`` comment sends a file down the line-by-line path; both give the same points, bit for bit."""
    rows = "".join(f"{x!r} {y!r} {z!r} 1 2 3\n" for x, y, z in P.tolist())
    fast, slow = tmp_path / "fast.xyz", tmp_path / "slow.xyz"
    fast.write_text("# scanner A\n" + rows)
    slow.write_text("// scanner A\n" + rows)
    a, b = load_model(fast).points, load_model(slow).points
    assert a.tobytes() == b.tobytes()
    np.testing.assert_array_equal(a, P)


@pytest.mark.parametrize("mode", ["ascii", "binary"])
def test_pcd_ascii_and_binary_with_extra_fields_and_nan_points(tmp_path, mode):
    """x, y, z found by name among other fields (a 3-vector normal, a packed colour); the NaN points of an
    organized cloud are dropped."""
    Q = P.astype(np.float32)
    Q[[5, 17]] = np.nan
    fields, sizes, types, counts = ["normal", "x", "y", "z", "rgb"], [4, 4, 4, 8, 4], ["F", "F", "F", "F", "U"], \
        [3, 1, 1, 1, 1]
    head = _pcd_header(fields, sizes, types, counts, len(Q), mode, width=len(Q) // 2, height=2)
    f = tmp_path / f"{mode}.pcd"
    if mode == "ascii":
        rows = Q.astype(np.float64).tolist()
        f.write_text(head + "".join(f"0 0 1 {x!r} {y!r} {z!r} 4278190080\n" for x, y, z in rows))
    else:
        rec = np.zeros(len(Q), dtype=[("n", "<f4", (3,)), ("x", "<f4"), ("y", "<f4"), ("z", "<f8"), ("rgb", "<u4")])
        rec["x"], rec["y"], rec["z"] = Q[:, 0], Q[:, 1], Q[:, 2]
        f.write_bytes(head.encode() + rec.tobytes())
    C = load_model(f)
    keep = np.isfinite(Q).all(axis=1)
    np.testing.assert_array_equal(C.points, Q[keep].astype(np.float64))
    assert C.n_points == len(Q) - 2


@pytest.mark.parametrize("change, why", [
    (lambda h, d: (h.replace("DATA binary", "DATA binary_compressed"), d), "binary_compressed.*convert"),
    (lambda h, d: (h, d[:-5]), "holds 3595 bytes.*need 3600"),
    (lambda h, d: (h.replace("FIELDS x y z", "FIELDS a b c"), d), "fields 'a b c' have no x, y and z"),
    (lambda h, d: (h.replace("SIZE 4 4 4", "SIZE 4 4"), d), "SIZE line '4 4' must give a positive integer"),
    (lambda h, d: (h.replace("TYPE F F F", "TYPE F F X"), d), "TYPE X SIZE 4"),
    (lambda h, d: (h.replace("VERSION", "COLOUR"), d), "'COLOUR' is not a PCD header entry"),
    (lambda h, d: (h.replace("DATA binary\n", ""), d), "not a PCD file"),
    (lambda h, d: (h.replace("DATA binary", "DATA zip"), d), "'DATA zip' is not one of"),
    (lambda h, d: (h.replace("POINTS 300", "POINTS 300000000000"), d), "above the limit"),
])
def test_a_bad_pcd_is_refused_in_one_line(tmp_path, change, why):
    head = _pcd_header(["x", "y", "z"], [4, 4, 4], ["F", "F", "F"], [1, 1, 1], len(P), "binary")
    data = P.astype("<f4").tobytes()
    h, d = change(head, data)
    f = tmp_path / "bad.pcd"
    f.write_bytes(h.encode() + d)
    with pytest.raises(MeshFormatError, match=f"bad.pcd.*{why}") as e:
        load_model(f)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las_and_laz_give_the_scaled_coordinates(tmp_path, suffix):
    laspy = pytest.importorskip("laspy")
    if suffix == ".laz":
        pytest.importorskip("lazrs")
    h = laspy.LasHeader(point_format=3, version="1.2")
    h.offsets = [500_000.0, 4_000_000.0, 100.0]  # UTM-like: the float64 coordinates keep the millimetres
    h.scales = [0.001, 0.001, 0.001]
    las = laspy.LasData(h)
    want = np.round((P * 10 + h.offsets) * 1000) / 1000
    las.x, las.y, las.z = want[:, 0], want[:, 1], want[:, 2]
    f = tmp_path / f"scan{suffix}"
    las.write(f)
    C = load_model(f)
    np.testing.assert_allclose(C.points, want, rtol=0, atol=1e-6)


def test_a_bad_las_is_refused_and_a_missing_laspy_says_what_to_install(tmp_path, monkeypatch):
    f = tmp_path / "bad.las"
    f.write_bytes(b"LASF" + bytes(range(200)))
    pytest.importorskip("laspy")
    with pytest.raises(MeshFormatError, match="bad.las: not a readable LAS/LAZ file"):
        load_model(f)
    real = builtins.__import__

    def no_laspy(name, *a, **k):
        if name == "laspy":
            raise ImportError("no laspy")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_laspy)
    with pytest.raises(TemplateDescriptorError, match=r"needs laspy: pip install 'template-descriptor\[points\]'"):
        load_model(f)
