"""What the viewer and a new user rely on, through ``TestClient(create_app(settings))``: the page
and the offline docs, ``/v1/mesh``, the segmentation legend, coordinate checks, ``/readyz``
without models, and one repair per upload whatever the votes."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
import trimesh
from fastapi.testclient import TestClient
from service_fixtures import PARTS, mesh_bytes, quad_obj

from remesh.io import load
from service.app import create_app
from service.config import Settings
from service.legend import part_colors

PROBLEM = "application/problem+json"


@pytest.fixture(scope="module")
def client(service_models_dir, tmp_path_factory):
    settings = Settings(models_dir=service_models_dir, gallery_dir=tmp_path_factory.mktemp("g"),
                        workers=1, warm_workers=False, request_timeout_s=120)
    with TestClient(create_app(settings)) as c:
        yield c


def _up(data: bytes, name: str) -> dict:
    return {"file": (name, data, "application/octet-stream")}


def _obj(v: np.ndarray, f: np.ndarray) -> bytes:
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in v.tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f.tolist()]
    return ("\n".join(lines) + "\n").encode()


def test_viewer_page_is_served(client):
    r = client.get("/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert "/static/viewer.js" in r.text and "http" not in r.text.split("<body>")[0]
    js = client.get("/static/viewer.js")
    assert js.status_code == 200 and "javascript" in js.headers["content-type"]
    three = client.get("/static/vendor/three/three.module.min.js")
    assert three.status_code == 200 and len(three.content) > 100_000


@pytest.mark.parametrize("path, asset", [
    ("/docs", "/static/vendor/swagger-ui/swagger-ui-bundle.js"),
    ("/redoc", "/static/vendor/redoc/redoc.standalone.js"),
])
def test_docs_use_local_assets(client, path, asset):
    r = client.get(path)
    assert r.status_code == 200
    assert asset in r.text and "cdn." not in r.text and "fonts.googleapis" not in r.text
    assert client.get(asset).status_code == 200


def test_mesh_is_the_upload_as_parsed(client):
    data = quad_obj()
    r = client.post("/v1/mesh", files=_up(data, "quads.obj"))
    assert r.status_code == 200 and r.headers["content-type"] == "application/octet-stream"
    nv, nf = struct.unpack_from("<II", r.content)
    v = np.frombuffer(r.content, "<f4", 3 * nv, 8).reshape(-1, 3)
    f = np.frombuffer(r.content, "<u4", 3 * nf, 8 + 12 * nv).reshape(-1, 3)
    ref_v, ref_f = load(data, "obj")  # polygons fan-triangulated in place, same order
    assert np.array_equal(f, ref_f) and np.allclose(v, ref_v, atol=1e-6)


def test_mesh_refuses_an_unknown_format(client):
    r = client.post("/v1/mesh", files=_up(b"hello", "notes.txt"))
    assert r.status_code == 415 and r.headers["content-type"] == PROBLEM


def test_models_give_the_segmentation_legend(client):
    models = {m["name"]: m for m in client.get("/v1/models").json()["models"]}
    legend = models["tiny_segment"]["legend"]
    colours = part_colors(len(PARTS))
    assert [e["name"] for e in legend] == PARTS
    assert legend[1]["color"] == "#" + "".join(f"{int(c):02x}" for c in colours[1, :3])
    assert "legend" not in models["tiny_classify"]


def test_coloured_glb_carries_its_legend(client):
    r = client.post("/v1/segment?format=glb", files=_up(mesh_bytes("obj"), "ball.obj"))
    assert r.status_code == 200 and r.headers["content-type"] == "model/gltf-binary"
    header = json.loads(r.headers["x-legend"])
    scene = trimesh.load(trimesh.util.wrap_as_stream(r.content), file_type="glb",
                         process=False)
    assert len(scene.geometry) >= 1  # still a valid GLB
    n = struct.unpack_from("<I", r.content, 12)[0]
    doc = json.loads(r.content[20:20 + n])
    assert doc["asset"]["extras"]["legend"] == header
    assert [e["name"] for e in header] == PARTS
    assert sum(e["faces"] for e in header) == pytest.approx(1.0, abs=1e-4)


@pytest.mark.parametrize("scale, stray, status, code, says", [
    (1e300, None, 422, "coordinate-range", "vertex 0"),  # overflows areas and distances
    (1.0, 1e30, 422, "coordinate-range", "vertex 7"),  # one stray vertex
    (1.0, float("nan"), 400, "unparsable-mesh", "NaN"),  # the parser's own check
])
def test_bad_coordinates_are_a_typed_error(client, scale, stray, status, code, says):
    m = trimesh.creation.icosphere(subdivisions=2)
    v = np.array(m.vertices) * scale
    if stray is not None:
        v[7] = [stray, 0.0, 0.0]
    r = client.post("/v1/classify", files=_up(_obj(v, np.array(m.faces)), "big.obj"))
    assert r.status_code == status and r.headers["content-type"] == PROBLEM, r.text
    assert r.json()["code"] == code and says in r.json()["detail"]


def test_readyz_says_there_are_no_models(tmp_path):
    settings = Settings(models_dir=tmp_path / "none", gallery_dir=tmp_path / "g", workers=1,
                        warm_workers=False)
    with TestClient(create_app(settings)) as c:
        r = c.get("/readyz")
    assert r.status_code == 503 and r.json()["code"] == "no-models"
    assert str(tmp_path / "none") in r.json()["detail"]


def test_votes_repair_the_upload_once(service_models_dir, monkeypatch):
    """Three seeds: one repair, and each hierarchy equal to ``remesh_mesh`` of that seed."""
    import remesh.repair
    from remesh.pipeline import remesh_mesh
    from service.registry import ModelRegistry
    from service.remeshing import remesh_config, remesh_seeds

    manifest = ModelRegistry.load(service_models_dir).resolve("segment").manifest
    v, f = load(mesh_bytes("obj", "torus"), "obj")
    calls = []
    real = remesh.repair.repair
    monkeypatch.setattr(remesh.repair, "repair", lambda *a: calls.append(1) or real(*a))
    hs, summaries = remesh_seeds(v, f, manifest, (0, 1, 2), 120.0, 10**6)
    assert len(calls) == 1 and len(hs) == 3
    assert summaries[0].timings["repair"] > 0 and summaries[1].timings["repair"] == 0
    monkeypatch.setattr(remesh.repair, "repair", real)
    for seed, h in zip((0, 1, 2), hs, strict=True):
        ref = remesh_mesh(v, f, remesh_config(manifest, seed=seed, timeout_s=120.0)).hierarchy
        assert np.array_equal(h.vertices, ref.vertices)
        assert all(np.array_equal(a, b) for a, b in zip(h.faces, ref.faces, strict=True))
        assert np.array_equal(h.input_to_remeshed, ref.input_to_remeshed)
    assert not np.array_equal(hs[0].vertices, hs[1].vertices)  # the seeds still differ
