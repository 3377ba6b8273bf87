#!/usr/bin/env python
"""Make the bundled templates (templates/NAME.off + NAME.json) from the Watertight benchmark.

The paper (§3, Figure 1, Table 2) uses a sphere and five benchmark models
simplified to about 500 vertices: pliers, a horse, a teddy bear, a fish and a
hand.  Figure 1's model numbers (306, 13, 359, 236, 266, 388) do not match
these classes in the benchmark's numbering (only 236, a fish, and 388, a
fourleg, fall in a named class, and 388 is a pig, not a horse), so one
representative model per class is chosen here, by eye and fixed below with
the reason:

=========  ====  ===========================================================
name       id    why this one
=========  ====  ===========================================================
sphere     --    ``normalize(sphere_mesh(500))`` (Fibonacci points, convex hull)
plier      201   the first plier, typical open pose; its default decimation
                 leaves a duplicated face pair, so the retry is exercised
fourleg    397   a horse (the paper's template), standing, with its tail
teddy      161   the first teddy, typical seated pose
fish       236   the paper's Figure 1 number that lies in the fish class
hand       200   open hand with spread fingers and wrist; 181, the first
                 hand, passes 0.035 from its centre, where g = f̂ / f_T is
                 ill-conditioned (docs/DESIGN.md), 200 keeps 0.19 away
=========  ====  ===========================================================

Run from the repository root (or anywhere)::

    python scripts/make_templates.py                 # rewrite templates/
    python scripts/make_templates.py --check         # remake into a temp folder, compare with templates/

Deterministic: the same inputs and tool versions give the same files.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
from pathlib import Path

import numpy as np

from template_descriptor.io import load_mesh
from template_descriptor.mesh import normalize, sphere_mesh
from template_descriptor.template_make import make_template, save_template, template_problems, tool_versions

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "watertight"
DEFAULT_OUT = ROOT / "templates"

#: (name, benchmark id, benchmark class, aliases, reason)
SOURCES = [
    ("plier", 201, "Plier", ["pliers"], "first plier, typical open pose"),
    ("fourleg", 397, "Fourleg", ["horse"], "a horse (the paper's template), standing, with its tail"),
    ("teddy", 161, "Teddy", ["teddy-bear", "teddy_bear"], "first teddy, typical seated pose"),
    ("fish", 236, "Fish", [], "the paper's Figure 1 number within the fish class"),
    ("hand", 200, "Hand", [], "open hand with spread fingers; keeps 0.19 from its centre (181: 0.035)"),
]
SPHERE_VERTICES = 500
VERTICES = 500
DATASET = "SHREC 2007 Watertight benchmark (../shared/data/watertight/off)"


def make_sphere(out: Path) -> Path:
    S = normalize(sphere_mesh(SPHERE_VERTICES))
    info = {
        "name": "sphere",
        "source": f"sphere_mesh({SPHERE_VERTICES})",
        "source_description": f"template_descriptor.mesh.sphere_mesh({SPHERE_VERTICES}): a Fibonacci point set "
                              "on the unit sphere and its convex hull, then normalize()",
        "source_sha256": None,
        "target_vertices": SPHERE_VERTICES,
        "achieved_vertices": S.n_vertices,
        "achieved_faces": S.n_faces,
        "rotation": None,
        "rotation_matrix": np.eye(3).tolist(),
        "normalized": True,
        "min_distance_to_origin": float(np.linalg.norm(S.V, axis=1).min()),
        "aliases": [],
        "made_by": "scripts/make_templates.py",
        "tool_versions": tool_versions(),
    }
    return save_template(out, S, info)


def make_all(data: Path, out: Path) -> list[Path]:
    off_dir = data / "off"
    if not off_dir.is_dir():
        raise SystemExit(f"error: benchmark meshes not found at {off_dir}; pass --data DIR")
    written = [make_sphere(out)]
    for name, i, cls, aliases, reason in SOURCES:
        T, info = make_template(off_dir / f"{i}.off", vertices=VERTICES, name=name)
        info.update({
            "source_dataset": DATASET,
            "source_id": i,
            "source_class": cls,
            "selection": reason,
            "aliases": aliases,
            "made_by": "scripts/make_templates.py",
        })
        written.append(save_template(out, T, info))
    return written


def _compare(new_dir: Path, old_dir: Path) -> list[str]:
    """Differences between two template folders (geometry exactly, records without tool versions)."""
    diffs = []
    for new in sorted(new_dir.glob("*.off")):
        old = old_dir / new.name
        if not old.is_file():
            diffs.append(f"{new.name}: missing in {old_dir}")
            continue
        a, b = load_mesh(new), load_mesh(old)
        if a.F.shape != b.F.shape or not np.array_equal(a.F, b.F) or not np.allclose(a.V, b.V, atol=1e-12):
            diffs.append(f"{new.name}: geometry differs")
        ja = json.loads(new.with_suffix(".json").read_text())
        jb_path = old.with_suffix(".json")
        jb = json.loads(jb_path.read_text()) if jb_path.is_file() else {}
        for d in (ja, jb):
            d.pop("tool_versions", None)
        if ja != jb:
            keys = sorted(k for k in set(ja) | set(jb) if ja.get(k) != jb.get(k))
            diffs.append(f"{new.with_suffix('.json').name}: record differs in {', '.join(keys)}")
    return diffs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help=f"benchmark folder (default: {DEFAULT_DATA})")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default: {DEFAULT_OUT})")
    ap.add_argument("--check", action="store_true",
                    help="remake into a temporary folder and compare with --out instead of writing")
    ap.add_argument("-v", "--verbose", action="store_true", help="log every decimation attempt")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s: %(name)s: %(message)s")
    if args.check:
        with tempfile.TemporaryDirectory() as tmp:
            make_all(args.data, Path(tmp))
            diffs = _compare(Path(tmp), args.out)
        for d in diffs:
            print(d, file=sys.stderr)
        print("templates reproduce" if not diffs else f"{len(diffs)} differences", file=sys.stderr)
        return 1 if diffs else 0
    for off in make_all(args.data, args.out):
        m = load_mesh(off)
        info = json.loads(off.with_suffix(".json").read_text())
        problems = template_problems(m.V, m.F, 400, 600) or ["ok"]
        print(f"{off.relative_to(ROOT) if off.is_relative_to(ROOT) else off}: {m.n_vertices} vertices, "
              f"{m.n_faces} faces, source {info.get('source_id', info['source'])}, "
              f"{len(info.get('attempts', [])) or 1} attempt(s), check: {', '.join(problems)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
