"""What several commands share: the cache flags, failure lines, the order of a batch's report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["cache_flags", "cache_dir", "failure_line", "report_failures"]


def text_table(rows: list[list[str]], header: list[str]) -> str:
    """Rows as left-aligned columns under a header and a rule."""
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    fmt = lambda r: "  ".join(str(c).ljust(w) for c, w in zip(r, widths)).rstrip()  # noqa: E731
    return "\n".join([fmt(header), fmt(["-" * w for w in widths]), *map(fmt, rows)])


def cache_flags(p: argparse.ArgumentParser) -> None:
    """``--cache DIR`` and ``--no-cache``."""
    p.add_argument("--cache", metavar="DIR",
                   help="per-model cache folder, so an interrupted run resumes and reruns skip finished models "
                        "(default: $TEMPLATE_DESCRIPTOR_CACHE or ~/.cache/template-descriptor/descriptors)")
    p.add_argument("--no-cache", action="store_true", help="neither read nor write the cache")


def cache_dir(args: argparse.Namespace) -> Path | None:
    """The cache folder the flags of :func:`cache_flags` ask for (None: no cache)."""
    from ..storage import default_cache_dir

    return None if args.no_cache else Path(args.cache) if args.cache else default_cache_dir() / "descriptors"


def failure_line(name: str, reason: str) -> str:
    """``error: PATH: REASON``: a batch's reasons start with the model's file (or a Mesh's name,
    :func:`~template_descriptor.batch.failure_reason`); a reason that does not gets the name put before it."""
    head = reason.split(": ", 1)[0]
    mine = head == name or Path(head).stem == name or Path(head).as_posix().endswith("/" + name)
    return f"error: {reason}" if mine else f"error: {name}: {reason}"


def report_failures(failures, n_ok: int, what: str, repairs=None) -> None:
    """One ``error:`` line per failed model, then one summary line (with the repair steps), on stderr."""
    from ..batch import repair_summary

    for name, reason in failures:
        print(failure_line(name, reason), file=sys.stderr)
    print(f"{what} {n_ok} models" + (f"; {len(failures)} models failed" if failures else "")
          + (f"; {repair_summary(repairs)}" if repairs else ""), file=sys.stderr)
