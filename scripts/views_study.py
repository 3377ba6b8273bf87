#!/usr/bin/env python
"""The view family (issue 34): variants chosen on half of the classes, scored on the other half; final figures.

Writes ``results/views.md`` (and ``--json``)::

    python scripts/views_study.py --watertight ../shared/data/watertight --shapedb ../shared/data/shapedb-dev \\
        --cache /tmp/views-cache --out results/views.md --json results/views.json

1. **Images.** Every model of both collections, loaded and repaired with ``basic`` (the mesh as it is, as the
   family takes it), is put in its frame (:func:`template_descriptor.views.frame`) and imaged along its three
   principal axes (:data:`IMAGE_SETS`): by the compiled z-buffer over its triangles, with or without each vertex
   marking its pixel, or by point splats of 60,000 area-uniform samples (seed 0, the issue's probe); at 32², 64²
   or 128² pixels; the unit ball filling each image (the probe) or each image fitted to the model's projection
   (:func:`template_descriptor.views.fit_zoom`); at 128² pooled to 64² (a pixel covered where any of its four
   sub-pixels is).  The mirror-symmetrised |DFT| of the nine images (:func:`template_descriptor.views.quadrant`)
   is kept for 0 ≤ k_u, k_v ≤ 8.
2. **Variants.** Each image set × the frequencies kept (the square max(k_u, k_v) ≤ 4, 6, 8, the quarter disc
   k_u² + k_v² ≤ 7.5², and the probe's full 17 × 17 grid, whose entries repeat the quadrant's four times off the
   axes) × the distance (L1, L2).  The classes of each collection are split in two halves at random (seed
   ``--seed``, as ``scripts/template_selection.py`` does); on each half the variant of at most 512 values with the
   best mean of (NN + FT) / 2 over the two collections is chosen and scored leave-one-out on the other half.
3. **Final figures** of the library's family (``TemplateDescriptor(families=("views",))``, its constants in
   :mod:`template_descriptor.views`) leave-one-out over each whole collection through the query path
   (``search.Retriever``, ``QueryConfig()``), alone and re-ranked.
4. **Fusion** (``--fusion``): today's default families (six templates; template, Shape-DNA, D2;
   ``repair="auto"``) fused and re-ranked by the query path with and without ``views``.

Everything runs in one process (one model at a time); ``--cache`` keeps the images' spectra and the descriptor
blocks, so that a rerun only recomputes what changed.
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
from template_descriptor.io import load_mesh
from template_descriptor.mapping import sample_surface
from template_descriptor.params import INDEX_DEFAULTS
from template_descriptor.repair import repair
from template_descriptor.retrieval import distance_matrix, retrieval_stats
from template_descriptor.search import QueryConfig, Retriever

STATS = ("NN", "FT", "ST", "DCG")
KMAX = 8
SAMPLES = 60_000
#: name -> (method, resolution, each image fitted to the model's projection, sub-pixels pooled per side)
IMAGE_SETS = {"zbuffer-32": ("zbuffer+vertices", 32, False, 1), "zbuffer-64": ("zbuffer+vertices", 64, False, 1),
              "zbuffer-128": ("zbuffer+vertices", 128, False, 1), "splats-32": ("splats", 32, False, 1),
              "splats-64": ("splats", 64, False, 1), "zbuffer-128 pooled to 64": ("zbuffer+vertices", 64, False, 2),
              "zbuffer-32 fit": ("zbuffer+vertices", 32, True, 1), "zbuffer-64 fit": ("zbuffer+vertices", 64, True, 1),
              "zbuffer-128 fit": ("zbuffer+vertices", 128, True, 1),
              "zbuffer-128 fit pooled to 64": ("zbuffer+vertices", 64, True, 2),
              "zbuffer-64 fit, no vertex marks": ("zbuffer", 64, True, 1),
              "zbuffer-128 fit, no vertex marks": ("zbuffer", 128, True, 1),
              "splats-64 fit": ("splats", 64, True, 1), "splats-32 fit": ("splats", 32, True, 1)}
MAX_VALUES = 512
#: The issue's "done when" for the family alone, leave-one-out (NN, FT): the probe's figures.
TARGETS = {"Watertight": (87.0, 47.0), "shapedb-dev": (90.0, 52.0)}


def _freqs() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    ku, kv = np.meshgrid(np.arange(KMAX + 1), np.arange(KMAX + 1), indexing="ij")
    ku, kv = ku.ravel(), kv.ravel()
    out = {}
    for k in (4, 6, 8):
        keep = (ku <= k) & (kv <= k)
        out[f"square k<={k}"] = (np.stack([ku[keep], kv[keep]], 1), np.ones(keep.sum()))
    f = vw.frequencies(7.5)
    out["disc r=7.5"] = (f, np.ones(len(f)))
    mult = np.where(ku > 0, 2, 1) * np.where(kv > 0, 2, 1)
    out["probe grid 17x17"] = (np.stack([ku, kv], 1), mult.astype(float))
    return out


FREQS = _freqs()


def say(*a) -> None:
    print(time.strftime("%H:%M:%S"), *a, file=sys.stderr, flush=True)


def stats(D: np.ndarray, labels) -> dict:
    s = retrieval_stats(D, labels)
    return {k: round(float(s[k]), 1) for k in STATS}


def class_halves(labels, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Row indices of the two halves of a random split of the classes (as scripts/template_selection.py)."""
    classes = list(dict.fromkeys(labels))
    perm = np.random.default_rng(seed).permutation(len(classes))
    first = {classes[i] for i in perm[: (len(classes) + 1) // 2]}
    lab = np.asarray(labels)
    return np.flatnonzero([c in first for c in lab]), np.flatnonzero([c not in first for c in lab])


def _images(P, F, pts, method: str, res: int, fit: bool, pool: int) -> np.ndarray:
    zoom = vw.fit_zoom(P, F) if fit else None
    if method == "splats":
        return vw.splat(pts, res, zoom)
    imgs = vw.rasterize(P, F, res * pool, zoom, marks=method == "zbuffer+vertices")
    if pool > 1:  # a pixel covered where any of its pool x pool sub-pixels is; the nearest depth among them
        n = imgs.shape[-1] // pool
        imgs = imgs.reshape(3, 3, n, pool, n, pool).max(axis=(3, 5))
    return imgs


def quadrants(name: str, ds: Dataset, cache: Path | None) -> dict:
    """Per model and image set the (3, 3, 9, 9) symmetrised spectra, and the seconds each image set took.

    Cached per image set (``--cache``): a new image set images the models again for it alone.
    """
    files = {k: cache / f"views-q-{name}-{len(ds)}-{k.replace(' ', '_')}.npz" if cache else None for k in IMAGE_SETS}
    todo = [k for k, f in files.items() if f is None or not f.exists()]
    n = len(ds)
    Q = np.zeros((n, len(IMAGE_SETS), 3, 3, KMAX + 1, KMAX + 1), np.float32)
    keep = np.ones(n, bool)
    faces = np.zeros(n, np.int64)
    seconds = {k: 0.0 for k in ("load+repair", "frame", *IMAGE_SETS, "sampling")}
    for j, k in enumerate(IMAGE_SETS):
        if k not in todo:
            z = np.load(files[k], allow_pickle=False)
            Q[:, j], keep = z["Q"], keep & z["keep"]
            faces = z["faces"]
            sec = json.loads(str(z["seconds"]))
            seconds[k] = sec[k]
            for s in ("load+repair", "frame", "sampling"):
                seconds[s] = max(seconds[s], sec.get(s, 0.0))
    if todo:
        fresh = np.zeros(n, bool)
        base = {s: 0.0 for s in ("load+repair", "frame", "sampling")}
        for i, p in enumerate(ds.paths):
            t = time.perf_counter()
            try:
                R, _ = repair(load_mesh(p), "basic")
            except Exception as e:  # noqa: BLE001 - counted and left out
                say(f"{p}: {e}")
                continue
            t1 = time.perf_counter()
            base["load+repair"] += t1 - t
            P = vw.in_frame(R.vertices, R.faces)
            t2 = time.perf_counter()
            base["frame"] += t2 - t1
            pts = None
            if any(IMAGE_SETS[k][0] == "splats" for k in todo):
                pts, _ = sample_surface(P, R.faces, SAMPLES, seed=0)
                base["sampling"] += time.perf_counter() - t2
            for k in todo:
                t = time.perf_counter()
                Q[i, list(IMAGE_SETS).index(k)] = vw.quadrant(_images(P, R.faces, pts, *IMAGE_SETS[k]), KMAX)
                seconds[k] += time.perf_counter() - t
            fresh[i] = True
            faces[i] = R.n_faces
            if (i + 1) % 100 == 0:
                say(f"{name}: {i + 1}/{n} imaged ({', '.join(todo)})")
        keep &= fresh
        for s, v in base.items():
            seconds[s] = v if v > 0 else seconds[s]
        for k in todo:
            if files[k] is not None:
                files[k].parent.mkdir(parents=True, exist_ok=True)
                np.savez(files[k], Q=Q[:, list(IMAGE_SETS).index(k)], keep=fresh, faces=faces,
                         seconds=json.dumps({**seconds, **base}))
    return {"Q": Q, "keep": keep, "seconds": seconds, "faces": faces}


def features(Q: np.ndarray, freq: str, metric: str) -> np.ndarray:
    """(n, width) descriptors of one image set's spectra ``Q`` (n, 3, 3, 9, 9) for a frequency set and metric."""
    f, mult = FREQS[freq]
    S = Q[:, :, :, f[:, 0], f[:, 1]].astype(np.float64).reshape(len(Q), 9, -1)
    n = (S * mult).sum(axis=2, keepdims=True)
    S = np.divide(S, n, out=np.zeros_like(S), where=n > 0)
    w = mult if metric == "cityblock" else np.sqrt(mult)
    return (S * w).reshape(len(Q), -1)


def variants() -> list[tuple[str, str, str]]:
    return [(s, f, m) for s in IMAGE_SETS for f in FREQS for m in ("cityblock", "euclidean")]


def n_values(freq: str) -> int:
    return 9 * len(FREQS[freq][0])


def score_variants(cols: dict, rows_of: dict) -> dict:
    """{variant: {collection: stats}} leave-one-out within the rows ``rows_of[collection]``."""
    out = {}
    for v in variants():
        s, f, m = v
        out[v] = {}
        for name, c in cols.items():
            rows = rows_of[name]
            X = features(c["Q"][rows, list(IMAGE_SETS).index(s)], f, m)
            out[v][name] = stats(distance_matrix(X, metric=m), [c["labels"][i] for i in rows])
    return out


def criterion(scores: dict) -> float:
    return float(np.mean([(s["NN"] + s["FT"]) / 2 for s in scores.values()]))


def loo(blocks: dict, labels, rerank: bool) -> dict:
    r = Retriever(blocks, QueryConfig())
    return stats(r.leave_one_out(rerank=rerank), labels)


def library_figures(name: str, ds: Dataset, cache: str | None, fusion: bool) -> dict:
    """The library's views family, alone and (``fusion``) with today's defaults, leave-one-out."""
    t = time.perf_counter()
    res = TemplateDescriptor(families=("views",), n_jobs=1, verbose=False).describe_batch(list(ds.paths),
                                                                                           cache_dir=cache)
    seconds = time.perf_counter() - t
    labels_of = dict(zip(ds.names, ds.labels))
    out: dict = {"described": len(res.names), "refused": len(res.failures), "seconds": seconds,
                 "width": int(res.family("views").shape[1])}
    V = dict(zip(res.names, res.family("views")))
    names = list(res.names)
    out["views"] = loo({"views": np.array([V[n] for n in names])}, [labels_of[n] for n in names], False)
    out["views+rerank"] = loo({"views": np.array([V[n] for n in names])}, [labels_of[n] for n in names], True)
    if fusion:
        say(f"{name}: default families (cached where described before)")
        d = TemplateDescriptor(**INDEX_DEFAULTS, n_jobs=1, verbose=False).describe_batch(list(ds.paths),
                                                                                         cache_dir=cache)
        common = [n for n in d.names if n in V]
        idx = [d.names.index(n) for n in common]
        labels = [labels_of[n] for n in common]
        base = {f: d.family(f)[idx] for f in ("template", "shape-dna", "d2")}
        both = {**base, "views": np.array([V[n] for n in common])}
        out["fusion_models"] = len(common)
        out["fusion"] = {"today's 3 families": loo(base, labels, False),
                         "today's 3 families, re-ranked (default)": loo(base, labels, True),
                         "3 families + views": loo(both, labels, False),
                         "3 families + views, re-ranked": loo(both, labels, True)}
    return out


def fmt(s: dict) -> str:
    return " / ".join(f"{s[k]:.1f}" for k in STATS)


def markdown(res: dict) -> str:
    cols = res["collections"]
    L = ["# The view family (issue 34): variants, held-out choice, final figures", "",
         f"Written by `{res['command']}` on {res['date']} ({res['cpus']} CPUs, Python {res['python']}, one process, "
         f"{res['seconds']:.0f} s in all).  NN / FT / ST / DCG in percent, leave-one-out.  Models loaded and "
         "repaired with `basic` (the mesh as it is; no remesh), put in their frame (area-weighted centroid and "
         "principal axes of the triangles, farthest point at radius 1), imaged along the three principal axes "
         "(front depth, back depth, silhouette), spectra as in `template_descriptor.views` (front + back, "
         "|front - back|, silhouette; |DFT| summed over the mirror flip; each spectrum L1-normalised).", "",
         f"Class split: the classes of each collection in two halves at random (seed {res['seed']}); every "
         "half-row is leave-one-out within the half.  Criterion: mean over the two collections of (NN + FT) / 2; "
         f"only variants of at most {MAX_VALUES} values are eligible (the probe's grid and the square k <= 8, "
         "729 values, are shown for reference).", ""]
    for half in ("A", "B"):
        L += [f"## Variants on half {half}", "",
              "| images | frequencies | values | distance | " + " | ".join(
                  f"{c} NN / FT / ST / DCG" for c in cols) + " | criterion |",
              "|---|---|---:|---|" + "---|" * len(cols) + "---:|"]
        for row in sorted(res["variants"][half], key=lambda r: -r["criterion"]):
            L.append(f"| {row['images']} | {row['frequencies']} | {row['values']} | "
                     f"{'L1' if row['metric'] == 'cityblock' else 'L2'} | "
                     + " | ".join(fmt(row["scores"][c]) for c in cols) + f" | {row['criterion']:.1f} |")
        L.append("")
    L += ["## Held-out choice", "",
          "| chosen on | variant | scored on | " + " | ".join(f"{c} NN / FT / ST / DCG" for c in cols)
          + " | probe (splats-64, probe grid, L1) on the same half |", "|---|---|---|" + "---|" * (len(cols) + 1)]
    for ch in res["choices"]:
        L.append(f"| half {ch['on']} | {ch['variant']} | half {ch['scored']} | "
                 + " | ".join(fmt(ch["held_out"][c]) for c in cols) + " | "
                 + "; ".join(f"{c} {fmt(ch['probe'][c])}" for c in cols) + " |")
    lc = res["library_constants"]
    verdict = ("none of this table's variants: the second-round recipe (seven views: the principal axes and the "
               "four cube diagonals; the z-buffer at 128² pooled to 64²; |DFT|^0.75, L2-normalised, with ring "
               "sums), chosen after this study; the sections below measure it")
    L += ["", f"Chosen in this study: **{res['final_variant']}** ({res['final_rule']}).  The library's constants "
          f"(`template_descriptor.views`, tag `{lc['tag']}`, {lc['width']} values) compute {verdict}.", "",
          "## The family alone, whole collections (library path)", "",
          "`TemplateDescriptor(families=(\"views\",))` described every model (`repair=\"auto\"`: the family takes "
          "the mesh after `basic`); leave-one-out through `search.Retriever` with `QueryConfig()`.", "",
          "| collection | models (refused) | values | views NN / FT / ST / DCG | views re-ranked | "
          "issue's target, family alone (NN / FT) | met |", "|---|---|---:|---|---|---|---|"]
    for c, r in res["library"].items():
        nn, ft = TARGETS[c]
        met = r["views"]["NN"] >= nn and r["views"]["FT"] >= ft
        L.append(f"| {c} | {r['described']} ({r['refused']}) | {r['width']} | {fmt(r['views'])} | "
                 f"{fmt(r['views+rerank'])} | {nn:g} / {ft:g} | {'yes' if met else 'no'} |")
    L += ["", "Speed: `python benchmarks/bench_views.py` (ms per model for 1k to 1M faces on one core)."]
    if any("fusion" in r for r in res["library"].values()):
        L += ["", "## Fusion with today's default families (today's rule, `QueryConfig()`)", "",
              "Today's defaults: six templates; template, Shape-DNA, D2; `repair=\"auto\"`.", "",
              "| collection | models | row | NN / FT / ST / DCG |", "|---|---:|---|---|"]
        for c, r in res["library"].items():
            for row, s in r.get("fusion", {}).items():
                L.append(f"| {c} | {r['fusion_models']} | {row} | {fmt(s)} |")
    L += ["", "## Imaging time per model (this study, one process)", "",
          "Measured when each image set was first made (the spectra are cached), on a machine shared with other "
          "work (2 CPUs, load about 10), so only the ratios mean much.", "",
          "| collection | median faces | load + basic repair | frame | " + " | ".join(IMAGE_SETS)
          + " | 60k samples |", "|---|---:|" + "---:|" * (3 + len(IMAGE_SETS))]
    for c, r in res["timing"].items():
        n = r["models"]
        L.append(f"| {c} | {r['median_faces']} | " + " | ".join(
            f"{1000 * r['seconds'][k] / n:.1f} ms" for k in ("load+repair", "frame", *IMAGE_SETS, "sampling")) + " |")
    L.append("")
    L.append("Image-set times include the spectra (nine 2-D FFTs); the splats' times exclude the sampling, "
             "shown in the last column.")
    return "\n".join(L) + "\n"


def library_variant() -> tuple[str, str, str] | None:
    """The study's name of the variant that :mod:`template_descriptor.views`'s constants compute, if it has one:
    none since the second-round recipe (seven views, the pooled z-buffer, compressed spectra), which lies outside
    this study's variants."""
    return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--watertight", required=True, help="the Watertight folder (off/ and its .cla)")
    ap.add_argument("--shapedb", required=True, help="the shapedb-dev folder (obj/ and its .cla)")
    ap.add_argument("--cache", default=None, help="folder for the spectra and descriptor blocks (default: none)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fusion", action="store_true", help="also fuse with today's default families")
    ap.add_argument("--out", default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    cache = Path(args.cache) if args.cache else None
    cols, timing = {}, {}
    for name, folder in (("Watertight", args.watertight), ("shapedb-dev", args.shapedb)):
        ds = Dataset.from_folder(folder)
        q = quadrants(name, ds, cache)
        keep = np.flatnonzero(q["keep"])
        labels = [ds.labels[i] for i in keep]
        cols[name] = {"Q": q["Q"][keep], "labels": labels, "ds": ds}
        timing[name] = {"models": len(keep), "seconds": q["seconds"],
                        "median_faces": int(np.median(q["faces"][keep]))}
        say(f"{name}: {len(keep)} of {len(ds)} models imaged")
    halves = {name: class_halves(c["labels"], args.seed) for name, c in cols.items()}
    scored = {h: score_variants(cols, {n: halves[n][i] for n in cols}) for i, h in enumerate("AB")}
    table = {h: [{"images": v[0], "frequencies": v[1], "metric": v[2], "values": n_values(v[1]), "scores": s,
                  "criterion": round(criterion(s), 2)} for v, s in scored[h].items()] for h in "AB"}
    eligible = [v for v in variants() if n_values(v[1]) <= MAX_VALUES]
    probe = ("splats-64", "probe grid 17x17", "cityblock")
    choices = []
    for on, other in (("A", "B"), ("B", "A")):
        best = max(eligible, key=lambda v: criterion(scored[on][v]))
        choices.append({"on": on, "scored": other, "variant": ", ".join(best), "key": best,
                        "held_out": scored[other][best], "probe": scored[other][probe]})
    both = max(eligible, key=lambda v: criterion(scored["A"][v]) + criterion(scored["B"][v]))
    agree = choices[0]["key"] == choices[1]["key"]
    rule = "chosen on both halves alike" if agree else (
        "the halves chose differently; the best sum of the criterion over both halves")
    res = {"command": "python scripts/views_study.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "date": datetime.now().strftime("%Y-%m-%d %H:%M"), "cpus": __import__("os").cpu_count(),
           "python": platform.python_version(), "seed": args.seed, "collections": list(cols),
           "variants": table, "choices": [{k: v for k, v in c.items() if k != "key"} for c in choices],
           "final_variant": ", ".join(both), "final_rule": rule, "timing": timing}
    say(f"choices: {[c['variant'] for c in choices]}; final {both}")
    lib_cache = str(cache) if cache else None
    res["library"] = {name: library_figures(name, c["ds"], lib_cache, args.fusion) for name, c in cols.items()}
    lib = library_variant()
    res["library_constants"] = {"tag": vw.tag(), "width": vw.width(), "variant": ", ".join(lib) if lib else None,
                                "is_the_choice": lib == both}
    res["seconds"] = time.perf_counter() - t0
    text = markdown(res)
    if args.out:
        Path(args.out).write_text(text)
    else:
        print(text)
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
