"""``subdivnet evaluate ... --ray ADDRESS``: the local pool's job (one shape, every seed:
``predict``, :func:`evaluation.evaluate._predict`) on Ray actors set up by
``service.worker.init_worker``
(one onnxruntime session per worker). The figures are computed by the driver from the same
rows as a local run, so they are identical. The data folder is one every Ray node sees.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from batch.ray_runner import RayPool, TaskFailure

__all__ = ["predict_on_ray"]


def predict_on_ray(predict: Callable[..., dict], entry: Any, samples: list, votes: int,
                   turn: str, workers: int, address: str, progress: bool = True,
                   candidates: tuple = ()) -> Iterator[dict]:
    """Yield one ``_predict`` row per sample as each finishes (``{"id", "error"}`` for a shape
    that crashed or hung its worker twice)."""
    from service.jobs import OFFLINE_REMESH_TIMEOUT_S
    from service.worker import init_worker

    timeout_s = votes * (OFFLINE_REMESH_TIMEOUT_S + 30.0)
    with RayPool(address, workers, init=init_worker,
                 initargs=(1, {entry.name: str(entry.path)}, True), timeout_s=timeout_s,
                 name="evaluate") as pool:
        jobs = ((s.id, (entry, s, votes, turn, candidates)) for s in samples)
        for sid, row in pool.imap(predict, jobs, progress=f"evaluate {entry.name}"
                                  if progress else None, total=len(samples)):
            if isinstance(row, TaskFailure):
                row = {"id": sid, "error": f"{row.type}: {row.message}"}
            yield row
