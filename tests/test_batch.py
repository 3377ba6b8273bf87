"""Batches never lose work: per-model failures, unique names and paths, messages once, files, workers."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from template_descriptor import Mesh, TemplateDescriptor
from template_descriptor.batch import model_names
from template_descriptor.cli import main
from template_descriptor.datasets import Dataset
from template_descriptor.descriptor_file import load_descriptors
from template_descriptor.pipeline import suspicious

SAMPLE = Dataset.sample().paths
#: An OFF header announcing 3 vertices and 1 face, then 4 vertex lines: libigl raises std::bad_alloc.
MALFORMED = "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n"


def test_names_are_unique_and_paths_relative(tmp_path):
    a = tmp_path / "a"
    (a / "sub").mkdir(parents=True)
    shutil.copy(SAMPLE[0], a / "1.off")
    shutil.copy(SAMPLE[1], a / "sub" / "1.off")
    shutil.copy(SAMPLE[2], a / "sub" / "2.off")
    names, paths, root = model_names([a / "1.off", a / "sub" / "1.off", a / "sub" / "2.off"])
    assert names == ["1.off", "sub/1.off", "2"]
    assert paths == ["1.off", "sub/1.off", "sub/2.off"] and Path(root) == a.absolute()
    m = Mesh(np.eye(3), np.array([[0, 1, 2]]), name="m")
    assert model_names([m, m])[0] == ["m", "m#2"]


def test_a_native_error_fails_one_model_not_the_batch(tmp_path):
    bad = tmp_path / "bad.off"
    bad.write_text(MALFORMED)
    res = TemplateDescriptor(verbose=False).describe_batch([SAMPLE[0], bad, SAMPLE[1]])
    assert res.names == [SAMPLE[0].stem, SAMPLE[1].stem] and res.descriptors.shape == (2, 20)
    assert [f[0] for f in res.failures] == ["bad"]


def test_cli_batch_writes_the_good_and_names_the_bad_once(tmp_path, capsys):
    (tmp_path / "in" / "sub").mkdir(parents=True)
    bad = tmp_path / "in" / "bad.off"
    bad.write_text(MALFORMED)
    good = Path(shutil.copy(SAMPLE[0], tmp_path / "in" / "sub"))
    out = tmp_path / "d.npz"
    assert main(["describe", str(tmp_path / "in"), "--no-cache", "--quiet", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert sum("bad" in line for line in err.splitlines() if "error" in line.lower()) == 1, err
    z = load_descriptors(out)
    assert z["names"] == [good.stem] and z["paths"] == [f"sub/{good.name}"]
    assert Path(z["root"]) == (tmp_path / "in").absolute()


def test_cli_single_bad_input_exits_2_and_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.off"
    bad.write_text(MALFORMED)
    out = tmp_path / "d.npz"
    assert main(["describe", str(bad), "--no-cache", "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {bad}: line 6:"), err  # the model named once, by its file
    assert err[0].count("bad.off") == 1 and "error: bad:" not in err[0]
    assert not out.exists()


def test_output_that_cannot_be_written_fails_before_computing(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    t0 = time.perf_counter()
    assert main(["describe", *map(str, SAMPLE), "--no-cache", "--out", str(blocker / "d.npz")]) == 2
    assert "cannot write" in capsys.readouterr().err
    assert time.perf_counter() - t0 < 20  # refused up front, not after 38 models (a generous bound)


def test_files_get_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        out = tmp_path / "d.npz"
        assert main(["describe", str(SAMPLE[0]), "--cache", str(tmp_path / "c"), "--quiet",
                     "--out", str(out)]) == 0
    finally:
        os.umask(old)
    assert out.stat().st_mode & 0o777 == 0o644
    assert all(p.stat().st_mode & 0o777 == 0o644 for p in (tmp_path / "c").glob("*.npz"))


def test_flat_model_is_flagged(tmp_path):
    g = np.arange(3.0)
    V = np.array([[x, y, 0.0] for y in g for x in g])  # a flat 3 × 3 plate: 8 faces, no volume
    F = np.array([[r * 3 + c, r * 3 + c + 1, r * 3 + c + 3] for r in range(2) for c in range(2)]
                 + [[r * 3 + c + 1, r * 3 + c + 4, r * 3 + c + 3] for r in range(2) for c in range(2)])
    flat = Mesh(V, F, name="flat")
    res = TemplateDescriptor(mapping="projection", verbose=False).describe_batch([flat])
    assert res.warnings and res.warnings[0][0] == "flat" and "all zero" in res.warnings[0][1]
    assert suspicious(np.ones(3)) == "is constant" and suspicious(np.arange(3.0)) is None


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_workers_end_when_the_parent_is_killed(tmp_path):
    cmd = [sys.executable, "-m", "template_descriptor", "describe", *map(str, SAMPLE * 3), "-t", "sphere,hand",
           "--workers", "2", "--no-cache", "--quiet", "--out", str(tmp_path / "d.npz")]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        workers: list[int] = []
        while time.time() < deadline and len(workers) < 2:
            time.sleep(0.2)
            workers = [c for c in _children(proc.pid) if "popen_loky" in Path(f"/proc/{c}/cmdline").read_text()]
        assert len(workers) >= 2, "the workers did not start"
        others = [c for c in _children(proc.pid) if c not in workers]  # the resource tracker
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.time() + 15
        while time.time() < deadline and any(_alive(p) for p in workers + others):
            time.sleep(0.2)
        assert not any(_alive(p) for p in workers), "workers outlived their parent"
        assert not any(_alive(p) for p in others), "the resource tracker outlived the parent"
    finally:
        proc.kill()
