"""A real ``subdivnet serve`` process for tests: start on a free port, wait until ready, kill
(SIGKILL to the server, then to its process group)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

__all__ = ["ROOT", "free_port", "start", "wait_ready", "kill"]

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(env: dict, port: int, stderr: int | None = subprocess.PIPE,
          extra: tuple[str, ...] = ()) -> subprocess.Popen:
    """``subdivnet serve`` on ``port`` (and ``extra`` flags) in its own session."""
    return subprocess.Popen(
        [sys.executable, "-m", "subdivnet.cli", "serve", "--port", str(port), *extra], env=env,
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=stderr, start_new_session=True,
    )


def wait_ready(url: str, proc: subprocess.Popen, timeout: float = 180) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if proc.poll() is not None:
            err = proc.stderr.read().decode()[-2000:] if proc.stderr else ""
            raise AssertionError(f"server exited: {err}")
        try:
            if httpx.get(f"{url}/readyz", timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.3)
    raise AssertionError("server not ready")


def kill(proc: subprocess.Popen) -> None:
    """SIGKILL the server, then its process group (its worker processes)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
