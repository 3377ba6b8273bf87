"""``template-descriptor describe MESH_OR_DIR... --out FILE.npz``, ``template-descriptor demo`` and
``template-descriptor families``."""

from __future__ import annotations

import argparse
import sys

from ..errors import TemplateDescriptorError
from ..params import add_arguments
from ._common import cache_dir, cache_flags, failure_line, text_table

__all__ = ["register"]


def _cmd_describe(args) -> int:
    from ..datasets import collect_mesh_paths
    from ..descriptor_file import save_descriptors
    from ..estimator import TemplateDescriptor
    from ..storage import check_writable

    estimator = TemplateDescriptor.from_args(args)  # every value checked before any work
    estimator.template_objects()  # a template that cannot be loaded fails now, not after the batch
    check_writable(args.out)  # and so does an output that cannot be written
    paths = collect_mesh_paths(args.inputs)
    if not paths:
        raise TemplateDescriptorError(f"no mesh files found in {' '.join(args.inputs)}")
    res = estimator.describe_batch(paths, cache_dir=cache_dir(args))
    if len(paths) == 1 and res.failures:  # a single input: its error, status 2, no file
        raise TemplateDescriptorError(failure_line(*res.failures[0]).removeprefix("error: "))
    for name, reason in res.failures:
        print(failure_line(name, reason), file=sys.stderr)
    if not res.names:
        print(f"error: none of the {len(paths)} models could be described; nothing written", file=sys.stderr)
        return 2
    save_descriptors(args.out, res, estimator)
    print(f"wrote {len(res.names)} descriptors ({res.descriptors.shape[1]} values each) to {args.out}"
          + (f"; {len(res.failures)} models failed" if res.failures else "") + f"; {res.repair_summary()}",
          file=sys.stderr)
    return 1 if res.failures else 0


def _cmd_demo(args) -> int:
    from ..demo import run_demo
    from ..estimator import TemplateDescriptor

    return run_demo(TemplateDescriptor.from_args(args))


def _cmd_families(args) -> int:
    from ..families import family, table_rows
    from ..params import INDEX_DEFAULTS, param

    rows = table_rows()
    cols = ["family", "metric", "mesh", "points", "pose"]
    body = [[r[c] for c in cols]
            + [", ".join(param(n).flags[0] for n in family(r["family"]).params if param(n).flags) or "-",
               "yes" if r["family"] in INDEX_DEFAULTS["families"] else "no"] for r in rows]
    print(text_table(body, [*cols, "flags", "index default"]))
    print()
    for r in rows:
        print(f"{r['family']}: {r['what']}")
    print("\nmesh: closed (a closed surface: the repair closes it, else the family is missing), as-is (the mesh after "
          "basic repair), closed-for-soups (as it is, but the watertight remesh of a soup under --repair auto); "
          "pose: pca (the paper's normalization), own (the family's own frame), unrotated (centred and scaled only)")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``describe``, ``demo`` and ``families``."""
    p = sub.add_parser("describe", help="compute descriptors of meshes or folders of meshes")
    p.add_argument("inputs", nargs="+", metavar="MESH_OR_DIR")
    add_arguments(p)
    p.add_argument("--out", "-o", required=True, help="output .npz file")
    cache_flags(p)
    p.set_defaults(func=_cmd_describe)

    p = sub.add_parser("demo", help="describe the bundled sample and print a leave-one-out nearest-neighbour table")
    add_arguments(p, only=("templates", "mapping", "tolerance", "verbose"))
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("families", help="the descriptor families (--family): what each takes, its distance, its "
                                        "parameters")
    p.set_defaults(func=_cmd_families)
