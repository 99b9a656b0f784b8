"""``POST /v1/classify``, ``/v1/segment``, ``/v1/embed``: multipart ``file``, optional ``model``."""

from __future__ import annotations

import json
from typing import Literal

from fastapi import APIRouter, File, Form, Query, Request, UploadFile
from fastapi.responses import Response

from ..schemas import ClassifyResponse, EmbedResponse, SegmentResponse, problem_responses
from .deps import read_upload, runtime

__all__ = ["router"]

router = APIRouter(prefix="/v1", tags=["inference"],
                   responses=problem_responses(400, 404, 413, 415, 422, 503, 504))

_UPLOAD = File(..., description="the mesh (OBJ, OFF, PLY, STL, GLB, GLTF); format from its name")
_TYPE = Form(None, description="format, when the file name does not tell it")
_MODEL = Query(None, description="model id (default: the bundled model for the task)")
_VOTES = Query(None, ge=1, description="remeshings with different seeds, voted (the mean "
              "probability); at most SUBDIVNET_MAX_VOTES (default 8; more is a 422). Without "
              "it, the answering model's own default (GET /v1/models `votes`, at most "
              "SUBDIVNET_MAX_VOTES)")
_MESH_TYPES = {"ply": "application/x-ply", "glb": "model/gltf-binary"}


@router.post("/classify", response_model=ClassifyResponse, response_model_exclude_none=True)
async def classify(
    request: Request,
    file: UploadFile = _UPLOAD,
    file_type: str | None = _TYPE,
    model: str | None = _MODEL,
    votes: int | None = _VOTES,
    top_k: int = Query(5, ge=1, description="how many scores to return, at most "
                       "SUBDIVNET_MAX_TOP_K (default 100; more is a 422)"),
) -> dict:
    """Class of the uploaded mesh, top-k scores with names; ``votes=N`` votes over N remeshings."""
    data, ft = await read_upload(request, file, file_type)
    return await runtime(request).classify(data, ft, model, votes, top_k)


@router.post(
    "/segment",
    response_model=SegmentResponse,
    response_model_exclude_none=True,
    responses={200: {"content": {t: {} for t in _MESH_TYPES.values()},
                     "description": "JSON, or the mesh coloured by part (format=ply|glb)"}},
)
async def segment(
    request: Request,
    file: UploadFile = _UPLOAD,
    file_type: str | None = _TYPE,
    model: str | None = _MODEL,
    format: Literal["json", "ply", "glb"] = Query("json", description="answer format"),
    probabilities: bool = Query(False, description="include [F_in, K] per-face probabilities"),
    votes: int | None = _VOTES,
) -> dict | Response:
    """A part label for every face of the uploaded mesh, in its face order (polygons
    fan-triangulated in place); or that mesh coloured by part (PLY per-face, GLB crisp), its
    legend (id, name, colour, share of the faces) in the ``X-Legend`` header (JSON) and, for
    GLB, in ``asset.extras.legend``.

    Without ``model`` the upload picks the part model (``GET /v1/models`` ``routing``): the
    answer's ``routing`` (``X-Routing`` for a mesh) names the rule, the chosen model and each
    candidate's ``ood_ratio``; where no part model takes the upload as its kind of shape, 422
    ``no-part-model`` with the same ``routing``."""
    data, ft = await read_upload(request, file, file_type)
    out = await runtime(request).segment(data, ft, model, format, probabilities, votes)
    if format != "json":
        headers = {
            "Content-Disposition": f'attachment; filename="segmentation.{format}"',
            "X-Model": out["model"],
            "X-Legend": json.dumps(out["legend"]),
        }
        if out.get("routing") is not None:
            headers["X-Routing"] = json.dumps(out["routing"])
        return Response(out["mesh"], media_type=_MESH_TYPES[format], headers=headers)
    return out


@router.post("/mesh", response_class=Response, responses={200: {
    "content": {"application/octet-stream": {}},
    "description": "uint32 V, uint32 F, float32 [V, 3], uint32 [F, 3], little-endian"}})
async def mesh(request: Request, file: UploadFile = _UPLOAD,
               file_type: str | None = _TYPE) -> Response:
    """The uploaded mesh as the service reads it (polygons fan-triangulated in place, the face
    order of every per-face answer), packed for viewers such as the page at ``/``."""
    data, ft = await read_upload(request, file, file_type)
    return Response(await runtime(request).mesh(data, ft), media_type="application/octet-stream")


@router.post("/embed", response_model=EmbedResponse, response_model_exclude_none=True)
async def embed(request: Request, file: UploadFile = _UPLOAD, file_type: str | None = _TYPE,
                model: str | None = _MODEL) -> dict:
    """The retrieval embedding of the uploaded mesh (L2-normalised)."""
    data, ft = await read_upload(request, file, file_type)
    return await runtime(request).embed(data, ft, model)
