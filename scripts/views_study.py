#!/usr/bin/env python
"""The view family (issue 34): variants chosen on half of the classes, scored on the other half; final figures.

Writes ``results/views.md`` (and ``--json``)::

    python scripts/views_study.py --watertight ../shared/data/watertight --shapedb ../shared/data/shapedb-dev \\
        --cache /tmp/cache-pts --fusion --out results/views.md --json results/views.json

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
3. **Second round** (:func:`second_round`): the library's recipe as one member of a grid of 336 variants (extra
   views none / the 4 cube diagonals / the 10 dodecahedron directions of the light field descriptor, their
   weight, the magnitude power, L1 or L2 per-spectrum normalisation, the axis frequencies and their ring tail's
   weight, the distance) over one cached image set per model (:func:`round2_quadrant`), chosen on each half and
   scored on the other by the same protocol; the library's combination is checked against
   ``views.spectra(views.view_images(V, F))`` (:func:`library_check`); a rotation search over the frame's axis
   permutations at comparison time is measured for the library's and the chosen variants (:func:`rotation_search`).
4. **Final figures** of the library's family (``TemplateDescriptor(families=("views",))``, its constants in
   :mod:`template_descriptor.views`) leave-one-out over each whole collection through the query path
   (``search.Retriever``, ``QueryConfig()``), alone and re-ranked.
5. **Fusion** (``--fusion``): today's default families (six templates; template, Shape-DNA, D2;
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
from template_descriptor.retrieval import METRICS, distance_matrix, retrieval_stats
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


# ------------------------------------------------------------------ second round: the library's recipe in a grid

#: Round 2: DFT frequencies kept (0 ≤ k_u, k_v ≤ KMAX2) and the ring sums' range, as the library keeps them.
KMAX2 = vw.KMAX
#: The dodecahedron's 20 vertices up to their antipodes, the light field descriptor's 10 view directions (in the
#: frame): the four cube diagonals (the library's :data:`template_descriptor.views.DIAGONALS`) and six more.
_PHI = (1 + 5 ** 0.5) / 2
DODECA_MORE = ((0, 1 / _PHI, _PHI), (0, 1 / _PHI, -_PHI), (1 / _PHI, _PHI, 0), (1 / _PHI, -_PHI, 0),
               (_PHI, 0, 1 / _PHI), (_PHI, 0, -1 / _PHI))
#: Round-2 image set: the three principal axes (sum, |difference|, silhouette), then the silhouettes of the cube
#: diagonals and of the other six dodecahedron directions.
N_AXIS_SPECTRA = vw.AXIS_VIEWS * 3
EXTRA_VIEWS = {"none": 0, "diag4": len(vw.DIAGONALS), "dodeca10": len(vw.DIAGONALS) + len(DODECA_MORE)}
POWERS = (1.0, 0.75, 0.5)
NORMS = ("L1", "L2")
#: axis frequencies: name -> (disc radius, ring tail from, or None)
AXIS_FREQS = {f"disc {vw.FREQUENCY_RADIUS:g} + rings {vw.RING_MIN}-{KMAX2}": (vw.FREQUENCY_RADIUS, vw.RING_MIN),
              f"disc {vw.FREQUENCY_RADIUS:g}": (vw.FREQUENCY_RADIUS, None), "disc 7.5": (7.5, None)}
RING_WEIGHTS = (0.5, 1.0)
EXTRA_WEIGHTS = (1.0, 1.5, 2.0)
METRIC_NAMES = {"cityblock": "L1", "euclidean": "L2"}
#: Models per collection whose round-2 block (the library's combination) is checked against the library's own.
CHECK_MODELS = 3


def dodeca_matrices() -> np.ndarray:
    """The view frames of the six dodecahedron directions that are not cube diagonals (silhouettes only, compared
    by ring sums, so their in-plane frames do not matter)."""
    return np.stack([vw._plane_frame(d) for d in DODECA_MORE])


def round2_matrices() -> np.ndarray:
    """(13, 3, 3): the library's seven views, then :func:`dodeca_matrices`."""
    return np.concatenate([vw.view_matrices(True), dodeca_matrices()])


