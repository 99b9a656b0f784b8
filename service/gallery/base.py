"""The gallery store interface (:class:`GalleryStore`) and what its backends share.

A gallery holds shapes: a string id, an L2-normalised embedding ``[E] float32`` and a JSON
metadata object. Search is by cosine similarity (higher is closer), optionally restricted by a
metadata filter: ``{"key": value}`` keeps shapes whose ``metadata[key] == value``;
``{"key": [v1, v2]}`` keeps those whose value is any of them; several keys must all match.
Filter values are strings, integers or booleans (what every backend can index).

Adding a shape under an id that exists replaces it (upsert). Every backend passes the same
contract tests (``tests/test_gallery_store.py``).
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..errors import BadParameterError, GalleryModelMismatchError

__all__ = [
    "GalleryInfo",
    "Shape",
    "Hit",
    "hit_dicts",
    "count_unlike",
    "GalleryStore",
    "check_name",
    "check_model",
    "check_shape_id",
    "check_filter",
    "unit_vector",
    "matches",
]

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_MAX_ID = 256

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class GalleryInfo:
    name: str
    dim: int
    model: str = ""
    count: int = 0
    created_at: float = 0.0
    #: ``Manifest.output_version`` of the embedding model the gallery was filled with (its ONNX
    #: sha256, plus frame and rotations where not the defaults; "" = not recorded, a gallery
    #: created before versions were kept)
    model_version: str = ""


@dataclass(frozen=True)
class Shape:
    id: str
    embedding: list[float]
    metadata: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Hit:
    id: str
    score: float
    metadata: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class GalleryStore(Protocol):
    """What the service needs from a gallery backend. Errors: ``GalleryNotFoundError``,
    ``ShapeNotFoundError``, ``ConflictError`` (gallery exists), ``BadParameterError``."""

    def create_gallery(self, name: str, dim: int, model: str = "", model_version: str = ""
                       ) -> GalleryInfo: ...

    def list_galleries(self) -> list[GalleryInfo]: ...

    def get_gallery(self, name: str) -> GalleryInfo: ...

    def delete_gallery(self, name: str) -> None: ...

    def add(self, gallery: str, shape_id: str, embedding: Sequence[float],
            metadata: dict[str, Any] | None = None) -> None: ...

    def add_many(self, gallery: str,
                 items: Iterable[tuple[str, Sequence[float], dict[str, Any]]]) -> int: ...

    def get(self, gallery: str, shape_id: str) -> Shape: ...

    def delete(self, gallery: str, shape_id: str) -> None: ...

    def search(self, gallery: str, embedding: Sequence[float], k: int = 10,
               filter: dict[str, Any] | None = None) -> list[Hit]: ...

    def close(self) -> None: ...


def gallery_model(registry: Any, info: GalleryInfo) -> Any:
    """The served embedding model (``ModelEntry``) of the gallery ``info``: the one it was
    filled by (the default model for a gallery that names none), refused by
    :func:`check_model` when that model is now served at another version. The HTTP runtime and
    ``subdivnet gallery`` both resolve a gallery's model here."""
    entry = registry.resolve("embed", info.model or None)
    check_model(info, entry.name, entry.manifest.output_version)
    return entry


def search_excluding(store: GalleryStore, gallery: str, query: Sequence[float], k: int,
                     filter: dict[str, Any] | None = None, exclude: str | None = None
                     ) -> list[Hit]:  # fmt: skip
    """Top-``k`` of ``gallery`` by ``query``; with ``exclude`` (a search by a stored shape's
    id) one more is asked for and that shape itself left out, so a search by id still gives
    ``k`` other shapes."""
    if exclude is None:
        return store.search(gallery, query, k, filter)
    return [h for h in store.search(gallery, query, k + 1, filter) if h.id != exclude][:k]


def hit_dicts(hits: Sequence[Hit], calibration: Any) -> list[dict[str, Any]]:
    """Search hits as answered (HTTP and ``subdivnet gallery search``): ``id``, ``score``,
    ``metadata`` and ``match_probability``, the probability that the hit is of the query's class
    by the gallery model's ``calibration`` (``remesh.metrics.Calibration``; None without one)."""
    probs = calibration.match_probabilities([h.score for h in hits]) or [None] * len(hits)
    return [{"id": h.id, "score": h.score, "metadata": h.metadata, "match_probability": p}
            for h, p in zip(hits, probs, strict=True)]


