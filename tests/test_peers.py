"""Tests of the peer descriptors (Shape-DNA, D2) against known truths."""

from __future__ import annotations

import math

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from template_descriptor import peers
from template_descriptor.errors import MeshError
from template_descriptor.mesh import Mesh, normalize, subdivide_midpoints
from template_descriptor.peers import WEIGHTINGS, d2_histogram, reweight_spectrum, shape_dna

#: Seeds of the perturbations that make a test behave like another machine (:func:`other_machine`).
MACHINES = range(20)


def icosphere(level: int) -> Mesh:
    """Unit icosphere: the icosahedron subdivided 4:1 `level` times, vertices projected to the sphere."""
    t = (1 + 5**0.5) / 2
    V = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
         [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]  # fmt: skip
    F = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
         [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
         [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]  # fmt: skip
    V = [np.array(v, float) / np.linalg.norm(v) for v in V]
    for _ in range(level):
        mid: dict = {}

        def midpoint(i, j, mid=mid):
            key = (min(i, j), max(i, j))
            if key not in mid:
                m = V[i] + V[j]
                V.append(m / np.linalg.norm(m))
                mid[key] = len(V) - 1
            return mid[key]

        new = []
        for a, b, c in F:
            ab, bc, ca = midpoint(a, b), midpoint(b, c), midpoint(c, a)
            new += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        F = new
    return Mesh(np.array(V), np.array(F))


def grid_surface(nu: int, nv: int, point, *, wrap_v: bool) -> Mesh:
    """The triangulated (u, v) grid of a surface point(u, v), u in [0, 1) around (closed), v along (closed if
    wrap_v); every quad cut on the same diagonal, so the grid's translations are symmetries of the mesh."""
    mv = nv if wrap_v else nv + 1
    u, v = np.meshgrid(np.arange(nu) / nu, np.arange(mv) / nv, indexing="ij")
    V = point(u.ravel(), v.ravel())
    idx = np.arange(nu * mv).reshape(nu, mv)
    a = idx
    b = np.roll(idx, -1, axis=0)
    c, d = np.roll(a, -1, axis=1), np.roll(b, -1, axis=1)
    if not wrap_v:
        a, b, c, d = (x[:, :-1] for x in (a, b, c, d))
    F = np.vstack([np.column_stack([a.ravel(), b.ravel(), d.ravel()]),
                   np.column_stack([a.ravel(), d.ravel(), c.ravel()])])
    return Mesh(V, F)


def cylinder() -> Mesh:
    """An open tube of radius 1 and height 2, 24 vertices round by 11 rings (264 vertices)."""
    return grid_surface(24, 10, lambda u, v: np.column_stack([np.cos(2 * np.pi * u), np.sin(2 * np.pi * u), 2 * v]),
                        wrap_v=False)


def torus() -> Mesh:
    """A ring torus, radii 2 and 0.7, on a 24 × 10 grid (240 vertices)."""
    def point(u, v):
        r = 2 + 0.7 * np.cos(2 * np.pi * v)
        return np.column_stack([r * np.cos(2 * np.pi * u), r * np.sin(2 * np.pi * u), 0.7 * np.sin(2 * np.pi * v)])
    return grid_surface(24, 10, point, wrap_v=True)


def cube(m: int = 6) -> Mesh:
    """The unit cube's surface, each face an m × m grid of squares cut into triangles (6 m² + 2 vertices)."""
    g = np.linspace(0.0, 1.0, m + 1)
    Vs, Fs = [], []
    for axis in range(3):
        for side in (0.0, 1.0):
            s, t = np.meshgrid(g, g, indexing="ij")
            P = np.insert(np.column_stack([s.ravel(), t.ravel()]), axis, side, axis=1)
            i = np.arange((m + 1) ** 2).reshape(m + 1, m + 1)
            a, b, c, d = i[:-1, :-1], i[1:, :-1], i[:-1, 1:], i[1:, 1:]
            F = np.vstack([np.column_stack([a.ravel(), b.ravel(), d.ravel()]),
                           np.column_stack([a.ravel(), d.ravel(), c.ravel()])])
            if (axis == 1) == (side == 1.0):  # outward
                F = F[:, ::-1]
            Fs.append(F + sum(len(v) for v in Vs))
            Vs.append(P)
    V = np.vstack(Vs)
    key = np.round(V * m).astype(np.int64)  # weld the shared edges
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return Mesh(V[first], inv.ravel()[np.vstack(Fs)])


def other_machine(mesh: Mesh, seed: int, monkeypatch) -> Mesh:
    """The mesh as another machine's rounding hands it to a numerical method: the vertices in another order and
    ARPACK started from another vector (:data:`~template_descriptor.peers._START_SEED` ``1 + seed``); for odd
    seeds the coordinates also off by 1e-12 relative.  Only half are jittered: the jitter breaks a symmetric
    mesh's exact (bitwise) symmetry, under which main's unchecked ARPACK skipped a copy of a repeated eigenvalue
    on 6 to 15 of 20 seeds (icospheres), and with it on none."""
    rng = np.random.default_rng(seed)
    p = rng.permutation(mesh.n_vertices)
    V = mesh.vertices[p]
    if seed % 2:
        V = V * (1.0 + 1e-12 * rng.standard_normal(V.shape))
    monkeypatch.setattr(peers, "_START_SEED", 1 + seed)
    return Mesh(V, np.argsort(p)[mesh.faces])


def dense_spectrum(mesh: Mesh, n: int, extra: int = 0) -> np.ndarray:
    """The n + 1 + extra smallest eigenvalues (the zero one first) of the pencil of ``shape_dna(mesh, n)`` (a
    closed connected mesh: cotangent L, Voronoi M, unit area, refined as it refines a coarse mesh) by a dense
    generalized solve, which cannot skip one."""
    import igl
    import scipy.linalg

    V, F = mesh.vertices / np.sqrt(mesh.area), mesh.faces
    k = n + 1
    while V.shape[0] < peers.REFINE_BELOW * k:
        V, F = subdivide_midpoints(V, F)
    L = -igl.cotmatrix(V, F)
    d = 1.0 / np.sqrt(igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI).diagonal())  # M is diagonal: L φ = λ M φ
    C = d[:, None] * L.toarray() * d[None, :]  # is C ψ = λ ψ with ψ = M^½ φ, the same eigenvalues
    with threadpool_limits(1):  # (two BLAS threads on two busy cores take ten times as long)
        return scipy.linalg.eigh(C, eigvals_only=True, subset_by_index=[0, k + extra - 1], driver="evr")


