"""The view family: a model described by how it looks along its principal axes and its cube diagonals.

Computed on the mesh as it is (after ``basic`` repair, never on the watertight remesh), so it needs no
topology: soups, open meshes and scans are described as they look.

1. **Frame.** The surface's area-weighted centroid and second moment (exact, from the triangles:
   :func:`template_descriptor._kernels.moments`), its principal axes e_0, e_1, e_2 (largest variance first), and
   the scale that puts the farthest used vertex at radius 1 (:func:`frame`).
2. **Views.** Seven orthographic views (:func:`view_matrices`): along each principal axis e_a (image axes u, v the
   other two, smaller index along u) and along the four cube diagonals (1, 1, 1), (1, 1, -1), (1, -1, 1),
   (1, -1, -1) of the frame.  Each view is zoomed to the model's projection (:func:`fit_zoom`: 1 / max |u|, |v|
   over the used vertices, so the projection touches the image's border).
3. **Images.** A compiled z-buffer over the triangles (:func:`zbuffer`, no vertex marks) at
   :data:`SUPERSAMPLE` × :data:`RESOLUTION` pixels per side computes, over each pixel centre, the front depth
   (1 + w_max) / 2, the back depth (1 - w_min) / 2 (w the coordinate along the view, so values in [0, 1],
   background 0) and the silhouette (1 where the surface covers the centre); each image is then mean-pooled
   :data:`SUPERSAMPLE` × :data:`SUPERSAMPLE` to :data:`RESOLUTION` × :data:`RESOLUTION` (fractional coverage at the
   rims).  A point cloud's images are splats of its points (:func:`splat`) at the same resolutions.
4. **Axis spectra.** PCA fixes the axes up to their signs.  A sign flip of e_a swaps its front and back images, so
   they enter as their sum and their absolute difference, with the silhouette; a flip of an image axis mirrors the
   image, and the magnitude of its 2-D DFT is then mirrored too, so Q(k_u, k_v) = |F(k_u, k_v)| + |F(-k_u, k_v)|
   is kept for 0 ≤ k_u, k_v ≤ :data:`KMAX` (:func:`quadrant`), compressed to Q ** :data:`MAGNITUDE_POWER`.  Each of
   the nine spectra (3 axes × sum, difference, silhouette) keeps the entries with k_u² + k_v² ≤
   :data:`FREQUENCY_RADIUS`² (:func:`frequencies`, row-major) and :data:`RING_WEIGHT` × the ring sums of Q over
   round(√(k_u² + k_v²)) = :data:`RING_MIN` … :data:`KMAX` (:func:`rings`), and is divided by its L2 norm.
5. **Diagonal spectra.** For each diagonal view only the silhouette, as Q ** :data:`MAGNITUDE_POWER` summed over
   the rings 0 … :data:`KMAX` (rotation-invariant in the image plane, so the diagonals' in-plane frames do not
   matter), divided by its L2 norm and multiplied by :data:`DIAGONAL_WEIGHT`.

The block has :func:`width` values (the nine axis spectra first, then the four diagonal ones) and is compared by
the L1 distance minimised over the six orderings of the principal axes (``retrieval.METRICS["views"]``,
``"cityblock-axes"``; :func:`symmetry_columns`), since PCA's order of two axes of near-equal variance is arbitrary.
A sign flip of a principal axis leaves the axis spectra as they are and permutes the four diagonal spectra among
themselves.

The recipe (the seven views, the pooled 128² z-buffer, the magnitude power, the disc and its ring tail, the
weights) was chosen in a study of variants on the halves of the classes of Watertight and shapedb-dev, scored on
the other halves and on the whole collections; the search over the axis orderings won on both held-out halves
(results/views.md, second round).
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["RESOLUTION", "SUPERSAMPLE", "DIAGONALS", "KMAX", "FREQUENCY_RADIUS", "RING_MIN", "MAGNITUDE_POWER",
           "RING_WEIGHT", "DIAGONAL_WEIGHT", "AXIS_VIEWS", "frame", "in_frame", "view_matrices", "fit_zoom",
           "zbuffer", "rasterize", "splat", "pool", "view_images", "images", "quadrant", "frequencies", "rings",
           "spectra", "axis_width", "width", "symmetry_columns", "views_block", "tag", "point_frame",
           "points_view_images", "points_images",
           "points_block", "denoise_points", "POINT_SAMPLES", "POINT_NEIGHBORS", "SCAN_DIRECTIONS", "SCAN_SAMPLES",
           "fibonacci_directions", "visible", "scan_points", "scan_blocks", "partial_distances"]

#: Pixels along each side of each image (after pooling).
RESOLUTION = 64
#: The z-buffer (and the splats) are made at SUPERSAMPLE × RESOLUTION pixels per side, then mean-pooled.
SUPERSAMPLE = 2
#: The cube diagonals viewed after the three principal axes (in the frame; each up to its antipode).
DIAGONALS = ((1, 1, 1), (1, 1, -1), (1, -1, 1), (1, -1, -1))
#: Views along the principal axes (the first ones), each giving three spectra.
AXIS_VIEWS = 3
#: DFT frequencies looked at: 0 ≤ k_u, k_v ≤ KMAX (and the rings up to KMAX).
KMAX = 12
#: Axis spectra: the entries with k_u² + k_v² ≤ FREQUENCY_RADIUS² kept one by one...
FREQUENCY_RADIUS = 6.5
#: ...and the ring sums for round(√(k_u² + k_v²)) = RING_MIN … KMAX, times RING_WEIGHT.
RING_MIN = 7
RING_WEIGHT = 0.5
#: Each |DFT| entry (mirror-symmetrised) is raised to this power.
MAGNITUDE_POWER = 0.75
#: The diagonal spectra (L2-normalised) are multiplied by this.
DIAGONAL_WEIGHT = 1.5
#: Images per axis: the sum and the absolute difference of the front and back depths, the silhouette.
IMAGES_PER_AXIS = 3
#: A point cloud's views are made from at most this many of its points (a seeded random subset)...
POINT_SAMPLES = 60_000
#: ...each moved onto the plane of its this many nearest (:func:`denoise_points`; 0: as they are).  A scan's noise
#: of 0.5 % of the diagonal otherwise costs its own model's rank: results/point_queries.md.
POINT_NEIGHBORS = 32


def _kernels():
    from . import _compile
    from ._views_kernels import splat_kernel, zbuffer_kernel

    _compile.announce(zbuffer_kernel, splat_kernel)
    return zbuffer_kernel, splat_kernel


def frame(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The centroid c, the principal axes (rows, largest variance first) and the scale s of a surface.

    ``(V - c) @ axes.T / s`` puts the model in its frame: centred, axes along x, y, z, farthest point at radius 1.
    """
    from ._kernels import moments

    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    _, c, C = moments(V, F)
    w, U = np.linalg.eigh(C)
    axes = U[:, np.argsort(w)[::-1]].T
    used = np.zeros(len(V), bool)
    used[F.ravel()] = True
    X = V[used] if F.size else V
    s = float(np.sqrt(((X - c) ** 2).sum(axis=1).max()))
    if not s > 0:
        s = 1.0
    return c, axes, s


