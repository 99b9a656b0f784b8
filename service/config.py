"""Service settings: one ``Settings(BaseSettings)``, environment prefix ``SUBDIVNET_``.

Every knob of the service lives here (no ``os.environ`` elsewhere). ``subdivnet serve`` with no
configuration serves the bundled models in the repository's ``models/`` folder and keeps its
gallery in ``~/.local/share/subdivnet/gallery``.

Examples: ``SUBDIVNET_WORKERS=2``, ``SUBDIVNET_API_KEY=secret``,
``SUBDIVNET_GALLERY_BACKEND=qdrant``, ``SUBDIVNET_QDRANT_URL=http://qdrant:6333``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

__all__ = ["Settings", "DEFAULT_MODELS_DIR"]

#: ``models/`` of the repository (next to ``service/``)
DEFAULT_MODELS_DIR = Path(__file__).resolve().parent.parent / "models"


class Settings(BaseSettings):
    """All service settings; read from ``SUBDIVNET_*`` environment variables."""

    model_config = SettingsConfigDict(env_prefix="SUBDIVNET_", extra="ignore")

    # --- models ------------------------------------------------------------------------------
    models_dir: Path = DEFAULT_MODELS_DIR
    #: default model per task (empty: the first model of that task, by name)
    default_classify_model: str = ""
    default_segment_model: str = ""
    default_embed_model: str = ""

    # --- workers -----------------------------------------------------------------------------
    #: remesh + inference worker processes (default: one per core)
    workers: int = Field(default_factory=lambda: max(1, os.cpu_count() or 1), ge=1, le=64)
    #: onnxruntime intra-op threads per worker (1 beats everything else on 2 cores)
    ort_threads: int = Field(default=1, ge=1, le=64)
    #: requests waiting for a worker beyond those running; more answer 503
    max_queue: int = Field(default=8, ge=0)
    #: hard wall-clock limit of one request's worker job; a hung worker is killed (504)
    request_timeout_s: float = Field(default=30.0, gt=0)
    #: the remesher's own budget (a clean 504 before the hard kill); default 0.8 x request timeout
    remesh_timeout_s: float | None = None
    #: Retry-After seconds sent with 503
    retry_after_s: int = Field(default=2, ge=1)
    #: warm the workers (numba kernels, sessions) at start-up; /readyz says 503 until done
    warm_workers: bool = True
    #: multiprocessing start method of the worker pool
    start_method: Literal["spawn", "forkserver"] = "spawn"

    # --- limits (checked before heavy work) --------------------------------------------------
    max_upload_bytes: int = Field(default=64 * 1024 * 1024, ge=1)
    max_faces: int = Field(default=1_000_000, ge=1)
    max_vertices: int = Field(default=1_000_000, ge=1)
    max_votes: int = Field(default=8, ge=1)
    max_top_k: int = Field(default=100, ge=1)

    # --- gallery -----------------------------------------------------------------------------
    gallery_backend: Literal["sqlite", "qdrant"] = "sqlite"
    #: folder of the gallery: ``gallery.sqlite3`` (sqlite) or ``qdrant/`` (qdrant local mode)
    gallery_dir: Path = Path("~/.local/share/subdivnet/gallery")
    #: a Qdrant server (``http://host:6333``); empty: qdrant local mode in ``gallery_dir`` (qdrant/)
    qdrant_url: str = ""
    qdrant_api_key: str = ""
    #: exact search on Qdrant (False: its approximate HNSW index)
    qdrant_exact: bool = True
    #: guards gallery writes (``X-API-Key`` header); empty: writes are open (development)
    api_key: str = ""

    # --- logging -----------------------------------------------------------------------------
    log_level: str = "INFO"

    @field_validator("models_dir", "gallery_dir")
    @classmethod
    def _expand(cls, v: Path) -> Path:
        return Path(v).expanduser()

    @model_validator(mode="after")
    def _derived(self) -> Settings:
        if self.remesh_timeout_s is None:
            self.remesh_timeout_s = 0.8 * self.request_timeout_s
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
