"""Datasets: folders of meshes, Princeton ``.cla`` class files, the bundled sample.

A benchmark is a folder of mesh files plus a class file in the Princeton Shape
Benchmark format (Shilane et al. 2004)::

    PSB 1
    numClasses numModels

    className parentClassName numModelsInClass
    modelId
    modelId
    ...

The parent is ``0`` for a top-level class; a class may list no models (a
parent of a hierarchy).  A model id ``N`` names the mesh file with stem ``N``
(``off/N.off`` in the Watertight benchmark).

:func:`read_cla` / :func:`write_cla` read and write such files;
:class:`ClassFile` keeps the class order and parents for a faithful round trip;
:class:`Dataset` lists the meshes of a folder with their labels;
:func:`collect_mesh_paths` finds the mesh files of the paths a command is given.
"""

from __future__ import annotations

import logging
import os
import re
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from .errors import ClassFileError, MeshFormatError, ParameterError
from .io import MESH_SUFFIXES, MODEL_SUFFIXES, load_mesh
from .mesh import Mesh

log = logging.getLogger(__name__)

#: Environment variable naming the benchmark data (a ``watertight`` folder or the folder holding it).
DATA_ENV = "TEMPLATE_DESCRIPTOR_DATA"

__all__ = [
    "collect_mesh_paths",
    "DATA_ENV",
    "ClassFile",
    "read_cla",
    "write_cla",
    "Dataset",
    "watertight_root",
    "natural_key",
]


# ------------------------------------------------------------------ .cla files


