#!/usr/bin/env python
"""Compare far-field benchmark runs with the exact one; writes results/far_field.md.

    template-descriptor benchmark --out results/far-field-1e-4 --tolerance 1e-4 --no-peers --clean-cache \\
        --cache .cache/benchmark-ff-1e-4 --workers 2
    python scripts/compare_far_field.py results/far-field-1e-4 [results/far-field-1e-6 ...]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

STATS = ("NN", "FT", "ST", "DCG", "ADR")


def _seconds(meta: dict) -> float:
    """Seconds spent on descriptors (``descriptors_s``; ``tables_s`` in runs before the single pass)."""
    t = meta["timings"]
    return t.get("descriptors_s", t.get("tables_s", 0.0))


def main(argv: list[str]) -> None:
    exact = json.loads(Path("results/benchmark.json").read_text())
    lines = ["# Far-field mean-value against exact, on the full benchmark", "",
             "Produced by `python scripts/compare_far_field.py " + " ".join(argv) + "` from the `benchmark.json` "
             "files of the runs (each from a clean cache, peers off).", "",
             "| run | tolerance | wall time tables 1–2 (s) | peak memory (MiB) "
             "| max \\|Δ\\| over all Table 1–2 cells (points) | cell |",
             "|---|---:|---:|---:|---:|---|"]
    m = exact["meta"]
    lines.append(f"| results/ (exact) | 0 | {_seconds(m):.0f} | {m['peak_rss_mib']:.0f} | – | – |")
    for d in argv:
        r = json.loads((Path(d) / "benchmark.json").read_text())
        worst, where = 0.0, "–"
        for table in ("table1", "table2"):
            for row, vals in r[table].items():
                for s in STATS:
                    delta = abs(vals[s] - exact[table][row][s])
                    if delta > worst:
                        worst, where = delta, f"{table} {row} {s}"
        rm = r["meta"]
        lines.append(f"| {d} | {rm['tolerance']:g} | {_seconds(rm):.0f} | {rm['peak_rss_mib']:.0f} | "
                     f"{worst:.2f} | {where} |")
    lines.append("")
    Path("results/far_field.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main(sys.argv[1:])
