"""The template T: a fixed closed surface, its manifold harmonics and its own feature f_T.

A :class:`Template` holds the normalized template mesh and, computed once
and cached, what the descriptor needs of it (paper §2.3): the first N
eigenvalues λ and R-orthonormal eigenvectors φ of its Laplace–Beltrami
operator, the Voronoi point areas R, and the template's own feature
f_T(v) = |v| at its vertices.

Bundled templates live in the package ``template_descriptor.templates``
(``template_descriptor/templates/``, linked from the top-level ``templates/``) as
``NAME.off``, ``NAME.json`` (the record of how each was made) and
``NAME.basis.npz``, the stored basis (:mod:`template_descriptor.basis`), which
is loaded rather than recomputed so that every machine expands in the same
harmonics.
"""

from __future__ import annotations

import json
import logging
import os
from functools import cached_property
from importlib import resources
from pathlib import Path

import numpy as np

from .basis import Basis, basis_path, load_basis
from .errors import ArgumentTypeError, MeshError, ParameterError, TemplateError
from .features import distance_to_origin
from .harmonics import expand
from .io import MESH_SUFFIXES, load_mesh
from .mesh import Mesh, geometry_sha256, normalize, require_closed_manifold

log = logging.getLogger(__name__)

__all__ = ["Template", "bundled_template_dir", "DEFAULT_N"]

#: The paper's descriptor length per template.
DEFAULT_N = 20


def bundled_template_dir() -> Path:
    """Folder holding the bundled ``NAME.off`` / ``NAME.json`` files (installed or in a checkout)."""
    return Path(str(resources.files("template_descriptor.templates")))


