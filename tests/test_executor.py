"""``batch.executor``: the local backend of the one executor keeps the rules the Ray pool
keeps (tests/test_ray_batch.py): a hung job costs only its own worker and is tried again, a
crash is retried then a typed ``WorkerCrashedError`` row, a job that raises is a row at once,
a worker whose set-up fails stops the run with one clear error, and ``ordered`` keeps the
input order."""

from __future__ import annotations

import os
import time

import pytest

from batch.executor import BatchSetupError, TaskFailure, executor, hard_limit_s, remesh_budget_s


def _job(x: int) -> tuple[int, int]:
    if x == 13:
        raise ValueError("thirteen is refused")
    if x == 7:
        time.sleep(60)  # a hang
    if x == 9:
        os._exit(3)  # a crash in native code
    time.sleep(0.05 * (x % 3))
    return x * x, os.getpid()


def _bad_init() -> None:
    raise RuntimeError("the model file is missing")


def test_a_hung_or_crashed_job_costs_only_its_worker_and_becomes_a_typed_row() -> None:
    items = [(x, (x,)) for x in range(16)]
    t0 = time.monotonic()
    with executor(None, workers=2, timeout_s=2.0, name="t") as pool:
        rows = dict(pool.imap(_job, items))
        stats = pool.stats
    assert time.monotonic() - t0 < 30  # the 60 s hang was cut at its 2 s limit, twice
    assert set(rows) == set(range(16))
    for x, out in rows.items():
        if x in (7, 9, 13):
            assert isinstance(out, TaskFailure), x
        else:
            assert out[0] == x * x
    assert rows[7].type == "BatchTimeoutError" and rows[7].attempts == 2
    assert rows[9].type == "WorkerCrashedError" and rows[9].attempts == 2
    assert rows[13] == TaskFailure("ValueError", "thirteen is refused", 1)  # no retry
    assert stats.timed_out == 2 and stats.crashed == 2 and stats.retried == 2
    assert stats.replaced == 4 and stats.done == 16 and stats.failed == 3
    assert rows[7].row() == {"type": "BatchTimeoutError", "message": rows[7].message}


def test_ordered_yields_in_input_order() -> None:
    items = [(f"k{x}", (x,)) for x in (5, 4, 3, 2, 1, 0)]
    with executor(None, workers=2) as pool:
        keys = [k for k, _ in pool.imap(_job, items, ordered=True)]
    assert keys == [k for k, _ in items]


def test_a_worker_that_cannot_be_set_up_stops_the_run_with_one_error() -> None:
    with executor(None, workers=1, init=_bad_init, name="setup") as pool:
        with pytest.raises(BatchSetupError, match="the model file is missing"):
            list(pool.imap(_job, [(1, (1,))]))


def test_one_rule_for_the_hard_limit_and_the_remesh_budget() -> None:
    assert hard_limit_s(60.0) == 150.0 and hard_limit_s(60.0, remeshings=4) == 510.0
    assert remesh_budget_s(30.0) == pytest.approx(24.0)
