"""Pictures for inspection: templates coloured by their harmonics, models and mapped features.

All functions draw with pyvista and, by default, off-screen: they return a
:class:`Rendering` (the RGB image; it shows itself inline in Jupyter) and
write a PNG when ``out`` is given.  ``interactive=True`` returns the live
:class:`pyvista.Plotter` instead (a window on a desktop, pyvista's notebook
backend in Jupyter); call ``.show()`` on it.

Headless machines need no X server: the vtk wheels (9.4 and later) fall back
to EGL, which Mesa provides (Debian/Ubuntu packages ``libegl1``,
``libegl-mesa0``, ``libgl1-mesa-dri``, ``libgbm1``).

Colour conventions: eigenfunctions φ_i and g = f̂ / f_T use a diverging map
(blue < centre < red) with limits symmetric about the centre (0 for φ_i, 1
for g, the value of g when model and template coincide); f and f̂ share one
sequential map and one range so they can be compared.  All panels of one
figure share one camera, looking down the normalized z axis (the direction
of least variance) with a slight tilt.
"""

from __future__ import annotations

import io
import logging
import os
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ParameterError, TemplateError
from .features import distance_to_origin
from .io import load_mesh
from .mesh import Mesh, normalize

log = logging.getLogger(__name__)

__all__ = [
    "Rendering",
    "render_function",
    "render_eigenfunctions",
    "render_mapping",
    "parse_indices",
    "symmetric_clim",
    "has_display",
]

#: Diverging colormap for signed functions (white at the centre).
DIVERGING = "RdBu_r"
#: Sequential colormap for f and f̂.
SEQUENTIAL = "viridis"
#: Size of one panel in pixels (width, height).
PANEL_SIZE = (360, 300)
#: Size of one panel of :func:`render_mapping` (width, height).
MAPPING_PANEL_SIZE = (440, 380)
#: Camera direction (from the focal point towards the camera), before normalization.
VIEW_DIRECTION = (0.25, -0.45, 1.0)
#: Vertical view angle of the camera in degrees (vtk's default).
VIEW_ANGLE = 30.0

_SUBSCRIPTS = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")


@dataclass(frozen=True)
class Rendering:
    """A rendered picture: the image and, if written, the PNG's path.

    Attributes
    ----------
    image : (h, w, 3) uint8 ndarray
        RGB pixels.
    path : Path or None
        The PNG written, if ``out`` was given.

    Notes
    -----
    Jupyter displays a ``Rendering`` inline (``_repr_png_``), also on a
    headless server.
    """

    image: np.ndarray
    path: Path | None = None

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return int(self.image.shape[1]), int(self.image.shape[0])

    def png_bytes(self) -> bytes:
        """The image encoded as PNG."""
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(np.ascontiguousarray(self.image)).save(buf, format="PNG")
        return buf.getvalue()

    def save(self, path: str | os.PathLike) -> Path:
        """Write the image as PNG; returns the path."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(self.png_bytes())
        return p

    def _repr_png_(self) -> bytes:  # Jupyter
        return self.png_bytes()

    def __repr__(self) -> str:
        w, h = self.size
        where = f" at {self.path}" if self.path else ""
        return f"<Rendering {w}x{h}{where}>"


# ------------------------------------------------------------------ helpers


def has_display() -> bool:
    """Whether a window can be opened (on Linux: $DISPLAY or $WAYLAND_DISPLAY is set)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def _off_screen(off_screen: bool | None, interactive: bool) -> bool:
    if off_screen is not None:
        return bool(off_screen)
    if os.environ.get("PYVISTA_OFF_SCREEN", "").lower() in ("1", "true", "yes"):
        return True
    return not (interactive and has_display())


def symmetric_clim(values: np.ndarray, center: float = 0.0) -> tuple[float, float]:
    """Colour limits symmetric about ``center`` that cover all finite values.

    Parameters
    ----------
    values : (n,) float
    center : float, default 0

    Returns
    -------
    (lo, hi) with ``hi - center == center - lo`` and both > 0 apart.

    Examples
    --------
    >>> symmetric_clim(np.array([-0.5, 2.0]))
    (-2.0, 2.0)
    >>> symmetric_clim(np.array([0.9, 1.2]), center=1.0)
    (0.8, 1.2)
    """
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    d = float(np.max(np.abs(v - center))) if v.size else 0.0
    if not d > 0:
        d = max(abs(center), 1.0) * 1e-12 or 1e-12
    return (round(center - d, 12), round(center + d, 12))


