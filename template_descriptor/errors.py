"""Exception types of template-descriptor, all of them.

Every error raised on purpose by the library derives from
:class:`TemplateDescriptorError`, so callers can catch the library's errors
without catching programming errors.  Most also derive from the built-in
exception a caller would expect (``ValueError`` for a bad value, ``TypeError``
for a bad type, ``OSError`` for an unwritable output, ``KeyError`` for an unknown
key).  Messages say what is wrong and what to do.
"""

from __future__ import annotations

__all__ = [
    "TemplateDescriptorError",
    "ParameterError",
    "ArgumentTypeError",
    "UnknownKeyError",
    "OutputError",
    "MeshError",
    "MeshFormatError",
    "ClassFileError",
    "TemplateError",
    "CacheError",
    "RetrievalError",
    "ShapeIndexError",
    "IndexFormatError",
    "IndexMismatchError",
]


class TemplateDescriptorError(Exception):
    """Base class of all errors raised by template-descriptor."""


class ParameterError(TemplateDescriptorError, ValueError):
    """A parameter or argument has a value the library cannot use (out of range, unknown name, wrong shape)."""


class ArgumentTypeError(TemplateDescriptorError, TypeError):
    """An argument is of a type the function does not take (a path where a Mesh is needed, ...)."""


class UnknownKeyError(TemplateDescriptorError, KeyError):
    """A name looked up in a collection that does not hold it (a descriptor family not computed, ...)."""

    def __str__(self) -> str:  # KeyError would show the message in quotes
        return str(self.args[0]) if self.args else ""


class OutputError(TemplateDescriptorError, OSError):
    """An output file or folder cannot be written where it was asked for."""


class MeshError(TemplateDescriptorError, ValueError):
    """A mesh is unreadable or unsuitable (bad file, NaN, bad indices, not closed, ...)."""


class MeshFormatError(MeshError):
    """A mesh file is missing, empty, truncated, of unknown format or holds junk."""


class ClassFileError(TemplateDescriptorError, ValueError):
    """A class file (Princeton ``.cla``) is missing, malformed, ambiguous or does not cover the meshes."""


class TemplateError(TemplateDescriptorError, ValueError):
    """A template cannot be found, made or used."""


class CacheError(TemplateDescriptorError):
    """A cached file is stale, corrupt or of another version (it is then recomputed)."""


class RetrievalError(TemplateDescriptorError, ValueError):
    """Distances or parameters unsuitable for fusion or re-ranking (shapes, NaN, k, α, weights)."""


class ShapeIndexError(TemplateDescriptorError):
    """A shape index cannot be built, read, written or queried."""


class IndexFormatError(ShapeIndexError):
    """An index directory is missing, corrupt, or of another format version."""


class IndexMismatchError(ShapeIndexError):
    """A query (or an added model) was described with other parameters, or other bases, than the index."""
