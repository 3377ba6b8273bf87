"""No compilation on the user's clock: every kernel is cached on disk, and a second process compiles nothing."""

from __future__ import annotations

import importlib
import json
import os
import pkgutil
import subprocess
import sys
import textwrap

from numba.core.dispatcher import Dispatcher

import template_descriptor
from template_descriptor import _compile

#: Runs every mapping kernel on small inputs (far field forced below the crossover), then prints, as JSON,
#: the cache misses (compilations) of every numba dispatcher of the package and whether the cache was cold.
CHILD = textwrap.dedent("""
    import json, sys, numpy as np, importlib, pkgutil
    import template_descriptor
    from numba.core.dispatcher import Dispatcher
    from template_descriptor import _compile
    from template_descriptor.mapping import _bvh, _mvc_kernels as K
    from template_descriptor.mapping import mean_value as mv, mean_value_interpolation
    from template_descriptor.mapping import ray_projection, shepard_interpolation, sample_surface
    from template_descriptor.template import Template
    cold = {name: _compile.cache_is_cold(d) for name, d in
            (("exact_kernel", K.exact_kernel), ("far_kernel", _bvh.far_kernel))}
    T = Template.load("sphere")
    V, F = np.array(T.vertices), np.array(T.faces)
    f = np.linalg.norm(V, axis=1) + V[:, 0]
    X = 0.5 * V
    mv.FAR_FIELD_MIN_PAIRS = mv.FAR_FIELD_MIN_FACES = 0
    mean_value_interpolation(V, F, f, X)
    mean_value_interpolation(V, F, f, X, tolerance=1e-6)
    S = sample_surface(V, F, 200, seed=0)
    shepard_interpolation(S[0], np.linalg.norm(S[0], axis=1), X, alpha=2.0)
    shepard_interpolation(S[0], np.linalg.norm(S[0], axis=1), X, alpha=[1.0, 2.0, 3.0])
    from template_descriptor.peers import d2_histogram
    d2_histogram((V, F), n_pairs=1000)
    from template_descriptor.datasets import Dataset
    from template_descriptor.mesh import normalize
    from template_descriptor.io import load_mesh
    normalize(load_mesh(Dataset.sample().paths[0]))
    ray_projection(V, F, V / np.linalg.norm(V, axis=1)[:, None])
    misses = {}
    for mod in pkgutil.walk_packages(template_descriptor.__path__, "template_descriptor."):
        if mod.name.endswith("__main__"):
            continue
        m = importlib.import_module(mod.name)
        for k, obj in vars(m).items():
            if isinstance(obj, Dispatcher):
                misses[mod.name + "." + k] = sum(obj.stats.cache_misses.values())
    print(json.dumps({"cold": cold, "misses": misses}))
""")


def _dispatchers() -> dict[str, Dispatcher]:
    found = {}
    for mod in pkgutil.walk_packages(template_descriptor.__path__, "template_descriptor."):
        if mod.name.endswith("__main__"):  # running it would start the CLI
            continue
        m = importlib.import_module(mod.name)
        for name, obj in vars(m).items():
            if isinstance(obj, Dispatcher) and getattr(obj, "__module__", mod.name) == mod.name:
                found[f"{mod.name}.{name}"] = obj
    return found


def _child(env: dict) -> tuple[dict, str]:
    r = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, env=env, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1]), r.stderr


def test_every_compiled_kernel_of_the_package_is_cached_on_disk():
    found = _dispatchers()
    assert {"template_descriptor.mapping._mvc_kernels.exact_kernel",
            "template_descriptor.mapping._bvh.far_kernel"} <= set(found)
    uncached = [name for name, d in found.items() if d.stats.cache_path is None]
    assert not uncached, f"@njit without cache=True: {uncached}"


def test_a_second_process_compiles_nothing_and_says_nothing():
    """After a warm-up process, a fresh one loads every kernel from the disk cache: no compilation, no message."""
    env = dict(os.environ)
    _child(env)  # warm-up: fills the cache if it is cold
    out, err = _child(env)
    compiled = {name: n for name, n in out["misses"].items() if n}
    assert not compiled, f"kernels compiled again in a second process: {compiled}"
    assert not any(out["cold"].values())
    assert _compile.MESSAGE not in err


def test_cold_cache_is_detected_and_announced_once(tmp_path):
    """With an empty cache folder the kernels count as cold, and the message is printed once, on stderr."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    code = textwrap.dedent("""
        from template_descriptor import _compile
        from template_descriptor.mapping import _bvh, _mvc_kernels as K
        print(_compile.cache_is_cold(K.exact_kernel), _compile.cache_is_cold(_bvh.far_kernel))
        _compile.announce(K.exact_kernel)
        _compile.announce(K.exact_kernel, _bvh.far_kernel)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.split() == ["True", "True"]
    assert r.stderr.count(_compile.MESSAGE) == 1
