"""One executor for every batch run: a local process pool or a Ray actor pool behind one
``imap``, with the same typed failure rows, retries, time limits and progress bar.

::

    with executor(ray=None, workers=2, init=warmup, timeout_s=150.0, name="remesh") as pool:
        for key, out in pool.imap(remesh_one, ((key, args), ...), progress="remesh"):
            ...  # out: fn(*args), or a TaskFailure

``ray=None`` runs on this machine: a pebble ``ProcessPool`` (the library the service's request
pool uses, ``service/pool.py``), each worker set up once by ``init(*initargs)``; a job past
``timeout_s`` costs only its own worker (pebble kills it and starts another), a worker that
dies under a job (out of memory, a crash in native code) is replaced the same way, and either
job is tried again ``retries`` times before its row is a :class:`TaskFailure`
(``BatchTimeoutError`` / ``WorkerCrashedError``). An exception raised by ``fn`` itself is
deterministic: a ``TaskFailure`` at once, no retry. ``ray=ADDRESS`` runs the very same
functions on Ray actors (:class:`batch.ray_runner.RayPool`, which follows the same rules).
Jobs of this project return their own error rows for bad inputs and do not raise.

The per-item functions live in their stage modules (``remesh.cli.remesh_one``,
``evaluation.predict.predict_sample``, ``service.gallery.fill.embed_shape``); this module
imports none of them.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable, Hashable, Iterator
from typing import Any

from .base import BatchSetupError, Pool, PoolStats, TaskFailure

__all__ = ["executor", "LocalPool", "TaskFailure", "PoolStats", "BatchSetupError",
           "hard_limit_s", "remesh_budget_s", "REMESH_SHARE"]

log = logging.getLogger(__name__)

#: the share of the time a request has left that its remesher may use: the rest is kept for
#: the network and the answer, so a slow remesh is a clean 504 before the hard limit
REMESH_SHARE = 0.8


def remesh_budget_s(time_left_s: float) -> float:
    """The remesher's budget out of ``time_left_s`` (:data:`REMESH_SHARE`): the one rule for
    a served request (``service.config``'s default, ``service.runtime``'s job after queueing)."""
    return REMESH_SHARE * float(time_left_s)


def hard_limit_s(remesh_timeout_s: float, remeshings: int = 1) -> float:
    """A batch job's hard limit on a worker: ``remeshings`` remeshes, each of which stops
    itself after ``remesh_timeout_s`` between stages, given twice that, plus 30 s for loading
    and answering. What passes it does not return at all (a hang in native code): its worker
    is killed. The one formula of ``remesh``, ``evaluate`` and ``gallery add``, local or Ray."""
    return max(1, int(remeshings)) * 2.0 * float(remesh_timeout_s) + 30.0


# --- the local backend ---------------------------------------------------------------------
_INIT_ERROR: str | None = None  # in a local worker: why its init failed, if it did


def _init_worker(init: Callable[..., Any] | None, initargs: tuple) -> None:
    """A local worker's initializer: ``init(*initargs)``, its failure kept (pebble would
    start failed workers again forever) so the first job says it (:func:`_call`)."""
    global _INIT_ERROR
    if init is None:
        return
    try:
        init(*initargs)
    except Exception as e:  # noqa: BLE001 - reported by the first job, not swallowed
        _INIT_ERROR = f"{type(e).__name__}: {e}"


class _SetupFailed(Exception):
    """Raised by a job in a local worker whose ``init`` failed."""


def _call(fn: Callable[..., Any], args: tuple) -> Any:
    if _INIT_ERROR is not None:
        raise _SetupFailed(_INIT_ERROR)
    return fn(*args)


class LocalPool(Pool):
    """``workers`` processes of this machine (pebble ``ProcessPool``), each set up once by
    ``init(*initargs)``; see the module doc. ``start_method``: ``fork`` / ``spawn`` /
    ``forkserver`` (None: the platform's)."""

    def __init__(self, workers: int, init: Callable[..., Any] | None = None,
                 initargs: tuple = (), *, timeout_s: float | None = None, retries: int = 1,
                 start_method: str | None = None, name: str = "batch") -> None:
        from multiprocessing import get_context

        from pebble import ProcessPool

        self.workers = max(1, int(workers))
        self.timeout_s = timeout_s
        self.retries = max(0, int(retries))
        self.name = name
        self.stats = PoolStats()
        self._pool = ProcessPool(max_workers=self.workers, initializer=_init_worker,
                                 initargs=(init, initargs),
                                 context=get_context(start_method))

    def close(self) -> None:
        import gc

        self._pool.stop()
        self._pool.join()
        gc.collect()  # its channel locks go now (no "leaked semaphore" at exit)

    def _run(self, fn: Callable[..., Any], items: Iterator[tuple[int, tuple[Hashable, tuple]]]
             ) -> Iterator[tuple[int, Hashable, Any]]:  # fmt: skip
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures import TimeoutError as FutureTimeout

        from pebble import ProcessExpired

        flight: dict[Any, tuple[int, Hashable, tuple, int, float]] = {}
        retry: deque[tuple[int, Hashable, tuple, int]] = deque()
        exhausted = False
        while True:
            # at most two jobs per worker in flight: bounded memory, and pebble's timeout
            # runs from when a worker picks a job up, so a queued job loses no time
            while len(flight) < 2 * self.workers and (retry or not exhausted):
                job = self._next_job(retry, items)
                if job is None:
                    exhausted = True
                    break
                index, key, args, attempt = job
                fut = self._pool.schedule(_call, args=(fn, args), timeout=self.timeout_s)
                flight[fut] = (index, key, args, attempt, time.monotonic())
            if not flight:
                return
            finished, _ = wait(flight, return_when=FIRST_COMPLETED)
            for fut in finished:
                index, key, args, attempt, started = flight.pop(fut)
                try:
                    out = fut.result()
                except FutureTimeout:
                    self.stats.timed_out += 1
                    self.stats.replaced += 1
                    log.warning("%s ran past %.1f s (attempt %d): its worker was replaced",
                                key, self.timeout_s, attempt)
                    out = self._again(retry, index, key, args, attempt, "BatchTimeoutError",
                                      f"the job ran past its {self.timeout_s:g} s limit")
                except ProcessExpired as e:
                    self.stats.crashed += 1
                    self.stats.replaced += 1
                    log.warning("worker died on %s (attempt %d): %s", key, attempt, e)
                    out = self._again(retry, index, key, args, attempt, "WorkerCrashedError",
                                      "the worker process died while running this job")
                except _SetupFailed as e:
                    raise BatchSetupError(f"a {self.name} worker could not be set up: {e}"
                                          ) from None
                except Exception as e:  # the job raised: deterministic, no retry
                    out = TaskFailure(type(e).__name__, str(e), attempt)
                else:
                    self.stats.job_seconds += time.monotonic() - started
                if out is None:  # queued again
                    continue
                self.stats.done += 1
                self.stats.failed += isinstance(out, TaskFailure)
                yield index, key, out


def executor(ray: str | None = None, workers: int = 1, init: Callable[..., Any] | None = None,
             initargs: tuple = (), *, timeout_s: float | None = None, retries: int = 1,
             start_method: str | None = None, name: str = "batch") -> Pool:
    """The pool for a batch run: local processes (``ray=None``) or Ray actors at the address
    ``ray`` (``auto`` | ``local`` | ``ray://host:10001``); both give :meth:`Pool.imap`.
    ``timeout_s``: one job's hard limit on one worker (None: none; :func:`hard_limit_s`)."""
    if ray is None:
        return LocalPool(workers, init, initargs, timeout_s=timeout_s, retries=retries,
                         start_method=start_method, name=name)
    from .ray_runner import RayPool

    return RayPool(ray, workers, init, initargs, timeout_s=timeout_s, retries=retries,
                   name=name)
