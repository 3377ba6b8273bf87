#!/usr/bin/env python
"""Compare benchmark runs with a reference run (exact mean-value), cell by cell.

    template-descriptor benchmark --out results/exact --tolerance 0 --clean-cache --cache .cache/benchmark-exact
    python scripts/compare_benchmarks.py --reference results/exact results/ --out results/default_vs_exact.md

For each run: its tolerance, its wall times, and the largest |Δ| (percentage points) against the
reference over every statistic the two share in Table 1, Table 2 (and the combination without one
template), the peers and Table 3, with the cell where it occurs.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

TABLES = ("table1", "table2", "leave_one_template_out", "peers")


def _cells(result: dict) -> dict[str, float]:
    """Every statistic of a ``benchmark.json`` by a readable key."""
    out = {}
    for table in TABLES:
        for row, vals in result.get(table, {}).items():
            for stat, v in vals.items():
                out[f"{table} / {row} / {stat}"] = v
    for row, vals in result.get("table3", {}).get("rows", {}).items():
        for stat, v in vals.items():
            out[f"table3 / {row} / {stat}"] = v
    return out


def _seconds(meta: dict) -> float:
    """Seconds spent on descriptors (``descriptors_s``; ``tables_s`` + ``peers_s`` in runs before the single pass)."""
    t = meta["timings"]
    return t.get("descriptors_s", t.get("tables_s", 0.0) + t.get("peers_s", 0.0))


def compare(reference: Path, runs: list[Path]) -> str:
    ref = json.loads((reference / "benchmark.json").read_text())
    ref_cells = _cells(ref)
    lines = ["# Benchmark runs against the exact one", "",
             f"Written by `python scripts/compare_benchmarks.py --reference {reference} "
             + " ".join(map(str, runs)) + " --out FILE` from the runs' `benchmark.json` files.", "",
             "| run | tolerance | models | descriptors (s) | total (s) | cells compared | max \\|Δ\\| (points) "
             "| cell |",
             "|---|---:|---:|---:|---:|---:|---:|---|"]
    m = ref["meta"]
    lines.append(f"| {reference} (reference) | {m['tolerance']:g} | {m['models']} | {_seconds(m):.0f} | "
                 f"{m['timings']['total_s']:.0f} | – | – | – |")
    for d in runs:
        r = json.loads((d / "benchmark.json").read_text())
        cells = _cells(r)
        common = [k for k in cells if isinstance(cells[k], (int, float)) and isinstance(ref_cells.get(k), (int, float))]
        worst, where = max(((abs(cells[k] - ref_cells[k]), k) for k in common), default=(0.0, "–"))
        rm = r["meta"]
        lines.append(f"| {d} | {rm['tolerance']:g} | {rm['models']} | {_seconds(rm):.0f} | "
                     f"{rm['timings']['total_s']:.0f} | {len(common)} | {worst:.3f} | {where} |")
    lines.append("")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", required=True, type=Path, help="folder of the reference run's benchmark.json")
    ap.add_argument("runs", nargs="+", type=Path, help="folders of the runs to compare")
    ap.add_argument("--out", type=Path, help="write the Markdown table here")
    args = ap.parse_args()
    text = compare(args.reference, args.runs)
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
