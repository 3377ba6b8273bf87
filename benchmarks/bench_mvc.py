"""Speed and accuracy of mean-value interpolation: baseline port, exact kernel, far-field mode.

Run from the repository root::

    python benchmarks/bench_mvc.py --out results/perf.md

It prints (and with ``--out`` writes as Markdown):

* triangle-point pairs per second of a straightforward numba-parallel port of
  Ju, Schaefer, Warren 2005's pseudocode (the baseline, below), of the exact
  kernel and of the far-field mode, on benchmark model 305 (55,644 faces,
  normalized) with the bundled sphere template's vertices as points;
* the far-field speed-ups over exact, cold (tree and moments built in the
  call) and warm (cached, as when one model meets several templates), and
  their maximum errors;
* the exact kernel's agreement with the NumPy reference;
* how the time grows with the model's faces (305 decimated and subdivided,
  about 1k to 110k faces) and with the number of points;
* the crossover below which a positive tolerance computes exactly (cold
  exact / cold far-field time over faces x points).

Every timing is the best of a few repeats after a warm-up (compilation
excluded); each comparison is measured in the same run.  The machine may be
shared: the load average is reported, and ratios are more stable than absolute
figures.  A full run takes two to four minutes on two cores.
"""

from __future__ import annotations

import argparse
import datetime
import math
import os
import platform
import sys
import time
from pathlib import Path

import numba
import numpy as np
from numba import njit, prange

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from template_descriptor.io import load_mesh
from template_descriptor.mapping import _bvh, mean_value_interpolation, mean_value_reference
from template_descriptor.mapping import mean_value as mv
from template_descriptor.mesh import normalize

DATA = Path(os.environ.get("TEMPLATE_DESCRIPTOR_DATA", REPO.parent / "shared" / "data" / "watertight"))

#: Models of the accuracy section: one or two per class, 125 (the smallest,
#: 2,682 faces), 305 (the largest, 55,644) and 351 (20 zero-area faces).
VALIDATION_MODELS = (1, 21, 61, 101, 125, 141, 181, 201, 241, 281, 305, 321, 351, 361, 381)


# ------------------------------------------------------------------ baseline


@njit(parallel=True, cache=True)
def ju_port(V, F, f, points, eps, out):
    """Ju et al.'s pseudocode ported literally (parallel over points): the baseline.

    Per point, unit vectors u_j and distances d_j for all vertices, then per
    triangle θ_i = 2 arcsin(|u_{i+1} - u_{i-1}|/2), the on-triangle and
    on-plane tests, c_i, s_i and the weights w_i.
    """
    n = V.shape[0]
    m = F.shape[0]
    for p in prange(points.shape[0]):
        x = points[p]
        u = np.empty((n, 3))
        d = np.empty(n)
        hit = -1
        for j in range(n):
            e0 = V[j, 0] - x[0]
            e1 = V[j, 1] - x[1]
            e2 = V[j, 2] - x[2]
            dj = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            d[j] = dj
            if dj < eps:
                hit = j
                break
            u[j, 0] = e0 / dj
            u[j, 1] = e1 / dj
            u[j, 2] = e2 / dj
        if hit >= 0:
            out[p] = f[hit]
            continue
        total_f = 0.0
        total_w = 0.0
        onface = False
        th = np.empty(3)
        c = np.empty(3)
        s = np.empty(3)
        w = np.empty(3)
        for t in range(m):
            for i in range(3):
                a = F[t, (i + 1) % 3]
                b = F[t, (i + 2) % 3]
                l = math.sqrt((u[a, 0] - u[b, 0]) ** 2 + (u[a, 1] - u[b, 1]) ** 2 + (u[a, 2] - u[b, 2]) ** 2)
                th[i] = 2.0 * math.asin(min(l / 2.0, 1.0))
            h = (th[0] + th[1] + th[2]) / 2.0
            i0 = F[t, 0]
            i1 = F[t, 1]
            i2 = F[t, 2]
            if math.pi - h < eps:
                w0 = math.sin(th[0]) * d[i2] * d[i1]
                w1 = math.sin(th[1]) * d[i0] * d[i2]
                w2 = math.sin(th[2]) * d[i1] * d[i0]
                out[p] = (w0 * f[i0] + w1 * f[i1] + w2 * f[i2]) / (w0 + w1 + w2)
                onface = True
                break
            det = (u[i0, 0] * (u[i1, 1] * u[i2, 2] - u[i1, 2] * u[i2, 1])
                   - u[i0, 1] * (u[i1, 0] * u[i2, 2] - u[i1, 2] * u[i2, 0])
                   + u[i0, 2] * (u[i1, 0] * u[i2, 1] - u[i1, 1] * u[i2, 0]))
            sg = 1.0 if det >= 0.0 else -1.0
            skip = False
            for i in range(3):
                den = math.sin(th[(i + 1) % 3]) * math.sin(th[(i + 2) % 3])
                if den == 0.0:
                    skip = True
                    break
                c[i] = 2.0 * math.sin(h) * math.sin(h - th[i]) / den - 1.0
                s[i] = sg * math.sqrt(max(1.0 - c[i] * c[i], 0.0))
                if abs(s[i]) <= eps:
                    skip = True
            if skip:
                continue
            for i in range(3):
                ip = (i + 1) % 3
                im = (i + 2) % 3
                w[i] = (th[i] - c[ip] * th[im] - c[im] * th[ip]) / (d[F[t, i]] * math.sin(th[ip]) * s[im])
            total_f += w[0] * f[i0] + w[1] * f[i1] + w[2] * f[i2]
            total_w += w[0] + w[1] + w[2]
        if not onface:
            out[p] = total_f / total_w


