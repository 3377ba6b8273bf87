"""template-descriptor: the Template Based Shape Descriptor (Rustamov, 3DOR 2009).

A model S is normalized, its feature f(p) = |p| is carried onto a fixed closed
template surface T by mean-value interpolation (or Shepard interpolation, or ray
projection), divided by the template's own feature f_T, and expanded in T's
Laplace–Beltrami eigenfunctions ("manifold harmonics").  The first N expansion
coefficients form the descriptor.

The stages mirror the paper:

* input      -- :mod:`template_descriptor.io`, :mod:`template_descriptor.repair`, :mod:`template_descriptor.mesh`
* selection  -- :mod:`template_descriptor.features`
* mapping    -- :mod:`template_descriptor.mapping`
* signal processing -- :mod:`template_descriptor.harmonics`, :mod:`template_descriptor.basis`,
  :mod:`template_descriptor.template`
* one model, many models -- :mod:`template_descriptor.pipeline`, :mod:`template_descriptor.batch`,
  :mod:`template_descriptor.estimator`
* retrieval  -- :mod:`template_descriptor.retrieval`
* search     -- :mod:`template_descriptor.search`, :mod:`template_descriptor.index`

The names below are importable from here; the heavier ones are loaded on first use, so that
``import template_descriptor`` stays light.
"""

from __future__ import annotations

__version__ = "0.4.0"

from .errors import (  # noqa: E402
    ClassFileError,
    IndexFormatError,
    IndexMismatchError,
    MeshError,
    MeshFormatError,
    ParameterError,
    ShapeIndexError,
    TemplateDescriptorError,
    TemplateError,
)
from .io import load_mesh, save_mesh  # noqa: E402
from .mesh import Mesh, normalize  # noqa: E402

#: Names loaded on first use: name -> (module, attribute).
_LAZY = {
    "Template": ("template", "Template"),
    "TemplateDescriptor": ("estimator", "TemplateDescriptor"),
    "describe": ("estimator", "describe"),
    "ShapeIndex": ("index", "ShapeIndex"),
    "Dataset": ("datasets", "Dataset"),
    "mean_value_interpolation": ("mapping", "mean_value_interpolation"),
    "shepard_interpolation": ("mapping", "shepard_interpolation"),
    "ray_projection": ("mapping", "ray_projection"),
    "manifold_harmonics": ("harmonics", "manifold_harmonics"),
    "distance_to_origin": ("features", "distance_to_origin"),
    "retrieval_stats": ("retrieval", "retrieval_stats"),
}

__all__ = [
    "__version__",
    "Mesh",
    "load_mesh",
    "save_mesh",
    "normalize",
    *_LAZY,
    "TemplateDescriptorError",
    "ParameterError",
    "MeshError",
    "MeshFormatError",
    "ClassFileError",
    "TemplateError",
    "ShapeIndexError",
    "IndexFormatError",
    "IndexMismatchError",
]


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        mod, attr = _LAZY[name]
        value = getattr(importlib.import_module(f".{mod}", __name__), attr)
        globals()[name] = value  # the next access is a plain attribute
        return value
    raise AttributeError(f"module 'template_descriptor' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