def parse_indices(spec: str | int | Iterable[int]) -> list[int]:
    """Eigenfunction indices (1-based) from ``"1-8"``, ``"2,4,6"``, ``"1-4,9"``, an int or a list.

    Raises
    ------
    TemplateError
        On a malformed spec or an index below 1.

    Examples
    --------
    >>> parse_indices("1-4,9")
    [1, 2, 3, 4, 9]
    """
    if isinstance(spec, (int, np.integer)):
        out = [int(spec)]
    elif isinstance(spec, str):
        out = []
        for part in spec.replace(" ", "").split(","):
            if not part:
                continue
            try:
                if "-" in part[1:]:
                    a, b = part.split("-", 1)
                    lo, hi = int(a), int(b)
                    if hi < lo:
                        raise ValueError
                    out.extend(range(lo, hi + 1))
                else:
                    out.append(int(part))
            except ValueError:
                raise TemplateError(
                    f"eigenfunction indices {spec!r}: cannot read {part!r}; write e.g. '1-8' or '2,4,6'"
                ) from None
    else:
        out = [int(i) for i in spec]
    if not out:
        raise TemplateError(f"eigenfunction indices {spec!r}: none given")
    if min(out) < 1:
        raise TemplateError(f"eigenfunction indices {spec!r}: indices start at 1 (φ_1 is the constant)")
    return out


def _font_file() -> str | None:
    """A TrueType font with Greek letters and subscripts (matplotlib's DejaVu Sans)."""
    try:
        import matplotlib

        p = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
        return str(p) if p.is_file() else None
    except ImportError:  # pragma: no cover - matplotlib is a dependency
        return None


def _label(text: str, ascii_text: str, font: str | None) -> str:
    return text if font else ascii_text


def _polydata(V: np.ndarray, F: np.ndarray):
    import pyvista as pv

    F = np.asarray(F, dtype=np.int64)
    cells = np.hstack([np.full((F.shape[0], 1), 3, dtype=np.int64), F]).ravel()
    return pv.PolyData(np.asarray(V, dtype=np.float64), cells)


def _grid(n: int, n_cols: int | None) -> tuple[int, int]:
    cols = max(1, min(n, n_cols or 4))
    return int(np.ceil(n / cols)), cols


def _camera(meshes: Sequence[np.ndarray], aspect: float = 1.0, margin: float = 1.2) -> list[tuple[float, float, float]]:
    """One camera for all panels, looking along VIEW_DIRECTION, fitting every vertex set.

    The distance is the smallest at which every point lies inside the view
    frustum of a panel with the given width/height ``aspect`` (a point at
    depth z towards the camera and offset y needs |y| / (dist - z) <= tan(θ/2)),
    times ``margin``.
    """
    P = np.concatenate([np.asarray(V, np.float64) for V in meshes], axis=0)
    lo, hi = P.min(axis=0), P.max(axis=0)
    focal = 0.5 * (lo + hi)
    d = np.asarray(VIEW_DIRECTION, np.float64)
    d /= np.linalg.norm(d)
    up = np.array([0.0, 1.0, 0.0]) - d[1] * d
    up /= np.linalg.norm(up)
    right = np.cross(up, d)
    Q = P - focal
    x, y, z = Q @ right, Q @ up, Q @ d
    t = np.tan(np.deg2rad(VIEW_ANGLE) / 2.0)
    need = np.maximum(np.abs(y) * margin / t, np.abs(x) * margin / (t * aspect)) + z
    dist = float(need.max()) or 1.0
    return [tuple(focal + dist * d), tuple(focal), tuple(up)]


def _plotter(shape: tuple[int, int], window_size: tuple[int, int] | None, off_screen: bool):
    import pyvista as pv

    rows, cols = shape
    if window_size is None:
        window_size = (PANEL_SIZE[0] * cols, PANEL_SIZE[1] * rows)
    p = pv.Plotter(off_screen=off_screen, shape=shape, window_size=list(window_size), border=False)
    p.set_background("white")
    return p


