"""Jobs for the Ray pool's tests, importable by Ray workers (module-level functions)."""

from __future__ import annotations

import os
import time
from pathlib import Path


def square(x: int) -> int:
    return x * x


def _first_time(marker: str) -> bool:
    """True for the first caller across processes (creates the marker file)."""
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return False
    os.close(fd)
    return True


def crash_once(marker: str, x: int) -> int:
    """Kills its own worker process the first time, answers the second."""
    if _first_time(marker):
        os._exit(1)
    return x


def hang_once(marker: str, x: int, seconds: float) -> int:
    if _first_time(marker):
        time.sleep(seconds)
    return x


def always_crash() -> None:
    os._exit(1)


def always_hang() -> None:
    time.sleep(600)


def raise_value() -> None:
    raise ValueError("this job raises")


def fail_init(path: str) -> None:
    """A worker initializer that cannot find its model."""
    Path(path).read_bytes()


def call(fn, args: tuple):
    """Run ``fn(*args)``: one pool run mixing several jobs."""
    return fn(*args)