def multiplicities(lam: np.ndarray, rtol: float = 1e-6) -> list[int]:
    """The sizes of the groups of equal eigenvalues (within rtol) of a sorted spectrum, in order."""
    cuts = np.flatnonzero(np.diff(lam) > rtol * np.abs(lam[1:])) + 1
    return np.diff(np.concatenate([[0], cuts, [lam.size]])).tolist()


SPHERE = icosphere(3)  # 642 vertices, 1280 faces
FINE_SPHERE = icosphere(4)  # 2562 vertices, 5120 faces


def _random_rotation(seed: int) -> np.ndarray:
    Q, R = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    return Q if np.linalg.det(Q) > 0 else -Q


def test_icosphere_is_closed_unit_sphere():
    assert SPHERE.n_vertices == 642 and SPHERE.n_faces == 1280
    assert np.allclose(np.linalg.norm(SPHERE.V, axis=1), 1.0)
    assert SPHERE.area == pytest.approx(4 * math.pi, rel=0.01)
    assert FINE_SPHERE.n_vertices == 2562 and FINE_SPHERE.area == pytest.approx(4 * math.pi, rel=0.002)


def test_shape_dna_of_sphere_matches_spherical_harmonics():
    lam = shape_dna(FINE_SPHERE, n=15, weighting="raw")
    assert lam.shape == (15,) and np.all(np.diff(lam) >= 0)
    # Unit sphere: λ = l(l+1), area 4π, so λ·A = 4π l(l+1) with multiplicity 2l + 1.
    # (Measured discretization error at this resolution: 0.5 % at l = 3; 2 % one level coarser.)
    expected = np.concatenate([np.full(2 * l + 1, 4 * math.pi * l * (l + 1)) for l in (1, 2, 3)])
    np.testing.assert_allclose(lam, expected, rtol=0.007)
    # the groups 3, 5, 7 are tight and well apart from each other
    for lo, hi in ((0, 3), (3, 8), (8, 15)):
        group = lam[lo:hi]
        assert (group.max() - group.min()) / group.mean() < 0.003
    assert lam[3] / lam[2] > 2.5 and lam[8] / lam[7] > 1.6


