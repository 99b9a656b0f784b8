"""The service as a real process: never imports torch; a crash loses no acknowledged write."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
from service_fixtures import mesh_bytes

ROOT = Path(__file__).resolve().parent.parent


def test_service_never_imports_torch(service_models_dir, tmp_path):
    code = f"""
import sys, asyncio
sys.path.insert(0, {str(ROOT / 'tests')!r})
from service.app import create_app
from service.config import Settings
import service.cli, service.gallery.qdrant, service.pool, service.routers
from service.registry import ModelRegistry
from service.jobs import make_job, run_job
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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(env: dict, port: int) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "subdivnet.cli", "serve", "--port", str(port)], env=env, cwd=ROOT,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True,
    )


def _wait_ready(url: str, proc: subprocess.Popen, timeout: float = 180) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if proc.poll() is not None:
            raise AssertionError(f"server exited: {proc.stderr.read().decode()[-2000:]}")
        try:
            if httpx.get(f"{url}/readyz", timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.3)
    raise AssertionError("server not ready")


def _kill(proc: subprocess.Popen) -> None:
    """SIGKILL the server, then its process group (its worker processes)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


@pytest.mark.timeout(600)
def test_crash_keeps_acknowledged_writes(service_models_dir, tmp_path):
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    env = dict(os.environ, SUBDIVNET_MODELS_DIR=str(service_models_dir),
               SUBDIVNET_GALLERY_DIR=str(tmp_path / "gallery"), SUBDIVNET_WORKERS="1",
               SUBDIVNET_API_KEY="k", SUBDIVNET_MAX_QUEUE="8")
    head = {"X-API-Key": "k"}
    proc = _start(env, port)
    acked: list[str] = []
    try:
        _wait_ready(url, proc)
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
        _kill(proc)  # writes are in flight right now
        stop.set()
        for t in threads:
            t.join(timeout=60)
        assert len(acked) >= 8
    finally:
        _kill(proc)

    proc = _start(env, port)
    try:
        _wait_ready(url, proc)
        info = httpx.get(f"{url}/v1/galleries/g").json()
        assert info["count"] >= len(acked)
        for sid in acked:
            r = httpx.get(f"{url}/v1/galleries/g/shapes/{sid}")
            assert r.status_code == 200, sid
            w, i = sid[1:].split("-")
            assert r.json()["metadata"] == {"w": int(w), "i": int(i)}
    finally:
        _kill(proc)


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
                        str(_free_port())], env=env, cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode != 0
    assert "ONNX inputs" in r.stderr and "tiny_segment" in r.stderr
