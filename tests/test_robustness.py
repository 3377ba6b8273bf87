"""Bad input, big batches, interruption and determinism (issue 7)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from template_descriptor import Template, describe
from template_descriptor.datasets import Dataset
from template_descriptor.errors import MeshError, MeshFormatError
from template_descriptor.io import load_mesh
from template_descriptor.mesh import Mesh, sphere_mesh


def _cli(*args, env=None, **kw):
    e = dict(os.environ)
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "template_descriptor", *args], capture_output=True, text=True,
                          env=e, **kw)


OFF_CASES = {
    "empty": ("", MeshFormatError, "empty"),
    "truncated": ("OFF\n4 4 0\n0 0 0\n1 0 0\n", MeshFormatError, "truncated"),
    "junk": ("this is not a mesh\n1 2 3\n", MeshFormatError, "OFF"),
    "non-numeric": ("OFF\n3 1 0\n0 0 a\n1 0 0\n0 1 0\n3 0 1 2\n", MeshFormatError, "cannot be read as OFF"),
    "nan": ("OFF\n4 4 0\n0 0 nan\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n", MeshError, "NaN"),
    "inf": ("OFF\n4 4 0\n0 0 inf\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n", MeshError,
            "NaN or infinite"),
    "index": ("OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 9\n3 1 2 3\n", MeshError,
              "face indices"),
    "zero-area": ("OFF\n3 2 0\n0 0 0\n1 0 0\n2 0 0\n3 0 1 2\n3 0 2 1\n", MeshError, "zero area"),
    "huge": ("OFF\n900000000 900000000 0\n0 0 0\n", MeshFormatError, "limit"),
}


@pytest.mark.parametrize("case", sorted(OFF_CASES))
def test_bad_files_raise_clear_errors(tmp_path, case):
    text, exc, match = OFF_CASES[case]
    p = tmp_path / f"{case}.off"
    p.write_text(text)
    with pytest.raises(exc, match=match):
        load_mesh(p)


@pytest.mark.parametrize("case", ["empty", "junk", "nan", "index", "huge"])
def test_cli_bad_file_one_line_exit_2(tmp_path, case):
    p = tmp_path / f"{case}.off"
    p.write_text(OFF_CASES[case][0])
    r = _cli("template", "make", str(p), "--name", "x", "--out", str(tmp_path))
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in r.stderr


def test_cli_debug_shows_traceback(tmp_path):
    p = tmp_path / "junk.off"
    p.write_text("junk\n")
    r = _cli("--debug", "template", "make", str(p), "--name", "x", "--out", str(tmp_path))
    assert r.returncode != 0 and "Traceback" in r.stderr


def test_unknown_format_and_missing_path(tmp_path):
    (tmp_path / "m.dae").write_text("{}")
    with pytest.raises(MeshFormatError, match="unknown mesh format"):
        load_mesh(tmp_path / "m.dae")
    with pytest.raises(MeshFormatError, match="no such file"):
        load_mesh(tmp_path / "missing.off")


def test_open_mesh_rejected_for_mean_value_only():
    T = Template.load("sphere")
    S = sphere_mesh(300)
    holed = Mesh(S.V, S.F[5:])
    with pytest.raises(MeshError, match="shepard.*projection"):
        describe(holed, T, "mean-value", repair="basic")
    for mapping in ("shepard", "projection"):
        assert np.isfinite(describe(holed, T, mapping, repair="basic")).all()


def test_several_pieces_allowed_with_warning(caplog):
    a = sphere_mesh(200)
    b = Mesh(a.V + [3.0, 0, 0], a.F)
    two = Mesh(np.vstack([a.V, b.V]), np.vstack([a.F, b.F + a.n_vertices]), "two")
    with caplog.at_level("INFO"):
        FV = describe(two, "sphere")
    assert np.isfinite(FV).all() and "2 connected pieces" in caplog.text


def test_batch_with_bad_files(tmp_path):
    folder = tmp_path / "in"
    folder.mkdir()
    for p in Dataset.sample().paths[:2]:
        (folder / p.name).write_bytes(p.read_bytes())
    (folder / "zz_empty.off").write_text("")
    (folder / "zz_junk.off").write_text("junk\n")
    out = tmp_path / "d.npz"
    r = _cli("describe", str(folder), "--out", str(out), "--quiet")
    assert r.returncode == 1
    assert "zz_empty" in r.stderr and "zz_junk" in r.stderr
    with np.load(out, allow_pickle=False) as z:
        assert len(z["names"]) == 2
        assert sorted(z["failed_names"]) == ["zz_empty", "zz_junk"]
        assert all(len(s) > 5 for s in z["failed_reasons"])


def _signal_when_cached(args: list[str], cache: Path, n_entries: int, sig: int) -> subprocess.Popen:
    """Start ``args`` and send it ``sig`` once its cache holds ``n_entries`` finished entries.

    The cache files are written atomically (temporary name, then rename), so a ``*.npz`` there is a finished
    model: the signal arrives mid-run whatever the machine's speed.  The 300 s wait only guards against a hang.
    """
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while len(list(cache.glob("*.npz"))) < n_entries:
        if proc.poll() is not None:
            pytest.fail(f"the run ended (exit {proc.returncode}) before {n_entries} models were cached: "
                        f"{proc.stderr.read()[-2000:]}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"no {n_entries} cache entries in {cache} after 300 s")
        time.sleep(0.005)
    proc.send_signal(sig)
    return proc


def _describe_args(folder: str, out: Path, cache: Path) -> list[str]:
    return [sys.executable, "-m", "template_descriptor", "describe", folder, "--out", str(out),
            "--cache", str(cache), "--quiet"]


def test_interrupted_run_resumes_bit_identical(tmp_path):
    sample = Dataset.sample().paths[:12]  # enough to be killed mid-run after 5, few enough to stay quick
    (tmp_path / "in").mkdir()
    for p in sample:
        (tmp_path / "in" / p.name).write_bytes(p.read_bytes())
    folder = str(tmp_path / "in")
    ref = tmp_path / "ref.npz"
    assert _cli("describe", folder, "--out", str(ref), "--no-cache", "--quiet").returncode == 0
    out, cache = tmp_path / "out.npz", tmp_path / "cache"
    args = _describe_args(folder, out, cache)
    proc = _signal_when_cached(args, cache, 5, signal.SIGKILL)
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists()  # nothing half-written
    done_before = len(list(cache.glob("*.npz")))
    assert 5 <= done_before < len(sample)
    r = subprocess.run(args, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    with np.load(ref, allow_pickle=False) as a, np.load(out, allow_pickle=False) as b:
        np.testing.assert_array_equal(a["descriptors"], b["descriptors"])
        assert list(a["names"]) == list(b["names"])


def test_ctrl_c_keeps_previous_output(tmp_path):
    folder = str(Path(Dataset.sample().root))
    out, cache = tmp_path / "out.npz", tmp_path / "cache"
    out.write_bytes(b"previous")
    proc = _signal_when_cached(_describe_args(folder, out, cache), cache, 1, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert out.read_bytes() == b"previous"
    assert err.strip().splitlines()[-1] == "error: interrupted" and "Traceback" not in err
    assert len(list(cache.glob("*.npz"))) < len(Dataset.sample())  # it really stopped mid-run
    assert not list(cache.glob(".*.tmp")) and not list(tmp_path.glob(".*.tmp"))  # no temporary files left


def test_deterministic_across_runs_and_threads(tmp_path):
    paths = [str(p) for p in Dataset.sample().paths[:4]]
    outs = []
    for threads in ("1", "2", "2"):
        o = tmp_path / f"d{len(outs)}.npz"
        r = _cli("describe", *paths, "-t", "sphere,hand", "--out", str(o), "--no-cache", "--quiet",
                 env={"NUMBA_NUM_THREADS": threads})
        assert r.returncode == 0, r.stderr
        with np.load(o, allow_pickle=False) as z:
            outs.append(z["descriptors"].copy())
    np.testing.assert_array_equal(outs[0], outs[1])
    np.testing.assert_array_equal(outs[1], outs[2])


def test_cache_entries_are_checked(tmp_path):
    from template_descriptor import TemplateDescriptor

    paths = Dataset.sample().paths[:2]
    cache = tmp_path / "c"
    first = TemplateDescriptor(verbose=False).describe_batch(paths, cache_dir=cache)
    entries = sorted(cache.glob("*.npz"))
    # corrupt one entry (wrong shape), make another a pickle: both must be ignored and recomputed
    from template_descriptor import __version__

    np.savez(entries[0], descriptor=np.zeros(3), version=np.array(__version__), source_sha256=np.array("x"))
    np.save(entries[1].with_suffix(".npy"), np.array([object()], dtype=object), allow_pickle=True)
    entries[1].write_bytes(entries[1].with_suffix(".npy").read_bytes())
    again = TemplateDescriptor(verbose=False).describe_batch(paths, cache_dir=cache)
    assert again.cached == 0
    np.testing.assert_array_equal(first.descriptors, again.descriptors)
