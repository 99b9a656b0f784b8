"""Filling a gallery from mesh files, folders or a URI: ``subdivnet gallery add``, local
processes or Ray actors through the one executor (``batch.executor``).

The per-shape job is :func:`embed_shape` (the service's own embed job, ``jobs.make_job`` +
``jobs.run_job``, in a worker set up by ``worker.init_worker``: one onnxruntime session per
worker); the driver alone writes the store, :data:`BATCH_SIZE` shapes per call, and the
previews. A location may be a URI (:mod:`batch.uris`: ``s3://bucket/meshes`` with ``s3fs``
installed, ``--ray`` only); a worker reads its mesh itself, so the driver never holds the
collection's bytes. Shape ids are file stems. A file that fails (an unreadable mesh, a worker
that crashed or hung on it twice) is listed with its reason and the run goes on; what was
embedded is kept even when the run is stopped. On Ray a fill is resumable: ids the gallery
already holds are skipped (locally every file is embedded again and replaces its entry). For a
cluster the store is Qdrant (``SUBDIVNET_GALLERY_BACKEND=qdrant``, ``SUBDIVNET_QDRANT_URL``).
"""

from __future__ import annotations

import logging
from pathlib import Path, PurePosixPath
from typing import Any

from batch.uris import list_files, name_of, read_bytes

from ..errors import ShapeNotFoundError
from .base import check_name, count_failure, count_unlike, fill_counts

__all__ = ["embed_shape", "index_folder", "mesh_files", "open_all", "gallery_entry",
           "NoMeshesError", "BATCH_SIZE"]

log = logging.getLogger(__name__)

#: shapes per store write
BATCH_SIZE = 128


class NoMeshesError(ValueError):
    """A path that does not exist, or no mesh file under the paths given."""


def mesh_files(paths: list[Path]) -> list[Path]:
    """The mesh files among ``paths`` (files kept, folders searched recursively), sorted per
    path; :class:`NoMeshesError` for a missing path or when there is no mesh at all."""
    from ..upload import FORMATS

    def is_mesh(p: Path) -> bool:
        return p.is_file() and p.suffix.lower().lstrip(".") in FORMATS

    files: list[Path] = []
    for path in paths:
        if not path.exists():
            raise NoMeshesError(f"no such file or folder: {path}")
        files += [path] if is_mesh(path) else sorted(p for p in path.rglob("*") if is_mesh(p))
    if not files:
        raise NoMeshesError(f"no mesh files ({', '.join(FORMATS)}) in {', '.join(map(str, paths))}")
    return files


def open_all(models: bool = True) -> tuple[Any, Any, Any, Any]:
    """``(settings, registry, store, previews)`` of the environment's settings; without
    ``models`` the registry is None (listing and removing never load a model)."""
    from ..config import Settings
    from ..registry import ModelRegistry
    from . import open_store
    from .previews import PreviewStore

    settings = Settings()
    registry = ModelRegistry.load(settings.models_dir) if models else None
    return (settings, registry, open_store(settings),
            PreviewStore(settings.gallery_dir / "previews"))


def gallery_entry(store: Any, registry: Any, gallery: str, model: str | None,
                   create: bool = False) -> Any:
    """The embedding model of ``gallery`` (refused when it was filled by another model or
    version); with ``create``, a missing gallery is created for ``model``."""
    from ..errors import GalleryNotFoundError
    from .base import check_model, gallery_model

    try:
        info = store.get_gallery(gallery)
    except GalleryNotFoundError:
        if not create:
            raise
        entry = registry.resolve("embed", model)
        store.create_gallery(gallery, entry.embedding_dim, entry.name,
                             entry.manifest.output_version)
        return entry
    if model is None:
        return gallery_model(registry, info)
    entry = registry.resolve("embed", model)
    check_model(info, entry.name, entry.manifest.output_version)
    return entry


