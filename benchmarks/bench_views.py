"""The views family's time per model for 1k, 10k, 100k and 1M faces, one core.

Run from the repository root::

    python benchmarks/bench_views.py                  # the table on stdout
    python benchmarks/bench_views.py --json out.json
    python benchmarks/bench_views.py --out results/views_speed.md   # the table as Markdown too

The models are bumpy tori of 2 · n_u · n_v triangles (n_u = 2 n_v), made here so that the face counts are exact.
Timed: :func:`template_descriptor.views.views_block` on the mesh (frame from the triangles, the z-buffer along the
seven views at 128² pooled to 64², the thirteen spectra), and the z-buffer alone, after one warm-up call (the
kernels are loaded or compiled first), best of ``--repeats`` runs; one thread (``NUMBA_NUM_THREADS``,
``OPENBLAS_NUM_THREADS`` and ``OMP_NUM_THREADS`` set to 1 before numpy loads).  The issue's goal: at most 50 ms
per 10,000-face model.
"""

from __future__ import annotations

import os

for _v in ("NUMBA_NUM_THREADS", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from datetime import datetime  # noqa: E402

import numpy as np  # noqa: E402

FACES = (1_000, 10_000, 100_000, 1_000_000)
GOAL_MS = 50.0


def bumpy_torus(faces: int) -> tuple[np.ndarray, np.ndarray]:
    """A torus of about ``faces`` triangles (exactly 4 n² for n = round(sqrt(faces / 4))), its tube radius rippled."""
    nv = max(3, int(round(np.sqrt(faces / 4))))
    nu = 2 * nv
    u = np.linspace(0, 2 * np.pi, nu, endpoint=False)
    v = np.linspace(0, 2 * np.pi, nv, endpoint=False)
    U, W = np.meshgrid(u, v, indexing="ij")
    r = 0.35 * (1 + 0.2 * np.sin(5 * U) * np.cos(3 * W))
    X = np.stack([(1 + r * np.cos(W)) * np.cos(U), (1 + r * np.cos(W)) * np.sin(U), 0.6 * r * np.sin(W)], -1)
    V = X.reshape(-1, 3)
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a = i * nv + j
    b = ((i + 1) % nu) * nv + j
    c = ((i + 1) % nu) * nv + (j + 1) % nv
    d = i * nv + (j + 1) % nv
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return V, F.astype(np.int64)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default=None, help="also write the figures here")
    ap.add_argument("--out", default=None, help="also write the table here (Markdown)")
    args = ap.parse_args()

    from template_descriptor import views as vw

    V, F = bumpy_torus(1000)
    vw.views_block(V, F)  # warm-up: load or compile the kernels
    rows = []
    for n in FACES:
        V, F = bumpy_torus(n)
        reps = args.repeats if n < 1_000_000 else max(1, min(args.repeats, 3))
        best_total = best_raster = np.inf
        P = vw.in_frame(V, F)
        mats = vw.view_matrices()
        zoom = vw.fit_zoom(P, F, mats)
        for _ in range(reps):
            t0 = time.perf_counter()
            vw.views_block(V, F)
            t1 = time.perf_counter()
            vw.zbuffer(P, F, mats, zoom, vw.SUPERSAMPLE * vw.RESOLUTION)
            t2 = time.perf_counter()
            best_total = min(best_total, t1 - t0)
            best_raster = min(best_raster, t2 - t1)
        rows.append({"faces": int(len(F)), "ms": 1000 * best_total, "zbuffer_ms": 1000 * best_raster})
    print(f"views family, {vw.tag()} ({vw.width()} values); one core, best of {args.repeats}; "
          f"{platform.processor() or platform.machine()}, Python {platform.python_version()}")
    print(f"{'faces':>10} {'ms/model':>10} {'z-buffer ms':>12}")
    for r in rows:
        print(f"{r['faces']:>10,} {r['ms']:>10.1f} {r['zbuffer_ms']:>12.1f}")
    ten = next(r for r in rows if r["faces"] == 10_000)
    print(f"goal <= {GOAL_MS:.0f} ms per 10k-face model: {'met' if ten['ms'] <= GOAL_MS else 'NOT met'} "
          f"({ten['ms']:.1f} ms)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"tag": vw.tag(), "rows": rows}, f, indent=1)
    if args.out:
        lines = ["# The views family: time per model, one core", "",
                 f"Written by `python benchmarks/bench_views.py --repeats {args.repeats} --out {args.out}` on "
                 f"{datetime.now():%Y-%m-%d %H:%M} ({platform.processor() or platform.machine()}, {os.cpu_count()} "
                 f"CPUs, Python {platform.python_version()}).  Bumpy tori (the script's docstring); best of "
                 f"{args.repeats} runs after a warm-up, one thread.  Recipe `{vw.tag()}`, {vw.width()} values.", "",
                 "| faces | ms per model (frame, z-buffer, spectra) | of which z-buffer (ms) |", "|---:|---:|---:|"]
        lines += [f"| {r['faces']:,} | {r['ms']:.1f} | {r['zbuffer_ms']:.1f} |" for r in rows]
        lines += ["", f"Goal: at most {GOAL_MS:.0f} ms per 10,000-face model: "
                  f"{'met' if ten['ms'] <= GOAL_MS else 'not met'} ({ten['ms']:.1f} ms)."]
        with open(args.out, "w") as f:
            f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
