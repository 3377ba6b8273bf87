"""Exception types of template-descriptor.

Every error raised on purpose by the library derives from
:class:`TemplateDescriptorError`, so callers can catch the library's errors
without catching programming errors.  Messages say what is wrong and what to do.
"""

from __future__ import annotations


class TemplateDescriptorError(Exception):
    """Base class of all errors raised by template-descriptor."""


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