def embed_shape(entry: Any, location: str, settings: Any, preview_faces: int = 0
                ) -> dict[str, Any]:  # fmt: skip
    """The per-shape job: the embedding of the mesh at ``location`` (path or URI),
    ``{"embedding": [E], "in_distribution": bool | None, "preview": bytes | None}``, or
    ``{"error": {"type", "message"}}``; never raises for a bad mesh."""
    from remesh.errors import MeshError

    from ..jobs import make_job, run_job

    try:
        data = read_bytes(location)
        job = make_job(entry, "embed", data, PurePosixPath(location).suffix.lower().lstrip("."),
                       settings, preview_faces=preview_faces)
        res = run_job(job)
    except (MeshError, OSError, ValueError) as e:  # ValueError: a location fsspec refuses
        return {"error": {"type": type(e).__name__, "message": str(e)}}
    return {"embedding": list(res.answer.embedding),
            "in_distribution": res.answer.in_distribution, "preview": res.preview}


def index_folder(folder: Path | str | list[Path], gallery: str, model: str | None = None,
                 metadata: dict[str, dict[str, Any]] | None = None,
                 workers: int | None = None, ray: str | None = None) -> dict[str, Any]:
    """Embed every mesh of ``folder`` (a folder, a file, or a list of them:
    :func:`mesh_files`; with ``ray`` one folder or URI) and upsert it with a preview into
    ``gallery`` (id: the file stem), created if missing (only once the paths hold meshes).
    Uses the settings' store and models; returns :func:`gallery.base.fill_counts` (``added``,
    ``failed`` with each file's reason in ``failures``, ``out_of_distribution``: added shapes
    whose answer says ``in_distribution: false``, each logged by id), with ``ray`` also
    ``skipped`` (ids already stored) and ``retried``."""
    from batch.executor import executor, hard_limit_s

    from ..worker import init_worker
    from .previews import PREVIEW_FACES

    paths = folder if isinstance(folder, list) else [folder]
    if ray is None:
        locations = [str(p) for p in mesh_files([Path(p) for p in paths])]
    elif len(paths) != 1:
        raise ValueError("--ray takes one folder or URI")
    check_name(gallery)
    settings, registry, store, previews = open_all()
    metadata = metadata or {}
    try:
        entry = gallery_entry(store, registry, gallery, model, create=True)
        counts = fill_counts()
        if ray is not None:  # resumable: what is stored is skipped
            from ..upload import FORMATS

            found = list_files(str(paths[0]), tuple(f".{f}" for f in FORMATS), recursive=True)
            locations = [f for f in found if not _stored(store, gallery, PurePosixPath(f).stem)]
            counts |= {"skipped": len(found) - len(locations), "retried": 0}
        batch: list[tuple[str, list[float], dict[str, Any]]] = []

        def flush() -> None:
            counts["added"] += store.add_many(gallery, batch)
            batch.clear()

        jobs = ((f, (entry, f, settings, PREVIEW_FACES)) for f in locations)
        with executor(ray, workers or settings.workers, init_worker,
                      (settings.ort_threads, {entry.name: str(entry.path)}),
                      timeout_s=hard_limit_s(settings.remesh_timeout_s),
                      start_method=settings.start_method, name="gallery") as pool:
            try:
                for f, out in pool.imap(embed_shape, jobs, progress=f"gallery {gallery}",
                                        total=len(locations)):
                    sid = PurePosixPath(f).stem
                    if not isinstance(out, dict):  # a TaskFailure: crashed or hung twice
                        out = {"error": out.row()}
                    if "error" in out:  # one bad file does not stop the run
                        count_failure(counts, sid, name_of(f), out["error"]["type"],
                                      out["error"]["message"])
                        continue
                    batch.append((sid, out["embedding"],
                                  {"file": name_of(f), **metadata.get(sid, {})}))
                    if out.get("preview") is not None:
                        previews.put(gallery, sid, out["preview"])
                    count_unlike(counts, sid, out.get("in_distribution"))
                    if len(batch) >= BATCH_SIZE:
                        flush()
            finally:  # what was embedded is kept, even when the run is stopped
                flush()
                if ray is not None:
                    counts["retried"] = pool.stats.retried
        return counts
    finally:
        store.close()


def _stored(store: Any, gallery: str, shape_id: str) -> bool:
    try:
        store.get(gallery, shape_id)
    except ShapeNotFoundError:
        return False
    return True
