#!/usr/bin/env python
"""Point-cloud queries against a collection's default mesh index (issue 36): scans made from every model.

::

    python scripts/point_queries.py watertight=../shared/data/watertight shapedb-dev=../shared/data/shapedb-dev \\
        --cache /tmp/cache-pts --out results/point_queries.md --json results/point_queries.json

1. **The index.** Every model described with the index defaults (:data:`~template_descriptor.params.INDEX_DEFAULTS`:
   six templates; template, Shape-DNA, D2, views; ``repair="auto"``), as ``index build`` does; the query path
   is :class:`~template_descriptor.search.Retriever` with ``QueryConfig()`` (fixed family weights, coherence
   prior, diffusion re-ranking), the path of ``query -i``.
2. **The scans.** From each model, loaded as it is (``load_mesh``, ``basic`` repair), ``--points`` area-uniform
   surface samples (seed: the model's row), rotated by a uniformly random rotation (seeded likewise), with
   isotropic Gaussian noise of ``--noise`` × the diagonal of the model's bounding box.  ``--one-sided``: only
   the samples that a camera at the end of a random direction (seeded likewise) sees, the points whose nearest
   surface is in front along the view (an orthographic z-buffer of the triangles, the point kept where it is
   within 1 % of the diagonal of the depth seen at its pixel), before the rotation and the noise.
3. **The query blocks** are the production's (``family_blocks`` of the index's estimator, ``compute_points``):
   D2 from point pairs, the views from point splats; the template family (and Shape-DNA, unless
   ``--shape-dna-points``) missing, and the query fused over the families both sides have, queried as a scan
   (``Retriever.query(..., points=True)``, as ``query -i`` does a point cloud).  It is compared with each
   model's cloud blocks, as the default index holds them (``ShapeIndex.add_clouds``: the point families' blocks
   of ``index.CLOUD_POINTS`` area-uniform samples of the model, one seed for every model; ranked by the index's
   weights over these families, its nearest by :data:`retrieval.POINT_FAMILY_WEIGHTS` first, re-ranked on the
   collection's graph), or, for comparison, with the meshes' blocks (an index built with ``--no-clouds``:
   weights :data:`retrieval.POINT_FAMILY_WEIGHTS`, its nearest model first).  ``--partial`` adds
   the one-sided rule: each model's views blocks of its simulated scans from :data:`views.SCAN_DIRECTIONS`
   directions (:func:`views.scan_blocks`), the models ranked by the nearest of them to the query's views block
   (:func:`views.partial_distances`).
   ``--shape-dna-points`` also computes Shape-DNA from robust-laplacian's point-cloud Laplacian
   (:func:`~template_descriptor.peers.shape_dna_points`) and reports its eigenvalue error against the mesh's
   Shape-DNA block.
``--sweep`` runs the settings of :data:`SWEEP` (densities 10³–10⁵ points, noise 0–1 %) into one table.

4. **The figures.** *Own first*: the scan's own model ranked first; *class first*: the first model other than
   its own is of its class (the own model dropped from the ranking, as the mesh leave-one-out drops the query);
   beside them the mesh queries' leave-one-out NN on the same index.  Rows: each query-family choice.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from datetime import datetime
from pathlib import Path

import numpy as np

from template_descriptor import TemplateDescriptor
from template_descriptor import views as vw
from template_descriptor.datasets import Dataset
from template_descriptor.descriptor import family_blocks
from template_descriptor.io import load_mesh
from template_descriptor.mapping import sample_surface
from template_descriptor.params import INDEX_DEFAULTS
from template_descriptor.peers import shape_dna_points
from template_descriptor.repair import remeshed_shares, repair
from template_descriptor.retrieval import fusion, retrieval_stats
from template_descriptor.search import FusionState, QueryConfig, Retriever

FAMILIES = tuple(INDEX_DEFAULTS["families"])
#: Query-family choices: the families the scan brings (the others missing in the query), whether it is queried as
#: a scan (``points``: nearest by retrieval.POINT_FAMILY_WEIGHTS first) or as a mesh would be, and what it is
#: compared with: the models' clouds (``ShapeIndex.clouds``, the default index) or the meshes' blocks (an index
#: built with ``--no-clouds``).
CHOICES = {"views": (("views",), True, "clouds"), "d2": (("d2",), True, "clouds"),
           "views, against the meshes": (("views",), True, "meshes"),
           "d2, against the meshes": (("d2",), True, "meshes"),
           "views+d2 against the meshes (an index built with --no-clouds)": (("views", "d2"), True, "meshes"),
           "views+d2 against the models' clouds (the default)": (("views", "d2"), True, "clouds")}
#: The study of retrieval.POINT_NEAREST_WEIGHTS: the default, its first hit found with other views : D2 weights.
NEAREST_GRID = {"the default, its first hit by views 0.5 : D2 0.5": {"views": 0.5, "d2": 0.5},
                "the default, its first hit by views 0 : D2 1": {"views": 0.0, "d2": 1.0}}
CHOICES_SDNA = {"shape-dna (points), against the meshes": (("shape-dna",), True, "meshes"),
                "views+d2+shape-dna (points), against the meshes": (("views", "d2", "shape-dna"), True, "meshes")}


def say(*a) -> None:
    print(*a, file=sys.stderr, flush=True)


def load(folder: str, cache: str | None, workers: int):
    ds = Dataset.from_folder(folder)
    est = TemplateDescriptor(**INDEX_DEFAULTS, n_jobs=workers, verbose=False)
    res = est.describe_batch(list(ds.paths), cache_dir=cache)
    keep = [ds.names.index(n) for n in res.names]
    return (est, {f: res.family(f) for f in FAMILIES}, [ds.labels[i] for i in keep], [ds.paths[i] for i in keep],
            res.repairs)


def model_clouds(name: str, est, paths, cache: str | None, workers: int) -> dict:
    """Each model's cloud blocks, as ``index build`` makes them (``ShapeIndex.add_clouds``), cached."""
    import hashlib

    from template_descriptor.index import _cloud_tag, _model_clouds

    blocks = [b for b in family_blocks(est) if getattr(b, "takes_points", False)]
    recipe = hashlib.sha256(f"{_cloud_tag()}:{est.identity()}".encode()).hexdigest()[:12]
    f = Path(cache) / f"clouds-{name}-{recipe}.npy" if cache else None
    if f is not None and f.exists():
        C = np.load(f)
    else:
        t = time.time()
        C = _model_clouds(paths, blocks, n_jobs=workers)
        say(f"{name}: clouds of {len(paths)} models ({time.time() - t:.0f} s)")
        if f is not None:
            np.save(f, C)
    out, at = {}, 0
    for b in blocks:
        out[b.family] = C[:, at:at + b.width]
        at += b.width
    return out


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation (QR of a Gaussian matrix, signs fixed, det +1)."""
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    if np.linalg.det(Q) < 0:
        Q[:, 0] = -Q[:, 0]
    return Q


def scan(path, row: int, n_points: int, noise: float, one_sided: bool) -> np.ndarray:
    R, _ = repair(load_mesh(path), "basic")
    V, F = R.vertices, R.faces
    rng = np.random.default_rng(row)
    P, _ = sample_surface(V, F, n_points * (4 if one_sided else 1), seed=row)
    if one_sided:
        P = P[vw.visible(V, F, P, rng.normal(size=3))][:n_points]
    P = P @ random_rotation(rng).T
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    return P + rng.normal(scale=noise * diag, size=P.shape)


def partial_blocks(name: str, paths, cache: str | None) -> np.ndarray:
    """Each model's views blocks of its simulated one-sided scans (:func:`views.scan_blocks`), cached."""
    import hashlib

    recipe = hashlib.sha256(f"{vw.tag()}:{vw.SCAN_DIRECTIONS}:{vw.SCAN_SAMPLES}".encode()).hexdigest()[:12]
    f = Path(cache) / f"partial-{name}-{recipe}.npy" if cache else None
    if f is not None and f.exists():
        return np.load(f)
    t = time.time()
    out = []
    for path in paths:
        R, _ = repair(load_mesh(path), "basic")
        out.append(vw.scan_blocks(R.vertices, R.faces).astype(np.float32))
    out = np.stack(out)
    say(f"{name}: simulated scans of {len(paths)} models ({time.time() - t:.0f} s)")
    if f is not None:
        np.save(f, out)
    return out