def test_shape_dna_weightings():
    raw = shape_dna(SPHERE, n=12, weighting="raw")
    np.testing.assert_allclose(shape_dna(SPHERE, n=12), raw / np.arange(1, 13), rtol=1e-12)  # default: λ·A / i
    np.testing.assert_allclose(shape_dna(SPHERE, n=12, weighting="log"), np.log(raw), rtol=1e-12)
    assert WEIGHTINGS[0] == "index"
    # one row or many
    np.testing.assert_allclose(reweight_spectrum(np.vstack([raw, 2 * raw]))[1], 2 * raw / np.arange(1, 13))
    with pytest.raises(ValueError, match="weighting must be one of"):
        shape_dna(SPHERE, weighting="sqrt")
    with pytest.raises(ValueError, match="positive eigenvalues"):
        reweight_spectrum([0.0, 1.0], "log")


def test_index_weighting_is_lapys_reweight_ev():
    shapedna = pytest.importorskip("lapy.shapedna")
    raw = shape_dna(SPHERE, n=10, weighting="raw")
    np.testing.assert_allclose(reweight_spectrum(raw, "index"), shapedna.reweight_ev(raw), rtol=1e-15)


@pytest.mark.slow
@pytest.mark.parametrize("model", [1, 41, 201, 351])  # human, glasses, plier, bearing (20 zero-area faces)
def test_shape_dna_agrees_with_lapy_on_benchmark_models(watertight, model):
    lapy = pytest.importorskip("lapy")
    from template_descriptor.io import load_mesh

    m = load_mesh(watertight / "off" / f"{model}.off")
    ours = shape_dna(m, n=20, weighting="raw")
    T = lapy.TriaMesh(m.vertices, m.faces)
    # lapy with a lumped (diagonal) mass matrix is the same discretization up to the lumping
    # (barycentric there, Voronoi here). Measured on these four models: at most 0.13 % apart.
    ev, _ = lapy.Solver(T, lump=True).eigs(k=21)
    np.testing.assert_allclose(ours, ev[1:] * T.area(), rtol=3e-3)
    # lapy's default, the consistent mass matrix, gives slightly larger eigenvalues, the more so the
    # higher the index. Measured: at most 2.1 %, median at most 0.75 %, the first five within 0.4 %.
    ev, _ = lapy.Solver(T).eigs(k=21)
    rel = np.abs(ours - ev[1:] * T.area()) / (ev[1:] * T.area())
    assert rel.max() < 0.03 and np.median(rel) < 0.01 and rel[:5].max() < 0.006


def test_shape_dna_invariant_to_rotation_scale_translation():
    rng = np.random.default_rng(5)
    V = SPHERE.V * np.array([1.0, 0.7, 0.4]) + 0.05 * rng.normal(size=SPHERE.V.shape)  # an irregular blob
    base = shape_dna((V, SPHERE.F), n=20)
    moved = shape_dna((3.7 * V @ _random_rotation(1).T + [4.0, -2.0, 9.0], SPHERE.F), n=20)
    np.testing.assert_allclose(moved, base, rtol=1e-7)
    np.testing.assert_array_equal(shape_dna((V, SPHERE.F), n=20), base)  # reproducible bit for bit
    # and it sees shape: the blob differs from the sphere by far more than that
    assert np.abs(base - shape_dna(SPHERE, n=20)).max() / base.max() > 0.05


def test_shape_dna_skips_one_zero_per_component_and_degenerate_faces():
    one = icosphere(2)
    two = Mesh(np.vstack([one.V, one.V * 0.5 + [5.0, 0, 0]]), np.vstack([one.F, one.F + one.n_vertices]))
    lam = shape_dna(two, n=6)
    assert lam[0] > 1.0  # both constant functions skipped
    # Copy one face as a zero-area sliver (three collinear points) glued nowhere: it is ignored.
    V = np.vstack([one.V, [[2.0, 0, 0], [3.0, 0, 0], [4.0, 0, 0]]])
    F = np.vstack([one.F, [[one.n_vertices, one.n_vertices + 1, one.n_vertices + 2]]])
    np.testing.assert_allclose(shape_dna((V, F), n=6), shape_dna(one, n=6), rtol=1e-9)


