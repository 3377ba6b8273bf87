#!/usr/bin/env python
"""Make the bundled demo sample from the Watertight benchmark.

Takes the first ``--per-class`` models of every class of
../shared/data/watertight (by id order in watertight.cla), decimates each to
about ``--faces`` faces (±20 %) with :func:`template_descriptor.template_make.decimate_checked`
(closed, edge-manifold, connected; checked and retried), and writes them with
a class file to template_descriptor/sample/ (N.off + sample.cla +
sample.json recording sources and checksums).

    python scripts/make_sample.py            # the committed sample
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from template_descriptor.datasets import read_cla, write_cla
from template_descriptor.io import load_mesh, save_mesh
from template_descriptor.mesh import Mesh
from template_descriptor.storage import file_sha256
from template_descriptor.template_make import decimate_checked

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "watertight"))
    ap.add_argument("--out", default=str(ROOT / "template_descriptor" / "sample"))
    ap.add_argument("--per-class", type=int, default=2)
    ap.add_argument("--faces", type=int, default=2000)
    args = ap.parse_args()
    data, out = Path(args.data), Path(args.out)
    classes = read_cla(data / "watertight.cla")  # id -> class
    by_class: dict[str, list[str]] = {}
    for mid, cls in classes.items():
        by_class.setdefault(cls, []).append(mid)
    for old in out.glob("*.off"):
        old.unlink()
    chosen: dict[str, str] = {}
    record = []
    for cls, ids in by_class.items():
        for mid in sorted(ids, key=int)[: args.per_class]:
            src = data / "off" / f"{mid}.off"
            mesh = load_mesh(src)
            # about faces/2 vertices (closed genus 0: F = 2V - 4), accepted within ±20 %
            target = args.faces // 2
            offsets = tuple(int(round(target * k)) for k in (0, 0.05, -0.05, 0.1, -0.1, 0.2, -0.2))
            V, F, _ = decimate_checked(mesh, target, int(0.8 * target), int(1.2 * target), offsets=offsets,
                                       label=str(src))
            small = Mesh(V, F, mesh.name)
            # 6 decimals, as in the benchmark's own files, keep the sample small
            small = small.copy_with(vertices=np.round(small.vertices, 6))
            save_mesh(out / f"{mid}.off", small)
            chosen[mid] = cls
            record.append({"id": mid, "class": cls, "source_sha256": file_sha256(src),
                           "faces": small.n_faces, "vertices": small.n_vertices})
            print(f"{mid:>4} {cls:<10} {mesh.n_faces:>6} -> {small.n_faces} faces")
    write_cla(out / "sample.cla", chosen)
    (out / "sample.json").write_text(json.dumps({"made_by": "scripts/make_sample.py", "per_class": args.per_class,
                                                  "max_faces": args.faces, "models": record}, indent=1) + "\n")


if __name__ == "__main__":
    main()
