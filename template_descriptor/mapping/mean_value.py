"""Mean-value interpolation (Ju, Schaefer, Warren 2005) of per-vertex values of a closed mesh.

The mapping step of the paper (§2.2): the feature f, known at the vertices of
the model S, is extended to all of R³ by mean-value interpolation and read at
the template's vertices, giving f_hat.  For a point x and a closed triangle
mesh with vertices v_j and piecewise-linear f,

.. math::

    \\hat f(x) = \\frac{\\int_{S_x} f(p(\\omega)) / |p(\\omega) - x| \\, d\\omega}
                      {\\int_{S_x} 1 / |p(\\omega) - x| \\, d\\omega}
               = \\frac{\\int_S f(p) K(x, p)\\, dA_p}{\\int_S K(x, p)\\, dA_p},
    \\qquad K(x, p) = \\frac{n_p \\cdot (p - x)}{|p - x|^4},

where ``S_x`` is the unit sphere of directions around x and p(ω) the (signed,
all) surface points seen in direction ω.  Per triangle the integrals are in
closed form, ``f_hat(x) = Σ_j w_j f_j / Σ_j w_j``.

Three implementations:

* :func:`mean_value_reference` -- plain NumPy transcription of Ju et al.'s
  pseudocode (arcsin / sin chain), vectorized over points × triangles; the
  cross-check reference.
* :func:`mean_value_interpolation` with ``tolerance=0`` (default) -- compiled
  (numba, parallel over points) vector form of Floater, Kós, Reimers 2005,
  written with scalars per edge (Binet–Cauchy): unit vectors once per (point,
  vertex), one arctangent per (point, edge), shared by the edge's two faces,
  cache-sized chunks of faces along a Morton curve; faces seen edge-on go
  through a cancellation-free planar form.  See
  :mod:`template_descriptor.mapping._mvc_kernels`.
* :func:`mean_value_interpolation` with ``tolerance > 0`` -- far-field mode:
  a tree over the triangles with per-node Cartesian multipole moments of the
  numerator and denominator integrals (the idea of Barill et al. 2018, fast
  winding numbers), nodes opened while too close for the tolerance.  See
  :mod:`template_descriptor.mapping._bvh` for the error model.

Special positions (both implementations; L is the diagonal of the bounding
box of the model's vertices):

* **on a vertex** -- a point within ``EPS_VERTEX * L`` of vertex v_j gets f_j;
* **on a face or an edge** -- a point within ``EPS_SNAP * L`` of a face gets the
  face's linear interpolant (compiled: the foot of the perpendicular, tested
  along the face normal; reference: Ju's test π - h < ``REF_EPS_ANGLE``);
* **on a face's plane, outside it** -- the face contributes nothing (its
  weights vanish linearly with the distance to the plane; the compiled path
  evaluates them without cancellation, the reference skips the face when Ju's
  |s_i| <= ``REF_EPS_ANGLE``);
* **zero-area faces** -- a face with |(v_2 - v_1) × (v_3 - v_1)| <=
  ``EPS_DEGENERATE`` × (its longest edge)² has zero area up to rounding and
  contributes nothing (model 351 of the benchmark has 20 such faces); points
  on it lie on its neighbours' edges, which handle them.

Points close to the surface but not snapped get finite values (the measured
accuracy near the surface, and the other measurements behind the kernels, are
in ``docs/mapping.md``).
"""

from __future__ import annotations

import numpy as np

from .. import _compile
from ..errors import MeshError, ParameterError
from . import _bvh
from . import _mvc_kernels as K
from ._prepared import EPS_DEGENERATE, EPS_SNAP, EPS_VERTEX, EXACT_CHUNK_FACES, exact_ranges, prepare
from ._prepared import _cache as _cache  # the mesh cache (re-exported: tests and benchmarks clear it)
from ._prepared import scale as _scale

__all__ = [
    "mean_value_interpolation",
    "mean_value_reference",
    "uses_far_field",
    "FAR_FIELD_MIN_FACES",
    "FAR_FIELD_MIN_PAIRS",
    "EPS_VERTEX",
    "EPS_SNAP",
    "EPS_DEGENERATE",
    "REF_EPS_ANGLE",
    "EXACT_CHUNK_FACES",
]

