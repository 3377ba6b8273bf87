"""The parameter object: one definition per parameter, checked values, identity, CLI flags."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from template_descriptor import Template, TemplateDescriptor, describe, load_mesh
from template_descriptor.cli import build_parser
from template_descriptor.datasets import Dataset
from template_descriptor.params import PARAMS, param

PKG = Path(__file__).resolve().parents[1] / "template_descriptor"


def test_defaults_are_the_table():
    est = TemplateDescriptor()
    assert est.get_params() == {p.name: p.check(p.default) for p in PARAMS}
    assert est.templates == ("sphere",) and est.mapping == "mean-value" and est.n_harmonics == 20


def test_set_params_returns_self_and_checks():
    est = TemplateDescriptor()
    assert est.set_params(alpha=3, mapping="shepard") is est
    assert est.alpha == 3.0 and isinstance(est.alpha, float)
    with pytest.raises(ValueError, match="alpha must be > 0"):
        est.set_params(alpha=-1)
    with pytest.raises(ValueError, match="unknown parameter 'n_samples'"):
        est.set_params(n_samples=10)


@pytest.mark.parametrize("bad, message", [
    (dict(tolerance=float("nan")), "tolerance must be finite"),
    (dict(tolerance=-1e-3), "tolerance must be >= 0"),
    (dict(templates="sphere,,sphere"), "empty name"),
    (dict(templates=["sphere", "sphere"]), "given twice: sphere"),
    (dict(templates=[]), "at least one template"),
    (dict(mapping="nearest"), "unknown mapping 'nearest'"),
    (dict(families=["template", "sift"]), "unknown family 'sift'"),
    (dict(samples=2.5), "samples must be an integer"),
    (dict(n_jobs=0), "n_jobs must be at least 1"),
    (dict(verbose="yes"), "expected True or False"),
])
def test_invalid_values_are_refused_up_front(bad, message):
    with pytest.raises(ValueError, match=message):
        TemplateDescriptor(**bad)


def test_unknown_keyword_names_the_parameters():
    with pytest.raises(TypeError, match="unknown parameters seed"):
        TemplateDescriptor(seed=1)


def test_identity_holds_only_what_changes_descriptors():
    mv = TemplateDescriptor(templates=["sphere", "hand"], alpha=5.0, n_jobs=2, verbose=False)
    ident = mv.identity()
    assert ident["templates"] == ["sphere", "hand"] and len(ident["template_fingerprints"]) == 2
    assert "alpha" not in ident and "samples" not in ident  # Shepard's, not mean-value's
    assert "n_jobs" not in ident and "verbose" not in ident  # how, not what
    assert mv == TemplateDescriptor(templates=["sphere", "hand"], alpha=1.0)  # alpha does not matter here
    assert mv != TemplateDescriptor(templates=["sphere", "hand"], tolerance=1e-6)
    sh = TemplateDescriptor(mapping="shepard", alpha=3)
    assert sh.identity()["alpha"] == 3.0 and "tolerance" not in sh.identity()
    json.dumps(ident)  # JSON-able


def test_from_identity_round_trip():
    est = TemplateDescriptor(templates=["sphere", "fish"], mapping="shepard", samples=500, families=["template", "d2"])
    again = TemplateDescriptor.from_identity(est.identity())
    assert again.identity() == est.identity()


def test_block_cache_parameters_follow_the_table():
    mv, sh = TemplateDescriptor(tolerance=1e-4).blocks()[0], TemplateDescriptor(mapping="shepard").blocks()[0]
    assert mv.params() == {"kind": "mean-value", "tolerance": 1e-4}
    assert sh.params() == {"kind": "shepard", "alpha": 2.0, "samples": 20_000, "random_state": 0}
    assert [b.family for b in TemplateDescriptor(families=["d2", "template"]).blocks()] == ["d2", "template"]


def test_template_objects_keep_their_own_N():
    T8 = Template.load("sphere", n_harmonics=8)
    est = TemplateDescriptor(templates=[T8, "hand"], n_harmonics=12)
    assert [t.n_harmonics for t in est.template_objects()] == [8, 12]
    assert est.family_slices() == {"template": slice(0, 20)}


def test_transform_equals_describe_and_families_concatenate():
    paths = Dataset.sample().paths[:2]
    est = TemplateDescriptor(templates=["sphere", "hand"], families=["template", "shape-dna", "d2"], verbose=False)
    X = est.transform(paths)
    cols = est.family_slices()
    assert X.shape == (2, 40 + 20 + 64)
    one = describe(load_mesh(paths[0]), ["sphere", "hand"])
    assert np.array_equal(X[0, cols["template"]], one)
    res = est.describe_batch(paths)
    assert np.array_equal(res.family("d2"), X[:, cols["d2"]])
    np.testing.assert_allclose(res.family("d2").sum(axis=1), 1.0, rtol=1e-12)  # D2 is a histogram
    # sorted eigenvalues, stored as λ_i·A / i (the default Shape-DNA weighting)
    assert np.all(np.diff(res.family("shape-dna") * np.arange(1, 21), axis=1) >= 0)


# ---------------------------------------------------------------- the CLI


def _subparsers(parser):
    for action in parser._actions:
        if action.__class__.__name__ == "_SubParsersAction":
            for name, sub in action.choices.items():
                yield name, sub
                yield from _subparsers(sub)


def test_every_parameter_flag_comes_from_the_table():
    """Wherever a parameter's flag appears in a command, it is the table's (same dest, same default)."""
    flag_owner = {f: p for p in PARAMS for f in p.flags}
    seen = 0
    for name, sub in _subparsers(build_parser()):
        for action in sub._actions:
            for opt in action.option_strings:
                if opt in flag_owner:
                    seen += 1
                    assert action.dest == flag_owner[opt].name, (name, opt)
    assert seen > 20


def test_no_command_declares_a_parameter_under_another_flag():
    """A parameter reaches a command only through the table: no option of another spelling has its name as dest."""
    table = {f for p in PARAMS for f in p.flags}
    names = {p.name for p in PARAMS}
    for name, sub in _subparsers(build_parser()):
        for action in sub._actions:
            if action.dest in names and action.option_strings:
                assert set(action.option_strings) <= table, (name, action.option_strings)
                assert tuple(action.option_strings) == param(action.dest).flags, (name, action.option_strings)


def test_cli_describe_writes_identity_as_params(tmp_path):
    from template_descriptor.cli import main
    from template_descriptor.descriptor_file import load_descriptors

    paths = [str(p) for p in Dataset.sample().paths[:2]]
    out = tmp_path / "d.npz"
    assert main(["describe", *paths, "-t", "sphere", "--family", "template,d2", "--quiet",
                 "--no-cache", "--out", str(out)]) == 0
    z = load_descriptors(out)
    est = TemplateDescriptor(templates="sphere", families=["template", "d2"])
    assert json.loads(z["params"]) == json.loads(json.dumps(est.identity()))
    assert list(z["families"]) == ["template", "d2"]
    assert z["family_template"].shape == (2, 20) and z["family_d2"].shape == (2, 64)
    assert np.array_equal(z["descriptors"], np.hstack([z["family_template"], z["family_d2"]]))


@pytest.mark.parametrize("argv, message", [
    (["--tolerance", "nan"], "tolerance must be finite"),
    (["-t", "sphere,,sphere"], "empty name"),
    (["--samples", "0"], "samples must be at least 1"),
])
def test_cli_refuses_bad_values_before_work(tmp_path, capsys, argv, message):
    from template_descriptor.cli import main

    out = tmp_path / "d.npz"
    assert main(["describe", "no-such-file.off", *argv, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_param_lookup_names_the_choices():
    with pytest.raises(ValueError, match="parameters: templates, mapping"):
        param("harmonics")
