"""Service settings: one ``Settings(BaseSettings)``, environment prefix ``SUBDIVNET_``.

Every knob of the service lives here (no ``os.environ`` elsewhere). ``subdivnet serve`` with no
configuration serves the bundled models (``models/`` of a checkout, or the copy a plain
``pip install`` puts in the ``subdivnet`` package) and keeps its gallery in
``~/.local/share/subdivnet/gallery``.

Examples: ``SUBDIVNET_WORKERS=2``, ``SUBDIVNET_API_KEY=secret``,
``SUBDIVNET_GALLERY_BACKEND=qdrant``, ``SUBDIVNET_QDRANT_URL=http://qdrant:6333``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

__all__ = ["Settings", "DEFAULT_MODELS_DIR", "settings_help"]


def _bundled_models() -> Path:
    """The bundled models: ``models/`` of a checkout (next to ``service/``: an editable
    install), else the copy a plain install puts in the package (``subdivnet/models``)."""
    root = Path(__file__).resolve().parent.parent
    checkout = root / "models"
    return checkout if checkout.is_dir() else root / "subdivnet" / "models"


#: the bundled models (:func:`_bundled_models`)
DEFAULT_MODELS_DIR = _bundled_models()


class Settings(BaseSettings):
    """All service settings; read from ``SUBDIVNET_*`` environment variables. Each field's
    docstring is its help text (``subdivnet serve --help`` lists them: :func:`settings_help`)."""

    model_config = SettingsConfigDict(env_prefix="SUBDIVNET_", extra="ignore",
                                      use_attribute_docstrings=True)

    # --- models ------------------------------------------------------------------------------
    models_dir: Path = DEFAULT_MODELS_DIR
    """folder of models, one ``<name>/manifest.json`` + ``model.onnx`` each (default: bundled)"""
    default_classify_model: str = ""
    """default classification model (empty: ``shapedb-classifier`` when loaded, else the first
    classify model by name)"""
    default_segment_model: str = ""
    """default segmentation model (empty: routed by the upload between the segment models with an
    out-of-distribution threshold, when two or more are loaded; else the first by name)"""
    default_embed_model: str = ""
    """default embedding model of new galleries and ``/v1/embed`` (empty: ``shapedb-posterior``
    when loaded, else ``shapedb-embedder``, else the first embed model by name)"""

    # --- workers -----------------------------------------------------------------------------
    workers: int = Field(default_factory=lambda: max(1, os.cpu_count() or 1), ge=1, le=64)
    """remesh + inference worker processes (default: one per core)"""
    ort_threads: int = Field(default=1, ge=1, le=64)
    """onnxruntime intra-op threads per worker (1 beats everything else on 2 cores)"""
    max_queue: int = Field(default=8, ge=0)
    """requests waiting for a worker beyond those running; more answer 503"""
    request_timeout_s: float = Field(default=30.0, gt=0)
    """wall-clock limit of one request from admission, queue wait included: not started by then
    is 503, still running is 504 (its worker is killed)"""
    remesh_timeout_s: float | None = None
    """the remesher's budget (a clean 504 before the hard kill; default 0.8 x request timeout)"""
    retry_after_s: int = Field(default=2, ge=1)
    """Retry-After seconds sent with 503"""
    warm_workers: bool = True
    """warm the workers (numba kernels, sessions) at start-up; /readyz says 503 until done"""
    start_method: Literal["spawn", "forkserver"] = "spawn"
    """multiprocessing start method of the worker pool"""

    # --- limits (checked before heavy work) --------------------------------------------------
    max_upload_bytes: int = Field(default=64 * 1024 * 1024, ge=1)
    """largest upload in bytes (413 above)"""
    max_faces: int = Field(default=1_000_000, ge=1)
    """most faces of an upload (413 above)"""
    max_vertices: int = Field(default=1_000_000, ge=1)
    """most vertices of an upload (413 above)"""
    max_votes: int = Field(default=8, ge=1)
    """most remeshings voted over in one request (``votes=``)"""
    max_top_k: int = Field(default=100, ge=1)
    """most scores / search hits in one answer"""

    # --- gallery -----------------------------------------------------------------------------
    gallery_backend: Literal["sqlite", "qdrant"] = "sqlite"
    """gallery store: ``sqlite`` (embedded, WAL) or ``qdrant``"""
    gallery_dir: Path = Path("~/.local/share/subdivnet/gallery")
    """folder of the gallery: ``gallery.sqlite3`` (sqlite) or ``qdrant/`` (qdrant local mode)"""
    qdrant_url: str = ""
    """a Qdrant server (``http://host:6333``); empty: Qdrant local mode in ``gallery_dir``"""
    qdrant_api_key: str = ""
    """API key of the Qdrant server"""
    qdrant_exact: bool = True
    """exact search on Qdrant (False: its approximate HNSW index)"""
    api_key: str = ""
    """guards gallery writes (``X-API-Key`` header); empty: writes are open (development)"""

    # --- logging -----------------------------------------------------------------------------
    log_level: str = "INFO"
    """log level of the service (DEBUG, INFO, WARNING, ...)"""

    @field_validator("models_dir", "gallery_dir")
    @classmethod
    def _expand(cls, v: Path) -> Path:
        return Path(v).expanduser()

    @model_validator(mode="after")
    def _derived(self) -> Settings:
        if self.remesh_timeout_s is None:
            from batch.executor import remesh_budget_s

            self.remesh_timeout_s = remesh_budget_s(self.request_timeout_s)
        if self.remesh_timeout_s > self.request_timeout_s:
            raise ValueError(
                f"remesh_timeout_s ({self.remesh_timeout_s}) must not exceed "
                f"request_timeout_s ({self.request_timeout_s})"
            )
        return self

    @property
    def capacity(self) -> int:
        """Requests admitted at once: running plus queued."""
        return self.workers + self.max_queue


def settings_help() -> str:
    """Every setting as its environment variable, default and help text (for ``--help``)."""
    lines = ["settings (environment variables):"]
    for name, f in Settings.model_fields.items():
        if f.default_factory is not None:
            default = "one per core" if name == "workers" else "computed"
        else:
            default = "(none)" if f.default in ("", None) else str(f.default)
        lines.append(f"  SUBDIVNET_{name.upper()}  (default: {default})")
        lines.append(f"      {' '.join((f.description or '').split())}")
    return "\n".join(lines)
