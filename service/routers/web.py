"""The viewer page (``/``), its static files, and the API docs (``/docs`` Swagger UI, ``/redoc``)
served from the package's own copies: nothing is fetched from a CDN (``service/static/vendor/``
holds the pinned third-party assets with their licences)."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse
from fastapi.staticfiles import StaticFiles

__all__ = ["router", "STATIC_DIR", "static_files"]

#: the page and its vendored assets (package data)
STATIC_DIR = Path(__file__).resolve().parent.parent / "static"
_VENDOR = "/static/vendor"

router = APIRouter(include_in_schema=False)


def static_files() -> StaticFiles:
    """``/static``: the viewer's files and the vendored assets."""
    return StaticFiles(directory=STATIC_DIR)


@router.get("/")
async def viewer() -> FileResponse:
    """The viewer: open or drop a mesh, see its parts, class and similar shapes."""
    return FileResponse(STATIC_DIR / "index.html", media_type="text/html")


@router.get("/docs")
async def swagger(request: Request) -> HTMLResponse:
    return get_swagger_ui_html(
        openapi_url=request.app.openapi_url, title=f"{request.app.title} - API",
        swagger_js_url=f"{_VENDOR}/swagger-ui/swagger-ui-bundle.js",
        swagger_css_url=f"{_VENDOR}/swagger-ui/swagger-ui.css",
        swagger_favicon_url=f"{_VENDOR}/swagger-ui/favicon-32x32.png",
        swagger_ui_parameters={"validatorUrl": None},
    )


@router.get("/redoc")
async def redoc(request: Request) -> HTMLResponse:
    return get_redoc_html(
        openapi_url=request.app.openapi_url, title=f"{request.app.title} - ReDoc",
        redoc_js_url=f"{_VENDOR}/redoc/redoc.standalone.js",
        redoc_favicon_url=f"{_VENDOR}/swagger-ui/favicon-32x32.png", with_google_fonts=False,
    )
