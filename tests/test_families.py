"""The families wing: one module per family, one table (template_descriptor.families.FAMILIES) that the
estimator, the blocks, the fusion's metrics, the cache keys and the CLI read."""

from __future__ import annotations

import importlib
import sys
import types
from dataclasses import dataclass

import numpy as np
import pytest

from template_descriptor import TemplateDescriptor, families
from template_descriptor.cli import main
from template_descriptor.errors import ParameterError
from template_descriptor.families import FAMILIES, FamilyBlock, family
from template_descriptor.mesh import icosphere, normalize
from template_descriptor.params import PARAMS
from template_descriptor.retrieval import METRICS


@pytest.mark.parametrize("row", FAMILIES, ids=lambda f: f.name)
def test_each_row_names_a_module_whose_blocks_say_what_the_row_says(row):
    module = importlib.import_module(f"template_descriptor.families.{row.module}")
    cls = getattr(module, row.block)
    blocks = module.blocks(TemplateDescriptor(families=(row.name,), templates=("sphere",)))
    assert blocks and all(isinstance(b, cls) and b.family == row.name for b in blocks)
    for b in blocks:
        assert b.takes_points == row.points
        assert b.rotation_free == (row.pose != "pca")
        assert b.needs_closed == (row.mesh == "closed")  # the template family's default mapping: mean-value
        assert b.closes_soups == (row.mesh == "closed-for-soups")
        assert b.params()["kind"] in (row.name, "mean-value")
        assert b.width > 0 and b.tag


def test_the_fusion_metrics_are_the_tables():
    assert METRICS == {"template": "euclidean", "shape-dna": "euclidean", "d2": "cityblock", "energy": "cityblock",
                       "views": "cityblock-axes"}


def test_a_familys_parameters_are_the_params_rows_that_name_it_and_its_cache_key_holds_them():
    assert {f.name: f.params for f in FAMILIES} == {
        "template": ("templates", "mapping", "n_harmonics", "alpha", "samples", "tolerance", "random_state"),
        "shape-dna": ("n_eigenvalues", "shape_dna_weighting"), "d2": ("random_state", "d2_bins"),
        "energy": ("tolerance",), "views": ()}
    assert all(param_of in {p.name for p in PARAMS} for f in FAMILIES for param_of in f.params)
    e = TemplateDescriptor(families=("shape-dna", "d2"))
    keys = {b.family: set(b.params()) - {"kind"} for b in e.blocks()}
    assert keys == {"shape-dna": set(family("shape-dna").params), "d2": set(family("d2").params)}
    # a parameter of one family changes that family's key only
    other = TemplateDescriptor(families=("shape-dna", "d2"), d2_bins=32)
    assert [a.params() == b.params() for a, b in zip(e.blocks(), other.blocks())] == [True, False]


def test_an_unknown_family_is_refused_with_the_tables_names():
    with pytest.raises(ParameterError, match="unknown family 'vews'.*views"):
        TemplateDescriptor(families=("template", "vews"))
    with pytest.raises(ParameterError, match="unknown family"):
        TemplateDescriptor().set_params(families="nope")


def test_a_row_with_a_wrong_kind_of_mesh_is_refused():
    with pytest.raises(ParameterError, match="mesh must be one of"):
        families.Family("x", "x", "cityblock", "watertight", False, "pca", "x", "X")


def test_adding_a_family_is_one_module_and_one_row(monkeypatch):
    """A family the package has never seen, given only as a module and a row, is described by the estimator,
    stored under its own columns, and identified by its block's parameters."""

    @dataclass(frozen=True)
    class AreaBlock(FamilyBlock):
        family = "area"
        width = 1
        tag = "area:1"

        def params(self) -> dict:
            return {"kind": "area"}

        def compute(self, S) -> np.ndarray:
            A = np.cross(S.vertices[S.faces[:, 1]] - S.vertices[S.faces[:, 0]],
                         S.vertices[S.faces[:, 2]] - S.vertices[S.faces[:, 0]])
            return np.array([0.5 * np.linalg.norm(A, axis=1).sum()])

    module = types.ModuleType("template_descriptor.families.area")
    module.AreaBlock = AreaBlock
    module.blocks = lambda e: [AreaBlock()]
    monkeypatch.setitem(sys.modules, "template_descriptor.families.area", module)
    row = families.Family("area", "surface area", "euclidean", "as-is", False, "pca", "area", "AreaBlock")
    monkeypatch.setattr(families, "FAMILIES", (*FAMILIES, row))
    monkeypatch.setitem(families._BY_NAME, "area", row)

    M = icosphere(2, radius=5.0)
    e = TemplateDescriptor(families=("d2", "area"), verbose=False)
    x = e.describe_one(M)
    cols = e.family_slices()
    assert cols["area"] == slice(64, 65)
    # the pipeline hands the family the model normalized as its row says (pca: paper §2, unit variance)
    assert x[cols["area"]][0] == pytest.approx(AreaBlock().compute(normalize(M))[0], rel=1e-12)
    assert x[cols["area"]][0] != pytest.approx(AreaBlock().compute(M)[0], rel=1e-3)
    assert e.identity()["families"] == ["d2", "area"]


def test_cli_families_lists_every_row(capsys):
    assert main(["families"]) == 0
    out = capsys.readouterr().out
    for row in FAMILIES:
        assert row.name in out and row.summary in out
    assert "--n-eigenvalues" in out  # the flags of a family's parameters


def test_the_tables_metric_names_are_the_ones_retrieval_computes():
    from template_descriptor.retrieval import DISTANCE_METRICS

    assert families.METRIC_NAMES == DISTANCE_METRICS
