"""A page a person can turn: each query and its hits as 3D views in one self-contained HTML file.

:func:`write_hits_page` writes one file that needs nothing else (no network, no library, no GPU): the
meshes are embedded (decimated to at most :data:`VIEW_FACES` faces, base64 float32 / uint32), and a
small script draws each one on its own ``<canvas>`` with a depth-sorted, flat-shaded 2D painter
(robust where WebGL contexts are scarce, as in a headless browser or a page of fifty views); a point
cloud (a scan given as the query, or indexed) is drawn as depth-sorted dots, at most :data:`VIEW_POINTS`.  Drag
to rotate a view, scroll to zoom, double-click to reset.  Each view is captioned with the model's
name, its fused distance, its re-ranking score, its class where a class file was given, and its
repair record.  With ``views=True`` each view also shows what the views family sees
(:mod:`template_descriptor.views`): its front and back depth images and its silhouette along each
principal axis, one embedded grayscale PNG.

After drawing, the script records on ``<body>`` how many views it drew (``data-views``), how many
came out blank (``data-blank``) and any script error (``data-errors``), which is what
``tests/test_hits_page.py`` reads back from a headless Chromium.
"""

from __future__ import annotations

import base64
import html
import json
import os
import struct
import zlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .mesh import Mesh
from .points import PointCloud
from .storage import atomic_write_text

__all__ = ["VIEW_FACES", "VIEW_POINTS", "write_hits_page"]

#: Faces kept per view (a larger mesh is decimated for the page only).
VIEW_FACES = 4_000

#: Points kept per view of a point cloud (a seeded random subset, for the page only).
VIEW_POINTS = 6_000


def _view_mesh(M: Mesh) -> dict:
    """A mesh for the page: at most VIEW_FACES faces, centred and scaled into the unit ball, base64."""
    V, F = np.asarray(M.vertices, np.float64), np.asarray(M.faces, np.int64)
    if F.shape[0] > VIEW_FACES:
        from .template_make import decimate

        V, F = decimate(V, F, VIEW_FACES)
    V = V - (V.min(axis=0) + V.max(axis=0)) / 2
    V = V / max(float(np.linalg.norm(V, axis=1).max()), 1e-12)
    enc = lambda a: base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")  # noqa: E731
    return {"v": enc(V.astype("<f4")), "f": enc(F.astype("<u4")), "nv": int(V.shape[0]), "nf": int(F.shape[0])}


def _view_points(C: PointCloud) -> dict:
    """A point cloud for the page: at most VIEW_POINTS of its points (a seeded random subset), in the unit ball."""
    V = np.asarray(C.points, np.float64)
    if V.shape[0] > VIEW_POINTS:
        V = V[np.sort(np.random.default_rng(0).choice(V.shape[0], VIEW_POINTS, replace=False))]
    V = V - (V.min(axis=0) + V.max(axis=0)) / 2
    V = V / max(float(np.linalg.norm(V, axis=1).max()), 1e-12)
    return {"v": base64.b64encode(V.astype("<f4").tobytes()).decode("ascii"), "f": "", "nv": int(V.shape[0]),
            "nf": 0, "points": True}


def _png(img: np.ndarray) -> bytes:
    """An 8-bit grayscale PNG of a 2-D array of values in [0, 1] (the standard's five chunks, no filter)."""
    g = np.clip(np.rint(np.asarray(img, np.float64) * 255.0), 0, 255).astype(np.uint8)
    h, w = g.shape

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    raw = b"".join(b"\x00" + g[r].tobytes() for r in range(h))  # filter type 0 before each row
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))


def _views_strip(M: Mesh | PointCloud) -> str:
    """An ``<img>`` of the views family's images of a mesh (or of a point cloud's splats): one row per principal
    axis (largest first), columns front depth, back depth, silhouette, as
    :func:`~template_descriptor.render.render_views` draws them."""
    from . import views as vw

    # (3 axes, 3 kinds, R, R)
    imgs = vw.points_images(M.points) if isinstance(M, PointCloud) else vw.images(M.vertices, M.faces)
    R = imgs.shape[-1]
    tile = np.ones((3 * R + 2, 3 * R + 2))  # one-pixel white gaps
    for a in range(3):
        for k in range(3):
            tile[a * (R + 1):a * (R + 1) + R, k * (R + 1):k * (R + 1) + R] = 1.0 - imgs[a, k]  # dark = near / inside
    b64 = base64.b64encode(_png(tile)).decode("ascii")
    return (f"<img class='views' alt='views: front, back, silhouette per principal axis' width='{tile.shape[1]}' "
            f"height='{tile.shape[0]}' src='data:image/png;base64,{b64}'>")


def _repair_text(record: str) -> str:
    """The record's one human line (:func:`~template_descriptor.batch.record_line`); the full record is in
    ``query --json``."""
    from .batch import record_line

    return record_line(record) or "repair: none recorded"