def baseline(V, F, f, X):
    out = np.empty(X.shape[0])
    ju_port(V, F, f, X, 1e-12, out)
    return out


# ------------------------------------------------------------------ helpers


def best_time(fn, repeats: int = 3) -> float:
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def interleaved(fns: dict, rounds: int) -> dict:
    """Best time of each function over ``rounds`` rounds that run them all in turn.

    On a shared machine the load changes from second to second; running the
    contenders in turn exposes them to the same conditions, so their ratios
    are fair even when the absolute times are not.
    """
    best = {name: math.inf for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            t = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - t)
    return best


def fibonacci_sphere(n: int, radius: float = 1.0) -> np.ndarray:
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (1 + 5**0.5) * k
    r = np.sqrt(1 - z * z)
    return radius * np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def template_points() -> tuple[np.ndarray, str]:
    path = REPO / "templates" / "sphere.off"
    if path.exists():
        V = load_mesh(path).V
        return np.array(V), f"templates/sphere.off ({V.shape[0]} vertices)"
    return fibonacci_sphere(500), "500-point Fibonacci sphere of radius 1 (templates/sphere.off not found)"


def model(i: int):
    m = normalize(load_mesh(DATA / "off" / f"{i}.off"))
    V, F = np.array(m.V), np.array(m.F)
    return V, F, np.linalg.norm(V, axis=1)


def rel_err(a, b, f, floor=1e-3):
    return np.abs(a - b) / np.maximum(np.abs(b), floor * np.abs(f).max())


def near_surface_points(V, F, n, seed=0):
    rng = np.random.default_rng(seed)
    fi = rng.integers(0, F.shape[0], n)
    bc = rng.dirichlet([1, 1, 1], n)
    a, b, c = V[F[fi, 0]], V[F[fi, 1]], V[F[fi, 2]]
    p = bc[:, :1] * a + bc[:, 1:2] * b + bc[:, 2:] * c
    nrm = np.cross(b - a, c - a)
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    L = np.linalg.norm(V.max(0) - V.min(0))
    return np.concatenate([p + s * L * nrm for s in (1e-2, -1e-3, 1e-4, -1e-6, 1e-8)])


