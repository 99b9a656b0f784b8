"""Response and request bodies of the HTTP API (pydantic), as documented in OpenAPI."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field

__all__ = [
    "Score",
    "Report",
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
    "Problem",
    "problem_responses",
]


class Score(BaseModel):
    label: str
    score: float


class Part(BaseModel):
    """One part of the upload (a component after cleaning) and what became of it."""

    faces_in: int = Field(description="its faces after cleaning")
    area_fraction: float = Field(description="its share of the upload's surface area")
    strategy: str = Field(
        description="closed | holes filled | doubled (an open sheet glued to a reversed copy) "
        "| reconstructed (watertight) | dropped"
    )
    kept: bool
    reason: str | None = Field(None, description="why it was dropped")
    genus: int | None = None
    base_faces: int = Field(0, description="faces of its base mesh (0: dropped)")


class Report(BaseModel):
    """What was done to the upload (``service.jobs.JobReport``)."""

    input_faces: int = Field(description="faces of the upload (polygons fan-triangulated)")
    input_vertices: int
    base_faces: list[int] = Field(description="base size reached by each remeshing")
    steps: list[str] = Field(description="repair / simplification steps of the first remeshing")
    area_kept: list[float] = Field(description="share of the surface area each remeshing keeps")
    parts: list[list[Part]] = Field(description="each remeshing's parts, kept first")
    reconstructed: bool = Field(description="watertight reconstruction used")
    seeds: list[int] = Field(description="the remeshings' seeds (votes)")
    rotations: int = Field(description="test-time rotations per remeshing")
    surface_share: float = Field(
        default=1.0, description="share of the upload's area in faces that share edges with "
        "others: about 1 for any mesh, about 0 for a triangle soup (under 0.05: every answer "
        "about it is out of distribution)")


class _Answer(BaseModel):
    model: str = Field(description="id of the model that answered")
    timings: dict[str, float] = Field(default_factory=dict, description="seconds per stage")
    report: Report = Field(description="what the remesher did")


class ClassifyResponse(_Answer):
    label: str
    scores: list[Score] = Field(description="top-k classes, mean probability over the votes")
    votes: dict[str, int] = Field(default_factory=dict, description="argmax count per class")
    confidence: float = Field(description="calibrated top probability (temperature-scaled)")
    in_distribution: bool | None = Field(
        default=None, description="false: the upload looks unlike the training data (its "
        "features' distance to the training shapes' above the threshold set on validation); "
        "absent for a model without a threshold",
    )


class SegmentResponse(_Answer):
    labels: list[int] = Field(description="one label id per face of the uploaded mesh, in order")
    label_names: dict[str, str] = Field(description="label id -> part name")
    probabilities: list[list[float]] | None = Field(
        default=None, description="[F_in, K] per-face probabilities, in label_names order"
    )
    confidence: float = Field(description="mean calibrated top probability over the faces")
    in_distribution: bool | None = Field(
        default=None, description="as for classify: false when the upload looks unlike the "
        "training data",
    )
    ood_ratio: float | None = Field(
        default=None, description="the out-of-distribution score over the model's threshold "
        "(at most 1: in distribution); what routing compares")
    routing: dict[str, Any] | None = Field(
        default=None, description="without ?model=: the rule, the chosen model and every "
        "candidate's ood_ratio")
    part_set: dict[str, Any] | None = Field(
        default=None, description="a model over several part sets (psb-parts: one a class): "
        "{name, probability} of the set the labels are in")
    legend: list[dict[str, Any]] | None = Field(
        default=None, description="[{id, name, color, faces}]: each part's colour (as in the "
        "coloured mesh) and share of the uploaded faces")


#: the out-of-distribution flag of an embedder's answer
_EMBED_OOD = ("false: the upload looks unlike the shapes the embedder was trained on (its "
              "hidden features' distance to theirs above the threshold set on validation); "
              "null or left out for a model without a threshold")


class EmbedResponse(_Answer):
    embedding: list[float] = Field(description="L2-normalised retrieval embedding")
    in_distribution: bool | None = Field(default=None, description=_EMBED_OOD)


class GalleryCreate(BaseModel):
    name: str = Field(description="1-64 of [A-Za-z0-9_.-]")
    model: str | None = Field(default=None, description="embedding model (default: the default)")


class GalleryOut(BaseModel):
    name: str
    dim: int
    model: str
    count: int
    #: sha256 of the embedding model's ONNX file ("" for galleries created before it was kept)
    model_version: str = ""


class GalleryList(BaseModel):
    galleries: list[GalleryOut]


class ShapeAdded(BaseModel):
    id: str
    gallery: str
    model: str
    metadata: dict[str, Any]
    in_distribution: bool | None = Field(default=None, description=_EMBED_OOD)


class ShapeOut(BaseModel):
    id: str
    metadata: dict[str, Any]
    embedding: list[float] | None = None


class HitOut(BaseModel):
    id: str
    score: float = Field(description="cosine similarity")
    match_probability: float | None = Field(
        default=None, description="calibrated probability that the hit is of the query's "
        "class (its cosine and rank through the model's match calibration, fitted on its "
        "validation split: a gallery like its training data); null for a model without one")
    metadata: dict[str, Any]


class SearchResponse(BaseModel):
    hits: list[HitOut]
    model: str
    search_ms: float = Field(description="time of the search alone")
    query_in_distribution: bool | None = Field(
        default=None, description="search by upload: the upload's `in_distribution` (as for "
        "/v1/embed); null for a search by id or a model without a threshold")


class ModelsResponse(BaseModel):
    models: list[dict[str, Any]]
    defaults: dict[str, str] = Field(
        default_factory=dict,
        description="task -> the model a request without ?model= gets (classify, segment, "
        "embed), or `route` where the upload picks it (see routing)")
    routing: dict[str, Any] = Field(
        default_factory=dict,
        description="task -> {rule, candidates}: how a request without ?model= picks its model "
        "(segment: the part model whose out-of-distribution score is lowest against its "
        "threshold, or 422 no-part-model)")


class Problem(BaseModel):
    """``application/problem+json`` (RFC 9457) body of every error."""

    type: str = Field(description="/problems/<code>")
    title: str
    status: int
    detail: str = Field(description="what was expected and what was found")
    code: str = Field(description="stable machine-readable slug")
    instance: str | None = None


_WHY = {
    400: "unparsable mesh", 401: "missing or wrong X-API-Key", 404: "model / gallery / shape",
    409: "gallery exists", 413: "too many bytes, faces or vertices",
    415: "unknown mesh format", 422: "empty, cannot be made manifold, base size unreachable, "
    "bad parameter", 503: "overloaded (Retry-After)", 504: "timed out",
}


def problem_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries for the given error statuses."""
    return {s: {"model": Problem, "description": _WHY.get(s, "error"),
                "content": {"application/problem+json": {}}} for s in statuses}
