"""A labelled collection of as-rigid-as-possible poses, where one family (Shape-DNA) alone is near perfect.

Each source model is bent into several poses by libigl's ARAP (``igl.arap_precomputation`` +
``igl.arap_solve``): a patch around the vertex nearest the centroid is held fixed, and patches at a few
extremities (geodesic farthest points) are rotated rigidly about the fixed patch by seeded random angles;
ARAP moves the rest as rigidly as it can.  Bending barely changes the intrinsic geometry, so Shape-DNA
barely moves, while the pose-normalized (extrinsic) template descriptor does.  The class of a pose is
its source model.  The script describes the poses by every family, runs the same retrieval pipelines as
scripts/fusion_study.py with the library defaults, and writes results/pose_collection.md::

    python scripts/make_pose_collection.py --data ../shared/data/watertight/off --out results/pose_collection.md

``--save DIR`` also writes the posed meshes as OFF with their class file ``poses.cla`` (keep them outside the
repository), a folder that ``template-descriptor benchmark --data DIR`` and ``scripts/make_holed_collection.py``
take.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

#: The hybrid this study measured: three families, query-adaptive weights (retrieval.fuse's default; before the
#: views family and the fixed weights of results/fusion_collections.md).
HYBRID = ("template", "shape-dna", "d2")

#: Source models of the default collection (Watertight ids): articulated classes and a few others.
DEFAULT_MODELS = ("1", "81", "121", "181", "201", "221", "241", "381")


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _geodesic(V: np.ndarray, F: np.ndarray, sources) -> np.ndarray:
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

    E = np.vstack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    w = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    G = sp.csr_matrix((w, (E[:, 0], E[:, 1])), shape=(len(V), len(V)))
    return dijkstra(G, directed=False, indices=sources)


def arap_poses(
    V: np.ndarray,
    F: np.ndarray,
    n_poses: int,
    *,
    seed: int = 0,
    n_handles: int = 4,
    max_angle: float = 0.9,
    handle_radius: float = 0.08,
    anchor_radius: float = 0.12,
    iterations: int = 20,
) -> list[np.ndarray]:
    """``n_poses`` ARAP deformations of a closed mesh (V, F); the faces stay F.

    Parameters
    ----------
    V, F : (n, 3) float, (m, 3) int
        The source model S.
    n_poses : int
        How many poses to make.
    seed : int
        Seed of the random rotations.
    n_handles : int, default 4
        Extremities moved: the geodesic farthest points from the fixed centre.
    max_angle : float, default 0.9
        Each handle turns by an angle uniform in [max_angle / 3, max_angle] (radians) about a random
        axis through the centre of the fixed patch.
    handle_radius, anchor_radius : float
        Geodesic radii of the handle and fixed patches, in units of the largest geodesic distance from
        the centre.
    iterations : int, default 20
        ARAP local-global iterations.

    Returns
    -------
    list of (n, 3) arrays, the posed vertices.
    """
    import igl

    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    centre = int(np.argmin(np.linalg.norm(V - V.mean(axis=0), axis=1)))
    d_c = _geodesic(V, F, [centre])[0]
    reach = d_c.max()
    chosen = [centre]
    dmin = d_c.copy()
    geo = []
    for _ in range(n_handles):
        e = int(np.argmax(dmin))
        g = _geodesic(V, F, [e])[0]
        geo.append(g)
        chosen.append(e)
        dmin = np.minimum(dmin, g)
    anchor = np.flatnonzero(d_c < anchor_radius * reach)
    handles = [np.setdiff1d(np.flatnonzero(g < handle_radius * reach), anchor) for g in geo]
    b = np.concatenate([anchor] + handles).astype(np.int64)
    b, first = np.unique(b, return_index=True)
    p0 = V[anchor].mean(axis=0)
    rng = np.random.default_rng(seed)
    data = igl.ARAPData()
    data.max_iter = int(iterations)
    igl.arap_precomputation(V, F, 3, b, data)
    poses = []
    for _ in range(n_poses):
        target = V.copy()
        for h in handles:
            R = _rotation(rng.normal(size=3), rng.uniform(max_angle / 3, max_angle))
            target[h] = p0 + (V[h] - p0) @ R.T
        bc = np.ascontiguousarray(target[b])
        U = igl.arap_solve(bc, data, V.copy())
        poses.append(np.asarray(U, dtype=np.float64))
    return poses


def build_collection(paths, n_poses: int, seed: int = 0, **kw):
    """Meshes and labels: each source model (pose 0, unchanged) and its ``n_poses`` ARAP poses."""
    from template_descriptor.io import load_mesh
    from template_descriptor.mesh import Mesh

    meshes, labels = [], []
    for i, p in enumerate(paths):
        M = load_mesh(p)
        meshes.append(Mesh(M.vertices, M.faces, name=f"{Path(p).stem}-0"))
        labels.append(Path(p).stem)
        for j, U in enumerate(arap_poses(M.vertices, M.faces, n_poses, seed=seed + i, **kw), start=1):
            meshes.append(Mesh(U, M.faces, name=f"{Path(p).stem}-{j}"))
            labels.append(Path(p).stem)
    return meshes, labels


def describe_families(meshes, templates=("sphere", "plier", "fourleg", "teddy", "fish", "hand"), workers: int = 1):
    """Descriptors of every family: template (concatenated templates), Shape-DNA (λ·A/i) and D2."""
    from template_descriptor.estimator import TemplateDescriptor

    est = TemplateDescriptor(templates=tuple(templates), families=("template", "shape-dna", "d2"), n_jobs=workers,
                             verbose=False)
    res = est.describe_batch(meshes, on_error="raise")
    return {f: res.family(f) for f in ("template", "shape-dna", "d2")}


def pipelines(desc: dict, labels) -> dict:
    """FT etc. of each family alone, the fusion, and the re-ranked fusion, all with the library defaults."""
    from template_descriptor.retrieval import STAT_NAMES, family_distances, fuse, rerank, retrieval_stats

    D = family_distances(desc)
    rows = {}

    def add(name, M):
        s = retrieval_stats(M, labels)
        rows[name] = {k: s[k] for k in STAT_NAMES}

    add("template (combined)", D["template"])
    add("shape-dna", D["shape-dna"])
    add("d2", D["d2"])
    add("shape-dna+rerank", rerank(D["shape-dna"]))
    H = fuse({f: D[f] for f in HYBRID})
    add("hybrid", H)
    add("hybrid+rerank", rerank(H))
    E = fuse([D[f] for f in HYBRID], weights=[1] * len(HYBRID))
    add("equal-weight hybrid", E)
    add("equal-weight hybrid+rerank", rerank(E))
    add("hybrid+rerank, k = 10", rerank(H, k=10))
    return rows


def main(argv=None) -> int:
    from template_descriptor.retrieval import RERANK_ALPHA, RERANK_K, STAT_NAMES, family_distances, fusion_weights

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default="../shared/data/watertight/off", help="folder of the source models")
    ap.add_argument("--models", default=",".join(DEFAULT_MODELS), help="comma-separated model ids")
    ap.add_argument("--poses", type=int, default=5, help="ARAP poses per model (besides the source)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", default="results/pose_collection.md")
    ap.add_argument("--save", default=None, help="folder for the posed meshes (OFF)")
    ap.add_argument("--descriptors", default=None,
                    help=".npz of the collection's descriptors: read if it exists, else written (outside the repo)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    paths = [Path(args.data) / f"{m}.off" for m in args.models.split(",")]
    t_build = 0.0
    if args.descriptors and Path(args.descriptors).is_file():
        z = np.load(args.descriptors, allow_pickle=False)
        desc = {f: z[f] for f in ("template", "shape-dna", "d2")}
        labels = [str(s) for s in z["labels"]]
        n_models = len(labels)
    else:
        meshes, labels = build_collection(paths, args.poses, seed=args.seed)
        t_build = time.perf_counter() - t0
        if args.save:
            from template_descriptor.io import save_mesh

            Path(args.save).mkdir(parents=True, exist_ok=True)
            from template_descriptor.datasets import ClassFile

            for m in meshes:
                save_mesh(Path(args.save) / f"{m.name}.off", m)
            # a benchmark folder: the classes (a class = one source model) beside the meshes
            ClassFile.from_labels({m.name: lab for m, lab in zip(meshes, labels)}).write(Path(args.save) / "poses.cla")
        desc = describe_families(meshes, workers=args.workers)
        n_models = len(meshes)
        if args.descriptors:
            np.savez(args.descriptors, labels=np.array(labels), **desc)
    rows = pipelines(desc, labels)
    W = fusion_weights({f: family_distances(desc)[f] for f in HYBRID})
    best = max(rows[k]["FT"] for k in ("template (combined)", "shape-dna"))
    hr = rows["hybrid+rerank"]["FT"]
    L = ["# A collection where one family suffices: ARAP poses", "",
         f"Produced by `python scripts/make_pose_collection.py --data {args.data} --out {args.out}"
         + (f" --descriptors {Path(args.descriptors).name}" if args.descriptors else "") + "` "
         f"(models {args.models}, {args.poses} ARAP poses each besides the source, seed {args.seed}): "
         f"{n_models} models in {len(paths)} classes (a class = one source model). Library defaults: "
         f"adaptive fusion, re-ranking k = {RERANK_K}, α = {RERANK_ALPHA}.", "",
         "| descriptor | " + " | ".join(STAT_NAMES) + " |", "|---|" + "---:|" * len(STAT_NAMES)]
    for k, r in rows.items():
        L.append(f"| {k} | " + " | ".join(f"{r[s]:.1f}" for s in STAT_NAMES) + " |")
    L += ["", f"Best single family FT {best:.1f}; hybrid+rerank FT {hr:.1f} ({hr - best:+.1f}): "
          f"{'within 2 points or above' if hr >= best - 2 else '**more than 2 points below**'}.",
          "Mean adaptive weights over the queries: "
          + ", ".join(f"{f} {W[:, i].mean():.2f}" for i, f in enumerate(HYBRID)) + ".",
          "", (f"Poses built in {t_build:.0f} s; total {time.perf_counter() - t0:.0f} s." if t_build else
               f"Descriptors read from {Path(args.descriptors).name}, written by an earlier run of the same command "
               "(poses and descriptors are seeded, so a run without the file gives the same figures)."), ""]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(L))
    print("\n".join(L))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
