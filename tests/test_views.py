"""The view family (:mod:`template_descriptor.views`): the z-buffer's depths, invariances, width, API, CLI, index."""

from __future__ import annotations

import json

import numpy as np
import pytest

from template_descriptor import TemplateDescriptor
from template_descriptor import views as vw
from template_descriptor.cli import main
from template_descriptor.datasets import Dataset
from template_descriptor.io import load_mesh
from template_descriptor.mesh import Mesh, icosphere
from template_descriptor.retrieval import METRICS

SAMPLE = Dataset.sample()


def _model(i: int = 0) -> Mesh:
    return load_mesh(SAMPLE.paths[i])


def _centres(R: int) -> np.ndarray:
    return -1 + (np.arange(R) + 0.5) * 2 / R


def _l1(a, b) -> float:
    return float(np.abs(a - b).sum())


def test_zbuffer_depth_of_a_tilted_plane_is_exact_at_every_covered_pixel():
    """Two triangles of the plane w = 0.3 u - 0.2 v over [-0.8, 0.8]²: planar interpolation is exact."""
    R = 32
    uv = np.array([[-0.8, -0.8], [0.8, -0.8], [0.8, 0.8], [-0.8, 0.8]])
    P = np.column_stack([np.zeros(4), uv]).astype(float)  # axis 0 is the view direction
    P[:, 0] = 0.3 * uv[:, 0] - 0.2 * uv[:, 1]
    img = vw.rasterize(P, np.array([[0, 1, 2], [0, 2, 3]]), R, marks=True)[0]
    c = _centres(R)
    U, V = np.meshgrid(c, c, indexing="ij")
    inside = (np.abs(U) < 0.8 - 1e-9) & (np.abs(V) < 0.8 - 1e-9)
    w = 0.3 * U - 0.2 * V
    assert np.all(img[2][inside] == 1)
    marked = np.zeros((R, R), bool)  # the pixels of the vertices, which each vertex marks with its own depth
    marked[np.clip(((uv + 1) * R / 2).astype(int), 0, R - 1).T.tolist()] = True
    exact = inside & ~marked
    np.testing.assert_allclose(img[0][exact], (1 + w[exact]) / 2, atol=1e-12)
    np.testing.assert_allclose(img[1][exact], (1 - w[exact]) / 2, atol=1e-12)
    assert np.abs(img[0][inside] - (1 + w[inside]) / 2).max() < 1 / R  # within a pixel's depth elsewhere
    plain = vw.rasterize(P, np.array([[0, 1, 2], [0, 2, 3]]), R)[0]  # the family's z-buffer: no vertex marks
    np.testing.assert_allclose(plain[0][inside], (1 + w[inside]) / 2, atol=1e-12)
    assert np.array_equal(plain[2] > 0, inside)
    assert not img[2][(np.abs(U) > 0.8 + 2 / R) | (np.abs(V) > 0.8 + 2 / R)].any()  # no pixel a pixel off


@pytest.mark.parametrize("method", ["zbuffer", "zbuffer+vertices"])
def test_zbuffer_of_a_sphere_is_its_analytic_depth_within_a_pixel_and_radially_symmetric(method):
    S = icosphere(4)
    R = 64
    imgs = vw.images(S.vertices, S.faces, R, method, fit=False)
    c = _centres(R)
    U, V = np.meshgrid(c, c, indexing="ij")
    r = np.hypot(U, V)
    inner = r < 1 - 2 / R
    for a in range(3):
        front, back, sil = imgs[a]
        assert sil[inner].all() and not sil[r > 1 + 2 / R].any()
        ri = r[inner]
        exact = (1 + np.sqrt(1 - ri ** 2)) / 2
        # within a pixel: the depth of the sphere at most a pixel's half-diagonal from the centre (a vertex marks
        # its pixel with its own depth), plus the facets' sag
        tol = ri / (2 * np.sqrt(1 - ri ** 2)) * np.sqrt(2) / R + 2e-3
        assert np.all(np.abs(front[inner] - exact) <= tol) and np.all(np.abs(back[inner] - exact) <= tol)
        assert np.abs(front[inner] - exact).mean() < 0.1 / R
        core = r < 0.8  # a radial picture equals its mirror images (at the rim a pixel's shift is a large depth)
        assert np.abs(front - front[::-1])[core].max() < 2 / R and np.abs(front - front[:, ::-1])[core].max() < 2 / R
        assert np.abs(front - front.T)[core].max() < 2 / R


def test_fitted_images_touch_their_border_and_unfitted_ones_fit_in_the_unit_disc():
    M = _model(3)
    fitted = vw.images(M.vertices, M.faces, 32, "zbuffer", fit=True)
    ball = vw.images(M.vertices, M.faces, 32, "zbuffer", fit=False)
    for a in range(3):
        sil = fitted[a, 2]
        assert sil[0].any() or sil[-1].any() or sil[:, 0].any() or sil[:, -1].any()
        assert ball[a, 2].sum() <= sil.sum()  # the fitted image magnifies


def _transform(M: Mesh, A: np.ndarray, scale: float = 1.0, shift=(0.0, 0.0, 0.0)) -> Mesh:
    return Mesh(scale * M.vertices @ A.T + np.asarray(shift), M.faces)


