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
    assert main(["describe", *paths, "--template", "sphere", "--out", str(out), "--quiet"]) == 0
    with np.load(out, allow_pickle=False) as z:
        assert z["descriptors"].shape == (2, 20) and z["descriptors"].dtype == np.float64
        assert list(z["names"]) == [p.split("/")[-1][:-4] for p in paths]
        assert str(z["mapping"]) == "mean-value" and int(z["n_harmonics"]) == 20
        assert list(z["templates"]) == ["sphere"]


def test_describe_folder_with_bad_file(tmp_path, capsys):
    src = Dataset.sample().paths[0]
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "good.off").write_bytes(src.read_bytes())
    (tmp_path / "in" / "bad.off").write_text("OFF\n")
    out = tmp_path / "d.npz"
    code = main(["describe", str(tmp_path / "in"), "-t", "sphere", "-m", "shepard", "--out", str(out), "--quiet"])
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
    assert main(["demo", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "leave-one-out" in out and "NN" in out
    assert len([l for l in out.splitlines() if l.strip().endswith(("yes", "-"))]) == len(Dataset.sample())


def _run_to_files(tmp_path, *argv) -> tuple[int, str]:
    """Run the program with stdout and stderr sent to files (not a terminal); returns (status, stderr text)."""
    err = tmp_path / "err.txt"
    with open(tmp_path / "out.txt", "w") as o, open(err, "w") as e:
        code = subprocess.run([sys.executable, "-m", "template_descriptor", *argv], stdout=o, stderr=e).returncode
    return code, err.read_text()


def test_one_bad_input_leaves_one_error_line_in_a_log(tmp_path):
    """`describe empty.off ... 2>err.txt`: one line, starting with `error:`, naming the model once; status 2."""
    empty = tmp_path / "nothing.off"
    empty.write_text("")
    code, err = _run_to_files(tmp_path, "describe", str(empty), "--no-cache", "--out", str(tmp_path / "d.npz"))
    assert code == 2
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "empty" in lines[0], err
    assert lines[0].count("nothing") == 1 and "\r" not in err
    assert not (tmp_path / "d.npz").exists()


def test_no_progress_bar_in_a_log_but_one_per_failure(tmp_path):
    """Progress bars are drawn on a terminal only: a log holds the failures and the summary, nothing else."""
    (tmp_path / "in").mkdir()
    for p in Dataset.sample().paths[:2]:
        (tmp_path / "in" / p.name).write_bytes(p.read_bytes())
    (tmp_path / "in" / "nothing.off").write_text("")
    code, err = _run_to_files(tmp_path, "describe", str(tmp_path / "in"), "--no-cache",
                              "--out", str(tmp_path / "d.npz"))
    assert code == 1
    lines = err.splitlines()
    assert len(lines) == 2 and lines[0].startswith("error: ") and lines[0].count("nothing") == 1, err
    assert lines[1].startswith("wrote 2 descriptors") and "%|" not in err and "\r" not in err
