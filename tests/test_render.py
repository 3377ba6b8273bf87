"""Rendering (off-screen): the PNGs are real pictures with the documented colouring."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from template_descriptor.cli import main
from template_descriptor.errors import TemplateError
from template_descriptor.io import load_mesh
from template_descriptor.mesh import normalize, sphere_mesh
from template_descriptor.render import (
    PANEL_SIZE,
    Rendering,
    parse_indices,
    render_eigenfunctions,
    render_function,
    render_mapping,
    symmetric_clim,
)
from template_descriptor.template import Template

SAMPLE_MODEL = Path(__file__).resolve().parents[1] / "template_descriptor" / "sample" / "181.off"


def _read_png(path: Path) -> np.ndarray:
    """RGB in 0..255 as read back from the file (not the in-memory image)."""
    img = mpimg.imread(path)
    assert img.dtype == np.float32 and img.ndim == 3
    return np.round(img[..., :3] * 255.0)


def _reds_blues(rgb: np.ndarray) -> tuple[int, int]:
    r, b = rgb[..., 0], rgb[..., 2]
    return int((r > b + 60).sum()), int((b > r + 60).sum())


def _panels(rgb: np.ndarray, rows: int, cols: int) -> list[np.ndarray]:
    h, w = rgb.shape[0] // rows, rgb.shape[1] // cols
    return [rgb[i * h:(i + 1) * h, j * w:(j + 1) * w] for i in range(rows) for j in range(cols)]


def _assert_real_picture(path: Path, size: tuple[int, int]) -> np.ndarray:
    assert path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rgb = _read_png(path)
    assert (rgb.shape[1], rgb.shape[0]) == size
    assert rgb.std() > 10.0, "the picture is (nearly) blank"
    white = (rgb > 250).all(axis=-1).mean()
    assert 0.2 < white < 0.98, f"background fraction {white:.2f}: no object, or no background"
    return rgb


def test_symmetric_clim():
    assert symmetric_clim(np.array([-0.5, 2.0])) == (-2.0, 2.0)
    lo, hi = symmetric_clim(np.array([0.7, 1.1, np.nan]), center=1.0)
    assert lo == pytest.approx(0.7) and hi == pytest.approx(1.3)
    lo, hi = symmetric_clim(np.zeros(5))
    assert lo < 0 < hi and hi == -lo


def test_parse_indices():
    assert parse_indices("1-8") == list(range(1, 9))
    assert parse_indices("2,4, 6-7") == [2, 4, 6, 7]
    assert parse_indices(3) == [3] and parse_indices([5, 1]) == [5, 1]
    for bad in ["0-3", "a-b", "5-2", ""]:
        with pytest.raises(TemplateError):
            parse_indices(bad)


def test_render_function_diverging(tmp_path):
    """x on a sphere: a diverging map centred at 0 shows both red (x > 0) and blue (x < 0)."""
    S = sphere_mesh(400)
    res = render_function(S.V, S.F, S.V[:, 0], center=0.0, out=tmp_path / "x.png", title="x")
    assert isinstance(res, Rendering) and res.path == tmp_path / "x.png"
    rgb = _assert_real_picture(res.path, PANEL_SIZE)
    reds, blues = _reds_blues(rgb)
    assert reds > 500 and blues > 500
    # the red half is on the +x side of the picture (the camera's right is +x)
    cols = np.nonzero((rgb[..., 0] > rgb[..., 2] + 60).any(axis=0))[0]
    colb = np.nonzero((rgb[..., 2] > rgb[..., 0] + 60).any(axis=0))[0]
    assert cols.mean() > colb.mean()
    assert res._repr_png_()[:4] == b"\x89PNG"


def test_render_function_checks_values():
    S = sphere_mesh(100)
    with pytest.raises(ValueError, match="one entry per vertex"):
        render_function(S.V, S.F, np.zeros(7))


def test_render_eigenfunctions_grid(tmp_path):
    T = Template.load("sphere", n_harmonics=4)
    res = render_eigenfunctions(T, "1-6", out=tmp_path / "eig.png", n_cols=3)  # extends the basis to 6
    rgb = _assert_real_picture(res.path, (3 * PANEL_SIZE[0], 2 * PANEL_SIZE[1]))
    panels = _panels(rgb, 2, 3)
    reds, blues = _reds_blues(panels[0])
    assert reds > 1000 and blues == 0, "φ_1 is constant and positive: one colour"
    reds, blues = _reds_blues(np.concatenate(panels[1:]))
    assert reds > 1000 and blues > 1000, "φ_2..φ_6 change sign: red and blue expected"
    # one camera: the sphere occupies the same pixels in every panel
    masks = [(p < 250).any(axis=-1) for p in panels]
    for m in masks[1:]:
        assert (m != masks[0]).mean() < 0.08


def test_render_eigenfunctions_by_name_in_memory():
    res = render_eigenfunctions("hand", [2], window_size=(300, 240))
    assert res.path is None and res.size == (300, 240) and res.image.std() > 10


def test_render_mapping_with_given_f_hat(tmp_path):
    """f_hat = f_T gives g ≡ 1: the g panel carries the diverging map's centre colour only."""
    T = Template.load("sphere")
    res = render_mapping(SAMPLE_MODEL, T, out=tmp_path / "m.png", f_hat=T.f_T.copy(), window_size=(900, 320))
    rgb = _assert_real_picture(res.path, (900, 320))
    model, f_hat, g = _panels(rgb, 1, 3)
    for panel in (model, f_hat):
        assert (panel < 250).any(axis=-1).mean() > 0.03  # something is drawn
    core = g[40:-40, 40:-110]  # the sphere, away from the titles and the colour bar
    drawn = (core < 245).any(axis=-1)
    assert drawn.mean() > 0.1
    reds, blues = _reds_blues(core)
    assert reds == 0 and blues == 0


def test_render_mapping_rejects_wrong_f_hat():
    with pytest.raises(ValueError, match="one value per template vertex"):
        render_mapping(SAMPLE_MODEL, "sphere", f_hat=np.ones(3))


def test_render_interactive_returns_plotter():
    S = sphere_mesh(100)
    p = render_function(S.V, S.F, S.V[:, 2], interactive=True, off_screen=True)
    import pyvista as pv

    assert isinstance(p, pv.Plotter)
    img = p.screenshot(return_img=True)
    p.close()
    assert img.shape[:2] == (PANEL_SIZE[1], PANEL_SIZE[0])


def test_render_mapping_mean_value(tmp_path):
    S = normalize(load_mesh(SAMPLE_MODEL))
    res = render_mapping(S, "sphere", "mean-value", out=tmp_path / "mv.png", normalize_mesh=False)
    rgb = _assert_real_picture(res.path, res.size)
    g = _panels(rgb, 1, 3)[2]
    reds, blues = _reds_blues(g)
    assert reds + blues > 100, "g of a hand on the sphere is far from constant"


def test_cli_show_and_render(tmp_path, capsys):
    out = tmp_path / "eig.png"
    assert main(["template", "show", "hand", "--eigenfunctions", "1-4", "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    _assert_real_picture(out, (4 * PANEL_SIZE[0], PANEL_SIZE[1]))
    assert main(["template", "show", "hand", "--eigenfunctions", "0-2", "--out", str(out)]) == 2
    assert "start at 1" in capsys.readouterr().err


def test_cli_render(tmp_path, capsys):
    out = tmp_path / "f.png"
    assert main(["render", str(SAMPLE_MODEL), "--template", "sphere", "--out", str(out)]) == 0
    _assert_real_picture(out, Rendering(mpimg.imread(out)).size)
