"""A worker process's set-up: onnxruntime threads, numba kernels, one session per model and a
small real job per model, so a worker's first request is not its slowest.

:func:`init_worker` is the ``ProcessPoolExecutor`` initializer of :mod:`service.pool` and of the
offline tools (``subdivnet gallery add``, ``subdivnet evaluate``).
"""

from __future__ import annotations

import logging
import os
from typing import TYPE_CHECKING

from .inference import session, set_threads
from .jobs import Job, make_job, run_job

if TYPE_CHECKING:  # pragma: no cover
    from .registry import ModelEntry

__all__ = ["init_worker", "exit_with_parent", "warm_worker", "warm_jobs"]

log = logging.getLogger(__name__)


#: how often a worker checks that the process that started it is still alive
PARENT_POLL_S = 0.5


def init_worker(threads: int = 1, models: dict[str, str] | None = None, warm: bool = True,
                jobs: tuple[Job, ...] = ()) -> None:
    """Worker initializer: exit with the parent (:func:`exit_with_parent`), thread count, then
    (``warm``) :func:`warm_worker`."""
    exit_with_parent()
    set_threads(threads)
    if warm:
        warm_worker(models or {}, jobs)


def exit_with_parent(poll_s: float = PARENT_POLL_S) -> None:
    """Exit this process when its parent dies (a ``kill -9`` of the server gives no chance to
    stop the pool: its workers are re-parented and would live on with the models loaded). A
    daemon thread compares ``os.getppid()`` with the parent at start-up."""
    import threading
    import time

    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(0)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def warm_worker(models: dict[str, str], jobs: tuple[Job, ...] = ()) -> int:
    """Compile / load the numba kernels, open a session per model (``{name: onnx path}``) and
    run ``jobs`` (failures are logged, never raised); returns the worker's pid."""
    from remesh.pipeline import warmup

    warmup()
    for path in models.values():
        session(path)
    for job in jobs:
        try:
            run_job(job)
        except Exception as e:  # noqa: BLE001 - warm-up must not stop a worker
            log.warning("warm-up job %s/%s failed: %s", job.task, job.model, e)
    return os.getpid()


def warm_jobs(entries: list[ModelEntry]) -> tuple[Job, ...]:
    """One small real job per model: a 1,280-face icosphere through the full pipeline
    (compiles every numba kernel on the path)."""
    import trimesh

    data = trimesh.creation.icosphere(subdivisions=3).export(file_type="obj").encode()
    return tuple(make_job(e, e.task, data, "obj") for e in entries)
