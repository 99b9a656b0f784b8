"""Fuzz the upload endpoints: random and truncated files of every format never give a 5xx."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_fixtures import mesh_bytes

from service.app import create_app
from service.config import Settings

ALLOWED = {200, 400, 413, 415, 422}
FORMATS = ("obj", "off", "ply", "stl", "glb", "gltf")


@pytest.fixture(scope="module")
def client(service_models_dir, tmp_path_factory):
    settings = Settings(models_dir=service_models_dir, gallery_dir=tmp_path_factory.mktemp("f"),
                        workers=1, max_queue=8, request_timeout_s=60, warm_workers=False)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c


def _sources() -> dict[str, bytes]:
    out = {f: mesh_bytes(f, subdivisions=2) for f in ("obj", "off", "ply", "stl", "glb")}
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2)
    gltf = m.export(file_type="gltf", embed_buffers=True)
    out["gltf"] = gltf["model.gltf"] if isinstance(gltf, dict) else gltf
    return out


def _cases() -> list[tuple[str, str, bytes]]:
    rng = np.random.default_rng(1234)
    cases = []
    for fmt, data in _sources().items():
        for frac in (0.07, 0.5, 0.93):
            cases.append((fmt, f"truncated{frac}", data[: int(len(data) * frac)]))
        flipped = bytearray(data)
        idx = rng.integers(0, len(flipped), size=max(1, len(flipped) // 200))
        for i in idx:
            flipped[i] = int(rng.integers(0, 256))
        cases.append((fmt, "bitflips", bytes(flipped)))
        cases.append((fmt, "random", rng.bytes(int(rng.integers(1, 4000)))))
        cases.append((fmt, "header-only", data[:64]))
    cases.append(("obj", "empty", b""))
    cases.append(("stl", "zeros", b"\x00" * 84))
    cases.append(("obj", "huge-index", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99999999999\n"))
    cases.append(("obj", "nan", b"v nan 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\n"
                                b"f 1 4 2\nf 2 4 3\n"))
    cases.append(("off", "negative-counts", b"OFF\n-5 -3 0\n"))
    return cases


@pytest.mark.parametrize(("fmt", "kind", "data"), _cases(),
                         ids=lambda x: x if isinstance(x, str) else "")
def test_fuzz_no_5xx(client, fmt, kind, data):
    endpoint = "/v1/segment" if kind in ("bitflips", "truncated0.93") else "/v1/classify"
    r = client.post(endpoint, files={"file": (f"m.{fmt}", data, "application/octet-stream")})
    assert r.status_code in ALLOWED, (fmt, kind, r.status_code, r.text[:300])
    if r.status_code != 200:
        assert r.headers["content-type"] == "application/problem+json"
