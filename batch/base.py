"""What both backends of the one executor (:mod:`batch.executor`) share: the typed failure row
(:class:`TaskFailure`), the counters (:class:`PoolStats`), the set-up error
(:class:`BatchSetupError`) and :class:`Pool` (``imap`` with its progress bar and input order,
the retry rule). The local pool is :class:`batch.executor.LocalPool`, the Ray one
:class:`batch.ray_runner.RayPool`."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Hashable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

__all__ = ["BatchSetupError", "TaskFailure", "PoolStats", "Pool"]


class BatchSetupError(RuntimeError):
    """The cluster cannot be reached, or a worker cannot be set up (its ``init`` failed)."""


@dataclass(frozen=True)
class TaskFailure:
    """The typed error row of a job that failed: ``type`` is ``WorkerCrashedError`` (the
    worker died on it on every attempt), ``BatchTimeoutError`` (it ran past the time limit on
    every attempt) or the name of the exception the job raised."""

    type: str
    message: str
    attempts: int

    def row(self) -> dict[str, str]:
        """``{"type", "message"}``: the ``error`` of a report row."""
        return {"type": self.type, "message": self.message}


@dataclass
class PoolStats:
    done: int = 0
    failed: int = 0
    #: jobs started again after their worker died or they timed out
    retried: int = 0
    crashed: int = 0
    timed_out: int = 0
    #: workers made to replace dead or killed ones
    replaced: int = 0
    #: wall seconds of imap calls, and the sum of finished jobs' dispatch-to-result seconds
    seconds: float = 0.0
    job_seconds: float = 0.0


class Pool:
    """What both backends share: :meth:`imap` (progress bar, input order on request), the
    retry rule (:meth:`_again`) and :class:`PoolStats`. A backend implements ``_run``,
    yielding ``(index, key, result | TaskFailure)`` as jobs finish, and ``close``."""

    workers: int
    retries: int
    timeout_s: float | None
    stats: PoolStats

    def imap(self, fn: Callable[..., Any], items: Iterable[tuple[Hashable, tuple]], *,
             ordered: bool = False, progress: str | None = None, total: int | None = None
             ) -> Iterator[tuple[Hashable, Any]]:
        """Run ``fn(*args)`` for every ``(key, args)`` of ``items`` (consumed lazily: a few
        jobs per worker in flight); yield ``(key, result or TaskFailure)`` as each job
        finishes, or in input order with ``ordered``. ``progress``: a progress-bar label."""
        from tqdm import tqdm

        bar = tqdm(total=total, desc=progress, unit="mesh", disable=progress is None)
        done: dict[int, tuple[Hashable, Any]] = {}
        next_out = 0
        t0 = time.monotonic()
        try:
            for index, key, out in self._run(fn, enumerate(items)):
                bar.update(1)
                bar.set_postfix(failed=self.stats.failed, retried=self.stats.retried)
                if not ordered:
                    yield key, out
                    continue
                done[index] = (key, out)
                while next_out in done:
                    yield done.pop(next_out)
                    next_out += 1
        finally:
            bar.close()
            self.stats.seconds += time.monotonic() - t0

    def _run(self, fn: Callable[..., Any], items: Iterator[tuple[int, tuple[Hashable, tuple]]]
             ) -> Iterator[tuple[int, Hashable, Any]]:  # fmt: skip
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Pool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @staticmethod
    def _next_job(retry: deque[tuple[int, Hashable, tuple, int]],
                  items: Iterator[tuple[int, tuple[Hashable, tuple]]]
                  ) -> tuple[int, Hashable, tuple, int] | None:  # fmt: skip
        """The next job to start, ``(index, key, args, attempt)``: a job queued again first,
        else the next of ``items`` (attempt 1); None when both are spent."""
        if retry:
            return retry.popleft()
        nxt = next(items, None)
        if nxt is None:
            return None
        index, (key, args) = nxt
        return index, key, args, 1

    def _again(self, retry: deque[tuple[int, Hashable, tuple, int]], index: int, key: Hashable,
               args: tuple, attempt: int, kind: str, message: str) -> TaskFailure | None:
        """Queue the job again while it has retries left; else its :class:`TaskFailure`."""
        if attempt <= self.retries:
            self.stats.retried += 1
            retry.append((index, key, args, attempt + 1))
            return None
        return TaskFailure(kind, f"{message} ({attempt} attempts)", attempt)
