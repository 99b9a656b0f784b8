"""A pool of Ray actors running one per-mesh job each, with retries, timeouts and progress.

::

    driver (the CLI)                         Ray cluster
    ────────────────                         ───────────
    RayPool(address, workers, init, initargs)
        │  creates `workers` actors ───────▶ _Worker.__init__: init(*initargs) once
        │                                     (numba kernels, one onnxruntime session per model)
    pool.imap(fn, [(key, args), ...])
        │  one job in flight per actor ─────▶ _Worker.run(fn, args) -> fn(*args)
        ◀─ (key, result | TaskFailure) as each finishes (or in input order: ``ordered=True``)

Why actors, not plain tasks: a worker's set-up (compiled kernels, model sessions: 1-5 s) is
paid once per worker, not once per mesh, exactly as the local pool's initializer does
(:class:`batch.executor.LocalPool`). ``fn`` and ``init`` are importable module-level
functions (cloudpickle sends them by reference), so a Ray worker runs the very code the
local pool runs.

The rules (and :meth:`imap`, the retry rule, the failure rows) are
:class:`batch.base.Pool`'s, shared with the local pool; :func:`batch.executor.executor`
picks one. Failures: a job whose worker dies (killed, out of memory, a crash in native
code) or that runs past ``timeout_s`` (its actor is killed) is retried on a fresh actor,
``retries`` times (1 by default); when it fails again its row is a :class:`TaskFailure`
(``WorkerCrashedError`` or ``BatchTimeoutError``). An exception raised by ``fn`` itself is
deterministic: it becomes a ``TaskFailure`` at once, without a retry. Jobs of this project
return their own error rows and do not raise.

``ray`` is imported when a pool is made, never at module import.
"""

from __future__ import annotations

import logging
import os
import re
import time
import uuid
from collections import deque
from collections.abc import Callable, Hashable, Iterator
from typing import Any

from .base import BatchSetupError, Pool, PoolStats, TaskFailure

__all__ = ["RayPool", "TaskFailure", "BatchSetupError", "connect", "NAMESPACE"]

log = logging.getLogger(__name__)

#: Ray namespace of the pool's actors (named ``<pool name>-<run id>-<i>``)
NAMESPACE = "subdivnet"


class _Worker:
    """The actor body (wrapped by ``ray.remote`` in :meth:`RayPool._actor_class`)."""

    def __init__(self, init: Callable[..., Any] | None, initargs: tuple) -> None:
        if init is not None:
            init(*initargs)

    def ready(self) -> int:
        return os.getpid()

    def run(self, fn: Callable[..., Any], args: tuple) -> Any:
        return fn(*args)


def connect(address: str, workers: int | None = None, temp_dir: str | None = None) -> None:
    """Join the Ray cluster at ``address`` (``auto``: the one this machine runs, from ``ray
    start``; ``ray://host:10001`` or ``host:6379``), or start a private one here (``local``:
    ``workers`` CPUs, a small object store). Does nothing when Ray is already initialised in
    this process (a test's cluster, a notebook's)."""
    try:
        import ray
    except ModuleNotFoundError as e:  # pragma: no cover - depends on the install
        raise BatchSetupError(
            "--ray needs the `ray` package: pip install 'subdivnet[ray]'") from e
    if ray.is_initialized():
        return
    kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                          "namespace": NAMESPACE}
    try:
        if address == "local":
            ray.init(num_cpus=workers or os.cpu_count() or 1,
                     object_store_memory=200 * 1024**2, _temp_dir=temp_dir, **kw)
        else:
            kw.pop("include_dashboard")
            ray.init(address=address, **kw)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise BatchSetupError(f"cannot reach a Ray cluster at {address!r}: {e}") from e