def test_block_is_invariant_to_flips_of_principal_axes_scale_and_translation():
    M = _model(0)
    b = vw.views_block(M.vertices, M.faces)
    other = _model(5)
    far = _l1(b, vw.views_block(other.vertices, other.faces))
    c, axes, _ = vw.frame(M.vertices, M.faces)
    Mc = Mesh(M.vertices - c, M.faces)
    for signs in ((-1, 1, 1), (1, -1, 1), (1, 1, -1), (-1, -1, 1), (-1, -1, -1)):
        A = axes.T @ np.diag(signs) @ axes  # reflections and half-turns about the principal axes
        T = _transform(Mc, A, scale=3.7, shift=(5.0, -2.0, 0.5))
        assert _l1(b, vw.views_block(T.vertices, T.faces)) < 1e-3 * far
    T = _transform(M, np.eye(3), scale=0.01, shift=(100.0, 0, 0))
    assert _l1(b, vw.views_block(T.vertices, T.faces)) < 1e-3 * far


def test_block_barely_moves_under_a_random_rotation():
    M = _model(0)
    q, _ = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))
    b = vw.views_block(M.vertices, M.faces)
    T = _transform(M, q)
    other = _model(5)
    assert _l1(b, vw.views_block(T.vertices, T.faces)) < 0.05 * _l1(b, vw.views_block(other.vertices,
                                                                                        other.faces))


def test_block_width_finite_normalised_and_the_family_in_the_api():
    assert vw.width() <= 512
    est = TemplateDescriptor(families=("views",), verbose=False)
    res = est.describe_batch([str(p) for p in SAMPLE.paths[:3]])
    X = res.family("views")
    assert X.shape == (3, vw.width()) and np.isfinite(X).all()
    np.testing.assert_allclose(X.reshape(3, 9, -1).sum(axis=2), 1.0, atol=1e-9)  # nine L1-normalised spectra
    assert METRICS["views"] in ("cityblock", "euclidean")
    (b,) = est.blocks()
    assert b.family == "views" and not b.needs_closed and not b.closes_soups and b.width == vw.width()


def test_open_soup_is_described_as_it_is():
    """A mesh with half its faces gone (open, no remesh) still gets a block, and differs from the whole."""
    M = _model(0)
    half = Mesh(M.vertices, M.faces[: len(M.faces) // 2])
    est = TemplateDescriptor(families=("views",), verbose=False)
    a, b = est.describe_one(M), est.describe_one(half)
    assert b.shape == (vw.width(),) and np.isfinite(b).all() and _l1(a, b) > 0


@pytest.mark.parametrize("flag", ["views", "views,d2"])
def test_cli_describe_index_build_and_query_with_family_views(tmp_path, capsys, flag):
    paths = [str(p) for p in SAMPLE.paths[:4]]
    out = tmp_path / "d.npz"
    assert main(["describe", *paths[:2], "--family", flag, "--out", str(out), "--quiet"]) == 0
    with np.load(out, allow_pickle=False) as z:
        assert z["descriptors"].shape[0] == 2 and list(z["families"]) == flag.split(",")
    idx = tmp_path / "v.index"
    assert main(["index", "build", *paths, "--family", flag, "--out", str(idx), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["query", paths[2], "--index", str(idx), "--top", "3", "--json"]) == 0
    hit = json.loads(capsys.readouterr().out)["hits"][0]
    assert hit["name"] == SAMPLE.names[2] and hit["distance"] == 0.0


def test_render_views_writes_a_png(tmp_path, capsys):
    png = tmp_path / "views.png"
    assert main(["render", str(SAMPLE.paths[0]), "--views", "--out", str(png)]) == 0
    from PIL import Image

    with Image.open(png) as im:
        assert im.size[0] > 400 and im.size[1] > 300


def test_identity_names_the_view_constants_so_an_index_refuses_other_ones():
    from template_descriptor.errors import IndexMismatchError
    from template_descriptor.index import check_identity

    idt = TemplateDescriptor(families=("views", "d2")).identity()
    assert idt["views"] == vw.tag() and "views" not in TemplateDescriptor(families=("d2",)).identity()
    with pytest.raises(IndexMismatchError, match="views"):
        check_identity(idt, {**idt, "views": "views:pca3:splats60000:R32"})


def test_faiss_l1_serves_view_blocks_as_the_exact_search_does():
    """The family's metric in FAISS (IVF, METRIC_L1), searched exhaustively, finds the exact L1 neighbours."""
    pytest.importorskip("faiss")
    from template_descriptor.search import ExactSearch, FaissSearch

    rng = np.random.default_rng(0)
    X = rng.gamma(1.0, size=(400, vw.width()))
    X = (X.reshape(400, 9, -1) / X.reshape(400, 9, -1).sum(axis=2, keepdims=True)).reshape(400, -1)
    metric = METRICS["views"]
    d0, i0 = ExactSearch(X, metric).search(X[:20], 5)
    d1, i1 = FaissSearch(X, "ivf", metric=metric, nlist=8, nprobe=8).search(X[:20], 5)
    assert np.array_equal(i0, i1) and np.allclose(d0, d1)
