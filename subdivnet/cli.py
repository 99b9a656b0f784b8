"""``subdivnet`` command line: one dispatcher, each package registers its own subcommands.

Sub-CLIs import their heavy dependencies (torch, fastapi) only when their command runs, so
``subdivnet remesh`` never loads torch and ``subdivnet serve`` never loads torch either.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

__all__ = ["main"]

_DESCRIPTION = """\
SubdivNet: classify 3D meshes, label their parts face by face, and find similar shapes.

  subdivnet serve                      the HTTP API and the viewer page (http://127.0.0.1:8000/)
  subdivnet gallery add DIR --gallery G   fill a shape gallery (list, remove, delete, search)
  subdivnet remesh | train | export | evaluate   build and check your own models

Run `subdivnet COMMAND --help` for each command."""

# (module, function registering subparsers); missing optional packages are skipped
_REGISTRARS = (
    ("remesh.cli", "register"),
    ("model_export.cli", "register"),
    ("service.cli", "register"),
    ("evaluation.evaluate", "register"),
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="subdivnet", description=_DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    for module, func in _REGISTRARS:
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:  # a package not yet written / not installed
            logging.getLogger(__name__).debug("skipping %s: %s", module, e)
            continue
        getattr(mod, func)(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else getattr(args, "quiet_log", logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    return int(args.handler(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
