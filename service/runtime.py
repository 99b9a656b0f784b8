"""What the routes call: one :class:`Runtime` per app, holding the registry, worker pool, gallery
store and metrics. No web framework here: routes read the upload, call one method, return."""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict
from typing import Any

from batch.executor import remesh_budget_s

from .config import Settings
from .errors import BadParameterError
from .gallery import GalleryStore
from .gallery.base import hit_dicts, search_excluding
from .gallery.previews import PREVIEW_FACES, PreviewStore
from .jobs import JobResult, RouteCandidate, make_job, run_job
from .metrics import ServiceMetrics
from .pool import WorkerPool
from .registry import ModelEntry, ModelRegistry
from .upload import UploadLimits, check_upload, mesh_geometry
from .worker import warm_jobs

__all__ = ["Runtime"]

log = logging.getLogger(__name__)


class Runtime:
    """The service's state and operations (one per app)."""

    def __init__(self, settings: Settings, registry: ModelRegistry, store: GalleryStore,
                 metrics: ServiceMetrics) -> None:
        self.settings = settings
        self.registry = registry
        self.store = store
        self.previews = PreviewStore(settings.gallery_dir / "previews")
        self.metrics = metrics
        models = {e.name: str(e.path) for e in registry.entries.values()}
        self.pool = WorkerPool(
            settings.workers, settings.max_queue, settings.request_timeout_s,
            models=models, threads=settings.ort_threads, start_method=settings.start_method,
            retry_after_s=settings.retry_after_s, warm=settings.warm_workers,
            warm_jobs=warm_jobs(list(registry.entries.values())) if settings.warm_workers else (),
        )
        self.pool.on_restart = lambda reason: metrics.restarts.labels(reason=reason).inc()
        metrics.bind_pool(lambda: self.pool.in_flight, lambda: self.pool.queue_depth)
        self._warm_task: asyncio.Task | None = None
        # gallery calls leave the event loop; one thread serialises them for embedded stores
        remote = settings.gallery_backend == "qdrant" and bool(settings.qdrant_url)
        self._store_threads = ThreadPoolExecutor(8 if remote else 1, thread_name_prefix="gallery")

    # --- lifecycle ----------------------------------------------------------------------------
    async def start(self) -> None:
        self.pool.start()
        if self.settings.warm_workers:
            self._warm_task = asyncio.create_task(self.pool.warm())
        else:
            self.pool.ready = True

    async def stop(self) -> None:
        if self._warm_task is not None and not self._warm_task.done():
            self._warm_task.cancel()
        self.pool.close()
        self._store_threads.shutdown(wait=True)
        self.store.close()

    @property
    def ready(self) -> bool:
        return self.pool.ready and bool(self.registry.entries)

    @property
    def not_ready(self) -> tuple[str, str]:
        """``(code, reason)`` of ``/readyz``'s 503 (``("", "")`` when ready)."""
        if not self.registry.entries:
            return ("no-models", f"no models: {self.settings.models_dir} holds no "
                    "<model>/manifest.json; set SUBDIVNET_MODELS_DIR to a folder of models")
        return ("", "") if self.pool.ready else ("not-ready", "workers are warming up")

    # --- inference ----------------------------------------------------------------------------
    async def _job(self, task: str, entry: ModelEntry, data: bytes, file_type: str,
                   **kw: Any) -> JobResult:
        job = make_job(entry, task, data, file_type, self.settings, **kw)  # limits checked
        # the remesher's budget shrinks by the time the job waited for a worker
        result = await self.pool.run(run_job, job, fit=lambda left: (dataclasses.replace(
            job, remesh_timeout_s=min(job.remesh_timeout_s, remesh_budget_s(left))),))
        self.metrics.observe_stages(result.timings)
        return result

    async def _run(self, task: str, entry: ModelEntry, data: bytes, file_type: str,
                   **kw: Any) -> dict[str, Any]:
        result = await self._job(task, entry, data, file_type, **kw)
        return {**result.to_dict(), "model": result.model or entry.name}

    async def mesh(self, data: bytes, file_type: str) -> bytes:
        """The upload as the service parses it (``upload.mesh_geometry``), for the viewer."""
        limits = UploadLimits.from_settings(self.settings)
        check_upload(data, file_type, limits)
        return await self.pool.run(mesh_geometry, data, file_type, limits)

    async def classify(self, data: bytes, file_type: str, model: str | None,
                       votes: int | None = None, top_k: int = 5) -> dict[str, Any]:
        _check_range("top_k", top_k, 1, self.settings.max_top_k)
        entry = self.registry.resolve("classify", model)
        return await self._run("classify", entry, data, file_type,
                               seeds=self._seeds(votes, entry), top_k=top_k)

    def _seeds(self, votes: int | None, entry: ModelEntry) -> tuple[int, ...]:
        """The remeshings' seeds: ``votes=`` checked against its range, else the model's own
        default votes (``Manifest.votes``), at most ``max_votes``."""
        if votes is None:
            return tuple(range(min(entry.manifest.votes, self.settings.max_votes)))
        _check_range("votes", votes, 1, self.settings.max_votes)
        return tuple(range(votes))

    async def segment(self, data: bytes, file_type: str, model: str | None, fmt: str = "json",
                      probabilities: bool = False, votes: int | None = None) -> dict[str, Any]:
        routed = [] if model else self.registry.segment_candidates()
        entry = routed[0] if routed else self.registry.resolve("segment", model)
        candidates = tuple(RouteCandidate(e.name, str(e.path), e.manifest) for e in routed)
        # routed without votes=: route on one remeshing, the chosen model answers with its own
        seeds = (0,) if routed and votes is None else self._seeds(votes, entry)
        chosen_votes = self.settings.max_votes if routed and votes is None else 0
        out = await self._run("segment", entry, data, file_type, fmt=fmt,
                              probabilities=probabilities, seeds=seeds,
                              candidates=candidates, chosen_votes=chosen_votes)
        return out  # its legend (and a GLB's asset.extras) made by stage 4, answers.segment

    async def embed(self, data: bytes, file_type: str, model: str | None) -> dict[str, Any]:
        entry = self.registry.resolve("embed", model)
        return await self._run("embed", entry, data, file_type)

    # --- galleries ----------------------------------------------------------------------------
    async def _store(self, method: str, *args: Any, **kw: Any) -> Any:
        fn = functools.partial(getattr(self.store, method), *args, **kw)
        return await asyncio.get_running_loop().run_in_executor(self._store_threads, fn)

    async def create_gallery(self, name: str, model: str | None) -> dict[str, Any]:
        entry = self.registry.resolve("embed", model)
        dim = entry.embedding_dim
        if not dim:
            raise BadParameterError(f"model {entry.name!r} does not state its embedding size")
        return asdict(await self._store("create_gallery", name, dim, entry.name,
                                        entry.manifest.output_version))

    def _gallery_model(self, info: Any) -> str:
        """The embedding model for ``info`` (``gallery.base.gallery_model``)."""
        from .gallery.base import gallery_model

        return gallery_model(self.registry, info).name

    async def list_galleries(self) -> list[dict[str, Any]]:
        return [asdict(g) for g in await self._store("list_galleries")]

    async def get_gallery(self, name: str) -> dict[str, Any]:
        return asdict(await self._store("get_gallery", name))

    async def delete_gallery(self, name: str) -> None:
        await self._store("delete_gallery", name)
        self.previews.drop(name)

    async def add_shape(self, gallery: str, shape_id: str, data: bytes, file_type: str,
                        metadata: dict[str, Any] | None) -> dict[str, Any]:
        info = await self._store("get_gallery", gallery)
        from .gallery.base import check_shape_id

        check_shape_id(shape_id)
        entry = self.registry.resolve("embed", self._gallery_model(info))
        res = await self._job("embed", entry, data, file_type, preview_faces=PREVIEW_FACES)
        await self._store("add", gallery, shape_id, res.answer.embedding, metadata or {})
        if res.preview is not None:
            self.previews.put(gallery, shape_id, res.preview)
        out = {"id": shape_id, "gallery": gallery, "model": entry.name,
               "metadata": metadata or {}}
        if res.answer.in_distribution is not None:
            out["in_distribution"] = res.answer.in_distribution
        return out

    async def get_preview(self, gallery: str, shape_id: str) -> bytes:
        """A stored shape's preview mesh (``upload.pack_geometry`` bytes); 404 without one."""
        await self._store("get", gallery, shape_id)  # 404 for an unknown gallery or shape
        return self.previews.get(gallery, shape_id)

    async def get_shape(self, gallery: str, shape_id: str, embedding: bool) -> dict[str, Any]:
        s = await self._store("get", gallery, shape_id)
        return {"id": s.id, "metadata": s.metadata,
                "embedding": s.embedding if embedding else None}

    async def delete_shape(self, gallery: str, shape_id: str) -> None:
        await self._store("delete", gallery, shape_id)
        self.previews.delete(gallery, shape_id)

    async def search(self, gallery: str, k: int, shape_id: str | None, data: bytes | None,
                     file_type: str | None, flt: dict[str, Any] | None,
                     include_query: bool = False) -> dict[str, Any]:
        """Top-k by an uploaded mesh (embedded with the gallery's model) or a stored id; a
        search by id is one store call (one thread hop) and leaves the query shape itself out
        of the hits unless ``include_query``."""
        _check_range("k", k, 0, self.settings.max_top_k)
        query: list[float] | None = None
        extra: dict[str, Any] = {}
        if data is not None and file_type is not None:
            info = await self._store("get_gallery", gallery)
            answer = await self.embed(data, file_type, self._gallery_model(info))
            query = answer["embedding"]
            if answer.get("in_distribution") is not None:
                extra["query_in_distribution"] = answer["in_distribution"]
        elif not shape_id:
            raise BadParameterError("search needs an uploaded `file` or a stored shape `id`")

        def one_call() -> tuple[Any, list, float]:
            g = self.store.get_gallery(gallery)
            q = query if query is not None else self.store.get(gallery, str(shape_id)).embedding
            t0 = time.perf_counter()  # the search alone
            own = query is not None or include_query  # else the query shape itself left out
            found = search_excluding(self.store, gallery, q, k, flt,
                                     None if own else str(shape_id))
            return g, found, time.perf_counter() - t0

        loop = asyncio.get_running_loop()
        info, hits, dt = await loop.run_in_executor(self._store_threads, one_call)
        self.metrics.search.observe(dt)
        out = hit_dicts(hits, self.registry.gallery_calibration(info))
        return {"hits": out, "model": info.model, "search_ms": 1000.0 * dt, **extra}


def _check_range(name: str, value: int, low: int, high: int) -> None:
    """The one rule for a request's counts (``votes``, ``top_k``, ``k``): a value outside
    ``[low, high]`` (``high`` from the settings, ``SUBDIVNET_MAX_*``) is a 422 that says the
    range, never silently cut."""
    if not low <= value <= high:
        raise BadParameterError(f"{name} must be in [{low}, {high}], got {value}")