class RayPool(Pool):
    """``workers`` Ray actors, each set up once by ``init(*initargs)``; see the module doc.

    ``address``: see :func:`connect`. ``workers``: actors, at most the cluster's CPUs /
    ``cpus_per_worker`` (Ray reserves that many CPUs per actor; 1: one actor per core, like the
    local pool). ``timeout_s``: the hard limit of one job on one worker (None: no limit)."""

    def __init__(self, address: str, workers: int, init: Callable[..., Any] | None = None,
                 initargs: tuple = (), *, timeout_s: float | None = None, retries: int = 1,
                 cpus_per_worker: float = 1.0, name: str = "batch") -> None:
        connect(address, workers)
        import ray

        self._ray = ray
        self.workers = _fit(max(1, int(workers)), cpus_per_worker, ray.cluster_resources())
        self.timeout_s = timeout_s
        self.retries = max(0, int(retries))
        self._init, self._initargs = init, initargs
        self._cls = ray.remote(num_cpus=cpus_per_worker, max_restarts=0,
                               max_task_retries=0)(_Worker)
        self._prefix = f"{name}-{uuid.uuid4().hex[:8]}"
        self._made = 0
        self.stats = PoolStats()
        self._actors = [self._new_actor() for _ in range(self.workers)]
        self._check_ready()

    # --- actors --------------------------------------------------------------------------
    def _new_actor(self) -> Any:
        self._made += 1
        return self._cls.options(name=f"{self._prefix}-{self._made}",
                                 namespace=NAMESPACE).remote(self._init, self._initargs)

    def _check_ready(self) -> None:
        """Every worker set up, or one clear error (a model path the workers cannot read, a
        package missing on the cluster)."""
        try:
            self.pids = self._ray.get([a.ready.remote() for a in self._actors])
        except self._ray.exceptions.RayError as e:
            self.close()
            raise BatchSetupError(f"a Ray worker could not be set up: {_last_line(e)}") from None

    def _replace(self, slot: int, starting: dict[Any, int]) -> None:
        """Kill the actor of ``slot`` and start another; it takes jobs once set up (its
        ``ready`` reference in ``starting`` resolves), so set-up time is no job's time."""
        self._ray.kill(self._actors[slot], no_restart=True)
        self.stats.replaced += 1
        self._actors[slot] = self._new_actor()
        starting[self._actors[slot].ready.remote()] = slot

    def close(self) -> None:
        for a in self._actors:
            self._ray.kill(a, no_restart=True)
        self._actors = []

    # --- jobs ----------------------------------------------------------------------------
    def _run(self, fn: Callable[..., Any], items: Iterator[tuple[int, tuple[Hashable, tuple]]]
             ) -> Iterator[tuple[int, Hashable, Any]]:
        ray = self._ray
        idle = list(range(len(self._actors)))
        # ref -> (actor slot, index, key, args, attempt, started)
        flight: dict[Any, tuple[int, int, Hashable, tuple, int, float]] = {}
        retry: deque[tuple[int, Hashable, tuple, int]] = deque()
        starting: dict[Any, int] = {}  # ready ref of a replacement actor -> its slot
        exhausted = False
        while True:
            while idle and (retry or not exhausted):
                job = self._next_job(retry, items)
                if job is None:
                    exhausted = True
                    break
                index, key, args, attempt = job
                slot = idle.pop()
                ref = self._actors[slot].run.remote(fn, args)
                flight[ref] = (slot, index, key, args, attempt, time.monotonic())
            if not flight and not (starting and (retry or not exhausted)):
                return
            ready, _ = ray.wait([*flight, *starting], num_returns=1,
                                timeout=self._wait_s(flight))
            for ref in ready:
                if ref in starting:
                    idle.append(self._started(ref, starting))
                    continue
                slot, index, key, args, attempt, started = flight.pop(ref)
                try:
                    out = ray.get(ref)
                except ray.exceptions.RayTaskError as e:  # the job raised: deterministic
                    cause = _cause(e)
                    out = TaskFailure(type(cause).__name__, str(cause), attempt)
                    idle.append(slot)
                except ray.exceptions.RayError as e:  # the worker died under it
                    self.stats.crashed += 1
                    log.warning("worker died on %s (attempt %d): %s", key, attempt,
                                _last_line(e))
                    self._replace(slot, starting)
                    out = self._again(retry, index, key, args, attempt, "WorkerCrashedError",
                                      "the worker process died while running this job")
                    if out is None:
                        continue
                else:
                    self.stats.job_seconds += time.monotonic() - started
                    idle.append(slot)
                self.stats.done += 1
                self.stats.failed += isinstance(out, TaskFailure)
                yield index, key, out
            yield from self._expire(flight, starting, retry)

    def _started(self, ref: Any, starting: dict[Any, int]) -> int:
        slot = starting.pop(ref)
        try:
            self._ray.get(ref)
        except self._ray.exceptions.RayError as e:
            raise BatchSetupError(f"a replacement Ray worker could not be set up: "
                                  f"{_last_line(e)}") from None
        return slot

    def _wait_s(self, flight: dict) -> float:
        if self.timeout_s is None or not flight:
            return 1.0
        first = min(started for *_, started in flight.values())
        return max(0.01, min(1.0, first + self.timeout_s - time.monotonic()))

    def _expire(self, flight: dict, starting: dict[Any, int], retry: deque
                ) -> Iterator[tuple[int, Hashable, Any]]:
        """Kill the actor of every job past its time; retry the job or fail it."""
        if self.timeout_s is None:
            return
        now = time.monotonic()
        for ref in [r for r, v in flight.items() if now - v[5] > self.timeout_s]:
            slot, index, key, args, attempt, _ = flight.pop(ref)
            self.stats.timed_out += 1
            log.warning("%s ran past %.1f s (attempt %d): worker killed", key, self.timeout_s,
                        attempt)
            self._replace(slot, starting)
            out = self._again(retry, index, key, args, attempt, "BatchTimeoutError",
                              f"the job ran past its {self.timeout_s:g} s limit")
            if out is not None:
                self.stats.done += 1
                self.stats.failed += 1
                yield index, key, out

def _fit(workers: int, cpus_per_worker: float, resources: dict[str, float]) -> int:
    """At most as many actors as the cluster has CPUs for (more would wait forever)."""
    room = int(resources.get("CPU", 0) // cpus_per_worker) if cpus_per_worker > 0 else workers
    if 0 < room < workers:
        log.warning("%d workers asked, the cluster has CPUs for %d: using %d", workers, room,
                    room)
        return room
    return workers


def _last_line(e: BaseException) -> str:
    """The final line of a Ray error's text (the worker's own exception), colours removed."""
    lines = [ln.strip() for ln in re.sub(r"\x1b\[[0-9;]*m", "", str(e)).splitlines()]
    return next((ln for ln in reversed(lines) if ln), type(e).__name__)


def _cause(e: BaseException) -> BaseException:
    """The job's own exception inside a Ray error (or the error itself)."""
    cause = getattr(e, "cause", None)
    return cause if isinstance(cause, BaseException) else e
