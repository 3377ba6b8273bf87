"""Tests of template_descriptor.datasets: .cla files and folders of meshes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from template_descriptor.datasets import (
    DATA_ENV,
    ClassFile,
    Dataset,
    natural_key,
    read_cla,
    watertight_root,
    write_cla,
)
from template_descriptor.errors import ClassFileError, MeshError, MeshFormatError, TemplateDescriptorError
from template_descriptor.io import load_mesh, save_mesh
from template_descriptor.mesh import Mesh

TETRA = Mesh(
    np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float),
    np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]),
)

GOOD = """PSB 1
3 5

Cup 0 2
1
2

Mammal 0 0

Ant Mammal 3
10
3
4
"""


def _write(tmp_path: Path, text: str, name: str = "x.cla") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_read_cla_hand_written(tmp_path):
    p = _write(tmp_path, GOOD)
    assert read_cla(p) == {"1": "Cup", "2": "Cup", "10": "Ant", "3": "Ant", "4": "Ant"}
    cf = ClassFile.read(p)
    assert list(cf.classes) == ["Cup", "Mammal", "Ant"]
    assert cf.classes["Mammal"] == [] and cf.parents["Ant"] == "Mammal" and cf.parents["Cup"] == "0"
    assert cf.n_models == 5


def test_cla_round_trip_text_and_labels(tmp_path):
    p = _write(tmp_path, GOOD)
    cf = ClassFile.read(p)
    assert cf.to_text() == GOOD  # byte-identical, parents and empty classes kept
    labels = {"7": "b", "1": "a", "3": "b", "2": "a"}
    q = write_cla(tmp_path / "sub" / "y.cla", labels)
    assert read_cla(q) == labels
    assert q.read_text().splitlines()[:4] == ["PSB 1", "2 4", "", "b 0 2"]


def _class_file_counts(path: Path) -> tuple[int, int, int]:
    """(classes, models announced in the header, model-id lines), counted from the text without the parser."""
    lines = [line.split() for line in path.read_text().splitlines() if line.strip()]
    n_classes, n_models = map(int, lines[1])
    return n_classes, n_models, sum(len(toks) == 1 for toks in lines[2:])


def test_watertight_cla_round_trip_is_identical(tmp_path, watertight):
    src = watertight / "watertight.cla"
    n_classes, n_models, n_ids = _class_file_counts(src)
    cf = ClassFile.read(src)
    assert len(cf.classes) == n_classes and cf.n_models == n_models == n_ids
    out = cf.write(tmp_path / "w.cla")
    assert out.read_bytes() == src.read_bytes()
    assert read_cla(write_cla(tmp_path / "w2.cla", read_cla(src))) == read_cla(src)


@pytest.mark.parametrize(
    "text, match",
    [
        ("", "empty"),
        ("PSB 2\n0 0\n", "version"),
        ("PBS 1\n0 0\n", "header must be 'PSB 1'"),
        ("PSB 1\n", "numClasses numModels"),
        ("PSB 1\n1 x\n", "must be integers"),
        ("PSB 1\n2 2\n\nA 0 2\n1\n2\n", "announces 2 classes but the file defines 1"),
        ("PSB 1\n1 3\n\nA 0 2\n1\n2\n", "announces 3 models but the classes list 2"),
        ("PSB 1\n1 3\n\nA 0 3\n1\n2\n", "announces 3 models but lists only 2"),
        ("PSB 1\n2 3\n\nA 0 2\n1\n\nB 0 1\n2\n", "lists only 1"),
        ("PSB 1\n1 3\n\nA 0 2\n1\n2\n3\n", "lists more models than its count"),
        ("PSB 1\n2 2\n\nA 0 1\n1\n\nA 0 1\n2\n", "appears twice"),
        ("PSB 1\n2 2\n\nA 0 1\n1\n\nB 0 1\n1\n", "listed in class 'A' and again in 'B'"),
        ("PSB 1\n1 1\n\nA 0 -1\n", "negative"),
    ],
)
def test_malformed_cla(tmp_path, text, match):
    p = _write(tmp_path, text)
    with pytest.raises(ClassFileError, match=match) as info:
        read_cla(p)
    assert str(p) in str(info.value)  # the message names the file


def test_cla_missing_file_and_bad_names(tmp_path):
    with pytest.raises(ClassFileError, match="no such class file"):
        read_cla(tmp_path / "nope.cla")
    with pytest.raises(ClassFileError, match="without spaces"):
        write_cla(tmp_path / "z.cla", {"1": "two words"})


def test_class_file_error_is_a_library_value_error_not_a_mesh_error():
    assert issubclass(ClassFileError, TemplateDescriptorError) and issubclass(ClassFileError, ValueError)
    assert not issubclass(ClassFileError, MeshError)


def _make_folder(root: Path, names, suffix=".off") -> None:
    root.mkdir(parents=True, exist_ok=True)
    for n in names:
        save_mesh(root / f"{n}{suffix}", TETRA)


def test_dataset_numeric_order_and_labels(tmp_path):
    _make_folder(tmp_path, ["10", "2", "1", "b", "a"])
    write_cla(tmp_path / "c.cla", {"1": "x", "2": "x", "10": "y", "a": "y", "b": "z", "99": "z"})
    ds = Dataset.from_folder(tmp_path)  # finds the single .cla
    assert ds.names == ("1", "2", "10", "a", "b")
    assert [p.name for p in ds.paths] == ["1.off", "2.off", "10.off", "a.off", "b.off"]
    assert ds.labels == ("x", "x", "y", "y", "z")
    assert len(ds) == 5 and ds.classes == ["x", "y", "z"] and ds.cla == tmp_path / "c.cla"
    assert ds.load(2).n_faces == 4 and ds.load(2).name == "10"
    sub = ds.subset([4, 0])
    assert sub.names == ("b", "1") and sub.labels == ("z", "x")
    assert read_cla(write_cla(tmp_path / "out" / "d.cla", ds.class_file())) == dict(zip(ds.names, ds.labels))
    assert Dataset.from_folder(tmp_path, cla=False).labels is None


def test_natural_key_orders_digit_runs_as_numbers():
    names = ["m10", "10", "b", "m2", "2", "a", "01", "1", "m1x", "m1"]
    assert sorted(names, key=natural_key) == ["01", "1", "2", "10", "a", "b", "m1", "m1x", "m2", "m10"]
    assert sorted(reversed(names), key=natural_key) == sorted(names, key=natural_key)  # a total order
    paths = [Path("off/10.off"), Path("off/9.off"), Path("a/2/x.off"), Path("a/10/x.off")]
    assert sorted(paths, key=natural_key) == [Path("a/2/x.off"), Path("a/10/x.off"), Path("off/9.off"),
                                             Path("off/10.off")]


def test_dataset_orders_mixed_names_naturally(tmp_path):
    _make_folder(tmp_path, ["m10", "m2", "3", "m1"])
    assert Dataset.from_folder(tmp_path, cla=False).names == ("3", "m1", "m2", "m10")


def test_dataset_off_subfolder_like_watertight(tmp_path):
    _make_folder(tmp_path / "off", ["3", "1"])
    write_cla(tmp_path / "bench.cla", {"1": "a", "3": "b"})
    ds = Dataset.from_folder(tmp_path)
    assert ds.names == ("1", "3") and ds.labels == ("a", "b")
    assert all(p.parent.name == "off" for p in ds.paths)
    (tmp_path / "bench.cla").rename(tmp_path / "watertight.cla")
    wt = Dataset.watertight(tmp_path)
    assert wt.names == ds.names and wt.labels == ds.labels and wt.cla == tmp_path / "watertight.cla"


def test_dataset_errors(tmp_path):
    with pytest.raises(MeshFormatError, match="no such folder"):
        Dataset.from_folder(tmp_path / "none")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(MeshFormatError, match="holds no mesh files"):
        Dataset.from_folder(empty)
    _make_folder(tmp_path / "m", ["1", "2"])
    write_cla(tmp_path / "m" / "c.cla", {"1": "a"})
    with pytest.raises(ClassFileError, match="have no class"):
        Dataset.from_folder(tmp_path / "m")
    write_cla(tmp_path / "m" / "d.cla", {"1": "a", "2": "a"})
    with pytest.raises(ClassFileError, match="several class files"):
        Dataset.from_folder(tmp_path / "m")
    assert Dataset.from_folder(tmp_path / "m", cla=tmp_path / "m" / "d.cla").labels == ("a", "a")
    _make_folder(tmp_path / "dup", ["1"])
    _make_folder(tmp_path / "dup", ["1"], suffix=".obj")
    with pytest.raises(MeshFormatError, match="share the model name"):
        Dataset.from_folder(tmp_path / "dup")


def test_watertight_root_env(tmp_path, monkeypatch):
    (tmp_path / "watertight" / "off").mkdir(parents=True)
    monkeypatch.setenv(DATA_ENV, str(tmp_path))
    assert watertight_root() == tmp_path / "watertight"
    monkeypatch.setenv(DATA_ENV, str(tmp_path / "watertight"))
    assert watertight_root() == tmp_path / "watertight"


@pytest.mark.slow
def test_watertight_dataset(watertight, monkeypatch):
    monkeypatch.setenv(DATA_ENV, str(watertight))
    ds = Dataset.watertight()
    cf = ClassFile.read(watertight / "watertight.cla")
    n_classes, n_models, _ = _class_file_counts(watertight / "watertight.cla")
    n_files = len(list((watertight / "off").glob("*.off")))
    assert len(ds) == n_models == n_files and len(ds.classes) == n_classes
    assert [int(n) for n in ds.names] == sorted(int(p.stem) for p in (watertight / "off").glob("*.off"))
    assert ds.names[:3] == ("1", "2", "3")
    assert dict(zip(ds.names, ds.labels)) == cf.labels
    assert set(ds.classes) == {c for c, ids in cf.classes.items() if ids}
    assert ds.paths[0] == watertight / "off" / "1.off" and ds.cla == watertight / "watertight.cla"


def test_sample_dataset():
    """The bundled sample is part of the package: missing meshes or labels are a failure, not a skip."""
    ds = Dataset.sample()
    cla = ds.root / "sample.cla"
    assert ds.cla == cla and cla.is_file()
    cf = ClassFile.read(cla)
    assert len(ds) == cf.n_models == len(list(ds.root.glob("*.off"))) and all(p.suffix == ".off" for p in ds.paths)
    assert dict(zip(ds.names, ds.labels)) == cf.labels
    # every model the manifest records is there, whole (scripts/make_sample.py writes sample.json)
    manifest = json.loads((ds.root / "sample.json").read_text())["models"]
    assert {m["id"]: m["class"] for m in manifest} == cf.labels
    for m in manifest:
        mesh = load_mesh(ds.root / f"{m['id']}.off")
        assert (mesh.n_vertices, mesh.n_faces) == (m["vertices"], m["faces"]), m["id"]
