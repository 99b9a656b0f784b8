"""The ``subdivnet gallery`` commands (``list | add | remove | delete | search``) on the
settings' store, without a server. Each handler returns the exit status: 0 done (``add``: at
least one shape added; a file that fails is a warning, and counted), 1 no file could be added,
2 a bad path, name or id (one error line; nothing changed). Results are JSON on stdout;
progress and errors go to stderr. The parsers are ``service.cli``'s."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from pathlib import Path
from typing import Any

__all__ = [
    "mesh_files", "read_metadata", "open_all", "gallery_entry", "gallery_list", "gallery_add",
    "gallery_remove", "gallery_delete", "gallery_search",
]

log = logging.getLogger(__name__)


class _NoMeshes(ValueError):
    """A path that does not exist, or no mesh file under the paths given."""


def mesh_files(paths: list[Path]) -> list[Path]:
    """The mesh files among ``paths`` (files kept, folders searched recursively), sorted per
    path; :class:`_NoMeshes` for a missing path or when there is no mesh at all."""
    from ..upload import FORMATS

    def is_mesh(p: Path) -> bool:
        return p.is_file() and p.suffix.lower().lstrip(".") in FORMATS

    files: list[Path] = []
    for path in paths:
        if not path.exists():
            raise _NoMeshes(f"no such file or folder: {path}")
        files += [path] if is_mesh(path) else sorted(p for p in path.rglob("*") if is_mesh(p))
    if not files:
        raise _NoMeshes(f"no mesh files ({', '.join(FORMATS)}) in {', '.join(map(str, paths))}")
    return files


def read_metadata(path: Path | None) -> dict[str, dict[str, Any]]:
    if path is None:
        return {}
    import csv

    with open(path, newline="") as fh:
        return {row.pop("id"): dict(row) for row in csv.DictReader(fh)}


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


def _out(obj: Any) -> None:
    sys.stdout.write(json.dumps(obj, indent=1) + "\n")


def _guarded(fn: Any) -> Any:
    """A gallery command: a :class:`ServiceError` (unknown gallery, shape or model, bad name,
    another model's gallery) or a bad path is one error line and exit status 2."""
    import functools

    @functools.wraps(fn)
    def run(args: argparse.Namespace) -> int:
        from batch.executor import BatchSetupError

        from ..errors import ServiceError

        try:
            return fn(args)
        except (ServiceError, _NoMeshes, OSError, ValueError, BatchSetupError) as e:  # --ray
            code = getattr(e, "code", "bad-path")
            log.error("gallery %s: %s (%s)", args.gallery_command, e, code)
            return 2
    return run


@_guarded
def gallery_add(args: argparse.Namespace) -> int:
    from .fill import index_folder

    counts = index_folder(list(args.paths), args.gallery, args.model,
                          read_metadata(args.metadata), args.workers, getattr(args, "ray", None))
    _out({"gallery": args.gallery, **counts})
    return 0 if counts["added"] or not counts["failed"] else 1


@_guarded
def gallery_list(args: argparse.Namespace) -> int:
    _, _, store, _ = open_all(models=False)
    try:
        _out([dataclasses.asdict(g) for g in store.list_galleries()])
    finally:
        store.close()
    return 0


@_guarded
def gallery_remove(args: argparse.Namespace) -> int:
    _, _, store, previews = open_all(models=False)
    try:
        for sid in args.ids:  # all known first: nothing is removed when one id is wrong
            store.get(args.gallery, sid)
        for sid in args.ids:
            store.delete(args.gallery, sid)
            previews.delete(args.gallery, sid)
    finally:
        store.close()
    _out({"gallery": args.gallery, "removed": len(args.ids)})
    return 0


@_guarded
def gallery_delete(args: argparse.Namespace) -> int:
    _, _, store, previews = open_all(models=False)
    try:
        store.delete_gallery(args.name)
        previews.drop(args.name)
    finally:
        store.close()
    _out({"deleted": args.name})
    return 0


@_guarded
def gallery_search(args: argparse.Namespace) -> int:
    from ..jobs import make_job, run_job
    from .base import hit_dicts, search_excluding

    settings, registry, store, _ = open_all()
    try:
        entry = gallery_entry(store, registry, args.gallery, None)
        k = max(0, args.k)
        if args.id is not None:
            hits = search_excluding(store, args.gallery, store.get(args.gallery, args.id).embedding,
                                    k, exclude=args.id)
        else:
            mesh_files([args.file])
            job = make_job(entry, "embed", args.file.read_bytes(),
                           args.file.suffix.lower().lstrip("."))
            hits = store.search(args.gallery, run_job(job).answer.embedding, k)
        calibration = registry.gallery_calibration(store.get_gallery(args.gallery))
    finally:
        store.close()
    _out(hit_dicts(hits, calibration))
    return 0
