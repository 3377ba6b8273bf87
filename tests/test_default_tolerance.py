"""The default descriptor (mean-value far field at the default tolerance) is within the stated error of exact.

The default tolerance and its error bound were chosen by ``scripts/choose_tolerance.py`` on all 400
Watertight models (``results/tolerance.md``); here a few models of different classes and sizes are checked.
"""

from __future__ import annotations

import numpy as np

from template_descriptor import TemplateDescriptor
from template_descriptor.io import load_mesh
from template_descriptor.mapping import mean_value as mv
from template_descriptor.params import param
from template_descriptor.template import Template

#: The relative descriptor error stated for the default tolerance (the ``tolerance`` parameter's help and
#: results/tolerance.md): ‖FV − FV_exact‖₂ / ‖FV_exact‖₂ per model, six templates concatenated.
STATED_BOUND = 3e-5
SIX = ("sphere", "hand", "fish", "fourleg", "plier", "teddy")
#: 125: the smallest benchmark model (2,682 faces); 305: the largest (55,644); 101 (a chair), 201, 1 (a human).
MODELS = (1, 101, 125, 201, 305)


def test_default_descriptor_within_the_stated_error_of_exact(watertight):
    paths = [watertight / "off" / f"{i}.off" for i in MODELS]
    k = sum(Template.load(t).vertices.shape[0] for t in SIX)
    assert all(mv.uses_far_field(load_mesh(p).F.shape[0], k, param("tolerance").default) for p in paths)
    fast = TemplateDescriptor(templates=SIX, verbose=False).transform(paths)
    exact = TemplateDescriptor(templates=SIX, tolerance=0.0, verbose=False).transform(paths)
    err = np.linalg.norm(fast - exact, axis=1) / np.linalg.norm(exact, axis=1)
    assert np.all(err <= STATED_BOUND), dict(zip(MODELS, err))
    assert np.all(err > 0)  # the far field ran: its values are not the exact ones
