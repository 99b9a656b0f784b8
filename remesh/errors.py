"""Typed errors for everything that can go wrong with an uploaded mesh.

Every error says what was expected and what was found. The service maps each class to one HTTP
status in one place (``service/errors.py``); ``http_status`` here is the default it uses.
"""

from __future__ import annotations

__all__ = [
    "MeshError",
    "UnsupportedFormatError",
    "MeshParseError",
    "EmptyMeshError",
    "TooLargeError",
    "TooManyFacesError",
    "NonManifoldError",
    "RemeshFailedError",
    "BaseSizeUnreachableError",
    "RemeshTimeoutError",
    "ModelInputError",
    "IndexRangeError",
]


class MeshError(ValueError):
    """Base class: the input mesh cannot be processed. ``code`` is a stable slug."""

    code = "mesh-error"
    http_status = 422


class UnsupportedFormatError(MeshError):
    """The file format is not one of the whitelisted mesh formats."""

    code = "unsupported-format"
    http_status = 415


class MeshParseError(MeshError):
    """The bytes could not be parsed as the stated format."""

    code = "unparsable-mesh"
    http_status = 400


class EmptyMeshError(MeshError):
    """The mesh parsed but has no usable triangles."""

    code = "empty-mesh"
    http_status = 422


class TooLargeError(MeshError):
    """The upload exceeds a byte limit."""

    code = "too-large"
    http_status = 413


class TooManyFacesError(TooLargeError):
    """The mesh has more faces or vertices than allowed."""

    code = "too-many-faces"
    http_status = 413


class NonManifoldError(MeshError):
    """The mesh could not be made a closed 2-manifold."""

    code = "non-manifold"
    http_status = 422


class RemeshFailedError(MeshError):
    """Remeshing to subdivision sequence connectivity failed."""

    code = "remesh-failed"
    http_status = 422


class BaseSizeUnreachableError(RemeshFailedError):
    """Decimation could not reach a base size within the allowed range."""

    code = "base-size-unreachable"
    http_status = 422


class RemeshTimeoutError(MeshError):
    """Remeshing exceeded its time budget."""

    code = "remesh-timeout"
    http_status = 504


class ModelInputError(MeshError):
    """A model input tensor is missing or has the wrong dtype or shape for the model."""

    code = "invalid-model-input"
    http_status = 422


class IndexRangeError(ModelInputError):
    """A neighbour-index tensor holds an index outside ``[0, F)`` (ONNX Gather would wrap it)."""

    code = "index-out-of-range"
    http_status = 422
