"""The notebooks run top to bottom in a fresh kernel, headless, and show their pictures.

Each notebook in notebooks/ is executed with nbclient (kernel ``python3`` of
this interpreter, working directory notebooks/, pyvista off-screen through
conftest's ``PYVISTA_OFF_SCREEN``), on the bundled sample: ``TD_FULL`` is
removed from the kernel's environment so 03_retrieval.ipynb never switches to
the full benchmark here.  ``scripts/run_notebooks.py`` is the same execution
writing the outputs back (how the committed outputs are made).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
REQUIRED = ("01_pipeline.ipynb", "02_templates.ipynb", "03_retrieval.ipynb")
#: Seconds one cell may take (each notebook runs in well under a minute on the sample).
CELL_TIMEOUT = 240
#: Largest committed notebook (outputs included), bytes.
MAX_BYTES = 2_000_000

ALL = sorted(p.name for p in NOTEBOOKS.glob("*.ipynb"))


def test_the_three_notebooks_exist():
    assert set(REQUIRED) <= set(ALL), f"missing in notebooks/: {sorted(set(REQUIRED) - set(ALL))}"


def _outputs(nb, kind: str) -> list:
    return [out for cell in nb.cells if cell.cell_type == "code" for out in cell.get("outputs", [])
            if out.get("output_type") == kind or kind in out.get("data", {})]


@pytest.mark.parametrize("name", ALL)
def test_committed_notebook_is_static_and_small(name):
    path = NOTEBOOKS / name
    assert path.stat().st_size < MAX_BYTES, f"{name} is {path.stat().st_size} bytes; downscale its renders"
    nb = nbformat.read(path, as_version=4)
    assert not _outputs(nb, "error"), f"{name} was committed with an error in its outputs"
    flags = [c.source for c in nb.cells if c.cell_type == "code" and c.source.lstrip().startswith("INTERACTIVE")]
    assert flags and all("INTERACTIVE = False" in f for f in flags), (
        f"{name}: the flag cell must read INTERACTIVE = False so that the notebook runs headless"
    )


@pytest.mark.parametrize("name", ALL)
def test_notebook_runs_headless_with_images(name, monkeypatch):
    monkeypatch.delenv("TD_FULL", raising=False)
    monkeypatch.setenv("PYVISTA_OFF_SCREEN", "true")
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    for cell in nb.cells:  # start from a clean notebook: every output below comes from this run
        if cell.cell_type == "code":
            cell.outputs, cell.execution_count = [], None
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT, kernel_name="python3", record_timing=False,
                                     resources={"metadata": {"path": str(NOTEBOOKS)}})
    client.execute()  # raises CellExecutionError, with the traceback, if a cell fails
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.execution_count is not None for c in code), f"{name}: some cells did not run"
    assert not _outputs(nb, "error")
    images = _outputs(nb, "image/png")
    assert images, f"{name} produced no image/png output"
    for out in images:  # each a real PNG, not an empty placeholder
        data = out["data"]["image/png"]
        assert isinstance(data, str) and len(data) > 1000
    # renders from template_descriptor.render (Rendering._repr_png_) *and* matplotlib figures both show up
    reprs = [out for out in images if "text/plain" in out["data"] and "Rendering" in out["data"]["text/plain"]]
    assert reprs, f"{name}: no 3-D render among its images"
    json.dumps(nbformat.writes(nb))  # the executed notebook serializes
    if any("TD_FULL" in c.source for c in code):  # it ran on the bundled sample, not the full benchmark
        from template_descriptor.datasets import Dataset

        printed = "".join(out.get("text", "") for out in _outputs(nb, "stream"))
        assert f"bundled sample: {len(Dataset.sample())} models" in printed, (
            f"{name} did not report running on the bundled sample; its printed output: {printed[:300]!r}"
        )


# ------------------------------------------------- the grid renderer the notebooks use


def test_render_meshes_grid_of_plain_and_coloured_panels():
    import numpy as np

    from template_descriptor.mesh import sphere_mesh
    from template_descriptor.render import render_meshes

    S = sphere_mesh(200)
    small = S.copy_with(vertices=0.3 * S.V)
    pic = render_meshes([S, small, S], [None, None, S.V[:, 0]], titles=["a", "b", "c"], n_cols=2, center=0.0,
                        colors=["#ff0000", "#0000ff", "#000000"], link_views=False, panel_size=(160, 140))
    assert pic.size == (320, 280)  # 3 panels in 2 columns: 2 rows
    rgb = pic.image.astype(int)
    panels = [rgb[:140, :160], rgb[:140, 160:], rgb[140:, :160], rgb[140:, 160:]]
    reds = [int(((p[..., 0] > p[..., 2] + 80) & (p[..., 1] < 120)).sum()) for p in panels]
    blues = [int(((p[..., 2] > p[..., 0] + 80) & (p[..., 1] < 120)).sum()) for p in panels]
    assert reds[0] > 1000 and blues[0] < 50  # the red plain panel
    assert blues[1] > 1000 and reds[1] < 50  # the blue one, framed on its own (small) mesh
    assert reds[2] > 200 and blues[2] > 200  # coloured by x about 0: both ends of the diverging map
    assert (panels[3] > 250).all(axis=-1).mean() > 0.99  # the empty fourth cell stays background
    linked = render_meshes([S, small], panel_size=(160, 140), colors="#0000ff")
    b = linked.image.astype(int)
    count = [int(((p[..., 2] > p[..., 0] + 80)).sum()) for p in (b[:, :160], b[:, 160:])]
    assert count[1] < 0.3 * count[0]  # one camera: the small sphere looks small
    with np.testing.assert_raises(ValueError):
        render_meshes([S, S], [S.V[:10, 0], None])
