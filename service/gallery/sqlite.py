"""The embedded gallery store: SQLite in WAL mode for durability, exact search in memory.

Every acknowledged write is durable: ``journal_mode=WAL`` with ``synchronous=FULL`` fsyncs the
WAL at each commit, and a method returns only after its commit. At start-up the in-memory index
(:class:`~service.gallery.memory.MemoryIndex`: one ``[N, E] float32`` matrix per gallery, ids and
metadata alongside) is rebuilt from SQLite.
Search is one matrix-vector product (cosine similarity of unit vectors) and a partial sort:
exact, ~1 ms for 100k x 16 and ~7 ms for 100k x 128 on one core (memory bound).

Thread-safe (one connection, one lock): the service calls it from a thread pool. Several
processes may share the file (a ``subdivnet gallery add`` run beside the server, replicas on one
host): each call checks ``PRAGMA data_version`` (a few microseconds) and reloads the in-memory
index when another connection has committed.
"""

from __future__ import annotations

import json
import logging
import sqlite3
import threading
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConflictError, GalleryNotFoundError, ShapeNotFoundError
from .base import (
    GalleryInfo,
    Hit,
    Shape,
    check_filter,
    check_name,
    check_shape_id,
    unit_vector,
)
from .memory import MemoryIndex

__all__ = ["SQLiteGalleryStore"]

log = logging.getLogger(__name__)

_SCHEMA = """
CREATE TABLE IF NOT EXISTS galleries (
    name TEXT PRIMARY KEY, dim INTEGER NOT NULL, model TEXT NOT NULL, created_at REAL NOT NULL,
    model_version TEXT NOT NULL DEFAULT ''
);
CREATE TABLE IF NOT EXISTS shapes (
    gallery TEXT NOT NULL REFERENCES galleries(name) ON DELETE CASCADE,
    id TEXT NOT NULL, vector BLOB NOT NULL, metadata TEXT NOT NULL,
    PRIMARY KEY (gallery, id)
);
"""


