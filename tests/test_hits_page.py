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


def test_the_page_loads_without_errors_and_draws_every_view_in_chromium(page, tmp_path):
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
    attrs = dict(re.findall(r'data-(\w+)="([^"]*)"', body.group(1)))
    assert attrs.get("ready") == "1" and "errors" not in attrs, attrs
    assert attrs["views"] == str(2 * (1 + 4)) and attrs["blank"] == "0", attrs
