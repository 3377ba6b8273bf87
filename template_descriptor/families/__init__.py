"""The descriptor families, one module each, and the one table that says what each is: :data:`FAMILIES`.

A family turns a model into one block of its descriptor row (the template family: one block per template).
Each row of the table says, once for the whole package,

* ``name``: the name in the API, the CLI (``--family``), the saved files and the index;
* ``metric``: the distance its blocks are compared with, as its authors recommend (read by the fusion,
  :data:`template_descriptor.retrieval.METRICS`, and by the search index);
* ``mesh``: which mesh it takes (:data:`MESHES`): ``"closed"`` (a closed, edge-manifold surface: the repair
  closes it or the family is missing), ``"as-is"`` (the mesh after basic repair, never a remesh), or
  ``"closed-for-soups"`` (the mesh as it is, but the watertight remesh where ``repair="auto"`` remeshes a soup);
* ``points``: whether it describes a point cloud too;
* ``pose``: how the model is put in place first: ``"pca"`` (the paper's normalization, §2), ``"own"`` (the
  family finds its own frame), ``"unrotated"`` (centred and scaled only: a rotation-invariant family);
* ``module`` and ``block``: where its block type lives (``template_descriptor.families.<module>.<block>``);
  the module's ``blocks(estimator)`` makes the blocks of a
  :class:`~template_descriptor.estimator.TemplateDescriptor`;
* its parameters: the rows of :data:`~template_descriptor.params.PARAMS` that name the family in ``applies``
  (:attr:`Family.params`), so a parameter is still defined once, in its own table.

Adding a family is one module in this folder and one row here: the estimator, the CLI (``--family``,
``template-descriptor families``), the fusion's metrics and the cache keys read the table.  This module imports
only :mod:`~template_descriptor.params` and :mod:`~template_descriptor.errors`; the family modules import what
they compute with, and :mod:`template_descriptor.descriptor` imports them
(:func:`~template_descriptor.descriptor.family_blocks` by the table's names, and the block types for re-export).

Examples
--------
>>> family("views").metric
'cityblock-axes'
>>> [f.name for f in FAMILIES if f.points]
['d2', 'views']
>>> family("shape-dna").params
('n_eigenvalues', 'shape_dna_weighting')
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from ..errors import ParameterError
from ..params import MAPPINGS, PARAMS

__all__ = ["Family", "FAMILIES", "MESHES", "POSES", "FamilyBlock", "family", "names", "check_families", "metrics",
           "table_rows"]

#: What a family's ``metric`` may say: :data:`template_descriptor.retrieval.DISTANCE_METRICS` (a test checks the two
#: agree; this module sits below retrieval).
METRIC_NAMES = ("euclidean", "cityblock", "cityblock-axes")
#: What a family's ``mesh`` may say (see the module's docstring).
MESHES = ("closed", "as-is", "closed-for-soups")
#: What a family's ``pose`` may say.
POSES = ("pca", "own", "unrotated")


@dataclass(frozen=True)
class Family:
    """One row of :data:`FAMILIES`: a descriptor family and what the package needs to know of it."""

    name: str
    summary: str
    metric: str
    mesh: str
    points: bool
    pose: str
    module: str
    block: str

    def __post_init__(self) -> None:
        if self.mesh not in MESHES:
            raise ParameterError(f"family {self.name!r}: mesh must be one of {', '.join(MESHES)}, got {self.mesh!r}")
        if self.pose not in POSES:
            raise ParameterError(f"family {self.name!r}: pose must be one of {', '.join(POSES)}, got {self.pose!r}")
        if self.metric not in METRIC_NAMES:
            raise ParameterError(f"family {self.name!r}: metric must be one of {', '.join(METRIC_NAMES)}, got "
                                 f"{self.metric!r}")

    @property
    def params(self) -> tuple[str, ...]:
        """The parameters that change this family's blocks: the :data:`~template_descriptor.params.PARAMS` rows
        naming it (the template family: those naming a mapping), less ``families`` itself."""
        kinds = set(MAPPINGS) if self.name == "template" else {self.name}
        return tuple(p.name for p in PARAMS if p.applies is not None and p.name != "families"
                     and kinds & set(p.applies))


#: The families, in the order the CLI lists them.
FAMILIES: tuple[Family, ...] = (
    Family("template", "the paper's: |p| mean-value mapped onto each template and expanded in its harmonics",
           "euclidean", "closed", False, "pca", "template", "TemplateBlock"),
    Family("shape-dna", "the Laplace-Beltrami spectrum of the surface (Reuter et al. 2006)",
           "euclidean", "closed-for-soups", False, "pca", "shape_dna", "ShapeDNABlock"),
    Family("d2", "the histogram of distances between random surface points (Osada et al. 2002)",
           "cityblock", "closed-for-soups", True, "pca", "d2", "D2Block"),
    Family("energy", "rotation-invariant harmonic energies of |p| on concentric spheres (no PCA)",
           "cityblock", "closed", False, "unrotated", "energy", "EnergyBlock"),
    Family("views", "depth images and silhouettes along the principal axes and the cube diagonals",
           "cityblock-axes", "as-is", True, "own", "views", "ViewsBlock"),
)
# (The template family's ``mesh`` is its default mapping's: the Shepard and projection mappings take the mesh as
# it is, which its block says, :attr:`template_descriptor.families.template.TemplateBlock.needs_closed`.)

_BY_NAME = {f.name: f for f in FAMILIES}


def family(name: str) -> Family:
    """The row of the family called ``name``."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ParameterError(f"unknown family {name!r}; choose from {', '.join(_BY_NAME)}") from None


def names() -> tuple[str, ...]:
    """The families' names, in table order."""
    return tuple(_BY_NAME)


def check_families(value: Iterable[str]) -> tuple[str, ...]:
    """``value`` (already a tuple of distinct names, :data:`~template_descriptor.params.PARAMS`' check) if every
    name is a family's; else a :class:`~template_descriptor.errors.ParameterError` naming the wrong one."""
    out = tuple(value)
    for name in out:
        family(name)
    return out


def metrics() -> dict[str, str]:
    """Each family's metric, by name."""
    return {f.name: f.metric for f in FAMILIES}


def table_rows() -> list[dict[str, str]]:
    """The table as printable rows (``template-descriptor families``)."""
    return [{"family": f.name, "metric": f.metric, "mesh": f.mesh, "points": "yes" if f.points else "no",
             "pose": f.pose, "parameters": ", ".join(f.params) or "-", "what": f.summary} for f in FAMILIES]


class FamilyBlock:
    """What a block says of the mesh it takes, read from its family's row (subclasses set ``family``).

    ``needs_closed`` (``mesh == "closed"``), ``closes_soups`` (``"closed-for-soups"``), ``takes_points``
    (``points``) and ``rotation_free`` (``pose == "unrotated"`` or ``"own"``: the pipeline does not rotate the
    model first) are what :mod:`template_descriptor.pipeline` reads; ``mean_value_tolerance`` None: the block is
    not evaluated with the template blocks' shared mean-value pass
    (:func:`template_descriptor.descriptor.describe_blocks`).
    """

    family: str = ""
    mean_value_tolerance = None

    @property
    def row(self) -> Family:
        return family(self.family)

    @property
    def needs_closed(self) -> bool:
        return self.row.mesh == "closed"

    @property
    def closes_soups(self) -> bool:
        return self.row.mesh == "closed-for-soups"

    @property
    def takes_points(self) -> bool:
        return self.row.points

    @property
    def rotation_free(self) -> bool:
        return self.row.pose != "pca"
