"""Shared pytest fixtures (small and generic).

Hermetic by default: every test, and every process a test starts, sees ``SUBDIVNET_*`` settings
that point the gallery store at a temporary folder (never the user's
``~/.local/share/subdivnet``); a test that wants its own store sets ``gallery_dir`` or the
variable itself.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

#: settings forced for the whole session (set before any test runs, restored after)
_HERMETIC = ("SUBDIVNET_GALLERY_DIR", "SUBDIVNET_API_KEY", "SUBDIVNET_GALLERY_BACKEND",
             "SUBDIVNET_QDRANT_URL", "SUBDIVNET_MODELS_DIR")


@pytest.fixture(scope="session", autouse=True)
def hermetic_settings(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A temporary gallery folder for the session; no API key, backend or models folder
    inherited from the environment of whoever runs the tests."""
    saved = {k: os.environ.pop(k) for k in _HERMETIC if k in os.environ}
    gallery = tmp_path_factory.mktemp("default-gallery")
    os.environ["SUBDIVNET_GALLERY_DIR"] = str(gallery)
    try:
        yield gallery
    finally:
        for k in _HERMETIC:
            os.environ.pop(k, None)
        os.environ.update(saved)


@pytest.fixture(scope="session")
def service_models_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Tiny classify / segment / embed ONNX models with manifests (``tests/service_fixtures``)."""
    from service_fixtures import build_models_dir

    return build_models_dir(tmp_path_factory.mktemp("models"))
