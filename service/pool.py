"""The worker pool: CPU-bound jobs off the event loop, with admission control and a hard timeout.

* Admission: at most ``capacity = workers + max_queue`` jobs are admitted at once; one more is
  refused at once with :class:`OverloadedError` (503 + Retry-After), so nothing piles up.
* Deadline: ``timeout_s`` counts from admission, queue wait included: a job that gets no worker
  within it answers 503 without running; a running job not done by it is answered with
  :class:`RequestTimeoutError` (504); its pool is killed (SIGKILL to every worker) and replaced
  by a fresh one. Other jobs that were running on the killed pool are resubmitted once to the
  new one.
* A worker that dies (segfault, OOM kill) breaks its pool: the pool is replaced and the jobs on it
  are retried once; a job that breaks the pool twice is refused (:class:`WorkerCrashedError`).

Workers are started with the ``spawn`` (or ``forkserver``) context; each runs
:func:`service.worker.init_worker` (numba warm-up, one onnxruntime session per model).
``on_restart(reason)`` is told why a pool was replaced: ``"timeout"`` or ``"crash"``.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing as mp
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from .errors import OverloadedError, RequestTimeoutError, WorkerCrashedError
from .worker import init_worker, warm_worker

__all__ = ["WorkerPool"]

log = logging.getLogger(__name__)
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


class WorkerPool:
    """A replaceable ``ProcessPoolExecutor`` with admission control and per-job hard timeouts."""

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
        self._executor: ProcessPoolExecutor | None = None
        self._generation = 0
        self.in_flight = 0
        self.running = 0
        self._slots: asyncio.Semaphore | None = None
        self.restarts = 0
        self.ready = False
        #: called with "timeout" or "crash" after each replacement
        self.on_restart: Callable[[str], None] | None = None

    # --- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        """Create the executor (workers start on the first jobs, or by :meth:`warm`).

        Spawned workers inherit the environment: BLAS / OpenMP pools are pinned to ``threads``
        there (unless set already), so ``workers`` processes do not oversubscribe the cores.
        """
        for var in _THREAD_VARS:
            os.environ.setdefault(var, str(self._threads))
        self._executor = ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=self._ctx,
            initializer=init_worker,
            initargs=(self._threads, self._models, self._warm, self._warm_jobs),
        )
        self._generation += 1

    async def warm(self) -> None:
        """Start every worker now (one warm-up job each) and mark the pool ready.

        No time limit: a cold numba cache can take minutes to compile on a busy machine, and
        ``/readyz`` says 503 meanwhile. If warming fails, the first job that succeeds marks the
        pool ready instead.
        """
        self.ready = False
        ex = self._require()
        t0 = time.monotonic()
        futs = [
            asyncio.wrap_future(ex.submit(warm_worker, self._models)) for _ in range(self.workers)
        ]
        results = await asyncio.gather(*futs, return_exceptions=True)
        errors = [r for r in results if isinstance(r, BaseException)]
        if errors:
            log.error("worker warm-up failed: %r", errors[0])
            return
        log.info("%d workers warm in %.1f s (pids %s)", len(set(results)),
                 time.monotonic() - t0, sorted(set(results)))
        self.ready = True

    def close(self) -> None:
        """Stop the workers now (SIGKILL: a job still running is abandoned) and wait for the
        executor to release its queues and locks, so nothing is left to the resource tracker
        (no "leaked semaphore" warnings at exit)."""
        ex, self._executor = self._executor, None
        if ex is not None:
            self._kill(ex)
            ex.shutdown(wait=True, cancel_futures=True)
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
        own = False
        for attempt in (0, 1):
            ex = self._require()
            gen = self._generation
            try:
                fut = ex.submit(fn, *args)
            except (BrokenProcessPool, RuntimeError):
                self._replace(gen, "crash", "broken pool on submit")
                continue
            try:
                result = await asyncio.wait_for(asyncio.wrap_future(fut), timeout=timeout_s)
                self.ready = True
                return result
            except TimeoutError:
                self._replace(gen, "timeout", f"a job ran past {timeout_s:.1f} s")
                raise RequestTimeoutError(
                    f"the request took longer than {timeout_s:.1f} s; its worker was stopped"
                ) from None
            except BrokenProcessPool:
                own = gen == self._generation  # False: another job's timeout killed the pool
                self._replace(gen, "crash", "a worker died")
                if attempt == 1:
                    break
        if own:
            raise WorkerCrashedError("a worker process died while handling this input")
        raise OverloadedError("the worker pool was restarted while this request waited",
                              self.retry_after_s)

    def _require(self) -> ProcessPoolExecutor:
        if self._executor is None:
            self.start()
        assert self._executor is not None
        return self._executor

    @staticmethod
    def _kill(ex: ProcessPoolExecutor) -> None:
        for p in list(getattr(ex, "_processes", {}).values()):
            try:
                p.kill()
            except Exception:  # already gone
                pass

    def _replace(self, generation: int, reason: str, why: str) -> None:
        """Kill the pool of ``generation`` (if still current) and start a fresh one;
        ``reason`` ("timeout" | "crash") goes to ``on_restart``, ``why`` to the log."""
        if generation != self._generation or self._executor is None:
            return
        log.warning("replacing the worker pool: %s", why)
        old = self._executor
        self._kill(old)
        old.shutdown(wait=False, cancel_futures=True)
        self.restarts += 1
        self.start()
        if self.on_restart is not None:
            self.on_restart(reason)
        if self._warm:
            try:
                asyncio.get_running_loop().create_task(self._rewarm())
            except RuntimeError:
                pass

    async def _rewarm(self) -> None:
        try:
            await self.warm()
        except Exception:  # the next job retries
            log.warning("re-warming the replaced pool failed", exc_info=True)
