"""The view family (:mod:`template_descriptor.views`): the z-buffer's depths, invariances, width, API, CLI, index."""

from __future__ import annotations

import itertools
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


def test_zbuffer_along_a_turned_frame_is_the_axis_zbuffer_of_the_turned_vertices():
    """The generic kernel along a view frame M (rows u, v, w) draws what the axis kernel draws of the vertices
    turned into that frame (along axis 2 u, v, w are x, y, z)."""
    S = icosphere(3)
    P = S.vertices * [0.9, 0.6, 0.4]  # an ellipsoid: no view looks like another
    q, _ = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))
    got = vw.zbuffer(P, S.faces, q[None], [1.3], 48)[0]
    ref = vw.rasterize(P @ q.T, S.faces, 48, [1.3, 1.3, 1.3])[2]
    assert np.mean(np.abs(got - ref) > 1e-9) < 0.01  # the same pixels, but for a few on the rim
    np.testing.assert_allclose(got[2].sum(), ref[2].sum(), rtol=0.01)


def test_view_frames_are_the_principal_axes_then_the_four_cube_diagonals():
    M = vw.view_matrices()
    assert M.shape == (7, 3, 3) and vw.view_matrices(False).shape == (3, 3, 3)
    for m in M:  # each a rotation or a reflection: orthonormal rows
        np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
    np.testing.assert_array_equal(M[:3, 2], np.eye(3))  # w along e_a, u and v the other two in increasing order
    np.testing.assert_array_equal(M[0, :2], np.eye(3)[[1, 2]])
    np.testing.assert_array_equal(M[1, :2], np.eye(3)[[0, 2]])
    np.testing.assert_array_equal(M[2, :2], np.eye(3)[[0, 1]])
    np.testing.assert_allclose(M[3:, 2], np.array(vw.DIAGONALS) / np.sqrt(3), atol=1e-12)


def test_zbuffer_of_a_sphere_is_its_analytic_depth_in_every_view_and_radially_symmetric():
    S = icosphere(4)
    R = 64
    M = vw.view_matrices()
    imgs = vw.zbuffer(S.vertices, S.faces, M, np.ones(len(M)), R)
    c = _centres(R)
    U, V = np.meshgrid(c, c, indexing="ij")
    r = np.hypot(U, V)
    inner = r < 1 - 2 / R
    for a in range(len(M)):
        front, back, sil = imgs[a]
        assert sil[inner].all() and not sil[r > 1 + 1e-9].any()
        exact = (1 + np.sqrt(1 - r[inner] ** 2)) / 2
        assert np.abs(front[inner] - exact).max() < 3e-3 and np.abs(back[inner] - exact).max() < 3e-3  # facets' sag
        core = r < 0.8
        assert np.abs(front - front[::-1])[core].max() < 2 / R and np.abs(front - front.T)[core].max() < 2 / R


def test_images_are_pooled_supersampled_zbuffers_fitted_to_each_view():
    M = _model(3)
    imgs = vw.view_images(M.vertices, M.faces)
    assert imgs.shape == (7, 3, vw.RESOLUTION, vw.RESOLUTION) and imgs.min() >= 0 and imgs.max() <= 1
    P = vw.in_frame(M.vertices, M.faces)
    mats = vw.view_matrices()
    zoom = vw.fit_zoom(P, M.faces, mats)
    fine = vw.zbuffer(P, M.faces, mats, zoom, vw.SUPERSAMPLE * vw.RESOLUTION)
    np.testing.assert_allclose(imgs, fine.reshape(7, 3, 64, 2, 64, 2).mean(axis=(3, 5)), atol=1e-12)
    assert set(np.unique(imgs[:, 2])) <= {0, 0.25, 0.5, 0.75, 1}  # fractional coverage of the four sub-pixels
    for a in range(7):  # the projection touches the border (fitted) ...
        sil = imgs[a, 2]
        assert sil[0].any() or sil[-1].any() or sil[:, 0].any() or sil[:, -1].any()
    uv = np.einsum("dij,nj->dni", mats[:, :2], P)  # ... and fills it: the largest |u|, |v| is 1 after the zoom
    np.testing.assert_allclose(np.abs(uv * zoom[:, None, None]).max(axis=(1, 2)), 1, atol=1e-12)
    np.testing.assert_allclose(vw.images(M.vertices, M.faces), imgs[:3], atol=1e-12)  # the axis views, drawn


