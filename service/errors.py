"""Errors of the service and their one mapping to HTTP ``application/problem+json`` (RFC 9457).

Three families reach a client, each class carrying a stable ``code`` slug; their HTTP statuses
stand in one table, :data:`HTTP_STATUS` (the geometry layer knows nothing about HTTP):

* :class:`remesh.errors.MeshError` — the upload (400 unparsable, 413 too large, 415 format,
  422 empty / non-manifold / base size unreachable, 504 remesh timeout);
* :class:`ServiceError` — the service (401 API key, 404 model / gallery / shape, 409 exists,
  409 gallery of another model version, 422 bad parameter, 503 overloaded, 504 request timeout);
* request validation by FastAPI (422) and routing (404 / 405).

This module imports no web framework at import time: the pipeline and the gallery stores raise
these classes in worker processes and the CLI; :func:`install_handlers` wires them into an app.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

from remesh import errors as me
from remesh.errors import MeshError

if TYPE_CHECKING:  # pragma: no cover
    from fastapi import FastAPI
    from starlette.responses import Response

__all__ = [
    "ServiceError",
    "UnauthorizedError",
    "NotFoundError",
    "ModelNotFoundError",
    "GalleryNotFoundError",
    "ShapeNotFoundError",
    "ConflictError",
    "GalleryModelMismatchError",
    "BadParameterError",
    "OverloadedError",
    "RequestTimeoutError",
    "WorkerCrashedError",
    "CoordinateRangeError",
    "HTTP_STATUS",
    "http_status",
    "PROBLEM_JSON",
    "problem",
    "problem_response",
    "install_handlers",
]

log = logging.getLogger(__name__)
PROBLEM_JSON = "application/problem+json"


class ServiceError(Exception):
    """Base class of service-side errors; ``code`` is a stable slug (status: HTTP_STATUS)."""

    code = "service-error"
    #: extra headers (e.g. ``Retry-After``)
    headers: dict[str, str] = {}


class UnauthorizedError(ServiceError):
    """A write without the configured API key (``X-API-Key`` header)."""

    code = "unauthorized"


class NotFoundError(ServiceError):
    code = "not-found"


class ModelNotFoundError(NotFoundError):
    code = "model-not-found"


class GalleryNotFoundError(NotFoundError):
    code = "gallery-not-found"


class ShapeNotFoundError(NotFoundError):
    code = "shape-not-found"


class ConflictError(ServiceError):
    code = "conflict"


class GalleryModelMismatchError(ConflictError):
    """The gallery holds embeddings of another model (or another version of it): embeddings of
    the served model would not be comparable with them."""

    code = "gallery-model-mismatch"


class BadParameterError(ServiceError):
    """A query / form parameter is well-typed but unusable (wrong task, bad JSON, dimension)."""

    code = "bad-parameter"


class CoordinateRangeError(me.MeshError):
    """Vertex coordinates that are not finite or so large that geometry overflows (a mesh
    scaled by 1e300, one stray vertex at 1e30): refused before the remesher sees them."""

    code = "coordinate-range"


class OverloadedError(ServiceError):
    """Every worker is busy and the queue is full."""

    code = "overloaded"

    def __init__(self, message: str, retry_after_s: int = 2) -> None:
        super().__init__(message)
        self.headers = {"Retry-After": str(int(retry_after_s))}


class RequestTimeoutError(ServiceError):
    """The worker job ran past the hard per-request limit and was killed."""

    code = "request-timeout"


class WorkerCrashedError(ServiceError):
    """A worker process died while handling this input (twice): the input is refused."""

    code = "worker-crashed"


#: The one mapping from error type to HTTP status. An error's status is that of the first class
#: of its MRO listed here, so a new subclass inherits its parent's status until it is listed.
HTTP_STATUS: dict[type[Exception], int] = {
    # the upload (remesh.errors)
    me.MeshError: 422,
    me.MeshParseError: 400,
    me.TooLargeError: 413,
    me.TooManyFacesError: 413,
    me.TooManyVerticesError: 413,
    me.UnsupportedFormatError: 415,
    me.EmptyMeshError: 422,
    me.NonManifoldError: 422,
    me.RemeshFailedError: 422,
    me.BaseSizeUnreachableError: 422,
    me.ModelInputError: 422,
    me.IndexRangeError: 422,
    me.RemeshTimeoutError: 504,
    me.NoPartModelError: 422,
    CoordinateRangeError: 422,
    # the service
    ServiceError: 500,
    UnauthorizedError: 401,
    NotFoundError: 404,
    ConflictError: 409,
    BadParameterError: 422,
    WorkerCrashedError: 422,
    OverloadedError: 503,
    RequestTimeoutError: 504,
}


def http_status(exc: BaseException | type[BaseException]) -> int:
    """The HTTP status of an error (or error type) by :data:`HTTP_STATUS`; 500 when unlisted."""
    cls = exc if isinstance(exc, type) else type(exc)
    return next((HTTP_STATUS[c] for c in cls.__mro__ if c in HTTP_STATUS), 500)


def problem(status: int, code: str, detail: str, instance: str = "",
            extensions: dict[str, Any] | None = None) -> dict[str, Any]:
    """The problem+json body: type, title, status, detail, code, instance, and an error's own
    extension members (RFC 9457), e.g. the routing of a ``no-part-model``."""
    from http import HTTPStatus

    try:
        title = HTTPStatus(status).phrase
    except ValueError:
        title = "Error"
    body: dict[str, Any] = {
        "type": f"/problems/{code}",
        "title": title,
        "status": status,
        "detail": detail,
        "code": code,
    }
    if instance:
        body["instance"] = instance
    for k, v in (extensions or {}).items():
        body.setdefault(k, v)
    return body


def problem_response(
    status: int, code: str, detail: str, instance: str = "", headers: dict[str, str] | None = None,
    extensions: dict[str, Any] | None = None,
) -> Response:
    from starlette.responses import JSONResponse

    return JSONResponse(
        problem(status, code, detail, instance, extensions),
        status_code=status,
        media_type=PROBLEM_JSON,
        headers=headers,
    )


def _status_of(exc: Exception) -> tuple[int, str, dict[str, str]]:
    if isinstance(exc, MeshError | ServiceError):
        return http_status(exc), str(exc.code), dict(getattr(exc, "headers", {}))
    return 500, "internal-error", {}


def install_handlers(app: FastAPI) -> None:
    """Map every error family to problem+json, in this one place."""
    from fastapi.exceptions import RequestValidationError
    from starlette.exceptions import HTTPException
    from starlette.requests import Request

    async def _typed(request: Request, exc: Exception) -> Response:
        status, code, headers = _status_of(exc)
        if status >= 500 and status not in (503, 504):
            log.exception("unexpected error on %s", request.url.path, exc_info=exc)
            detail = "internal error"
        else:
            detail = str(exc) or exc.__class__.__doc__ or code
        return problem_response(status, code, detail, request.url.path, headers,
                                getattr(exc, "extensions", None) if status < 500 else None)

    async def _validation(request: Request, exc: RequestValidationError) -> Response:
        parts = []
        for err in exc.errors():
            loc = ".".join(str(x) for x in err.get("loc", ()))
            parts.append(f"{loc}: {err.get('msg', 'invalid')}")
        return problem_response(422, "invalid-request", "; ".join(parts), request.url.path)

    async def _http(request: Request, exc: HTTPException) -> Response:
        code = {404: "not-found", 405: "method-not-allowed", 413: "too-large"}.get(
            exc.status_code, "http-error")
        return problem_response(
            exc.status_code, code, str(exc.detail), request.url.path, dict(exc.headers or {})
        )

    app.add_exception_handler(MeshError, _typed)
    app.add_exception_handler(ServiceError, _typed)
    app.add_exception_handler(RequestValidationError, _validation)
    app.add_exception_handler(HTTPException, _http)
    app.add_exception_handler(Exception, _typed)
