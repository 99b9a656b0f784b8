"""A segmentation without ``?model=`` is routed to the part model that takes the upload as its
own kind of shape (``service.jobs.ROUTING_RULE``), or answered 422 ``no-part-model``; through
HTTP, on two tiny segmenters calibrated on a sphere and on a torus
(``service_fixtures.routed_segmenters``)."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient
from service_fixtures import mesh_bytes, routed_segmenters
from service_fixtures import wait_ready as _wait_ready

from service.app import create_app
from service.config import Settings


def _client(models, gallery, **kw):
    settings = Settings(models_dir=models, gallery_dir=gallery, workers=1, max_queue=4,
                        request_timeout_s=60, **kw)
    return TestClient(create_app(settings))


@pytest.fixture(scope="module")
def routed(service_models_dir, tmp_path_factory):
    root = routed_segmenters(service_models_dir, tmp_path_factory.mktemp("routed"))
    with _client(root, tmp_path_factory.mktemp("routed_g")) as c:
        _wait_ready(c)
        yield c


def _segment(c, kind, query=""):
    return c.post(f"/v1/segment{query}", files={"file": (f"{kind}.obj", mesh_bytes("obj", kind))})


def test_models_say_segment_is_routed(routed):
    body = routed.get("/v1/models").json()
    assert body["defaults"]["segment"] == "route"
    assert body["routing"]["segment"]["candidates"] == ["tiny_seg_sphere", "tiny_seg_torus"]
    assert "threshold" in body["routing"]["segment"]["rule"]


@pytest.mark.parametrize(("kind", "model"), [("sphere", "tiny_seg_sphere"),
                                             ("torus", "tiny_seg_torus")])
def test_each_kind_is_answered_by_its_own_part_model(routed, kind, model):
    r = _segment(routed, kind)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["model"] == model and body["routing"]["chosen"] == model
    table = body["routing"]["candidates"]
    assert [t["model"] for t in table][0] == model  # the nearest first
    assert table[0]["ood_ratio"] <= 1.0 < table[1]["ood_ratio"]
    assert body["in_distribution"] is True and body["ood_ratio"] == pytest.approx(
        table[0]["ood_ratio"], rel=1e-3)
    # the answer is the chosen model's, as if it had been named
    forced = _segment(routed, kind, f"?model={model}").json()
    assert forced["labels"] == body["labels"] and "routing" not in forced


def test_a_named_model_is_not_routed(routed):
    body = _segment(routed, "sphere", "?model=tiny_seg_torus").json()
    assert body["model"] == "tiny_seg_torus" and body["in_distribution"] is False


def test_a_routed_mesh_answer_says_its_model_and_routing(routed):
    r = _segment(routed, "torus", "?format=ply")
    assert r.status_code == 200
    assert r.headers["X-Model"] == "tiny_seg_torus"
    assert json.loads(r.headers["X-Routing"])["chosen"] == "tiny_seg_torus"


def test_no_part_model_fits_is_a_typed_422(service_models_dir, tmp_path_factory):
    root = routed_segmenters(service_models_dir, tmp_path_factory.mktemp("tight"), tight=True)
    with _client(root, tmp_path_factory.mktemp("tight_g")) as c:
        _wait_ready(c)
        r = _segment(c, "sphere")
        assert r.status_code == 422
        assert r.headers["content-type"].startswith("application/problem+json")
        body = r.json()
        assert body["code"] == "no-part-model" and "no part model" in body["detail"]
        assert body["routing"]["chosen"] is None
        ratios = [t["ood_ratio"] for t in body["routing"]["candidates"]]
        assert ratios == sorted(ratios) and ratios[0] > 1.0
        assert body["routing"]["candidates"][0]["model"] in body["detail"]  # the nearest named
        assert _segment(c, "sphere", "?model=tiny_seg_sphere").status_code == 200


def test_a_configured_default_turns_routing_off(service_models_dir, tmp_path_factory):
    root = routed_segmenters(service_models_dir, tmp_path_factory.mktemp("fixed"))
    with _client(root, tmp_path_factory.mktemp("fixed_g"),
                 default_segment_model="tiny_seg_torus") as c:
        _wait_ready(c)
        assert c.get("/v1/models").json()["routing"] == {}
        body = _segment(c, "sphere").json()
        assert body["model"] == "tiny_seg_torus" and "routing" not in body


def test_evaluate_route_scores_the_default_answer(service_models_dir, tmp_path):
    """``subdivnet evaluate --route``: a shape the routing sends to another part model counts
    all its faces wrong; one it keeps scores as the model named."""
    import numpy as np
    import trimesh

    from evaluation.evaluate import evaluate

    root = routed_segmenters(service_models_dir, tmp_path / "models")
    data = tmp_path / "data"
    (data / "meshes").mkdir(parents=True)
    (data / "face_labels").mkdir()
    for kind in ("sphere", "torus"):
        (data / "meshes" / f"{kind}.obj").write_bytes(mesh_bytes("obj", kind))
        m = trimesh.load(data / "meshes" / f"{kind}.obj", process=False)
        np.savetxt(data / "face_labels" / f"{kind}.txt",
                   np.where(m.triangles_center[:, 2] > 0, 1, 2), fmt="%d")
    plain = evaluate(root / "tiny_seg_sphere", data, votes=1, workers=1, progress=False)
    routed = evaluate(root / "tiny_seg_sphere", data, votes=1, workers=1, progress=False,
                      route=True)
    assert routed["routing"]["routed_to"] == {"tiny_seg_sphere": 1, "tiny_seg_torus": 1}
    assert routed["routing"]["accuracy"] == 0.5
    assert routed["per_mesh_accuracy_voted"] == {
        "sphere": plain["per_mesh_accuracy_voted"]["sphere"], "torus": 0.0}
    assert routed["faces"] == plain["faces"]
    with pytest.raises(ValueError, match="one vote"):
        evaluate(root / "tiny_seg_sphere", data, votes=2, workers=1, progress=False, route=True)


def _with_votes(root, model, votes):
    """Give ``root/model`` its own default votes (the manifest's ``votes``)."""
    import dataclasses

    from remesh.manifest import Manifest

    path = root / model / "manifest.json"
    dataclasses.replace(Manifest.load(path), votes=votes).save(path)


def test_a_model_answers_with_its_own_default_votes(service_models_dir, tmp_path_factory):
    """#31: without votes=, the answering model's own votes (routed: routing on one remeshing,
    then the chosen model's); votes= still decides; never more than SUBDIVNET_MAX_VOTES."""
    root = routed_segmenters(service_models_dir, tmp_path_factory.mktemp("voted"))
    _with_votes(root, "tiny_seg_torus", 3)
    gallery = tmp_path_factory.mktemp("voted_g")
    with _client(root, gallery) as c:
        _wait_ready(c)
        listed = {m["name"]: m["votes"] for m in c.get("/v1/models").json()["models"]}
        assert listed == {"tiny_seg_sphere": 1, "tiny_seg_torus": 3}
        routed = _segment(c, "torus").json()
        assert routed["model"] == "tiny_seg_torus" and routed["report"]["seeds"] == [0, 1, 2]
        assert routed["routing"]["chosen"] == "tiny_seg_torus"
        named = _segment(c, "torus", "?model=tiny_seg_torus").json()
        three = _segment(c, "torus", "?model=tiny_seg_torus&votes=3").json()
        assert named["report"]["seeds"] == [0, 1, 2]
        assert routed["labels"] == named["labels"] == three["labels"]
        assert routed["confidence"] == pytest.approx(three["confidence"])
        one = _segment(c, "torus", "?votes=1").json()
        assert one["report"]["seeds"] == [0] and one["model"] == "tiny_seg_torus"
        assert _segment(c, "sphere").json()["report"]["seeds"] == [0]
    with _client(root, gallery, max_votes=2) as c:
        _wait_ready(c)
        assert _segment(c, "torus").json()["report"]["seeds"] == [0, 1]
        assert _segment(c, "torus", "?votes=3").status_code == 422


def test_routed_models_share_one_remeshing_and_its_features(service_models_dir, tmp_path,
                                                             monkeypatch):
    """Candidates with the same remeshing settings (and frame, rotations) get one remeshing and
    one feature computation per seed set; the answer is the one the chosen model gives alone."""
    import service.jobs as jobs
    import service.runs as runs
    from service.registry import ModelRegistry

    root = routed_segmenters(service_models_dir, tmp_path / "shared")
    reg = ModelRegistry.load(root)
    cands = tuple(jobs.RouteCandidate(e.name, str(e.path), e.manifest)
                  for e in reg.segment_candidates())
    calls = {"remesh": 0, "features": 0}
    real_remesh, real_features = runs.remesh_seeds, runs.model_features

    def remesh(*a, **kw):
        calls["remesh"] += 1
        return real_remesh(*a, **kw)

    def features(*a, **kw):
        calls["features"] += 1
        return real_features(*a, **kw)

    monkeypatch.setattr(runs, "remesh_seeds", remesh)
    monkeypatch.setattr(runs, "model_features", features)
    data = mesh_bytes("obj", "torus")
    routed = jobs.run_job(jobs.make_job(reg.entries[cands[0].model], "segment", data, "obj",
                                        candidates=cands))
    assert calls == {"remesh": 1, "features": 1}
    alone = jobs.run_job(jobs.make_job(reg.entries["tiny_seg_torus"], "segment", data, "obj"))
    assert routed.model == "tiny_seg_torus"
    assert routed.answer.labels == alone.answer.labels


def test_a_triangle_soup_is_no_part_model_through_http(routed):
    """#30: random triangles that share no edges get 422 no-part-model, every candidate unscored
    (null ratio), and a named model's answer says out of distribution with its surface share."""
    import numpy as np

    from remesh.io import export_bytes

    rng = np.random.default_rng(0)
    v, f = rng.normal(size=(300, 3)), rng.integers(0, 300, size=(500, 3))
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    soup = export_bytes(v, f, "ply")
    r = routed.post("/v1/segment", files={"file": ("soup.ply", soup)})
    assert r.status_code == 422 and r.headers["content-type"].startswith("application/problem+json")
    body = r.json()
    assert body["code"] == "no-part-model" and "triangle soup" in body["detail"]
    assert [c["ood_ratio"] for c in body["routing"]["candidates"]] == [None, None]
    named = routed.post("/v1/segment?model=tiny_seg_sphere", files={"file": ("soup.ply", soup)})
    assert named.status_code == 200
    assert named.json()["in_distribution"] is False
    assert named.json()["report"]["surface_share"] < 0.05