def _transform(M: Mesh, A: np.ndarray, scale: float = 1.0, shift=(0.0, 0.0, 0.0)) -> Mesh:
    return Mesh(scale * M.vertices @ A.T + np.asarray(shift), M.faces)


AX = 3 * vw.IMAGES_PER_AXIS * vw.axis_width()  # the axis spectra come first, then the 4 diagonal ones


def _diag_l1(a, b) -> float:
    """L1 between the diagonal spectra of two blocks, the best of the 24 orders of the second's four."""
    A, B = a[AX:].reshape(4, -1), b[AX:].reshape(4, -1)
    return min(float(np.abs(A - B[list(p)]).sum()) for p in itertools.permutations(range(4)))


def test_width_and_layout():
    f = vw.frequencies()
    assert len(f) == 41 and vw.axis_width() == 47 and vw.width() == 9 * 47 + 4 * 13 == 475 <= 512
    assert (f ** 2).sum(axis=1).max() <= 6.5 ** 2 and {tuple(k) for k in f} >= {(6, 2), (2, 6), (0, 6), (4, 5)}
    ring = vw.rings()
    assert ring.shape == (13, 13) and ring[12, 0] == 12 and ring[3, 4] == 5 and ring[12, 12] == 17
    assert "views2" in vw.tag() and "diag4" in vw.tag()


def test_block_matches_a_direct_computation_of_the_recipe():
    """From the seven pooled images: full 2-D FFTs, mirror-summed, to the power 0.75; the axis spectra as the 41
    disc entries and half the rings 7..12, L2-normalised; the diagonal silhouettes as their rings 0..12,
    L2-normalised, times 1.5."""
    M = _model(2)
    imgs = vw.view_images(M.vertices, M.faces)
    k = np.arange(13)
    ring = np.rint(np.hypot(k[:, None], k[None, :]))
    parts = []
    for a in range(7):
        f, b, s = imgs[a]
        for x in ([f + b, np.abs(f - b), s] if a < 3 else [s]):
            F = np.abs(np.fft.fft2(x))
            Q = (F[np.ix_(k, k)] + F[np.ix_(-k % 64, k)]) ** 0.75
            if a < 3:
                v = np.concatenate([[Q[i, j] for i in k for j in k if i * i + j * j <= 42.25],
                                    [0.5 * Q[ring == r].sum() for r in range(7, 13)]])
                parts.append(v / np.linalg.norm(v))
            else:
                v = np.array([Q[ring == r].sum() for r in range(13)])
                parts.append(1.5 * v / np.linalg.norm(v))
    np.testing.assert_allclose(vw.views_block(M.vertices, M.faces), np.concatenate(parts), atol=1e-12)


def test_spectra_ignore_mirror_flips_of_the_images_and_swapped_depths():
    """A sign flip of a principal axis swaps front and back and mirrors the other views' images; the axis spectra
    do not change.  The diagonal spectra (ring sums) do not change when their images are mirrored or turned."""
    M = _model(4)
    imgs = vw.view_images(M.vertices, M.faces)
    b = vw.spectra(imgs)
    flipped = imgs.copy()
    flipped[0] = imgs[0][[1, 0, 2]]  # front <-> back along e_0
    flipped[1] = imgs[1][:, ::-1]  # mirror u
    flipped[2] = imgs[2][:, :, ::-1]  # mirror v
    flipped[3] = imgs[3][:, ::-1, ::-1]
    flipped[4] = imgs[4].transpose(0, 2, 1)
    flipped[5] = np.rot90(imgs[5], axes=(1, 2))
    np.testing.assert_allclose(vw.spectra(flipped), b, atol=1e-10)
    other = imgs.copy()
    other[6, 2] = np.roll(imgs[6, 2], 5, axis=0)  # a shift changes no |DFT|; a real change does
    np.testing.assert_allclose(vw.spectra(other), b, atol=1e-10)
    assert not np.allclose(vw.spectra(imgs[[0, 1, 2, 3, 4, 5, 3]]), b)


