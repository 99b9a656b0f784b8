"""The worker pool: CPU-bound jobs off the event loop, with admission control and a hard timeout.

* Admission: at most ``capacity = workers + max_queue`` jobs are admitted at once; one more is
  refused at once with :class:`OverloadedError` (503 + Retry-After), so nothing piles up.
* Deadline: ``timeout_s`` counts from admission, queue wait included: a job that gets no worker
  within it answers 503 without running; a running job not done by it is answered with
  :class:`RequestTimeoutError` (504) and **its own worker** is killed and replaced (pebble's
  ``ProcessPool`` stops one task's process on its timeout); jobs running beside it keep their
  workers and their deadlines.
* A worker that dies (segfault, OOM kill) is replaced; the job it ran is retried once, and a
  job that kills its worker twice is refused (:class:`WorkerCrashedError`).

Workers are started with the ``spawn`` (or ``forkserver``) context; each runs
:func:`service.worker.init_worker` (numba warm-up, one onnxruntime session per model), a
replacement too. ``on_restart(reason)`` is told why a worker was replaced: ``"timeout"`` or
``"crash"``.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import multiprocessing as mp
import os
import time
from collections.abc import Callable
from typing import Any

from pebble import ProcessExpired, ProcessPool

from .errors import OverloadedError, RequestTimeoutError, WorkerCrashedError
from .worker import init_worker, warm_worker

__all__ = ["WorkerPool"]

log = logging.getLogger(__name__)
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
#: how much longer than a job's own limit the event loop waits before it cancels the job (the
#: worker's timer, started when the job reaches its worker, is the one that normally fires)
_GRACE_S = 0.5


class WorkerPool:
    """A pebble ``ProcessPool`` with admission control and per-job hard timeouts."""

    def __init__(
        self,
        workers: int,
        max_queue: int,
        timeout_s: float,
        *,
        models: dict[str, str] | None = None,
        threads: int = 1,
        start_method: str = "spawn",
        retry_after_s: int = 2,
        warm: bool = True,
        warm_jobs: tuple = (),
    ) -> None:
        self.workers = workers
        self.capacity = workers + max_queue
        self.timeout_s = timeout_s
        self.retry_after_s = retry_after_s
        self._models = dict(models or {})
        self._threads = threads
        self._warm = warm
        self._warm_jobs = tuple(warm_jobs)
        self._ctx = mp.get_context(start_method)
        self._executor: ProcessPool | None = None
        self.in_flight = 0
        self.running = 0
        self._slots: asyncio.Semaphore | None = None
        self.restarts = 0
        self.ready = False
        #: called with "timeout" or "crash" for each worker replaced
        self.on_restart: Callable[[str], None] | None = None

    # --- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        """Create the executor (workers start on the first jobs, or by :meth:`warm`).

        Spawned workers inherit the environment: BLAS / OpenMP pools are pinned to ``threads``
        there (unless set already), so ``workers`` processes do not oversubscribe the cores.
        """
        for var in _THREAD_VARS:
            os.environ.setdefault(var, str(self._threads))
        self._executor = ProcessPool(
            max_workers=self.workers,
            context=self._ctx,
            initializer=init_worker,
            initargs=(self._threads, self._models, self._warm, self._warm_jobs),
        )

    async def warm(self) -> None:
        """Start every worker now (one warm-up job each) and mark the pool ready.

        No time limit: a cold numba cache can take minutes to compile on a busy machine, and
        ``/readyz`` says 503 meanwhile. If warming fails, the first job that succeeds marks the
        pool ready instead.
        """
        self.ready = False
        ex = self._require()
        t0 = time.monotonic()
        futs = [asyncio.wrap_future(ex.schedule(warm_worker, (self._models,)))
                for _ in range(self.workers)]
        results = await asyncio.gather(*futs, return_exceptions=True)
        errors = [r for r in results if isinstance(r, BaseException)]
        if errors:
            log.error("worker warm-up failed: %r", errors[0])
            return
        # every worker warms itself in its initializer (init_worker); the warm-up jobs only wait
        # for that, and two of them may land on the same worker: the count is the pool's size
        log.info("%d workers warm in %.1f s (warm-up answered by pids %s)", self.workers,
                 time.monotonic() - t0, sorted(set(results)))
        self.ready = True

    def close(self) -> None:
        """Stop the workers now (a job still running is abandoned) and wait for the pool to
        release its queues and locks, so nothing is left to the resource tracker (no "leaked
        semaphore" warnings at exit)."""
        ex, self._executor = self._executor, None
        if ex is not None:
            ex.stop()
            ex.join()
            del ex
            gc.collect()  # the pool's channel locks go now, before the resource tracker looks
        self.ready = False

    # --- jobs ---------------------------------------------------------------------------------
    @property
    def queue_depth(self) -> int:
        """Admitted jobs waiting for a worker."""
        return max(0, self.in_flight - self.running)

    def admit(self) -> None:
        """Raise :class:`OverloadedError` when ``capacity`` jobs are already admitted."""
        if self.in_flight >= self.capacity:
            raise OverloadedError(
                f"all {self.workers} workers are busy and {self.capacity - self.workers} "
                "requests are queued; retry later",
                self.retry_after_s,
            )

    async def run(self, fn: Callable[..., Any], *args: Any, timeout_s: float | None = None,
                  fit: Callable[[float], tuple] | None = None) -> Any:
        """Run ``fn(*args)`` in a worker; admission, deadline and crash handling as above.

        The request's deadline (``timeout_s``, default the pool's) starts at admission: a job
        still waiting for one of ``workers`` slots when it passes is answered 503 without
        running, and a running job is stopped (504) at it, so no request outlives its limit
        however long the queue. ``fit(seconds_left)``, when given, returns the arguments for
        the time that is left (e.g. a smaller remesh budget).
        """
        self.admit()
        self.in_flight += 1
        limit = timeout_s or self.timeout_s
        deadline = time.monotonic() + limit
        if self._slots is None:
            self._slots = asyncio.Semaphore(self.workers)
        try:
            try:
                await asyncio.wait_for(self._slots.acquire(), timeout=limit)
            except TimeoutError:
                raise OverloadedError(
                    f"waited {limit:.1f} s for a worker (the request limit); retry later",
                    self.retry_after_s) from None
            self.running += 1
            try:
                left = deadline - time.monotonic()
                if left <= 0.0:
                    raise OverloadedError("the request limit passed while it waited for a "
                                          "worker; retry later", self.retry_after_s)
                return await self._run(fn, fit(left) if fit else args, left)
            finally:
                self.running -= 1
                self._slots.release()
        finally:
            self.in_flight -= 1

    async def _run(self, fn: Callable[..., Any], args: tuple, timeout_s: float) -> Any:
        for attempt in (0, 1):
            ex = self._require()
            t0 = time.monotonic()
            fut = ex.schedule(fn, args, timeout=timeout_s)  # the worker's own timer
            try:
                result = await asyncio.wait_for(asyncio.wrap_future(fut),
                                                timeout=timeout_s + _GRACE_S)
                self.ready = True
                return result
            except asyncio.CancelledError:  # the request went away: its job goes with it
                fut.cancel()
                raise
            except TimeoutError:  # the worker's timer or, failing that, the loop's
                fut.cancel()  # a job still running: pebble stops its worker
                self._replaced("timeout", f"a job ran past {timeout_s:.1f} s")
                raise RequestTimeoutError(
                    f"the request took longer than {timeout_s:.1f} s; its worker was stopped"
                ) from None
            except ProcessExpired as e:
                self._replaced("crash", f"a worker died ({e})")
                timeout_s -= time.monotonic() - t0  # the retry has what is left of the limit
                if attempt == 1 or timeout_s <= 0:
                    break
        raise WorkerCrashedError("a worker process died while handling this input")

    def _require(self) -> ProcessPool:
        if self._executor is None or not self._executor.active:
            self.start()
        assert self._executor is not None
        return self._executor

    def _replaced(self, reason: str, why: str) -> None:
        """Count one worker replaced (pebble starts its successor, which warms itself in
        :func:`service.worker.init_worker`); ``reason`` goes to ``on_restart``."""
        log.warning("replacing one worker: %s", why)
        self.restarts += 1
        if self.on_restart is not None:
            self.on_restart(reason)
