"""The rotation-invariant sphere family: the icosphere, its harmonics grouped by degree, the energies' invariance."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from template_descriptor import TemplateDescriptor
from template_descriptor import invariant as inv
from template_descriptor.datasets import Dataset
from template_descriptor.descriptor import EnergyBlock
from template_descriptor.features import get_feature
from template_descriptor.io import load_mesh
from template_descriptor.mapping import mean_value_interpolation
from template_descriptor.mesh import Mesh, icosphere, normalize
from template_descriptor.pipeline import describe_model
from template_descriptor.repair import closed_defects, signed_volume


@pytest.mark.parametrize("level, n_vertices", [(0, 12), (1, 42), (3, 642)])
def test_icosphere_counts_and_closure(level, n_vertices):
    S = icosphere(level, radius=2.0)
    assert S.n_vertices == n_vertices == 10 * 4 ** level + 2
    assert S.n_faces == 20 * 4 ** level
    assert closed_defects(S.faces) == []
    np.testing.assert_allclose(np.linalg.norm(S.vertices, axis=1), 2.0, rtol=1e-12)
    # outward orientation: positive signed volume, close to the ball's (4/3)π r³ from below
    vol = signed_volume(S.vertices, S.faces)
    assert 0 < vol < 4 / 3 * np.pi * 8


def test_sphere_harmonics_group_by_degree():
    P, W, lam = inv.sphere_harmonics()
    L = inv.DEGREES
    assert W.shape == (642, L * L) and lam.shape == (L * L,)
    assert abs(lam[0]) < 1e-9
    for l in range(1, L):
        group = lam[l * l:(l + 1) ** 2]
        # the continuous l(l + 1), approached from below as the discrete sphere is coarse at high degree
        assert np.all(group < l * (l + 1) * 1.001) and np.all(group > l * (l + 1) * 0.85), (l, group)
        if l + 1 < L:
            spread, gap = group.max() - group.min(), lam[(l + 1) ** 2] - group.max()
            assert spread < inv.MAX_SPLIT_RATIO * gap, f"degree {l} is not a clean cluster"


def test_coordinate_and_constant_functions_sit_in_their_degrees():
    P, W, _ = inv.sphere_harmonics()
    e = inv.degree_energies(P.T @ W)  # x, y, z: the degree-1 spherical harmonics
    assert np.all(e[:, 1] ** 2 / (e ** 2).sum(axis=1) > 0.9999)
    e0 = inv.degree_energies(np.ones(len(P)) @ W)
    assert e0[0] ** 2 / (e0 ** 2).sum() > 1 - 1e-12
    assert e0[0] == pytest.approx(np.sqrt(4 * np.pi), rel=0.01)  # √area of the unit sphere


def test_degree_energies_keep_the_total_energy():
    c = np.random.default_rng(0).normal(size=(3, 25))
    e = inv.degree_energies(c, 5)
    np.testing.assert_allclose((e ** 2).sum(axis=1), (c ** 2).sum(axis=1), rtol=1e-12)


def test_energies_do_not_depend_on_the_eigensolver_or_the_vertex_order():
    """A cluster's basis is the eigensolver's choice: the icosphere's symmetry makes its eigenvalues exactly
    multiple, so another solver on the vertices in another order picks other bases inside the clusters.  The
    coefficients then differ, the energies of the same function must not."""
    from template_descriptor.harmonics import manifold_harmonics

    S = icosphere(inv.LEVEL)
    P, W, _ = inv.sphere_harmonics()
    np.testing.assert_array_equal(P, S.vertices)
    perm = np.random.default_rng(3).permutation(S.n_vertices)
    inverse = np.argsort(perm)
    n = inv.DEGREES ** 2
    _, phi, R = manifold_harmonics(S.vertices[perm], inverse[S.faces], n, method="dense")
    W2 = (np.asarray(R)[:, None] * phi[:, :n])[inverse]  # back in the icosphere's vertex order
    x, y, z = P.T
    g = np.exp(0.8 * x - 0.3 * y * z + 0.5 * z ** 3) + x * y  # a smooth function with energy in every degree
    c, c2 = g @ W, g @ W2
    assert np.abs(np.abs(c) - np.abs(c2)).max() > 1e-3, "the two bases agree: the test would prove nothing"
    e, e2 = inv.degree_energies(c), inv.degree_energies(c2)
    assert np.all(e > 1e-6)
    np.testing.assert_allclose(e2, e, rtol=1e-7, atol=1e-10)


def _f_hat(M: Mesh) -> np.ndarray:
    S = normalize(M, rotate=False)
    f = get_feature("distance")(S.vertices)
    return mean_value_interpolation(S.vertices, S.faces, f, inv.shell_points(), tolerance=EnergyBlock().tolerance)


def test_energies_are_rotation_invariant_where_plain_coefficients_are_not():
    """Issue 24's criterion: ≤ 1 % relative change over 20 random rotations, without any PCA step; the plain
    coefficients of the same f̂ (no PCA) move far more.  Also invariant to translation and scale (normalization)."""
    M = load_mesh(Dataset.sample().paths[0])
    _, W, _ = inv.sphere_harmonics()
    m, one = W.shape[0], list(inv.RADII).index(1.0)
    def energies(f):  # ‖c_l‖ on every shell, before the block's square root
        return inv.degree_energies(f.reshape(len(inv.RADII), m) / np.asarray(inv.RADII)[:, None] @ W).ravel()

    f0 = _f_hat(M)
    e0, c0 = energies(f0), f0[one * m:(one + 1) * m] @ W
    (lib,), _ = describe_model(M, [EnergyBlock()])
    np.testing.assert_allclose(lib, inv.energy_block(f0), rtol=1e-12, err_msg="the pipeline's block is not "
                               "energy_block(f̂)")
    np.testing.assert_allclose(lib, np.sqrt(e0), rtol=1e-12)
    rel_e, rel_c = [], []
    for i, R in enumerate(Rotation.random(20, random_state=7).as_matrix()):
        V = (M.vertices @ R.T) * (1.0 + 0.5 * i) + i  # rotated, scaled and moved
        f = _f_hat(Mesh(V, M.faces))
        rel_e.append(np.linalg.norm(energies(f) - e0) / np.linalg.norm(e0))
        rel_c.append(np.linalg.norm(f[one * m:(one + 1) * m] @ W - c0) / np.linalg.norm(c0))
    assert max(rel_e) <= 0.01, f"energies moved by up to {100 * max(rel_e):.2f} %"
    assert np.median(rel_c) > 0.2 and np.median(rel_c) > 50 * np.median(rel_e), (np.median(rel_c), np.median(rel_e))


def test_energy_family_through_the_estimator():
    paths = Dataset.sample().paths[:2]
    est = TemplateDescriptor(families=("d2", "energy"), verbose=False)
    res = est.describe_batch(paths)
    X = res.family("energy")
    assert X.shape == (2, inv.DEGREES * len(inv.RADII))
    assert np.all(X >= 0) and np.all(np.isfinite(X))
    assert res.family("d2").shape[1] == est.d2_bins
    assert not np.allclose(X[0], X[1])


def test_index_with_the_energy_family_finds_a_rotated_copy_first(tmp_path):
    """The energies need no PCA: a rotated, scaled copy of a model is found first by an index of the energies
    alone (no D2, which is rotation-invariant on its own)."""
    from template_descriptor.index import ShapeIndex
    from template_descriptor.io import save_mesh

    paths = Dataset.sample().paths[:8]
    idx = ShapeIndex.build(paths, families=["energy"], cache_dir=tmp_path / "c", verbose=False)
    assert idx.dim == inv.DEGREES * len(inv.RADII)
    M = load_mesh(paths[3])
    R = Rotation.from_euler("xyz", [40, -70, 15], degrees=True).as_matrix()
    q = tmp_path / "rotated.off"
    save_mesh(q, Mesh(M.vertices @ R.T * 3.0, M.faces))
    hits = idx.query(q, k=3)
    assert hits[0].name == paths[3].stem


def test_template_blocks_stay_pca_aligned_beside_energy_blocks():
    """describe_model gives the energies the unrotated model and the template blocks the PCA-aligned one."""
    from template_descriptor.descriptor import TemplateBlock
    from template_descriptor.template import Template

    M = load_mesh(Dataset.sample().paths[1])
    T = TemplateBlock(Template.load("sphere"))
    (alone,), _ = describe_model(M, [T])
    (t, e), _ = describe_model(M, [T, EnergyBlock()])
    np.testing.assert_array_equal(t, alone)
    np.testing.assert_allclose(e, inv.energy_block(_f_hat(M)), rtol=1e-12)
