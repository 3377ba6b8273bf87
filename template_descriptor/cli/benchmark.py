"""``template-descriptor benchmark``: the paper's Tables 1–2, Figure 2 and peers on a benchmark."""

from __future__ import annotations

import sys
from pathlib import Path

from ..params import add_arguments

__all__ = ["register"]


def _cmd_benchmark(args) -> int:
    import shutil

    from ..benchmark import run_benchmark
    from ..estimator import TemplateDescriptor

    if args.clean_cache and args.cache:
        shutil.rmtree(args.cache, ignore_errors=True)
    res = run_benchmark(args.data, args.out, estimator=TemplateDescriptor.from_args(args),
                        cache_dir=None if args.no_cache else args.cache, peers=not args.no_peers, limit=args.limit)
    sys.stdout.write((Path(args.out) / "tables.md").read_text())
    t = res["meta"]["timings"]
    print(f"\nwrote {args.out}/benchmark.json, tables.md, figure2.png, precision_recall.png "
          f"in {t['total_s']:.0f} s", file=sys.stderr)
    return 0


def register(sub) -> None:
    """Add ``benchmark``."""
    p = sub.add_parser("benchmark", help="reproduce the paper's Tables 1-2 and Figure 2, with peers")
    p.add_argument("--data", default=None,
                   help="benchmark folder (meshes + .cla); "
                        "default ../shared/data/watertight or $TEMPLATE_DESCRIPTOR_DATA")
    p.add_argument("--out", default="results", help="output folder (default: results)")
    p.add_argument("--cache", default=".cache/benchmark", help="descriptor cache folder (default: .cache/benchmark)")
    p.add_argument("--no-cache", action="store_true", help="compute everything, cache nothing")
    p.add_argument("--clean-cache", action="store_true", help="empty the cache first (a run from a clean cache)")
    add_arguments(p, only=("tolerance", "samples", "repair", "n_jobs", "verbose"))
    p.add_argument("--no-peers", action="store_true", help="skip Shape-DNA and D2")
    p.add_argument("--limit", type=int, default=None, help="first LIMIT models only (smoke test)")
    p.set_defaults(func=_cmd_benchmark)