#: Ju et al.'s ε in the reference: on the face when π - h < ε, on its plane
#: outside it when some |s_i| <= ε.
REF_EPS_ANGLE = 1e-12

#: Crossover of the far-field mode: with ``tolerance > 0``, a mesh of fewer
#: faces than FAR_FIELD_MIN_FACES, or fewer faces × points than
#: FAR_FIELD_MIN_PAIRS, is computed exactly, which is then as fast or faster
#: than building the tree and its moments (cold calls on model 305 decimated to
#: 500-16,000 faces, 50-3,000 points: ``benchmarks/bench_mvc.py``, "Crossover"
#: in ``results/perf.md``).  Exact values are within any tolerance.
FAR_FIELD_MIN_FACES = 2_000
FAR_FIELD_MIN_PAIRS = 3_000_000


def uses_far_field(n_faces: int, n_points: int, tolerance: float) -> bool:
    """Whether :func:`mean_value_interpolation` evaluates in far-field mode (else exactly).

    True for ``tolerance > 0`` unless the mesh is below the crossover
    (:data:`FAR_FIELD_MIN_FACES`, :data:`FAR_FIELD_MIN_PAIRS`).
    """
    return tolerance > 0.0 and n_faces >= FAR_FIELD_MIN_FACES and n_faces * n_points >= FAR_FIELD_MIN_PAIRS


# --------------------------------------------------------------------- checks


def _check_inputs(V, F, f, points, tolerance) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    # Writable C-contiguous copies: the kernels then see one array type whatever
    # the caller passed (read-only Mesh arrays would compile a second version).
    try:
        V = np.array(V, dtype=np.float64, order="C", copy=True)
    except (TypeError, ValueError) as exc:
        raise MeshError(f"mean-value interpolation: vertices V are not numeric ({exc})") from None
    if V.ndim != 2 or V.shape[1] != 3 or V.shape[0] < 3:
        raise MeshError(f"mean-value interpolation: V must have shape (n, 3) with n >= 3, got {V.shape}")
    if not np.isfinite(V).all():
        raise MeshError("mean-value interpolation: V holds NaN or infinite coordinates; repair the mesh")
    F_in = np.asarray(F)
    if F_in.ndim != 2 or F_in.shape[1] != 3 or F_in.shape[0] == 0:
        raise MeshError(f"mean-value interpolation: F must have shape (m, 3) with m >= 1 (triangles), got {F_in.shape}")
    if not np.issubdtype(F_in.dtype, np.integer):
        if not (np.isfinite(F_in).all() and np.all(np.mod(F_in, 1) == 0)):
            raise MeshError("mean-value interpolation: face indices F must be integers")
    F = np.array(F_in, dtype=np.int64, order="C", copy=True)
    if F.min() < 0 or F.max() >= V.shape[0]:
        raise MeshError(
            f"mean-value interpolation: face indices must lie in [0, {V.shape[0] - 1}], "
            f"found [{int(F.min())}, {int(F.max())}]"
        )
    try:
        f = np.array(f, dtype=np.float64, order="C", copy=True)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"mean-value interpolation: values f are not numeric ({exc})") from None
    if f.ndim != 1 or f.shape[0] != V.shape[0]:
        raise ParameterError(
            f"mean-value interpolation: f must hold one value per vertex, shape ({V.shape[0]},), got {f.shape}"
        )
    if not np.isfinite(f).all():
        raise ParameterError("mean-value interpolation: f holds NaN or infinite values")
    try:
        points = np.array(points, dtype=np.float64, order="C", copy=True)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"mean-value interpolation: points are not numeric ({exc})") from None
    if points.ndim == 1 and points.shape[0] == 3:
        points = points[None, :].copy()
    if points.ndim != 2 or points.shape[1] != 3:
        raise ParameterError(f"mean-value interpolation: points must have shape (k, 3), got {points.shape}")
    if not np.isfinite(points).all():
        raise ParameterError("mean-value interpolation: points hold NaN or infinite coordinates")
    try:
        tolerance = float(tolerance)
    except (TypeError, ValueError):
        raise ParameterError(f"mean-value interpolation: tolerance must be a number, got {tolerance!r}") from None
    if not (tolerance >= 0.0) or not np.isfinite(tolerance):
        raise ParameterError("mean-value interpolation: tolerance must be finite and >= 0 (0 = exact), "
                             f"got {tolerance!r}")
    return V, F, f, points, tolerance


