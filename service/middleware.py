"""The two pure ASGI middlewares around every request (outermost first):

* :class:`AccessLogMiddleware` — echoes (or makes) an ``X-Request-ID``, counts requests and
  latencies per route, logs one line per request;
* :class:`BodyLimitMiddleware` — refuses a body over ``max_upload_bytes`` plus multipart framing
  with 413, by ``Content-Length`` before anything is read, or while it streams in (chunked).
"""

from __future__ import annotations

import json
import logging
import time
import uuid
from typing import Any

from .errors import problem
from .metrics import ServiceMetrics

__all__ = ["AccessLogMiddleware", "BodyLimitMiddleware", "FRAMING_BYTES"]

log = logging.getLogger("service.access")
#: multipart framing allowed on top of ``max_upload_bytes`` before the body is refused
FRAMING_BYTES = 64 * 1024


class AccessLogMiddleware:
    """Request id, per-route request counts and latencies, one log line per request."""

    def __init__(self, app: Any, metrics: ServiceMetrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        status = {"code": 500}
        headers = dict(scope.get("headers") or [])
        rid = headers.get(b"x-request-id", b"")[:64] or uuid.uuid4().hex.encode()
        if not rid.isascii() or not rid.replace(b"-", b"").isalnum():
            rid = uuid.uuid4().hex.encode()

        async def _send(message: dict) -> None:
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
                message["headers"] = [*message.get("headers", []), (b"x-request-id", rid)]
            await send(message)

        await self.app(scope, receive, _send)
        dt = time.perf_counter() - t0
        route = scope.get("route")
        endpoint = getattr(route, "path", None) or "unmatched"
        self.metrics.requests.labels(endpoint, scope["method"], str(status["code"])).inc()
        self.metrics.latency.labels(endpoint).observe(dt)
        log.info("request_id=%s method=%s path=%s status=%d ms=%.1f", rid.decode(),
                 scope["method"], scope["path"], status["code"], 1000 * dt)


class BodyLimitMiddleware:
    """413 for a request body over ``max_upload_bytes + FRAMING_BYTES``."""

    def __init__(self, app: Any, max_upload_bytes: int) -> None:
        self.app = app
        self.max_body = max_upload_bytes + FRAMING_BYTES

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = dict(scope.get("headers") or []).get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_body:
            await self._refuse(scope, send, int(length))
        else:
            await self.app(scope, self._counting(receive), send)

    def _counting(self, receive: Any) -> Any:
        """``receive`` that refuses a body (e.g. chunked, no Content-Length) past the limit."""
        seen = {"n": 0}
        limit = self.max_body

        async def _receive() -> dict:
            message = await receive()
            if message["type"] == "http.request":
                seen["n"] += len(message.get("body", b""))
                if seen["n"] > limit:
                    from starlette.exceptions import HTTPException

                    raise HTTPException(413, f"request body exceeds {limit} bytes")
            return message

        return _receive

    async def _refuse(self, scope: dict, send: Any, length: int) -> None:
        body = json.dumps(problem(
            413, "too-large", f"request body has {length} bytes, the limit is {self.max_body}",
            scope["path"],
        )).encode()
        await send({"type": "http.response.start", "status": 413, "headers": [
            (b"content-type", b"application/problem+json"),
            (b"content-length", str(len(body)).encode()), (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})
