#!/usr/bin/env python
"""Render the first eigenfunctions of every bundled template (results/eigenfunctions_NAME.png).

    python scripts/render_eigenfunctions.py --out results/          # φ_1..φ_8 of all six
    python scripts/render_eigenfunctions.py --out /tmp --indices 2-5 --templates hand,fish

Each picture is a grid of the template coloured by φ_i (diverging colormap,
limits ±max|φ_i|, one camera for all panels), titled with i and λ_i; made
off-screen with :func:`template_descriptor.render.render_eigenfunctions`.
Also prints each template's source, vertex count and first eigenvalues.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from template_descriptor.render import parse_indices, render_eigenfunctions
from template_descriptor.template import Template


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("results"), help="output folder (default: results)")
    ap.add_argument("--indices", default="1-8", help="eigenfunctions to draw, 1-based (default: 1-8)")
    ap.add_argument("--templates", default=None, help="comma-separated names (default: all bundled)")
    args = ap.parse_args(argv)
    idx = parse_indices(args.indices)
    names = args.templates.split(",") if args.templates else [t["name"] for t in Template.available()]
    for name in names:
        T = Template.load(name, n_harmonics=max(20, max(idx)))
        res = render_eigenfunctions(T, idx, out=args.out / f"eigenfunctions_{T.name}.png")
        lam = " ".join(f"{x:.4f}" for x in T.eigenvalues[:5])
        print(f"{res.path}: {T.name} (source {T.info.get('source')}, {T.n_vertices} vertices) λ1..5 = {lam}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
