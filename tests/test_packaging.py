"""The built wheel and sdist hold the whole package: every module, every bundled template and sample file.

A sub-package missing from the wheel breaks every non-editable install (the console script imports
``template_descriptor.cli``), while ``make test`` and the editable install keep working, so only a built
artifact shows it.  ``.ci/run`` goes further: it installs the wheel into a fresh virtual environment outside
the checkout and runs the command line from there.
"""

from __future__ import annotations

import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "template_descriptor"

#: Package data, as declared in pyproject.toml's [tool.setuptools.package-data].
DATA = {"templates": ("*.off", "*.json", "*.basis.npz"), "sample": ("*.off", "*.cla", "*.json")}


def expected_files() -> set[str]:
    """The files a wheel must hold, relative to the site-packages root: modules and bundled data."""
    want = {p.relative_to(ROOT).as_posix() for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts}
    for sub, patterns in DATA.items():
        for pattern in patterns:
            want |= {p.relative_to(ROOT).as_posix() for p in (PACKAGE / sub).glob(pattern)}
    return want


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory) -> dict[str, Path]:
    """The sdist and the wheel, built from this checkout without network access (no build isolation)."""
    out = tmp_path_factory.mktemp("dist")
    proc = subprocess.run([sys.executable, "-m", "build", "--no-isolation", "--outdir", str(out), str(ROOT)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (wheel,), (sdist,) = out.glob("*.whl"), out.glob("*.tar.gz")
    return {"wheel": wheel, "sdist": sdist}


def test_expected_files_cover_every_sub_package():
    """The reference list itself: each folder with an __init__.py is in it, the templates and the sample too."""
    want = expected_files()
    for init in PACKAGE.rglob("__init__.py"):
        assert init.relative_to(ROOT).as_posix() in want
    assert {"template_descriptor/cli/__init__.py", "template_descriptor/templates/sphere.off",
            "template_descriptor/templates/sphere.basis.npz", "template_descriptor/sample/sample.cla"} <= want


def test_the_wheel_holds_every_module_and_data_file(artifacts):
    with zipfile.ZipFile(artifacts["wheel"]) as z:
        names = set(z.namelist())
        missing = sorted(expected_files() - names)
        assert not missing, f"the wheel lacks {len(missing)} files: {missing[:10]}"
        (entry,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
        assert "template-descriptor = template_descriptor.cli:main" in z.read(entry).decode()
        (meta,) = [n for n in names if n.endswith(".dist-info/METADATA")]
        metadata = z.read(meta).decode()
    # what a package index shows: the README as the long description, the licence, the Python versions
    assert "Description-Content-Type: text/markdown" in metadata and "# template-descriptor" in metadata
    assert "License-Expression: MIT" in metadata and "Requires-Python: >=3.11" in metadata
    assert "Classifier: Programming Language :: Python :: 3.11" in metadata


def test_the_sdist_holds_every_module_and_data_file(artifacts):
    with tarfile.open(artifacts["sdist"]) as t:
        top = t.getnames()[0].split("/")[0]
        names = {n.split("/", 1)[1] for n in t.getnames() if "/" in n}
    missing = sorted(expected_files() - names)
    assert not missing, f"the sdist ({top}) lacks {len(missing)} files: {missing[:10]}"
    assert {"pyproject.toml", "README.md", "LICENSE"} <= names


def test_twine_accepts_both_artifacts(artifacts):
    proc = subprocess.run([sys.executable, "-m", "twine", "check", "--strict", *map(str, artifacts.values())],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
