"""``subdivnet gallery add DIR --ray ADDRESS``: the local pool's job (``jobs.make_job`` +
``jobs.run_job``, one embedding per mesh) on Ray actors set up by ``worker.init_worker`` (one
onnxruntime session per worker), written through the settings' store in batches.

``DIR`` may be a URI (:mod:`batch.uris`: ``s3://bucket/meshes`` with ``s3fs`` installed); a
worker reads its mesh itself, so the driver never holds the collection's bytes. Shape ids are
file stems, as in the local run. Resumable: ids the gallery already holds are skipped (delete
them, or fill a new gallery, to embed them again). For a cluster the store is Qdrant
(``SUBDIVNET_GALLERY_BACKEND=qdrant``, ``SUBDIVNET_QDRANT_URL``): workers never touch the store,
only the driver writes, ``batch_size`` shapes per call.
"""

from __future__ import annotations

import logging
from pathlib import PurePosixPath
from typing import TYPE_CHECKING, Any

from batch.ray_runner import RayPool, TaskFailure
from batch.uris import list_files, name_of, read_bytes

from .errors import ShapeNotFoundError
from .gallery.base import count_failure, count_unlike, fill_counts

if TYPE_CHECKING:  # pragma: no cover
    from .config import Settings
    from .gallery.base import GalleryStore
    from .registry import ModelEntry

__all__ = ["embed_location", "add_on_ray", "BATCH_SIZE"]

log = logging.getLogger(__name__)

#: shapes per store write
BATCH_SIZE = 128


def embed_location(entry: ModelEntry, location: str, settings: Settings) -> dict[str, Any]:
    """Worker: the embedding of the mesh at ``location`` (path or URI) by the local run's job,
    ``{"embedding": [E], "in_distribution": bool | None}``, or ``{"error": {"type",
    "message"}}``; never raises."""
    from remesh.errors import MeshError

    from .jobs import make_job, run_job

    try:
        data = read_bytes(location)
        job = make_job(entry, "embed", data, PurePosixPath(location).suffix.lower().lstrip("."),
                       settings)
        answer = run_job(job).answer
        return {"embedding": list(answer.embedding), "in_distribution": answer.in_distribution}
    except (MeshError, OSError, ValueError) as e:  # ValueError: a location fsspec refuses
        return {"error": {"type": type(e).__name__, "message": str(e)}}


def _stored(store: GalleryStore, gallery: str, shape_id: str) -> bool:
    try:
        store.get(gallery, shape_id)
    except ShapeNotFoundError:
        return False
    return True


def add_on_ray(location: str, store: GalleryStore, gallery: str, entry: ModelEntry,
               settings: Settings, metadata: dict[str, dict[str, Any]], workers: int | None,
               address: str, batch_size: int = BATCH_SIZE) -> dict[str, int]:
    """Embed every mesh under ``location`` not yet in ``gallery`` on the Ray cluster at
    ``address``; returns counts ``{"added", "failed", "out_of_distribution", "skipped",
    "retried"}`` (``gallery.base.fill_counts``). The remesher
    stops itself after ``settings.remesh_timeout_s``; a job still running after twice the
    request timeout + 30 s is a hang: its worker is killed and the mesh retried."""
    from .upload import FORMATS
    from .worker import init_worker

    files = list_files(str(location), tuple(f".{f}" for f in FORMATS), recursive=True)
    todo = [f for f in files if not _stored(store, gallery, PurePosixPath(f).stem)]
    counts = {**fill_counts(), "skipped": len(files) - len(todo), "retried": 0}
    batch: list[tuple[str, list[float], dict[str, Any]]] = []

    def flush() -> None:
        counts["added"] += store.add_many(gallery, batch)
        batch.clear()

    n = workers or settings.workers
    with RayPool(address, n, init=init_worker,
                 initargs=(settings.ort_threads, {entry.name: str(entry.path)}),
                 timeout_s=2.0 * settings.request_timeout_s + 30.0, name="gallery") as pool:
        jobs = ((f, (entry, f, settings)) for f in todo)
        try:
            for f, out in pool.imap(embed_location, jobs, progress=f"gallery {gallery}",
                                    total=len(todo)):
                if isinstance(out, TaskFailure):
                    out = {"error": {"type": out.type, "message": out.message}}
                sid = PurePosixPath(f).stem
                if "error" in out:  # one bad file does not stop the run
                    count_failure(counts, sid, name_of(f), out["error"]["type"],
                                  out["error"]["message"])
                    continue
                batch.append((sid, out["embedding"], {"file": name_of(f), **metadata.get(sid, {})}))
                count_unlike(counts, sid, out.get("in_distribution"))
                if len(batch) >= batch_size:
                    flush()
        finally:  # what was embedded is kept, even when the run is stopped
            flush()
            counts["retried"] = pool.stats.retried
    return counts