class Template:
    """A template surface T with its manifold harmonics.

    Parameters
    ----------
    mesh : Mesh
        A closed, edge-manifold triangle mesh.
    name : str, optional
        Defaults to ``mesh.name``.
    n_harmonics : int, default 20
        N, the number of eigenfunctions (descriptor length).
    info : dict, optional
        Provenance (source model, checksum, ...), as stored in ``NAME.json``.
    normalize_mesh : bool, optional
        Normalize T like the models (centre of mass, continuous PCA, unit
        variance), as the paper does.  Default: yes, unless ``info`` records
        ``"normalized": true`` (a template made by ``make_template``, perhaps
        posed by a rotation that normalizing again would undo).
        Normalization is idempotent, so a normalized template is unchanged.
    basis : Basis, optional
        A stored basis of this mesh (:func:`~template_descriptor.basis.load_basis`):
        its vertices are the template's (``normalize_mesh`` is then not
        applied), and its first N harmonics are used when it holds at least N.  Without one (or with too few
        harmonics) the basis is computed on first use, on this machine.

    Attributes
    ----------
    vertices, faces : ndarray
        The (normalized) template mesh.
    eigenvalues : (N,) ndarray
        λ_1 = 0 ≤ λ_2 ≤ … ≤ λ_N.
    eigenvectors : (n, N) ndarray
        φ, R-orthonormal: φᵀ R φ = I; sign rule of :func:`harmonics.fix_signs`.
    basis : Basis
        The mesh and harmonics in use; ``basis.stored`` says whether they were read from a file
        and ``basis.checksum`` identifies them (an index records it).
    areas : (n,) ndarray
        R, the Voronoi point areas.
    f_T : (n,) ndarray
        The template's own feature |v| at its vertices.
    scale : float
        1 / (1ᵀ R φ_1) = 1 / sqrt(area): multiplies the coefficients so that
        g ≡ 1 expands to (1, 0, …, 0).

    Examples
    --------
    >>> T = Template.load("sphere")
    >>> T.eigenvectors.shape
    (500, 20)
    """

    def __init__(
        self,
        mesh: Mesh,
        name: str = "",
        n_harmonics: int = DEFAULT_N,
        info: dict | None = None,
        *,
        normalize_mesh: bool | None = None,
        basis: Basis | None = None,
    ) -> None:
        if not isinstance(mesh, Mesh):
            raise ArgumentTypeError(f"Template needs a Mesh, got {type(mesh).__name__}; use Mesh(V, F)")
        self.name = name or mesh.name or "template"
        try:
            require_closed_manifold(mesh, purpose="a template (its Laplace–Beltrami basis)",
                                    advice="make the template from a closed model (template make --repair full "
                                           "closes holes), whatever the mapping")
        except MeshError as exc:
            raise TemplateError(f"template {self.name!r}: {exc}") from None
        n_harmonics = int(n_harmonics)
        if not 1 <= n_harmonics < mesh.n_vertices:
            raise TemplateError(
                f"template {self.name!r}: n_harmonics must be between 1 and {mesh.n_vertices - 1}, got {n_harmonics}"
            )
        if basis is not None:  # the stored mesh is the template: no normalizing again on this machine
            if basis.faces.shape != mesh.faces.shape or not np.array_equal(basis.faces, mesh.faces):
                raise TemplateError(f"template {self.name!r}: the given basis belongs to a mesh with other faces")
            self.mesh = Mesh(basis.vertices, basis.faces, mesh.name)
        else:
            if normalize_mesh is None:
                normalize_mesh = not (info or {}).get("normalized", False)
            self.mesh = normalize(mesh) if normalize_mesh else mesh
        self.n_harmonics = n_harmonics
        self.info = dict(info or {})
        self._stored = basis

    # ---------------------------------------------------------------- data
    @property
    def vertices(self) -> np.ndarray:
        return self.mesh.vertices

    @property
    def faces(self) -> np.ndarray:
        return self.mesh.faces

    @property
    def n_vertices(self) -> int:
        return self.mesh.n_vertices

    @cached_property
    def basis(self) -> Basis:
        stored = self._stored
        if stored is not None and stored.n_harmonics >= self.n_harmonics:
            return stored.truncated(self.n_harmonics)
        if stored is not None:
            log.warning("template %r: its stored basis holds %d harmonics, %d were asked for; computing them here "
                        "(descriptors then match only those of machines that compute the same bits)",
                        self.name, stored.n_harmonics, self.n_harmonics)
        log.debug("computing %d manifold harmonics of template %r", self.n_harmonics, self.name)
        return Basis.compute(self.vertices, self.faces, self.n_harmonics)

    @property
    def eigenvalues(self) -> np.ndarray:
        return self.basis.eigenvalues

    @property
    def eigenvectors(self) -> np.ndarray:
        return self.basis.eigenvectors

    @property
    def areas(self) -> np.ndarray:
        return self.basis.areas

    @cached_property
    def f_T(self) -> np.ndarray:
        return distance_to_origin(self.vertices)

    @cached_property
    def scale(self) -> float:
        return float(1.0 / (self.areas @ self.eigenvectors[:, 0]))

    # ------------------------------------------------------------ operations
    def expand(self, g: np.ndarray) -> np.ndarray:
        """Scaled coefficients scale · (gᵀ R φ_1, …, gᵀ R φ_N) of a function g on T's vertices."""
        g = np.asarray(g, dtype=np.float64)
        if g.shape[0] != self.n_vertices:
            raise ParameterError(f"g has {g.shape[0]} values; template {self.name!r} has {self.n_vertices} vertices")
        return self.scale * expand(g, self.eigenvectors, self.areas)

    def with_harmonics(self, n_harmonics: int) -> Template:
        """The same template with another N (shares nothing mutable; a stored basis is kept)."""
        return Template(self.mesh, self.name, n_harmonics, self.info, normalize_mesh=False, basis=self._stored)

    def fingerprint(self) -> str:
        """A short hash of the template's geometry and N (its basis has its own: ``basis.checksum``)."""
        return geometry_sha256(self.vertices, self.faces, str(self.n_harmonics).encode())[:16]

    def __repr__(self) -> str:
        return f"<Template {self.name!r}: {self.n_vertices} vertices, N={self.n_harmonics}>"

    # --------------------------------------------------------------- loading
    @classmethod
    def load(cls, name_or_path: str | os.PathLike, n_harmonics: int = DEFAULT_N, *,
             stored_basis: bool = True) -> Template:
        """A bundled template by name (``"sphere"``, ``"hand"``, …) or any closed mesh file.

        Parameters
        ----------
        name_or_path : str or path-like
            A bundled name (see :meth:`available`; recorded aliases such as
            ``"horse"`` or ``"pliers"`` work too) or a mesh file path.  A mesh
            whose ``NAME.json`` beside it records ``"normalized": true`` is
            taken as it is (it may be posed on purpose); any other is
            normalized like the models.  A ``NAME.basis.npz`` beside it is
            checked and used (:mod:`template_descriptor.basis`).
        n_harmonics : int, default 20
        stored_basis : bool, default True
            Use the stored basis file if there is one (False: compute the basis here).

        Raises
        ------
        TemplateError
            If the name is unknown and no such file exists, the mesh is not
            closed and edge-manifold, or its basis file is damaged or belongs
            to another mesh.
        """
        key = str(name_or_path)
        bundled = _bundled_path(key) if os.sep not in key and "/" not in key else None
        if bundled is not None:
            path = bundled
        else:
            path = Path(key)
            if not path.is_file():
                names = ", ".join(t["name"] for t in cls.available()) or "none"
                raise TemplateError(
                    f"no bundled template named {key!r} and no file at that path; bundled templates: {names}"
                )
            if path.suffix.lower() not in MESH_SUFFIXES:
                raise TemplateError(f"{path}: not a mesh file (expected one of {', '.join(MESH_SUFFIXES)})")
        info = _read_info(path.with_suffix(".json"))
        mesh = load_mesh(path)
        # A record saying the mesh was normalized (then perhaps posed by a rotation) is honoured:
        # normalizing again would undo the pose.
        normalized = bool(info.get("normalized", False))
        stored = basis_path(path)
        basis = None
        if stored_basis and stored.is_file():
            S = mesh if normalized else normalize(mesh)
            basis = load_basis(stored, S.vertices, S.faces)
        return cls(mesh, name=info.get("name", path.stem), n_harmonics=n_harmonics, info=info,
                   normalize_mesh=not normalized, basis=basis)

    @staticmethod
    def available() -> list[dict]:
        """The bundled templates: a list of ``{name, source, n_vertices, path}``."""
        out = []
        for off in sorted(bundled_template_dir().glob("*.off")):
            info = _read_info(off.with_suffix(".json"))
            n_vertices = info.get("achieved_vertices")
            if n_vertices is None:
                with open(off) as fh:
                    fh.readline()
                    n_vertices = int(fh.readline().split()[0])
            out.append(
                {
                    "name": info.get("name", off.stem),
                    "source": info.get("source", ""),
                    "n_vertices": int(n_vertices),
                    "path": str(off),
                }
            )
        return out


def _bundled_path(key: str) -> Path | None:
    """The bundled NAME.off for a name or one of its recorded aliases (case-insensitive)."""
    folder = bundled_template_dir()
    direct = folder / f"{key}.off"
    if direct.is_file():
        return direct
    wanted = key.lower()
    for off in sorted(folder.glob("*.off")):
        info = _read_info(off.with_suffix(".json"))
        names = [off.stem, info.get("name", "")] + list(info.get("aliases", []))
        if wanted in (n.lower() for n in names if n):
            return off
    return None


def _read_info(path: Path) -> dict:
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        log.warning("%s: unreadable template record (%s); ignoring it", path, exc)
        return {}
