"""The view family: a model described by how it looks along its principal axes (issue 34).

Computed on the mesh as it is (after ``basic`` repair, never on the watertight remesh), so it needs no
topology: soups, open meshes and scans are described as they look.

1. **Frame.** The surface's area-weighted centroid and second moment (exact, from the triangles:
   :func:`template_descriptor._kernels.moments`), its principal axes e_0, e_1, e_2 (largest variance first), and
   the scale that puts the farthest point of the surface (a vertex) at radius 1.
2. **Images.** Along each axis e_a, orthographic :data:`RESOLUTION` × :data:`RESOLUTION` images of the other two
   axes (the larger-variance one along u), each fitted to the model's projection (:data:`FIT`, :func:`fit_zoom`:
   the square [-m, m]², m the largest |u|, |v| of the surface; the probe's [-1, 1]² otherwise): the front depth
   (1 + w_max) / 2 and the back depth (1 - w_min) / 2 of the surface over each pixel centre (w the coordinate
   along e_a, so values in [0, 1], background 0), and the silhouette (1 where the surface covers the pixel
   centre).  A compiled z-buffer over the triangles (:func:`rasterize`) computes them (no holes between
   samples); optionally each vertex also marks its pixel (``"zbuffer+vertices"``).  Point splats of area-uniform
   samples (:func:`splat`, the issue's probe) are the third :data:`METHODS`.
3. **Spectra.** PCA fixes the axes up to their signs.  A sign flip of e_a swaps its front and back images, so
   they enter as their sum and their absolute difference; a flip of an image axis mirrors the image, and the
   magnitude of its 2-D DFT is then mirrored too, so |F(k_u, k_v)| + |F(-k_u, k_v)| is kept for 0 ≤ k_u, k_v and
   k_u² + k_v² ≤ :data:`FREQUENCY_RADIUS`² (the rest repeats it).  Each of the nine spectra (3 axes × sum,
   difference, silhouette) is divided by its L1 norm.  The block has :func:`width` values and is compared by the
   L1 distance (``retrieval.METRICS["views"]``).

The constants below (the z-buffer of the triangles alone, 64², fitted images, the disc of radius 7.5: 468 values,
L1) were chosen on the halves of the classes of Watertight and shapedb-dev and scored on the other halves
(``scripts/views_study.py``, results/views.md).
"""

from __future__ import annotations

import numpy as np

from .errors import ParameterError

__all__ = ["METHODS", "METHOD", "RESOLUTION", "FIT", "FREQUENCY_RADIUS", "FREQUENCY_SHAPE", "SAMPLES", "frame",
           "in_frame", "fit_zoom", "images", "rasterize", "splat", "quadrant", "spectra", "frequencies", "width",
           "views_block", "tag", "point_frame", "points_images", "points_block", "denoise_points", "POINT_SAMPLES",
           "POINT_NEIGHBORS", "SCAN_DIRECTIONS", "SCAN_SAMPLES", "fibonacci_directions", "visible", "scan_points",
           "scan_blocks", "partial_distances"]

#: How the images are made: ``"zbuffer"`` (the triangles, depth at each pixel centre), ``"zbuffer+vertices"`` (and
#: each vertex marks its pixel), ``"splats"`` (:data:`SAMPLES` area-uniform samples, seed 0, each marking its pixel).
METHODS = ("zbuffer", "zbuffer+vertices", "splats")
METHOD = "zbuffer"
#: Pixels along each side of each image.
RESOLUTION = 64
#: Each image fitted to the model's projection (:func:`fit_zoom`) rather than to the unit ball.
FIT = True
#: DFT frequencies kept: 0 ≤ k_u, k_v with k_u² + k_v² ≤ FREQUENCY_RADIUS² (``"disc"``) or max(k_u, k_v) ≤
#: FREQUENCY_RADIUS (``"square"``).
FREQUENCY_RADIUS = 7.5
FREQUENCY_SHAPE = "disc"
#: Samples of the ``"splats"`` method.
SAMPLES = 60_000
#: Images per axis: the sum and the absolute difference of the front and back depths, the silhouette.
IMAGES_PER_AXIS = 3
#: A point cloud's views are made from at most this many of its points (a seeded random subset)...
POINT_SAMPLES = 60_000
#: ...each moved onto the plane of its this many nearest (:func:`denoise_points`; 0: as they are).  A scan's noise
#: of 0.5 % of the diagonal otherwise costs its own model's rank: results/point_queries.md.
POINT_NEIGHBORS = 32