@dataclass
class ClassFile:
    """A Princeton ``.cla`` class file.

    Parameters
    ----------
    classes : dict of str -> list of str
        Class name -> model ids, in file order (a class may be empty).
    parents : dict of str -> str, optional
        Class name -> parent class name, ``"0"`` for a top-level class
        (the default for every class not listed).

    Examples
    --------
    >>> cf = ClassFile.from_labels({"1": "cup", "2": "cup", "3": "ant"})
    >>> cf.classes
    {'cup': ['1', '2'], 'ant': ['3']}
    >>> cf.labels["3"]
    'ant'
    """

    classes: dict[str, list[str]]
    parents: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.classes = {str(k): [str(i) for i in v] for k, v in self.classes.items()}
        self.parents = {name: str(self.parents.get(name, "0")) for name in self.classes}
        seen: dict[str, str] = {}
        for name, ids in self.classes.items():
            _check_token(name, "class name")
            _check_token(self.parents[name], f"parent of class {name!r}")
            for mid in ids:
                _check_token(mid, f"model id in class {name!r}")
                if mid in seen:
                    raise ClassFileError(f"model {mid!r} is listed in class {seen[mid]!r} and again in {name!r}")
                seen[mid] = name

    @classmethod
    def from_labels(cls, labels: Mapping[str, str], parents: Mapping[str, str] | None = None) -> ClassFile:
        """Build from model id -> class name; classes in order of first appearance."""
        classes: dict[str, list[str]] = {}
        for mid, name in labels.items():
            classes.setdefault(str(name), []).append(str(mid))
        return cls(classes, dict(parents or {}))

    @property
    def labels(self) -> dict[str, str]:
        """Model id -> class name, in file order."""
        return {mid: name for name, ids in self.classes.items() for mid in ids}

    @property
    def n_models(self) -> int:
        return sum(len(ids) for ids in self.classes.values())

    @classmethod
    def read(cls, path: str | os.PathLike) -> ClassFile:
        """Parse a ``.cla`` file; see :func:`read_cla` for the errors raised."""
        p = Path(path)
        if not p.exists():
            raise ClassFileError(f"{p}: no such class file")
        if p.is_dir():
            raise ClassFileError(f"{p}: is a folder, not a .cla class file")
        try:
            text = p.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise ClassFileError(f"{p}: not a text file; a .cla class file is plain text starting 'PSB 1'") from None
        return cls._parse(text, str(p))

    @classmethod
    def _parse(cls, text: str, label: str = "<string>") -> ClassFile:
        lines = [(no, line.split()) for no, line in enumerate(text.splitlines(), 1)]
        lines = [(no, toks) for no, toks in lines if toks]
        if not lines:
            raise ClassFileError(f"{label}: the class file is empty; it must start with the header 'PSB 1'")
        no, head = lines[0]
        if len(head) != 2 or head[0] != "PSB":
            raise ClassFileError(
                f"{label}, line {no}: header must be 'PSB 1', got {' '.join(head)[:40]!r}; "
                "is this a Princeton .cla class file?"
            )
        if head[1] != "1":
            raise ClassFileError(f"{label}, line {no}: unsupported .cla version {head[1]!r}; only 'PSB 1' is read")
        if len(lines) < 2:
            raise ClassFileError(f"{label}: the line 'numClasses numModels' is missing after the header")
        no, counts = lines[1]
        n_classes, n_models = _ints(counts, 2, label, no, "'numClasses numModels'")
        classes: dict[str, list[str]] = {}
        parents: dict[str, str] = {}
        prev: str | None = None
        k = 2
        while k < len(lines):
            no, toks = lines[k]
            if len(toks) != 3:
                after = (
                    f" (class {prev!r} lists more models than its count {len(classes[prev])}?)"
                    if prev is not None and len(toks) == 1
                    else ""
                )
                raise ClassFileError(
                    f"{label}, line {no}: expected a class line 'name parent count', "
                    f"got {' '.join(toks)[:60]!r}{after}"
                )
            name, parent = toks[0], toks[1]
            (count,) = _ints(toks[2:], 1, label, no, f"the model count of class {name!r}")
            if name in classes:
                raise ClassFileError(f"{label}, line {no}: class {name!r} appears twice")
            ids = []
            for j in range(count):
                if k + 1 + j >= len(lines) or len(lines[k + 1 + j][1]) != 1:
                    where = (
                        "the file ends"
                        if k + 1 + j >= len(lines)
                        else f"line {lines[k + 1 + j][0]} is not a model id"
                    )
                    raise ClassFileError(
                        f"{label}, line {no}: class {name!r} announces {count} models but lists only {j} "
                        f"({where}); fix the count or the list"
                    )
                ids.append(lines[k + 1 + j][1][0])
            classes[name] = ids
            parents[name] = parent
            prev = name
            k += 1 + count
        if len(classes) != n_classes:
            raise ClassFileError(
                f"{label}: the header announces {n_classes} classes but the file defines {len(classes)}"
            )
        total = sum(len(v) for v in classes.values())
        if total != n_models:
            raise ClassFileError(f"{label}: the header announces {n_models} models but the classes list {total}")
        try:
            cf = cls(classes, parents)
        except ClassFileError as exc:
            raise ClassFileError(f"{label}: {exc}") from None
        unknown = sorted({p for p in parents.values() if p != "0" and p not in classes})
        if unknown:
            log.warning("%s: parent classes %s are not defined in the file", label, ", ".join(unknown))
        return cf

    def to_text(self) -> str:
        """The file's text: header, counts, then per class a blank line, ``name parent count`` and the ids."""
        out = ["PSB 1", f"{len(self.classes)} {self.n_models}"]
        for name, ids in self.classes.items():
            out += ["", f"{name} {self.parents[name]} {len(ids)}", *ids]
        return "\n".join(out) + "\n"

    def write(self, path: str | os.PathLike) -> Path:
        """Write the file (parent folders are created); returns the path."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(self.to_text(), encoding="utf-8")
        return p


def _check_token(value: str, what: str) -> None:
    if not value or any(ch.isspace() for ch in value):
        raise ClassFileError(
            f"{what} {value!r} must be a non-empty word without spaces (the .cla format is whitespace separated)"
        )


def _ints(tokens: list[str], k: int, label: str, no: int, what: str) -> list[int]:
    if len(tokens) != k:
        raise ClassFileError(f"{label}, line {no}: expected {what}, got {' '.join(tokens)[:60]!r}")
    try:
        values = [int(t) for t in tokens]
    except ValueError:
        raise ClassFileError(f"{label}, line {no}: {what} must be integers, got {' '.join(tokens)[:60]!r}") from None
    if any(v < 0 for v in values):
        raise ClassFileError(f"{label}, line {no}: {what} must not be negative, got {' '.join(tokens)!r}")
    return values


def read_cla(path: str | os.PathLike) -> dict[str, str]:
    """Read a Princeton ``.cla`` class file.

    Parameters
    ----------
    path : str or path-like
        The ``.cla`` file.

    Returns
    -------
    dict of str -> str
        Model id -> class name, in file order.  Use :meth:`ClassFile.read`
        to keep empty classes and parents as well.

    Raises
    ------
    ClassFileError
        If the file is missing, is not ``PSB 1``, the counts do not match the
        lists, a class appears twice or a model is in two classes
        (a :class:`~template_descriptor.errors.TemplateDescriptorError` and a ``ValueError``).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "x.cla"
    >>> _ = write_cla(p, {"1": "cup", "2": "ant"})
    >>> read_cla(p)
    {'1': 'cup', '2': 'ant'}
    """
    return ClassFile.read(path).labels


def write_cla(path: str | os.PathLike, classes: Mapping[str, str] | ClassFile) -> Path:
    """Write a Princeton ``.cla`` class file (``PSB 1``).

    Parameters
    ----------
    path : str or path-like
        Where to write.
    classes : dict of model id -> class name, or ClassFile
        A mapping as :func:`read_cla` returns (classes ordered by first
        appearance, each top-level with parent ``0``), or a
        :class:`ClassFile` for full control over order and parents.

    Returns
    -------
    Path
        The file written.  ``read_cla(write_cla(p, labels)) == labels`` for any
        mapping whose ids and class names are words without spaces.
    """
    cf = classes if isinstance(classes, ClassFile) else ClassFile.from_labels(classes)
    return cf.write(path)


# --------------------------------------------------------------------- datasets


def natural_key(name: str | os.PathLike) -> tuple:
    """Sort key for "natural" order: runs of digits compare as numbers, the rest as text.

    ``1 < 2 < 10``, ``m2 < m10``, ``off/9.off < off/10.off``; a name starting with
    a digit sorts before one starting with a letter.  Names that only differ in
    leading zeros (``01``, ``1``) are ordered by their text, so the order is total.
    The one natural sort of the package: :class:`Dataset` orders model names by it,
    and the CLI orders the files it finds in folders.

    Parameters
    ----------
    name : str or path-like
        Compared as ``str(name)``.

    Examples
    --------
    >>> sorted(["10", "b", "2", "a10", "a2", "1"], key=natural_key)
    ['1', '2', '10', 'a2', 'a10', 'b']
    """
    text = str(name)
    parts = re.split(r"(\d+)", text)  # text, digits, text, ...: same types at the same positions
    return tuple(int(t) if i % 2 else t for i, t in enumerate(parts)), text


def _mesh_files(folder: Path) -> list[Path]:
    return [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in MESH_SUFFIXES]


@dataclass(frozen=True)
class Dataset:
    """A folder of meshes with optional class labels.

    Attributes
    ----------
    root : Path
        The folder given to :meth:`from_folder`.
    paths : tuple of Path
        Mesh files in :func:`natural_key` order of their names (1, 2, 10, ...).
    names : tuple of str
        File stems (the model ids of the ``.cla`` file).
    labels : tuple of str or None
        Class of each model, or None when there is no class file.
    cla : Path or None
        The class file the labels came from.

    Examples
    --------
    >>> ds = Dataset.watertight()          # doctest: +SKIP
    >>> len(ds), ds.names[:3], ds.labels[0]  # doctest: +SKIP
    (400, ('1', '2', '3'), 'Human')
    """

    root: Path
    paths: tuple[Path, ...]
    names: tuple[str, ...]
    labels: tuple[str, ...] | None = None
    cla: Path | None = None

    def __post_init__(self) -> None:
        if len(self.paths) != len(self.names):
            raise ParameterError(f"{len(self.paths)} paths but {len(self.names)} names")
        if self.labels is not None and len(self.labels) != len(self.paths):
            raise ParameterError(f"{len(self.paths)} meshes but {len(self.labels)} labels")

    # ---------------------------------------------------------- construction

    @classmethod
    def from_folder(cls, folder: str | os.PathLike, cla: str | os.PathLike | bool | None = None) -> Dataset:
        """List the meshes of a folder and their classes.

        Parameters
        ----------
        folder : str or path-like
            A folder holding mesh files (suffixes :data:`~template_descriptor.io.MESH_SUFFIXES`),
            or, Watertight-style, a folder whose ``off/`` (or ``obj/``, ``meshes/``) subfolder holds
            them (used when the folder itself holds none).
        cla : path, bool or None, default None
            The class file.  None: use the single ``*.cla`` file in ``folder``
            if there is exactly one (none: no labels; several: an error).
            False: no labels.  A path: that file.

        Returns
        -------
        Dataset

        Raises
        ------
        MeshFormatError
            If the folder is missing or holds no meshes, or two files share a name.
        ClassFileError
            If the class file is missing or malformed, several class files
            make the choice ambiguous, or a mesh has no class in it.  Class-file
            ids without a mesh file are only logged (a subset of a benchmark is fine).
        """
        root = Path(folder)
        if not root.is_dir():
            raise MeshFormatError(f"{root}: no such folder of meshes")
        files = _mesh_files(root)
        for sub in ("off", "obj", "meshes"):
            if not files and (root / sub).is_dir():
                files = _mesh_files(root / sub)
        if not files:
            raise MeshFormatError(
                f"{root}: holds no mesh files ({', '.join(MESH_SUFFIXES)}), neither directly nor under off/, obj/ "
                "or meshes/"
            )
        files.sort(key=lambda p: natural_key(p.stem))
        names = [p.stem for p in files]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise MeshFormatError(
                f"{root}: several files share the model name(s) {', '.join(dup[:5])} "
                "(e.g. 1.off and 1.obj); keep one file per model"
            )
        cla_path: Path | None
        if cla is None:
            found = sorted(root.glob("*.cla"))
            if len(found) > 1:
                raise ClassFileError(
                    f"{root}: holds several class files ({', '.join(p.name for p in found)}); pass cla= to choose one"
                )
            cla_path = found[0] if found else None
        elif cla is False:
            cla_path = None
        elif cla is True:
            raise ParameterError("cla must be a path, None (find it) or False (no labels), not True")
        else:
            cla_path = Path(cla)
        labels = None
        if cla_path is not None:
            table = read_cla(cla_path)
            missing = [n for n in names if n not in table]
            if missing:
                raise ClassFileError(
                    f"{cla_path}: {len(missing)} of the {len(names)} meshes in {root} have no class "
                    f"(first: {', '.join(missing[:5])}); add them to the class file or remove the files"
                )
            extra = len(table) - len(names)
            if extra:
                log.info("%s: %d class-file models have no mesh file in %s", cla_path, extra, root)
            labels = tuple(table[n] for n in names)
        log.info("dataset %s: %d meshes%s", root, len(names), f", {len(set(labels))} classes" if labels else "")
        return cls(root, tuple(files), tuple(names), labels, cla_path)

    @classmethod
    def watertight(cls, root: str | os.PathLike | None = None) -> Dataset:
        """The SHREC 2007 Watertight benchmark (400 models in 20 classes of 20 in the full set).

        Parameters
        ----------
        root : path, optional
            The ``watertight`` folder (holding ``off/`` and ``watertight.cla``).
            Default: :func:`watertight_root`.
        """
        base = watertight_root() if root is None else Path(root)
        cla = base / "watertight.cla"
        return cls.from_folder(base, cla if cla.exists() else None)

    @classmethod
    def sample(cls) -> Dataset:
        """The small sample bundled with the package (``template_descriptor/sample``).

        Raises
        ------
        MeshFormatError
            If the installed package carries no sample meshes.
        """
        from importlib.resources import files

        res = files("template_descriptor.sample")
        folder = Path(str(res))
        if not folder.is_dir() or not _mesh_files(folder):
            raise MeshFormatError(
                f"the bundled sample ({folder}) holds no meshes; reinstall the package "
                "or, in a checkout, run scripts/make_sample.py"
            )
        cla = folder / "sample.cla"
        return cls.from_folder(folder, cla if cla.exists() else False)

    # ---------------------------------------------------------------- access

    def __len__(self) -> int:
        return len(self.paths)

    def __iter__(self) -> Iterator[Path]:
        return iter(self.paths)

    @property
    def classes(self) -> list[str]:
        """Class names in order of first appearance ([] without labels)."""
        return list(dict.fromkeys(self.labels)) if self.labels is not None else []

    def load(self, i: int) -> Mesh:
        """Read mesh i (named by its file stem)."""
        return load_mesh(self.paths[i])

    def meshes(self) -> Iterator[Mesh]:
        """Read the meshes one at a time, in order."""
        for p in self.paths:
            yield load_mesh(p)

    def subset(self, indices: Sequence[int]) -> Dataset:
        """A dataset of the models at ``indices`` (same root and class file)."""
        idx = [int(i) for i in indices]
        return Dataset(
            self.root,
            tuple(self.paths[i] for i in idx),
            tuple(self.names[i] for i in idx),
            None if self.labels is None else tuple(self.labels[i] for i in idx),
            self.cla,
        )

    def class_file(self) -> ClassFile:
        """The labels as a :class:`ClassFile` (for :func:`write_cla`)."""
        if self.labels is None:
            raise ParameterError(f"dataset {self.root} has no labels; give a .cla file to from_folder")
        return ClassFile.from_labels(dict(zip(self.names, self.labels)))

    def __repr__(self) -> str:
        lab = f", {len(self.classes)} classes" if self.labels is not None else ", unlabelled"
        return f"<Dataset {str(self.root)!r}: {len(self)} meshes{lab}>"


def watertight_root() -> Path:
    """Where the Watertight benchmark lies: the package's one data-path resolver.

    :meth:`Dataset.watertight`, the ``benchmark`` command's default ``--data``
    and the test suite all find the data here.

    Order: ``$TEMPLATE_DESCRIPTOR_DATA`` (the ``watertight`` folder itself, or a
    folder holding ``watertight/``), else ``shared/data/watertight`` beside the
    repository checkout (``<repo>/../shared/data/watertight``).

    Raises
    ------
    MeshFormatError
        If neither place holds the benchmark; the message says what to set.
    """
    tried = []
    env = os.environ.get(DATA_ENV)
    if env:
        for cand in (Path(env) / "watertight", Path(env)):
            tried.append(cand)
            if (cand / "off").is_dir() or (cand / "watertight.cla").exists():
                return cand
    here = Path(__file__).resolve()
    cand = here.parents[2] / "shared" / "data" / "watertight"
    tried.append(cand)
    if cand.is_dir():
        return cand
    raise MeshFormatError(
        f"the Watertight benchmark was not found (looked in {', '.join(map(str, tried))}); "
        f"set {DATA_ENV} to the folder holding off/ and watertight.cla, or pass root="
    )


def collect_mesh_paths(inputs: list[str]) -> list[Path]:
    """Model files from files and folders (folders searched recursively, natural order): meshes and point-cloud
    files (:data:`~template_descriptor.io.MODEL_SUFFIXES`).

    A path that does not exist is kept, so the batch reports it as a failure.
    """
    out: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted((q for q in p.rglob("*") if q.suffix.lower() in MODEL_SUFFIXES and q.is_file()),
                           key=natural_key)
            if not found:
                log.warning("%s: no mesh files (%s) in this folder", p, ", ".join(MODEL_SUFFIXES))
            other = Counter(q.suffix.lower() or "(none)" for q in p.rglob("*")
                            if q.is_file() and q.suffix.lower() not in MODEL_SUFFIXES and not q.name.startswith("."))
            if other:  # named, never skipped silently (a .gltf's .bin buffers and .mtl files are among them)
                log.warning("%s: left out %d files that are not of a readable mesh format (%s)", p,
                            sum(other.values()), ", ".join(f"{k} {v}" for k, v in sorted(other.items())))
            out.extend(found)
        else:
            out.append(p)
    return out