#: Two models are copies of one mesh (filed twice) where their views and D2 blocks are this close (L1; the
#: nearest other model is typically at 1 to 3 in views).
DUPLICATE_VIEWS, DUPLICATE_D2 = 0.01, 0.05


def duplicates(blocks: dict) -> list[set]:
    """Each model's copies in the collection (:data:`DUPLICATE_VIEWS`, :data:`DUPLICATE_D2`)."""
    from scipy.spatial.distance import cdist

    Dv = cdist(blocks["views"], blocks["views"], "cityblock")
    Dd = cdist(blocks["d2"], blocks["d2"], "cityblock")
    close = (Dv < DUPLICATE_VIEWS) & (Dd < DUPLICATE_D2)
    np.fill_diagonal(close, False)
    return [set(np.flatnonzero(r).tolist()) for r in close]


def study(name: str, folder: str, args) -> dict:
    t0 = time.time()
    est, blocks, labels, paths, repairs = load(folder, args.cache, args.workers)
    say(f"{name}: {len(labels)} models described ({time.time() - t0:.0f} s)")
    state = FusionState.fit(blocks, remeshed=remeshed_shares(repairs, FAMILIES))  # as an index of them has it
    R = Retriever(blocks, QueryConfig(), state=state)
    Rc = Retriever(blocks, QueryConfig(), state=state, graph=R.ensure_graph())
    Rc.set_clouds(model_clouds(name, est, paths, args.cache, args.workers))
    mesh = retrieval_stats(R.leave_one_out(rerank=True), labels)
    say(f"{name}: mesh leave-one-out NN {mesh['NN']:.1f} FT {mesh['FT']:.1f}")
    point_blocks = {b.family: b for b in family_blocks(est) if getattr(b, "takes_points", False)}
    choices = dict(CHOICES, **(CHOICES_SDNA if args.shape_dna_points else {}))
    if getattr(args, "sweeping", False):  # the sweep: the families alone and the two defaults
        choices = {c: v for c, v in choices.items() if ", against the meshes" not in c}
    else:
        choices.update({c: (("views", "d2"), True, "clouds", w) for c, w in NEAREST_GRID.items()})
    scans = partial_blocks(name, paths, args.cache) if args.partial else None
    if scans is not None:
        choices["views, partial (nearest of the simulated scans)"] = (("partial",), True, "scans")
    twins = duplicates(blocks)
    hits = {c: {"own": 0, "own_or_twin": 0, "class": 0} for c in choices}
    err, n_pts, times, dump = [], [], [], []
    lab = np.array(labels)
    for row, path in enumerate(paths):
        P = scan(path, row, args.points, args.noise, args.one_sided)
        n_pts.append(len(P))
        t = time.perf_counter()
        q = {f: np.asarray(b.compute_points(P), np.float64)[None, :] for f, b in point_blocks.items()}
        if args.shape_dna_points:
            q["shape-dna"] = shape_dna_points(P, n=blocks["shape-dna"].shape[1])[None, :]
            ref = blocks["shape-dna"][row]
            if np.isfinite(ref).all():
                err.append(float(np.median(np.abs(q["shape-dna"][0] / ref - 1))))
        times.append(time.perf_counter() - t)
        dump.append(q)
        for c, (fams, as_scan, against, *nearest) in choices.items():
            if fams == ("partial",):
                order = np.argsort(vw.partial_distances(q["views"][0], scans), kind="stable")[:10]
            else:
                Q = {f: (q[f] if f in fams else np.full((1, X.shape[1]), np.nan)) for f, X in blocks.items()}
                saved = fusion.POINT_NEAREST_WEIGHTS
                fusion.POINT_NEAREST_WEIGHTS = nearest[0] if nearest else saved  # the study of the constant
                try:
                    order = (Rc if against == "clouds" else R).query(Q, min(len(labels), 10),
                                                                     points=np.array([as_scan]))[0].indices
                finally:
                    fusion.POINT_NEAREST_WEIGHTS = saved
            hits[c]["own"] += int(order[0] == row)
            hits[c]["own_or_twin"] += int(order[0] == row or order[0] in twins[row])
            other = order[order != row]
            hits[c]["class"] += int(other.size > 0 and lab[other[0]] == lab[row])
        if (row + 1) % 50 == 0:
            say(f"  {name}: {row + 1}/{len(paths)} scans; " + ", ".join(
                f"{c} {100 * h['own'] / (row + 1):.1f}/{100 * h['class'] / (row + 1):.1f}" for c, h in hits.items()))
    n = len(paths)
    if args.dump:
        np.savez(Path(args.dump) / f"queries-{name}.npz", labels=lab,
                 **{f: np.vstack([d[f] for d in dump]) for f in dump[0]})
    out = {"models": n, "mesh_NN": float(mesh["NN"]), "mesh_FT": float(mesh["FT"]),
           "points_median": float(np.median(n_pts)), "seconds_per_query_blocks": float(np.median(times)),
           "duplicated": int(sum(1 for t in twins if t)),
           "own_first_cap": float(100 * np.mean([1 / (1 + len(t)) for t in twins])),
           "rows": {c: {"own_first": 100 * h["own"] / n, "own_or_duplicate_first": 100 * h["own_or_twin"] / n,
                        "class_first": 100 * h["class"] / n} for c, h in hits.items()}}
    if err:
        out["shape_dna_points_median_rel_error"] = float(np.median(err))
        out["shape_dna_points_rel_error_quartiles"] = [float(np.percentile(err, 25)), float(np.percentile(err, 75))]
    out["seconds"] = time.time() - t0
    return out


