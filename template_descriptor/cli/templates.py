"""``template-descriptor template make|basis|list|show`` and ``template-descriptor render``.

Registered by :func:`template_descriptor.cli.build_parser`::

    template-descriptor template make MODEL --vertices 500 --name NAME [--out DIR] [--rotate AXIS:DEGREES]
    template-descriptor template basis MESH... [--n-harmonics 20]
    template-descriptor template select DATA --k K [--classes CLA] --out DIR
    template-descriptor template list [--eigenvalues K]
    template-descriptor template show NAME [--eigenfunctions 1-8] [--out eig.png]
    template-descriptor render MESH --template NAME [--mapping mean-value] [--out f.png]

Library errors propagate; ``cli.main`` prints them as ``error: ...`` (exit 2).
"""

from __future__ import annotations

import argparse
import sys

from ..errors import TemplateDescriptorError
from ..params import add_arguments
from ._common import text_table

__all__ = ["register"]


def _need_out_or_display(args, what: str) -> bool:
    """True for an interactive window; raises when there is neither --out nor a display."""
    from ..render import has_display

    if args.out:
        return False
    if not has_display():
        raise TemplateDescriptorError(f"no display for an interactive {what}; give --out FILE.png to write a picture")
    return True


# ------------------------------------------------------------------ commands


def _cmd_make(args) -> int:
    from ..basis import basis_path
    from ..template_make import make_template, save_template

    T, info = make_template(args.model, vertices=args.vertices, name=args.name, rotate=args.rotate,
                             seed=args.random_state, repair=args.repair)
    off = save_template(args.out, T, info, n_harmonics=args.n_harmonics)
    n_try = len(info["attempts"])
    print(f"wrote {off}, {off.with_suffix('.json').name} and {basis_path(off).name}: "
          f"{T.n_vertices} vertices, {T.n_faces} faces, {args.n_harmonics} harmonics "
          f"from {info['source']} ({n_try} decimation{'s' if n_try != 1 else ''}"
          f"{', rotated ' + info['rotation'] if info['rotation'] else ''}); "
          f"load it with Template.load({str(off)!r})")
    return 0


def _cmd_basis(args) -> int:
    from ..basis import load_basis
    from ..template_make import store_basis

    for mesh in args.meshes:
        path = store_basis(mesh, args.n_harmonics)
        b = load_basis(path)
        print(f"wrote {path}: {b.n_harmonics} harmonics of {b.vertices.shape[0]} vertices, checksum {b.checksum}")
    return 0


def _cmd_list(args) -> int:
    from ..template import Template

    k = int(args.eigenvalues or 0)
    if k < 0:
        raise TemplateDescriptorError(f"--eigenvalues must be >= 0, got {k}")
    rows = []
    for t in Template.available():
        row = [t["name"], t["source"] or "", str(t["n_vertices"])]
        if k:
            lam = Template.load(t["path"], n_harmonics=max(k, 1)).eigenvalues
            row += [f"{x:.4f}" for x in lam[:k]]
        rows.append(row)
    header = ["name", "source", "vertices"] + [f"lambda_{i}" for i in range(1, k + 1)]
    print(text_table(rows, header))
    return 0


def _cmd_show(args) -> int:
    import numpy as np

    from ..mesh import edge_manifold_report
    from ..render import parse_indices, render_eigenfunctions
    from ..template import Template

    idx = parse_indices(args.eigenfunctions) if args.eigenfunctions else []
    n = max([args.n_harmonics, *idx])
    T = Template.load(args.name, n_harmonics=n)
    rep = edge_manifold_report(T.faces)
    defects = ", ".join(f"{v} {k}" for k, v in rep.items() if v) or "none"
    info = T.info
    lines = [
        f"template   {T.name}",
        f"source     {info.get('source') or 'unknown'}"
        + (f"  (sha256 {info['source_sha256'][:12]}…)" if info.get("source_sha256") else ""),
        f"mesh       {T.n_vertices} vertices, {T.faces.shape[0]} faces; closed-manifold defects: {defects}",
        f"rotation   {info.get('rotation') or 'none'}",
        f"min |v|    {float(np.linalg.norm(T.vertices, axis=1).min()):.4f}  (where f_T is smallest)",
        "lambda     " + " ".join(f"{x:.4f}" for x in T.eigenvalues[: args.n_harmonics]),
        f"basis      {'stored' if T.basis.stored else 'computed on this machine'}, checksum {T.basis.checksum}",
    ]
    print("\n".join(lines))
    if idx:
        interactive = _need_out_or_display(args, "view of the eigenfunctions")
        res = render_eigenfunctions(T, idx, out=args.out, interactive=interactive)
        if interactive:
            res.show()
        else:
            print(f"wrote {res.path} ({res.size[0]}x{res.size[1]})")
    elif args.out:
        raise TemplateDescriptorError("--out needs --eigenfunctions (e.g. --eigenfunctions 1-8)")
    return 0