_SCRIPT = r"""
(function () {
  const body = document.body, errors = [];
  window.addEventListener("error", e => { errors.push(String(e.message)); body.dataset.errors = errors.join(" | "); });
  function decode(b64, Type) {
    const s = atob(b64), buf = new ArrayBuffer(s.length), u8 = new Uint8Array(buf);
    for (let i = 0; i < s.length; i++) u8[i] = s.charCodeAt(i);
    return new Type(buf);
  }
  function rot(ax, ay) {
    const cx = Math.cos(ax), sx = Math.sin(ax), cy = Math.cos(ay), sy = Math.sin(ay);
    return [cy, 0, sy, sx * sy, cx, -sx * cy, -cx * sy, sx, cx * cy];
  }
  function View(canvas, mesh, color) {
    const V = decode(mesh.v, Float32Array), F = decode(mesh.f, Uint32Array);
    const ctx = canvas.getContext("2d"), P = new Float32Array(V.length);
    const items = mesh.points ? mesh.nv : mesh.nf, order = new Uint32Array(items), depth = new Float32Array(items);
    let ax = -0.5, ay = 0.6, zoom = 1, drag = null;
    function draw() {
      const R = rot(ax, ay), w = canvas.width, h = canvas.height, s = 0.45 * Math.min(w, h) * zoom;
      for (let i = 0; i < mesh.nv; i++) {
        const x = V[3 * i], y = V[3 * i + 1], z = V[3 * i + 2];
        P[3 * i] = R[0] * x + R[1] * y + R[2] * z;
        P[3 * i + 1] = R[3] * x + R[4] * y + R[5] * z;
        P[3 * i + 2] = R[6] * x + R[7] * y + R[8] * z;
      }
      for (let t = 0; t < items; t++) {
        order[t] = t;
        depth[t] = mesh.points ? P[3 * t + 2] : P[3 * F[3 * t] + 2] + P[3 * F[3 * t + 1] + 2] + P[3 * F[3 * t + 2] + 2];
      }
      order.sort((a, b) => depth[a] - depth[b]);
      ctx.fillStyle = "#ffffff"; ctx.fillRect(0, 0, w, h);
      if (mesh.points) {  // a point cloud: back to front, each point a dot shaded by its depth
        const dot = Math.max(1.5, 2.2 * zoom);
        for (const t of order) {
          const shade = 0.35 + 0.65 * (P[3 * t + 2] + 1) / 2;
          const [r, g, bl] = color.map(x => Math.round(x * shade));
          ctx.fillStyle = `rgb(${r},${g},${bl})`;
          ctx.fillRect(w / 2 + s * P[3 * t] - dot / 2, h / 2 - s * P[3 * t + 1] - dot / 2, dot, dot);
        }
        return;
      }
      for (const t of order) {
        const a = 3 * F[3 * t], b = 3 * F[3 * t + 1], c = 3 * F[3 * t + 2];
        const ux = P[b] - P[a], uy = P[b + 1] - P[a + 1], uz = P[b + 2] - P[a + 2];
        const vx = P[c] - P[a], vy = P[c + 1] - P[a + 1], vz = P[c + 2] - P[a + 2];
        const nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
        const shade = 0.35 + 0.65 * Math.abs(nz) / (Math.hypot(nx, ny, nz) || 1);
        const [r, g, bl] = color.map(x => Math.round(x * shade));
        ctx.fillStyle = `rgb(${r},${g},${bl})`;
        ctx.beginPath();
        ctx.moveTo(w / 2 + s * P[a], h / 2 - s * P[a + 1]);
        ctx.lineTo(w / 2 + s * P[b], h / 2 - s * P[b + 1]);
        ctx.lineTo(w / 2 + s * P[c], h / 2 - s * P[c + 1]);
        ctx.closePath(); ctx.fill();
      }
    }
    canvas.addEventListener("mousedown", e => { drag = [e.clientX, e.clientY, ax, ay]; });
    window.addEventListener("mouseup", () => { drag = null; });
    window.addEventListener("mousemove", e => {
      if (!drag) return;
      ay = drag[3] + (e.clientX - drag[0]) * 0.01; ax = drag[2] + (e.clientY - drag[1]) * 0.01; draw();
    });
    canvas.addEventListener("wheel", e => { e.preventDefault(); zoom *= Math.exp(-e.deltaY * 0.001); draw(); });
    canvas.addEventListener("dblclick", () => { ax = -0.5; ay = 0.6; zoom = 1; draw(); });
    draw();
    const px = ctx.getImageData(0, 0, canvas.width, canvas.height).data;
    let ink = 0;
    for (let i = 0; i < px.length; i += 16) if (px[i] < 250 || px[i + 1] < 250 || px[i + 2] < 250) ink++;
    return ink;
  }
  const meshes = JSON.parse(document.getElementById("meshes").textContent);
  let drawn = 0, blank = 0;
  for (const canvas of document.querySelectorAll("canvas.view")) {
    const role = canvas.dataset.role;
    const color = role === "query" ? [217, 164, 65] : [120, 150, 185];
    const ink = View(canvas, meshes[canvas.dataset.mesh], color);
    drawn++; if (ink === 0) blank++;
  }
  body.dataset.views = String(drawn);
  body.dataset.blank = String(blank);
  body.dataset.ready = "1";
})();
"""

