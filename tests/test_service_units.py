"""Service pieces without HTTP: settings, registry validation, error mapping, worker pool."""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import time
from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from remesh import errors as me
from remesh.manifest import ManifestError
from service.config import Settings
from service.errors import (
    BadParameterError,
    ModelNotFoundError,
    OverloadedError,
    RequestTimeoutError,
    WorkerCrashedError,
    install_handlers,
)
from service.pool import WorkerPool
from service.registry import ModelRegistry
from service.remeshing import remesh_config


# --- settings -------------------------------------------------------------------------------
def test_settings_env_prefix(monkeypatch, tmp_path):
    monkeypatch.setenv("SUBDIVNET_WORKERS", "3")
    monkeypatch.setenv("SUBDIVNET_MAX_FACES", "1234")
    monkeypatch.setenv("SUBDIVNET_GALLERY_DIR", str(tmp_path))
    s = Settings()
    assert (s.workers, s.max_faces, s.gallery_dir) == (3, 1234, tmp_path)
    assert s.remesh_timeout_s == pytest.approx(0.8 * s.request_timeout_s)
    assert s.capacity == 3 + s.max_queue
    assert s.models_dir.name == "models"


def test_settings_reject_bad_values():
    with pytest.raises(ValueError):
        Settings(workers=0)
    with pytest.raises(ValueError):
        Settings(request_timeout_s=5, remesh_timeout_s=10)


# --- registry -------------------------------------------------------------------------------
def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def test_registry_loads_and_resolves(service_models_dir):
    reg = ModelRegistry.load(service_models_dir)
    assert reg.names() == ["tiny_classify", "tiny_embed", "tiny_segment"]
    assert reg.resolve("classify").name == "tiny_classify"
    assert reg.resolve("segment", "tiny_segment").task == "segment"
    assert reg.resolve("embed").embedding_output == "embedding"
    with pytest.raises(ModelNotFoundError):
        reg.resolve("classify", "nope")
    with pytest.raises(BadParameterError):
        reg.resolve("classify", "tiny_segment")
    cfg = remesh_config(reg.entries["tiny_classify"].manifest, seed=3)
    assert (cfg.base_faces, cfg.depth, cfg.seed, cfg.work_faces) == (64, 2, 3, 2000)
    assert cfg.max_base_growth == pytest.approx(2.0)
    assert cfg.fold_retry is False  # its remesh settings predate the retry: served without it
    assert cfg.tiny_edge_chart is False and cfg.input_fold_retry is False


@pytest.mark.parametrize("feature", ["fold_retry", "tiny_edge_chart", "input_fold_retry"])
def test_remesh_config_serves_the_features_a_model_was_trained_with(service_models_dir, feature):
    import dataclasses

    m = ModelRegistry.load(service_models_dir).entries["tiny_classify"].manifest
    for pinned in (True, False):
        changed = dataclasses.replace(m, remesh={**m.remesh, feature: pinned})
        assert getattr(remesh_config(changed), feature) is pinned


def test_registry_defaults(service_models_dir):
    with pytest.raises(ManifestError):
        ModelRegistry.load(service_models_dir, {"classify": "missing"})
    reg = ModelRegistry.load(service_models_dir, {"embed": "tiny_embed"})
    assert reg.resolve("embed").name == "tiny_embed"
    # GET /v1/models `defaults`: resolve's answer per task, and no entry for a task none serves
    assert reg.defaults() == {t: reg.resolve(t).name for t in ("classify", "segment", "embed")}
    assert ModelRegistry([reg.entries["tiny_segment"]]).defaults() == {"segment": "tiny_segment"}


def _edit_manifest(d, **changes):
    p = d / "manifest.json"
    m = json.loads(p.read_text())
    m.update(changes)
    p.write_text(json.dumps(m))


