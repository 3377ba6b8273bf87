"""Command-line interface: a thin argparse front over the library, one module per group of commands.

* :mod:`.describe` -- ``describe`` and ``demo``;
* :mod:`.templates` -- ``template make|basis|list|show`` and ``render``;
* :mod:`.benchmark` -- ``benchmark``;
* :mod:`.index` -- ``index build|add|info`` and ``query``.

Each command parses its flags (the descriptor parameters' come from
:func:`template_descriptor.params.add_arguments`), calls the library and prints.  Errors of the
library print as one line ``error: …`` on stderr with exit status 2 (a traceback only with
``--debug``); a batch in which some models failed writes the good ones and exits with status 1.
Progress bars are drawn on a terminal only, so a log holds nothing but messages.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from .. import __version__
from ..errors import TemplateDescriptorError
from . import benchmark, describe, index, templates

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="template-descriptor",
        description="Template Based Shape Descriptor (Rustamov 2009): describe, inspect templates, evaluate "
                    "retrieval, search collections.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in (describe, templates, benchmark, index):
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