def _cmd_render(args) -> int:
    from ..estimator import TemplateDescriptor
    from ..render import render_mapping

    if args.views:
        from ..render import render_views

        if not args.out:
            raise TemplateDescriptorError("--views needs --out PNG")
        res = render_views(args.mesh, out=args.out)
        print(f"wrote {res.path} ({res.size[0]}x{res.size[1]})")
        return 0

    estimator = TemplateDescriptor.from_args(args)
    if len(estimator.templates) != 1:
        names = ", ".join(map(str, estimator.templates))
        raise TemplateDescriptorError(f"render draws one template; got {len(estimator.templates)} ({names})")
    interactive = _need_out_or_display(args, "view")
    opts = {k: getattr(estimator, k) for k in ("alpha", "samples", "random_state", "tolerance")}
    res = render_mapping(args.mesh, estimator.template_objects()[0], estimator.mapping, out=args.out,
                         interactive=interactive, **opts)
    if interactive:
        res.show()
    else:
        print(f"wrote {res.path} ({res.size[0]}x{res.size[1]})")
    return 0


# ------------------------------------------------------------------ parser


def _cmd_select(args) -> int:
    from ..datasets import Dataset
    from ..template_select import select_templates
    from ._common import cache_dir, failure_line

    ds = Dataset.from_folder(args.data, cla=args.classes or False)
    sel = select_templates(list(ds.paths), args.k, ds.labels, candidates_per_class=args.candidates_per_class,
                           vertices=args.vertices, n_harmonics=args.n_harmonics, repair=args.repair,
                           n_jobs=args.n_jobs, cache_dir=cache_dir(args), verbose=args.verbose)
    for name, reason in sel.skipped:
        print(failure_line(name, reason), file=sys.stderr)
    sel.save(args.out, n_harmonics=args.n_harmonics)
    better = "lower is better" if sel.criterion == "coverage" else "higher is better"
    rows = [[str(i["selection"]["order"]), i["name"], i["source"], str(i["selection"]["source_class"] or ""),
             f"{i['selection']['value']:.4g}"] for i in sel.infos]
    print(text_table(rows, ["order", "template", "source", "class", f"{sel.criterion} ({better})"]))
    print(f"wrote {len(sel.templates)} templates and selection.json to {args.out} in {sel.seconds:.0f} s; "
          f"use them with --template {args.out}/NAME.off (the first K are the choice for K)")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``template`` and ``render`` subcommands to the main parser."""
    from ..template_make import DEFAULT_VERTICES
    from ..template_select import CANDIDATES_PER_CLASS
    from ._common import cache_flags

    tp = subparsers.add_parser("template", help="make, list and inspect templates")
    tsub = tp.add_subparsers(dest="template_command", metavar="ACTION")
    tp.set_defaults(func=lambda args: (tp.print_help(sys.stderr), 2)[1])

    p = tsub.add_parser("make", help="make a template from a closed model (decimate, check, normalize, rotate)",
                        description="Decimate a closed model to about --vertices vertices (fast-simplification, "
                        "checked closed/edge-manifold/connected and retried), normalize it like the models, "
                        "optionally rotate it, and write NAME.off + NAME.json.")
    p.add_argument("model", metavar="MODEL", help="closed mesh file (.off, .obj, .ply, .stl, .glb, .gltf)")
    p.add_argument("--vertices", "-n", type=int, default=DEFAULT_VERTICES,
                   help=f"target vertex count; ±20%% accepted (default: {DEFAULT_VERTICES})")
    p.add_argument("--name", help="template name, the file stem (default: the model's file stem)")
    p.add_argument("--out", "-o", default=".", help="output folder (default: current folder)")
    p.add_argument("--rotate", metavar="AXIS:DEGREES",
                   help="rotation after normalization, e.g. x:90 or x:90,z:-30 (default: none)")
    # seeds the perturbed retries; source repair; harmonics stored
    add_arguments(p, only=("random_state", "repair", "n_harmonics"))
    p.set_defaults(func=_cmd_make)

    p = tsub.add_parser("basis", help="compute template meshes' harmonics here and store them beside each",
                        description="Compute the first N manifold harmonics of each template mesh (loaded as "
                        "Template.load loads it) and write NAME.basis.npz beside NAME.off, replacing any there. "
                        "Every machine that loads the template then expands in the same basis, so descriptors "
                        "made on different machines stay comparable.")
    p.add_argument("meshes", nargs="+", metavar="MESH", help="template mesh files")
    add_arguments(p, only=("n_harmonics",))
    p.set_defaults(func=_cmd_basis)

    p = tsub.add_parser("select", help="choose K templates for a collection from its own models",
                        description="Pick K models of a collection and make each a template (template make). "
                        "Without --classes: greedy k-medoids coverage of the collection in the Shape-DNA + D2 "
                        "space (every model near a template). With --classes: greedy forward selection on the "
                        "leave-one-out first tier among each class's medoids. Writes NAME.off, NAME.json, "
                        "NAME.basis.npz per template and selection.json (order, source, criterion value).")
    p.add_argument("data", metavar="DATA", help="folder of mesh files (or with an off/ or obj/ subfolder)")
    p.add_argument("--k", "-k", type=int, required=True, help="templates to choose")
    p.add_argument("--classes", metavar="CLA", help="class file (.cla): supervised selection on first tier")
    p.add_argument("--out", "-o", required=True, help="output folder")
    p.add_argument("--vertices", "-n", type=int, default=DEFAULT_VERTICES,
                   help=f"template size (default: {DEFAULT_VERTICES})")
    p.add_argument("--candidates-per-class", type=int, default=CANDIDATES_PER_CLASS,
                   help="with --classes: medoids of each class in the candidate pool "
                        f"(default: {CANDIDATES_PER_CLASS})")
    add_arguments(p, only=("repair", "n_harmonics", "n_jobs", "verbose"))
    cache_flags(p)
    p.set_defaults(func=_cmd_select)

    p = tsub.add_parser("list", help="the bundled templates: name, source, vertex count")
    p.add_argument("--eigenvalues", "-k", type=int, default=0, metavar="K",
                   help="also print the first K eigenvalues of each (default: 0)")
    p.set_defaults(func=_cmd_list)

    p = tsub.add_parser("show", help="a template's record and spectrum; optionally a picture of its eigenfunctions")
    p.add_argument("name", metavar="NAME", help="bundled template name or mesh file")
    p.add_argument("--eigenfunctions", "-e", metavar="RANGE",
                   help="draw these eigenfunctions (1-based), e.g. 1-8 or 2,5,9")
    p.add_argument("--out", "-o", help="PNG file (default: an interactive window, where there is a display)")
    add_arguments(p, only=("n_harmonics",))
    p.set_defaults(func=_cmd_show)

    p = subparsers.add_parser("render", help="picture of a model's f, and f_hat and g = f_hat / f_T on a template; "
                              "with --views, the depth images and silhouettes of the views family")
    p.add_argument("mesh", metavar="MESH", help="model mesh file (it is normalized first)")
    p.add_argument("--views", action="store_true",
                   help="draw the views family's images (front, back, silhouette per principal axis) instead")
    add_arguments(p, only=("templates", "mapping", "alpha", "samples", "random_state", "tolerance"))
    p.add_argument("--out", "-o", help="PNG file (default: an interactive window, where there is a display)")
    p.set_defaults(func=_cmd_render)
