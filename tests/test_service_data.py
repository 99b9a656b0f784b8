"""Real uploads from ../shared/data through the app: every test mesh is answered (200 or a typed
4xx problem), none gives a 5xx, crashes a worker or hangs."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.config import Settings

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data"
TEST_MESHES = sorted((DATA / "test_meshes").glob("*.obj")) if DATA.is_dir() else []

pytestmark = [
    pytest.mark.data,
    pytest.mark.skipif(not DATA.is_dir(), reason=f"{DATA} is absent (shared dataset)"),
]


@pytest.fixture(scope="module")
def client(service_models_dir, tmp_path_factory):
    settings = Settings(models_dir=service_models_dir, gallery_dir=tmp_path_factory.mktemp("d"),
                        workers=2, request_timeout_s=120)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        t0 = time.monotonic()
        while c.get("/readyz").status_code != 200 and time.monotonic() - t0 < 180:
            time.sleep(0.2)
        yield c


@pytest.mark.slow
@pytest.mark.parametrize("path", TEST_MESHES, ids=lambda p: p.name)
def test_test_meshes_segment(client, path):
    r = client.post("/v1/segment", files={"file": (path.name, path.read_bytes())})
    assert r.status_code == 200, (r.status_code, r.text[:300])  # every test mesh remeshes
    from remesh.io import load

    assert len(r.json()["labels"]) == len(load(path.read_bytes(), "obj")[1])


def test_psb_mesh_classify(client):
    path = DATA / "psb" / "meshes" / "109.off"
    r = client.post("/v1/classify?votes=2", files={"file": (path.name, path.read_bytes())})
    assert r.status_code == 200, r.text
    assert r.json()["report"]["input_faces"] > 10_000