_STYLE = """
body { font: 14px system-ui, sans-serif; margin: 1.5em; color: #222; }
h1 { font-size: 1.3em; } h2 { font-size: 1.1em; margin-top: 1.5em; }
.row { display: flex; flex-wrap: wrap; gap: 12px; }
figure { margin: 0; width: 220px; } canvas { border: 1px solid #ccc; border-radius: 4px; cursor: grab; }
figcaption { font-size: 12px; line-height: 1.35; } figcaption b { font-size: 13px; }
.query canvas { border-color: #d9a441; } .meta { color: #666; }
img.views { display: block; margin: 4px 0; image-rendering: pixelated; border: 1px solid #ccc; }
"""


def write_hits_page(path: str | os.PathLike, queries: Sequence[tuple[str, Mesh | None]], hits: Sequence[Sequence],
                    load, *, classes: dict[str, str] | None = None, repairs: Sequence[str] | None = None,
                    views: bool = False, title: str = "template-descriptor: query hits") -> Path:
    """Write the page.

    Parameters
    ----------
    path : path
        The ``.html`` file (written atomically).
    queries : sequence of (label, Mesh, PointCloud or None)
        Each query's label and model (a point cloud is drawn as dots, at most :data:`VIEW_POINTS` of them;
        None: a descriptor without a surface, no view).
    hits : sequence of sequences of :class:`~template_descriptor.index.Hit`
        Each query's hits, best first.
    load : callable
        ``load(hit) -> Mesh | PointCloud | None``: a hit's model (None when its file is gone).
    classes : dict, optional
        Model name -> class, shown where known.
    repairs : sequence of str, optional
        Each indexed model's repair record (JSON, by row), shown under its view.
    views : bool, default False
        Under each view, the views family's images of that mesh (as it was read).

    Returns
    -------
    Path
    """
    meshes: dict[str, dict] = {}
    parts = [f"<h1>{html.escape(title)}</h1>",
             "<p class='meta'>Drag a view to turn it, scroll to zoom, double-click to reset. distance: the fused "
             "distance to the query; score: the re-ranking (diffusion) score, 1 for the highest.</p>"]
    for qi, ((label, Q), hs) in enumerate(zip(queries, hits)):
        parts.append(f"<h2>{html.escape(str(label))}</h2><div class='row'>")
        if Q is not None:
            key = f"q{qi}"
            cloud = isinstance(Q, PointCloud)
            meshes[key] = _view_points(Q) if cloud else _view_mesh(Q)
            strip = _views_strip(Q) if views else ""
            what = f"<br>a point cloud, {Q.n_points} points" if cloud else ""
            parts.append(f"<figure class='query'><canvas class='view' data-role='query' data-mesh='{key}' "
                         f"width='220' height='220'></canvas>{strip}<figcaption><b>query</b><br>"
                         f"{html.escape(Path(str(label)).name)}{what}</figcaption></figure>")
        for r, h in enumerate(hs, 1):
            M = load(h)
            cap = [f"<b>{r}. {html.escape(h.name)}</b>", f"distance {h.distance:.4g}"
                   + (f" · score {h.score:.3f}" if h.score is not None else "")]
            if classes and h.name in classes:
                cap.append(f"class {html.escape(classes[h.name])}")
            if repairs is not None and 0 <= h.index < len(repairs):
                cap.append(html.escape(_repair_text(repairs[h.index])))
            if M is None:
                parts.append(f"<figure><p>(file missing: {html.escape(h.path)})</p><figcaption>"
                             f"{'<br>'.join(cap)}</figcaption></figure>")
                continue
            if isinstance(M, PointCloud):
                cap.append(f"a point cloud, {M.n_points} points")
            key = f"m{h.index}"
            if key not in meshes:
                meshes[key] = _view_points(M) if isinstance(M, PointCloud) else _view_mesh(M)
            strip = _views_strip(M) if views else ""
            parts.append(f"<figure><canvas class='view' data-role='hit' data-mesh='{key}' width='220' "
                         f"height='220'></canvas>{strip}<figcaption>{'<br>'.join(cap)}</figcaption></figure>")
        parts.append("</div>")
    doc = ("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
           f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>"
           + "".join(parts)
           + f"<script id='meshes' type='application/json'>{json.dumps(meshes)}</script>"
           + f"<script>{_SCRIPT}</script></body></html>")
    return atomic_write_text(path, doc)
