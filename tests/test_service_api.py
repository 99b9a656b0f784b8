"""Every endpoint and error code through ``TestClient(create_app(settings))``, on the REAL remesh
pipeline (generated meshes, tiny ONNX models on the real input contract)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_fixtures import (
    CLASSES,
    EMBED_DIM,
    FORMATS,
    PART_IDS,
    PARTS,
    holey_plate,
    mesh_bytes,
    quad_obj,
)
from service_fixtures import wait_ready as _wait_ready

from remesh.io import load
from service.app import create_app
from service.config import Settings
from service.legend import part_colors

PROBLEM = "application/problem+json"


@pytest.fixture(scope="module")
def client(service_models_dir, tmp_path_factory):
    settings = Settings(models_dir=service_models_dir, gallery_dir=tmp_path_factory.mktemp("g"),
                        workers=1, max_queue=4, request_timeout_s=60)
    with TestClient(create_app(settings)) as c:
        _wait_ready(c)
        yield c


@pytest.fixture(scope="module")
def strict(service_models_dir, tmp_path_factory):
    """Tight limits, an API key, a 1 ms remesh budget, no queue, no warm-up."""
    settings = Settings(models_dir=service_models_dir, gallery_dir=tmp_path_factory.mktemp("s"),
                        workers=1, max_queue=0, max_upload_bytes=100_000, max_faces=500,
                        max_vertices=100_000, request_timeout_s=60, remesh_timeout_s=0.001,
                        api_key="s3cret", warm_workers=False, max_votes=3)
    with TestClient(create_app(settings)) as c:
        yield c


def _up(data: bytes, name: str) -> dict:
    return {"file": (name, data, "application/octet-stream")}


def _problem(r, status: int, code: str) -> dict:
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == PROBLEM
    body = r.json()
    assert body["status"] == status and body["code"] == code, body
    assert body["detail"]
    return body


# --- meta -----------------------------------------------------------------------------------
def test_healthz_readyz(client):
    r = client.get("/healthz")
    assert r.json() == {"status": "ok"} and len(r.headers["x-request-id"]) == 32
    assert client.get("/healthz", headers={"X-Request-ID": "abc-123"}).headers[
        "x-request-id"] == "abc-123"
    r = client.get("/readyz")
    assert r.status_code == 200 and r.json()["models"] == [
        "tiny_classify", "tiny_embed", "tiny_segment"]


def test_readyz_reports_not_ready(strict):
    rt = strict.app.state.runtime
    was, rt.pool.ready = rt.pool.ready, False
    try:
        r = strict.get("/readyz")
        _problem(r, 503, "not-ready")
        assert r.headers["retry-after"]
    finally:
        rt.pool.ready = was


def test_models(client):
    body = client.get("/v1/models").json()
    models = {m["name"]: m for m in body["models"]}
    # what a request without ?model= gets, task by task (the tiny models are the only ones)
    assert body["defaults"] == {"classify": "tiny_classify", "segment": "tiny_segment",
                                "embed": "tiny_embed"}
    assert models["tiny_segment"]["task"] == "segment"
    assert models["tiny_segment"]["labels"] == PARTS
    assert models["tiny_segment"]["label_ids"] == PART_IDS
    assert models["tiny_classify"]["metrics"] == {"note": "test model"}
    assert models["tiny_embed"]["embedding_dim"] == EMBED_DIM


def test_openapi_lists_endpoints(client):
    paths = client.get("/openapi.json").json()["paths"]
    for p in ["/v1/classify", "/v1/segment", "/v1/embed", "/v1/galleries",
              "/v1/galleries/{gallery}/search", "/v1/models"]:
        assert p in paths


# --- inference ------------------------------------------------------------------------------
@pytest.mark.parametrize("fmt", FORMATS)
def test_classify_every_format(client, fmt):
    r = client.post("/v1/classify", files=_up(mesh_bytes(fmt), f"sphere.{fmt}"))
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["model"] == "tiny_classify" and body["label"] in CLASSES
    scores = [s["score"] for s in body["scores"]]
    assert scores == sorted(scores, reverse=True) and len(scores) == len(CLASSES)
    assert body["scores"][0]["label"] == body["label"]  # one vote: label = best score
    assert body["report"]["input_faces"] == 1280
    t = body["timings"]
    assert {"load", "repair", "remesh", "inference"} <= set(t)
    # the remesh timing is the remesher's every stage, the repair included
    stages = ("repair", "simplify", "decimate", "subdivide", "hierarchy")
    assert t["remesh"] == pytest.approx(sum(t.get(k, 0.0) for k in stages))
    assert t["remesh"] >= t["repair"] > 0


def test_classify_votes_and_top_k(client):
    r = client.post("/v1/classify?votes=3&top_k=2",
                    files=_up(mesh_bytes("obj", "torus"), "t.obj"))
    assert r.status_code == 200, r.text
    body = r.json()
    assert sum(body["votes"].values()) == 3 and len(body["scores"]) == 2
    assert body["report"]["seeds"] == [0, 1, 2]
    assert abs(sum(s["score"] for s in body["scores"])) <= 1.0 + 1e-6


def test_classify_explicit_file_type(client):
    r = client.post("/v1/classify", files=_up(mesh_bytes("ply"), "upload.bin"),
                    data={"file_type": "ply"})
    assert r.status_code == 200, r.text


def test_model_param_errors(client):
    data = _up(mesh_bytes("obj"), "s.obj")
    _problem(client.post("/v1/classify?model=nope", files=data), 404, "model-not-found")
    _problem(client.post("/v1/classify?model=tiny_segment", files=data), 422, "bad-parameter")


def test_segment_json_one_label_per_uploaded_face(client):
    data = mesh_bytes("obj", "ellipsoid")
    r = client.post("/v1/segment?probabilities=true", files=_up(data, "e.obj"))
    assert r.status_code == 200, r.text
    body = r.json()
    _, faces = load(data, "obj")
    assert len(body["labels"]) == len(faces)
    assert set(body["labels"]) <= set(PART_IDS)
    assert body["label_names"] == {str(i): n for i, n in zip(PART_IDS, PARTS, strict=True)}
    p = np.asarray(body["probabilities"])
    assert p.shape == (len(faces), len(PARTS))
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-3)
    np.testing.assert_array_equal(np.asarray(PART_IDS)[p.argmax(axis=1)], body["labels"])


def test_segment_votes_average_remeshings(client):
    data = mesh_bytes("ply", "torus")
    r = client.post("/v1/segment?votes=2&probabilities=true", files=_up(data, "t.ply"))
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["report"]["seeds"] == [0, 1]
    p = np.asarray(body["probabilities"])
    assert p.shape == (len(load(data, "ply")[1]), len(PARTS))
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-3)


def test_segment_quads_are_fan_triangulated(client):
    r = client.post("/v1/segment", files=_up(quad_obj(6), "quads.obj"))
    assert r.status_code == 200, r.text
    assert len(r.json()["labels"]) == 2 * 6 * 36  # each quad -> 2 triangles, in place


@pytest.mark.parametrize("fmt", ["ply", "glb"])
def test_segment_coloured_mesh(client, fmt):
    data = mesh_bytes("obj")
    labels = client.post("/v1/segment", files=_up(data, "s.obj")).json()["labels"]
    r = client.post(f"/v1/segment?format={fmt}", files=_up(data, "s.obj"))
    assert r.status_code == 200
    assert r.headers["content-type"] == {"ply": "application/x-ply",
                                         "glb": "model/gltf-binary"}[fmt]
    v, f = load(r.content, fmt)
    assert len(f) == 1280
    if fmt == "ply":
        import trimesh

        m = trimesh.load_mesh(__import__("io").BytesIO(r.content), file_type="ply",
                              process=False)
        channel = [PART_IDS.index(x) for x in labels]
        np.testing.assert_array_equal(m.visual.face_colors, part_colors(len(PARTS))[channel])


def test_embed(client):
    r = client.post("/v1/embed", files=_up(mesh_bytes("stl"), "s.stl"))
    assert r.status_code == 200, r.text
    e = np.asarray(r.json()["embedding"])
    assert e.shape == (EMBED_DIM,) and abs(np.linalg.norm(e) - 1) < 1e-5
    assert r.json()["model"] == "tiny_embed"


# --- upload errors --------------------------------------------------------------------------
def test_415_unknown_format(client):
    _problem(client.post("/v1/classify", files=_up(b"abc", "mesh.xyz")), 415,
             "unsupported-format")
    _problem(client.post("/v1/classify", files=_up(b"abc", "noext")), 415, "unsupported-format")


def test_400_unparsable(client):
    _problem(client.post("/v1/classify", files=_up(b"garbage nonsense", "m.ply")), 400,
             "unparsable-mesh")


def test_422_empty(client):
    _problem(client.post("/v1/segment", files=_up(b"v 0 0 0\nv 1 0 0\n", "m.obj")), 422,
             "empty-mesh")


def test_422_base_size_unreachable(client):
    """Genus 30 cannot have a base of <= 128 faces (the tiny models' policy)."""
    import trimesh

    v, f = holey_plate()
    data = trimesh.Trimesh(v, f, process=False).export(file_type="ply")
    _problem(client.post("/v1/classify", files=_up(data, "plate.ply")), 422,
             "base-size-unreachable")


_TWO_TRIANGLES = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 5 5 5\nv 6 5 5\nv 5 6 5\nf 1 2 3\nf 4 5 6\n"


def test_200_two_open_triangles_are_both_kept(client):
    """Two disjoint triangles (open, no closed manifold): each is kept as its own part, doubled
    into a closed shell on its triangle; the report lists both parts and what was done."""
    r = client.post("/v1/classify", files=_up(_TWO_TRIANGLES, "m.obj"))
    assert r.status_code == 200, r.text
    report = r.json()["report"]
    assert report["input_faces"] == 2 and report["area_kept"] == [1.0]
    parts = report["parts"][0]
    assert [p["strategy"] for p in parts] == ["doubled", "doubled"]
    assert all(p["kept"] and p["faces_in"] == 1 for p in parts)
    assert not any("dropped" in step for step in report["steps"])
    assert any(step.startswith("part 0 (1 faces): doubled") for step in report["steps"])


def test_422_missing_file(client):
    _problem(client.post("/v1/classify"), 422, "invalid-request")


def test_422_bad_query(client):
    _problem(client.post("/v1/segment?format=xml", files=_up(b"x", "a.obj")), 422,
             "invalid-request")


def test_404_route_is_problem(client):
    _problem(client.get("/v2/nothing"), 404, "not-found")


def test_413_bytes(strict):
    big = b"v 0 0 0\n" * 20_000
    _problem(strict.post("/v1/classify", files=_up(big, "big.obj")), 413, "too-large")


def test_413_content_length(strict):
    r = strict.post("/v1/classify", content=b"x" * 200_000,
                    headers={"content-type": "multipart/form-data; boundary=zz"})
    _problem(r, 413, "too-large")


def test_413_chunked_body_without_length(strict):
    boundary = b"zz"

    def body():
        yield b"--zz\r\nContent-Disposition: form-data; name=\"file\"; filename=\"a.obj\"\r\n\r\n"
        for _ in range(50):
            yield b"v 0 0 0\n" * 1000
        yield b"\r\n--zz--\r\n"

    r = strict.post("/v1/classify", content=body(),
                    headers={"content-type": "multipart/form-data; boundary=" + boundary.decode()})
    assert "request body exceeds" in _problem(r, 413, "too-large")["detail"]  # cut off early


def test_413_faces(strict):
    _problem(strict.post("/v1/classify", files=_up(mesh_bytes("ply"), "s.ply")), 413,
             "too-many-faces")


def test_413_faces_of_an_obj(strict):
    """OBJ has no header: its face lines are counted in the worker, before parsing."""
    body = _problem(strict.post("/v1/classify", files=_up(mesh_bytes("obj"), "s.obj")), 413,
                    "too-many-faces")
    assert body["detail"] == "mesh declares 1280 faces, the limit is 500"


def test_413_vertices_declared_by_the_header(strict):
    """A header declaring more vertices than allowed is refused by that count (before parsing),
    with the error that names vertices."""
    data = (b"ply\nformat ascii 1.0\nelement vertex 200000\nproperty float x\n"
            b"property float y\nproperty float z\nelement face 1\n"
            b"property list uchar int vertex_indices\nend_header\n0 0 0\n")
    body = _problem(strict.post("/v1/classify", files=_up(data, "v.ply")), 413,
                    "too-many-vertices")
    assert body["detail"] == "mesh declares 200000 vertices, the limit is 100000"


def test_422_votes_limit(strict):
    _problem(strict.post("/v1/classify?votes=9", files=_up(b"x", "s.obj")), 422,
             "bad-parameter")


def test_counts_over_their_limit_are_one_rule_a_422_that_says_the_range(strict):
    """``votes``, ``top_k`` and ``k`` over the settings' limit are each refused with the range
    (``k=1000`` used to be cut to 100 silently while ``votes=1000`` was a 422), and the API
    schema says so."""
    up = _up(mesh_bytes("obj", subdivisions=1), "s.obj")
    for url, what in (("/v1/classify?votes=1000", "votes must be in [1, 3], got 1000"),
                      ("/v1/classify?top_k=1000", "top_k must be in [1, 100], got 1000")):
        assert _problem(strict.post(url, files=up), 422, "bad-parameter")["detail"] == what
    assert strict.post("/v1/galleries", json={"name": "lim"},
                       headers={"X-API-Key": "s3cret"}).status_code == 201
    body = _problem(strict.post("/v1/galleries/lim/search?id=x&k=1000",
                                headers={"X-API-Key": "s3cret"}), 422, "bad-parameter")
    assert body["detail"] == "k must be in [0, 100], got 1000"
    params = {p["name"]: p for op in strict.get("/openapi.json").json()["paths"].values()
              for m in op.values() for p in m.get("parameters", [])}
    for name in ("votes", "top_k", "k"):
        assert "more is a 422" in params[name]["description"], name


def test_504_remesh_budget(strict):
    data = mesh_bytes("obj", subdivisions=2)  # 320 faces, under the face limit
    _problem(strict.post("/v1/classify", files=_up(data, "s.obj")), 504, "remesh-timeout")


def test_503_when_full(strict):
    pool = strict.app.state.runtime.pool
    pool.in_flight += pool.capacity
    try:
        body = _problem(strict.post("/v1/embed", files=_up(mesh_bytes("obj", subdivisions=1),
                                                           "s.obj")), 503, "overloaded")
        assert body["detail"]
        r = strict.post("/v1/embed", files=_up(b"x", "s.obj"))
        assert r.headers["retry-after"] == "2"
    finally:
        pool.in_flight -= pool.capacity


def test_401_writes_need_key(strict):
    _problem(strict.post("/v1/galleries", json={"name": "g"}), 401, "unauthorized")
    _problem(strict.post("/v1/galleries", json={"name": "g"}, headers={"X-API-Key": "x"}),
             401, "unauthorized")
    r = strict.post("/v1/galleries", json={"name": "g"}, headers={"X-API-Key": "s3cret"})
    assert r.status_code == 201, r.text
    _problem(strict.delete("/v1/galleries/g"), 401, "unauthorized")
    assert strict.get("/v1/galleries").status_code == 200  # reads are open


# --- galleries ------------------------------------------------------------------------------
def test_gallery_flow(client):
    r = client.post("/v1/galleries", json={"name": "shapes"})
    assert r.status_code == 201, r.text
    body = r.json()
    version = body.pop("model_version")
    assert body == {"name": "shapes", "dim": EMBED_DIM, "model": "tiny_embed", "count": 0}
    assert len(version) == 64 and int(version, 16) >= 0  # the model file's sha256
    _problem(client.post("/v1/galleries", json={"name": "shapes"}), 409, "conflict")
    _problem(client.post("/v1/galleries", json={"name": "bad name"}), 422, "bad-parameter")

    shapes = {"ball": ("obj", "sphere", {"class": "Sphere"}),
              "ring": ("ply", "torus", {"class": "Torus"}),
              "egg": ("stl", "ellipsoid", {"class": "Sphere", "n": 2})}
    for sid, (fmt, kind, meta) in shapes.items():
        r = client.post("/v1/galleries/shapes/shapes", files=_up(mesh_bytes(fmt, kind),
                        f"{sid}.{fmt}"), data={"id": sid, "metadata": json.dumps(meta)})
        assert r.status_code == 201, r.text
        assert r.json()["id"] == sid and r.json()["metadata"] == meta
    _problem(client.post("/v1/galleries/shapes/shapes", files=_up(mesh_bytes("obj"), "x.obj"),
                         data={"id": "x", "metadata": "[1]"}), 422, "bad-parameter")
    _problem(client.post("/v1/galleries/nope/shapes", files=_up(mesh_bytes("obj"), "x.obj"),
                         data={"id": "x"}), 404, "gallery-not-found")
    assert client.get("/v1/galleries/shapes").json()["count"] == 3
    assert [g["name"] for g in client.get("/v1/galleries").json()["galleries"]] == ["shapes"]

    got = client.get("/v1/galleries/shapes/shapes/ring?embedding=true").json()
    assert got["metadata"] == {"class": "Torus"} and len(got["embedding"]) == EMBED_DIM
    assert "embedding" not in client.get("/v1/galleries/shapes/shapes/ring").json()

    hits = client.post("/v1/galleries/shapes/search?id=ring&k=2").json()["hits"]
    assert sorted(h["id"] for h in hits) == ["ball", "egg"]  # the query itself left out
    hits = client.post("/v1/galleries/shapes/search?id=ring&k=2&include_query=true").json()[
        "hits"]
    assert hits[0]["id"] == "ring" and hits[0]["score"] == pytest.approx(1.0, abs=1e-5)
    assert len(hits) == 2
    r = client.get("/v1/galleries/shapes/shapes/ring/preview")
    assert r.status_code == 200 and r.headers["content-type"] == "application/octet-stream"
    nv, nf = np.frombuffer(r.content[:8], dtype="<u4")
    assert 0 < nf <= 2000 and len(r.content) == 8 + 12 * nv + 12 * nf
    faces = np.frombuffer(r.content[8 + 12 * nv:], dtype="<u4")
    assert faces.max() == nv - 1
    _problem(client.get("/v1/galleries/shapes/shapes/ghost/preview"), 404, "shape-not-found")
    r = client.post("/v1/galleries/shapes/search?k=3",
                    files=_up(mesh_bytes("obj", "torus"), "q.obj"))
    assert r.status_code == 200, r.text
    assert r.json()["hits"][0]["id"] == "ring" and r.json()["model"] == "tiny_embed"
    flt = json.dumps({"class": "Sphere"})
    hits = client.post(f"/v1/galleries/shapes/search?id=ring&k=5&filter={flt}").json()["hits"]
    assert sorted(h["id"] for h in hits) == ["ball", "egg"]
    _problem(client.post("/v1/galleries/shapes/search?id=ring&filter=notjson"), 422,
             "bad-parameter")
    _problem(client.post("/v1/galleries/shapes/search"), 422, "bad-parameter")
    _problem(client.post("/v1/galleries/shapes/search?id=ghost"), 404, "shape-not-found")

    assert client.delete("/v1/galleries/shapes/shapes/egg").status_code == 204
    _problem(client.get("/v1/galleries/shapes/shapes/egg"), 404, "shape-not-found")
    _problem(client.delete("/v1/galleries/shapes/shapes/egg"), 404, "shape-not-found")
    _problem(client.get("/v1/galleries/shapes/shapes/egg/preview"), 404, "shape-not-found")
    assert client.delete("/v1/galleries/shapes").status_code == 204
    _problem(client.get("/v1/galleries/shapes"), 404, "gallery-not-found")


def test_metrics_after_requests(client):
    client.post("/v1/classify", files=_up(mesh_bytes("obj"), "s.obj"))
    text = client.get("/metrics").text
    assert 'subdivnet_requests_total{endpoint="/v1/classify",method="POST",status="200"}' in text
    for stage in ("load", "repair", "remesh", "inference"):
        assert f'subdivnet_stage_seconds_count{{stage="{stage}"}}' in text
    assert "subdivnet_queue_depth" in text and "subdivnet_in_flight" in text


@pytest.fixture(scope="module")
def calibrated_embed(service_models_dir, tmp_path_factory):
    """The tiny embedder, calibrated (``service_fixtures.calibrated_embedder``: a torus is in
    distribution, a sphere is not)."""
    from service_fixtures import calibrated_embedder

    root = calibrated_embedder(service_models_dir, tmp_path_factory.mktemp("cal_models"))
    settings = Settings(models_dir=root, gallery_dir=tmp_path_factory.mktemp("cal_g"),
                        workers=1, max_queue=4, request_timeout_s=60)
    with TestClient(create_app(settings)) as c:
        _wait_ready(c)
        yield c


def test_search_hits_carry_the_calibrated_match_probability(calibrated_embed) -> None:
    """An embedder's answers say whether the upload is like its training shapes (by its hidden
    features), and each hit the probability (``sigmoid(slope * cosine + intercept)``) that it
    is of the query's class."""
    from scipy.special import expit

    client = calibrated_embed
    for kind, like in (("torus", True), ("sphere", False)):
        r = client.post("/v1/embed", files=_up(mesh_bytes("obj", kind), "t.obj"))
        assert r.status_code == 200, r.text
        assert r.json()["in_distribution"] is like, kind
    assert client.post("/v1/galleries", json={"name": "cal"}).status_code == 201
    for sid, kind in (("ball", "sphere"), ("ring", "torus"), ("egg", "ellipsoid")):
        r = client.post("/v1/galleries/cal/shapes", files=_up(mesh_bytes("ply", kind), "s.ply"),
                        data={"id": sid})
        assert r.status_code == 201, r.text
        assert r.json()["in_distribution"] is (sid == "ring")
    r = client.post("/v1/galleries/cal/search?k=3", files=_up(mesh_bytes("obj", "torus"), "q.obj"))
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["query_in_distribution"] is True
    by_id = client.post("/v1/galleries/cal/search?id=ring&k=2").json()
    assert by_id["query_in_distribution"] is None  # a stored shape: no upload to judge
    for hits in (body["hits"], by_id["hits"]):
        assert len(hits) >= 2
        for h in hits:
            assert h["match_probability"] == pytest.approx(expit(8.0 * h["score"] - 5.0))
        probs = [h["match_probability"] for h in hits]
        assert probs == sorted(probs, reverse=True)


def test_a_model_without_a_match_calibration_leaves_it_out(client) -> None:
    assert client.post("/v1/galleries", json={"name": "plain"}).status_code == 201
    r = client.post("/v1/galleries/plain/shapes", files=_up(mesh_bytes("ply"), "s.ply"),
                    data={"id": "ball"})
    assert r.status_code == 201 and r.json()["in_distribution"] is None
    hits = client.post("/v1/galleries/plain/search?id=ball&k=1&include_query=true").json()["hits"]
    assert hits[0]["id"] == "ball" and hits[0]["match_probability"] is None
    r = client.post("/v1/embed", files=_up(mesh_bytes("obj"), "t.obj"))
    assert "in_distribution" not in r.json()
