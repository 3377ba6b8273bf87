#!/usr/bin/env python
"""A collection where the extrinsic families are confident but wrong: every model bent into the same poses.

Each source model (Watertight ids, decimated to ``--faces`` for speed) is normalized and bent by libigl's
ARAP into the *same* poses: the part beyond the ``--quantile`` of the principal axis is held as a handle and
turned rigidly by the pose's rotation about the point where it meets the body, the part below the other
quantile is held fixed, and ARAP moves the rest as rigidly as it can.  Every model receives the same
handle displacement, so in the extrinsic families (the template descriptor, D2) models cluster by pose,
while the intrinsic family (Shape-DNA) barely moves under bending and clusters by identity.  A few more
models, of other identities, are bent into some of the same poses (``--distractors``): they share a pose
but not an identity.  The class of a model is its source model.

The script writes the collection's descriptors (an ``.npz``, outside the repository) and prints each
family's leave-one-out statistics::

    python scripts/shared_pose_collection.py --data ../shared/data/watertight/off --out /tmp/shared_pose.npz
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

#: Source models: ten different humans of Watertight's Human class (similar bodies, so that a shared pose
#: dominates the extrinsic families; models of different classes differ too much for any pose to matter:
#: with one model each of ten classes the template family found the identity at FT 57, by pose at FT 15).
SOURCES = ("1", "2", "3", "4", "5", "6", "7", "8", "9", "10")
#: Other identities, bent into the first two poses only: same pose, other identity.
DISTRACTORS = ("11", "12", "13")
#: The poses: (axis, degrees) of the handle's rotation, the same for every model.
POSES = (("y", 0.0), ("y", 50.0), ("y", -50.0), ("z", 50.0), ("z", -50.0), ("y", 85.0))


def _rot(axis: str, deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    return {"y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]), "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
            "x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]])}[axis]


def bend(V: np.ndarray, F: np.ndarray, poses, quantile: float = 0.25, iterations: int = 30) -> list[np.ndarray]:
    """ARAP poses of a normalized mesh: the far end of the x axis turned by each pose's rotation."""
    import igl

    x = V[:, 0]
    lo, hi = np.quantile(x, quantile), np.quantile(x, 1 - quantile)
    fixed = np.flatnonzero(x <= lo)
    handle = np.flatnonzero(x >= hi)
    b = np.concatenate([fixed, handle]).astype(np.int64)
    pivot = np.array([hi, *V[handle][:, 1:].mean(axis=0)])
    data = igl.ARAPData()
    data.max_iter = int(iterations)
    igl.arap_precomputation(np.ascontiguousarray(V), np.ascontiguousarray(F, np.int64), 3, b, data)
    out = []
    for axis, deg in poses:
        target = V.copy()
        target[handle] = pivot + (V[handle] - pivot) @ _rot(axis, deg).T
        out.append(np.asarray(igl.arap_solve(np.ascontiguousarray(target[b]), data, V.copy()), np.float64))
    return out


def build(data: Path, faces: int, sources=SOURCES, distractors=DISTRACTORS) -> tuple[list, list[str], list[int]]:
    from template_descriptor.io import load_mesh
    from template_descriptor.mesh import Mesh, decimate, is_closed_manifold, normalize

    meshes, labels, pose_of = [], [], []
    for ids, poses in ((sources, POSES), (distractors, POSES[:2])):
        for mid in ids:
            M = load_mesh(data / f"{mid}.off")
            V, F = M.vertices, M.faces
            if M.n_faces > faces:
                for agg in (7.0, 5.0, 3.0):
                    V2, F2 = decimate(V, F, faces, agg=agg)
                    if is_closed_manifold(F2):
                        V, F = V2, F2
                        break
            S = normalize(Mesh(V, F, mid))
            for p, U in enumerate(bend(S.vertices, S.faces, poses)):
                meshes.append(Mesh(U, S.faces, f"{mid}-pose{p}"))
                labels.append(mid)
                pose_of.append(p)
    return meshes, labels, pose_of


def save(meshes, labels, folder: Path) -> None:
    """The meshes as ``folder/NAME.off`` and their classes as ``folder/shared_pose.cla`` (Princeton format)."""
    import igl

    from template_descriptor.datasets import write_cla

    folder.mkdir(parents=True, exist_ok=True)
    for M in meshes:
        igl.write_triangle_mesh(str(folder / f"{M.name}.off"), M.vertices, np.asarray(M.faces, np.int64))
    write_cla(folder / "shared_pose.cla", {M.name: f"id{lab}" for M, lab in zip(meshes, labels)})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "watertight" / "off")
    ap.add_argument("--faces", type=int, default=6000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sources", default=",".join(SOURCES), help="comma-separated model ids bent into every pose")
    ap.add_argument("--distractors", default=",".join(DISTRACTORS), help="ids bent into the first two poses")
    ap.add_argument("--out", type=Path, required=True, help=".npz of the descriptors (outside the repository)")
    ap.add_argument("--save", type=Path, default=None,
                    help="also write the bent meshes (OFF) and their classes (shared_pose.cla) to this folder, "
                         "a collection for the other studies (outside the repository)")
    args = ap.parse_args(argv)
    from template_descriptor import TemplateDescriptor
    from template_descriptor.params import HYBRID_FAMILIES, HYBRID_TEMPLATES
    from template_descriptor.retrieval import METRICS, distance_matrix, retrieval_stats

    t0 = time.perf_counter()
    meshes, labels, pose_of = build(args.data, args.faces, args.sources.split(","), args.distractors.split(","))
    if args.save is not None:
        save(meshes, labels, args.save)
    est = TemplateDescriptor(templates=HYBRID_TEMPLATES, families=HYBRID_FAMILIES, n_jobs=args.workers,
                             verbose=False)
    res = est.describe_batch(meshes, on_error="raise")
    desc = {f: res.family(f) for f in HYBRID_FAMILIES}
    np.savez(args.out, labels=np.array(labels), poses=np.array(pose_of), names=np.array(res.names),
             **{f.replace("-", "_"): X for f, X in desc.items()})
    for f, X in desc.items():
        D = distance_matrix(X, metric=METRICS.get(f, "euclidean"))
        s = retrieval_stats(D, labels)
        by_pose = retrieval_stats(D, [str(p) for p in pose_of])
        print(f"{f:10s} by identity NN {s['NN']:.1f} FT {s['FT']:.1f}   by pose NN {by_pose['NN']:.1f} "
              f"FT {by_pose['FT']:.1f}")
    print(f"{len(meshes)} models, {len(set(labels))} identities, {len(POSES)} poses; "
          f"{time.perf_counter() - t0:.0f} s; wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