@pytest.mark.parametrize("change", ["sha", "inputs", "outputs", "feature_version", "frame"])
def test_registry_refuses_mismatch(service_models_dir, tmp_path, change):
    root = tmp_path / "models"
    root.mkdir()
    d = _copy(service_models_dir / "tiny_classify", root / "tiny_classify")
    m = json.loads((d / "manifest.json").read_text())
    if change == "sha":
        _edit_manifest(d, sha256="0" * 64)
    elif change == "inputs":
        m["inputs"][1]["name"] = "nbr1"
        _edit_manifest(d, inputs=m["inputs"])
    elif change == "outputs":
        m["outputs"][0]["name"] = "probs"
        _edit_manifest(d, outputs=m["outputs"])
    elif change == "frame":
        _edit_manifest(d, frame="z-up")
    else:
        _edit_manifest(d, feature_version=m["feature_version"] + 1)
    with pytest.raises(ManifestError):
        ModelRegistry.load(root)


def test_registry_missing_onnx(service_models_dir, tmp_path):
    d = _copy(service_models_dir / "tiny_embed", tmp_path / "m" / "tiny_embed")
    os.remove(d / "model.onnx")
    with pytest.raises(ManifestError):
        ModelRegistry.load(tmp_path / "m")


def test_registry_empty_folder(tmp_path):
    assert len(ModelRegistry.load(tmp_path / "absent")) == 0


# --- error mapping --------------------------------------------------------------------------
_CASES = [
    (me.MeshParseError("bad"), 400, "unparsable-mesh"),
    (me.TooLargeError("big"), 413, "too-large"),
    (me.TooManyFacesError("many"), 413, "too-many-faces"),
    (me.TooManyVerticesError("many"), 413, "too-many-vertices"),
    (me.UnsupportedFormatError("fmt"), 415, "unsupported-format"),
    (me.EmptyMeshError("empty"), 422, "empty-mesh"),
    (me.NonManifoldError("nm"), 422, "non-manifold"),
    (me.BaseSizeUnreachableError("base"), 422, "base-size-unreachable"),
    (me.RemeshTimeoutError("slow"), 504, "remesh-timeout"),
    (OverloadedError("busy", 7), 503, "overloaded"),
    (RequestTimeoutError("hung"), 504, "request-timeout"),
    (WorkerCrashedError("died"), 422, "worker-crashed"),
    (RuntimeError("boom"), 500, "internal-error"),
]


def test_error_mapping_is_problem_json():
    app = FastAPI()
    install_handlers(app)

    @app.get("/raise/{i}")
    async def _raise(i: int):
        raise _CASES[i][0]

    with TestClient(app, raise_server_exceptions=False) as c:
        for i, (_, status, code) in enumerate(_CASES):
            r = c.get(f"/raise/{i}")
            assert r.status_code == status, code
            assert r.headers["content-type"] == "application/problem+json"
            body = r.json()
            assert body["status"] == status and body["code"] == code
            assert body["type"] == f"/problems/{code}" and body["instance"] == f"/raise/{i}"
            if status == 500:
                assert body["detail"] == "internal error"  # no internals leak
        assert c.get("/raise/9").headers["retry-after"] == "7"
        r = c.get("/raise/x")
        assert r.status_code == 422 and r.json()["code"] == "invalid-request"
        r = c.get("/nope")
        assert r.status_code == 404 and r.json()["code"] == "not-found"


def test_every_error_type_has_its_own_row_in_the_status_table():
    """Each public error class is listed in ``HTTP_STATUS`` itself (not only through a parent),
    so adding an error forces a decision about its status."""
    from service import errors as se

    public = [getattr(me, n) for n in me.__all__] + [
        getattr(se, n) for n in se.__all__ if n.endswith("Error")]
    missing = [c.__name__ for c in public if isinstance(c, type) and c not in se.HTTP_STATUS
               and c.__name__ not in {"ModelNotFoundError", "GalleryNotFoundError",
                                      "ShapeNotFoundError", "GalleryModelMismatchError"}]
    assert missing == []
    assert se.http_status(se.ShapeNotFoundError) == 404
    assert se.http_status(se.GalleryModelMismatchError("x")) == 409
    assert not any(hasattr(getattr(me, n), "http_status") for n in me.__all__)


# --- worker pool ----------------------------------------------------------------------------
def _pool(**kw) -> WorkerPool:
    args = dict(workers=1, max_queue=0, timeout_s=20.0, warm=False)
    args.update(kw)
    return WorkerPool(**args)


