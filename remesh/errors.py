"""Typed errors for everything that can go wrong with an uploaded mesh.

Every error says what was expected and what was found. This layer knows nothing about HTTP: the
service maps each class to one status in one table (``service.errors.HTTP_STATUS``).
"""

from __future__ import annotations

__all__ = [
    "MeshError",
    "UnsupportedFormatError",
    "MeshParseError",
    "EmptyMeshError",
    "TooLargeError",
    "TooManyFacesError",
    "TooManyVerticesError",
    "NonManifoldError",
    "RemeshFailedError",
    "BaseSizeUnreachableError",
    "RemeshTimeoutError",
    "ModelInputError",
    "IndexRangeError",
    "NoPartModelError",
]


class MeshError(ValueError):
    """Base class: the input mesh cannot be processed. ``code`` is a stable slug."""

    code = "mesh-error"


class UnsupportedFormatError(MeshError):
    """The file format is not one of the whitelisted mesh formats."""

    code = "unsupported-format"


class MeshParseError(MeshError):
    """The bytes could not be parsed as the stated format."""

    code = "unparsable-mesh"


class EmptyMeshError(MeshError):
    """The mesh parsed but has no usable triangles."""

    code = "empty-mesh"


class TooLargeError(MeshError):
    """The upload exceeds a size limit: bytes here, faces and vertices in the subclasses."""

    code = "too-large"


class TooManyFacesError(TooLargeError):
    """The mesh has (or its header declares) more faces than allowed."""

    code = "too-many-faces"


class TooManyVerticesError(TooLargeError):
    """The mesh has (or its header declares) more vertices than allowed."""

    code = "too-many-vertices"


class NonManifoldError(MeshError):
    """The mesh could not be made a closed 2-manifold."""

    code = "non-manifold"


class RemeshFailedError(MeshError):
    """Remeshing to subdivision sequence connectivity failed."""

    code = "remesh-failed"


class BaseSizeUnreachableError(RemeshFailedError):
    """Decimation could not reach a base size within the allowed range."""

    code = "base-size-unreachable"


class RemeshTimeoutError(MeshError):
    """Remeshing exceeded its time budget."""

    code = "remesh-timeout"


class ModelInputError(MeshError):
    """A model input tensor is missing or has the wrong dtype or shape for the model."""

    code = "invalid-model-input"


class IndexRangeError(ModelInputError):
    """A neighbour-index tensor holds an index outside ``[0, F)`` (ONNX Gather would wrap it)."""

    code = "index-out-of-range"


class NoPartModelError(MeshError):
    """A segmentation without a named model: no part model takes the upload as its kind of
    shape; ``routing`` has every candidate's out-of-distribution score (the nearest first)."""

    code = "no-part-model"

    def __init__(self, message: str, routing: dict | None = None) -> None:
        super().__init__(message)
        self.routing = routing or {}

    @property
    def extensions(self) -> dict:
        """Members added to the problem+json body."""
        return {"routing": self.routing}

    def __reduce__(self):  # crosses the worker pool's process boundary with its routing
        return (type(self), (str(self), self.routing))
