#!/usr/bin/env python
"""Execute the notebooks top to bottom in a fresh kernel and store their outputs in place.

    python scripts/run_notebooks.py                       # all of notebooks/*.ipynb, written in place
    python scripts/run_notebooks.py notebooks/01_pipeline.ipynb
    python scripts/run_notebooks.py --check               # execute only; write nothing
    TD_FULL=1 python scripts/run_notebooks.py notebooks/03_retrieval.ipynb --check   # the full benchmark

Each notebook runs with its folder (notebooks/) as the working directory, the
``python3`` kernel of this interpreter, and pyvista off-screen
(``PYVISTA_OFF_SCREEN=true``), so the 3-D renders land in the outputs as PNG
images; this is how the committed outputs are made.  Execution timing and
kernel metadata are not recorded, so re-running gives small diffs.  Prints
each notebook's runtime, its number of image outputs and its size; exits 1 if
a cell fails (the notebook is then not written).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = REPO / "notebooks"


def execute(path: Path, timeout: int = 300, kernel: str = "python3"):
    """Run a notebook in a fresh kernel with cwd = its folder; returns (notebook, seconds)."""
    import nbformat
    from nbclient import NotebookClient

    os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, timeout=timeout, kernel_name=kernel, record_timing=False,
                            resources={"metadata": {"path": str(path.parent)}})
    t0 = time.perf_counter()
    client.execute()
    return nb, time.perf_counter() - t0


def image_outputs(nb) -> int:
    """Number of image/png outputs in an executed notebook."""
    return sum("image/png" in out.get("data", {}) for cell in nb.cells if cell.cell_type == "code"
               for out in cell.get("outputs", []))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("notebooks", nargs="*", type=Path, help="notebooks to run (default: notebooks/*.ipynb)")
    ap.add_argument("--check", action="store_true", help="execute only, do not write the outputs")
    ap.add_argument("--timeout", type=int, default=300, help="seconds per cell (default 300)")
    args = ap.parse_args(argv)
    import nbformat
    from nbclient.exceptions import CellExecutionError

    paths = args.notebooks or sorted(NOTEBOOKS.glob("*.ipynb"))
    status = 0
    for path in paths:
        try:
            nb, seconds = execute(path.resolve(), args.timeout)
        except CellExecutionError as exc:
            print(f"{path}: FAILED\n{exc}", file=sys.stderr)
            status = 1
            continue
        nb.metadata.pop("widgets", None)
        if not args.check:
            nbformat.write(nb, path)
        size = len(nbformat.writes(nb).encode())
        print(f"{path}: {seconds:.1f} s, {image_outputs(nb)} images, {size / 1024:.0f} KiB"
              f"{'' if args.check else ' (written)'}")
    return status


if __name__ == "__main__":
    sys.exit(main())