def test_block_is_invariant_to_scale_and_translation_and_to_mirror_flips_up_to_the_diagonals_order():
    """Reflections and half-turns about the principal axes leave the axis spectra as they are and permute the
    four diagonal spectra (a flip of an axis maps the cube diagonals onto each other)."""
    M = _model(0)
    b = vw.views_block(M.vertices, M.faces)
    other = _model(5)
    far = _l1(b, vw.views_block(other.vertices, other.faces))
    c, axes, _ = vw.frame(M.vertices, M.faces)
    Mc = Mesh(M.vertices - c, M.faces)
    for signs in ((-1, 1, 1), (1, -1, 1), (1, 1, -1), (-1, -1, 1), (-1, -1, -1)):
        A = axes.T @ np.diag(signs) @ axes
        T = _transform(Mc, A, scale=3.7, shift=(5.0, -2.0, 0.5))
        t = vw.views_block(T.vertices, T.faces)
        assert _l1(b[:AX], t[:AX]) < 1e-3 * far and _diag_l1(b, t) < 1e-3 * far
    T = _transform(M, np.eye(3), scale=0.01, shift=(100.0, 0, 0))
    assert _l1(b, vw.views_block(T.vertices, T.faces)) < 1e-3 * far


def test_block_barely_moves_under_a_random_rotation():
    M = _model(0)
    q, _ = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))
    b = vw.views_block(M.vertices, M.faces)
    T = _transform(M, q)
    t = vw.views_block(T.vertices, T.faces)
    other = _model(5)
    far = _l1(b, vw.views_block(other.vertices, other.faces))
    assert _l1(b[:AX], t[:AX]) + _diag_l1(b, t) < 0.05 * far


def _axis_spectra_of_frame(P: np.ndarray, F: np.ndarray) -> np.ndarray:
    """The block of vertices already in a frame (no PCA of their own: the frame is the one given)."""
    M = vw.view_matrices()
    return vw.spectra(vw.pool(vw.zbuffer(P, F, M, vw.fit_zoom(P, F, M), vw.SUPERSAMPLE * vw.RESOLUTION)))


def test_symmetry_columns_are_the_axis_orderings_exactly_on_the_axis_spectra():
    """The six column orderings of a block are a group of permutations of its columns, and the block of a model
    whose principal axes are reordered is, on the axis spectra, exactly the block's columns so reordered (the
    diagonal spectra move to the diagonal the reordering maps them onto, up to their in-plane frame)."""
    C = vw.symmetry_columns()
    assert C.shape == (6, vw.width()) and np.array_equal(C[0], np.arange(vw.width()))
    assert all(np.array_equal(np.sort(c), np.arange(vw.width())) for c in C)
    rows = {tuple(c) for c in C}
    assert all(tuple(a[b]) in rows for a in C for b in C)  # closed under composition: a group
    M = _model(0)
    P, F = vw.in_frame(M.vertices, M.faces), np.asarray(M.faces, np.int64)
    x = _axis_spectra_of_frame(P, F)
    other = _model(5)
    far = _l1(x, vw.views_block(other.vertices, other.faces))
    for perm, c in zip(itertools.permutations(range(3)), C):
        y = _axis_spectra_of_frame(np.ascontiguousarray(P[:, list(perm)]), F)
        np.testing.assert_allclose(y[:AX], x[c][:AX], atol=1e-12)
        assert _l1(y[AX:], x[c][AX:]) < 0.25 * far