def test_shape_dna_closed_mesh_with_zero_area_face():
    # Split a face abc at the midpoint m of ab and close the T-junction with the collinear
    # face (b, m, a), as in Watertight 351.off: still closed and manifold, one face of zero area.
    from template_descriptor.mesh import is_closed_manifold

    V, F = SPHERE.V, SPHERE.F
    a, b, c = F[0]
    m = V.shape[0]
    V2 = np.vstack([V, (V[a] + V[b]) / 2])
    F2 = np.vstack([F[1:], [[a, m, c], [m, b, c], [b, m, a]]])
    assert is_closed_manifold(F2) and Mesh(V2, F2).face_areas().min() < 1e-15
    lam = shape_dna((V2, F2), n=8)
    assert np.all(np.isfinite(lam))
    np.testing.assert_allclose(lam, shape_dna(SPHERE, n=8), rtol=0.02)


def test_a_coarse_mesh_is_refined_on_the_same_surface(monkeypatch):
    """A 12-vertex icosahedron has 11 non-zero eigenvalues; Shape-DNA refines it at the edge midpoints, which
    keeps the surface, so the icosahedron and its once-subdivided copy give the same descriptor, on this machine
    and as others would compute it (:func:`other_machine`), and the refined polyhedron's spectrum lies near the
    sphere's (it is inscribed in it: 4π l(l+1) within 25 %)."""
    ico = icosphere(0)
    lam = shape_dna(ico, n=20, weighting="raw")
    sub = Mesh(*subdivide_midpoints(ico.vertices, ico.faces))
    np.testing.assert_allclose(shape_dna(sub, n=20, weighting="raw"), lam, rtol=1e-9)
    assert multiplicities(lam) == [3, 5, 3, 4, 5]  # every copy (a Lanczos run that stops early has 4 of the last 5)
    bad = []
    for seed in MACHINES:
        with monkeypatch.context() as m:
            got = [shape_dna(other_machine(mesh, seed, m), n=20, weighting="raw") for mesh in (ico, sub)]
        if not all(np.allclose(g, lam, rtol=1e-9, atol=0) for g in got):
            bad.append(seed)
    assert not bad, f"seeds {bad} of {len(MACHINES)} give another spectrum"
    expected = np.concatenate([np.full(2 * l + 1, 4 * math.pi * l * (l + 1)) for l in (1, 2, 3, 4)])[:20]
    np.testing.assert_allclose(lam, expected, rtol=0.25)
    T = Mesh(ico.vertices, np.vstack([ico.faces, [[0, 11, 2]]]))  # a fin on edge (0, 11): non-manifold
    assert np.isfinite(shape_dna(T, n=20)).all()


def _permuted(mesh: Mesh, seed: int = 0) -> Mesh:
    p = np.random.default_rng(seed).permutation(mesh.n_vertices)
    return Mesh(mesh.vertices[p], np.argsort(p)[mesh.faces])


#: Shapes whose Laplacian has repeated eigenvalues (their symmetry groups have irreducible representations
#: of dimension 2 to 5): the spectrum is complete only with every copy.
SYMMETRIC = {
    "icosphere-2": lambda: icosphere(2),  # refined by shape_dna (162 < 210 vertices), as by dense_spectrum
    "icosphere-3": lambda: SPHERE,
    "icosphere-4-permuted": lambda: _permuted(FINE_SPHERE),
    "cylinder": cylinder,
    "torus": torus,
    "cube": cube,
    "subdivided-icosahedron": lambda: Mesh(*subdivide_midpoints(icosphere(0).vertices, icosphere(0).faces)),
}


