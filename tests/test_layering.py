"""Imports go one way: remesh/ needs neither torch nor fastapi; the CLI's help loads neither."""

from __future__ import annotations

import subprocess
import sys

import pytest


def _modules_after(code: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", f"{code}\nimport sys\nprint(' '.join(sys.modules))"],
        capture_output=True, text=True, check=True,
    )
    return set(out.stdout.split())


@pytest.mark.parametrize(
    "module",
    ["remesh.pipeline", "remesh.features", "remesh.batching", "remesh.manifest", "remesh.cli"],
)
def test_remesh_is_torch_and_web_free(module):
    mods = _modules_after(f"import {module}")
    assert "torch" not in mods
    assert "fastapi" not in mods and "onnxruntime" not in mods


def test_cli_parser_is_torch_free():
    mods = _modules_after("from subdivnet.cli import build_parser\nbuild_parser()")
    assert "torch" not in mods