def markdown(res: dict, args, command: str) -> str:
    kind = "one-sided scans" if args.one_sided else "full point clouds"
    lines = [f"# Point-cloud queries against the default mesh index: {kind}", "",
             f"Written by `{command}` on {datetime.now():%Y-%m-%d %H:%M} ({platform.python_version()}, "
             f"one process).  {args.points} points a scan (median kept: see the table), noise σ = "
             f"{100 * args.noise:g} % of the bounding-box diagonal, random rotation; how the scans and queries "
             "are made: the docstring of `scripts/point_queries.py`.", "",
             "*Own model first*: the scan's own file ranked first; *or a copy*: its file or a copy of it in the "
             "collection (a model whose views and D2 blocks are within "
             f"{DUPLICATE_VIEWS:g} and {DUPLICATE_D2:g} of its own, L1: the same mesh filed twice; the collection's "
             "models that have one are counted in the table).", "",
             "| collection | models (with a copy) | mesh queries, leave-one-out NN / FT | query | own model first | "
             "own model or a copy first | class first (own model dropped) |", "|---|---|---|---|---:|---:|---:|"]
    for name, r in res.items():
        for c, v in r["rows"].items():
            lines.append(f"| {name} | {r['models']} ({r['duplicated']}) | {r['mesh_NN']:.1f} / {r['mesh_FT']:.1f} "
                         f"| {c} | {v['own_first']:.1f} | {v['own_or_duplicate_first']:.1f} | "
                         f"{v['class_first']:.1f} |")
    lines += ["", "Own model first is bounded by the copies: a scan of a model filed twice is as near the copy's "
              "cloud as its own, so at best every such scan finds its own file half the time (with k copies, "
              "1 / (k + 1) of the time): "
              + "; ".join(f"{name} at most {r['own_first_cap']:.1f} %" for name, r in res.items()
                          if "own_first_cap" in r) + "."]
    lines += ["", "| collection | points a scan (median) | query blocks, s (median) | Shape-DNA of points: median "
              "relative eigenvalue error (quartiles) | run, s |", "|---|---:|---:|---|---:|"]
    for name, r in res.items():
        e = (f"{r['shape_dna_points_median_rel_error']:.3f} ({r['shape_dna_points_rel_error_quartiles'][0]:.3f}"
             f" – {r['shape_dna_points_rel_error_quartiles'][1]:.3f})"
             if "shape_dna_points_median_rel_error" in r else "–")
        lines.append(f"| {name} | {r['points_median']:.0f} | {r['seconds_per_query_blocks']:.3f} | {e} | "
                     f"{r['seconds']:.0f} |")
    return "\n".join(lines) + "\n"


