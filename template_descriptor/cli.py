"""Command-line interface: a thin argparse front over the library.

``template-descriptor describe MESH_OR_DIR... --template sphere --out FILE.npz``
and ``template-descriptor demo`` live here; ``template`` / ``render``
(:mod:`template_descriptor.cli_templates`) and ``benchmark``
(:mod:`template_descriptor.cli_benchmark`) register their own subcommands.

Errors of the library print as one line ``error: …`` on stderr with exit
status 2 (a traceback only with ``--debug``); a batch in which some models
failed writes the good ones and exits with status 1.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

from . import __version__, cli_benchmark, cli_index, cli_templates
from .datasets import natural_key
from .errors import TemplateDescriptorError
from .params import TemplateDescriptor

log = logging.getLogger("template_descriptor")

__all__ = ["main", "build_parser", "collect_mesh_paths"]


def collect_mesh_paths(inputs: list[str]) -> list[Path]:
    """Mesh files from files and folders (folders searched recursively, natural order).

    A path that does not exist is kept, so the batch reports it as a failure.
    """
    from collections import Counter

    from .io import MESH_SUFFIXES

    out: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted((q for q in p.rglob("*") if q.suffix.lower() in MESH_SUFFIXES and q.is_file()),
                           key=natural_key)
            if not found:
                log.warning("%s: no mesh files (%s) in this folder", p, ", ".join(MESH_SUFFIXES))
            other = Counter(q.suffix.lower() or "(none)" for q in p.rglob("*")
                            if q.is_file() and q.suffix.lower() not in MESH_SUFFIXES and not q.name.startswith("."))
            if other:  # named, never skipped silently (a .gltf's .bin buffers and .mtl files are among them)
                log.warning("%s: left out %d files that are not of a readable mesh format (%s)", p,
                            sum(other.values()), ", ".join(f"{k} {v}" for k, v in sorted(other.items())))
            out.extend(found)
        else:
            out.append(p)
    return out


def _cmd_describe(args) -> int:
    from .storage import check_writable, default_cache_dir, save_descriptors

    est = TemplateDescriptor.from_args(args)  # every value checked before any work
    est.template_objects()  # a template that cannot be loaded fails now, not after the batch
    check_writable(args.out)  # and so does an output that cannot be written
    paths = collect_mesh_paths(args.inputs)
    if not paths:
        raise TemplateDescriptorError(f"no mesh files found in {' '.join(args.inputs)}")
    cache = None if args.no_cache else (args.cache or default_cache_dir() / "descriptors")
    res = est.describe_batch(paths, cache_dir=cache)
    if len(paths) == 1 and res.failures:  # a single input: its error, status 2, no file
        raise TemplateDescriptorError(f"{res.failures[0][0]}: {res.failures[0][1]}")
    for name, reason in res.failures:
        print(f"error: {name}: {reason}", file=sys.stderr)
    if not res.names:
        print(f"error: none of the {len(paths)} models could be described; nothing written", file=sys.stderr)
        return 2
    save_descriptors(args.out, res, est)
    print(f"wrote {len(res.names)} descriptors ({res.descriptors.shape[1]} values each) to {args.out}"
          + (f"; {len(res.failures)} models failed" if res.failures else ""), file=sys.stderr)
    return 1 if res.failures else 0


def _cmd_demo(args) -> int:
    from .demo import run_demo

    return run_demo(TemplateDescriptor.from_args(args))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="template-descriptor",
        description="Template Based Shape Descriptor (Rustamov 2009): describe, inspect templates, evaluate retrieval.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("describe", help="compute descriptors of meshes or folders of meshes")
    p.add_argument("inputs", nargs="+", metavar="MESH_OR_DIR")
    TemplateDescriptor.add_arguments(p)
    p.add_argument("--out", "-o", required=True, help="output .npz file")
    p.add_argument("--cache", metavar="DIR",
                   help="per-model cache folder, so an interrupted run resumes and reruns skip finished models "
                        "(default: $TEMPLATE_DESCRIPTOR_CACHE or ~/.cache/template-descriptor/descriptors)")
    p.add_argument("--no-cache", action="store_true", help="neither read nor write the cache")
    p.set_defaults(func=_cmd_describe)

    p = sub.add_parser("demo", help="describe the bundled sample and print a leave-one-out nearest-neighbour table")
    TemplateDescriptor.add_arguments(p, only=("templates", "mapping", "tolerance", "verbose"))
    p.set_defaults(func=_cmd_demo)

    for module in (cli_templates, cli_benchmark, cli_index):
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.debug else logging.WARNING,
                        format="%(levelname)s: %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:  # output piped into `head` and the like: not an error
        try:
            sys.stdout = open(os.devnull, "w")  # no second error when Python flushes stdout at exit
        except OSError:
            pass
        return 0
    except (TemplateDescriptorError, OSError, ValueError) as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
