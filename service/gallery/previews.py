"""Preview meshes of gallery shapes: a small mesh per shape (stored at ``gallery add``, served by
id for the viewer's hit thumbnails), kept as files beside the gallery store, whatever its
backend: ``gallery_dir/previews/<gallery>/<sha1(id)>.bin``.

A preview is the packed geometry of :func:`service.upload.pack_geometry` (a remeshed level of
at most :data:`PREVIEW_FACES` faces). Writes go through a temporary file and ``os.replace``, so a
reader never sees half a preview.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

from ..errors import ShapeNotFoundError
from .base import check_name, check_shape_id

__all__ = ["PREVIEW_FACES", "PreviewStore"]

#: faces of a stored preview, at most
PREVIEW_FACES = 2000


class PreviewStore:
    """Preview files under ``root`` (``Settings.gallery_dir / "previews"``)."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    def _path(self, gallery: str, shape_id: str) -> Path:
        key = hashlib.sha1(check_shape_id(shape_id).encode()).hexdigest()
        return self.root / check_name(gallery) / f"{key}.bin"

    def put(self, gallery: str, shape_id: str, data: bytes) -> None:
        path = self._path(gallery, shape_id)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(data)
        os.replace(tmp, path)

    def get(self, gallery: str, shape_id: str) -> bytes:
        path = self._path(gallery, shape_id)
        try:
            return path.read_bytes()
        except FileNotFoundError:
            raise ShapeNotFoundError(
                f"no preview of shape {shape_id!r} in gallery {gallery!r}") from None

    def delete(self, gallery: str, shape_id: str) -> None:
        self._path(gallery, shape_id).unlink(missing_ok=True)

    def drop(self, gallery: str) -> None:
        """Remove every preview of ``gallery``."""
        shutil.rmtree(self.root / check_name(gallery), ignore_errors=True)