def in_frame(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """The vertices in the model's :func:`frame`."""
    c, axes, s = frame(V, F)
    return np.ascontiguousarray((np.asarray(V, dtype=np.float64) - c) @ axes.T / s)


def _plane_frame(w) -> np.ndarray:
    """Rows u, v, w: an orthonormal frame whose third axis is along ``w``."""
    w = np.asarray(w, np.float64)
    w = w / np.linalg.norm(w)
    t = np.array([1.0, 0.0, 0.0]) if abs(w[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = t - (t @ w) * w
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(w, u), w])


def view_matrices(diagonals: bool = True) -> np.ndarray:
    """The view frames, (7, 3, 3) (rows u, v, w of each; (3, 3, 3) without ``diagonals``).

    Along principal axis a: u, v the other two axes in increasing order, w = e_a.  Along the diagonal S·(1, 1, 1),
    S = diag(1, ±1, ±1): the frame of (1, 1, 1) with its columns multiplied by S (:data:`DIAGONALS`).
    """
    E = np.eye(3)
    out = [np.stack([E[1], E[2], E[0]]), np.stack([E[0], E[2], E[1]]), np.stack([E[0], E[1], E[2]])]
    if diagonals:
        B = _plane_frame(DIAGONALS[0])
        out += [B * np.asarray(d, np.float64)[None, :] for d in DIAGONALS]
    return np.ascontiguousarray(np.stack(out))


def fit_zoom(P: np.ndarray, F: np.ndarray | None = None, mats: np.ndarray | None = None) -> np.ndarray:
    """Per view, the zoom that makes the projection of the surface touch the image's border: 1 / max |u|, |v| over
    the vertices ``P`` used by the faces ``F`` (all of them without ``F``); views ``mats`` (default the three
    principal axes)."""
    P = np.asarray(P, np.float64)
    if F is not None:
        used = np.zeros(len(P), bool)
        used[np.asarray(F).ravel()] = True
        P = P[used]
    M = view_matrices(False) if mats is None else np.asarray(mats, np.float64)
    m = np.abs(np.einsum("dij,nj->dni", M[:, :2], P)).max(axis=(1, 2)) if len(P) else np.zeros(len(M))
    return 1.0 / np.maximum(m, 1e-12)


def zbuffer(P: np.ndarray, F: np.ndarray, mats: np.ndarray, zoom, resolution: int, *,
            marks: bool = False) -> np.ndarray:
    """Front depth, back depth and silhouette of the triangles ``F`` over vertices ``P`` (already in the frame)
    in each view of ``mats`` (d, 3, 3), image coordinates times ``zoom`` (d,); ``marks``: each vertex also marks
    its own pixel.

    Returns
    -------
    (d, 3, R, R) float64
        ``[view, (front, back, silhouette), u, v]``.
    """
    k, _ = _kernels()
    return k(np.ascontiguousarray(P, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64),
             np.ascontiguousarray(mats, dtype=np.float64), np.ascontiguousarray(zoom, dtype=np.float64),
             int(resolution), bool(marks))


def rasterize(P: np.ndarray, F: np.ndarray, resolution: int = RESOLUTION, zoom=None, *,
              marks: bool = False) -> np.ndarray:
    """:func:`zbuffer` along the three axes of the frame, not pooled: (3, 3, R, R) ``[axis, (front, back,
    silhouette), u, v]``.  ``zoom`` (3,): default 1, the unit ball fills the image."""
    z = np.ones(3) if zoom is None else zoom
    return zbuffer(P, F, view_matrices(False), z, resolution, marks=marks)


def splat(points: np.ndarray, resolution: int = RESOLUTION, zoom=None, mats: np.ndarray | None = None) -> np.ndarray:
    """As :func:`zbuffer`, from points (already in the frame): each point marks its pixel; views ``mats`` (default
    the three axes), ``zoom`` default 1."""
    _, k = _kernels()
    M = view_matrices(False) if mats is None else np.asarray(mats, np.float64)
    z = np.ones(len(M)) if zoom is None else zoom
    return k(np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(M),
             np.ascontiguousarray(z, dtype=np.float64), int(resolution))


def pool(imgs: np.ndarray, factor: int = SUPERSAMPLE) -> np.ndarray:
    """Images (..., R·factor, R·factor) mean-pooled factor × factor to (..., R, R)."""
    s = imgs.shape
    R = s[-1] // factor
    return imgs.reshape(*s[:-2], R, factor, R, factor).mean(axis=(-3, -1))


def view_images(V: np.ndarray, F: np.ndarray, resolution: int = RESOLUTION) -> np.ndarray:
    """The (7, 3, R, R) images of a mesh (any frame): the seven :func:`view_matrices`, each fitted
    (:func:`fit_zoom`), z-buffered at :data:`SUPERSAMPLE` × ``resolution`` and pooled."""
    F = np.ascontiguousarray(F, dtype=np.int64)
    P = in_frame(V, F)
    M = view_matrices()
    return pool(zbuffer(P, F, M, fit_zoom(P, F, M), SUPERSAMPLE * int(resolution)))


def images(V: np.ndarray, F: np.ndarray, resolution: int = RESOLUTION) -> np.ndarray:
    """The (3, 3, R, R) images of a mesh along its principal axes (the first three of :func:`view_images`)."""
    F = np.ascontiguousarray(F, dtype=np.int64)
    P = in_frame(V, F)
    M = view_matrices(False)
    return pool(zbuffer(P, F, M, fit_zoom(P, F, M), SUPERSAMPLE * int(resolution)))


def frequencies(radius: float = FREQUENCY_RADIUS) -> np.ndarray:
    """The (k_u, k_v) kept one by one, 0 ≤ k_u, k_v and k_u² + k_v² ≤ radius², as an (n, 2) int array (row-major
    order)."""
    r = int(np.floor(radius))
    ku, kv = np.meshgrid(np.arange(r + 1), np.arange(r + 1), indexing="ij")
    keep = ku ** 2 + kv ** 2 <= radius ** 2 + 1e-9
    return np.stack([ku[keep], kv[keep]], axis=1)


def rings(kmax: int = KMAX) -> np.ndarray:
    """(kmax + 1, kmax + 1) int: the ring round(√(k_u² + k_v²)) of each (k_u, k_v)."""
    k = np.arange(kmax + 1)
    return np.rint(np.hypot(k[:, None], k[None, :])).astype(np.int64)


def quadrant(imgs: np.ndarray, kmax: int = KMAX) -> np.ndarray:
    """|DFT| symmetrised over mirror flips, 0 ≤ k_u, k_v ≤ kmax, unnormalised, not compressed:
    (d, 3, kmax+1, kmax+1).

    ``imgs`` are (d, 3, R, R) front/back/silhouette images; the spectra are of (front + back, |front - back|,
    silhouette) per view: Q(k_u, k_v) = |F(k_u, k_v)| + |F(-k_u, k_v)|.
    """
    front, back, sil = imgs[:, 0], imgs[:, 1], imgs[:, 2]
    return _quadrant(np.stack([front + back, np.abs(front - back), sil], axis=1), kmax)


def _quadrant(stack: np.ndarray, kmax: int) -> np.ndarray:
    M = np.abs(np.fft.rfft2(stack))  # k_v >= 0 only: the rest mirrors it
    k = np.arange(kmax + 1)
    return M[..., k, :][..., k] + M[..., (-k) % stack.shape[-2], :][..., k]


def _normalised(S: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(S, axis=-1, keepdims=True)
    return np.divide(S, n, out=np.zeros_like(S), where=n > 0)


def spectra(imgs: np.ndarray) -> np.ndarray:
    """The block from (7, 3, R, R) images (:func:`view_images`): the nine axis spectra, then the four diagonal
    ones, concatenated: (:func:`width`,)."""
    ax = imgs[:AXIS_VIEWS]
    front, back, sil = ax[:, 0], ax[:, 1], ax[:, 2]
    stack = np.concatenate([np.stack([front + back, np.abs(front - back), sil], axis=1).reshape(-1, *sil.shape[1:]),
                            imgs[AXIS_VIEWS:, 2]])
    Q = _quadrant(stack, KMAX) ** MAGNITUDE_POWER
    ring = rings(KMAX)
    f = frequencies()
    A = Q[:3 * AXIS_VIEWS]
    A = np.concatenate([A[:, f[:, 0], f[:, 1]],
                        RING_WEIGHT * np.stack([A[:, ring == r].sum(axis=1) for r in range(RING_MIN, KMAX + 1)], 1)],
                       axis=1)
    D = Q[3 * AXIS_VIEWS:]
    D = np.stack([D[:, ring == r].sum(axis=1) for r in range(KMAX + 1)], 1)
    return np.concatenate([_normalised(A).ravel(), DIAGONAL_WEIGHT * _normalised(D).ravel()])


def axis_width() -> int:
    """Values per axis spectrum: the disc's entries and the ring tail."""
    return len(frequencies()) + KMAX + 1 - RING_MIN


def width() -> int:
    """Values per model: 9 axis spectra of :func:`axis_width` values, 4 diagonal spectra of KMAX + 1 ring sums."""
    return AXIS_VIEWS * IMAGES_PER_AXIS * axis_width() + len(DIAGONALS) * (KMAX + 1)


def symmetry_columns() -> np.ndarray:
    """(6, :func:`width`) int: for each ordering of the principal axes, the block's columns as the model with its
    axes so reordered would have them (the identity first).  Made once and read-only: the views distance asks for
    it on every search.

    PCA orders the axes by variance, which is arbitrary where two variances are near-equal; the family's distance
    (``retrieval.METRICS["views"]``, ``"cityblock-axes"``) is the L1 distance minimised over these six orderings.
    Under a reordering G (new axis a = old axis j[a]) the view along new axis a is the view along old axis j[a],
    its image transposed where the other two axes swap order (a transposed quadrant keeps the disc and the rings,
    so only the disc's entries move): exact.  Each diagonal view stands for the view of the diagonal G maps it onto
    (up to its antipode, whose silhouette is the mirror image, with the same ring sums): near, not exact, since
    the diagonal's in-plane frame, and so its fitted zoom, changes.  The columns of the six orderings form a group
    (the reorderings act on the blocks), so the minimised distance is symmetric.
    """
    return _symmetry_columns()


@functools.lru_cache(maxsize=1)
def _symmetry_columns() -> np.ndarray:
    import itertools

    f = frequencies()
    aw = axis_width()
    at = {(int(u), int(v)): i for i, (u, v) in enumerate(f)}
    transposed = np.array([at[(int(v), int(u))] for u, v in f] + list(range(len(f), aw)))
    same = np.arange(aw)
    diag = np.asarray(DIAGONALS, np.float64) / np.sqrt(3.0)
    rw = KMAX + 1
    out = []
    for perm in itertools.permutations(range(AXIS_VIEWS)):
        j = np.asarray(perm)
        cols = []
        for a in range(AXIS_VIEWS):
            b, c = [x for x in range(AXIS_VIEWS) if x != a]
            inner = transposed if j[b] > j[c] else same
            cols += [(IMAGES_PER_AXIS * j[a] + s) * aw + inner for s in range(IMAGES_PER_AXIS)]
        start = AXIS_VIEWS * IMAGES_PER_AXIS * aw
        for d in diag:
            src = int(np.abs(diag @ d[np.argsort(j)]).argmax())  # the diagonal whose view this one becomes
            cols.append(start + src * rw + np.arange(rw))
        out.append(np.concatenate(cols))
    cols = np.asarray(out, dtype=np.int64)
    cols.flags.writeable = False
    return cols


def tag() -> str:
    """What identifies the block in caches and indexes (changes with the module's constants)."""
    return (f"views2:pca3+diag{len(DIAGONALS)}:zbuffer:R{SUPERSAMPLE * RESOLUTION}/{SUPERSAMPLE}:fit"
            f":sum,absdiff,silhouette:mirror-sym:pow{MAGNITUDE_POWER:g}:disc{FREQUENCY_RADIUS:g}"
            f"+rings{RING_MIN}-{KMAX}x{RING_WEIGHT:g}:diag-sil-rings0-{KMAX}x{DIAGONAL_WEIGHT:g}:l2norm"
            f":points{POINT_SAMPLES}:plane{POINT_NEIGHBORS}")


def views_block(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """The views block of a mesh as it is, with the module's constants: (:func:`width`,) float64."""
    return spectra(view_images(V, F))


def point_frame(points: np.ndarray) -> np.ndarray:
    """The points in their own frame, as :func:`frame` puts a surface in its: centred on their mean, along their
    principal axes (largest variance first), the farthest at radius 1.  Each point stands for an equal share of
    the surface (the area weights of :func:`frame`)."""
    P = np.asarray(points, dtype=np.float64)
    c = P.mean(axis=0)
    X = P - c
    w, U = np.linalg.eigh(X.T @ X / len(X))
    X = X @ U[:, np.argsort(w)[::-1]]
    s = float(np.sqrt((X ** 2).sum(axis=1).max()))
    return np.ascontiguousarray(X / (s if s > 0 else 1.0))


def denoise_points(points: np.ndarray, k: int = POINT_NEIGHBORS) -> np.ndarray:
    """Each point moved onto the least-squares plane of its ``k`` nearest points (itself among them): a scanner's
    noise across the surface taken out, the surface kept (``k`` < 3: the points as they are)."""
    from scipy.spatial import cKDTree

    P = np.ascontiguousarray(points, dtype=np.float64)
    k = min(int(k), len(P))
    if k < 3:
        return P
    _, nb = cKDTree(P).query(P, k)
    c = P[nb].mean(axis=1)
    D = P[nb] - c[:, None, :]
    _, U = np.linalg.eigh(np.einsum("nki,nkj->nij", D, D))
    normal = U[:, :, 0]  # the direction of least spread
    return P - ((P - c) * normal).sum(axis=1, keepdims=True) * normal


def _cloud_in_frame(points: np.ndarray) -> np.ndarray:
    P = np.asarray(points, dtype=np.float64)
    if len(P) > POINT_SAMPLES:
        P = P[np.sort(np.random.default_rng(0).choice(len(P), POINT_SAMPLES, replace=False))]
    return point_frame(denoise_points(P, POINT_NEIGHBORS))


def _points_images(points: np.ndarray, M: np.ndarray, resolution: int) -> np.ndarray:
    P = _cloud_in_frame(points)
    return pool(splat(P, SUPERSAMPLE * int(resolution), fit_zoom(P, None, M), M))


def points_view_images(points: np.ndarray, resolution: int = RESOLUTION) -> np.ndarray:
    """The (7, 3, R, R) images of a point cloud: at most :data:`POINT_SAMPLES` of its points (a seeded random
    subset), moved onto their local planes (:func:`denoise_points`, :data:`POINT_NEIGHBORS`), in
    :func:`point_frame`, splatted (:func:`splat`) in the seven :func:`view_matrices`, each fitted
    (:func:`fit_zoom` over the points), at :data:`SUPERSAMPLE` × ``resolution`` and pooled."""
    return _points_images(points, view_matrices(), resolution)


def points_images(points: np.ndarray, resolution: int = RESOLUTION) -> np.ndarray:
    """The (3, 3, R, R) images of a point cloud along its principal axes (the first three of
    :func:`points_view_images`)."""
    return _points_images(points, view_matrices(False), resolution)


def points_block(points: np.ndarray) -> np.ndarray:
    """The views block of a point cloud (:func:`points_view_images`): (:func:`width`,) float64, compared with a
    mesh's by the same metric."""
    return spectra(points_view_images(points))


# ------------------------------------------------------------------ one-sided scans (issue 36)

#: View directions of :func:`scan_blocks`: this many points of a Fibonacci lattice on the unit sphere.
SCAN_DIRECTIONS = 32
#: Surface samples a simulated scan keeps where visible (:func:`scan_points`).
SCAN_SAMPLES = 10_000
#: Z-buffer pixels along each side in :func:`visible`, and how far behind the nearest surface (a fraction of the
#: model's diameter) a sample still counts as seen.
VISIBLE_RESOLUTION = 256
VISIBLE_TOLERANCE = 0.01


def fibonacci_directions(n: int = SCAN_DIRECTIONS) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere (the Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (1.0 + 5.0 ** 0.5) * k
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def visible(V: np.ndarray, F: np.ndarray, points: np.ndarray, direction: np.ndarray, *,
            resolution: int = VISIBLE_RESOLUTION, tolerance: float = VISIBLE_TOLERANCE) -> np.ndarray:
    """Which ``points`` (on the surface (V, F)) a camera looking along ``direction`` sees (orthographic).

    The triangles are z-buffered (:func:`zbuffer`) along the direction; a point is seen where its depth is
    within ``tolerance`` × the model's diameter of the nearest surface over its pixel (at the rim, where the
    pixel's centre misses the surface, of its neighbours').
    """
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    a = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    R = np.stack([d, a, np.cross(d, a)])  # image axis 0 is the direction: the camera sees the smallest w first
    V = np.asarray(V, np.float64)
    c = (V.min(axis=0) + V.max(axis=0)) / 2
    Vc = (V - c) @ R.T
    s = float(np.abs(Vc).max()) or 1.0
    Vc /= s
    Pc = (np.asarray(points, np.float64) - c) @ R.T / s
    # the first principal-axis view (w along axis 0): back = (1 - w_min) / 2, silhouette
    img = zbuffer(Vc, F, view_matrices(False)[:1], np.ones(1), int(resolution))[0]
    near = np.where(img[2] > 0, 1.0 - 2.0 * img[1], np.inf)  # the nearest surface over each pixel centre
    # a pixel whose centre misses the surface (at the rim) takes the nearest surface of its 3 x 3 neighbours
    padded = np.pad(near, 1, constant_values=np.inf)
    around = np.min([padded[1 + a:padded.shape[0] - 1 + a, 1 + b:padded.shape[1] - 1 + b]
                     for a in (-1, 0, 1) for b in (-1, 0, 1)], axis=0)
    near = np.where(np.isfinite(near), near, around)
    i = np.clip(np.floor((Pc[:, 1] + 1.0) * 0.5 * resolution).astype(np.int64), 0, resolution - 1)
    j = np.clip(np.floor((Pc[:, 2] + 1.0) * 0.5 * resolution).astype(np.int64), 0, resolution - 1)
    w_seen = near[i, j]  # inf where no surface is near: seen
    diameter = float(np.linalg.norm(Vc.max(axis=0) - Vc.min(axis=0)))
    return Pc[:, 0] <= w_seen + tolerance * diameter


def scan_points(V: np.ndarray, F: np.ndarray, direction: np.ndarray, *, samples: int = SCAN_SAMPLES,
                seed: int = 0) -> np.ndarray:
    """A simulated one-sided scan: the area-uniform surface samples (``samples`` drawn, seed ``seed``) a camera
    looking along ``direction`` sees (:func:`visible`)."""
    from .mapping import sample_surface

    P, _ = sample_surface(np.asarray(V, np.float64), np.asarray(F, np.int64), int(samples), seed=seed)
    return P[visible(V, F, P, direction)]


def scan_blocks(V: np.ndarray, F: np.ndarray, directions: np.ndarray | None = None, *,
                samples: int = SCAN_SAMPLES, seed: int = 0) -> np.ndarray:
    """The views blocks (:func:`points_block`) of the one-sided scans of a mesh from each direction
    (default :func:`fibonacci_directions`): ``(len(directions), width())``.  A one-sided query is compared with
    a model by the smallest L1 distance to these (:func:`partial_distances`): like with like, a part of a model
    as a scanner sees it, in that part's own frame."""
    from .mapping import sample_surface

    D = fibonacci_directions() if directions is None else np.asarray(directions, np.float64)
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    P, _ = sample_surface(V, F, int(samples), seed=seed)
    out = np.empty((len(D), width()))
    for k, d in enumerate(D):
        seen = P[visible(V, F, P, d)]
        out[k] = points_block(seen) if len(seen) >= 4 else points_block(P)
    return out


def partial_distances(query: np.ndarray, blocks: np.ndarray) -> np.ndarray:
    """The family's distance (L1 minimised over the axis orderings, :func:`symmetry_columns`) of a one-sided
    query's views block (``(width(),)``) to each model's nearest simulated scan: ``blocks``
    ``(n, directions, width())`` → ``(n,)``."""
    q = np.asarray(query, np.float64).reshape(-1)
    B = np.asarray(blocks, np.float64)
    out = np.full(B.shape[0], np.inf)
    for cols in symmetry_columns():
        np.minimum(out, np.abs(B - q[cols][None, None, :]).sum(axis=2).min(axis=1), out=out)
    return out