@pytest.mark.parametrize("name", list(SYMMETRIC))
def test_shape_dna_has_every_copy_of_every_repeated_eigenvalue(name, monkeypatch):
    """Shape-DNA is the dense generalized eigensolve's spectrum of the same pencil, multiplicities included, on
    symmetric shapes, as 20 other machines would compute it (permuted, jittered, another ARPACK start).  The
    tolerance 1e-8 is 10⁴ times the relative change a 1e-12 jitter makes; a skipped copy moves the spectrum
    from its index on by the gap to the next eigenvalue (0.15 % and more here)."""
    n = 20
    mesh = SYMMETRIC[name]()
    ref = dense_spectrum(mesh, n, extra=5)[1:]  # the zero skipped; five beyond n, so the last group is seen whole
    want = ref[:n]
    groups = multiplicities(ref)
    assert max(multiplicities(want)) >= 2, groups  # a shape with repeated eigenvalues among the n
    bad = {}
    for seed in [None, *MACHINES]:  # this machine, then the others
        with monkeypatch.context() as m:
            lam = shape_dna(mesh if seed is None else other_machine(mesh, seed, m), n=n, weighting="raw")
        if multiplicities(lam) != multiplicities(want) or not np.allclose(lam, want, rtol=1e-8, atol=0):
            bad[seed] = multiplicities(lam)
    assert not bad, (f"{len(bad)} of {len(MACHINES) + 1} machines (None: this one) miss a copy: multiplicities "
                     f"{bad}, dense {multiplicities(want)} (groups up to n + 5: {groups})")


def test_the_inertia_count_is_the_dense_count():
    """_count_below (negative pivots of L − σM) counts the eigenvalues below σ as the dense solve does, between
    the groups of repeated eigenvalues and inside them, on a shape with symmetry and under its permutation."""
    import igl
    import scipy.sparse.linalg as sla

    for mesh in (cube(), _permuted(SPHERE, 3)):
        V = mesh.vertices / np.sqrt(mesh.area)
        L = (-igl.cotmatrix(V, mesh.faces)).tocsc()
        M = igl.massmatrix(V, mesh.faces, igl.MASSMATRIX_TYPE_VORONOI).tocsc()
        order = np.argsort(sla.splu(L - peers.SHIFT * M, permc_spec="MMD_AT_PLUS_A").perm_c)
        ref = dense_spectrum(mesh, 20, extra=9)
        gaps = np.flatnonzero(np.diff(ref) > 1e-6 * ref[1:])  # between groups: a σ far from any eigenvalue
        for sigma in np.concatenate([(ref[gaps] + ref[gaps + 1]) / 2, ref[1:] * (1 + peers.COUNT_MARGIN)]):
            assert peers._count_below(L, M, sigma, order) == np.count_nonzero(ref < sigma), sigma
    assert peers._count_below(L, M, 0.5 * ref[1], order) == 1  # the constant function only


def test_shape_dna_recovers_a_skipped_eigenvalue(monkeypatch):
    """Where ARPACK returns too few copies of a repeated eigenvalue, the inertia count sees it and shape_dna asks
    again: an eigensolver that drops the largest Ritz value it found is overruled."""
    import scipy.sparse.linalg as sla

    calls = []
    eigsh = sla.eigsh

    def skipping(*args, **kw):
        lam = np.sort(eigsh(*args, **kw))
        calls.append(kw["k"])
        if len(calls) == 1:  # the first answer drops a copy of the five-fold 243.6 and has the next instead
            lam = np.sort(np.concatenate([np.delete(lam, 17), eigsh(*args, **{**kw, "k": kw["k"] + 2})[-1:]]))
        return lam

    monkeypatch.setattr(sla, "eigsh", skipping)
    lam = shape_dna(SPHERE, n=20, weighting="raw")
    np.testing.assert_allclose(lam, dense_spectrum(SPHERE, 20)[1:], rtol=1e-9)
    assert len(calls) == 2 and calls[1] > calls[0], calls


def test_shape_dna_errors():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    tet = Mesh(V, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]))
    assert shape_dna(tet, n=3).shape == (3,)
    with pytest.raises(ValueError, match="positive"):
        shape_dna(tet, n=0)


def test_d2_sums_to_one_and_is_deterministic():
    h = d2_histogram(SPHERE, bins=64, n_pairs=50_000, seed=3)
    assert h.shape == (64,) and np.all(h >= 0)
    assert h.sum() == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(h, d2_histogram(SPHERE, bins=64, n_pairs=50_000, seed=3))
    assert not np.array_equal(h, d2_histogram(SPHERE, bins=64, n_pairs=50_000, seed=4))


