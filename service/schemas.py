"""Response and request bodies of the HTTP API (pydantic), as documented in OpenAPI."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field

__all__ = [
    "Score",
    "ClassifyResponse",
    "SegmentResponse",
    "EmbedResponse",
    "GalleryCreate",
    "GalleryOut",
    "GalleryList",
    "ShapeAdded",
    "ShapeOut",
    "HitOut",
    "SearchResponse",
    "ModelsResponse",
]


class Score(BaseModel):
    label: str
    score: float


class _Answer(BaseModel):
    model: str = Field(description="id of the model that answered")
    timings: dict[str, float] = Field(default_factory=dict, description="seconds per stage")
    report: dict[str, Any] = Field(default_factory=dict, description="what the remesher did")


class ClassifyResponse(_Answer):
    label: str
    scores: list[Score] = Field(description="top-k classes, mean probability over the votes")
    votes: dict[str, int] = Field(default_factory=dict, description="argmax count per class")


class SegmentResponse(_Answer):
    labels: list[int] = Field(description="one label id per face of the uploaded mesh, in order")
    label_names: dict[str, str] = Field(description="label id -> part name")
    probabilities: list[list[float]] | None = Field(
        default=None, description="[F_in, K] per-face probabilities, in label_names order"
    )


class EmbedResponse(_Answer):
    embedding: list[float] = Field(description="L2-normalised retrieval embedding")


class GalleryCreate(BaseModel):
    name: str = Field(description="1-64 of [A-Za-z0-9_.-]")
    model: str | None = Field(default=None, description="embedding model (default: the default)")


class GalleryOut(BaseModel):
    name: str
    dim: int
    model: str
    count: int


class GalleryList(BaseModel):
    galleries: list[GalleryOut]


class ShapeAdded(BaseModel):
    id: str
    gallery: str
    model: str
    metadata: dict[str, Any]


class ShapeOut(BaseModel):
    id: str
    metadata: dict[str, Any]
    embedding: list[float] | None = None


class HitOut(BaseModel):
    id: str
    score: float = Field(description="cosine similarity")
    metadata: dict[str, Any]


class SearchResponse(BaseModel):
    hits: list[HitOut]
    model: str
    search_ms: float = Field(description="time of the search alone")


class ModelsResponse(BaseModel):
    models: list[dict[str, Any]]
