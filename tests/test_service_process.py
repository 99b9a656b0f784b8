"""The service as a real process: never imports torch; a crash loses no acknowledged write."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
from live_server import ROOT, free_port, kill, start, wait_ready
from service_fixtures import mesh_bytes


def test_service_never_imports_torch(service_models_dir, tmp_path):
    code = f"""
import sys, asyncio
sys.path.insert(0, {str(ROOT / 'tests')!r})
from service.app import create_app
from service.config import Settings
import service.cli, service.gallery.qdrant, service.pool, service.routers
from service.registry import ModelRegistry
from service.jobs import make_job, run_job
from live_server import ROOT, free_port, kill, start, wait_ready
from service_fixtures import mesh_bytes
reg = ModelRegistry.load({str(service_models_dir)!r})
app = create_app(Settings(models_dir={str(service_models_dir)!r}, gallery_dir={str(tmp_path)!r}))
e = reg.resolve("classify")
out = run_job(make_job(e, "classify", mesh_bytes("obj", subdivisions=2), "obj"))
assert out.answer.label, out
bad = [m for m in ("torch", "model_export", "matplotlib") if m in sys.modules]
print("LOADED", bad)
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "LOADED []" in r.stdout


@pytest.mark.timeout(600)
def test_crash_keeps_acknowledged_writes(service_models_dir, tmp_path):
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    env = dict(os.environ, SUBDIVNET_MODELS_DIR=str(service_models_dir),
               SUBDIVNET_GALLERY_DIR=str(tmp_path / "gallery"), SUBDIVNET_WORKERS="1",
               SUBDIVNET_API_KEY="k", SUBDIVNET_MAX_QUEUE="8")
    head = {"X-API-Key": "k"}
    proc = start(env, port)
    acked: list[str] = []
    try:
        wait_ready(url, proc)
        assert httpx.post(f"{url}/v1/galleries", json={"name": "g"}, headers=head).status_code \
            == 201
        data = mesh_bytes("obj", subdivisions=2)
        stop = threading.Event()

        def writer(w: int) -> None:
            with httpx.Client(timeout=60) as c:
                i = 0
                while not stop.is_set():
                    sid = f"w{w}-{i}"
                    try:
                        r = c.post(f"{url}/v1/galleries/g/shapes", headers=head,
                                   files={"file": ("s.obj", data)},
                                   data={"id": sid, "metadata": json.dumps({"w": w, "i": i})})
                    except httpx.HTTPError:
                        return  # the server died mid-request: not acknowledged
                    if r.status_code == 201:
                        acked.append(sid)
                    i += 1

        threads = [threading.Thread(target=writer, args=(w,)) for w in range(3)]
        for t in threads:
            t.start()
        t0 = time.monotonic()
        while len(acked) < 8 and time.monotonic() - t0 < 120:
            time.sleep(0.05)
        kill(proc)  # writes are in flight right now
        stop.set()
        for t in threads:
            t.join(timeout=60)
        assert len(acked) >= 8
    finally:
        kill(proc)

    proc = start(env, port)
    try:
        wait_ready(url, proc)
        info = httpx.get(f"{url}/v1/galleries/g").json()
        assert info["count"] >= len(acked)
        for sid in acked:
            r = httpx.get(f"{url}/v1/galleries/g/shapes/{sid}")
            assert r.status_code == 200, sid
            w, i = sid[1:].split("-")
            assert r.json()["metadata"] == {"w": int(w), "i": int(i)}
    finally:
        kill(proc)


def test_serve_refuses_manifest_mismatch(service_models_dir, tmp_path):
    import shutil

    bad = tmp_path / "models"
    shutil.copytree(service_models_dir, bad)
    mpath = bad / "tiny_segment" / "manifest.json"
    m = json.loads(mpath.read_text())
    m["inputs"][1]["name"] = "ring2"
    mpath.write_text(json.dumps(m))
    env = dict(os.environ, SUBDIVNET_MODELS_DIR=str(bad),
               SUBDIVNET_GALLERY_DIR=str(tmp_path / "g"))
    r = subprocess.run([sys.executable, "-m", "subdivnet.cli", "serve", "--port",
                        str(free_port())], env=env, cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode != 0
    assert "ONNX inputs" in r.stderr and "tiny_segment" in r.stderr


def _children(pid: int) -> list[int]:
    """Process ids whose parent is ``pid`` (from /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _left(pids: list[int], within_s: float = 15.0) -> list[int]:
    """Those of ``pids`` still alive after up to ``within_s`` seconds."""
    t0 = time.monotonic()
    while any(_alive(p) for p in pids) and time.monotonic() - t0 < within_s:
        time.sleep(0.1)
    return [p for p in pids if _alive(p)]


def _launch(models_dir, tmp_path, workers: int = 2, extra: tuple[str, ...] = ()
            ) -> tuple[str, subprocess.Popen]:  # fmt: skip
    """``subdivnet serve`` on ``models_dir`` with a store in ``tmp_path``: ``(url, proc)``."""
    port = free_port()
    env = dict(os.environ, SUBDIVNET_MODELS_DIR=str(models_dir),
               SUBDIVNET_GALLERY_DIR=str(tmp_path / "g"), SUBDIVNET_WORKERS=str(workers))
    return f"http://127.0.0.1:{port}", start(env, port, extra=extra)


def test_serve_with_a_log_level_starts(service_models_dir, tmp_path):
    """``serve --log-level warning`` (as benchmarks/service.py runs it) starts and answers."""
    url, proc = _launch(service_models_dir, tmp_path, workers=1, extra=("--log-level", "warning"))
    try:
        wait_ready(url, proc)
        assert httpx.get(f"{url}/readyz", timeout=10).status_code == 200
    finally:
        kill(proc)


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc (Linux)")
def test_workers_exit_when_the_server_is_killed(service_models_dir, tmp_path):
    url, proc = _launch(service_models_dir, tmp_path)
    try:
        wait_ready(url, proc)
        workers = [p for p in _children(proc.pid)
                   if b"spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes()]
        assert len(workers) >= 2, workers
        proc.send_signal(signal.SIGKILL)  # the server alone: no chance to stop its pool
        proc.wait(timeout=30)
        assert _left(workers) == [], "workers outlived the killed server"
    finally:
        kill(proc)


def test_serve_without_models_says_why(tmp_path):
    url, proc = _launch(tmp_path / "none", tmp_path, workers=1)
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120:
            try:
                r = httpx.get(f"{url}/readyz", timeout=2)
                break
            except httpx.HTTPError:
                time.sleep(0.3)
        assert r.status_code == 503
        assert r.json()["code"] == "no-models"
        assert str(tmp_path / "none") in r.json()["detail"]
    finally:
        kill(proc)
    assert "no models" in proc.stderr.read().decode()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_shutdown_is_clean(service_models_dir, tmp_path, sig):
    """SIGTERM / Ctrl-C after a request: a graceful stop, no leaked-semaphore warning, no
    worker left."""
    url, proc = _launch(service_models_dir, tmp_path)
    try:
        wait_ready(url, proc)
        r = httpx.post(f"{url}/v1/classify", files={"file": ("b.obj", mesh_bytes("obj"))},
                       timeout=120)
        assert r.status_code == 200
        workers = _children(proc.pid)
        proc.send_signal(sig)
        proc.wait(timeout=60)
        err = proc.stderr.read().decode()
    finally:
        kill(proc)
    assert "Application shutdown complete" in err
    assert "leaked" not in err and "Traceback" not in err, err[-3000:]
    assert _left(workers) == []