def count_unlike(counts: dict[str, int], shape_id: str, in_distribution: bool | None) -> None:
    """A gallery fill's tally of added shapes the model judged unlike its training shapes
    (``counts["out_of_distribution"]``), each logged by id so a user can look at them."""
    if in_distribution is False:
        counts["out_of_distribution"] += 1
        log.warning("%s: unlike the embedding model's training shapes (in_distribution: false)",
                    shape_id)


def fill_counts() -> dict[str, Any]:
    """A gallery fill's answer before its first shape: ``added``, ``failed`` (how many) with
    ``failures`` (which and why: ``{"id", "file", "type", "message"}`` each, in the order they
    came) and ``out_of_distribution`` (:func:`count_unlike`)."""
    return {"added": 0, "failed": 0, "failures": [], "out_of_distribution": 0}


def count_failure(counts: dict[str, Any], shape_id: str, file: str, kind: str,
                  message: str) -> None:
    """One file of a gallery fill that could not be added: logged, counted and listed with its
    reason; the run goes on."""
    log.warning("%s: %s: %s", file, kind, message)
    counts["failed"] += 1
    counts["failures"].append({"id": shape_id, "file": file, "type": kind, "message": message})


def check_name(name: str) -> str:
    """Gallery names: 1-64 of ``[A-Za-z0-9_.-]``, starting with a letter or digit."""
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise BadParameterError(
            f"gallery name must match {_NAME_RE.pattern}, got {name!r}"
        )
    return name


def check_model(info: GalleryInfo, model: str, version: str) -> None:
    """Refuse to embed into / query ``info`` with model ``model`` at ``version``
    (``Manifest.output_version``: its sha256, frame and rotations) when the gallery was filled by
    another model or another version of it."""
    if info.model and info.model != model:
        raise GalleryModelMismatchError(
            f"gallery {info.name!r} holds embeddings of model {info.model!r}, not {model!r}"
        )
    if info.model_version and version and info.model_version != version:
        raise GalleryModelMismatchError(
            f"gallery {info.name!r} holds embeddings of {info.model} version "
            f"{info.model_version[:12]}, but the served {model} is version {version[:12]}: "
            "their embeddings are not comparable. Create a new gallery and add the shapes again"
        )


def check_shape_id(shape_id: str) -> str:
    """Shape ids: 1-256 printable characters, no ``/`` (ids are URL path segments)."""
    if not isinstance(shape_id, str) or not 0 < len(shape_id) <= _MAX_ID or not (
        shape_id.isprintable()
    ) or "/" in shape_id:
        raise BadParameterError(f"shape id must be 1-{_MAX_ID} printable characters, no '/'")
    return shape_id


def check_filter(flt: dict[str, Any] | None) -> dict[str, list[Any]] | None:
    """Normalise a metadata filter to ``{key: [allowed values]}``; reject unsupported values."""
    if flt is None or flt == {}:
        return None
    if not isinstance(flt, dict):
        raise BadParameterError("filter must be a JSON object {key: value | [values]}")
    out: dict[str, list[Any]] = {}
    for key, val in flt.items():
        vals = val if isinstance(val, list) else [val]
        if not vals:
            raise BadParameterError(f"filter {key!r}: empty list")
        for v in vals:
            if not isinstance(v, str | int | bool) or isinstance(v, float):
                raise BadParameterError(
                    f"filter {key!r}: values must be strings, integers or booleans, got {v!r}"
                )
        out[str(key)] = list(vals)
    return out


def matches(metadata: dict[str, Any], flt: dict[str, list[Any]]) -> bool:
    """Does ``metadata`` pass the normalised filter (bools and ints kept apart)?"""
    for key, allowed in flt.items():
        if key not in metadata:
            return False
        v = metadata[key]
        if not any(type(v) is type(a) and v == a for a in allowed):
            return False
    return True


def unit_vector(embedding: Sequence[float], dim: int) -> np.ndarray:
    """``[dim] float32``, L2-normalised; rejects wrong length, NaN/inf and the zero vector."""
    v = np.asarray(embedding, dtype=np.float64).reshape(-1)
    if v.shape[0] != dim:
        raise BadParameterError(f"embedding has {v.shape[0]} values, the gallery holds {dim}")
    if not np.all(np.isfinite(v)):
        raise BadParameterError("embedding holds NaN or infinite values")
    n = float(np.linalg.norm(v))
    if n == 0.0 or not math.isfinite(n):
        raise BadParameterError("embedding is the zero vector")
    return (v / n).astype(np.float32)
