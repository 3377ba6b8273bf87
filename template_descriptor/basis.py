"""Stored template bases: T's mesh and harmonics (λ, φ, R) in one checksummed, pickle-free file.

Why a template carries its basis instead of recomputing it: ``eigsh`` returns eigenvectors that
depend on the machine (OpenBLAS kernels, ARPACK's path, thread counts) by rounding, and in a nearly
degenerate eigenspace (the sphere's nine degree-4 functions, of which N = 20 keeps four) possibly by
a rotation or a sign.  Two descriptors are comparable only when they were expanded in the same
basis, so every machine loads the same one.  A file ``NAME.basis.npz`` lies beside ``NAME.off``:

``format``, ``format_version``
    ``"template-descriptor-basis"``, :data:`FORMAT_VERSION`.
``vertices`` (n, 3) float64, ``faces`` (m, 3) int64
    The template mesh exactly as the basis was computed on it (after normalization).  Loading uses
    these vertices, so a machine whose normalization rounds differently still gets the same T.
``eigenvalues`` (K,), ``eigenvectors`` (n, K), ``areas`` (n,)
    λ, φ (R-orthonormal, signs by :func:`~template_descriptor.harmonics.fix_signs`) and R.
``checksum``
    :func:`basis_checksum` of the above with N = K; checked on every load.
``package_version``
    The version that computed it (for the record).

A template asked for N ≤ K harmonics uses the first N stored ones; its identity checksum
(:attr:`Basis.checksum`) is that of the N it uses.
"""

from __future__ import annotations

import hashlib
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ParameterError, TemplateError
from .storage import atomic_savez

log = logging.getLogger(__name__)

__all__ = ["FORMAT", "FORMAT_VERSION", "SUFFIX", "Basis", "basis_checksum", "basis_path", "save_basis", "load_basis"]

FORMAT = "template-descriptor-basis"
FORMAT_VERSION = 1
#: The basis file of ``NAME.off`` is ``NAME.basis.npz``.
SUFFIX = ".basis.npz"


def basis_checksum(V: np.ndarray, F: np.ndarray, lam: np.ndarray, phi: np.ndarray, R: np.ndarray) -> str:
    """Hex SHA-256 of a template's geometry and basis: V, F, then N, λ, φ (C order) and R as float64 bytes.

    The same arrays give the same checksum on every machine (it hashes bytes, not computed values).
    """
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(V, np.float64).tobytes())
    h.update(np.ascontiguousarray(F, np.int64).tobytes())
    h.update(str(int(np.shape(lam)[0])).encode())
    for a in (lam, phi, R):
        h.update(np.ascontiguousarray(a, np.float64).tobytes())
    return h.hexdigest()


@dataclass(frozen=True, eq=False)
class Basis:
    """A template mesh with its first K manifold harmonics.

    Attributes
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    eigenvalues : (K,) float64
    eigenvectors : (n, K) float64
        Fortran order (each φ_i contiguous), whatever the source.
    areas : (n,) float64
        The Voronoi point areas R.
    stored : bool
        True when read from a basis file, False when computed in this process.
    """

    vertices: np.ndarray
    faces: np.ndarray
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    areas: np.ndarray
    stored: bool = False

    def __post_init__(self) -> None:
        # One memory layout whatever the source: φ column by column (Fortran order, as eigsh returns
        # it).  BLAS takes another kernel, with other rounding, for another layout, so a stored and
        # a computed basis would otherwise expand to different bits on the same machine.
        object.__setattr__(self, "eigenvectors", np.asfortranarray(self.eigenvectors, dtype=np.float64))

    @property
    def n_harmonics(self) -> int:
        return int(self.eigenvalues.shape[0])

    @property
    def checksum(self) -> str:
        """:func:`basis_checksum` of this basis (first 16 hex digits)."""
        return basis_checksum(self.vertices, self.faces, self.eigenvalues, self.eigenvectors, self.areas)[:16]

    @classmethod
    def compute(cls, V: np.ndarray, F: np.ndarray, n_harmonics: int) -> Basis:
        """The basis of a closed mesh, computed here (:func:`~template_descriptor.harmonics.manifold_harmonics`)."""
        from .harmonics import manifold_harmonics

        V = np.ascontiguousarray(V, dtype=np.float64)
        F = np.ascontiguousarray(F, dtype=np.int64)
        lam, phi, R = manifold_harmonics(V, F, int(n_harmonics))
        return cls(V, F, lam, phi, R, stored=False)

    def truncated(self, n_harmonics: int) -> Basis:
        """The first ``n_harmonics`` eigenpairs (the same object when nothing is dropped)."""
        n = int(n_harmonics)
        if n == self.n_harmonics:
            return self
        if not 1 <= n < self.n_harmonics:
            raise ParameterError(f"cannot truncate a basis of {self.n_harmonics} harmonics to {n}")
        return Basis(self.vertices, self.faces, self.eigenvalues[:n].copy(), self.eigenvectors[:, :n],
                     self.areas, self.stored)


