"""One slow request must not take the service down for everyone: through HTTP, an upload that
runs past the request limit (a 1.3M-face sphere: its repair alone outlasts a 3 s limit) is
answered 504 while ordinary uploads sent beside it on the other worker all answer 200, and
only that one worker is replaced (``subdivnet_worker_restarts_total``)."""

from __future__ import annotations

import threading
import time

import trimesh
from fastapi.testclient import TestClient
from service_fixtures import mesh_bytes, wait_ready

from service.app import create_app
from service.config import Settings


def _restarts(c: TestClient) -> float:
    total = 0.0
    for line in c.get("/metrics").text.splitlines():
        if line.startswith("subdivnet_worker_restarts_total"):
            total += float(line.rsplit(" ", 1)[1])
    return total


def test_a_hung_upload_beside_ordinary_ones(service_models_dir, tmp_path):
    huge = trimesh.creation.icosphere(subdivisions=8).export(file_type="ply")  # 1,310,720 faces
    small = mesh_bytes("obj", "sphere")
    settings = Settings(models_dir=service_models_dir, gallery_dir=tmp_path / "g", workers=2,
                        max_queue=4, request_timeout_s=3.0, max_faces=2_000_000)
    with TestClient(create_app(settings)) as c:
        wait_ready(c, timeout=600.0)  # both workers warm (spawn + numba: slow on a busy box)
        assert c.post("/v1/classify", files={"file": ("s.obj", small)}).status_code == 200
        hung: dict = {}

        def slow() -> None:
            hung["r"] = c.post("/v1/classify", files={"file": ("huge.ply", huge)})

        t = threading.Thread(target=slow)
        t.start()
        time.sleep(0.5)  # the huge upload holds one worker
        codes = []
        while t.is_alive() or len(codes) < 3:  # before, while and after it is stopped
            r = c.post("/v1/classify", files={"file": ("s.obj", small)})
            codes.append((r.status_code, r.json().get("code")))
            if len(codes) > 200:
                break
        t.join()
        assert hung["r"].status_code == 504 and hung["r"].json()["code"] == "request-timeout"
        assert all(code == 200 for code, _ in codes), codes
        assert _restarts(c) == 1
