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

from .fill import NoMeshesError, gallery_entry, mesh_files, open_all

__all__ = [
    "read_metadata", "gallery_list", "gallery_add", "gallery_remove", "gallery_delete",
    "gallery_search",
]

log = logging.getLogger(__name__)


def read_metadata(path: Path | None) -> dict[str, dict[str, Any]]:
    if path is None:
        return {}
    import csv

    with open(path, newline="") as fh:
        return {row.pop("id"): dict(row) for row in csv.DictReader(fh)}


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
        except (ServiceError, NoMeshesError, OSError, ValueError, BatchSetupError) as e:  # --ray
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