def _kernels():
    from . import _compile
    from ._views_kernels import rasterize_kernel, splat_kernel

    _compile.announce(rasterize_kernel, splat_kernel)
    return rasterize_kernel, splat_kernel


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


def rasterize(P: np.ndarray, F: np.ndarray, resolution: int = RESOLUTION, zoom=None, *,
              marks: bool = False) -> np.ndarray:
    """Front depth, back depth and silhouette along each axis of vertices ``P`` already in the frame.

    ``zoom`` (3,): along axis a the image coordinates are multiplied by ``zoom[a]`` (default 1: the unit ball
    fills the image; :func:`fit_zoom` fills each image with the model's projection); ``marks``: each vertex also
    marks its own pixel.

    Returns
    -------
    (3, 3, R, R) float64
        ``[axis, (front, back, silhouette), u, v]``.
    """
    k, _ = _kernels()
    P = np.ascontiguousarray(P, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    z = np.ones(3) if zoom is None else np.ascontiguousarray(zoom, dtype=np.float64)
    return k(P, F, int(resolution), z, bool(marks))


def fit_zoom(P: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Per axis a, the zoom that makes the projection of the surface touch the image's border: 1 / max |u|, |v|."""
    used = np.zeros(len(P), bool)
    used[np.asarray(F).ravel()] = True
    m = np.abs(P[used]).max(axis=0)
    ext = np.array([max(m[1], m[2]), max(m[0], m[2]), max(m[0], m[1])])
    return 1.0 / np.maximum(ext, 1e-12)


def splat(points: np.ndarray, resolution: int = RESOLUTION, zoom=None) -> np.ndarray:
    """As :func:`rasterize`, from point samples (already in the frame): each sample marks its pixel."""
    _, k = _kernels()
    z = np.ones(3) if zoom is None else np.ascontiguousarray(zoom, dtype=np.float64)
    return k(np.ascontiguousarray(points, dtype=np.float64), int(resolution), z)


def images(V: np.ndarray, F: np.ndarray, resolution: int = RESOLUTION, method: str = METHOD, *,
           fit: bool = FIT, samples: int = SAMPLES, seed: int = 0) -> np.ndarray:
    """The (3, 3, R, R) images of a mesh (any frame) by one of :data:`METHODS`."""
    if method not in METHODS:
        raise ParameterError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    F = np.ascontiguousarray(F, dtype=np.int64)
    P = in_frame(V, F)
    zoom = fit_zoom(P, F) if fit else None
    if method != "splats":
        return rasterize(P, F, resolution, zoom, marks=method == "zbuffer+vertices")
    from .mapping import sample_surface

    pts, _ = sample_surface(P, F, int(samples), seed=seed)
    return splat(pts, resolution, zoom)


def frequencies(radius: float = FREQUENCY_RADIUS, shape: str = FREQUENCY_SHAPE) -> np.ndarray:
    """The (k_u, k_v) kept, 0 ≤ k_u, k_v and k_u² + k_v² ≤ radius² (``"disc"``) or max(k_u, k_v) ≤ radius
    (``"square"``), as an (n, 2) int array (row-major order)."""
    r = int(np.floor(radius))
    ku, kv = np.meshgrid(np.arange(r + 1), np.arange(r + 1), indexing="ij")
    if shape == "disc":
        keep = ku ** 2 + kv ** 2 <= radius ** 2 + 1e-9
    elif shape == "square":
        keep = np.ones_like(ku, bool)
    else:
        raise ParameterError(f"frequency shape must be 'disc' or 'square', got {shape!r}")
    return np.stack([ku[keep], kv[keep]], axis=1)


def quadrant(imgs: np.ndarray, kmax: int) -> np.ndarray:
    """|DFT| symmetrised over mirror flips, 0 ≤ k_u, k_v ≤ kmax, unnormalised: (3, 3, kmax+1, kmax+1).

    ``imgs`` are (3, 3, R, R) front/back/silhouette images; the nine spectra are of (front + back,
    |front - back|, silhouette) per axis.
    """
    front, back, sil = imgs[:, 0], imgs[:, 1], imgs[:, 2]
    stack = np.stack([front + back, np.abs(front - back), sil], axis=1)
    M = np.abs(np.fft.fft2(stack))
    k = np.arange(kmax + 1)
    pos = M[:, :, k][:, :, :, k]
    neg = M[:, :, (-k) % M.shape[2]][:, :, :, k]
    return pos + neg


def spectra(imgs: np.ndarray, radius: float = FREQUENCY_RADIUS, shape: str = FREQUENCY_SHAPE) -> np.ndarray:
    """The block from (3, 3, R, R) images: nine L1-normalised symmetrised spectra, concatenated."""
    f = frequencies(radius, shape)
    Q = quadrant(imgs, int(f.max()) if f.size else 0)
    S = Q[:, :, f[:, 0], f[:, 1]].reshape(9, -1)
    n = S.sum(axis=1, keepdims=True)
    S = np.divide(S, n, out=np.zeros_like(S), where=n > 0)
    return S.ravel()


def width(radius: float = FREQUENCY_RADIUS, shape: str = FREQUENCY_SHAPE) -> int:
    """Values per model: 3 axes × 3 images × the frequencies kept."""
    return 3 * IMAGES_PER_AXIS * len(frequencies(radius, shape))


def tag() -> str:
    """What identifies the block in caches and indexes (changes with the module's constants)."""
    extra = f"{SAMPLES}" if METHOD == "splats" else ""
    return (f"views:pca3:{METHOD}{extra}:R{RESOLUTION}:{'fit' if FIT else 'ball'}:{FREQUENCY_SHAPE}{FREQUENCY_RADIUS:g}"
            f":sum,absdiff,silhouette:mirror-sym:l1norm:points{POINT_SAMPLES}:plane{POINT_NEIGHBORS}")


def views_block(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """The views block of a mesh as it is, with the module's constants: (:func:`width`,) float64."""
    return spectra(images(V, F))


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


def points_images(points: np.ndarray, resolution: int = RESOLUTION, *, fit: bool = FIT) -> np.ndarray:
    """The (3, 3, R, R) images of a point cloud: at most :data:`POINT_SAMPLES` of its points (a seeded random
    subset), moved onto their local planes (:func:`denoise_points`, :data:`POINT_NEIGHBORS`), in
    :func:`point_frame`, splatted (:func:`splat`)."""
    P = np.asarray(points, dtype=np.float64)
    if len(P) > POINT_SAMPLES:
        P = P[np.sort(np.random.default_rng(0).choice(len(P), POINT_SAMPLES, replace=False))]
    P = point_frame(denoise_points(P, POINT_NEIGHBORS))
    zoom = fit_zoom(P, np.arange(len(P))[:, None]) if fit else None
    return splat(P, resolution, zoom)


def points_block(points: np.ndarray) -> np.ndarray:
    """The views block of a point cloud (:func:`points_images`): (:func:`width`,) float64, compared with a mesh's
    by the same metric."""
    return spectra(points_images(points))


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

    The triangles are z-buffered (:func:`rasterize`) along the direction; a point is seen where its depth is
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
    img = rasterize(Vc, F, int(resolution))[0]  # axis 0: back = (1 - w_min) / 2, silhouette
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
    """The L1 distance of a one-sided query's views block (``(width(),)``) to each model's nearest simulated scan:
    ``blocks`` ``(n, directions, width())`` → ``(n,)``."""
    q = np.asarray(query, np.float64).reshape(1, 1, -1)
    return np.abs(np.asarray(blocks, np.float64) - q).sum(axis=2).min(axis=1)
