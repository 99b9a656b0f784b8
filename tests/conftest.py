"""Shared pytest fixtures (small and generic)."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def service_models_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Tiny classify / segment / embed ONNX models with manifests (``tests/service_fixtures``)."""
    from service_fixtures import build_models_dir

    return build_models_dir(tmp_path_factory.mktemp("models"))
