"""``subdivnet serve`` / ``subdivnet gallery add DIR`` command line, and the Qdrant backend
behind the real app."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient
from service_fixtures import EMBED_DIM, mesh_bytes

from service.app import create_app
from service.config import Settings
from service.gallery import open_store
from subdivnet.cli import build_parser, main


def test_serve_and_gallery_are_registered():
    p = build_parser()
    args = p.parse_args(["serve", "--port", "9001"])
    assert (args.host, args.port) == ("127.0.0.1", 9001) and callable(args.handler)
    args = p.parse_args(["gallery", "add", "some/dir", "--gallery", "g"])
    assert args.gallery == "g" and callable(args.handler)


def test_gallery_add_dir(service_models_dir, tmp_path, monkeypatch):
    folder = tmp_path / "meshes"
    (folder / "sub").mkdir(parents=True)
    (folder / "ball.obj").write_bytes(mesh_bytes("obj"))
    (folder / "sub" / "ring.ply").write_bytes(mesh_bytes("ply", "torus"))
    (folder / "egg.stl").write_bytes(mesh_bytes("stl", "ellipsoid"))
    (folder / "broken.off").write_bytes(b"OFF\n3 1 0\n0 0 0\n")
    (folder / "notes.txt").write_text("not a mesh")
    meta = tmp_path / "meta.csv"
    meta.write_text("id,class\nball,Sphere\nring,Torus\n")
    monkeypatch.setenv("SUBDIVNET_MODELS_DIR", str(service_models_dir))
    monkeypatch.setenv("SUBDIVNET_GALLERY_DIR", str(tmp_path / "gallery"))
    rc = main(["gallery", "add", str(folder), "--gallery", "shapes", "--metadata", str(meta),
               "--workers", "1"])
    assert rc == 0
    store = open_store(Settings())
    try:
        info = store.get_gallery("shapes")
        assert (info.count, info.dim, info.model) == (3, EMBED_DIM, "tiny_embed")
        assert store.get("shapes", "ring").metadata == {"file": "ring.ply", "class": "Torus"}
        assert store.get("shapes", "egg").metadata == {"file": "egg.stl"}
        assert store.search("shapes", store.get("shapes", "ball").embedding, 1)[0].id == "ball"
    finally:
        store.close()


@pytest.mark.parametrize("backend", ["qdrant"])
def test_gallery_api_on_qdrant(service_models_dir, tmp_path, backend):
    settings = Settings(models_dir=service_models_dir, gallery_dir=tmp_path, workers=1,
                        gallery_backend=backend, warm_workers=False, api_key="k")
    head = {"X-API-Key": "k"}
    with TestClient(create_app(settings)) as c:
        assert c.post("/v1/galleries", json={"name": "q"}, headers=head).status_code == 201
        for sid, kind in [("ball", "sphere"), ("ring", "torus")]:
            r = c.post("/v1/galleries/q/shapes", headers=head,
                       files={"file": (f"{sid}.obj", mesh_bytes("obj", kind))},
                       data={"id": sid, "metadata": json.dumps({"kind": kind})})
            assert r.status_code == 201, r.text
        hits = c.post("/v1/galleries/q/search?id=ring&k=2").json()["hits"]
        assert [h["id"] for h in hits] == ["ball"]  # the query itself left out
        hits = c.post("/v1/galleries/q/search?id=ring&k=2&include_query=1").json()["hits"]
        assert [h["id"] for h in hits][0] == "ring" and hits[0]["metadata"] == {"kind": "torus"}
        flt = json.dumps({"kind": "sphere"})
        assert [h["id"] for h in c.post(f"/v1/galleries/q/search?id=ring&filter={flt}").json()[
            "hits"]] == ["ball"]
        assert c.delete("/v1/galleries/q/shapes/ball", headers=head).status_code == 204
        assert c.get("/v1/galleries/q").json()["count"] == 1
    assert (tmp_path / "qdrant").is_dir()


def _set_gallery_version(gallery_dir, name: str, version: str) -> None:
    """What an upgrade of the served embedding model amounts to, seen from a stored gallery."""
    import sqlite3

    db = sqlite3.connect(str(gallery_dir / "gallery.sqlite3"))
    db.execute("UPDATE galleries SET model_version = ? WHERE name = ?", (version, name))
    db.commit()
    db.close()


def test_gallery_of_another_model_version_is_refused(service_models_dir, tmp_path,
                                                     monkeypatch):
    """A gallery records the sha256 of the model that filled it; after the model file changes,
    adding or searching by upload answers 409 gallery-model-mismatch (nothing stored is touched),
    searching by a stored id still works, and the CLI refuses to mix versions too."""
    from remesh.manifest import Manifest

    sha = Manifest.load(service_models_dir / "tiny_embed" / "manifest.json").sha256
    settings = Settings(models_dir=service_models_dir, gallery_dir=tmp_path, workers=1,
                        warm_workers=False)
    ball = {"file": ("ball.obj", mesh_bytes("obj"))}
    with TestClient(create_app(settings)) as c:
        assert c.post("/v1/galleries", json={"name": "g"}).status_code == 201
        assert c.get("/v1/galleries/g").json()["model_version"] == sha
        assert c.post("/v1/galleries/g/shapes", files=ball, data={"id": "ball"}).status_code == 201
        _set_gallery_version(tmp_path, "g", "0" * 64)
        for r in (c.post("/v1/galleries/g/shapes", files=ball, data={"id": "b2"}),
                  c.post("/v1/galleries/g/search", files=ball)):
            assert r.status_code == 409, r.text
            assert r.headers["content-type"].startswith("application/problem+json")
            body = r.json()
            assert body["code"] == "gallery-model-mismatch" and "000000000000" in body["detail"]
        r = c.post("/v1/galleries/g/search?id=ball&k=1&include_query=true")
        assert r.status_code == 200 and r.json()["hits"][0]["id"] == "ball"
        assert c.get("/v1/galleries/g").json()["count"] == 1
    folder = tmp_path / "meshes"
    folder.mkdir()
    (folder / "egg.stl").write_bytes(mesh_bytes("stl", "ellipsoid"))
    monkeypatch.setenv("SUBDIVNET_MODELS_DIR", str(service_models_dir))
    monkeypatch.setenv("SUBDIVNET_GALLERY_DIR", str(tmp_path))
    assert main(["gallery", "add", str(folder), "--gallery", "g", "--workers", "1"]) == 2
    _set_gallery_version(tmp_path, "g", sha)
    assert main(["gallery", "add", str(folder), "--gallery", "g", "--workers", "1"]) == 0
    store = open_store(Settings())
    try:
        assert store.get_gallery("g").count == 2
    finally:
        store.close()


def _cli(capsys, *argv: str) -> tuple[int, object]:
    """Run ``subdivnet gallery ...``; ``(exit status, the JSON it printed or None)``."""
    capsys.readouterr()
    rc = main(["gallery", *argv])
    out = capsys.readouterr().out
    return rc, (json.loads(out) if out.strip() else None)


@pytest.fixture
def cli_env(service_models_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("SUBDIVNET_MODELS_DIR", str(service_models_dir))
    monkeypatch.setenv("SUBDIVNET_GALLERY_DIR", str(tmp_path / "gallery"))
    return tmp_path


def test_gallery_add_refuses_bad_paths_and_creates_nothing(cli_env, capsys):
    empty = cli_env / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("not a mesh")
    assert _cli(capsys, "add", str(cli_env / "no" / "such"), "--gallery", "x") == (2, None)
    assert _cli(capsys, "add", str(empty), "--gallery", "x") == (2, None)
    assert _cli(capsys, "add", str(empty), "--gallery", "bad/name") == (2, None)
    assert _cli(capsys, "list") == (0, [])


def test_gallery_add_names_each_failed_file_and_why(cli_env, capsys):
    """A failed file is listed by id with its reason in the JSON answer, not only counted."""
    (cli_env / "ring.obj").write_bytes(mesh_bytes("obj", "torus"))
    (cli_env / "broken.off").write_bytes(b"OFF\n3 1 0\n0 0 0\n")
    rc, out = _cli(capsys, "add", str(cli_env / "ring.obj"), str(cli_env / "broken.off"),
                   "--gallery", "g", "--workers", "1")
    assert rc == 0 and out["added"] == 1 and out["failed"] == 1
    (bad,) = out["failures"]
    assert bad["id"] == "broken" and bad["file"].endswith("broken.off")
    assert bad["type"].endswith("Error") and bad["message"]


def test_gallery_list_loads_no_model(cli_env, capsys, caplog, monkeypatch):
    """Listing (and removing, deleting) reads the store only: with the models folder gone it
    still answers, and no model is loaded (no registry log line)."""
    monkeypatch.setenv("SUBDIVNET_MODELS_DIR", str(cli_env / "no_models_here"))
    caplog.set_level("INFO")
    assert _cli(capsys, "list") == (0, [])
    assert "service.registry" not in {r.name for r in caplog.records}
    assert _cli(capsys, "delete", "nothing") == (2, None)  # unknown gallery, not a model error


def test_gallery_list_add_search_remove_delete(cli_env, capsys):
    files = []
    for name, kind in (("ball", "icosphere"), ("ring", "torus"), ("egg", "ellipsoid")):
        (cli_env / f"{name}.obj").write_bytes(mesh_bytes("obj", kind))
        files.append(str(cli_env / f"{name}.obj"))
    rc, out = _cli(capsys, "add", *files, "--gallery", "g", "--workers", "1")
    assert (rc, out) == (0, {"gallery": "g", "added": 3, "failed": 0, "failures": [],
                             "out_of_distribution": 0})
    rc, out = _cli(capsys, "list")
    assert rc == 0
    assert [(g["name"], g["count"], g["model"]) for g in out] == [("g", 3, "tiny_embed")]

    rc, hits = _cli(capsys, "search", "--id", "ball", "--gallery", "g", "-k", "5")
    assert rc == 0 and sorted(h["id"] for h in hits) == ["egg", "ring"]  # the query left out
    rc, hits = _cli(capsys, "search", files[1], "--gallery", "g", "-k", "1")
    assert rc == 0 and [h["id"] for h in hits] == ["ring"] and hits[0]["score"] > 0.99

    assert _cli(capsys, "remove", "ring", "nope", "--gallery", "g") == (2, None)  # all or none
    assert _cli(capsys, "remove", "ring", "--gallery", "g") == (0, {"gallery": "g", "removed": 1})
    store = open_store(Settings())
    try:
        assert store.get_gallery("g").count == 2
    finally:
        store.close()
    previews = cli_env / "gallery" / "previews" / "g"
    assert len(list(previews.iterdir())) == 2  # ring's preview went with it
    assert _cli(capsys, "delete", "g") == (0, {"deleted": "g"})
    assert _cli(capsys, "delete", "g") == (2, None)
    assert not previews.exists()
    assert _cli(capsys, "search", "--id", "ball", "--gallery", "g") == (2, None)


def test_gallery_add_counts_the_shapes_unlike_the_training_data(service_models_dir, tmp_path,
                                                                monkeypatch, capsys, caplog):
    """With a calibrated embedder, ``gallery add`` says how many added shapes it judged unlike
    its training shapes (and logs which), and ``gallery search`` gives each hit its match
    probability, as the HTTP search does."""
    from scipy.special import expit
    from service_fixtures import calibrated_embedder

    models = calibrated_embedder(service_models_dir, tmp_path / "models")
    monkeypatch.setenv("SUBDIVNET_MODELS_DIR", str(models))
    monkeypatch.setenv("SUBDIVNET_GALLERY_DIR", str(tmp_path / "gallery"))
    files = []
    for name, kind in (("ball", "icosphere"), ("ring", "torus")):
        (tmp_path / f"{name}.obj").write_bytes(mesh_bytes("obj", kind))
        files.append(str(tmp_path / f"{name}.obj"))
    rc, out = _cli(capsys, "add", *files, "--gallery", "g", "--workers", "1")
    assert (rc, out) == (0, {"gallery": "g", "added": 2, "failed": 0, "failures": [],
                             "out_of_distribution": 1})
    assert "ball: unlike the embedding model's training shapes" in caplog.text
    rc, hits = _cli(capsys, "search", files[1], "--gallery", "g", "-k", "2")
    assert rc == 0 and [h["id"] for h in hits] == ["ring", "ball"]
    for h in hits:
        assert h["match_probability"] == pytest.approx(expit(8.0 * h["score"] - 5.0))


def test_gallery_list_prints_its_json_and_nothing_else(tmp_path):
    """list / remove / delete answer with JSON on stdout and log only warnings (-v: all)."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, SUBDIVNET_GALLERY_DIR=str(tmp_path / "g"))
    run = [sys.executable, "-m", "subdivnet.cli"]
    out = subprocess.run([*run, "gallery", "list"], env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and json.loads(out.stdout) == []
    assert " INFO " not in out.stderr, out.stderr
    loud = subprocess.run([*run, "-v", "gallery", "list"], env=env, capture_output=True,
                          text=True, timeout=120)
    assert "gallery store" in loud.stderr
