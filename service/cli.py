"""``subdivnet serve`` and ``subdivnet gallery list | add | remove | delete | search``
(``add``: bulk indexing with a progress bar and a preview per shape)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

__all__ = ["register", "index_folder"]

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    from .config import settings_help

    p = sub.add_parser(
        "serve", help="serve the HTTP API, the viewer page (/) and the docs (/docs)",
        description="Serve the HTTP API on the models of SUBDIVNET_MODELS_DIR (default: the "
        "bundled ones); open http://HOST:PORT/ for the viewer, /docs for the API.",
        epilog=settings_help(), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default: %(default)s)")
    p.add_argument("--port", type=int, default=8000, help="port (default: %(default)s)")
    p.add_argument("--log-level", default=None,
                   help="uvicorn log level (default: SUBDIVNET_LOG_LEVEL)")
    p.set_defaults(handler=_serve)

    g = sub.add_parser(
        "gallery", help="manage shape galleries: list | add | remove | delete | search",
        description="Shape galleries in the settings' store (SUBDIVNET_GALLERY_DIR, "
        "SUBDIVNET_GALLERY_BACKEND). Exit status: 0 done, 1 no file could be added, 2 bad "
        "path, name or id (nothing changed).")
    gsub = g.add_subparsers(dest="gallery_command", required=True, metavar="COMMAND")
    _gallery_parsers(gsub)


def _gallery_parsers(gsub: argparse._SubParsersAction) -> None:
    """One parser per gallery command; each sets ``handler`` (``service.gallery.commands``)."""
    from .gallery import commands as c

    ls = gsub.add_parser("list", help="galleries with their model and size")
    ls.set_defaults(handler=c.gallery_list)

    a = gsub.add_parser(
        "add", help="embed mesh files or folders of meshes into a gallery",
        description="Embed every mesh given (files, or folders searched recursively; id: the "
        "file stem) into a gallery, with a progress bar; a small preview of each is kept for "
        "the viewer. A running server on the same SQLite store picks the new shapes up on its "
        "next call; Qdrant local mode locks its folder (stop the server, or use a Qdrant server).")
    a.add_argument("paths", nargs="+", metavar="PATH",
                   help="mesh files and / or folders of meshes (with --ray: one folder or URI)")
    a.add_argument("--gallery", default="default", help="gallery name, created if missing "
                   "(default: %(default)s)")
    a.add_argument("--model", default=None, help="embedding model (default: the default one)")
    a.add_argument("--metadata", type=Path, default=None,
                   help="CSV with an `id` column (the file stem); other columns become metadata "
                   "(e.g. id,class)")
    a.add_argument("--workers", type=int, default=None,
                   help="processes (default: SUBDIVNET_WORKERS)")
    a.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run on a Ray cluster (auto | local | ray://host:10001); PATH may be a "
                   "URI (s3://..., with its fsspec package); ids already stored are skipped; "
                   "no previews (docs/deploy.md)")
    a.set_defaults(handler=c.gallery_add)

    rm = gsub.add_parser("remove", help="remove shapes from a gallery by id")
    rm.add_argument("ids", nargs="+", metavar="ID")
    rm.add_argument("--gallery", required=True)
    rm.set_defaults(handler=c.gallery_remove)

    d = gsub.add_parser("delete", help="delete a gallery and all its shapes")
    d.add_argument("name")
    d.set_defaults(handler=c.gallery_delete)

    s = gsub.add_parser("search", help="the shapes most similar to a mesh file or a stored id")
    q = s.add_mutually_exclusive_group(required=True)
    q.add_argument("file", type=Path, nargs="?", help="query mesh file")
    q.add_argument("--id", help="query by a stored shape's id (left out of the hits)")
    s.add_argument("--gallery", required=True)
    s.add_argument("-k", type=int, default=10, help="hits (default: %(default)s)")
    s.set_defaults(handler=c.gallery_search)


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from .app import create_app
    from .config import Settings

    settings = Settings()
    logging.getLogger().setLevel(settings.log_level)
    app = create_app(settings)
    level = (args.log_level or settings.log_level).lower()
    uvicorn.run(app, host=args.host, port=args.port, log_level=level,
                access_log=False, timeout_graceful_shutdown=10)
    return 0


def index_folder(folder: Path | list[Path], gallery: str, model: str | None = None,
                 metadata: dict[str, dict[str, Any]] | None = None,
                 workers: int | None = None, ray: str | None = None) -> dict[str, int]:
    """Embed every mesh of ``folder`` (a folder, a file, or a list of them: :func:`mesh_files`)
    and upsert it with a preview into ``gallery`` (id: the file stem), created if missing
    (only once the paths hold meshes). Uses the settings' store and models; returns counts
    ``{"added", "failed", "failures", "out_of_distribution"}`` (``gallery.base.fill_counts``;
    the last: added shapes whose answer says
    ``in_distribution: false``, each logged by id). ``ray``: the same job on a Ray cluster at
    that address (``service.gallery_ray``; ``folder`` one folder or URI)."""
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, as_completed, wait
    from multiprocessing import get_context

    from tqdm import tqdm

    from remesh.errors import MeshError

    from .gallery.base import check_name, count_failure, count_unlike, fill_counts
    from .gallery.commands import gallery_entry, mesh_files, open_all
    from .gallery.previews import PREVIEW_FACES
    from .jobs import Job, make_job, run_job
    from .worker import init_worker

    paths = folder if isinstance(folder, list) else [folder]
    if ray is None:
        files = mesh_files([Path(p) for p in paths])
    elif len(paths) != 1:
        raise ValueError("--ray takes one folder or URI")
    check_name(gallery)
    settings, registry, store, previews = open_all()
    metadata = metadata or {}
    try:
        entry = gallery_entry(store, registry, gallery, model, create=True)
        if ray is not None:  # the same job on a Ray cluster
            from .gallery_ray import add_on_ray

            return add_on_ray(str(paths[0]), store, gallery, entry, settings, metadata, workers,
                              ray)
        counts = fill_counts()
        n = workers or settings.workers

        def job(p: Path) -> Job | None:
            try:
                return make_job(entry, "embed", p.read_bytes(), p.suffix.lower().lstrip("."),
                                settings, preview_faces=PREVIEW_FACES)
            except MeshError as e:  # over a limit: refused before any work
                failed(p, e)
                return None

        def failed(p: Path, e: Exception) -> None:  # one bad file does not stop the run
            count_failure(counts, p.stem, str(p), type(e).__name__, str(e))

        def collect(fut: Future, p: Path) -> None:
            try:
                res = fut.result()
            except Exception as e:
                failed(p, e)
                return
            store.add(gallery, p.stem, res.answer.embedding,
                      {"file": p.name, **metadata.get(p.stem, {})})
            if res.preview is not None:
                previews.put(gallery, p.stem, res.preview)
            counts["added"] += 1
            count_unlike(counts, p.stem, res.answer.in_distribution)

        with ProcessPoolExecutor(n, mp_context=get_context(settings.start_method),
                                 initializer=init_worker,
                                 initargs=(settings.ort_threads, {entry.name: str(entry.path)})
                                 ) as ex, tqdm(total=len(files), desc=f"gallery {gallery}",
                                               unit="mesh") as bar:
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
