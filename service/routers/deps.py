"""Shared route helpers: the app's runtime, reading an upload with its limit, the API key."""

from __future__ import annotations

import hmac

from fastapi import Request, UploadFile

from ..errors import UnauthorizedError
from ..runtime import Runtime
from ..upload import file_type_of

__all__ = ["runtime", "read_upload", "require_api_key"]


def runtime(request: Request) -> Runtime:
    return request.app.state.runtime


async def read_upload(request: Request, file: UploadFile, file_type: str | None = None
                      ) -> tuple[bytes, str]:
    """``(bytes, format)``: 415 for an unknown format; at most ``max_upload_bytes + 1`` bytes
    are read (the limits are checked once, by ``service.jobs.make_job``: 413 above)."""
    ft = file_type_of(file.filename, file_type)
    data = await file.read(runtime(request).settings.max_upload_bytes + 1)
    return data, ft


def require_api_key(request: Request) -> None:
    """Gallery writes need ``X-API-Key`` when ``settings.api_key`` is set (401 otherwise)."""
    key = runtime(request).settings.api_key
    if not key:
        return
    got = request.headers.get("x-api-key", "")
    if not hmac.compare_digest(got.encode(), key.encode()):
        raise UnauthorizedError("this write needs a valid X-API-Key header")