def round2_quadrant(P: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(19, KMAX2 + 1, KMAX2 + 1) unpowered mirror-symmetrised |DFT| of one model in its frame: the nine axis
    spectra (the library's order), then the silhouettes of the four diagonals and the six other dodecahedron
    directions; each view fitted, z-buffered at 128² and pooled to 64² as the library does."""
    M = round2_matrices()
    imgs = vw.pool(vw.zbuffer(P, F, M, vw.fit_zoom(P, F, M), vw.SUPERSAMPLE * vw.RESOLUTION))
    ax = imgs[:vw.AXIS_VIEWS]
    front, back, sil = ax[:, 0], ax[:, 1], ax[:, 2]
    stack = np.concatenate([np.stack([front + back, np.abs(front - back), sil], axis=1).reshape(-1, *sil.shape[1:]),
                            imgs[vw.AXIS_VIEWS:, 2]])
    return vw._quadrant(stack, KMAX2)


def round2_quadrants(name: str, ds: Dataset, cache: Path | None) -> dict:
    """Per model the :func:`round2_quadrant` (cached in ``--cache``), and the seconds the imaging took."""
    f = (cache / f"views2-q-{name}-{len(ds)}-k{KMAX2}-R{vw.SUPERSAMPLE * vw.RESOLUTION}to{vw.RESOLUTION}"
                 f"-dodeca{len(DODECA_MORE)}.npz" if cache else None)
    if f is not None and f.exists():
        z = np.load(f, allow_pickle=False)
        return {"Q": z["Q"], "keep": z["keep"], "seconds": float(z["seconds"])}
    n = len(ds)
    Q = np.zeros((n, N_AXIS_SPECTRA + EXTRA_VIEWS["dodeca10"], KMAX2 + 1, KMAX2 + 1))
    keep = np.zeros(n, bool)
    seconds = 0.0
    for i, p in enumerate(ds.paths):
        try:
            R, _ = repair(load_mesh(p), "basic")
        except Exception as e:  # noqa: BLE001 - counted and left out
            say(f"{p}: {e}")
            continue
        t = time.perf_counter()
        Q[i] = round2_quadrant(vw.in_frame(R.vertices, R.faces), np.ascontiguousarray(R.faces, np.int64))
        seconds += time.perf_counter() - t
        keep[i] = True
        if (i + 1) % 100 == 0:
            say(f"{name}: {i + 1}/{n} imaged (round 2)")
    if f is not None:
        f.parent.mkdir(parents=True, exist_ok=True)
        np.savez(f, Q=Q, keep=keep, seconds=seconds)
    return {"Q": Q, "keep": keep, "seconds": seconds}


def variants2() -> list[tuple]:
    """The round-2 grid: (extra views, extra weight, power, normalisation, axis frequencies, ring weight, metric);
    a weight is None where its part is absent."""
    out = []
    for ex in EXTRA_VIEWS:
        for ew in (EXTRA_WEIGHTS if EXTRA_VIEWS[ex] else (None,)):
            for p in POWERS:
                for nm in NORMS:
                    for fr, (_, tail) in AXIS_FREQS.items():
                        for rw in (RING_WEIGHTS if tail is not None else (None,)):
                            for m in METRIC_NAMES:
                                out.append((ex, ew, p, nm, fr, rw, m))
    return out


def name2(v: tuple) -> str:
    ex, ew, p, nm, fr, rw, m = v
    extra = "no extra views" if ew is None else f"{ex} silhouettes x{ew:g}"
    tail = f" x{rw:g}" if rw is not None else ""
    return f"{fr}{tail}, {extra}, power {p:g}, {nm}-normalised, {METRIC_NAMES[m]}"


def n_values2(v: tuple) -> int:
    ex, _, _, _, fr, _, _ = v
    r, tail = AXIS_FREQS[fr]
    axis = len(vw.frequencies(r)) + (KMAX2 + 1 - tail if tail is not None else 0)
    return N_AXIS_SPECTRA * axis + EXTRA_VIEWS[ex] * (KMAX2 + 1)


def _norm(S: np.ndarray, kind: str) -> np.ndarray:
    n = np.abs(S).sum(axis=-1, keepdims=True) if kind == "L1" else np.linalg.norm(S, axis=-1, keepdims=True)
    return np.divide(S, n, out=np.zeros_like(S), where=n > 0)


def features2(Q: np.ndarray, v: tuple) -> np.ndarray:
    """(n, :func:`n_values2`) round-2 descriptors of the spectra ``Q`` (n, 19, 13, 13) for the variant ``v``."""
    ex, ew, p, nm, fr, rw, _ = v
    r, tail = AXIS_FREQS[fr]
    Qp = Q ** p
    ring = vw.rings(KMAX2)
    f = vw.frequencies(r)
    A = Qp[:, :N_AXIS_SPECTRA]
    parts = [A[:, :, f[:, 0], f[:, 1]]]
    if tail is not None:
        parts.append(rw * np.stack([A[:, :, ring == k].sum(axis=2) for k in range(tail, KMAX2 + 1)], axis=2))
    out = [_norm(np.concatenate(parts, axis=2), nm).reshape(len(Q), -1)]
    if EXTRA_VIEWS[ex]:
        E = Qp[:, N_AXIS_SPECTRA:N_AXIS_SPECTRA + EXTRA_VIEWS[ex]]
        E = np.stack([E[:, :, ring == k].sum(axis=2) for k in range(KMAX2 + 1)], axis=2)
        out.append(ew * _norm(E, nm).reshape(len(Q), -1))
    return np.concatenate(out, axis=1)


def library_variant() -> tuple:
    """The round-2 variant that :mod:`template_descriptor.views`'s constants compute (checked against the library's
    own block by :func:`library_check`), with the plain metric the library's distance minimises (the search over
    the axis orderings is measured by :func:`rotation_search`)."""
    from template_descriptor.retrieval import metric_orbit

    fr = f"disc {vw.FREQUENCY_RADIUS:g} + rings {vw.RING_MIN}-{vw.KMAX}"
    return ("diag4" if len(vw.DIAGONALS) == 4 else None, vw.DIAGONAL_WEIGHT, vw.MAGNITUDE_POWER, "L2", fr,
            vw.RING_WEIGHT, metric_orbit(METRICS["views"], vw.width())[0])


def library_check(datasets: dict, cols2: dict) -> dict:
    """The round-2 block of :func:`library_variant` (from the cached spectra) against
    ``views.spectra(views.view_images(V, F))`` of the first :data:`CHECK_MODELS` models of each collection."""
    v = library_variant()
    worst, n, ok = 0.0, 0, True
    for name, ds in datasets.items():
        rows = cols2[name]["rows"][:CHECK_MODELS]
        mine = features2(cols2[name]["Q"][:CHECK_MODELS], v)
        for i, r in enumerate(rows):
            R, _ = repair(load_mesh(ds.paths[r]), "basic")
            lib = vw.spectra(vw.view_images(R.vertices, R.faces))
            ok &= mine[i].shape == lib.shape and bool(np.allclose(mine[i], lib))
            worst = max(worst, float(np.abs(mine[i] - lib).max()) if mine[i].shape == lib.shape else np.inf)
            n += 1
    return {"models": n, "allclose": bool(ok), "max_abs_diff": worst, "width": vw.width(),
            "values": n_values2(v)}


def score_variants2(cols2: dict, rows_of: dict) -> dict:
    out = {}
    for v in variants2():
        out[v] = {}
        for name, c in cols2.items():
            rows = rows_of[name]
            X = features2(c["Q"][rows], v)
            out[v][name] = stats(distance_matrix(X, metric=v[6]), [c["labels"][i] for i in rows])
    return out


# ---- rotation search at comparison time

def frame_symmetries(signs: bool) -> list[np.ndarray]:
    """The 3 × 3 permutation matrices of the principal axes (6), or (``signs``) the signed ones up to the
    antipodal map (24: the cube's rotations and reflections modulo -I)."""
    import itertools

    out = []
    for perm in itertools.permutations(range(3)):
        for s in (itertools.product((1, -1), repeat=3) if signs else [(1, 1, 1)]):
            if signs and s[0] < 0:  # G and -G act alike (every view is taken up to its antipode)
                continue
            G = np.zeros((3, 3))
            G[np.arange(3), perm] = s
            out.append(G)
    return out


def _extra_directions() -> np.ndarray:
    D = np.array(list(vw.DIAGONALS) + list(DODECA_MORE), np.float64)
    return D / np.linalg.norm(D, axis=1, keepdims=True)


def transform_quadrants(Q: np.ndarray, G: np.ndarray) -> np.ndarray:
    """The spectra of the models turned by the frame symmetry ``G`` (x -> G x): the view along a direction d of
    the turned model is the view along Gᵀ d of the model.  Axis views are exact (their blocks permuted, a block
    transposed where its image axes swap order; the mirror-symmetrised quadrant absorbs the signs); an extra
    view's silhouette spectrum moves to the view whose direction G maps it onto (up to the antipode) and stays
    where it is when G maps it off the set (the six non-diagonal dodecahedron directions under odd permutations)."""
    out = np.empty_like(Q)
    j = np.abs(G).argmax(axis=1)  # new axis a is old axis j[a]
    for a in range(3):
        b, c = [x for x in range(3) if x != a]
        blk = Q[:, 3 * j[a]:3 * j[a] + 3]
        out[:, 3 * a:3 * a + 3] = blk.swapaxes(-1, -2) if j[b] > j[c] else blk
    D = _extra_directions()
    for k, d in enumerate(D):
        src = np.abs(D @ (G.T @ d))
        i = int(src.argmax()) if src.max() > 1 - 1e-9 else k
        out[:, N_AXIS_SPECTRA + k] = Q[:, N_AXIS_SPECTRA + i]
    return out


def searched_distances(Q: np.ndarray, v: tuple, group: list[np.ndarray]) -> np.ndarray:
    """min over G in ``group`` of the distance between a model and the other turned by G."""
    X = features2(Q, v)
    D = None
    for G in group:
        Y = features2(transform_quadrants(Q, G), v)
        d = distance_matrix(X, Y, metric=v[6])
        D = d if D is None else np.minimum(D, d)
    D = np.minimum(D, D.T)
    np.fill_diagonal(D, 0.0)
    return D


SEARCHES = {"plain (no search)": None, "min over the 6 axis permutations": False,
            "min over the 24 signed axis permutations": True}


def rotation_search(cols2: dict, halves: dict, v: tuple) -> list[dict]:
    """The variant ``v`` with each :data:`SEARCHES` distance on the whole collections and on the halves, and the
    distance's throughput (pairs per second over the whole collection's (n, n) matrix)."""
    rows = []
    for label, signs in SEARCHES.items():
        row = {"variant": name2(v), "distance": label, "whole": {}, "pairs_per_s": {}, "halves": {}}
        group = None if signs is None else frame_symmetries(signs)
        for name, c in cols2.items():
            t = time.perf_counter()
            D = (distance_matrix(features2(c["Q"], v), metric=v[6]) if group is None
                 else searched_distances(c["Q"], v, group))
            sec = time.perf_counter() - t
            row["whole"][name] = stats(D, c["labels"])
            row["pairs_per_s"][name] = len(D) ** 2 / sec
            for idx, h in enumerate("AB"):
                r = halves[name][idx]
                row["halves"].setdefault(h, {})[name] = stats(D[np.ix_(r, r)], [c["labels"][i] for i in r])
        row["criterion"] = {h: round(criterion(row["halves"][h]), 2) for h in "AB"}
        rows.append(row)
    return rows


TOP2 = 15


def second_round(cols: dict, halves: dict, seed: int, cache: Path | None) -> dict:
    """Round 2 (:func:`variants2`): chosen on each half, scored on the other, by round 1's protocol; the
    library's combination checked against the library; the rotation search for the library's and the chosen
    variants."""
    cols2 = {}
    for name, c in cols.items():
        ds = c["ds"]
        q = round2_quadrants(name, ds, cache)
        rows = np.flatnonzero(q["keep"])
        cols2[name] = {"Q": q["Q"][rows], "rows": rows, "labels": [ds.labels[i] for i in rows],
                       "seconds": q["seconds"]}
        say(f"{name}: {len(rows)} of {len(ds)} models imaged (round 2)")
    halves2 = {name: class_halves(c["labels"], seed) for name, c in cols2.items()}
    same_split = all(cols2[n]["labels"] == cols[n]["labels"] and all(
        np.array_equal(a, b) for a, b in zip(halves2[n], halves[n])) for n in cols2)
    check = library_check({n: c["ds"] for n, c in cols.items()}, cols2)
    say(f"round 2: library check {check}")
    grid = variants2()
    scored = {h: score_variants2(cols2, {n: halves2[n][i] for n in cols2}) for i, h in enumerate("AB")}
    lib = library_variant()
    eligible = [v for v in grid if n_values2(v) <= MAX_VALUES]
    table, rank = {}, {}
    for h in "AB":
        order = sorted(grid, key=lambda v: -criterion(scored[h][v]))
        rank[h] = {v: i + 1 for i, v in enumerate(order)}
        table[h] = [{"variant": name2(v), "values": n_values2(v), "eligible": n_values2(v) <= MAX_VALUES,
                     "rank": rank[h][v], "library": v == lib, "scores": scored[h][v],
                     "criterion": round(criterion(scored[h][v]), 2)} for v in order]
    choices = []
    for on, other in (("A", "B"), ("B", "A")):
        best = max(eligible, key=lambda v: criterion(scored[on][v]))
        choices.append({"on": on, "scored": other, "variant": name2(best), "key": best,
                        "is_library": best == lib, "held_out": scored[other][best],
                        "held_out_criterion": round(criterion(scored[other][best]), 2),
                        "library_held_out": scored[other][lib],
                        "library_criterion": round(criterion(scored[other][lib]), 2),
                        "library_rank_on_chosen_half": rank[on][lib], "library_rank_held_out": rank[other][lib],
                        "rank_held_out": rank[other][best]})
    both = max(eligible, key=lambda v: criterion(scored["A"][v]) + criterion(scored["B"][v]))
    agree = choices[0]["key"] == choices[1]["key"]
    rule = "chosen on both halves alike" if agree else (
        "the halves chose differently; the best sum of the criterion over both halves")
    searched = [lib] + [c["key"] for c in choices if c["key"] != lib]
    searched = list(dict.fromkeys(searched + ([both] if both not in searched else [])))
    rotation = []
    for v in searched:
        say(f"round 2: rotation search for {name2(v)}")
        rotation += rotation_search(cols2, halves2, v)
    whole = {name: stats(distance_matrix(features2(c["Q"], lib), metric=lib[6]), c["labels"])
             for name, c in cols2.items()}
    return {"grid": len(grid), "eligible": len(eligible), "same_split": bool(same_split), "check": check,
            "library_variant": name2(lib), "library_whole": whole, "table": table,
            "choices": [{k: v for k, v in c.items() if k != "key"} for c in choices],
            "final_variant": name2(both), "final_rule": rule, "final_is_library": both == lib,
            "final_criteria": {h: round(criterion(scored[h][both]), 2) for h in "AB"},
            "library_criteria": {h: round(criterion(scored[h][lib]), 2) for h in "AB"},
            "rotation": rotation,
            "imaging_ms": {n: 1000 * c["seconds"] / max(len(c["rows"]), 1) for n, c in cols2.items()}}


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


def second_round_markdown(r2: dict, cols: list) -> list[str]:
    """The "Second round" section of :func:`markdown`."""
    ck = r2["check"]
    L = ["", "## Second round: the library's recipe in a grid, chosen on halves", "",
         "One image set per model (`basic` repair, `views.in_frame`): the library's seven views "
         "(`views.view_matrices(True)`: the three principal axes and the four cube diagonals) and the six other "
         "view directions of the light field descriptor's dodecahedron (its 20 vertices up to the antipode are "
         "10 directions, the cube diagonals among them), each fitted (`views.fit_zoom`), z-buffered at 128² and "
         "pooled to 64² (`views.pool`); the unpowered mirror-symmetrised |DFT| (`views._quadrant`) of the axis "
         "views' front + back, |front - back| and silhouette and of the other views' silhouettes, for "
         f"0 ≤ k_u, k_v ≤ {KMAX2}.  Grid: extra views (none; the 4 diagonals; the 10 dodecahedron directions, "
         f"silhouette ring sums 0..{KMAX2} as the library's diagonals) × extra-view weight "
         f"{', '.join(f'{w:g}' for w in EXTRA_WEIGHTS)} (where there are extra views) × magnitude power "
         f"{', '.join(f'{p:g}' for p in POWERS)} × per-spectrum normalisation {', '.join(NORMS)} × axis "
         f"frequencies ({'; '.join(AXIS_FREQS)}) × ring-tail weight {', '.join(f'{w:g}' for w in RING_WEIGHTS)} "
         f"(where there is a tail) × distance L1, L2: **{r2['grid']} variants**, {r2['eligible']} of them of at "
         f"most {MAX_VALUES} values (eligible).  Same class halves (seed as above"
         + ("; the same models and halves as the first round" if r2["same_split"] else
            "; NOTE: the models or halves differ from the first round's") + "), same criterion.", "",
         f"Tie to the library: the row **{r2['library_variant']}** ({ck['values']} values) is the library's "
         f"block: on the first {CHECK_MODELS} models of each collection ({ck['models']} models) it equals "
         f"`views.spectra(views.view_images(V, F))` ({ck['width']} values): np.allclose "
         f"{'true' if ck['allclose'] else 'FALSE'}, max abs difference {ck['max_abs_diff']:.3g}.  Imaging (13 "
         "views, 19 FFTs) when first made, per model: " + "; ".join(
             f"{c} {ms:.1f} ms" for c, ms in r2["imaging_ms"].items()) + " (shared machine).", ""]
    head = ("| rank | variant | values | " + " | ".join(f"{c} NN / FT / ST / DCG" for c in cols)
            + " | criterion |")
    for half in ("A", "B"):
        rows = r2["table"][half]
        shown = [r for r in rows if r["rank"] <= TOP2 or r["library"]]
        L += [f"### Round 2 on half {half} (the top {TOP2} of {len(rows)}, and the library's row)", "", head,
              "|---:|---|---:|" + "---|" * len(cols) + "---:|"]
        for r in shown:
            name = f"**{r['variant']} (the library's)**" if r["library"] else r["variant"]
            el = "" if r["eligible"] else " (over 512)"
            L.append(f"| {r['rank']} | {name} | {r['values']}{el} | "
                     + " | ".join(fmt(r["scores"][c]) for c in cols) + f" | {r['criterion']:.2f} |")
        L.append("")
    L += ["### Round 2, held-out choice", "",
          "| chosen on | variant | scored on | " + " | ".join(f"{c} NN / FT / ST / DCG" for c in cols)
          + " | criterion (rank there) | library's recipe on the same half | library's criterion (rank there) |",
          "|---|---|---|" + "---|" * len(cols) + "---:|---|---:|"]
    for ch in r2["choices"]:
        L.append(f"| half {ch['on']} | {ch['variant']} | half {ch['scored']} | "
                 + " | ".join(fmt(ch["held_out"][c]) for c in cols)
                 + f" | {ch['held_out_criterion']:.2f} ({ch['rank_held_out']}) | "
                 + "; ".join(f"{c} {fmt(ch['library_held_out'][c])}" for c in cols)
                 + f" | {ch['library_criterion']:.2f} ({ch['library_rank_held_out']}) |")
    L.append("")
    for ch in r2["choices"]:
        if ch["is_library"]:
            L.append(f"Chosen on half {ch['on']}: the library's recipe itself.")
        else:
            d = ch["library_criterion"] - ch["held_out_criterion"]
            L.append(f"Chosen on half {ch['on']}: not the library's recipe (which ranks "
                     f"{ch['library_rank_on_chosen_half']} there).  On the held-out half {ch['scored']} the "
                     f"library's recipe scores {ch['library_criterion']:.2f} against the choice's "
                     f"{ch['held_out_criterion']:.2f}: {abs(d):.2f} points of the criterion "
                     f"{'above' if d > 0 else 'below' if d < 0 else 'level with'} it.")
    fc, lcr = r2["final_criteria"], r2["library_criteria"]
    held = [ch["is_library"] for ch in r2["choices"]]
    L += ["", f"Round-2 choice: **{r2['final_variant']}** ({r2['final_rule']}, as in the first round; criterion "
          f"{fc['A']:.2f} on half A, {fc['B']:.2f} on half B).  "
          + ("It is the library's recipe" if r2["final_is_library"] else
             f"It is not the library's recipe ({lcr['A']:.2f} on half A, {lcr['B']:.2f} on half B)")
          + (", and so is each half's held-out choice." if all(held) else
             (f"; {'neither half' if not any(held) else 'only one half'}'s own choice is, so the held-out "
              "protocol alone does not select it: it is the variant that does best over both halves together "
              "(a choice made with all the classes).  On the held-out halves it scores "
              + ("above" if all(ch["library_criterion"] > ch["held_out_criterion"]
                                for ch in r2["choices"] if not ch["is_library"]) else "not always above")
              + " the variants chosen on the other halves." if r2["final_is_library"] else "."))
          + "  The library's recipe on the whole collections by the same features (plain distance): "
          + "; ".join(f"{c} {fmt(s)}" for c, s in r2["library_whole"].items()) + ".", ""]
    L += ["### Rotation search at comparison time", "",
          "The distance of two models is the smallest over the frame's symmetries G of the distance between one "
          "and the other turned by G: the 6 permutations of the principal axes, or the 24 signed permutations "
          "(up to -I).  The axis views' spectra move exactly (a view's block to the permuted axis, transposed "
          "where its image axes swap order; the signs are absorbed by the mirror-symmetrised spectra); the extra "
          "views' spectra move to the view whose direction G maps theirs onto (exact for sign flips; for "
          "permutations the diagonal views' in-plane frames and fitted zooms differ, so the moved ring sums only "
          "approximate the turned model's; the six non-diagonal dodecahedron directions stay in place under odd "
          "permutations, which map them off the set; the signs change only the extra views' spectra, so without "
          "extra views the two searches are one).  Throughput: pairs per second of the whole collection's (n, n) "
          "distance matrix, features included, one process.", "",
          "| variant | distance | " + " | ".join(f"{c} whole NN / FT / ST / DCG" for c in cols)
          + " | criterion half A | criterion half B | " + " | ".join(f"{c} pairs/s" for c in cols) + " |",
          "|---|---|" + "---|" * len(cols) + "---:|---:|" + "---:|" * len(cols)]
    for r in r2["rotation"]:
        L.append(f"| {r['variant']} | {r['distance']} | " + " | ".join(fmt(r["whole"][c]) for c in cols)
                 + f" | {r['criterion']['A']:.2f} | {r['criterion']['B']:.2f} | "
                 + " | ".join(f"{r['pairs_per_s'][c]:,.0f}" for c in cols) + " |")
    L.append("")
    by = {}
    for r in r2["rotation"]:
        by.setdefault(r["variant"], {})[r["distance"]] = r
    plain = next(iter(SEARCHES))
    for v, rs in by.items():
        p = rs[plain]["criterion"]
        wins = [d for d, r in rs.items() if d != plain and all(r["criterion"][h] > p[h] for h in "AB")]
        L.append(f"{v}: " + (f"the search ({'; '.join(wins)}) beats the plain distance on both halves (each the "
                             "held-out half of a choice made on the other): it wins held-out."
                             if wins else "no search beats the plain distance on both halves."))
    lib = by.get(name2(library_variant()), {})
    six, signed = list(SEARCHES)[1:]
    if six in lib and signed in lib:
        a, b = lib[six], lib[signed]
        gain = {h: b["criterion"][h] - a["criterion"][h] for h in "AB"}
        speed = np.mean([b["pairs_per_s"][c] / a["pairs_per_s"][c] for c in cols])
        L += ["", f"The library compares views blocks by the first search, {six} (`retrieval.METRICS['views']` = "
              f"`{METRICS['views']}`, `views.symmetry_columns`), so the figures of the sections below, through the "
              f"library's query path, are this search's (the tables above compute every distance themselves).  "
              f"The signed permutations change only the diagonal spectra; on the library's recipe they move the "
              f"criterion by {gain['A']:+.2f} on half A and {gain['B']:+.2f} on half B, at {speed:.2f} times the "
              "throughput."]
    return L


def markdown(res: dict) -> str:
    cols = res["collections"]
    L = ["# The view family (issue 34): variants, held-out choice, final figures", "",
         f"Written by `{res['command']}` on {res['date']} ({res['cpus']} CPUs, Python {res['python']}, one process, "
         f"{res['seconds']:.0f} s in all).  NN / FT / ST / DCG in percent, leave-one-out.  Models loaded and "
         "repaired with `basic` (the mesh as it is; no remesh), put in their frame (area-weighted centroid and "
         "principal axes of the triangles, farthest point at radius 1), imaged along the three principal axes "
         "(front depth, back depth, silhouette); the first round's spectra: front + back, |front - back|, "
         "silhouette; |DFT| summed over the mirror flip; each spectrum L1-normalised.  The second round (below) "
         "adds the library's recipe and its neighbours.", "",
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
    r2 = res["round2"]
    L += ["", f"Chosen in the first round: **{res['final_variant']}** ({res['final_rule']}).  The library's "
          f"constants (`template_descriptor.views`, tag `{lc['tag']}`, {lc['width']} values) compute none of the "
          f"first round's variants: they are the second round's row **{r2['library_variant']}** (below); "
          + ("the second round's choice (by the best sum over both halves: each half's held-out choice is another "
             "variant, see its held-out table)." if r2["final_is_library"] and not all(
                 ch["is_library"] for ch in r2["choices"]) else
             "the second round's choice." if r2["final_is_library"] else
             f"the second round chose **{r2['final_variant']}**.")]
    L += second_round_markdown(r2, cols)
    L += ["",           "## The family alone, whole collections (library path)", "",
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
    res["round2"] = second_round(cols, halves, args.seed, cache)
    lib_cache = str(cache) if cache else None
    res["library"] = {name: library_figures(name, c["ds"], lib_cache, args.fusion) for name, c in cols.items()}
    lib = library_variant()
    res["library_constants"] = {"tag": vw.tag(), "width": vw.width(), "variant": name2(lib),
                                "is_the_choice": name2(lib) == res["round2"]["final_variant"]}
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