def _nondegenerate(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """True for faces of positive area (see :data:`EPS_DEGENERATE`)."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    n2 = (np.cross(b - a, c - a) ** 2).sum(1)
    l2 = np.maximum(np.maximum(((b - a) ** 2).sum(1), ((c - b) ** 2).sum(1)), ((a - c) ** 2).sum(1))
    return n2 > EPS_DEGENERATE**2 * l2 * l2


# ------------------------------------------------------------------- public


def mean_value_interpolation(
    V: np.ndarray,
    F: np.ndarray,
    f: np.ndarray,
    points: np.ndarray,
    *,
    tolerance: float = 0.0,
) -> np.ndarray:
    """Mean-value interpolant f_hat of per-vertex values f of a closed mesh, at points.

    Parameters
    ----------
    V : (n, 3) array_like of float
        Vertices v_j of the (normalized) model S.
    F : (m, 3) array_like of int
        Triangles of a closed mesh, counter-clockwise seen from outside (a
        consistently reversed orientation flips the sign of every weight and
        gives the same f_hat).
    f : (n,) array_like of float
        Feature values f_j = f(v_j).
    points : (k, 3) array_like of float
        Points x (e.g. the template's vertices) where f_hat is wanted.
    tolerance : float, default 0
        0: exact evaluation (compiled kernel).  > 0: far-field mode, each value
        within about ``tolerance`` of the exact one, relative to
        s(x) = max(|f_hat(x)|, 1e-3 max_j |f_j|) (see Notes); meshes below
        the crossover (:func:`uses_far_field`) are computed exactly.

    Returns
    -------
    f_hat : (k,) float64
        f_hat(x) for each point.

    Raises
    ------
    MeshError
        If V or F is malformed (shapes, non-finite coordinates, bad indices).
    ParameterError
        If f does not hold one finite value per vertex, points are not a finite
        (k, 3) array, or tolerance is negative or not finite.

    Notes
    -----
    Exact mode equals :func:`mean_value_reference` to about 1e-12 relative at
    points farther than 1e-6 L from the surface (L: bounding-box diagonal),
    and to the reference's own accuracy nearer (``tests/test_mean_value.py``);
    where the weights cancel (f_hat near 0 outside a non-convex model) both
    lose digits in proportion to Σ|w_j| / |Σ w_j|.  Results are deterministic:
    the same bits for any number of numba threads (each point is summed
    serially, in a fixed order).  Special positions (vertex, face, plane,
    zero-area faces) follow the module notes.  The mesh structures (and, in
    far-field mode, the tree and moments for the last f) are cached for the
    four most recent meshes, keyed by a hash of (V, F).

    Far-field mode (``tolerance > 0``) evaluates clusters of triangles (nodes
    of a tree) far enough away by a multipole expansion of the numerator
    Σ w_j f_j and denominator Σ w_j, and nearer ones exactly; the opening
    criterion is in :mod:`template_descriptor.mapping._bvh`, its calibration
    and the errors measured over benchmark models in ``docs/mapping.md``.

    Examples
    --------
    >>> import numpy as np
    >>> V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> f = 2.0 + V @ [1.0, -1.0, 3.0]          # linear: reproduced exactly
    >>> x = np.array([[0.2, 0.2, 0.2], [2.0, 1.0, -1.0]])
    >>> bool(np.allclose(mean_value_interpolation(V, F, f, x), 2.0 + x @ [1.0, -1.0, 3.0]))
    True
    """
    V, F, f, points, tolerance = _check_inputs(V, F, f, points, tolerance)
    out = np.empty(points.shape[0], dtype=np.float64)
    if points.shape[0] == 0:
        return out
    far = uses_far_field(F.shape[0], points.shape[0], tolerance)
    _compile.announce(K.build_ranges, K.exact_kernel, *((_bvh.leaf_moments, _bvh.far_kernel) if far else ()))
    prep = prepare(V, F)
    if far:
        return _bvh.far_field(prep, f, points, tolerance)
    rg = exact_ranges(prep)
    K.exact_kernel(points, rg, f[rg.v_gid], EPS_VERTEX * prep.L, EPS_SNAP * prep.L, out)
    return out


def mean_value_reference(V: np.ndarray, F: np.ndarray, f: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Mean-value interpolation by Ju, Schaefer, Warren 2005's pseudocode, in plain NumPy.

    Parameters
    ----------
    V : (n, 3) array_like of float
        Vertices v_j of a closed triangle mesh.
    F : (m, 3) array_like of int
        Triangles (counter-clockwise seen from outside).
    f : (n,) array_like of float
        Values f_j at the vertices.
    points : (k, 3) array_like of float
        Query points x.

    Returns
    -------
    f_hat : (k,) float64

    Notes
    -----
    Per point x: ``d_j = |v_j - x|`` (``f_j`` returned when d_j <= EPS_VERTEX L),
    ``u_j = (v_j - x)/d_j``; per triangle ``l_i = |u_{i+1} - u_{i-1}|``,
    ``θ_i = 2 arcsin(l_i/2)``, ``h = Σθ_i/2``; when ``π - h < ε`` x lies on the
    triangle and ``w_i = sin θ_i d_{i-1} d_{i+1}`` give the result; otherwise
    ``c_i = 2 sin h sin(h - θ_i)/(sin θ_{i+1} sin θ_{i-1}) - 1``,
    ``s_i = sign(det[u_1, u_2, u_3]) sqrt(1 - c_i²)``, the triangle is skipped
    when some ``|s_i| <= ε`` (x on its plane, outside), and
    ``w_i = (θ_i - c_{i+1} θ_{i-1} - c_{i-1} θ_{i+1})/(d_i sin θ_{i+1} s_{i-1})``.
    ε = :data:`REF_EPS_ANGLE`; zero-area faces (:data:`EPS_DEGENERATE`) are
    skipped.  Vectorized over blocks of points × triangles in float64; cost
    about k × m × 100 floating-point operations.  Its accuracy degrades for
    points within about 1e-6 L of the surface or of a face's plane (the arcsin
    and the sqrt(1 - c²) lose digits there).

    Examples
    --------
    >>> import numpy as np
    >>> V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> round(float(mean_value_reference(V, F, V[:, 0], [[0.1, 0.2, 0.3]])[0]), 12)
    0.1
    """
    V, F, f, points, _ = _check_inputs(V, F, f, points, 0.0)
    return _reference(V, F, f, points, np.float64)


def _ju_triangles(u: np.ndarray, dd: np.ndarray, eps, pi):
    """Ju et al.'s per-triangle step on arrays.

    ``u`` (..., 3, 3): unit vectors u_i of the corners (axis -2: corner i);
    ``dd`` (..., 3): distances d_i.  Returns ``(w, onface, wb, min_s)``: the
    weights w_i (0 for skipped triangles), whether x lies on the triangle
    (π - h < ε), its 2D barycentric weights wb_i = sin θ_i d_{i-1} d_{i+1}, and
    min_i |s_i| (how far from edge-on the triangle is seen).
    """
    up = np.roll(u, -1, axis=-2)  # u_{i+1}
    um = np.roll(u, 1, axis=-2)  # u_{i-1}
    l = np.sqrt(((up - um) ** 2).sum(-1))
    theta = 2 * np.arcsin(np.minimum(l / 2, 1))
    h = theta.sum(-1) / 2
    sin_t = np.sin(theta)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        wb = sin_t * np.roll(dd, 1, axis=-1) * np.roll(dd, -1, axis=-1)
        onface = ((pi - h) < eps) & (wb.sum(-1) > 0)
        c = (2 * np.sin(h)[..., None] * np.sin(h[..., None] - theta)
             / (np.roll(sin_t, -1, axis=-1) * np.roll(sin_t, 1, axis=-1)) - 1)
        det = (u[..., 0, :] * np.cross(u[..., 1, :], u[..., 2, :])).sum(-1)
        s = np.sign(det)[..., None] * np.sqrt(np.maximum(1 - c * c, 0))
        min_s = np.where(np.isfinite(c).all(-1), np.abs(s).min(-1), 0)
        skip = (min_s <= eps) | onface
        w = (theta - np.roll(c, -1, axis=-1) * np.roll(theta, 1, axis=-1)
             - np.roll(c, 1, axis=-1) * np.roll(theta, -1, axis=-1)) / (
            dd * np.roll(sin_t, -1, axis=-1) * np.roll(s, 1, axis=-1)
        )
        w = np.where(skip[..., None], 0, w)
    return w, onface, wb, min_s


#: Triangles seen with min |s_i| below this (x within about 1e-3 of their
#: plane, relative to their angular size) are re-evaluated in extended
#: precision (np.longdouble) by the reference: there Ju's formula loses about
#: 1e-16 / min|s_i| in the weights.
REF_EXTENDED_S = 1e-3


def _reference(V, F, f, points, dtype=np.float64, block: int = 100_000) -> np.ndarray:
    """Ju et al.'s pseudocode in ``dtype``; ill-conditioned triangles in np.longdouble.

    With ``dtype=np.longdouble`` everything is extended precision (a tighter
    oracle for the tests).
    """
    L = _scale(V)
    F = F[_nondegenerate(V, F)]
    ld = np.longdouble
    Vd = V.astype(dtype)
    Vl = V.astype(ld)
    fF = f[F].astype(dtype)  # (m, 3)
    k, n, m = points.shape[0], V.shape[0], F.shape[0]
    eps = dtype(REF_EPS_ANGLE)
    pi = dtype(np.pi) if dtype == np.float64 else np.arccos(dtype(-1))
    pi_l = np.arccos(ld(-1))
    out = np.empty(k, dtype=np.float64)
    kc = max(1, min(k, block // max(n, 1), 64))
    mc = max(1, block // kc)
    for p0 in range(0, k, kc):
        X = points[p0 : p0 + kc].astype(dtype)
        kk = X.shape[0]
        E = Vd[None, :, :] - X[:, None, :]
        d = np.sqrt((E * E).sum(-1))  # (kk, n)
        done = np.zeros(kk, dtype=bool)
        res = np.zeros(kk, dtype=dtype)
        jmin = d.argmin(axis=1)
        hit = d[np.arange(kk), jmin] <= EPS_VERTEX * L
        res[hit] = f[jmin[hit]]
        done |= hit
        with np.errstate(divide="ignore", invalid="ignore"):
            U = E / d[:, :, None]
        totF = np.zeros(kk, dtype=dtype)
        totW = np.zeros(kk, dtype=dtype)
        for f0 in range(0, m, mc):
            Fi = F[f0 : f0 + mc]
            w, onface, wb, min_s = _ju_triangles(U[:, Fi], d[:, Fi], eps, pi)
            if dtype != ld:
                pi_, fi_ = np.nonzero((min_s < REF_EXTENDED_S) & ~onface & ~done[:, None])
                if pi_.size:  # recompute edge-on triangles in extended precision (keeping float64's on-face calls)
                    El = Vl[Fi[fi_]] - points[p0 + pi_].astype(ld)[:, None, :]
                    dl = np.sqrt((El * El).sum(-1))
                    wl, ol, wbl, _ = _ju_triangles(El / dl[..., None], dl, ld(REF_EPS_ANGLE), pi_l)
                    w[pi_, fi_] = wl
                    onface[pi_, fi_] = ol
                    wb[pi_, fi_] = wbl
            totF += (w * fF[None, f0 : f0 + mc]).sum(axis=(1, 2))
            totW += w.sum(axis=(1, 2))
            rows = np.flatnonzero(onface.any(axis=1) & ~done)
            for r in rows:
                j = int(np.flatnonzero(onface[r])[0])
                res[r] = (wb[r, j] * fF[f0 + j]).sum() / wb[r, j].sum()
                done[r] = True
        with np.errstate(divide="ignore", invalid="ignore"):  # 0/0 only when every face was skipped
            val = np.where(done, res, totF / np.where(done, 1, totW))
        out[p0 : p0 + kk] = val.astype(np.float64)
    return out
