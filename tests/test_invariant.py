"""The rotation-invariant sphere family: the icosphere, its harmonics grouped by degree, and the energies' invariance."""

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
            assert lam[(l + 1) ** 2] - group.max() > 4 * (group.max() - group.min()), f"degree {l} not a clean cluster"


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


def test_energy_block_does_not_depend_on_the_basis_inside_a_degree():
    """A cluster's basis is the eigensolver's choice (and the machine's); any orthonormal change of it keeps the block."""
    _, W, _ = inv.sphere_harmonics()
    rng = np.random.default_rng(1)
    f_hat = rng.uniform(0.5, 1.5, size=len(inv.RADII) * W.shape[0])
    Q = np.eye(W.shape[1])
    for l in range(inv.DEGREES):
        s = slice(l * l, (l + 1) ** 2)
        Q[s, s] = Rotation.random(random_state=l).as_matrix() if l == 1 else np.linalg.qr(
            rng.normal(size=(2 * l + 1, 2 * l + 1)))[0]
    G = f_hat.reshape(len(inv.RADII), -1) / np.asarray(inv.RADII)[:, None]
    again = np.sqrt(inv.degree_energies(G @ W @ Q)).ravel()
    np.testing.assert_allclose(inv.energy_block(f_hat), again, rtol=1e-12)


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
    f0 = _f_hat(M)
    e0, c0 = inv.energy_block(f0), f0[one * m:(one + 1) * m] @ W
    (lib,), _ = describe_model(M, [EnergyBlock()])
    np.testing.assert_allclose(lib, e0, rtol=1e-12, err_msg="the pipeline's block is not energy_block(f̂)")
    rel_e, rel_c = [], []
    for i, R in enumerate(Rotation.random(20, random_state=7).as_matrix()):
        V = (M.vertices @ R.T) * (1.0 + 0.5 * i) + i  # rotated, scaled and moved
        f = _f_hat(Mesh(V, M.faces))
        rel_e.append(np.linalg.norm(inv.energy_block(f) - e0) / np.linalg.norm(e0))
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
    """The energies need no PCA: a rotated copy of a model is found first by an index of energies and D2 alone."""
    from template_descriptor.index import ShapeIndex
    from template_descriptor.io import save_mesh

    paths = Dataset.sample().paths[:8]
    idx = ShapeIndex.build(paths, families=["energy", "d2"], cache_dir=tmp_path / "c", verbose=False)
    assert idx.dim == inv.DEGREES * len(inv.RADII) + TemplateDescriptor().d2_bins
    M = load_mesh(paths[3])
    R = Rotation.from_euler("xyz", [40, -70, 15], degrees=True).as_matrix()
    q = tmp_path / "rotated.off"
    save_mesh(q, Mesh(M.vertices @ R.T * 3.0, M.faces))
    hits = idx.query(q, k=3)
    assert hits[0].name == paths[3].stem
