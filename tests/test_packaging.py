"""A plain (non-editable) install carries what ``subdivnet serve`` needs: the bundled models
and the viewer's static files, and finds them without a checkout beside it."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built from a copy of the sources (no ``build/`` left in the checkout)."""
    pytest.importorskip("setuptools")
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".git", "tests", "benchmarks", "docs", "runs", "data_cache", "__pycache__", "*.egg-info",
        "build", "dist"))
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                        "-q", "-w", str(tmp / "dist"), str(src)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return next((tmp / "dist").glob("subdivnet-*.whl"))


def test_wheel_holds_the_models_and_the_page(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for model in ("psb-classifier", "human-seg", "psb-embedder", "shapedb-classifier",
                  "shapedb-embedder", "shapedb-posterior"):
        for f in ("manifest.json", "model.onnx"):
            assert f"subdivnet/models/{model}/{f}" in names
    for f in ("index.html", "viewer.js", "vendor/three/three.module.min.js",
              "vendor/three/LICENSE", "vendor/swagger-ui/swagger-ui-bundle.js",
              "vendor/redoc/redoc.standalone.js"):
        assert f"service/static/{f}" in names


def test_plain_install_serves_the_bundled_models(wheel, tmp_path):
    target = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target",
                        str(target), str(wheel)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    code = ("from service.config import Settings; from service.registry import ModelRegistry; "
            "s = Settings(); print(s.models_dir); print(ModelRegistry.load(s.models_dir).names())")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                       text=True, timeout=300, env={"PYTHONPATH": str(target), "PATH": "/usr/bin"})
    assert r.returncode == 0, r.stderr[-2000:]
    where, names = r.stdout.splitlines()[-2:]
    assert Path(where) == target / "subdivnet" / "models"
    assert names == ("['coseg-aliens', 'coseg-chairs', 'coseg-vases', 'human-seg', "
                     "'psb-classifier', 'psb-embedder', 'psb-parts', 'shapedb-classifier', "
                     "'shapedb-embedder', 'shapedb-posterior']")