def test_d2_of_sphere_matches_the_analytic_density():
    # Chord length of two uniform points on the unit sphere: density d/2 on [0, 2], mean 4/3.
    bins, r_max = 32, 1.5
    h = d2_histogram(SPHERE, bins=bins, n_pairs=400_000, seed=0, r_max=r_max)
    edges = np.linspace(0, r_max, bins + 1) * (4 / 3)  # in units of the true mean distance
    expected = np.diff(np.clip(edges, 0, 2) ** 2 / 4)
    np.testing.assert_allclose(h, expected, atol=0.004)


def test_d2_invariant_to_rotation_scale_translation():
    rng = np.random.default_rng(7)
    V = SPHERE.V * np.array([1.0, 0.6, 0.3]) + 0.03 * rng.normal(size=SPHERE.V.shape)
    h = d2_histogram((V, SPHERE.F), n_pairs=60_000)
    moved = d2_histogram((2.5 * V @ _random_rotation(2).T + [1.0, 2.0, 3.0], SPHERE.F), n_pairs=60_000)
    np.testing.assert_allclose(moved, h, atol=1e-4)  # same seed: the same samples, moved
    assert np.abs(h - d2_histogram(SPHERE, n_pairs=60_000)).sum() > 0.1  # but not blind to shape


def test_d2_overflow_goes_to_last_bin_and_errors():
    h = d2_histogram(normalize(SPHERE), bins=10, n_pairs=20_000, r_max=1.0)
    assert h.sum() == pytest.approx(1.0) and h[-1] > 0.3  # chords beyond the mean pile up at the end
    with pytest.raises(ValueError, match="bins"):
        d2_histogram(SPHERE, bins=0)
    with pytest.raises(ValueError, match="r_max"):
        d2_histogram(SPHERE, r_max=-1.0)
    with pytest.raises(MeshError, match="Mesh or a"):
        d2_histogram(np.zeros((3, 3)))


def test_shape_dna_weighting_is_a_parameter_of_the_descriptor():
    from template_descriptor.estimator import TemplateDescriptor
    from template_descriptor.params import SHAPE_DNA_WEIGHTINGS

    assert SHAPE_DNA_WEIGHTINGS == WEIGHTINGS
    raw = TemplateDescriptor(families=["shape-dna"], shape_dna_weighting="raw", verbose=False)
    default = TemplateDescriptor(families=["shape-dna"], verbose=False)
    assert default.shape_dna_weighting == "index"
    assert raw.identity() != default.identity()  # part of the cache key and of the .npz params
    np.testing.assert_allclose(default.describe_one(SPHERE), raw.describe_one(SPHERE) / np.arange(1, 21), rtol=1e-12)
    with pytest.raises(ValueError, match="shape_dna_weighting"):
        TemplateDescriptor(shape_dna_weighting="sqrt")


def test_d2_matches_its_numpy_definition():
    # the compiled sampler and distances give the bits of the NumPy formulation of the same draws
    M = normalize(FINE_SPHERE)
    V, F = M.vertices, M.faces
    areas = M.face_areas()
    cum = np.cumsum(areas)  # every face has positive area

    def numpy_samples(m, rng):
        u = rng.random(m) * cum[-1]
        fi = np.minimum(np.searchsorted(cum, u, side="right"), F.shape[0] - 1)
        r = rng.random((m, 2))
        s = np.sqrt(r[:, 0])
        a, b, c = (V[F[fi, j]] for j in range(3))
        return (1.0 - s)[:, None] * a + (s * (1.0 - r[:, 1]))[:, None] * b + (s * r[:, 1])[:, None] * c

    n_pairs, bins = 300_000, 32  # two chunks of 2^18 pairs, the second partial
    rng = np.random.default_rng(7)
    d = []
    for start in range(0, n_pairs, 1 << 18):
        m = min(1 << 18, n_pairs - start)
        p = numpy_samples(m, rng)
        q = numpy_samples(m, rng)
        d.append(np.sqrt(((p - q) ** 2).sum(axis=1)))
    r = np.concatenate(d)
    r = r / r.mean()
    expect = np.bincount(np.minimum((r * (bins / 4.0)).astype(np.int64), bins - 1), minlength=bins) / n_pairs
    np.testing.assert_array_equal(d2_histogram(M, bins=bins, n_pairs=n_pairs, seed=7), expect)


