"""``GET /v1/models``, ``/healthz`` (process up), ``/readyz`` (workers warm), ``/metrics``."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import Response

from ..errors import problem_response
from ..metrics import CONTENT_TYPE_LATEST
from ..schemas import ModelsResponse
from .deps import runtime

__all__ = ["router"]

router = APIRouter(tags=["meta"])


@router.get("/v1/models", response_model=ModelsResponse)
async def models(request: Request) -> dict:
    """Every loaded model's manifest: task, labels, label ids, depth, metrics; and
    ``defaults``, the model each task gets without ``?model=``."""
    reg = runtime(request).registry
    return {"models": [reg.entries[n].describe() for n in reg.names()],
            "defaults": reg.defaults(), "routing": reg.routing()}


@router.get("/healthz")
async def healthz() -> dict:
    """Liveness: the process answers."""
    return {"status": "ok"}


@router.get("/readyz", response_model=None,
            responses={503: {"description": "workers not warm yet"}})
async def readyz(request: Request) -> Response | dict:
    """Readiness: models loaded and validated, every worker warm (numba kernels, sessions);
    503 with the reason (``no-models`` or ``not-ready``) otherwise."""
    rt = runtime(request)
    if not rt.ready:
        code, reason = rt.not_ready
        return problem_response(503, code, reason, "/readyz",
                                {"Retry-After": str(rt.settings.retry_after_s)})
    return {"status": "ready", "models": rt.registry.names(), "workers": rt.pool.workers,
            "in_flight": rt.pool.in_flight}


@router.get("/metrics")
async def metrics(request: Request) -> Response:
    """Prometheus metrics."""
    return Response(runtime(request).metrics.render(), media_type=CONTENT_TYPE_LATEST)
