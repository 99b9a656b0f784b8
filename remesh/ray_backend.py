"""``subdivnet remesh --ray ADDRESS``: the local pool's job (:func:`remesh.cli.remesh_one`) on
Ray actors (:class:`batch.ray_runner.RayPool`), one (input, seed) per job.

:func:`remesh.cli.remesh_dataset` keeps everything else as it is for the local pool: which
work is done (resume), the progress bar, ``report.json``. Inputs may be URIs
(:mod:`batch.uris`): a worker copies the file to a temporary folder, remeshes it, and writes
its outputs under ``out``. ``out`` is a folder every Ray node sees (the driver's disk for
``--ray local``; a shared mount on a cluster).
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from pathlib import Path

from batch.ray_runner import RayPool, TaskFailure
from batch.uris import is_uri, local_copy, put_file

from .cli import _out_stem, remesh_one
from .config import RemeshConfig

__all__ = ["remesh_uri", "remesh_on_ray", "hard_timeout_s"]


def hard_timeout_s(config: RemeshConfig) -> float:
    """A job's hard limit on a worker: the remesher stops itself after ``config.timeout_s``
    between stages; this catches what does not return at all (a hang in native code)."""
    return 2.0 * config.timeout_s + 30.0


def remesh_uri(path: str, seed: int, config: RemeshConfig, out: str, save_mesh: bool) -> dict:
    """:func:`remesh_one` for an input that may be a URI (copied here first)."""
    if not is_uri(path):
        return remesh_one(path, seed, config, out, save_mesh)
    with local_copy(path) as local, tempfile.TemporaryDirectory(prefix="subdivnet-") as tmp:
        entry = remesh_one(local, seed, config, tmp, save_mesh)
        entry["input"] = path
        stem = _out_stem(Path(local), seed)
        for f in sorted(Path(tmp).glob(f"{stem}.*")):
            put_file(str(f), str(Path(out) / f.name))
    return entry


def remesh_on_ray(todo: list[tuple[str, int]], config: RemeshConfig, out: str, save_mesh: bool,
                  address: str, workers: int) -> Iterator[tuple[tuple[str, int], dict]]:
    """Yield ``((input, seed), report entry)`` as each job finishes; a job that crashed or hung
    its worker twice gets an error entry (``WorkerCrashedError`` / ``BatchTimeoutError``)."""
    from .pipeline import warmup

    with RayPool(address, workers, init=warmup, timeout_s=hard_timeout_s(config),
                 name="remesh") as pool:
        jobs = (((p, s), (p, s, config, out, save_mesh)) for p, s in todo)
        for key, entry in pool.imap(remesh_uri, jobs):
            if isinstance(entry, TaskFailure):
                entry = {"input": key[0], "seed": key[1], "status": "error",
                         "error": {"type": entry.type, "message": entry.message},
                         "seconds": None, "base_faces": None, "faces": None, "steps": []}
            yield key, entry