def test_pool_runs_admits_and_refuses():
    async def main():
        pool = _pool()
        pool.start()
        try:
            assert await pool.run(abs, -3) == 3
            slow = asyncio.create_task(pool.run(time.sleep, 1.5))
            await asyncio.sleep(0.05)
            assert pool.in_flight == 1
            with pytest.raises(OverloadedError) as e:
                await pool.run(abs, 1)
            assert e.value.headers["Retry-After"] == "2"
            await slow
            assert pool.in_flight == 0 and await pool.run(abs, -1) == 1
        finally:
            pool.close()

    asyncio.run(main())


def test_pool_warm_log_counts_the_pool_not_the_pids_that_answered(caplog):
    """Two workers warm themselves in their initializer; the two warm-up jobs may both land on
    the faster one, and the log said "1 workers warm" with 2 workers."""
    async def main():
        pool = _pool(workers=2)
        pool.start()
        try:
            await pool.warm()
            assert pool.ready
        finally:
            pool.close()

    caplog.set_level("INFO", logger="service.pool")
    asyncio.run(main())
    assert any(r.getMessage().startswith("2 workers warm in ") for r in caplog.records)


def test_pool_queue_wait_counts_toward_the_deadline():
    """A 1 s request queued behind a 3 s job is refused (503) when its 1 s have passed in the
    queue, not answered after 3 s; the running job is not disturbed."""
    async def main():
        pool = _pool(max_queue=1, timeout_s=1.0)
        pool.start()
        try:
            await pool.run(abs, 0, timeout_s=120.0)  # worker up (spawn: slow on a busy box)
            a = asyncio.create_task(pool.run(time.sleep, 3.0, timeout_s=10.0))
            await asyncio.sleep(0.1)
            t0 = time.monotonic()
            with pytest.raises(OverloadedError, match="waited 1.0 s"):
                await pool.run(abs, 1)
            assert 0.9 < time.monotonic() - t0 < 2.0
            assert await a is None and pool.restarts == 0
        finally:
            pool.close()

    asyncio.run(main())


def test_pool_gives_a_queued_job_only_the_time_left():
    """A job that waited 1 s of its 3 s limit runs with 2 s left: ``fit`` sees them, and the
    job is stopped at the request's deadline (504), 3 s after admission."""
    async def main():
        pool = _pool(max_queue=1, timeout_s=3.0)
        pool.start()
        try:
            await pool.run(abs, 0, timeout_s=120.0)  # worker up (spawn: slow on a busy box)
            a = asyncio.create_task(pool.run(time.sleep, 1.0))
            await asyncio.sleep(0.05)
            t0 = time.monotonic()
            seen = []
            with pytest.raises(RequestTimeoutError):
                await pool.run(time.sleep, 30, fit=lambda left: (seen.append(left) or 30,))
            assert 1.5 < seen[0] < 2.1
            assert 2.5 < time.monotonic() - t0 < 4.0
            assert await a is None
        finally:
            pool.close()

    asyncio.run(main())


def test_pool_kills_hung_worker_and_recovers():
    async def main():
        pool = _pool(max_queue=1)
        pool.start()
        try:
            await pool.run(abs, 0)  # worker up
            with pytest.raises(RequestTimeoutError):
                await pool.run(time.sleep, 30, timeout_s=0.5)
            assert pool.restarts == 1  # its worker, replaced
            assert await pool.run(abs, -5) == 5  # fresh pool answers
        finally:
            pool.close()

    asyncio.run(main())


def test_a_hung_job_costs_only_its_own_worker():
    """A job past its limit stops its own worker, nobody else's: the job beside it keeps its
    worker and answers at its own time (not resubmitted), and afterwards one of the two
    workers is new and the other is the same process."""
    from service_fixtures import sleep_then_pid

    async def main():
        pool = _pool(workers=2, max_queue=2, timeout_s=30.0)
        pool.start()
        try:
            before = set(await asyncio.gather(pool.run(sleep_then_pid, 0.5, timeout_s=120.0),
                                              pool.run(sleep_then_pid, 0.5, timeout_s=120.0)))
            assert len(before) == 2
            t0 = time.monotonic()
            hung = asyncio.create_task(pool.run(time.sleep, 30, timeout_s=1.0))
            neighbour = asyncio.create_task(pool.run(sleep_then_pid, 2.0, timeout_s=10.0))
            with pytest.raises(RequestTimeoutError):
                await hung
            pid = await neighbour
            assert pid in before  # the neighbour ran on its own worker, start to end
            assert time.monotonic() - t0 < 2.9  # once, not again after a pool restart
            assert pool.restarts == 1
            after: set[int] = set()
            for _ in range(60):  # until the replacement has started (spawn: slow on a busy box)
                after = set(await asyncio.gather(
                    pool.run(sleep_then_pid, 0.5, timeout_s=120.0),
                    pool.run(sleep_then_pid, 0.5, timeout_s=120.0)))
                if len(after) == 2:
                    break
            assert len(after) == 2 and after & before == {pid}
        finally:
            pool.close()

    asyncio.run(main())


