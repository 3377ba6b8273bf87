"""A corpus of defective meshes made from benchmark models, and what repair + mean-value make of it.

Three commands::

    # write the corpus (outside the repository) with a manifest.json
    python scripts/make_defect_corpus.py make --out /tmp/defects
    # repair and describe every case; nearest neighbour among the 400 clean models; results/defects.md
    python scripts/make_defect_corpus.py measure --corpus /tmp/defects --out results/defects.md
    # fast-simplification's default decimation of every model, repaired and described; results/decimated.md
    python scripts/make_defect_corpus.py decimated --out results/decimated.md [--limit N] [--workers 2]

Each defect is applied to a few benchmark models (``--models``).  A case is
*repairable* when the file holds the model (possibly broken in ways repair
can fix) and *refused* when it is corrupt (bad indices, truncated, garbage):
the reader must then refuse it with a clear message, and nothing may crash.
For each repairable case ``measure`` checks whether the nearest neighbour of
its mean-value sphere descriptor among the 400 clean models' descriptors
(Euclidean distance) is its original.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
import traceback
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from template_descriptor.io import load_mesh, save_mesh  # noqa: E402
from template_descriptor.mesh import Mesh, edge_manifold_report  # noqa: E402

DATA = REPO.parent / "shared" / "data" / "watertight"
DEFAULT_MODELS = "1,101,201,301"
SEED = 0

# kind -> (expected, description)
KINDS = {
    "holes": ("repairable", "3 holes: a face and its edge neighbours removed, 3 times"),
    "flipped_faces": ("repairable", "10 % of the faces reversed"),
    "inverted": ("repairable", "every face reversed (inside out)"),
    "duplicate_faces": ("repairable", "5 % of the faces written twice"),
    "unwelded_stl": ("repairable", "binary STL (3 vertices per triangle)"),
    "unwelded_off": ("repairable", "OFF with 3 vertices per triangle (a converted STL)"),
    "nonmanifold_edges": ("repairable", "3 fins: an extra triangle on an edge (3 faces at the edge)"),
    "zero_area_faces": ("repairable", "5 edges collapsed geometrically (vertex moved onto its neighbour)"),
    "tiny_pieces": ("repairable", "a tiny closed tetrahedron and a stray open triangle added"),
    "self_intersections": ("repairable", "3 vertices pushed through the surface (3 % of the diagonal)"),
    "quads_polygons": ("repairable", "OFF with triangle pairs as quads and vertex fans as polygons"),
    "obj_quads": ("repairable", "OBJ with quads (v/vt style indices)"),
    "glb": ("repairable", "the clean model as GLB (float32)"),
    "ply_binary": ("repairable", "the clean model as binary PLY"),
    "obj": ("repairable", "the clean model as OBJ"),
    "index_2^40": ("refused", "one face index set to 2^40"),
    "index_negative": ("refused", "one face index set to -5"),
    "two_vertex_face": ("refused", "one face line with 2 vertices"),
    "header_counts": ("refused", "'OFF / 3 1 0' followed by 4 vertex lines"),
    "truncated": ("refused", "the file cut at 60 % of its bytes"),
    "garbage_bytes": ("refused", "random bytes named .off"),
    "garbage_text": ("refused", "text that is no mesh, named .obj"),
    "unknown_format": ("refused", "a .xyz point file"),
}


# ----------------------------------------------------------------------- defects


def _natural(p: Path):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name)]


def _write_off(path: Path, V: np.ndarray, polys) -> Path:
    """OFF with full float64 precision (repr), polygons as given."""
    lines = ["OFF", f"{V.shape[0]} {len(polys)} 0"]
    lines += [f"{x!r} {y!r} {z!r}" for x, y, z in V.tolist()]
    lines += [f"{len(q)} " + " ".join(map(str, q)) for q in polys]
    path.write_text("\n".join(lines) + "\n")
    return path


def _edge_neighbours(F: np.ndarray) -> dict[int, list[int]]:
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = np.sort(E, axis=1)
    face = np.tile(np.arange(F.shape[0]), 3)
    order = np.lexsort((key[:, 1], key[:, 0]))
    nb: dict[int, list[int]] = {}
    k = key[order]
    same = (k[1:] == k[:-1]).all(axis=1)
    for i in np.flatnonzero(same):
        a, b = int(face[order[i]]), int(face[order[i + 1]])
        nb.setdefault(a, []).append(b)
        nb.setdefault(b, []).append(a)
    return nb


def _quads_and_polygons(V: np.ndarray, F: np.ndarray, rng) -> list[list[int]]:
    """Polygons whose fan triangulation (v0, v_i, v_i+1) gives back exactly the triangles F."""
    m = F.shape[0]
    used = np.zeros(m, dtype=bool)
    polys: list[list[int]] = []
    # vertex fans as polygons: the fan (v, n1, n2), (v, n2, n3), ... becomes [v, n1, ..., nk]
    vf: dict[int, list[int]] = {}
    for f, tri in enumerate(F.tolist()):
        for v in tri:
            vf.setdefault(v, []).append(f)
    for v in rng.choice(V.shape[0], size=min(20, V.shape[0]), replace=False).tolist():
        fs = [f for f in vf[v] if not used[f]]
        if len(fs) != len(vf[v]) or len(fs) < 4:
            continue
        # rotate each face to start at v: (v, a, b); chain a->b
        nxt = {}
        for f in fs:
            t = F[f].tolist()
            i = t.index(v)
            nxt[t[(i + 1) % 3]] = (t[(i + 2) % 3], f)
        start = next(iter(nxt))
        chain, faces, cur = [start], [], start
        while cur in nxt and len(faces) < len(fs) - 1:
            cur, f = nxt[cur]
            chain.append(cur)
            faces.append(f)
        if len(faces) != len(fs) - 1 or len(set(chain)) != len(chain):
            continue
        polys.append([v] + chain)
        used[faces] = True
    # triangle pairs as quads: (a, b, c) + (a, c, d) -> [a, b, c, d]
    nb = _edge_neighbours(F)
    for f in range(m):
        if used[f]:
            continue
        a, b, c = F[f].tolist()
        for g in nb.get(f, []):
            if used[g] or g == f:
                continue
            t = F[g].tolist()
            # g must traverse (c, a): rotate it to (a, c, d)
            for r in range(3):
                if t[r] == a and t[(r + 1) % 3] == c:
                    d = t[(r + 2) % 3]
                    if d not in (a, b, c):
                        polys.append([a, b, c, d])
                        used[f] = used[g] = True
                    break
            if used[f]:
                break
    polys += [F[f].tolist() for f in range(m) if not used[f]]
    return polys


def make_case(kind: str, src: Path, out: Path, rng) -> Path:
    """Write one defective copy of ``src`` and return its path."""
    M = load_mesh(src)
    V, F = np.array(M.V), np.array(M.F)
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    stem = src.stem
    d = out / kind
    d.mkdir(parents=True, exist_ok=True)
    if kind == "holes":
        nb = _edge_neighbours(F)
        drop = set()
        for f in rng.choice(F.shape[0], 3, replace=False).tolist():
            drop |= {f, *nb.get(f, [])}
        keep = np.setdiff1d(np.arange(F.shape[0]), sorted(drop))
        return _write_off(d / f"{stem}.off", V, F[keep].tolist())
    if kind == "flipped_faces":
        sel = rng.random(F.shape[0]) < 0.10
        F[sel] = F[sel][:, [0, 2, 1]]
        return _write_off(d / f"{stem}.off", V, F.tolist())
    if kind == "inverted":
        return _write_off(d / f"{stem}.off", V, F[:, [0, 2, 1]].tolist())
    if kind == "duplicate_faces":
        dup = rng.choice(F.shape[0], max(1, F.shape[0] // 20), replace=False)
        G = np.vstack([F, F[dup]])
        return _write_off(d / f"{stem}.off", V, G[rng.permutation(G.shape[0])].tolist())
    if kind == "unwelded_stl":
        return save_mesh(d / f"{stem}.stl", M)
    if kind == "unwelded_off":
        return _write_off(d / f"{stem}.off", V[F.ravel()], np.arange(3 * F.shape[0]).reshape(-1, 3).tolist())
    if kind == "nonmanifold_edges":
        W, G = list(V.tolist()), F.tolist()
        normals = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        for f in rng.choice(F.shape[0], 3, replace=False).tolist():
            a, b, c = F[f]
            n = normals[f] / (np.linalg.norm(normals[f]) or 1.0)
            W.append(((V[a] + V[b]) / 2 + 0.01 * diag * n).tolist())
            G.append([int(a), int(b), len(W) - 1])
        return _write_off(d / f"{stem}.off", np.array(W), G)
    if kind == "zero_area_faces":
        for f in rng.choice(F.shape[0], 5, replace=False).tolist():
            a, b = F[f, 0], F[f, 1]
            V[b] = V[a]
        return _write_off(d / f"{stem}.off", V, F.tolist())
    if kind == "tiny_pieces":
        s = 0.01 * diag
        p0 = V.max(0) + 0.05 * diag
        tet = p0 + s * np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
        stray = V.min(0) - 0.05 * diag + s * np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
        n = V.shape[0]
        G = F.tolist() + [[n + 0, n + 2, n + 1], [n + 0, n + 1, n + 3], [n + 0, n + 3, n + 2], [n + 1, n + 2, n + 3]]
        G += [[n + 4, n + 5, n + 6]]
        return _write_off(d / f"{stem}.off", np.vstack([V, tet, stray]), G)
    if kind == "self_intersections":
        vn = np.zeros_like(V)
        fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        for k in range(3):
            np.add.at(vn, F[:, k], fn)
        vn /= np.linalg.norm(vn, axis=1, keepdims=True) + 1e-300
        for v in rng.choice(V.shape[0], 3, replace=False).tolist():
            V[v] -= 0.03 * diag * vn[v]
        return _write_off(d / f"{stem}.off", V, F.tolist())
    if kind == "quads_polygons":
        return _write_off(d / f"{stem}.off", V, _quads_and_polygons(V, F, rng))
    if kind == "obj_quads":
        polys = _quads_and_polygons(V, F, rng)
        lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in V.tolist()]
        lines += ["f " + " ".join(f"{i + 1}/{i + 1}" for i in q) for q in polys]
        (d / f"{stem}.obj").write_text("# quads\n" + "\n".join(lines) + "\n")
        return d / f"{stem}.obj"
    if kind == "glb":
        import trimesh

        trimesh.Trimesh(V, F, process=False).export(d / f"{stem}.glb")
        return d / f"{stem}.glb"
    if kind == "ply_binary":
        import trimesh

        trimesh.Trimesh(V, F, process=False).export(d / f"{stem}.ply", encoding="binary")
        return d / f"{stem}.ply"
    if kind == "obj":
        return save_mesh(d / f"{stem}.obj", M)
    if kind in ("index_2^40", "index_negative", "two_vertex_face"):
        polys = F.tolist()
        f = int(rng.integers(F.shape[0]))
        polys[f] = {"index_2^40": [polys[f][0], polys[f][1], 2**40], "index_negative": [polys[f][0], polys[f][1], -5],
                    "two_vertex_face": polys[f][:2]}[kind]
        return _write_off(d / f"{stem}.off", V, polys)
    if kind == "header_counts":
        p = d / f"{stem}.off"
        p.write_text("OFF\n3 1 0\n" + "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in V[:4].tolist()))
        return p
    if kind == "truncated":
        data = src.read_bytes()
        (d / f"{stem}.off").write_bytes(data[: int(0.6 * len(data))])
        return d / f"{stem}.off"
    if kind == "garbage_bytes":
        (d / f"{stem}.off").write_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
        return d / f"{stem}.off"
    if kind == "garbage_text":
        (d / f"{stem}.obj").write_text("this is not a mesh\n" * 20)
        return d / f"{stem}.obj"
    if kind == "unknown_format":
        (d / f"{stem}.xyz").write_text("".join(f"{x} {y} {z}\n" for x, y, z in V.tolist()))
        return d / f"{stem}.xyz"
    raise ValueError(kind)


def cmd_make(args) -> None:
    out = Path(args.out).resolve()
    if REPO in out.parents or out == REPO:
        sys.exit(f"error: --out {out} lies inside the repository; write the corpus elsewhere")
    rng = np.random.default_rng(args.seed)
    cases = []
    for mid in args.models.split(","):
        src = Path(args.data) / "off" / f"{mid}.off"
        for kind, (expected, what) in KINDS.items():
            p = make_case(kind, src, out, rng)
            cases.append({"kind": kind, "model": mid, "path": str(p.relative_to(out)), "expected": expected,
                          "defect": what})
    (out / "manifest.json").write_text(json.dumps({"seed": args.seed, "models": args.models, "cases": cases},
                                                  indent=1) + "\n")
    print(f"{len(cases)} cases of {len(KINDS)} kinds on models {args.models} in {out}")


# ---------------------------------------------------------------------- measuring


def clean_descriptors(data: Path, cache: Path, workers: int) -> tuple[np.ndarray, list[str]]:
    """The mean-value sphere descriptors of the clean benchmark models (through the descriptor cache)."""
    from template_descriptor import TemplateDescriptor

    paths = sorted((data / "off").glob("*.off"), key=_natural)
    r = TemplateDescriptor(verbose=False, n_jobs=workers).describe_batch(paths, cache_dir=cache)
    if r.failures:
        raise SystemExit(f"clean models failed: {r.failures[:3]}")
    return r.descriptors, r.names


def _describe_case(path: Path, level: str):
    """(status, message, descriptor or None, repair report dict or None) of one file, never raising."""
    from template_descriptor import Template, describe
    from template_descriptor.errors import TemplateDescriptorError
    from template_descriptor.repair import repair_for

    try:
        M = load_mesh(path)
    except TemplateDescriptorError as exc:
        return "refused on load", str(exc), None, None
    except Exception as exc:  # a crash we want to see in the table
        return "CRASH on load", f"{type(exc).__name__}: {exc}", None, None
    try:
        R, rep = repair_for(M, level, needs_closed=True)  # the closed surface the mean-value mapping gets
        return "described", rep.summary(), describe(R, Template.load("sphere"), repair="none"), rep.to_dict()
    except TemplateDescriptorError as exc:
        return "refused", str(exc), None, None
    except Exception as exc:
        return "CRASH", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}", None, None


def _manifold3d_closes(path: Path) -> bool | None:
    """Whether manifold3d makes a closed manifold of what "basic" leaves open (None: basic was enough, or no file)."""
    from template_descriptor.errors import TemplateDescriptorError
    from template_descriptor.repair import closed_defects, repair

    try:
        R, rep = repair(load_mesh(path), "basic")
    except TemplateDescriptorError:
        return None
    if not closed_defects(R.F):
        return None
    import manifold3d

    m = manifold3d.Mesh(vert_properties=R.V.astype(np.float32), tri_verts=R.F.astype(np.uint32))
    m.merge()
    try:
        out = manifold3d.Manifold(m).to_mesh()
    except Exception:  # manifold3d.ManifoldError: "Not manifold"
        return False
    return not closed_defects(np.asarray(out.tri_verts, np.int64))


def clean_scan(data: Path) -> dict:
    """On the clean models: how many "basic" would change (none, for bit-identical descriptors), and how many
    have intersecting triangles (MeshFix's test), which "full" would hand to MeshFix."""
    from template_descriptor.repair import _self_intersections, repair

    changed, intersecting = [], []
    paths = sorted((data / "off").glob("*.off"), key=_natural)
    for p in paths:
        M = load_mesh(p)
        if repair(M, "basic")[0] is not M:
            changed.append(p.stem)
        if _self_intersections(M.V, M.F):
            intersecting.append(p.stem)
    return {"n": len(paths), "basic_changes": changed, "self_intersecting": intersecting}


def cmd_measure(args) -> None:
    corpus = Path(args.corpus)
    man = json.loads((corpus / "manifest.json").read_text())
    levels = args.levels.split(",")
    rows, descs = [], []
    t0 = time.perf_counter()
    for case in man["cases"]:  # the cases first, the clean descriptors (cache) after
        row = dict(case)
        for level in levels:
            status, msg, d, rep = _describe_case(corpus / case["path"], level)
            descs.append((len(rows), level, d))
            row[level] = {"status": status, "message": msg.splitlines()[0][:300], "nn_is_original": None,
                          "report": rep}
        if args.compare_manifold3d:
            row["manifold3d_closes"] = _manifold3d_closes(corpus / case["path"])
        rows.append(row)
        print(case["kind"], case["model"], {lv: row[lv]["status"] for lv in levels}, flush=True)
    t_cases = time.perf_counter() - t0
    t0 = time.perf_counter()
    D, names = clean_descriptors(Path(args.data), Path(args.cache), args.workers)
    t_clean = time.perf_counter() - t0
    index = {n: i for i, n in enumerate(names)}
    for k, level, d in descs:
        if d is not None:
            dist = np.linalg.norm(D - d, axis=1)
            rows[k][level]["nn_is_original"] = names[int(np.argmin(dist))] == rows[k]["model"]
            rows[k][level]["distance_to_original"] = float(dist[index[rows[k]["model"]]])
    scan = clean_scan(Path(args.data))
    write_defects_md(Path(args.out), man, rows, levels, t_clean, t_cases, args, scan)
    (Path(args.out).with_suffix(".json")).write_text(json.dumps(rows, indent=1, default=str) + "\n")


def write_defects_md(out: Path, man, rows, levels, t_clean, t_cases, args, scan: dict) -> None:
    lines = [
        "# Defect corpus: repair, then the mean-value sphere descriptor",
        "",
        f"Written by `python scripts/make_defect_corpus.py measure --corpus CORPUS --out {args.out}` on a corpus",
        f"made by `python scripts/make_defect_corpus.py make --out CORPUS` (models {man['models']}, "
        f"seed {man['seed']}).",
        "A case is *described* when it loads, repair makes it closed and the descriptor is computed;",
        "*NN = original*: its nearest neighbour (Euclidean) among the 400 clean models' descriptors is the model",
        "it was made from. Corrupt files (expected: refused) must be refused with a message, never crash.",
        "",
        "| defect | expected | cases | " + " | ".join(f"{lv}: described | {lv}: NN = original" for lv in levels)
        + " | message (first case) |",
        "|---|---|---:|" + "---:|---:|" * len(levels) + "---|",
    ]
    for kind, (expected, what) in KINDS.items():
        rs = [r for r in rows if r["kind"] == kind]
        if not rs:
            continue
        cells = []
        for lv in levels:
            n_desc = sum(r[lv]["status"] == "described" for r in rs)
            n_hit = sum(bool(r[lv]["nn_is_original"]) for r in rs)
            cells += [f"{n_desc}/{len(rs)}", f"{n_hit}/{n_desc}" if n_desc else "–"]
        last = levels[-1]
        msg = rs[0][last]["message"].replace("|", "\\|")
        msg = re.sub(r"\S*/(?=[^/\s]+\.\w+:)", "", msg)  # file names without their folders
        lines.append(f"| {kind}: {what} | {expected} | {len(rs)} | " + " | ".join(cells) + f" | {msg[:160]} |")
    lines.append("")
    rep_cases = [r for r in rows if r["expected"] == "repairable"]
    crashes = [r for r in rows for lv in levels if r[lv]["status"].startswith("CRASH")]
    wrong = [r for r in rows if r["expected"] == "refused" and any(r[lv]["status"] == "described" for lv in levels)]
    for lv in levels:
        hits = sum(bool(r[lv]["nn_is_original"]) for r in rep_cases)
        desc = sum(r[lv]["status"] == "described" for r in rep_cases)
        lines.append(f"- repair `{lv}`: {desc}/{len(rep_cases)} repairable cases described; nearest neighbour is "
                     f"the original in **{hits}/{len(rep_cases)} = {100 * hits / len(rep_cases):.1f} %** of the "
                     "repairable cases.")
    m3 = [r["manifold3d_closes"] for r in rows if r.get("manifold3d_closes") is not None]
    if m3:
        needed = [r for r in rows if r.get("manifold3d_closes") is not None]
        mf = sum(r["full"]["status"] == "described" for r in needed) if "full" in levels else None
        lines.append(f"- of the {len(m3)} cases that `basic` leaves open, manifold3d (Mesh.merge, then Manifold) "
                     f"makes {sum(m3)} closed; MeshFix (`full`) makes {mf} closed and describable.")
    lines.append(f"- crashes (an exception other than the package's own errors): {len(crashes)}; corrupt files "
                 f"described anyway: {len(wrong)}.")
    lines.append(f"- the {scan['n']} clean models: `basic` changes {len(scan['basic_changes'])} of them "
                 f"{scan['basic_changes'][:10] or ''}(so their descriptors are bit-identical with the default); "
                 f"{len(scan['self_intersecting'])} have intersecting triangles (MeshFix's test), which `full` would "
                 "hand to MeshFix -- one reason `full` is not the default.")
    lines.append(f"- time: {t_clean:.0f} s for the 400 clean descriptors (cache `{args.cache}`), "
                 f"{t_cases:.0f} s for the {len(rows)} cases × {len(levels)} levels.")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


# --------------------------------------------------------------------- decimation


def _decimated_one(path: str) -> dict:
    import fast_simplification

    from template_descriptor import Template, describe
    from template_descriptor.errors import TemplateDescriptorError
    from template_descriptor.repair import repair, require_closed

    t0 = time.perf_counter()
    M = load_mesh(path)
    P, T = fast_simplification.simplify(np.array(M.V), np.array(M.F), 0.5)  # its default target_reduction
    out = {"model": Path(path).stem, "faces_before": M.n_faces}
    try:
        S = Mesh(np.asarray(P, np.float64), np.asarray(T, np.int64).reshape(-1, 3), M.name)
        out["defects"] = {k: v for k, v in edge_manifold_report(S.F).items() if v}
        for level in ("basic", "full"):
            R, rep = repair(S, level)
            if not rep.remaining:
                break
        require_closed(R, level)
        d = describe(R, Template.load("sphere"), repair="none")
        out.update(status="described", level=level, repair=rep.summary(), descriptor=d.tolist())
    except TemplateDescriptorError as exc:
        out.update(status="refused", message=str(exc))
    except Exception as exc:
        out.update(status="CRASH", message=f"{type(exc).__name__}: {exc}")
    out["seconds"] = time.perf_counter() - t0
    return out


def cmd_decimated(args) -> None:
    D, names = clean_descriptors(Path(args.data), Path(args.cache), args.workers)
    paths = sorted((Path(args.data) / "off").glob("*.off"), key=_natural)
    if args.limit:
        paths = paths[:: max(1, len(paths) // args.limit)][: args.limit]
    t0 = time.perf_counter()
    if args.workers > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(args.workers, mp_context=mp.get_context("spawn")) as pool:
            results = list(pool.map(_decimated_one, map(str, paths)))
    else:
        results = [_decimated_one(str(p)) for p in paths]
    wall = time.perf_counter() - t0
    Path(args.out).with_suffix(".json").write_text(json.dumps(
        [{k: v for k, v in r.items() if k != "descriptor"} for r in results], indent=1) + "\n")
    ok = [r for r in results if r["status"] == "described"]
    hits = 0
    for r in ok:
        hits += names[int(np.argmin(np.linalg.norm(D - np.array(r["descriptor"]), axis=1)))] == r["model"]
    had = [r for r in results if r.get("defects")]
    from collections import Counter

    levels = Counter(r.get("level") for r in ok)
    lines = [
        "# fast-simplification's default decimation, repaired, described with mean-value",
        "",
        f"Written by `python scripts/make_defect_corpus.py decimated --out {args.out}"
        + (f" --limit {args.limit}" if args.limit else "") + f" --workers {args.workers}`.",
        "Each model: `fast_simplification.simplify(V, F, 0.5)` (its default target reduction), then",
        "`repair(mesh, 'basic')`, and `repair(mesh, 'full')` if basic leaves it open, then the mean-value sphere",
        "descriptor.",
        "",
        f"- models: {len(results)}; with defects after decimation: {len(had)} "
        f"({', '.join(f'{k} {v}' for k, v in Counter(k for r in had for k in r['defects']).most_common())})",
        f"- described: **{len(ok)}/{len(results)}** (repair level that sufficed: "
        f"{', '.join(f'{k} {v}' for k, v in sorted(levels.items()))})",
        f"- nearest neighbour among the 400 clean descriptors is the original: {hits}/{len(ok)}",
        f"- wall time: {wall:.0f} s with {args.workers} worker(s), {sum(r['seconds'] for r in results):.0f} s "
        "of model time",
    ]
    bad = [r for r in results if r["status"] != "described"]
    if bad:
        lines += ["", "| model | status | message |", "|---|---|---|"]
        lines += [f"| {r['model']} | {r['status']} | {r.get('message', '')[:200]} |" for r in bad]
    repaired = [r for r in ok if "nothing to repair" not in r["repair"]]
    if repaired:
        lines += ["", "Repairs made:", ""] + [f"- {r['model']}: {r['repair']}" for r in repaired[:40]]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("make", help="write the corpus")
    a.add_argument("--out", required=True, help="folder outside the repository")
    a.add_argument("--models", default=DEFAULT_MODELS, help=f"benchmark model ids (default {DEFAULT_MODELS})")
    a.add_argument("--seed", type=int, default=SEED)
    for name in ("measure", "decimated"):
        b = sub.add_parser(name)
        b.add_argument("--out", required=True, help="the .md file to write")
        b.add_argument("--cache", default=str(REPO / ".cache" / "defects"), help="descriptor cache of clean models")
        b.add_argument("--workers", type=int, default=1)
        if name == "measure":
            b.add_argument("--corpus", required=True)
            b.add_argument("--levels", default="basic,auto,full")
            b.add_argument("--compare-manifold3d", action="store_true",
                           help="also try manifold3d on what basic leaves open (pip install manifold3d)")
        else:
            b.add_argument("--limit", type=int, default=0, help="only this many models, spread over the classes")
    for b in sub.choices.values():
        b.add_argument("--data", default=str(DATA))
    args = ap.parse_args(argv)
    {"make": cmd_make, "measure": cmd_measure, "decimated": cmd_decimated}[args.cmd](args)


if __name__ == "__main__":
    os.environ.setdefault("PYTHONHASHSEED", "0")
    main()