class SQLiteGalleryStore:
    """:class:`GalleryStore` on one SQLite file (WAL, synchronous=FULL) + in-memory exact search."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        self._db = sqlite3.connect(str(self.path), check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute("PRAGMA foreign_keys=ON")
        self._db.executescript(_SCHEMA)
        self._migrate()
        self._info: dict[str, GalleryInfo] = {}
        self._index: dict[str, MemoryIndex] = {}
        self._version = self._data_version()
        self._rebuild()

    def _migrate(self) -> None:
        """Stores written before galleries kept their model version gain the column ('')."""
        cols = {row[1] for row in self._db.execute("PRAGMA table_info(galleries)")}
        if "model_version" in cols:
            return
        try:
            self._db.execute(
                "ALTER TABLE galleries ADD COLUMN model_version TEXT NOT NULL DEFAULT ''"
            )
            log.info("gallery store %s: added galleries.model_version", self.path)
        except sqlite3.OperationalError as e:  # another process migrated it just now
            if "duplicate column" not in str(e):
                raise

    def _data_version(self) -> int:
        return int(self._db.execute("PRAGMA data_version").fetchone()[0])

    def _sync(self) -> None:
        """Reload when another connection (a CLI bulk add, a second replica) has committed."""
        v = self._data_version()
        if v != self._version:
            log.info("gallery store %s changed by another process: reloading", self.path)
            self._version = v
            self._rebuild()

    def _rebuild(self) -> None:
        t0 = time.monotonic()
        self._info.clear()
        self._index.clear()
        rows = self._db.execute("SELECT name, dim, model, created_at, model_version FROM galleries")
        for name, dim, model, created, version in rows:
            self._info[name] = GalleryInfo(name, int(dim), model, 0, float(created), version)
            self._index[name] = MemoryIndex(int(dim))
        for gallery, sid, blob, meta in self._db.execute("SELECT * FROM shapes"):
            idx = self._index[gallery]
            idx.put(sid, np.frombuffer(blob, dtype=np.float32), json.loads(meta))
        total = sum(i.n for i in self._index.values())
        log.info("gallery store %s: %d galleries, %d shapes loaded in %.2f s", self.path,
                 len(self._info), total, time.monotonic() - t0)

    def _gallery(self, name: str) -> MemoryIndex:
        self._sync()
        idx = self._index.get(name)
        if idx is None:
            raise GalleryNotFoundError(f"no gallery {name!r}")
        return idx

    def _write(self, sql_batches: list[tuple[str, Iterable[tuple]]]) -> None:
        """Run statements in one transaction; returns after the durable commit."""
        cur = self._db.cursor()
        cur.execute("BEGIN IMMEDIATE")
        try:
            for sql, rows in sql_batches:
                cur.executemany(sql, rows)
        except BaseException:
            cur.execute("ROLLBACK")
            raise
        cur.execute("COMMIT")

    # --- galleries ----------------------------------------------------------------------------
    def create_gallery(self, name: str, dim: int, model: str = "", model_version: str = ""
                       ) -> GalleryInfo:
        check_name(name)
        with self._lock:
            self._sync()
            if name in self._info:
                raise ConflictError(f"gallery {name!r} exists")
            info = GalleryInfo(name, int(dim), model, 0, time.time(), model_version)
            self._write([("INSERT INTO galleries (name, dim, model, created_at, model_version) "
                          "VALUES (?, ?, ?, ?, ?)",
                          [(name, int(dim), model, info.created_at, model_version)])])
            self._info[name] = info
            self._index[name] = MemoryIndex(int(dim))
            return info

    def list_galleries(self) -> list[GalleryInfo]:
        with self._lock:
            self._sync()
            return [self.get_gallery(n) for n in sorted(self._info)]

    def get_gallery(self, name: str) -> GalleryInfo:
        with self._lock:
            idx = self._gallery(name)
            i = self._info[name]
            return GalleryInfo(i.name, i.dim, i.model, idx.n, i.created_at, i.model_version)

    def delete_gallery(self, name: str) -> None:
        with self._lock:
            self._gallery(name)
            self._write([("DELETE FROM shapes WHERE gallery = ?", [(name,)]),
                         ("DELETE FROM galleries WHERE name = ?", [(name,)])])
            del self._info[name], self._index[name]

    # --- shapes -------------------------------------------------------------------------------
    def add(self, gallery: str, shape_id: str, embedding: Sequence[float],
            metadata: dict[str, Any] | None = None) -> None:
        self.add_many(gallery, [(shape_id, embedding, metadata or {})])

    def add_many(self, gallery: str,
                 items: Iterable[tuple[str, Sequence[float], dict[str, Any]]]) -> int:
        with self._lock:
            idx = self._gallery(gallery)
            rows = []
            for sid, emb, meta in items:
                check_shape_id(sid)
                vec = unit_vector(emb, idx.dim)
                meta = dict(meta or {})
                rows.append((gallery, sid, vec.tobytes(), json.dumps(meta), vec, meta))
            if not rows:
                return 0
            self._write([("INSERT OR REPLACE INTO shapes VALUES (?, ?, ?, ?)",
                          [r[:4] for r in rows])])
            for _, sid, _, _, vec, meta in rows:
                idx.put(sid, vec, meta)
            return len(rows)

    def get(self, gallery: str, shape_id: str) -> Shape:
        with self._lock:
            idx = self._gallery(gallery)
            row = idx.pos.get(shape_id)
            if row is None:
                raise ShapeNotFoundError(f"no shape {shape_id!r} in gallery {gallery!r}")
            return Shape(shape_id, idx.matrix[row].tolist(), dict(idx.meta[row]))

    def delete(self, gallery: str, shape_id: str) -> None:
        with self._lock:
            idx = self._gallery(gallery)
            if shape_id not in idx.pos:
                raise ShapeNotFoundError(f"no shape {shape_id!r} in gallery {gallery!r}")
            self._write([("DELETE FROM shapes WHERE gallery = ? AND id = ?",
                          [(gallery, shape_id)])])
            idx.remove(shape_id)

    def search(self, gallery: str, embedding: Sequence[float], k: int = 10,
               filter: dict[str, Any] | None = None) -> list[Hit]:
        flt = check_filter(filter)
        with self._lock:
            idx = self._gallery(gallery)
            q = unit_vector(embedding, idx.dim)
            return idx.search(q, int(k), flt)

    def close(self) -> None:
        with self._lock:
            self._db.close()
