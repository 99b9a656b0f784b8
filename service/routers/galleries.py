"""Galleries: create / list / get / delete, shapes add / get / delete, search by upload or id."""

from __future__ import annotations

from fastapi import APIRouter, Depends, File, Form, Query, Request, UploadFile
from fastapi.responses import Response

from ..schemas import (
    GalleryCreate,
    GalleryList,
    GalleryOut,
    SearchResponse,
    ShapeAdded,
    ShapeOut,
    problem_responses,
)
from ..upload import parse_json_object
from .deps import read_upload, require_api_key, runtime

__all__ = ["router"]

router = APIRouter(prefix="/v1/galleries", tags=["galleries"],
                   responses=problem_responses(400, 401, 404, 409, 413, 415, 422, 503, 504))
_WRITE = [Depends(require_api_key)]
_SHAPE_FILE = File(..., description="the mesh")
_QUERY_FILE = File(None, description="query mesh (or give `id`)")


@router.post("", status_code=201, response_model=GalleryOut, dependencies=_WRITE)
async def create_gallery(request: Request, body: GalleryCreate) -> dict:
    """Create a gallery bound to an embedding model (API key)."""
    return await runtime(request).create_gallery(body.name, body.model)


@router.get("", response_model=GalleryList)
async def list_galleries(request: Request) -> dict:
    return {"galleries": await runtime(request).list_galleries()}


@router.get("/{gallery}", response_model=GalleryOut)
async def get_gallery(request: Request, gallery: str) -> dict:
    return await runtime(request).get_gallery(gallery)


@router.delete("/{gallery}", status_code=204, dependencies=_WRITE)
async def delete_gallery(request: Request, gallery: str) -> Response:
    """Delete a gallery and all its shapes (API key)."""
    await runtime(request).delete_gallery(gallery)
    return Response(status_code=204)


@router.post("/{gallery}/shapes", status_code=201, response_model=ShapeAdded,
             dependencies=_WRITE)
async def add_shape(
    request: Request,
    gallery: str,
    file: UploadFile = _SHAPE_FILE,
    id: str = Form(..., description="shape id (an existing id is replaced)"),
    metadata: str | None = Form(None, description="JSON object stored with the shape"),
    file_type: str | None = Form(None),
) -> dict:
    """Add a shape: its embedding is computed and stored with its metadata (API key)."""
    meta = parse_json_object(metadata, "metadata")
    data, ft = await read_upload(request, file, file_type)
    return await runtime(request).add_shape(gallery, id, data, ft, meta)


@router.get("/{gallery}/shapes/{shape_id}", response_model=ShapeOut,
            response_model_exclude_none=True)
async def get_shape(request: Request, gallery: str, shape_id: str,
                    embedding: bool = Query(False, description="include the embedding")) -> dict:
    return await runtime(request).get_shape(gallery, shape_id, embedding)


@router.get("/{gallery}/shapes/{shape_id}/preview", response_class=Response, responses={200: {
    "content": {"application/octet-stream": {}},
    "description": "uint32 V, uint32 F, float32 [V, 3], uint32 [F, 3], little-endian"}})
async def get_preview(request: Request, gallery: str, shape_id: str) -> Response:
    """A small preview mesh of a stored shape (kept when it was added), for hit thumbnails."""
    data = await runtime(request).get_preview(gallery, shape_id)
    return Response(data, media_type="application/octet-stream",
                    headers={"Cache-Control": "max-age=300"})


@router.delete("/{gallery}/shapes/{shape_id}", status_code=204, dependencies=_WRITE)
async def delete_shape(request: Request, gallery: str, shape_id: str) -> Response:
    await runtime(request).delete_shape(gallery, shape_id)
    return Response(status_code=204)


@router.post("/{gallery}/search", response_model=SearchResponse)
async def search(
    request: Request,
    gallery: str,
    file: UploadFile | None = _QUERY_FILE,
    file_type: str | None = Form(None),
    id: str | None = Query(None, description="query by a stored shape's id"),
    k: int = Query(10, ge=0, description="hits to return, at most SUBDIVNET_MAX_TOP_K "
                   "(default 100; more is a 422)"),
    filter: str | None = Query(None, description='metadata filter, JSON: {"class": "Chair"}'),
    include_query: bool = Query(False, description="by id: keep the query shape in the hits"),
) -> dict:
    """Top-k most similar shapes (cosine), by an uploaded mesh or a stored id."""
    flt = parse_json_object(filter, "filter")
    data, ft = (await read_upload(request, file, file_type)) if file is not None else (None, None)
    return await runtime(request).search(gallery, k, id, data, ft, flt, include_query)
