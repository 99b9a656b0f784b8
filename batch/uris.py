"""Input and output locations by URI, for jobs that run on other machines.

A plain path (``meshes/``, ``/data/psb``) is a local or shared-filesystem path (an NFS mount
every Ray node sees) and needs nothing extra. A URI with a scheme goes through ``fsspec``
(installed with the ``ray`` extra): ``file:///data/psb`` always works; ``s3://bucket/meshes``
needs ``s3fs``, ``gs://`` ``gcsfs``, ``az://`` ``adlfs`` (install the one you use; none is a
dependency of this project). Credentials come from the usual place of each (environment,
``~/.aws``, instance role), on every Ray node.

Every function takes and returns strings, so a location travels to a worker unchanged.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path, PurePosixPath
from typing import Any

__all__ = ["is_uri", "join", "name_of", "list_files", "read_bytes", "exists", "local_copy",
           "put_file", "write_text", "read_text", "check_folder"]


def is_uri(location: str) -> bool:
    """``scheme://...`` (fsspec), as opposed to a plain path."""
    return "://" in str(location)


def _fs(location: str) -> tuple[Any, str]:
    try:
        import fsspec
    except ModuleNotFoundError as e:  # pragma: no cover - depends on the install
        raise ValueError(f"{location}: URIs need fsspec (pip install 'subdivnet[ray]')") from e
    try:
        return fsspec.core.url_to_fs(location)
    except (ImportError, ValueError) as e:  # e.g. s3:// without s3fs
        raise ValueError(f"{location}: {e}") from None


def join(base: str, name: str) -> str:
    return f"{str(base).rstrip('/')}/{name}" if is_uri(base) else str(Path(base) / name)


def name_of(location: str) -> str:
    """The file name (last path segment) of a path or URI."""
    return PurePosixPath(str(location).rstrip("/")).name


def check_folder(location: str) -> None:
    """Raise ``FileNotFoundError`` naming ``location`` when it is not a folder."""
    if is_uri(location):
        fs, path = _fs(location)
        ok = fs.isdir(path)
    else:
        ok = Path(location).is_dir()
    if not ok:
        raise FileNotFoundError(f"{location}: no such folder")


def list_files(location: str, suffixes: tuple[str, ...], recursive: bool = False) -> list[str]:
    """Files under the folder ``location`` whose suffix (lower case, with the dot) is one of
    ``suffixes``, sorted; URIs keep their scheme. A missing folder is ``FileNotFoundError``."""
    check_folder(location)
    if not is_uri(location):
        root = Path(location)
        found = root.rglob("*") if recursive else root.iterdir()
        return sorted(str(p) for p in found if p.is_file() and p.suffix.lower() in suffixes)
    fs, path = _fs(location)
    names = fs.find(path) if recursive else fs.ls(path, detail=False)
    scheme = str(location).split("://", 1)[0]
    return sorted(f"{scheme}://{n.lstrip('/') if scheme != 'file' else n}" for n in names
                  if PurePosixPath(n).suffix.lower() in suffixes and fs.isfile(n))


def read_bytes(location: str) -> bytes:
    if not is_uri(location):
        return Path(location).read_bytes()
    fs, path = _fs(location)
    with fs.open(path, "rb") as fh:
        return fh.read()


def read_text(location: str) -> str:
    return read_bytes(location).decode()


def write_text(location: str, text: str) -> None:
    """Write ``text`` to ``location`` (atomically for a local path)."""
    if not is_uri(location):
        tmp = f"{location}.tmp"
        Path(tmp).write_text(text)
        os.replace(tmp, location)
        return
    fs, path = _fs(location)
    with fs.open(path, "w") as fh:
        fh.write(text)


def exists(location: str) -> bool:
    if not is_uri(location):
        return Path(location).exists()
    fs, path = _fs(location)
    return bool(fs.exists(path))


def put_file(local: str, location: str) -> None:
    """Copy the local file ``local`` to ``location`` (a path or a URI)."""
    if not is_uri(location):
        if os.path.abspath(local) != os.path.abspath(location):
            shutil.copyfile(local, location)
        return
    fs, path = _fs(location)
    fs.put_file(local, path)


@contextmanager
def local_copy(location: str) -> Iterator[str]:
    """A local path holding the file at ``location`` (the path itself when it is local; a
    temporary copy, same file name, removed afterwards, for a URI)."""
    if not is_uri(location):
        yield str(location)
        return
    with tempfile.TemporaryDirectory(prefix="subdivnet-") as tmp:
        dst = os.path.join(tmp, name_of(location))
        fs, path = _fs(location)
        fs.get_file(path, dst)
        yield dst