def test_the_views_distance_is_the_least_l1_over_the_axis_orderings_symmetric_and_searched_exactly():
    from template_descriptor.retrieval import distance_matrix
    from template_descriptor.search import ExactSearch, FusionState, row_distances

    rng = np.random.default_rng(1)
    X = rng.gamma(1.0, size=(60, vw.width()))
    X[30:] = np.stack([X[i][vw.symmetry_columns()[1 + i % 5]] for i in range(30)])  # reordered copies
    D = distance_matrix(X, metric="cityblock-axes")
    L1 = distance_matrix(X, metric="cityblock")
    brute = np.min([distance_matrix(X[:, c], X, metric="cityblock") for c in vw.symmetry_columns()], axis=0)
    np.testing.assert_allclose(D, np.minimum(brute, brute.T), rtol=1e-12)
    np.testing.assert_allclose(brute, brute.T, rtol=1e-12)  # the orderings are a group: symmetric as it is
    assert np.all(D <= L1 + 1e-12) and np.all(np.diag(D) == 0)
    assert np.allclose(np.diag(D[:30, 30:]), 0.0, atol=1e-12) and np.all(np.diag(L1[:30, 30:]) > 0)
    d, i = ExactSearch(X, "cityblock-axes").search(X[:30], 2)
    assert np.array_equal(np.sort(i, axis=1), np.stack([np.arange(30), np.arange(30, 60)], 1))
    np.testing.assert_allclose(row_distances(X, X[:5], np.arange(60)[None].repeat(5, 0), "cityblock-axes"),
                               D[:5], rtol=1e-12)
    assert FusionState.fit({"views": X, "d2": rng.random((60, 8))}).metrics == ("cityblock-axes", "cityblock")


def test_block_width_finite_normalised_and_the_family_in_the_api():
    est = TemplateDescriptor(families=("views",), verbose=False)
    res = est.describe_batch([str(p) for p in SAMPLE.paths[:3]])
    X = res.family("views")
    assert X.shape == (3, vw.width()) and np.isfinite(X).all() and (X >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(X[:, :AX].reshape(3, 9, -1), axis=2), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(X[:, AX:].reshape(3, 4, -1), axis=2), vw.DIAGONAL_WEIGHT, atol=1e-9)
    assert METRICS["views"] == "cityblock-axes"
    (b,) = est.blocks()
    assert b.family == "views" and not b.needs_closed and not b.closes_soups and b.width == vw.width()


def test_a_point_cloud_of_a_mesh_is_near_the_mesh_block():
    """Splats of 60k area-uniform samples (at 128, pooled) give nearly the z-buffer's block: nearer than any other
    sample model's."""
    from template_descriptor.mapping import sample_surface

    M = _model(0)
    P, _ = sample_surface(M.vertices, M.faces, 60_000, seed=0)
    x = vw.points_block(P)
    assert x.shape == (vw.width(),) and np.isfinite(x).all()
    np.testing.assert_allclose(np.linalg.norm(x[:AX].reshape(9, -1), axis=1), 1, atol=1e-9)
    b = vw.views_block(M.vertices, M.faces)
    near = _l1(b[:AX], x[:AX]) + _diag_l1(b, x)
    for i in (5, 10, 20):
        o = _model(i)
        assert near < _l1(vw.views_block(o.vertices, o.faces), x)
    assert vw.points_view_images(P).shape == (7, 3, 64, 64) and vw.points_images(P).shape == (3, 3, 64, 64)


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
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    metric = METRICS["views"]
    d0, i0 = ExactSearch(X, metric).search(X[:20], 5)
    d1, i1 = FaissSearch(X, "ivf", metric=metric, nlist=8, nprobe=8).search(X[:20], 5)
    assert np.array_equal(i0, i1) and np.allclose(d0, d1)


def test_partial_distances_are_the_least_over_scans_and_axis_orderings():
    rng = np.random.default_rng(2)
    B = rng.gamma(1.0, size=(5, 4, vw.width()))
    C = vw.symmetry_columns()
    q = B[3, 2][C[4]]  # model 3's third scan, its axes in another order
    d = vw.partial_distances(q, B)
    brute = np.array([[[np.abs(B[i, s] - q[c]).sum() for c in C] for s in range(4)] for i in range(5)]).min(axis=(1, 2))
    np.testing.assert_allclose(d, brute, rtol=1e-12)
    assert d[3] == 0.0 and np.all(np.delete(d, 3) > 0)
