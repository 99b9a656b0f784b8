"""Shape galleries: one :class:`GalleryStore` interface, an embedded SQLite-WAL store (default)
and a Qdrant backend."""

from __future__ import annotations

from typing import TYPE_CHECKING

from .base import GalleryInfo, GalleryStore, Hit, Shape
from .sqlite import SQLiteGalleryStore

if TYPE_CHECKING:  # pragma: no cover
    from ..config import Settings

__all__ = ["GalleryInfo", "GalleryStore", "Hit", "Shape", "SQLiteGalleryStore", "open_store"]


def open_store(settings: Settings) -> GalleryStore:
    """The store the settings name: ``sqlite`` (``gallery_dir/gallery.sqlite3``), or ``qdrant``
    (a server at ``qdrant_url``, else local mode in ``gallery_dir/qdrant``)."""
    if settings.gallery_backend == "qdrant":
        from .qdrant import QdrantGalleryStore

        return QdrantGalleryStore(path=settings.gallery_dir / "qdrant", url=settings.qdrant_url,
                                  api_key=settings.qdrant_api_key, exact=settings.qdrant_exact)
    return SQLiteGalleryStore(settings.gallery_dir / "gallery.sqlite3")
