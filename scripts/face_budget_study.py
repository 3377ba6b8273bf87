"""The face budget against retrieval: Watertight models made big (subdivided) and decimated back to a budget, then
described and placed in the 400-model default index.

Run from the repository root::

    python scripts/face_budget_study.py --index /tmp/idx400 --out results/large_meshes.md

For one model per class (``--per-class``, the first listed), and each budget B (``--budget``): the model is
midpoint-subdivided until it has at least 2·B faces, described by the index (whose face budget then decimates
it to B; :mod:`template_descriptor.budget`) and its descriptor queried against the index without re-ranking.
Reported per budget: the fused distance of the big copy to its own original, as a fraction of the original's
distance to its nearest other model (below 1: the copy is nearer to its original than any other model is), the
rank of the original among the copy's hits, and whether the copy's first hit other than its original has the
class of the original's own nearest neighbour.  The study writes its section of ``--out`` (between markers),
leaving the benchmark's section (benchmarks/bench_large_mesh.py) as it is.
"""

from __future__ import annotations

import argparse
import re
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "watertight"
MARK = "face_budget_study"


def write_section(path: Path, name: str, text: str) -> None:
    """Replace (or append) the section between ``<!-- name -->`` and ``<!-- /name -->`` of a markdown file."""
    block = f"<!-- {name} -->\n{text.rstrip()}\n<!-- /{name} -->\n"
    old = path.read_text() if path.exists() else ""
    pat = re.compile(rf"<!-- {re.escape(name)} -->.*?<!-- /{re.escape(name)} -->\n", re.S)
    path.write_text(pat.sub(lambda _: block, old) if pat.search(old) else (old + ("\n" if old else "") + block))


def main() -> None:
    from template_descriptor import budget as budget_mod
    from template_descriptor.datasets import ClassFile
    from template_descriptor.index import ShapeIndex
    from template_descriptor.io import load_mesh
    from template_descriptor.mesh import Mesh, subdivide_midpoints

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(DATA), help="the Watertight folder (off/, watertight.cla)")
    ap.add_argument("--index", required=True, help="the default index of the Watertight models (index build)")
    ap.add_argument("--budget", type=float, action="append", help="face budgets (default: 1e5, 2e4, 5e3)")
    ap.add_argument("--per-class", type=int, default=1, help="models per class")
    ap.add_argument("--out", help="markdown file to write the section into")
    args = ap.parse_args()
    budgets = [int(b) for b in (args.budget or [1e5, 2e4, 5e3])]
    data = Path(args.data)
    cla = ClassFile.read(data / "watertight.cla")
    label = cla.labels
    ids = [m for ms in cla.classes.values() for m in list(ms)[:args.per_class]]
    idx = ShapeIndex.load(args.index)
    row = {n: i for i, n in enumerate(idx.names)}
    t0 = time.perf_counter()
    per_budget: dict[int, list[tuple[float, int, bool]]] = {b: [] for b in budgets}
    for mid in ids:
        M = load_mesh(data / "off" / f"{mid}.off")
        own = idx.query(idx.descriptors[row[M.name]], k=2, rerank=False)
        nn = next(h for h in own if h.name != M.name)
        for b in budgets:
            V, F = M.vertices, M.faces
            while F.shape[0] < 2 * b:
                V, F = subdivide_midpoints(V, F)
            saved = budget_mod.FACE_BUDGET
            budget_mod.FACE_BUDGET = b
            try:
                D = idx.describe(Mesh(V, F, f"{mid}_big"))
            finally:
                budget_mod.FACE_BUDGET = saved
            hits = idx.query(D, k=len(idx), rerank=False)
            names = [h.name for h in hits]
            rank = names.index(M.name) + 1
            d_own = hits[rank - 1].distance
            other = next(h for h in hits if h.name != M.name)
            per_budget[b].append((d_own / nn.distance, rank, label[other.name] == label[nn.name]))
        print(mid, {b: per_budget[b][-1] for b in budgets}, flush=True)
    lines = [
        "## The face budget against retrieval",
        "",
        f"Written by `python scripts/face_budget_study.py --index IDX"
        f"{''.join(f' --budget {b:g}' for b in budgets)}{' --out ' + args.out if args.out else ''}` "
        f"({len(ids)} Watertight models, {args.per_class} per class; {time.perf_counter() - t0:.0f} s), IDX the "
        "400-model default index (`template-descriptor index build .../watertight/off`).",
        "Each model midpoint-subdivided to at least twice the budget B, described by the index (the face budget",
        "decimates it to B faces), its descriptor queried against the index (fused distance, no re-ranking).",
        "*ratio*: fused distance of the big copy to its own original over the original's distance to its nearest",
        "other model (below 1: nearer to its original than any other model is); *rank*: the original's rank among",
        "the copy's hits; *same NN class*: the copy's first hit other than its original has the class of the",
        "original's nearest neighbour.",
        "",
        "| budget B | median ratio | max ratio | original ranked 1st | same NN class |",
        "|---:|---:|---:|---:|---:|",
    ]
    for b in budgets:
        r = np.array([x[0] for x in per_budget[b]])
        first = sum(x[1] == 1 for x in per_budget[b])
        same = sum(x[2] for x in per_budget[b])
        lines.append(f"| {b:,} | {np.median(r):.2f} | {r.max():.2f} | {first}/{len(r)} | {same}/{len(r)} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        write_section(Path(args.out), MARK, text)


if __name__ == "__main__":
    main()