#: ``--sweep``: (points, noise) settings, each a row per collection.
SWEEP = ((1_000, 0.005), (10_000, 0.005), (100_000, 0.005), (10_000, 0.0), (10_000, 0.01))


def sweep_markdown(res: dict, args, command: str) -> str:
    kind = "one-sided scans" if args.one_sided else "full point clouds"
    lines = [f"# Point-cloud queries against the default mesh index: {kind} by density and noise", "",
             f"Written by `{command}` on {datetime.now():%Y-%m-%d %H:%M} ({platform.python_version()}, one process). "
             "Scans and queries as in results/point_queries.md (`scripts/point_queries.py`'s docstring); noise σ in "
             "percent of the bounding-box diagonal.  Each cell: own model first / own model or a copy first / class "
             "first (own model dropped).", "",
             "| collection | points | noise % | " + " | ".join(c for c in CHOICES if ", against the meshes" not in c)
             + " |", "|---|---:|---:|" + "---|" * sum(", against the meshes" not in c for c in CHOICES)]
    for name, rows in res.items():
        for r in rows:
            cells = []
            for c in CHOICES:
                if ", against the meshes" in c:
                    continue
                v = r["rows"][c]
                cells.append(f"{v['own_first']:.1f} / {v['own_or_duplicate_first']:.1f} / {v['class_first']:.1f}")
            lines.append(f"| {name} | {r['points']} | {100 * r['noise']:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collections", nargs="+", help="NAME=FOLDER (a folder of models with one .cla)")
    ap.add_argument("--cache", default=None)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--points", type=int, default=10_000)
    ap.add_argument("--noise", type=float, default=0.005)
    ap.add_argument("--one-sided", action="store_true")
    ap.add_argument("--shape-dna-points", action="store_true")
    ap.add_argument("--partial", action="store_true", help="also rank by the nearest simulated one-sided scan")
    ap.add_argument("--dump", default=None, help="folder: each collection's query blocks as queries-NAME.npz")
    ap.add_argument("--out", default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument("--sweep", action="store_true", help="every (points, noise) of SWEEP, the families alone and "
                    "the default, one table")
    args = ap.parse_args(argv)
    res = {}
    command = "python scripts/point_queries.py " + " ".join(sys.argv[1:] if argv is None else argv)
    for spec in args.collections:
        name, _, folder = spec.partition("=")
        if args.sweep:
            res[name] = []
            for n_points, noise in SWEEP:
                a = argparse.Namespace(**{**vars(args), "points": n_points, "noise": noise, "sweeping": True,
                                          "shape_dna_points": False, "partial": False, "dump": None})
                res[name].append({"points": n_points, "noise": noise, **study(name, folder, a)})
        else:
            res[name] = study(name, folder, args)
    md = sweep_markdown(res, args, command) if args.sweep else markdown(res, args, command)
    print(md)
    if args.out:
        Path(args.out).write_text(md)
    if args.json:
        Path(args.json).write_text(json.dumps({"command": command, "results": res}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