def _add_panel(p, V, F, values, *, title: str, cmap: str, clim, font: str | None,
               show_edges: bool, scalar_bar: str | None, font_size: int = 11) -> None:
    mesh = _polydata(V, F)
    mesh.point_data["values"] = np.asarray(values, dtype=np.float64)
    bar_args = {"title": scalar_bar, "color": "black", "vertical": True, "width": 0.07, "height": 0.6,
                "position_x": 0.88, "position_y": 0.15, "label_font_size": 10, "title_font_size": 11,
                "n_labels": 3, "fmt": "%.2f"} if scalar_bar else None
    p.add_mesh(mesh, scalars="values", cmap=cmap, clim=list(clim), smooth_shading=True,
               ambient=0.3, diffuse=0.75, specular=0.1,
               show_edges=show_edges, edge_color="#555555", line_width=0.5,
               show_scalar_bar=bool(scalar_bar), scalar_bar_args=bar_args)
    if title:
        p.add_text(title, position="upper_left", font_size=font_size, color="black", font_file=font)


def _aspect(p) -> float:
    w, h = p.window_size
    rows, cols = p.shape
    return (w / cols) / (h / rows)


def _finish(p, out: str | os.PathLike | None, interactive: bool, meshes,
            width_fraction: float = 1.0) -> Rendering | object:
    import pyvista as pv

    p.link_views()
    p.camera_position = _camera(meshes, _aspect(p) * width_fraction)
    if interactive:
        return p
    with pv.vtk_verbosity("off"):  # silence vtk's "no X server" notice when it falls back to EGL
        img = np.asarray(p.screenshot(return_img=True))
    p.close()
    img = np.ascontiguousarray(img[..., :3].astype(np.uint8))
    rendering = Rendering(img)
    if out is not None:
        path = rendering.save(out)
        rendering = Rendering(img, path)
        log.info("wrote %s (%dx%d)", path, img.shape[1], img.shape[0])
    return rendering


def _new_plotter(shape, window_size, off_screen: bool):
    import pyvista as pv

    with pv.vtk_verbosity("off"):
        return _plotter(shape, window_size, off_screen)


def _as_template(template, n_harmonics: int | None = None):
    from .template import Template

    T = template if isinstance(template, Template) else Template.load(template)
    if n_harmonics is not None and T.n_harmonics < n_harmonics:
        if n_harmonics >= T.n_vertices:
            raise TemplateError(
                f"template {T.name!r} has {T.n_vertices} vertices; eigenfunction {n_harmonics} does not exist"
            )
        T = T.with_harmonics(n_harmonics)
    return T


# --------------------------------------------------------------- renderers


def render_function(
    V: np.ndarray,
    F: np.ndarray,
    values: np.ndarray,
    *,
    out: str | os.PathLike | None = None,
    title: str = "",
    cmap: str | None = None,
    clim: tuple[float, float] | None = None,
    center: float | None = None,
    scalar_bar: str | None = None,
    show_edges: bool = False,
    window_size: tuple[int, int] | None = None,
    off_screen: bool | None = None,
    interactive: bool = False,
):
    """A mesh coloured by a per-vertex function.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int
    values : (n,) float
        One value per vertex (interpolated across faces).
    out : path, optional
        Write the picture as PNG there.
    title : str
        Text in the upper left corner.
    cmap : str, optional
        Colormap name; default diverging (``DIVERGING``) when ``center`` is
        given, else sequential (``SEQUENTIAL``).
    clim : (lo, hi), optional
        Colour limits; default the value range, or :func:`symmetric_clim`
        about ``center``.
    center : float, optional
        Centre a diverging map at this value.
    scalar_bar : str, optional
        Show a colour bar with this (ASCII) title.
    show_edges : bool, default False
        Draw the triangle edges.
    window_size : (w, h), optional
        Picture size in pixels; default ``PANEL_SIZE``.
    off_screen : bool, optional
        Force (True) or forbid (False) off-screen rendering; by default
        off-screen unless ``interactive`` and a display is present.
    interactive : bool, default False
        Return the live :class:`pyvista.Plotter` instead of rendering.

    Returns
    -------
    Rendering or pyvista.Plotter

    Examples
    --------
    >>> from template_descriptor.mesh import sphere_mesh
    >>> S = sphere_mesh(200)
    >>> render_function(S.V, S.F, S.V[:, 0], center=0.0).size
    (360, 300)
    """
    V = np.asarray(V, np.float64)
    values = np.asarray(values, np.float64)
    if values.shape != (V.shape[0],):
        raise ParameterError(f"values must have one entry per vertex, shape ({V.shape[0]},), got {values.shape}")
    if clim is None:
        if center is not None:
            clim = symmetric_clim(values, center)
        else:
            finite = values[np.isfinite(values)]
            lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
            clim = (lo, hi) if hi > lo else (lo - 0.5, hi + 0.5)
    cmap = cmap or (DIVERGING if center is not None else SEQUENTIAL)
    p = _new_plotter((1, 1), window_size, _off_screen(off_screen, interactive))
    _add_panel(p, V, F, values, title=title, cmap=cmap, clim=clim, font=_font_file(),
               show_edges=show_edges, scalar_bar=scalar_bar)
    return _finish(p, out, interactive, [V], width_fraction=0.8 if scalar_bar else 1.0)


