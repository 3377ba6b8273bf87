"""template-descriptor: the Template Based Shape Descriptor (Rustamov, 3DOR 2009).

A model S is normalized, its feature f(p) = |p| is carried onto a fixed closed
template surface T by mean-value interpolation (or Shepard interpolation, or ray
projection), divided by the template's own feature f_T, and expanded in T's
Laplace–Beltrami eigenfunctions ("manifold harmonics").  The first N expansion
coefficients form the descriptor.

The stages mirror the paper:

* selection  -- :mod:`template_descriptor.features`
* mapping    -- :mod:`template_descriptor.mapping`
* signal processing -- :mod:`template_descriptor.harmonics`, :mod:`template_descriptor.template`
* retrieval  -- :mod:`template_descriptor.retrieval`
"""

from __future__ import annotations

__version__ = "0.3.0"

from .errors import ClassFileError, MeshError, MeshFormatError, TemplateDescriptorError, TemplateError  # noqa: E402
from .io import load_mesh, save_mesh  # noqa: E402
from .mesh import Mesh, normalize  # noqa: E402

__all__ = [
    "__version__",
    "Mesh",
    "load_mesh",
    "save_mesh",
    "normalize",
    "MeshError",
    "MeshFormatError",
    "ClassFileError",
    "TemplateError",
    "TemplateDescriptorError",
]


def __getattr__(name: str):  # lazy re-exports keep `import template_descriptor` light
    lazy = {
        "Template": ("template", "Template"),
        "describe": ("descriptor", "describe"),
        "TemplateDescriptor": ("params", "TemplateDescriptor"),
        "mean_value_interpolation": ("mapping", "mean_value_interpolation"),
        "shepard_interpolation": ("mapping", "shepard_interpolation"),
        "ray_projection": ("mapping", "ray_projection"),
        "manifold_harmonics": ("harmonics", "manifold_harmonics"),
        "distance_to_origin": ("features", "distance_to_origin"),
        "retrieval_stats": ("retrieval", "retrieval_stats"),
    }
    if name in lazy:
        import importlib

        mod, attr = lazy[name]
        return getattr(importlib.import_module(f".{mod}", __name__), attr)
    raise AttributeError(f"module 'template_descriptor' has no attribute {name!r}")