def test_pool_survives_worker_crash():
    async def main():
        pool = _pool()
        pool.start()
        try:
            with pytest.raises(WorkerCrashedError):
                await pool.run(os._exit, 3)
            assert pool.restarts >= 1
            assert await pool.run(abs, -2) == 2
        finally:
            pool.close()

    asyncio.run(main())


# --- header limits --------------------------------------------------------------------------
def test_header_counts_goldens():
    from service_fixtures import mesh_bytes

    from service.upload import UploadLimits, check_upload, header_counts

    assert header_counts(mesh_bytes("ply"), "ply") == (642, 1280)
    assert header_counts(mesh_bytes("off"), "off") == (642, 1280)
    assert header_counts(mesh_bytes("stl"), "stl") == (3840, 1280)  # binary STL: unwelded
    assert header_counts(b"# c\nOFF\n\n10 20 0\n", "off") == (10, 20)
    assert header_counts(b"OFF 3 1 0\n0 0 0\n", "off") == (3, 1)
    for bad in (b"OFF\n-5 -3 0\n", b"OFF\n", b"", b"\xff\xfe"):
        assert header_counts(bad, "off") == (0, 0)
    assert header_counts(b"solid x\nendsolid x\n", "stl") == (0, 0)
    assert header_counts(b"ply\nformat ascii 1.0\nelement vertex 9\nelement face 99\n"
                         b"end_header\n", "ply") == (9, 99)
    with pytest.raises(me.TooManyFacesError, match="declares 1280 faces, the limit is 1000"):
        check_upload(mesh_bytes("off"), "off", UploadLimits(max_faces=1000))
    with pytest.raises(me.TooManyVerticesError, match="declares 642 vertices, the limit is 600"):
        check_upload(mesh_bytes("ply"), "ply", UploadLimits(max_vertices=600))
    with pytest.raises(me.TooLargeError, match="bytes"):
        check_upload(mesh_bytes("ply"), "ply", UploadLimits(max_bytes=1000))
    check_upload(mesh_bytes("ply"), "ply", UploadLimits(max_faces=1280, max_vertices=642))
    check_upload(mesh_bytes("obj"), "obj", UploadLimits(max_faces=1))  # OBJ: no header


def test_parse_upload_checks_exact_counts_and_empty():
    """A header can understate: the parsed counts are checked again (exact)."""
    from service_fixtures import mesh_bytes

    from service.upload import UploadLimits, parse_upload

    data = mesh_bytes("obj")
    v, f = parse_upload(data, "obj", UploadLimits())
    assert (len(v), len(f)) == (642, 1280)
    with pytest.raises(me.TooManyFacesError, match="declares 1280 faces"):  # its f lines
        parse_upload(data, "obj", UploadLimits(max_faces=1279))
    with pytest.raises(me.TooManyVerticesError, match="declares 642 vertices"):
        parse_upload(data, "obj", UploadLimits(max_vertices=641))
    ply = mesh_bytes("ply")
    with pytest.raises(me.TooManyFacesError, match="has 1280 faces"):  # exact, after parsing
        parse_upload(ply, "ply", UploadLimits(max_faces=1279))
    with pytest.raises(me.TooManyVerticesError, match="has 642 vertices"):
        parse_upload(ply, "ply", UploadLimits(max_vertices=641))
    with pytest.raises(me.EmptyMeshError):
        parse_upload(b"v 0 0 0\nv 1 0 0\n", "obj", UploadLimits())