def resample(V, F, target: int):
    """Model 305 decimated (fast-simplification) or subdivided (libigl upsample) to about ``target`` faces."""
    import fast_simplification
    import igl

    up = 0
    while F.shape[0] * 4**up < target * 0.9:
        up += 1
    if up:
        base_target = target / 4**up
        Vd, Fd = fast_simplification.simplify(V, F, target_reduction=1 - base_target / F.shape[0])
        Vd, Fd = igl.upsample(np.ascontiguousarray(Vd), np.ascontiguousarray(Fd, dtype=np.int64), up)
    elif target < F.shape[0] * 0.98:
        Vd, Fd = fast_simplification.simplify(V, F, target_reduction=1 - target / F.shape[0])
    else:
        Vd, Fd = V, F
    Vd = np.ascontiguousarray(Vd, dtype=np.float64)
    Fd = np.ascontiguousarray(Fd, dtype=np.int64)
    return Vd, Fd, np.linalg.norm(Vd, axis=1)


# ------------------------------------------------------------------ the run


def run(quick: bool = False) -> list[str]:
    lines: list[str] = []

    def emit(s: str = "") -> None:
        print(s, flush=True)
        lines.append(s)

    t_start = time.perf_counter()
    V, F, f = model(305)
    X, points_label = template_points()
    k, m = X.shape[0], F.shape[0]
    pairs = k * m
    tols = (1e-3, 1e-4, 1e-6)

    # warm-up (compilation, caches)
    baseline(V, F, f, X[:4])
    mean_value_interpolation(V, F, f, X[:4])
    for tol in tols:
        mean_value_interpolation(V, F, f, X[:4], tolerance=tol)

    emit(f"model 305: {m} faces, {V.shape[0]} vertices (normalized); points: {points_label}")
    emit(f"numba threads: {numba.get_num_threads()}; load average at start: {os.getloadavg()[0]:.2f}")
    emit()

    # -- exact vs baseline, same run, interleaved
    out_exact = mean_value_interpolation(V, F, f, X)
    out_base = baseline(V, F, f, X)

    def cold_exact():
        mv._cache.clear()
        mean_value_interpolation(V, F, f, X)

    tb = interleaved({
        "base": lambda: baseline(V, F, f, X),
        "exact": lambda: mean_value_interpolation(V, F, f, X),
        "cold": cold_exact,
    }, 3 if not quick else 2)
    t_base, t_exact, t_exact_cold = tb["base"], tb["exact"], tb["cold"]
    emit("## Exact mode (model 305, template vertices)")
    emit()
    emit("| method | time (s) | pairs/s | vs baseline |")
    emit("|---|---:|---:|---:|")
    emit(f"| baseline: numba-parallel port of Ju et al.'s pseudocode | {t_base:.3f} | {pairs / t_base:.3g} | 1.0 |")
    emit(f"| exact kernel (cached mesh structures) | {t_exact:.3f} | {pairs / t_exact:.3g} | {t_base / t_exact:.2f} |")
    emit(f"| exact kernel, cold (mesh preparation included) | {t_exact_cold:.3f} | {pairs / t_exact_cold:.3g} | "
         f"{t_base / t_exact_cold:.2f} |")
    emit()
    emit(f"max |exact - baseline| / |exact|: {np.max(np.abs(out_exact - out_base) / np.abs(out_exact)):.2e}")

    # -- exact vs reference (accuracy), a subset of the points
    sub = np.arange(0, k, 5 if not quick else 25)
    ref = mean_value_reference(V, F, f, X[sub])
    import igl

    d2, _, _ = igl.point_mesh_squared_distance(X[sub], V, F)
    L = float(np.linalg.norm(V.max(0) - V.min(0)))
    far = np.sqrt(d2) > 1e-6 * L
    plain = np.abs(out_exact[sub] - ref) / np.abs(ref)
    floored = rel_err(out_exact[sub], ref, f, floor=1.0)
    emit(f"exact vs NumPy reference at {sub.size} template vertices ({far.sum()} farther than 1e-6 L from the "
         f"surface): max relative difference {plain[far].max():.2e} (median {np.median(plain[far]):.1e}); "
         f"relative to max(|f_hat|, max|f|): {floored[far].max():.2e}")
    emit()

    # -- far-field
    emit("## Far-field mode (model 305, template vertices)")
    emit()
    emit("Cold: tree and moments built inside the call (a fresh mesh); warm: cached for the mesh and f "
         "(describe() of one model with several templates).  Errors relative to max(|f_hat|, 1e-3 max|f|), "
         "against exact, over the template vertices and over 5 x 200 points 1e-2 .. 1e-8 L off the surface.")
    emit()
    emit("| tolerance | order P | cold (s) | cold speed-up | warm (s) | warm speed-up | warm pairs/s | "
         "max error / tol (template) | max error / tol (near surface) |")
    emit("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    Xn = near_surface_points(V, F, 200 if not quick else 40)
    ex_near = mean_value_interpolation(V, F, f, Xn)
    fns = {"exact": lambda: mean_value_interpolation(V, F, f, X), "exact cold": cold_exact}
    for tol in tols:
        def cold(tol=tol):
            mv._cache.clear()
            return mean_value_interpolation(V, F, f, X, tolerance=tol)

        fns[("cold", tol)] = cold
        fns[("warm", tol)] = lambda tol=tol: mean_value_interpolation(V, F, f, X, tolerance=tol)
    tf = interleaved(fns, 5 if not quick else 2)
    t_exact, t_exact_cold = tf["exact"], tf["exact cold"]
    for tol in tols:
        t_cold, t_warm = tf[("cold", tol)], tf[("warm", tol)]
        got = mean_value_interpolation(V, F, f, X, tolerance=tol)
        e_t = rel_err(got, out_exact, f).max() / tol
        e_n = rel_err(mean_value_interpolation(V, F, f, Xn, tolerance=tol), ex_near, f).max() / tol
        emit(f"| {tol:.0e} | {_bvh.order_for_tolerance(tol)} | {t_cold:.3f} | {t_exact_cold / t_cold:.1f} | "
             f"{t_warm:.3f} | {t_exact / t_warm:.1f} | {pairs / t_warm:.3g} | {e_t:.2f} | {e_n:.2f} |")
    emit()
    emit(f"(speed-ups against the exact kernel of the same run: cold against cold {t_exact_cold:.3f} s, "
         f"warm against warm {t_exact:.3f} s)")
    emit()

    # -- growth with model faces
    emit("## Time against model faces (305 decimated / subdivided, template vertices)")
    emit()
    emit("Through `mean_value_interpolation`: rows below the crossover (next section) are computed exactly.")
    emit()
    emit("| faces | exact (s) | exact pairs/s | far 1e-4 warm (s) | far 1e-6 warm (s) | far 1e-6 cold (s) |")
    emit("|---:|---:|---:|---:|---:|---:|")
    targets = (1000, 3000, 10000, 30000, 55644, 110000) if not quick else (1000, 10000)
    for target in targets:
        Vr, Fr, fr = resample(V, F, target)
        for tol in (0.0, 1e-4, 1e-6):
            mean_value_interpolation(Vr, Fr, fr, X, tolerance=tol)

        def cold6(Vr=Vr, Fr=Fr, fr=fr):
            mv._cache.clear()
            mean_value_interpolation(Vr, Fr, fr, X, tolerance=1e-6)

        tr = interleaved({
            "exact": lambda Vr=Vr, Fr=Fr, fr=fr: mean_value_interpolation(Vr, Fr, fr, X),
            "4": lambda Vr=Vr, Fr=Fr, fr=fr: mean_value_interpolation(Vr, Fr, fr, X, tolerance=1e-4),
            "6": lambda Vr=Vr, Fr=Fr, fr=fr: mean_value_interpolation(Vr, Fr, fr, X, tolerance=1e-6),
            "6c": cold6,
        }, 3 if not quick else 1)
        te, t4, t6, t6c = tr["exact"], tr["4"], tr["6"], tr["6c"]
        emit(f"| {Fr.shape[0]} | {te:.4f} | {k * Fr.shape[0] / te:.3g} | {t4:.4f} | {t6:.4f} | {t6c:.4f} |")
    emit()

    # -- crossover: where the far field starts to pay (cold calls, as in describe())
    emit("## Crossover: cold far field against cold exact (305 decimated, Fibonacci spheres)")
    emit()
    emit("Exact time / far-field time at tolerance 1e-6 (far field forced, tree and moments built in the call); "
         "above 1 the far field is faster.  `*`: computed exactly by `mean_value_interpolation` "
         f"(fewer than FAR_FIELD_MIN_FACES = {mv.FAR_FIELD_MIN_FACES} faces or FAR_FIELD_MIN_PAIRS = "
         f"{mv.FAR_FIELD_MIN_PAIRS:.0e} faces x points).")
    emit()
    cross_k = (50, 200, 500, 1500, 3000) if not quick else (200, 3000)
    emit("| faces | " + " | ".join(f"{kk} points" for kk in cross_k) + " |")
    emit("|---:|" + "---:|" * len(cross_k))
    for target in (500, 1000, 2000, 4000, 8000, 16000) if not quick else (1000, 4000):
        Vr, Fr, fr = resample(V, F, target)
        cells = []
        for kk in cross_k:
            Xs = fibonacci_sphere(kk)

            def far_cold(Vr=Vr, Fr=Fr, fr=fr, Xs=Xs):
                mv._cache.clear()
                Vc, Fc, fc, Xc, _ = mv._check_inputs(Vr, Fr, fr, Xs, 1e-6)
                return _bvh.far_field(mv.prepare(Vc, Fc), fc, Xc, 1e-6)

            def exact_cold(Vr=Vr, Fr=Fr, fr=fr, Xs=Xs):
                mv._cache.clear()
                return mean_value_interpolation(Vr, Fr, fr, Xs)

            far_cold()
            tc = interleaved({"exact": exact_cold, "far": far_cold}, 3 if not quick else 1)
            mark = "" if mv.uses_far_field(Fr.shape[0], kk, 1e-6) else "*"
            cells.append(f"{tc['exact'] / tc['far']:.2f}{mark}")
        emit(f"| {Fr.shape[0]} | " + " | ".join(cells) + " |")
    emit()

    # -- growth with template vertices
    emit("## Time against points (model 305, Fibonacci spheres of radius 1)")
    emit()
    emit("| points | exact (s) | exact pairs/s | far 1e-4 warm (s) | far 1e-6 warm (s) |")
    emit("|---:|---:|---:|---:|---:|")
    for n in (100, 250, 500, 1000, 2000, 4000) if not quick else (100, 500):
        Xs = fibonacci_sphere(n)
        tp = interleaved({
            "exact": lambda Xs=Xs: mean_value_interpolation(V, F, f, Xs),
            "4": lambda Xs=Xs: mean_value_interpolation(V, F, f, Xs, tolerance=1e-4),
            "6": lambda Xs=Xs: mean_value_interpolation(V, F, f, Xs, tolerance=1e-6),
        }, 2)
        te, t4, t6 = tp["exact"], tp["4"], tp["6"]
        emit(f"| {n} | {te:.4f} | {n * m / te:.3g} | {t4:.4f} | {t6:.4f} |")
    emit()
    # -- accuracy over benchmark models
    models = VALIDATION_MODELS if not quick else (125, 351)
    emit(f"## Accuracy over {len(models)} benchmark models")
    emit()
    emit(f"Models {', '.join(map(str, models))} (normalized).  Points: the template vertices, 40 surface points "
         "offset by +-1e-2, +-1e-4, +-1e-6 L along the face normal, 40 points at radius 3 and at 10.  Far-field "
         "errors relative to max(|f_hat|, 1e-3 max|f|) against exact; exact against the NumPy reference at 100 "
         "template vertices farther than 1e-6 L from the surface.")
    emit()
    worst = {}
    ref_plain = ref_floor = 0.0
    small_fhat = err_exact = err_ref = 0.0
    n_over = 0
    n_pts = 0
    rng = np.random.default_rng(1)
    for i in models:
        Vm, Fm, fm = model(i)
        Lm = float(np.linalg.norm(Vm.max(0) - Vm.min(0)))
        fi = rng.integers(0, Fm.shape[0], 40)
        bc = rng.dirichlet([1, 1, 1], 40)
        a, b, c = Vm[Fm[fi, 0]], Vm[Fm[fi, 1]], Vm[Fm[fi, 2]]
        p = bc[:, :1] * a + bc[:, 1:2] * b + bc[:, 2:] * c
        nrm = np.cross(b - a, c - a)
        nrm /= np.linalg.norm(nrm, axis=1)[:, None]
        u = rng.normal(size=(40, 3))
        u /= np.linalg.norm(u, axis=1)[:, None]
        offsets = (1e-2, -1e-2, 1e-4, -1e-4, 1e-6, -1e-6)
        parts = {"template": X, "near": np.concatenate([p + s_ * Lm * nrm for s_ in offsets]),
                 "far": np.concatenate([3 * u, 10 * u])}
        Xa = np.concatenate(list(parts.values()))
        kinds = np.concatenate([[k_] * len(v) for k_, v in parts.items()])
        exa = mean_value_interpolation(Vm, Fm, fm, Xa)
        for tol in tols:
            e = rel_err(mean_value_interpolation(Vm, Fm, fm, Xa, tolerance=tol), exa, fm)
            for k_ in parts:
                worst[(tol, k_)] = max(worst.get((tol, k_), 0.0), float(e[kinds == k_].max() / tol))
        sub_i = np.arange(0, k, k // 100)
        d2m, _, _ = igl.point_mesh_squared_distance(X[sub_i], Vm, Fm)
        keep = sub_i[np.sqrt(d2m) > 1e-6 * Lm]
        refm = mean_value_reference(Vm, Fm, fm, X[keep])
        pl = np.abs(exa[: k][keep] - refm) / np.abs(refm)
        ref_plain = max(ref_plain, float(pl.max()))
        ref_floor = max(ref_floor, float(rel_err(exa[: k][keep], refm, fm, floor=1.0).max()))
        over = pl > 1e-10
        n_over += int(over.sum())
        n_pts += keep.size
        if over.any():  # who is off there? extended precision decides
            ld = mv._reference(Vm, Fm, fm, X[keep[over]], np.longdouble)
            small_fhat = max(small_fhat, float((np.abs(refm[over]) / np.abs(fm).max()).max()))
            err_exact = max(err_exact, float((np.abs(exa[: k][keep[over]] - ld) / np.abs(ld)).max()))
            err_ref = max(err_ref, float((np.abs(refm[over] - ld) / np.abs(ld)).max()))
    emit("| tolerance | max error / tol: template vertices | near the surface | far (radius 3, 10) |")
    emit("|---:|---:|---:|---:|")
    for tol in tols:
        emit(f"| {tol:.0e} | {worst[(tol, 'template')]:.2f} | {worst[(tol, 'near')]:.2f} | {worst[(tol, 'far')]:.2f} |")
    emit()
    emit(f"exact vs NumPy reference, {n_pts} points: max relative difference {ref_plain:.2e} ({n_over} above 1e-10); "
         f"relative to max(|f_hat|, max|f|): {ref_floor:.2e}")
    if n_over:
        emit()
        emit(f"The {n_over} points above 1e-10 all have |f_hat| <= {small_fhat:.3f} max|f| (the weights cancel: points "
             f"outside non-convex models).  Against Ju's pseudocode in extended precision (np.longdouble) there, the "
             f"exact kernel is off by at most {err_exact:.1e} relative, the float64 reference by {err_ref:.1e}.")
    emit()
    emit(f"load average at end: {os.getloadavg()[0]:.2f}; total run time {time.perf_counter() - t_start:.0f} s")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, help="write the results as Markdown to this file (e.g. results/perf.md)")
    ap.add_argument("--quick", action="store_true", help="fewer sizes and points (a smoke run)")
    args = ap.parse_args(argv)
    if not (DATA / "off" / "305.off").exists():
        print(f"benchmark data not found at {DATA} (set TEMPLATE_DESCRIPTOR_DATA)", file=sys.stderr)
        return 2
    lines = run(quick=args.quick)
    if args.out:
        cpu = platform.processor() or platform.machine()
        try:
            for line in Path("/proc/cpuinfo").read_text().splitlines():
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
        except OSError:
            pass
        head = [
            "# Mean-value interpolation: speed and accuracy",
            "",
            f"Produced by `python benchmarks/bench_mvc.py --out {args.out}` on "
            f"{datetime.date.today().isoformat()}: {cpu}, {os.cpu_count()} CPUs, numba {numba.__version__}, "
            f"numpy {np.__version__}.  The machine is shared, so absolute times vary by tens of percent between "
            "runs; ratios are measured within one run.",
            "",
        ]
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text("\n".join(head + lines) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
