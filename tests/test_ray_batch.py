"""The Ray backend of the batch commands (``--ray``) on a local 2-CPU Ray cluster started here:
the pool's retries, timeouts and typed error rows; ``remesh``, ``gallery add`` and
``evaluate`` on Ray compared row for row with the local process pool; a worker killed during
``gallery add`` (its mesh retried, nothing lost or duplicated); bad locations answered clearly.

Marker ``ray`` (needs the ``ray`` extra; ``.ci/run`` installs it and runs ``pytest -m ray``).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

ray = pytest.importorskip("ray")

import ray_jobs  # noqa: E402
from service_fixtures import mesh_bytes  # noqa: E402

from batch.ray_runner import NAMESPACE, BatchSetupError, RayPool, TaskFailure  # noqa: E402
from subdivnet.cli import main  # noqa: E402

pytestmark = pytest.mark.ray
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module", autouse=True)
def ray_cluster():
    """A private cluster: 2 CPUs, a 200 MB object store, its files under /tmp; workers import
    this checkout and the tests' helper jobs."""
    tmp = tempfile.mkdtemp(prefix="ray-", dir="/tmp")  # short: Ray's socket paths are limited
    ray.init(num_cpus=2, include_dashboard=False, object_store_memory=200 * 1024**2,
             _temp_dir=tmp, namespace=NAMESPACE, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": f"{ROOT}:{ROOT / 'tests'}"}})
    yield
    ray.shutdown()
    shutil.rmtree(tmp, ignore_errors=True)


# --- the pool ------------------------------------------------------------------------------
def test_pool_results_keyed_and_in_input_order():
    with RayPool("auto", 3) as pool:
        assert pool.workers == 2  # no more actors than the cluster has CPUs (3 would hang)
        items = [(f"k{i}", (i,)) for i in range(7)]
        assert dict(pool.imap(ray_jobs.square, items)) == {f"k{i}": i * i for i in range(7)}
        assert list(pool.imap(ray_jobs.square, items, ordered=True)) == [
            (f"k{i}", i * i) for i in range(7)]
        assert pool.stats.done == 14 and pool.stats.failed == 0 and pool.stats.retried == 0


def test_pool_retries_a_crash_and_a_timeout_once_then_fails_typed(tmp_path):
    with RayPool("auto", 2, timeout_s=3.0) as pool:
        items = [
            ("crash-once", (ray_jobs.crash_once, (str(tmp_path / "c"), 1))),
            ("hang-once", (ray_jobs.hang_once, (str(tmp_path / "h"), 2, 30.0))),
            ("crash", (ray_jobs.always_crash, ())),
            ("hang", (ray_jobs.always_hang, ())),
            ("raises", (ray_jobs.raise_value, ())),
            ("fine", (ray_jobs.square, (3,))),
        ]
        out = dict(pool.imap(ray_jobs.call, items))
    assert out["crash-once"] == 1 and out["hang-once"] == 2 and out["fine"] == 9
    assert out["crash"] == TaskFailure("WorkerCrashedError", out["crash"].message, 2)
    assert out["hang"] == TaskFailure("BatchTimeoutError", out["hang"].message, 2)
    # the job's own exception is deterministic: no retry
    assert out["raises"] == TaskFailure("ValueError", "this job raises", 1)
    s = pool.stats
    assert (s.crashed, s.timed_out, s.retried, s.failed, s.done) == (3, 3, 4, 3, 6)


def test_a_worker_that_cannot_be_set_up_is_a_clear_error(tmp_path):
    with pytest.raises(BatchSetupError, match="could not be set up.*no-model.onnx"):
        RayPool("auto", 1, init=ray_jobs.fail_init, initargs=(str(tmp_path / "no-model.onnx"),))


# --- remesh --------------------------------------------------------------------------------
def _without_times(rows):
    return [{k: v for k, v in r.items() if k not in ("seconds", "timings")} for r in rows]


def test_remesh_on_ray_matches_the_local_pool_and_resumes(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    trimesh.creation.icosphere(3).export(src / "ball.obj")
    trimesh.creation.box().export(src / "box.off")
    trimesh.creation.torus(1.0, 0.3).export(src / "ring.ply")
    (src / "junk.stl").write_bytes(b"solid nothing\nthis is not an stl\n")
    args = ["--base", "32", "--depth", "2", "--seeds", "2", "--workers", "2", "--save-mesh"]
    assert main(["remesh", str(src), "--out", str(tmp_path / "local"), *args]) == 1
    uri = f"file://{src}"  # through fsspec, as s3:// would be
    assert main(["remesh", uri, "--out", str(tmp_path / "ray"), *args, "--ray", "auto"]) == 1
    local = json.loads((tmp_path / "local" / "report.json").read_text())
    on_ray = json.loads((tmp_path / "ray" / "report.json").read_text())
    assert len(local) == 8 and sum(r["status"] == "ok" for r in local) == 6
    for r in on_ray:
        r["input"] = r["input"].removeprefix("file://")
    assert _without_times(on_ray) == _without_times(local)
    names = sorted(p.name for p in (tmp_path / "local").glob("*_s*.*"))
    assert len(names) == 12 and names == sorted(p.name for p in (tmp_path / "ray").glob("*_s*.*"))
    for name in names:
        a, b = tmp_path / "local" / name, tmp_path / "ray" / name
        if name.endswith(".obj"):
            assert a.read_bytes() == b.read_bytes()
            continue
        with np.load(a) as x, np.load(b) as y:
            assert x.files == y.files and all(np.array_equal(x[k], y[k]) for k in x.files)
    stamp = {n: (tmp_path / "ray" / n).stat().st_mtime_ns for n in names}
    assert main(["remesh", uri, "--out", str(tmp_path / "ray"), *args, "--ray", "auto"]) == 1
    assert stamp == {n: (tmp_path / "ray" / n).stat().st_mtime_ns for n in names}  # resumed


# --- gallery add ---------------------------------------------------------------------------
def _gallery(name: str, ids: list[str]):
    """The gallery's count and its shapes under ``ids``."""
    from service.config import Settings
    from service.gallery import open_store

    store = open_store(Settings())
    try:
        return store.get_gallery(name).count, {i: store.get(name, i) for i in ids}
    finally:
        store.close()


def _kill_one_worker(prefix: str, done: threading.Event) -> None:
    """Wait for an actor of the run, let it finish its first job, then SIGKILL its process."""
    while not done.is_set():
        names = [a["name"] for a in ray.util.list_named_actors(all_namespaces=True)
                 if a["name"].startswith(prefix)]
        if names:
            actor = ray.get_actor(names[0], namespace=NAMESPACE)
            pid = ray.get(actor.ready.remote())  # queued behind the actor's first job
            os.kill(pid, signal.SIGKILL)
            return
        time.sleep(0.05)


def test_gallery_add_on_ray_with_a_killed_worker_matches_local(service_models_dir, tmp_path,
                                                               monkeypatch):
    from service.gallery.fill import index_folder

    folder = tmp_path / "meshes"
    (folder / "sub").mkdir(parents=True)
    kinds = ["sphere", "torus", "ellipsoid"]
    for i in range(10):
        (folder / f"m{i}.obj").write_bytes(mesh_bytes("obj", kinds[i % 3], 2 + i % 2))
    (folder / "sub" / "ring.ply").write_bytes(mesh_bytes("ply", "torus"))
    (folder / "broken.off").write_bytes(b"OFF\n3 1 0\n0 0 0\n")
    monkeypatch.setenv("SUBDIVNET_MODELS_DIR", str(service_models_dir))
    monkeypatch.setenv("SUBDIVNET_GALLERY_DIR", str(tmp_path / "gallery"))
    meta = {"m1": {"class": "Torus"}}
    local = index_folder(folder, "local", metadata=meta, workers=2)
    failures = local.pop("failures")
    assert local == {"added": 11, "failed": 1, "out_of_distribution": 0}
    assert [f["id"] for f in failures] == ["broken"] and failures[0]["message"]

    done = threading.Event()
    killer = threading.Thread(target=_kill_one_worker, args=("gallery-", done), daemon=True)
    killer.start()
    try:
        counts = index_folder(str(folder), "onray", metadata=meta, workers=2, ray="auto")
    finally:
        done.set()
        killer.join(10)
    assert counts["retried"] >= 1, "the worker was not killed during a job"
    assert {k: counts[k] for k in ("added", "failed", "skipped")} == {
        "added": 11, "failed": 1, "skipped": 0}
    assert [f["id"] for f in counts["failures"]] == ["broken"]
    ids = [f"m{i}" for i in range(10)] + ["ring"]
    n_local, want = _gallery("local", ids)
    n_ray, got = _gallery("onray", ids)  # every id is there (none lost) ...
    assert n_local == n_ray == 11  # ... and none twice
    for sid, shape in want.items():
        assert got[sid].embedding == shape.embedding and got[sid].metadata == shape.metadata
    again = index_folder(str(folder), "onray", workers=2, ray="auto")
    assert [f["id"] for f in again.pop("failures")] == ["broken"]
    assert again == {"added": 0, "failed": 1, "out_of_distribution": 0, "skipped": 11,
                     "retried": 0}  # a rerun skips what is stored


def test_gallery_add_bad_locations_are_clear_errors(service_models_dir, tmp_path, monkeypatch,
                                                    caplog):
    monkeypatch.setenv("SUBDIVNET_MODELS_DIR", str(service_models_dir))
    monkeypatch.setenv("SUBDIVNET_GALLERY_DIR", str(tmp_path / "gallery"))
    missing = tmp_path / "nowhere"
    assert main(["gallery", "add", str(missing), "--gallery", "g", "--ray", "auto"]) == 2
    assert f"{missing}: no such folder" in caplog.text
    assert main(["gallery", "add", "s3://bucket/meshes", "--gallery", "g", "--ray", "auto"]) == 2
    assert "s3://bucket/meshes" in caplog.text and "s3fs" in caplog.text
    assert main(["remesh", f"file://{missing}", "--out", str(tmp_path / "o"), "--ray",
                 "auto"]) == 2
    assert main(["remesh", f"file://{missing}", "--out", str(tmp_path / "o")]) == 2


# --- evaluate ------------------------------------------------------------------------------
def test_evaluate_on_ray_matches_the_local_pool(service_models_dir, tmp_path):
    from evaluation.evaluate import evaluate

    root = tmp_path / "psb_like"
    (root / "meshes").mkdir(parents=True)
    rows = ["id,class"]
    for i in range(3):
        trimesh.creation.icosphere(3, radius=1 + 0.1 * i).export(root / "meshes" / f"{i}.off")
        t = trimesh.creation.torus(1.0, 0.3 + 0.05 * i, major_sections=32, minor_sections=16)
        t.export(root / "meshes" / f"{10 + i}.off")
        rows += [f"{i},Sphere", f"{10 + i},Torus"]
    (root / "labels.csv").write_text("\n".join(rows) + "\n")
    model = service_models_dir / "tiny_classify"
    local = evaluate(model, root, votes=2, workers=2, progress=False)
    on_ray = evaluate(model, root, votes=2, workers=2, progress=False, ray="auto")
    for r in (local, on_ray):
        r.pop("median_seconds_per_shape")
    assert local["evaluated"] == 6 and on_ray == local