def render_eigenfunctions(
    template,
    indices: str | Iterable[int] = "1-8",
    out: str | os.PathLike | None = None,
    *,
    n_cols: int | None = 4,
    cmap: str = DIVERGING,
    show_edges: bool = False,
    window_size: tuple[int, int] | None = None,
    off_screen: bool | None = None,
    interactive: bool = False,
):
    """A grid of the template coloured by its eigenfunctions φ_i.

    Parameters
    ----------
    template : Template or str
        A :class:`~template_descriptor.template.Template`, a bundled name or a
        mesh file.  Its basis is extended when an index exceeds its N.
    indices : str or iterable of int, default "1-8"
        1-based indices (φ_1 is the constant), e.g. ``"1-8"`` or ``[2, 5]``.
    out : path, optional
        Write the picture as PNG there.
    n_cols : int, default 4
        Panels per row.
    cmap : str
        Diverging colormap; each panel's limits are symmetric about 0
        (±max|φ_i|), so white marks the nodal set φ_i = 0.
    show_edges : bool, default False
    window_size : (w, h), optional
        Whole picture; default ``PANEL_SIZE`` per panel.
    off_screen, interactive : see :func:`render_function`.

    Returns
    -------
    Rendering or pyvista.Plotter

    Notes
    -----
    Each panel is titled φ_i and λ_i.  Eigenvector signs follow
    :func:`template_descriptor.harmonics.fix_signs`; within a (nearly)
    multiple eigenvalue the individual functions are an arbitrary basis of
    the eigenspace (the sphere's φ_2..φ_4 are some rotation of x, y, z).
    """
    idx = parse_indices(indices)
    T = _as_template(template, max(idx))
    lam, phi = T.eigenvalues, T.eigenvectors
    font = _font_file()
    rows, cols = _grid(len(idx), n_cols)
    p = _new_plotter((rows, cols), window_size, _off_screen(off_screen, interactive))
    for k, i in enumerate(idx):
        p.subplot(k // cols, k % cols)
        s = str(i).translate(_SUBSCRIPTS)
        title = _label(f"φ{s}   λ{s} = {lam[i - 1]:.3f}", f"phi_{i}  lambda_{i} = {lam[i - 1]:.3f}", font)
        _add_panel(p, T.vertices, T.faces, phi[:, i - 1], title=title, cmap=cmap,
                   clim=symmetric_clim(phi[:, i - 1]), font=font, show_edges=show_edges, scalar_bar=None)
        if k == 0:
            p.add_text(f"template {T.name}", position="lower_right", font_size=9, color="#444444", font_file=font)
    return _finish(p, out, interactive, [T.vertices])


def render_mapping(
    mesh: Mesh | str | os.PathLike,
    template,
    mapping: str = "mean-value",
    out: str | os.PathLike | None = None,
    *,
    f_hat: np.ndarray | None = None,
    normalize_mesh: bool = True,
    show_edges: bool = False,
    window_size: tuple[int, int] | None = None,
    off_screen: bool | None = None,
    interactive: bool = False,
    **mapping_options,
):
    """The model coloured by f, and f̂ and g = f̂ / f_T on the template, side by side.

    Parameters
    ----------
    mesh : Mesh or path
        The model S.
    template : Template or str
        The template T (object, bundled name or mesh file).
    mapping : {"mean-value", "shepard", "projection"}
        How f̂ is obtained (:func:`template_descriptor.descriptor.map_feature`).
    out : path, optional
        Write the picture as PNG there.
    f_hat : (n_T,) float, optional
        A precomputed f̂ on T's vertices (then ``mapping`` only labels it).
    normalize_mesh : bool, default True
        Normalize S first, as :func:`~template_descriptor.descriptor.describe`
        does; pass False for an already normalized model.
    show_edges : bool, default False
    window_size : (w, h), optional
    off_screen, interactive : see :func:`render_function`.
    **mapping_options
        Passed to ``map_feature`` (``alpha``, ``samples``, ``random_state``, ``tolerance``).

    Returns
    -------
    Rendering or pyvista.Plotter

    Notes
    -----
    f = |p| on S and f̂ share one colour range (f̂ of mean-value
    interpolation can dip below 0 outside a non-convex model: that is not
    clamped).  g is centred at 1, its value where S and T coincide.
    """
    S = mesh if isinstance(mesh, Mesh) else load_mesh(mesh)
    if normalize_mesh:
        S = normalize(S)
    T = _as_template(template)
    f = distance_to_origin(S.vertices)
    if f_hat is None:
        from .descriptor import map_feature

        f_hat = map_feature(S, T, mapping, **mapping_options)
    f_hat = np.asarray(f_hat, dtype=np.float64)
    if f_hat.shape != (T.n_vertices,):
        raise ParameterError(f"f_hat must have one value per template vertex, shape ({T.n_vertices},), "
                             f"got {f_hat.shape}")
    with np.errstate(divide="ignore", invalid="ignore"):
        g = f_hat / T.f_T
    both = np.concatenate([f, f_hat[np.isfinite(f_hat)]])
    clim_f = (float(both.min()), float(both.max()))
    font = _font_file()
    label = S.name or "model"
    panels = [
        (S.vertices, S.faces, f, _label(f"S ({label}):  f = ‖p‖", f"S ({label}): f = norm(p)", font),
         SEQUENTIAL, clim_f, "f, f_hat"),
        (T.vertices, T.faces, f_hat, _label(f"T ({T.name}):  f̂  ({mapping})", f"T ({T.name}): f_hat ({mapping})", font),
         SEQUENTIAL, clim_f, None),
        (T.vertices, T.faces, g, _label("g = f̂ / f_T", "g = f_hat / f_T", font),
         DIVERGING, symmetric_clim(g, 1.0), "g"),
    ]
    if window_size is None:
        window_size = (3 * MAPPING_PANEL_SIZE[0], MAPPING_PANEL_SIZE[1])
    p = _new_plotter((1, 3), window_size, _off_screen(off_screen, interactive))
    for k, (V, F, values, title, cmap, clim, bar) in enumerate(panels):
        p.subplot(0, k)
        _add_panel(p, V, F, values, title=title, cmap=cmap, clim=clim, font=font,
                   show_edges=show_edges, scalar_bar=bar)
    return _finish(p, out, interactive, [S.vertices, T.vertices], width_fraction=0.8)  # room for the bars


#: Uniform colour of :func:`render_meshes` panels drawn without values.
PLAIN_COLOR = "#c9ced6"


def render_meshes(
    meshes: Sequence[Mesh | tuple[np.ndarray, np.ndarray]],
    values: Sequence[np.ndarray | None] | None = None,
    *,
    titles: Sequence[str] | None = None,
    title_colors: str | Sequence[str] = "black",
    colors: str | Sequence[str] = PLAIN_COLOR,
    n_cols: int | None = 4,
    cmap: str | None = None,
    clim: tuple[float, float] | None = None,
    center: float | None = None,
    shared_clim: bool = True,
    scalar_bar: str | None = None,
    link_views: bool = True,
    show_edges: bool | Sequence[bool] = False,
    panel_size: tuple[int, int] | None = None,
    window_size: tuple[int, int] | None = None,
    out: str | os.PathLike | None = None,
    off_screen: bool | None = None,
    interactive: bool = False,
):
    """A grid of several meshes, each plain or coloured by a per-vertex function.

    Parameters
    ----------
    meshes : sequence of Mesh or (V, F)
        One panel each, filled row by row.
    values : sequence of (n_k,) float or None, optional
        Per panel, one value per vertex of that mesh, or None for a plain
        surface in ``colors``.  Default: all plain.
    titles : sequence of str, optional
        Text in each panel's upper left corner (may contain Greek letters).
    title_colors : str or sequence of str, default "black"
        One colour for every title, or one per panel (e.g. to mark
        retrieval hits of the query's class).
    colors : str or sequence of str, default ``PLAIN_COLOR``
        Surface colour of the plain panels, one for all or one per panel.
    n_cols : int, default 4
        Panels per row.
    cmap : str, optional
        Colormap; default diverging when ``center`` is given, else sequential.
    clim : (lo, hi), optional
        Colour limits for every coloured panel.  Default: from the values,
        over all panels together (``shared_clim=True``) or per panel; about
        ``center`` symmetric (:func:`symmetric_clim`).
    center : float, optional
        Centre a diverging map at this value (0 for φ_i, 1 for g).
    shared_clim : bool, default True
        One colour range for all panels, so that they compare.
    scalar_bar : str, optional
        Colour bar title; with a shared range the bar is shown on the first
        coloured panel only, else on each.
    link_views : bool, default True
        One camera for all panels, fitting every mesh (positions and sizes
        compare, e.g. a model before and after normalization).  False fits
        the camera to each panel's mesh (a gallery of different models).
    show_edges : bool or sequence of bool, default False
        Draw the triangle edges, for all panels or per panel.
    panel_size : (w, h), optional
        Size of one panel in pixels; default ``PANEL_SIZE``.
    window_size : (w, h), optional
        Size of the whole picture (overrides ``panel_size``).
    out : path, optional
        Write the picture as PNG there.
    off_screen, interactive : see :func:`render_function`.

    Returns
    -------
    Rendering or pyvista.Plotter

    Raises
    ------
    ParameterError
        If the numbers of meshes, values, titles or colours disagree, or a
        value array does not have one entry per vertex of its mesh.

    Examples
    --------
    >>> from template_descriptor.mesh import sphere_mesh
    >>> S = sphere_mesh(200)
    >>> render_meshes([S, S], [None, S.V[:, 2]], titles=["plain", "z"], panel_size=(200, 180)).size
    (400, 180)
    """
    import pyvista as pv

    items = [(m.vertices, m.faces) if isinstance(m, Mesh) else (np.asarray(m[0], np.float64), np.asarray(m[1]))
             for m in meshes]
    n = len(items)
    if n == 0:
        raise ParameterError("render_meshes needs at least one mesh")

    def per_panel(x, what: str) -> list:
        if x is None or isinstance(x, (str, bool, np.bool_)):
            return [x] * n
        x = list(x)
        if len(x) != n:
            raise ParameterError(f"got {len(x)} {what} for {n} meshes; give one per mesh")
        return x

    vals = [None if v is None else np.asarray(v, np.float64) for v in per_panel(values, "value arrays")]
    for k, ((V, _), v) in enumerate(zip(items, vals)):
        if v is not None and v.shape != (V.shape[0],):
            raise ParameterError(f"values[{k}] must have one entry per vertex of mesh {k}, shape ({V.shape[0]},), "
                             f"got {v.shape}")
    title_list = per_panel(titles if titles is not None else [""] * n, "titles")
    title_col = per_panel(title_colors, "title colours")
    surf_col = per_panel(colors, "colours")
    edges = per_panel(show_edges, "show_edges flags")

    def limits(v_list: list[np.ndarray]) -> tuple[float, float]:
        allv = np.concatenate([v[np.isfinite(v)] for v in v_list]) if v_list else np.zeros(0)
        if center is not None:
            return symmetric_clim(allv, center)
        lo, hi = (float(allv.min()), float(allv.max())) if allv.size else (0.0, 1.0)
        return (lo, hi) if hi > lo else (lo - 0.5, hi + 0.5)

    coloured = [v for v in vals if v is not None]
    shared = clim if clim is not None else (limits(coloured) if shared_clim and coloured else None)
    cmap = cmap or (DIVERGING if center is not None else SEQUENTIAL)
    font = _font_file()
    rows, cols = _grid(n, n_cols)
    if window_size is None:
        pw, ph = panel_size or PANEL_SIZE
        window_size = (pw * cols, ph * rows)
    pw, ph = window_size[0] / cols, window_size[1] / rows
    p = _new_plotter((rows, cols), window_size, _off_screen(off_screen, interactive))
    first_bar = True
    for k, ((V, F), v) in enumerate(zip(items, vals)):
        p.subplot(k // cols, k % cols)
        if v is None:
            p.add_mesh(_polydata(V, F), color=surf_col[k], smooth_shading=True, ambient=0.3, diffuse=0.75,
                       specular=0.1, show_edges=bool(edges[k]), edge_color="#555555", line_width=0.5)
        else:
            bar = scalar_bar if (scalar_bar and (first_bar or shared is None)) else None
            first_bar = first_bar and not bar
            if bar and shared is None:  # pyvista merges the ranges of bars with equal titles: keep them apart
                bar = bar + " " * k
            _add_panel(p, V, F, v, title="", cmap=cmap, clim=shared if shared is not None else limits([v]),
                       font=font, show_edges=bool(edges[k]), scalar_bar=bar)
        if title_list[k]:  # fixed-size text (a corner annotation would scale with the text's length)
            p.add_text(str(title_list[k]), position=(6 / pw, 1.0 - 22 / ph), viewport=True, font_size=6,
                       color=title_col[k], font_file=font)
    verts = [V for V, _ in items]
    if link_views:
        return _finish(p, out, interactive, verts, width_fraction=0.8 if scalar_bar else 1.0)
    aspect = _aspect(p)
    for k, V in enumerate(verts):
        p.subplot(k // cols, k % cols)
        p.camera_position = _camera([V], aspect * (0.8 if scalar_bar and vals[k] is not None else 1.0))
    if interactive:
        return p
    with pv.vtk_verbosity("off"):
        img = np.asarray(p.screenshot(return_img=True))
    p.close()
    img = np.ascontiguousarray(img[..., :3].astype(np.uint8))
    rendering = Rendering(img)
    if out is not None:
        rendering = Rendering(img, rendering.save(out))
        log.info("wrote %s (%dx%d)", rendering.path, img.shape[1], img.shape[0])
    return rendering


__all__ += ["render_meshes", "PLAIN_COLOR"]


def render_views(
    mesh: Mesh | str | os.PathLike,
    *,
    resolution: int | None = None,
    repair: str = "basic",
    out: str | os.PathLike | None = None,
    dpi: int = 100,
) -> Rendering:
    """The images the view family sees along the principal axes (:mod:`template_descriptor.views`; its four
    diagonal views are not drawn): one row per axis (largest variance first), its front depth, back depth and
    silhouette, and the symmetrised |DFT| of front + back over the disc of frequencies it keeps one by one.

    Drawn with matplotlib (no GPU or display needed).

    Parameters
    ----------
    mesh : Mesh or path
    resolution : int, optional
        Pixels per side (default :data:`template_descriptor.views.RESOLUTION`, the family's).
    repair : str, default "basic"
        Repair before imaging; the family takes the mesh after ``basic``.
    out : path, optional
        PNG file to write.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from . import views as vw
    from .repair import repair as repair_mesh

    M = mesh if isinstance(mesh, Mesh) else load_mesh(mesh)
    R, _ = repair_mesh(M, repair)
    res = int(resolution or vw.RESOLUTION)
    imgs = vw.images(R.vertices, R.faces, res)
    f = vw.frequencies()
    kmax = int(f[:, 0].max())
    Q = vw.quadrant(imgs, kmax)
    fig, axs = plt.subplots(3, 4, figsize=(8.4, 6.6), dpi=dpi)
    names = ("front depth", "back depth", "silhouette", "|DFT| (front+back)")
    for a in range(3):
        for c in range(4):
            ax = axs[a, c]
            if c < 3:
                ax.imshow(imgs[a, c].T, origin="lower", cmap="gray" if c == 2 else "viridis", vmin=0, vmax=1,
                          extent=(-1, 1, -1, 1))
            else:
                spec = np.full((kmax + 1, kmax + 1), np.nan)
                spec[f[:, 0], f[:, 1]] = Q[a, 0][f[:, 0], f[:, 1]]
                ax.imshow(np.log1p(spec.T), origin="lower", cmap="magma")
            ax.set_xticks([])
            ax.set_yticks([])
            if a == 0:
                ax.set_title(names[c], fontsize=9)
        axs[a, 0].set_ylabel(f"axis e{a}", fontsize=9)
    fig.suptitle(f"{M.name or 'mesh'}: views, {res}x{res} per image", fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(buf.getvalue())).convert("RGB"))
    rendering = Rendering(np.ascontiguousarray(img))
    if out is not None:
        rendering = Rendering(rendering.image, rendering.save(out))
    return rendering


__all__ += ["render_views"]
