"""The command-line interface: describe output format, errors and the demo."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from template_descriptor.cli import main
from template_descriptor.datasets import Dataset


def test_describe_writes_npz(tmp_path, capsys):
    paths = [str(p) for p in Dataset.sample().paths[:2]]
    out = tmp_path / "d.npz"
    assert main(["describe", *paths, "--template", "sphere", "--out", str(out), "--no-progress"]) == 0
    with np.load(out, allow_pickle=False) as z:
        assert z["descriptors"].shape == (2, 20) and z["descriptors"].dtype == np.float64
        assert list(z["names"]) == [p.split("/")[-1][:-4] for p in paths]
        assert str(z["mapping"]) == "mean-value" and int(z["N"]) == 20
        assert list(z["templates"]) == ["sphere"]


def test_describe_folder_with_bad_file(tmp_path, capsys):
    src = Dataset.sample().paths[0]
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "good.off").write_bytes(src.read_bytes())
    (tmp_path / "in" / "bad.off").write_text("OFF\n")
    out = tmp_path / "d.npz"
    code = main(["describe", str(tmp_path / "in"), "-t", "sphere", "-m", "shepard", "--out", str(out), "--no-progress"])
    assert code == 1
    err = capsys.readouterr().err
    assert "bad" in err and "error:" in err
    with np.load(out, allow_pickle=False) as z:
        assert list(z["names"]) == ["good"] and list(z["failed_names"]) == ["bad"]


def test_cli_error_is_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "template_descriptor", "describe", "x.off", "--template", "nosuch",
                        "--out", str(tmp_path / "o.npz")], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().startswith("error:") and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_demo_prints_table(capsys):
    assert main(["demo", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "leave-one-out" in out and "NN" in out
    assert len([l for l in out.splitlines() if l.strip().endswith(("yes", "-"))]) == len(Dataset.sample())