def test_make_job_timeout_rule(service_models_dir):
    """One rule: a served job gets Settings.remesh_timeout_s and the settings' limits; an
    offline job the default limits and OFFLINE_REMESH_TIMEOUT_S; both are checked first."""
    from service_fixtures import mesh_bytes

    from service.jobs import OFFLINE_REMESH_TIMEOUT_S, make_job
    from service.upload import UploadLimits

    e = ModelRegistry.load(service_models_dir).resolve("classify")
    data = mesh_bytes("obj")
    s = Settings(request_timeout_s=10, max_faces=5000, gallery_dir=service_models_dir)
    job = make_job(e, "classify", data, "obj", s, seeds=(0, 1))
    assert (job.remesh_timeout_s, job.limits.max_faces, job.seeds) == (8.0, 5000, (0, 1))
    assert job.onnx_path == str(e.path) and job.embedding_output == e.embedding_output
    off = make_job(e, "classify", data, "obj")
    assert (off.remesh_timeout_s, off.limits) == (OFFLINE_REMESH_TIMEOUT_S, UploadLimits())
    with pytest.raises(me.TooManyFacesError):
        make_job(e, "classify", mesh_bytes("ply"), "ply", Settings(max_faces=100))


# --- every input kind, votes padded across base sizes ----------------------------------------
def test_run_job_every_input_kind_and_votes(tmp_path):
    from service_fixtures import build_models_dir, mesh_bytes

    from service.jobs import make_job, run_job

    root = build_models_dir(tmp_path, extra_inputs=("mask", "nbr0", "ring1", "dil2_0", "ring2"),
                            tasks=("classify", "segment"))
    reg = ModelRegistry.load(root)
    e = reg.resolve("classify")
    assert [t.name for t in e.manifest.inputs][2:] == ["mask", "nbr0", "ring1", "dil2_0", "ring2"]
    out = run_job(make_job(e, "classify", mesh_bytes("obj", "torus"), "obj", seeds=(0, 1, 2)))
    assert sum(out.answer.votes.values()) == 3 and len(out.report.base_faces) == 3
    s = reg.resolve("segment")
    data = mesh_bytes("ply", "torus")
    out = run_job(make_job(s, "segment", data, "ply", seeds=(0, 1)))
    from remesh.io import load

    assert len(out.answer.labels) == len(load(data, "ply")[1]) == 1600


# --- test-time rotations (Manifest.rotations) ------------------------------------------------
@pytest.mark.parametrize("task", ["classify", "segment", "embed"])
def test_run_job_rotations_average_each_remeshing(tmp_path, task):
    """``rotations = R``: each remeshing runs in the first R cube rotations; the answer votes
    (mean probability) over all seeds x rotations. Checked against a by-hand run of the same
    session, with 3 seeds x 4 rotations split over two chunks."""
    import dataclasses

    import numpy as np
    from service_fixtures import build_models_dir, mesh_bytes

    from remesh.batching import model_inputs
    from remesh.features import CUBE_ROTATIONS, hierarchy_features
    from remesh.io import load
    from remesh.metrics import softmax
    from remesh.pipeline import remesh_mesh
    from service.inference import session
    from service.jobs import make_job, run_job

    e = ModelRegistry.load(build_models_dir(tmp_path, tasks=(task,))).resolve(task)
    m = dataclasses.replace(e.manifest, rotations=4)
    data, seeds = mesh_bytes("obj", "torus"), (0, 1, 2)
    job = make_job(dataclasses.replace(e, manifest=m), task, data, "obj", seeds=seeds)
    res = run_job(job)
    out = res.answer
    assert res.report.rotations == 4
    v, f = load(data, "obj")
    hs = [remesh_mesh(v, f, remesh_config(m, seed=s)).hierarchy for s in seeds]
    sess = session(str(e.path))
    names = [t.name for t in m.inputs]
    per = []  # [seed][rotation] -> model output for one input
    for h in hs:
        feats = [hierarchy_features(h, rotation=r) for r in CUBE_ROTATIONS[:4]]
        per.append(sess.run(None, model_inputs([h] * 4, feats, names))[0])
    if task == "classify":
        probs = np.stack([softmax(p, axis=1).mean(0) for p in per])  # [3, K]
        assert sum(out.votes.values()) == 3
        want = probs.mean(0)
        got = {s["label"]: s["score"] for s in out.scores}
        for i, name in enumerate(m.labels):
            assert got[name] == pytest.approx(want[i], abs=1e-5)
        assert out.label == m.labels[int(want.argmax())]
    elif task == "embed":
        want = np.concatenate(per).mean(0)
        np.testing.assert_allclose(out.embedding, want / np.linalg.norm(want), atol=1e-5)
    else:
        acc = np.zeros((len(f), len(m.labels)))
        for h, p in zip(hs, per, strict=True):  # p [4, K, F]
            face = np.asarray(h.input_to_remeshed)
            acc += sum(softmax(p[r].T, axis=1)[face] for r in range(4))
        ids = np.asarray(m.label_ids)
        assert out.labels == ids[acc.argmax(1)].tolist()
    unrotated = run_job(dataclasses.replace(job, manifest=e.manifest))
    assert unrotated.report.rotations == 1
    if task != "segment":
        key = "scores" if task == "classify" else "embedding"
        assert getattr(unrotated.answer, key) != getattr(out, key)  # rotations changed it


