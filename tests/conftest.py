"""Shared fixtures: benchmark data location (tests needing it skip when ../shared is absent)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")

REPO = Path(__file__).resolve().parents[1]
WATERTIGHT = Path(os.environ.get("TEMPLATE_DESCRIPTOR_DATA", REPO.parent / "shared" / "data" / "watertight"))


@pytest.fixture(scope="session")
def watertight() -> Path:
    if not (WATERTIGHT / "off").is_dir():
        pytest.skip(f"benchmark data not found at {WATERTIGHT}")
    return WATERTIGHT


def benchmark_model(watertight: Path, i: int) -> Path:
    return watertight / "off" / f"{i}.off"


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory, monkeypatch):
    """Keep the CLI's default descriptor cache out of the user's home during tests."""
    monkeypatch.setenv("TEMPLATE_DESCRIPTOR_CACHE", str(tmp_path_factory.getbasetemp() / "td-cache"))
