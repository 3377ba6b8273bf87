"""`query --html`: one self-contained page, checked in a real headless browser (Chromium) where one is installed."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from template_descriptor.cli import main

SAMPLE = Path(__file__).resolve().parents[1] / "template_descriptor" / "sample"
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def _browser() -> str | None:
    return os.environ.get("CHROME") or next((b for b in map(shutil.which, BROWSERS) if b), None)


@pytest.fixture(scope="module")
def page(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("html")
    models = [str(SAMPLE / f"{i}.off") for i in (1, 2, 21, 22, 41, 42, 61, 62)]
    cla = tmp / "s.cla"
    cla.write_text("PSB 1\n4 8\n\nHuman 0 2\n1\n2\n\nCup 0 2\n21\n22\n\nGlasses 0 2\n41\n42\n\nPlane 0 2\n61\n62\n")
    assert main(["index", "build", *models, "--out", str(tmp / "i"), "-t", "sphere", "--family", "template",
                 "--no-cache", "--quiet"]) == 0
    out = tmp / "hits.html"
    assert main(["query", models[0], models[3], "--index", str(tmp / "i"), "--top", "4", "--html", str(out),
                 "--classes", str(cla)]) == 0
    return out


def test_the_page_is_self_contained(page):
    text = page.read_text()
    assert "<canvas" in text and "http://" not in text and "https://" not in text and "<script src" not in text
    assert text.count("class='view'") == 2 * (1 + 4)  # each query and its four hits
    assert "class Human" in text and "distance" in text and "score" in text
    # each hit's record as its one line (which mesh each family saw), not the raw JSON record
    assert "meshes: template as is" in text and "&quot;level&quot;" not in text and '"level"' not in text


def _rendered(page: Path, tmp_path: Path) -> dict:
    """The ``data-`` attributes the page's script leaves on ``<body>`` in a headless Chromium (skip without one)."""
    browser = _browser()
    if browser is None:
        pytest.skip("no Chromium found (install the system package `chromium`, or set $CHROME to a browser)")
    r = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                        "--disable-component-update", "--disable-sync", "--no-first-run",
                        f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=10000", "--dump-dom",
                        page.as_uri()], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    body = re.search(r"<body([^>]*)>", r.stdout)
    assert body, r.stdout[:2000]
    return dict(re.findall(r'data-(\w+)="([^"]*)"', body.group(1)))


def test_the_page_loads_without_errors_and_draws_every_view_in_chromium(page, tmp_path):
    attrs = _rendered(page, tmp_path)
    assert attrs.get("ready") == "1" and "errors" not in attrs, attrs
    assert attrs["views"] == str(2 * (1 + 4)) and attrs["blank"] == "0", attrs


def test_a_point_cloud_query_is_drawn_as_dots(tmp_path):
    """A scan given as the query gets a view too: at most VIEW_POINTS of its points, centred in the unit ball,
    drawn (in Chromium, where one is installed) without errors and not blank."""
    import base64
    import json

    import numpy as np

    from template_descriptor.hits_page import VIEW_POINTS
    from template_descriptor.io import load_mesh
    from template_descriptor.mapping import sample_surface

    models = [str(SAMPLE / f"{i}.off") for i in (1, 2, 21, 22)]
    assert main(["index", "build", *models, "--out", str(tmp_path / "i"), "--family", "views,d2", "--no-cache",
                 "--quiet"]) == 0
    M = load_mesh(models[2])
    P, _ = sample_surface(M.vertices, M.faces, VIEW_POINTS + 2000, seed=0)
    scan = tmp_path / "scan.xyz"
    scan.write_text("".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in P.tolist()))
    out = tmp_path / "hits.html"
    assert main(["query", str(scan), "--index", str(tmp_path / "i"), "--top", "3", "--html", str(out)]) == 0
    text = out.read_text()
    assert text.count("class='view'") == 1 + 3 and "a point cloud, 8000 points" in text
    embedded = json.loads(re.search(r"<script id='meshes' type='application/json'>(.*?)</script>", text).group(1))
    q = embedded["q0"]
    assert q["points"] is True and q["nf"] == 0 and q["nv"] == VIEW_POINTS
    V = np.frombuffer(base64.b64decode(q["v"]), "<f4").reshape(-1, 3)
    assert len(V) == VIEW_POINTS and np.linalg.norm(V, axis=1).max() == pytest.approx(1, abs=1e-6)
    attrs = _rendered(out, tmp_path)
    assert attrs.get("ready") == "1" and "errors" not in attrs, attrs
    assert attrs["views"] == "4" and attrs["blank"] == "0", attrs


def _read_png(data: bytes):
    """The 8-bit grayscale image of a PNG without filters (what the page writes), every chunk's CRC checked."""
    import struct
    import zlib

    import numpy as np

    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, chunks = 8, {}
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos:pos + 4])
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        assert struct.unpack(">I", data[pos + 8 + n:pos + 12 + n])[0] == zlib.crc32(kind + body)
        chunks[kind] = chunks.get(kind, b"") + body
        pos += 12 + n
    w, h, depth, color = struct.unpack(">IIBB", chunks[b"IHDR"][:10])
    assert (depth, color) == (8, 0) and b"IEND" in chunks
    rows = np.frombuffer(zlib.decompress(chunks[b"IDAT"]), np.uint8).reshape(h, w + 1)
    assert not rows[:, 0].any()  # filter type 0 on every row
    return rows[:, 1:]


def test_the_page_shows_what_the_views_family_sees(tmp_path):
    """`query --html --views`: under each view an embedded PNG of the views family's nine images of that mesh
    (front and back depth, silhouette, per principal axis), pixel for pixel what ``views.images`` computes (dark
    = near or inside); without --html, --views is refused with a message."""
    import base64

    import numpy as np

    from template_descriptor import views as vw
    from template_descriptor.io import load_mesh

    models = [str(SAMPLE / f"{i}.off") for i in (1, 2, 21, 22)]
    assert main(["index", "build", *models, "--out", str(tmp_path / "i"), "-t", "sphere", "--family", "template",
                 "--no-cache", "--quiet"]) == 0
    out = tmp_path / "hits.html"
    assert main(["query", models[2], "--index", str(tmp_path / "i"), "--top", "3", "--html", str(out),
                 "--views"]) == 0
    strips = re.findall(r"<img class='views'[^>]*src='data:image/png;base64,([^']+)'", out.read_text())
    assert len(strips) == 1 + 3  # the query and its three hits
    M = load_mesh(models[2])
    imgs = vw.images(M.vertices, M.faces)
    R = imgs.shape[-1]
    got = _read_png(base64.b64decode(strips[0])).astype(np.float64) / 255.0  # the query's strip
    assert got.shape == (3 * R + 2, 3 * R + 2)
    for a in range(3):
        for k in range(3):
            tile = got[a * (R + 1):a * (R + 1) + R, k * (R + 1):k * (R + 1) + R]
            np.testing.assert_allclose(tile, 1.0 - imgs[a, k], atol=0.5 / 255 + 1e-12)
    assert main(["query", models[2], "--index", str(tmp_path / "i"), "--views"]) == 2
