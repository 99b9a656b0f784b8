"""``subdivnet serve`` and ``subdivnet gallery add DIR`` (bulk indexing with a progress bar)."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

__all__ = ["register", "index_folder"]

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="serve the HTTP API on the bundled models")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--log-level", default=None, help="uvicorn log level (default: settings)")
    p.set_defaults(handler=_serve)

    g = sub.add_parser("gallery", help="manage shape galleries offline")
    gsub = g.add_subparsers(dest="gallery_command", required=True)
    a = gsub.add_parser(
        "add", help="embed every mesh of a folder into a gallery",
        description="Embed every mesh under DIR (id: file stem) into the settings' gallery store. "
        "A running server on the same SQLite store picks the new shapes up on its next call; "
        "Qdrant local mode locks its folder (stop the server, or use a Qdrant server).")
    a.add_argument("dir", help="folder of meshes (searched recursively)")
    a.add_argument("--gallery", default="default", help="gallery name (created if missing)")
    a.add_argument("--model", default=None, help="embedding model (default: the default)")
    a.add_argument("--metadata", type=Path, default=None,
                   help="CSV with an `id` column; other columns become metadata")
    a.add_argument("--workers", type=int, default=None, help="processes (default: settings)")
    a.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run on a Ray cluster (auto | local | ray://host:10001); DIR may be a "
                   "URI; ids already stored are skipped (service/gallery_ray.py)")
    a.set_defaults(handler=_gallery_add)


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from .app import create_app
    from .config import Settings

    settings = Settings()
    logging.getLogger().setLevel(settings.log_level)
    app = create_app(settings)
    uvicorn.run(app, host=args.host, port=args.port, log_level=(args.log_level or "info").lower(),
                access_log=False, timeout_graceful_shutdown=10)
    return 0


def _read_metadata(path: Path | None) -> dict[str, dict[str, Any]]:
    if path is None:
        return {}
    import csv

    with open(path, newline="") as fh:
        return {row.pop("id"): dict(row) for row in csv.DictReader(fh)}


def index_folder(folder: Path | str, gallery: str, model: str | None = None,
                 metadata: dict[str, dict[str, Any]] | None = None,
                 workers: int | None = None, ray: str | None = None) -> dict[str, int]:
    """Embed every mesh under ``folder`` and upsert it into ``gallery`` (id: the file stem).
    Uses the settings' store and models; returns counts ``{"added", "failed"}``."""
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, as_completed, wait
    from multiprocessing import get_context

    from tqdm import tqdm

    from remesh.errors import MeshError

    from .config import Settings
    from .errors import GalleryNotFoundError
    from .gallery import open_store
    from .gallery.base import check_model
    from .jobs import Job, make_job, run_job
    from .registry import ModelRegistry
    from .upload import FORMATS
    from .worker import init_worker

    settings = Settings()
    registry = ModelRegistry.load(settings.models_dir)
    store = open_store(settings)
    metadata = metadata or {}
    try:
        try:
            info = store.get_gallery(gallery)
        except GalleryNotFoundError:
            entry = registry.resolve("embed", model)
            store.create_gallery(gallery, entry.embedding_dim, entry.name, entry.manifest.sha256)
        else:  # an existing gallery is filled only by its own model and version
            entry = registry.resolve("embed", model or info.model or None)
            check_model(info, entry.name, entry.manifest.sha256)
        if ray is not None:  # the same job on a Ray cluster
            from .gallery_ray import add_on_ray

            return add_on_ray(str(folder), store, gallery, entry, settings, metadata, workers, ray)
        files = sorted(p for p in Path(folder).rglob("*")
                       if p.is_file() and p.suffix.lower().lstrip(".") in FORMATS)
        counts = {"added": 0, "failed": 0}
        n = workers or settings.workers

        def job(p: Path) -> Job | None:
            try:
                return make_job(entry, "embed", p.read_bytes(), p.suffix.lower().lstrip("."),
                                settings)
            except MeshError as e:  # over a limit: refused before any work
                failed(p, e)
                return None

        def failed(p: Path, e: Exception) -> None:  # one bad file does not stop the run
            log.warning("%s: %s", p.name, e)
            counts["failed"] += 1

        def collect(fut: Future, p: Path) -> None:
            try:
                emb = fut.result().answer.embedding
            except Exception as e:
                failed(p, e)
                return
            store.add(gallery, p.stem, emb, {"file": p.name, **metadata.get(p.stem, {})})
            counts["added"] += 1

        with ProcessPoolExecutor(n, mp_context=get_context(settings.start_method),
                                 initializer=init_worker,
                                 initargs=(settings.ort_threads, {entry.name: str(entry.path)})
                                 ) as ex, tqdm(total=len(files), desc=f"gallery {gallery}") as bar:
            pending: dict[Future, Path] = {}
            for p in files:  # at most 2 jobs per worker in flight: bounded memory
                if (j := job(p)) is None:
                    bar.update()
                    continue
                pending[ex.submit(run_job, j)] = p
                while len(pending) >= 2 * n:
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in done:
                        collect(fut, pending.pop(fut))
                        bar.update()
            for fut in as_completed(list(pending)):
                collect(fut, pending.pop(fut))
                bar.update()
        return counts
    finally:
        store.close()


def _gallery_add(args: argparse.Namespace) -> int:
    from batch.ray_runner import BatchSetupError

    from .errors import ServiceError

    try:
        counts = index_folder(args.dir, args.gallery, args.model, _read_metadata(args.metadata),
                              args.workers, args.ray)
    except ServiceError as e:  # unknown model, a gallery of another model version, ...
        log.error("gallery %s: %s (%s)", args.gallery, e, e.code)
        return 2
    except (OSError, ValueError, BatchSetupError) as e:  # --ray: a bad URI, no cluster
        log.error("gallery %s: %s", args.gallery, e)
        return 2
    log.info("gallery %s: %s", args.gallery, json.dumps(counts))
    return 0 if counts["added"] or not counts["failed"] else 1