def test_manifest_rotations_validated(tmp_path):
    import dataclasses

    from service_fixtures import build_models_dir

    from remesh.manifest import Manifest

    path = build_models_dir(tmp_path, tasks=("classify",)) / "tiny_classify" / "manifest.json"
    d = json.loads(path.read_text())
    del d["rotations"]  # a manifest written before the field existed loads with the default
    m = Manifest.from_dict(d)
    assert m.rotations == 1
    for bad in (0, 25):
        with pytest.raises(ManifestError, match="rotations"):
            dataclasses.replace(m, rotations=bad)
    d["rotations"] = 24
    assert Manifest.from_dict(d).rotations == 24
    # the default votes (#31): absent is 1; a whole number from 1 up
    del d["votes"]
    assert Manifest.from_dict(d).votes == 1
    for bad in (0, -1, 2.5, True, "4"):
        with pytest.raises(ManifestError, match="votes"):
            dataclasses.replace(m, votes=bad)
    assert dataclasses.replace(m, votes=4).votes == 4


def test_tests_never_open_the_users_gallery(hermetic_settings):
    """The default settings inside the test session point at the session's temporary store."""
    from service.config import Settings

    got = Settings().gallery_dir.resolve()
    assert got == hermetic_settings.resolve()
    assert not str(got).startswith(str(Path("~/.local/share/subdivnet").expanduser()))


def test_registry_prefers_the_everyday_object_models(service_models_dir, tmp_path):
    root = tmp_path / "models"
    root.mkdir()
    for name in ("aaa-classifier", "shapedb-classifier"):
        _copy(service_models_dir / "tiny_classify", root / name)
    reg = ModelRegistry.load(root)
    assert reg.resolve("classify").name == "shapedb-classifier"  # not the first by name
    assert reg.resolve("classify", "aaa-classifier").name == "aaa-classifier"
    reg = ModelRegistry.load(root, {"classify": "aaa-classifier"})  # a configured default wins
    assert reg.resolve("classify").name == "aaa-classifier"


def test_output_version_names_what_changes_an_embedding(service_models_dir, tmp_path):
    """A gallery filled in the input frame must refuse the same ONNX file served in the pca
    frame or with test-time rotations (their embeddings differ); the default is the sha256, so
    galleries stored before the frame existed stay valid."""
    import dataclasses

    from remesh.manifest import Manifest
    from service.gallery.base import GalleryInfo, GalleryModelMismatchError, check_model

    m = Manifest.load(service_models_dir / "tiny_embed" / "manifest.json")
    assert m.output_version == m.sha256
    pca = dataclasses.replace(m, frame="pca")
    turned = dataclasses.replace(m, rotations=4)
    versions = {m.output_version, pca.output_version, turned.output_version}
    assert len(versions) == 3 and all(v.startswith(m.sha256) for v in versions)
    info = GalleryInfo("g", 8, "tiny_embed", 1, 0.0, m.output_version)
    check_model(info, "tiny_embed", m.output_version)
    with pytest.raises(GalleryModelMismatchError):
        check_model(info, "tiny_embed", pca.output_version)
