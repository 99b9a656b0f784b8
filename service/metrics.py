"""Prometheus metrics of one app (its own registry, so several apps can live in one process).

* ``subdivnet_requests_total{endpoint, method, status}`` — requests answered;
* ``subdivnet_request_seconds{endpoint}`` — end-to-end latency;
* ``subdivnet_stage_seconds{stage}`` — per worker stage: load, repair, simplify, decimate,
  subdivide, hierarchy, remesh (their sum), features, inference, export;
* ``subdivnet_queue_depth`` / ``subdivnet_in_flight`` — admitted jobs waiting / running;
* ``subdivnet_worker_restarts_total`` — pool replacements (timeouts, crashes);
* ``subdivnet_gallery_search_seconds`` — search alone.
"""

from __future__ import annotations

from collections.abc import Callable

from prometheus_client import (
    CONTENT_TYPE_LATEST,
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    generate_latest,
)

__all__ = ["ServiceMetrics", "CONTENT_TYPE_LATEST"]

_LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0,
                    30.0, 60.0)
_FAST_BUCKETS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 1.0)


class ServiceMetrics:
    """The metrics of one app instance."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.requests = Counter("subdivnet_requests", "Requests answered",
                                ["endpoint", "method", "status"], registry=r)
        self.latency = Histogram("subdivnet_request_seconds", "End-to-end request latency",
                                 ["endpoint"], buckets=_LATENCY_BUCKETS, registry=r)
        self.stage = Histogram("subdivnet_stage_seconds", "Worker time per pipeline stage",
                               ["stage"], buckets=_LATENCY_BUCKETS, registry=r)
        self.queue_depth = Gauge("subdivnet_queue_depth", "Admitted jobs waiting for a worker",
                                 registry=r)
        self.in_flight = Gauge("subdivnet_in_flight", "Admitted worker jobs", registry=r)
        self.restarts = Counter("subdivnet_worker_restarts", "Worker pool replacements",
                                ["reason"], registry=r)
        self.search = Histogram("subdivnet_gallery_search_seconds", "Gallery search alone",
                                buckets=_FAST_BUCKETS, registry=r)

    def observe_stages(self, timings: dict[str, float]) -> None:
        for stage, seconds in timings.items():
            self.stage.labels(stage=stage).observe(float(seconds))

    def bind_pool(self, in_flight: Callable[[], float], queue_depth: Callable[[], float]) -> None:
        """Read the gauges from the pool at scrape time."""
        self.in_flight.set_function(in_flight)
        self.queue_depth.set_function(queue_depth)

    def render(self) -> bytes:
        return generate_latest(self.registry)
