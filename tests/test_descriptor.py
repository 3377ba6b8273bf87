"""The descriptor: self-description, concatenation, invariances, batches and the cache."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from template_descriptor import Template, TemplateDescriptor, describe
from template_descriptor.descriptor import TemplateBlock, describe_blocks, map_feature
from template_descriptor.errors import MeshError
from template_descriptor.io import load_mesh
from template_descriptor.mesh import Mesh, normalize, sphere_mesh


@pytest.fixture(scope="module")
def sphere_T():
    return Template.load("sphere")


@pytest.fixture(scope="module")
def model():
    from template_descriptor.datasets import Dataset

    return load_mesh(Dataset.sample().paths[0])


def test_template_describes_itself_as_unit_vector(sphere_T):
    """g = f̂ / f_T ≡ 1 by the Lagrange property, so FV = (1, 0, …, 0)."""
    FV = describe(sphere_T.mesh, sphere_T)
    expected = np.zeros(20)
    expected[0] = 1
    np.testing.assert_allclose(FV, expected, atol=1e-9)


def test_unit_function_expands_to_unit_vector(sphere_T):
    np.testing.assert_allclose(sphere_T.expand(np.ones(sphere_T.n_vertices)), np.eye(20)[0], atol=1e-12)


def test_concatenation_matches_blocks(model, sphere_T):
    other = Template(normalize(sphere_mesh(300)), "sphere300", n_harmonics=8)
    both = describe(model, [sphere_T, other])
    assert both.shape == (28,)
    np.testing.assert_allclose(both[:20], describe(model, sphere_T), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(both[20:], describe(model, other), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("mapping", ["mean-value", "shepard", "projection"])
def test_descriptor_invariant_to_similarity(model, sphere_T, mapping):
    R = Rotation.random(random_state=3).as_matrix()
    moved = Mesh(2.5 * model.V @ R.T + [1.0, -2.0, 0.5], model.F)
    a = describe(model, sphere_T, mapping)
    b = describe(moved, sphere_T, mapping)
    # normalization is exact to ~1e-12, Shepard samples are drawn on the same faces with the same seed
    np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-7)


def test_mean_value_of_sphere_inside_sphere(sphere_T):
    """A sphere model gives f ≡ r on its surface; mean-value reproduces constants, so g = r / f_T."""
    S = normalize(sphere_mesh(800))
    f_hat = map_feature(S, sphere_T, "mean-value")
    np.testing.assert_allclose(f_hat, np.linalg.norm(S.V, axis=1).mean(), rtol=1e-3)


def test_mean_value_needs_closed_mesh(sphere_T):
    S = sphere_mesh(200)
    open_mesh = Mesh(S.V, S.F[2:])
    with pytest.raises(MeshError, match="shepard"):
        describe(open_mesh, sphere_T, repair="basic")  # basic repair leaves it open
    assert np.all(np.isfinite(describe(open_mesh, sphere_T, "shepard", repair="basic")))
    assert np.all(np.isfinite(describe(open_mesh, sphere_T)))  # auto, the default, closes it for mean-value


def test_unknown_mapping(model, sphere_T):
    with pytest.raises(ValueError, match="unknown mapping"):
        describe(model, sphere_T, "nearest")


def test_describe_blocks_groups_mean_value(model, sphere_T):
    S = normalize(model)
    other = Template(normalize(sphere_mesh(300)), "s300", n_harmonics=6)
    cfgs = [TemplateBlock(sphere_T), TemplateBlock(sphere_T, "shepard", alpha=1.0), TemplateBlock(other)]
    blocks = describe_blocks(S, cfgs)
    for c, b in zip(cfgs, blocks):
        np.testing.assert_allclose(b, c.compute(S), rtol=1e-12, atol=1e-14)


def test_describe_blocks_shares_shepard_samples_with_the_same_bits(model, sphere_T):
    # Table 1's three exponents, another template, and a block with other samples: one draw per (samples, seed)
    S = normalize(model)
    other = Template(normalize(sphere_mesh(300)), "s300", n_harmonics=6)
    cfgs = [TemplateBlock(sphere_T, "shepard", alpha=a, samples=3000) for a in (1.0, 2.0, 3.0)]
    cfgs += [TemplateBlock(other, "shepard", alpha=2.0, samples=3000),
             TemplateBlock(sphere_T, "shepard", alpha=2.0, samples=3000, random_state=1),
             TemplateBlock(sphere_T, "shepard", alpha=2.0, samples=2000)]
    blocks = describe_blocks(S, cfgs)
    for c, b in zip(cfgs, blocks):
        np.testing.assert_array_equal(b, c.compute(S))
    assert not np.array_equal(blocks[1], blocks[4])  # another seed, other samples


def test_describe_batch_with_cache(tmp_path, sphere_T):
    from template_descriptor.datasets import Dataset

    paths = Dataset.sample().paths[:3]
    bad = tmp_path / "broken.off"
    bad.write_text("OFF\n3 1 0\n0 0 0\n")
    est = TemplateDescriptor(templates=sphere_T, verbose=False)
    first = est.describe_batch([*paths, bad], cache_dir=tmp_path / "c")
    assert first.names == [p.stem for p in paths] and first.failures[0][0] == "broken"
    assert first.cached == 0
    second = est.describe_batch(paths, cache_dir=tmp_path / "c")
    assert second.cached == 3
    np.testing.assert_array_equal(first.descriptors, second.descriptors)
    np.testing.assert_allclose(first.descriptors[0], describe(load_mesh(paths[0]), sphere_T), rtol=1e-12)


def test_workers_give_identical_results(sphere_T):
    from template_descriptor.datasets import Dataset

    paths = Dataset.sample().paths[:4]
    est = TemplateDescriptor(templates=[sphere_T, "hand"], verbose=False)
    one = est.describe_batch(paths)
    two = est.set_params(n_jobs=2).describe_batch(paths)
    np.testing.assert_array_equal(one.descriptors, two.descriptors)
    assert one.names == two.names


def test_workers_with_shepard_peers_and_a_partial_cache_give_identical_results(tmp_path):
    # blocks go to each worker once; models whose blocks are partly cached ask for other subsets
    from template_descriptor.batch import describe_blocks_batch
    from template_descriptor.datasets import Dataset
    from template_descriptor.descriptor import D2Block

    paths = Dataset.sample().paths[:4]
    T = Template.load("sphere")  # a fresh object: its basis is not computed yet
    blocks = [TemplateBlock(T, "shepard", alpha=a, samples=2000) for a in (1.0, 2.0)]
    blocks += [TemplateBlock(T), D2Block(16, 0)]
    one = describe_blocks_batch(paths, blocks, progress=False)
    describe_blocks_batch(paths[:2], blocks[:2], cache_dir=tmp_path, progress=False)
    two = describe_blocks_batch(paths, blocks, cache_dir=tmp_path, progress=False, workers=2)
    assert two.cached == 0
    np.testing.assert_array_equal(one.descriptors, two.descriptors)