def basis_path(mesh_path: str | os.PathLike) -> Path:
    """The basis file beside a template mesh: ``NAME.off`` → ``NAME.basis.npz``."""
    p = Path(mesh_path)
    return p.with_name(p.stem + SUFFIX)


def save_basis(path: str | os.PathLike, basis: Basis) -> Path:
    """Write a basis file (atomically; readable with ``allow_pickle=False``)."""
    from . import __version__

    b = basis
    return atomic_savez(
        path, format=np.array(FORMAT), format_version=np.array(FORMAT_VERSION),
        vertices=np.ascontiguousarray(b.vertices, np.float64), faces=np.ascontiguousarray(b.faces, np.int64),
        eigenvalues=np.ascontiguousarray(b.eigenvalues, np.float64),
        eigenvectors=b.eigenvectors,  # Fortran order, kept by the file
        areas=np.ascontiguousarray(b.areas, np.float64),
        checksum=np.array(basis_checksum(b.vertices, b.faces, b.eigenvalues, b.eigenvectors, b.areas)),
        package_version=np.array(__version__),
    )


def load_basis(path: str | os.PathLike, V: np.ndarray | None = None, F: np.ndarray | None = None) -> Basis:
    """Read and check a basis file.

    Parameters
    ----------
    path : path
    V, F : arrays, optional
        The template mesh as loaded from its own file: the stored mesh must be the same (faces
        exactly, vertices to a relative 1e-9 of the mesh's extent, which absorbs another machine's
        rounding in normalization but no edit of the mesh).

    Raises
    ------
    TemplateError
        If the file is unreadable, of another format, fails its checksum, or belongs to another mesh.
    """
    p = Path(path)
    redo = f"make it again with `template-descriptor template basis {_mesh_hint(p)}`"
    try:
        with np.load(p, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        if str(d["format"]) != FORMAT or int(d["format_version"]) != FORMAT_VERSION:
            raise ValueError(f"format {str(d['format'])!r} version {int(d['format_version'])}, "
                             f"expected {FORMAT!r} version {FORMAT_VERSION}")
        b = Basis(d["vertices"], d["faces"], d["eigenvalues"], d["eigenvectors"], d["areas"], stored=True)
        n, K = b.vertices.shape[0], b.n_harmonics
        if (b.vertices.shape != (n, 3) or b.faces.ndim != 2 or b.faces.shape[1] != 3 or b.eigenvectors.shape != (n, K)
                or b.areas.shape != (n,) or b.vertices.dtype != np.float64 or b.eigenvectors.dtype != np.float64):
            raise ValueError("arrays of inconsistent shapes or types")
        expected = str(d["checksum"])
    except Exception as exc:  # noqa: BLE001 - any unreadable file is reported the same way
        raise TemplateError(f"{p}: unreadable template basis ({type(exc).__name__}: {exc}); {redo}") from None
    if basis_checksum(b.vertices, b.faces, b.eigenvalues, b.eigenvectors, b.areas) != expected:
        raise TemplateError(f"{p}: the template basis does not match its checksum (a damaged file); {redo}")
    if F is not None and (np.shape(F) != b.faces.shape or not np.array_equal(F, b.faces)):
        raise TemplateError(f"{p}: the stored basis belongs to a mesh with other faces than the template beside it; "
                            f"{redo}")
    if V is not None:
        V = np.asarray(V, dtype=np.float64)
        extent = float(np.ptp(b.vertices, axis=0).max()) if n else 0.0
        if V.shape != b.vertices.shape or not np.allclose(V, b.vertices, rtol=0.0, atol=1e-9 * max(extent, 1e-300)):
            raise TemplateError(f"{p}: the stored basis belongs to other vertices than the template beside it "
                                f"(was the mesh edited?); {redo}")
    return b


def _mesh_hint(p: Path) -> str:
    """The template mesh a basis file belongs to, for messages."""
    name = p.name[: -len(SUFFIX)] if p.name.endswith(SUFFIX) else p.stem
    return str(p.with_name(name + ".off"))
