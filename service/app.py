"""``create_app(settings) -> FastAPI``: the SubdivNet mesh service.

The lifespan validates and loads the model registry once (refusing to start on a manifest
mismatch), opens the gallery store and starts the worker pool (warmed in the background;
``/readyz`` answers 503 until every worker is warm).
"""

from __future__ import annotations

import logging
import time
import uuid
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI

from .config import Settings
from .errors import install_handlers, problem
from .gallery import open_store
from .metrics import ServiceMetrics
from .models import ModelRegistry
from .routers import galleries, inference, meta
from .runtime import Runtime

__all__ = ["create_app"]

log = logging.getLogger("service.access")
#: multipart framing allowed on top of ``max_upload_bytes`` before the body is refused
_FRAMING = 64 * 1024


class _Edge:
    """Pure ASGI middleware: refuses oversize bodies by Content-Length (413 before any parsing)
    or while streaming, counts requests and latencies per route, logs one line per request
    and echoes (or makes) an ``X-Request-ID``."""

    def __init__(self, app: Any, settings: Settings, metrics: ServiceMetrics) -> None:
        self.app = app
        self.max_body = settings.max_upload_bytes + _FRAMING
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

        length = headers.get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_body:
            await self._too_large(scope, _send, int(length))
        else:
            await self.app(scope, self._counting(receive), _send)
        dt = time.perf_counter() - t0
        route = scope.get("route")
        endpoint = getattr(route, "path", None) or "unmatched"
        self.metrics.requests.labels(endpoint, scope["method"], str(status["code"])).inc()
        self.metrics.latency.labels(endpoint).observe(dt)
        log.info("request_id=%s method=%s path=%s status=%d ms=%.1f", rid.decode(),
                 scope["method"], scope["path"], status["code"], 1000 * dt)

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

    async def _too_large(self, scope: dict, send: Any, length: int) -> None:
        import json

        body = json.dumps(problem(
            413, "too-large", f"request body has {length} bytes, the limit is {self.max_body}",
            scope["path"],
        )).encode()
        await send({"type": "http.response.start", "status": 413, "headers": [
            (b"content-type", b"application/problem+json"),
            (b"content-length", str(len(body)).encode()), (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})


def create_app(settings: Settings | None = None) -> FastAPI:
    """The app on ``settings`` (default: from the environment)."""
    settings = settings or Settings()
    metrics = ServiceMetrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        defaults = {"classify": settings.default_classify_model,
                    "segment": settings.default_segment_model,
                    "embed": settings.default_embed_model}
        registry = ModelRegistry.load(settings.models_dir, defaults)
        if not settings.api_key:
            logging.getLogger(__name__).warning("no SUBDIVNET_API_KEY: gallery writes are open")
        rt = Runtime(settings, registry, open_store(settings), metrics)
        app.state.runtime = rt
        await rt.start()
        try:
            yield
        finally:
            await rt.stop()

    app = FastAPI(
        title="SubdivNet mesh service",
        version="0.1.0",
        description="Classify, segment (labels on the uploaded faces) and embed meshes; "
        "search shape galleries. Errors are application/problem+json.",
        lifespan=lifespan,
    )
    app.state.settings = settings
    install_handlers(app)
    app.include_router(inference.router)
    app.include_router(galleries.router)
    app.include_router(meta.router)
    app.add_middleware(_Edge, settings=settings, metrics=metrics)
    return app