def test_a_spectrum_arpack_cannot_complete_is_taken_loudly_not_refused(monkeypatch, caplog):
    """Where the count never agrees (slivers; before pieces were solved apart, the cluster of 164 zero eigenvalues
    of shapedb-dev's m1713, a door of 164 pieces), the last answer is returned with a warning: the model keeps
    its Shape-DNA instead of being refused.  A count that cannot be taken (a zero pivot) leaves ARPACK's first
    answer standing, with no retry."""
    want = shape_dna(SPHERE, n=20, weighting="raw")
    monkeypatch.setattr(peers, "_count_below", lambda L, M, sigma, order: 10**6)
    with caplog.at_level("WARNING", logger="template_descriptor.peers"):
        got = shape_dna(SPHERE, n=20, weighting="raw")
    assert got.shape == (20,) and np.all(np.isfinite(got))
    np.testing.assert_allclose(got, want, rtol=1e-8)  # the retries asked for more: the same smallest 20
    assert any("inertia count" in r.getMessage() for r in caplog.records if r.levelname == "WARNING")
    import scipy.sparse.linalg as sla

    calls, eigsh = [], sla.eigsh
    monkeypatch.setattr(sla, "eigsh", lambda *a, **kw: calls.append(kw["k"]) or eigsh(*a, **kw))
    monkeypatch.setattr(peers, "_count_below", lambda L, M, sigma, order: None)
    assert np.all(np.isfinite(shape_dna(SPHERE, n=20, weighting="raw"))) and calls == [21]


def test_a_mesh_of_many_pieces_has_the_spectrum_of_the_whole_pencil():
    """A model of many pieces (a door of 164 parts, say): its L and M are block diagonal, so its spectrum is the
    union of the pieces', each solved on its own (densely for small ones).  Checked against one dense solve of
    the whole pencil: 6 copies of a large icosahedron (each of its eigenvalues 6 times over), two spheres
    of different size and a cube (pieces above :data:`~template_descriptor.peers.DENSE_BELOW`, by ARPACK), in
    shuffled vertex order.  Every eigenvalue and every multiplicity must agree, the zero ones (one a piece) left
    out."""
    import igl
    import scipy.linalg

    ico = icosphere(0)  # 12 vertices
    pieces = [Mesh(ico.vertices * 1.5 + [4.0 * (i + 1), 0.0, 0.0], ico.faces) for i in range(6)]
    pieces += [SPHERE, Mesh(icosphere(3).vertices * 0.6 + [0.0, 3.0, 0.0], SPHERE.faces),
               Mesh(cube(8).vertices + [0.0, 0.0, 3.0], cube(8).faces)]
    V = np.vstack([p.vertices for p in pieces])
    F = np.vstack([p.faces + sum(q.n_vertices for q in pieces[:i]) for i, p in enumerate(pieces)])
    perm = np.random.default_rng(3).permutation(len(V))
    whole = Mesh(V[perm], np.argsort(perm)[F])
    assert whole.n_vertices > peers.REFINE_BELOW * (20 + len(pieces))  # not refined: the same pencil below
    n = 20
    got = shape_dna(whole, n=n, weighting="raw")
    Vu = whole.vertices / np.sqrt(whole.area)
    L = -igl.cotmatrix(Vu, whole.faces).toarray()
    m = igl.massmatrix(Vu, whole.faces, igl.MASSMATRIX_TYPE_VORONOI).diagonal()
    with threadpool_limits(1):
        ref = scipy.linalg.eigh(L / np.sqrt(np.outer(m, m)), eigvals_only=True,
                                subset_by_index=[0, len(pieces) + n - 1])
    np.testing.assert_allclose(got, ref[len(pieces):], rtol=1e-9)
    values, counts = np.unique(np.round(got, 6), return_counts=True)
    assert counts[0] == 18, (values, counts)  # the largest pieces' first eigenvalue, 6 × 3 times
