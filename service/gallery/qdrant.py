"""The distributed gallery backend: Qdrant (a server, or its embedded local mode for tests).

One Qdrant collection per gallery (``subdivnet_g_<name>``, cosine distance) and one small
collection ``subdivnet_galleries`` holding each gallery's description. Point ids are UUIDv5 of
the shape id (Qdrant ids must be integers or UUIDs); the shape id and its metadata travel in the
payload (``sid``, ``metadata``). Writes use ``wait=True``: acknowledged means applied. Search is
exact by default (``exact=False``: Qdrant's HNSW index, faster on large galleries, recall < 1).
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from ..errors import ConflictError, GalleryNotFoundError, ShapeNotFoundError
from .base import GalleryInfo, Hit, Shape, check_filter, check_name, check_shape_id, unit_vector

__all__ = ["QdrantGalleryStore"]

_META = "subdivnet_galleries"
_NS = uuid.UUID("6f1c7a52-3b7e-4d0c-9a51-2d5e9f0b8c11")


def _collection(name: str) -> str:
    return f"subdivnet_g_{name}"


def _pid(text: str) -> str:
    return str(uuid.uuid5(_NS, text))


class QdrantGalleryStore:
    """:class:`GalleryStore` on Qdrant: ``url`` for a server, else local mode at ``path``."""

    def __init__(self, path: str | Path | None = None, url: str = "", api_key: str = "",
                 exact: bool = True) -> None:
        from qdrant_client import QdrantClient, models

        self._m = models
        #: exact (brute-force) search by default; HNSW approximate search as an option
        self._params = models.SearchParams(exact=exact)
        if url:
            self._client = QdrantClient(url=url, api_key=api_key or None)
        else:
            assert path is not None, "qdrant local mode needs a path"
            Path(path).mkdir(parents=True, exist_ok=True)
            self._client = QdrantClient(path=str(path))
        if not self._client.collection_exists(_META):
            self._client.create_collection(
                _META, vectors_config=models.VectorParams(size=1, distance=models.Distance.DOT)
            )

    # --- galleries ----------------------------------------------------------------------------
    def _info(self, name: str) -> GalleryInfo:
        got = self._client.retrieve(_META, [_pid(name)], with_payload=True)
        if not got:
            raise GalleryNotFoundError(f"no gallery {name!r}")
        p = got[0].payload or {}
        count = self._client.count(_collection(name), exact=True).count
        return GalleryInfo(name, int(p["dim"]), str(p.get("model", "")), int(count),
                           float(p.get("created_at", 0.0)), str(p.get("model_version", "")))

    def create_gallery(self, name: str, dim: int, model: str = "", model_version: str = ""
                       ) -> GalleryInfo:
        m = self._m
        check_name(name)
        if self._client.retrieve(_META, [_pid(name)]):
            raise ConflictError(f"gallery {name!r} exists")
        coll = _collection(name)
        if self._client.collection_exists(coll):  # left over from an interrupted delete
            self._client.delete_collection(coll)
        self._client.create_collection(
            coll, vectors_config=m.VectorParams(size=int(dim), distance=m.Distance.COSINE)
        )
        now = time.time()
        payload = {"name": name, "dim": int(dim), "model": model, "created_at": now,
                   "model_version": model_version}
        self._client.upsert(_META, [m.PointStruct(id=_pid(name), vector=[1.0], payload=payload)],
                            wait=True)
        return GalleryInfo(name, int(dim), model, 0, now, model_version)

    def list_galleries(self) -> list[GalleryInfo]:
        points, _ = self._client.scroll(_META, limit=10_000, with_payload=True)
        names = sorted(str((p.payload or {}).get("name")) for p in points)
        return [self._info(n) for n in names]

    def get_gallery(self, name: str) -> GalleryInfo:
        return self._info(name)

    def delete_gallery(self, name: str) -> None:
        self._info(name)
        self._client.delete(_META, points_selector=self._m.PointIdsList(points=[_pid(name)]),
                            wait=True)
        self._client.delete_collection(_collection(name))

    # --- shapes -------------------------------------------------------------------------------
    def add(self, gallery: str, shape_id: str, embedding: Sequence[float],
            metadata: dict[str, Any] | None = None) -> None:
        self.add_many(gallery, [(shape_id, embedding, metadata or {})])

    def add_many(self, gallery: str,
                 items: Iterable[tuple[str, Sequence[float], dict[str, Any]]]) -> int:
        info = self._info(gallery)
        points = []
        for sid, emb, meta in items:
            check_shape_id(sid)
            vec = unit_vector(emb, info.dim)
            points.append(self._m.PointStruct(
                id=_pid(sid), vector=vec.tolist(),
                payload={"sid": sid, "metadata": dict(meta or {})},
            ))
        if points:
            self._client.upsert(_collection(gallery), points, wait=True)
        return len(points)

    def _point(self, gallery: str, shape_id: str, vectors: bool = False) -> Any:
        self._info(gallery)
        got = self._client.retrieve(_collection(gallery), [_pid(shape_id)], with_payload=True,
                                    with_vectors=vectors)
        if not got:
            raise ShapeNotFoundError(f"no shape {shape_id!r} in gallery {gallery!r}")
        return got[0]

    def get(self, gallery: str, shape_id: str) -> Shape:
        p = self._point(gallery, shape_id, vectors=True)
        vec = p.vector if isinstance(p.vector, list) else list(p.vector.values())[0]
        return Shape(shape_id, [float(x) for x in vec], dict((p.payload or {}).get("metadata", {})))

    def delete(self, gallery: str, shape_id: str) -> None:
        self._point(gallery, shape_id)
        self._client.delete(_collection(gallery),
                            points_selector=self._m.PointIdsList(points=[_pid(shape_id)]),
                            wait=True)

    def _filter(self, flt: dict[str, list[Any]] | None) -> Any:
        if flt is None:
            return None
        m = self._m
        must = []
        for key, vals in flt.items():
            match = m.MatchValue(value=vals[0]) if len(vals) == 1 else m.MatchAny(any=vals)
            must.append(m.FieldCondition(key=f"metadata.{key}", match=match))
        return m.Filter(must=must)

    def search(self, gallery: str, embedding: Sequence[float], k: int = 10,
               filter: dict[str, Any] | None = None) -> list[Hit]:
        flt = check_filter(filter)
        info = self._info(gallery)
        q = unit_vector(embedding, info.dim)
        if k <= 0:
            return []
        res = self._client.query_points(_collection(gallery), query=q.tolist(), limit=int(k),
                                        query_filter=self._filter(flt), with_payload=True,
                                        search_params=self._params)
        return [Hit(str((p.payload or {})["sid"]), float(p.score),
                    dict((p.payload or {}).get("metadata", {}))) for p in res.points]

    def close(self) -> None:
        self._client.close()
