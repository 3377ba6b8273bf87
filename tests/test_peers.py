"""Tests of the peer descriptors (Shape-DNA, D2) against known truths."""

from __future__ import annotations

import math

import numpy as np
import pytest

from template_descriptor.errors import MeshError
from template_descriptor.mesh import Mesh, normalize
from template_descriptor.peers import WEIGHTINGS, d2_histogram, reweight_spectrum, shape_dna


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


def test_a_coarse_mesh_is_refined_on_the_same_surface():
    """A 12-vertex icosahedron has 11 non-zero eigenvalues; Shape-DNA refines it at the edge midpoints, which
    keeps the surface, so the icosahedron and its once-subdivided copy give the same descriptor, and the
    refined polyhedron's spectrum lies near the sphere's (it is inscribed in it: 4π l(l+1) within 25 %)."""
    from template_descriptor.mesh import subdivide_midpoints

    ico = icosphere(0)
    lam = shape_dna(ico, n=20, weighting="raw")
    V2, F2 = subdivide_midpoints(ico.vertices, ico.faces)
    np.testing.assert_allclose(shape_dna(Mesh(V2, F2), n=20, weighting="raw"), lam, rtol=1e-9)
    expected = np.concatenate([np.full(2 * l + 1, 4 * math.pi * l * (l + 1)) for l in (1, 2, 3, 4)])[:20]
    np.testing.assert_allclose(lam, expected, rtol=0.25)
    T = Mesh(ico.vertices, np.vstack([ico.faces, [[0, 11, 2]]]))  # a fin on edge (0, 11): non-manifold
    assert np.isfinite(shape_dna(T, n=20)).all()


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
