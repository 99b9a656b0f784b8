"""``create_app(settings) -> FastAPI``: the SubdivNet mesh service.

The lifespan validates and loads the model registry once (refusing to start on a manifest
mismatch), opens the gallery store and starts the worker pool (warmed in the background;
``/readyz`` answers 503 until every worker is warm).
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from .config import Settings
from .errors import install_handlers
from .gallery import open_store
from .metrics import ServiceMetrics
from .middleware import AccessLogMiddleware, BodyLimitMiddleware
from .registry import ModelRegistry
from .routers import galleries, meta, tasks, web
from .runtime import Runtime

__all__ = ["create_app"]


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
        if not registry.entries:
            logging.getLogger(__name__).error("%s: /readyz answers 503", rt.not_ready[1])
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
        docs_url=None,  # served from the package's own assets: routers/web.py
        redoc_url=None,
    )
    app.state.settings = settings
    install_handlers(app)
    app.include_router(tasks.router)
    app.include_router(galleries.router)
    app.include_router(meta.router)
    app.include_router(web.router)
    app.mount("/static", web.static_files(), name="static")
    # the last added runs first: the access log sees the body limit's 413s too
    app.add_middleware(BodyLimitMiddleware, max_upload_bytes=settings.max_upload_bytes)
    app.add_middleware(AccessLogMiddleware, metrics=metrics)
    return app
