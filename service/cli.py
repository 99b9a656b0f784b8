"""``subdivnet serve`` and ``subdivnet gallery list | add | remove | delete | search``
(``add``: bulk indexing with a progress bar and a preview per shape)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

__all__ = ["register"]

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
    # commands that only print their JSON answer log warnings and errors only (-v: everything)
    ls.set_defaults(handler=c.gallery_list, quiet_log=logging.WARNING)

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
    rm.set_defaults(handler=c.gallery_remove, quiet_log=logging.WARNING)

    d = gsub.add_parser("delete", help="delete a gallery and all its shapes")
    d.add_argument("name")
    d.set_defaults(handler=c.gallery_delete, quiet_log=logging.WARNING)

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
