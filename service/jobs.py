"""One request's work, as plain functions (no web framework): :func:`make_job` builds a
:class:`Job` (the only place one is built, with the one timeout rule), :func:`run_job` runs it
through the four stages, top to bottom::

    upload.parse_upload -> remeshing.remesh_seeds -> inference.model_features / run_model
        -> answers.classify | segment | embed

``run_job`` runs in a worker process (:mod:`service.pool`, :mod:`service.worker`), or inline
for the CLI, ``subdivnet evaluate`` and the benchmarks.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from remesh.errors import MeshError, RemeshFailedError
from remesh.manifest import Manifest

from . import answers
from .remeshing import REMESH_STAGES, answered_parts, preview_geometry
from .runs import is_soup, remesh_key, route, run_model_on
from .upload import UploadLimits, check_upload, parse_upload

if TYPE_CHECKING:  # pragma: no cover
    from .config import Settings
    from .registry import ModelEntry

__all__ = ["Job", "JobReport", "JobResult", "OFFLINE_REMESH_TIMEOUT_S",
           "RouteCandidate", "make_job", "run_job"]

log = logging.getLogger(__name__)

#: the remesher's budget where no request waits (evaluation, warm-up: a cold numba cache
#: compiles inside the first job); a served request gets ``Settings.remesh_timeout_s``
OFFLINE_REMESH_TIMEOUT_S = 120.0


@dataclass(frozen=True)
class RouteCandidate:
    """One segmentation model a routed job may answer with."""

    model: str
    onnx_path: str
    manifest: Manifest


@dataclass(frozen=True)
class Job:
    """One unit of worker work; build it with :func:`make_job`. ``task`` in {"classify",
    "segment", "embed"}."""

    task: str
    model: str
    onnx_path: str
    manifest: Manifest
    data: bytes
    file_type: str
    limits: UploadLimits
    remesh_timeout_s: float
    seeds: tuple[int, ...] = (0,)
    top_k: int = 5
    #: segment: "json" | "ply" | "glb"
    fmt: str = "json"
    probabilities: bool = False
    #: embed: which output holds the embedding
    embedding_output: str | None = None
    #: offline tools (calibration): the answer carries the raw logits (never over HTTP)
    raw: bool = False
    #: also return a preview mesh of at most this many faces (gallery adds; 0: none)
    preview_faces: int = 0
    #: segment without ``?model=``: the models the upload is routed between
    #: (``registry.ROUTING_RULE``); the job's own model is then the first of them
    candidates: tuple[RouteCandidate, ...] = ()
    #: routed without ``votes=`` (``seeds`` then routes on one remeshing): the chosen model
    #: answers with its own default votes (``Manifest.votes``), at most this many; 0: ``seeds``
    chosen_votes: int = 0


def make_job(entry: ModelEntry, task: str, data: bytes, file_type: str,
             settings: Settings | None = None, **options: Any) -> Job:
    """The job for ``data`` on model ``entry``, its upload checked (bytes, declared counts:
    ``upload.check_upload``) before any worker sees it.

    Limits and the remesher's budget come from ``settings`` (a served request:
    ``Settings.remesh_timeout_s``, below the pool's hard ``request_timeout_s``); without
    settings (offline tools) the default limits and :data:`OFFLINE_REMESH_TIMEOUT_S`.
    ``options``: ``seeds, top_k, fmt, probabilities, raw, preview_faces`` of :class:`Job`."""
    if settings is None:
        limits, timeout_s = UploadLimits(), OFFLINE_REMESH_TIMEOUT_S
    else:
        limits = UploadLimits.from_settings(settings)
        timeout_s = float(settings.remesh_timeout_s or settings.request_timeout_s)
    check_upload(data, file_type, limits)
    return Job(task=task, model=entry.name, onnx_path=str(entry.path), manifest=entry.manifest,
               data=data, file_type=file_type, limits=limits, remesh_timeout_s=timeout_s,
               embedding_output=entry.embedding_output, **options)


@dataclass(frozen=True)
class JobReport:
    """What was done to the upload (the ``report`` of every answer)."""

    input_faces: int
    input_vertices: int
    #: base size reached by each remeshing
    base_faces: list[int]
    #: repair / simplification steps of the first remeshing
    steps: list[str]
    #: share of the upload's surface area each remeshing represents
    area_kept: list[float]
    #: each remeshing's parts (faces in, area fraction, strategy, kept or dropped and why, ...)
    parts: list[list[dict[str, Any]]]
    #: watertight reconstruction used (first remeshing)
    reconstructed: bool
    seeds: list[int]
    #: test-time rotations per remeshing
    rotations: int
    #: share of the upload's area in faces that share edges (``remesh.cleaning.surface_share``):
    #: under ``MIN_SURFACE_SHARE`` it is a triangle soup, and every answer out of distribution
    surface_share: float = 1.0


@dataclass(frozen=True)
class JobResult:
    answer: answers.Answer
    report: JobReport
    #: seconds per stage: load, repair ... hierarchy, remesh (their sum), features, inference
    timings: dict[str, float] = field(default_factory=dict)
    #: a small remeshed mesh (``remeshing.preview_geometry``) when the job asked for one
    preview: bytes | None = None
    #: the model that answered (a routed job: the one the routing chose)
    model: str = ""
    #: a routed job: the rule, the chosen model and every candidate's score
    routing: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        """The response body: the answer's fields, ``timings`` and ``report`` (and ``routing``
        for a routed job)."""
        out = {**answers.as_dict(self.answer), "timings": self.timings,
               "report": asdict(self.report)}
        if self.routing is not None:
            out["routing"] = self.routing
        return out


def run_job(job: Job) -> JobResult:
    """Run one job end to end.

    Typed :class:`MeshError` subclasses pass through; any other failure on an input (a bug or a
    case the remesher does not handle) is logged with its traceback and answered as
    :class:`RemeshFailedError` (422), so no upload yields a 500 or kills the worker.
    """
    try:
        return _run_job(job)
    except MeshError:
        raise
    except Exception as e:  # noqa: BLE001 - the boundary of untrusted input
        log.exception("job %s on a %s upload failed", job.task, job.file_type)
        raise RemeshFailedError(
            f"this mesh could not be processed ({type(e).__name__}: {str(e)[:300]})"
        ) from None


def _run_job(job: Job) -> JobResult:
    timings: dict[str, float] = {}
    deadline = time.monotonic() + job.remesh_timeout_s
    t0 = time.perf_counter()
    vertices, faces = parse_upload(job.data, job.file_type, job.limits)
    timings["load"] = time.perf_counter() - t0

    remeshed: dict[str, Any] = {}
    routing = None
    model = job.model
    if job.candidates:
        run, model, routing = route(job, vertices, faces, timings, remeshed, deadline)
        votes = min(run.manifest.votes, job.chosen_votes)
        if votes > len(run.seeds):  # the chosen model's own default votes
            run = run_model_on(job, run.manifest, run.onnx_path, vertices, faces, timings,
                               remeshed, deadline, tuple(range(votes)))
    else:
        run = run_model_on(job, job.manifest, job.onnx_path, vertices, faces, timings,
                           remeshed, deadline)
    timings["remesh"] = sum(timings.get(s, 0.0) for s in REMESH_STAGES)
    m, summaries = run.manifest, run.summaries
    rotations = max(1, int(m.rotations))
    first = run.outputs.outputs[m.outputs[0].name]
    feats_out = run.outputs.outputs.get("features")
    model_dir = str(Path(run.onnx_path).parent)
    answer: answers.Answer
    if job.task == "classify":
        answer = answers.classify(m, first, job.top_k, rotations, raw=job.raw,
                                  features=feats_out, model_dir=model_dir)
    elif job.task == "segment":
        t3 = time.perf_counter()
        answer = run.segment(vertices, faces, job, job.fmt, job.probabilities)
        timings["export"] = time.perf_counter() - t3
    else:
        answer = answers.embed(run.outputs.outputs[job.embedding_output or m.outputs[0].name],
                               m, model_dir, features=feats_out, raw=job.raw)
    if is_soup(summaries) and answer.in_distribution:  # the networks never saw one
        answer = dataclasses.replace(answer, in_distribution=False)
    report = JobReport(
        input_faces=int(len(faces)),
        input_vertices=int(len(vertices)),
        base_faces=[s.base_faces for s in summaries],
        steps=list(summaries[0].steps) if summaries else [],
        area_kept=[round(s.area_kept, 6) for s in summaries],
        parts=[answered_parts(s) for s in summaries],
        reconstructed=bool(summaries and summaries[0].reconstructed),
        seeds=list(run.seeds),
        rotations=rotations,
        surface_share=float(summaries[0].surface_share) if summaries else 1.0,
    )
    first_remesh = remeshed[remesh_key(m)][run.seeds[0]][0]
    preview = (preview_geometry(first_remesh, job.preview_faces)
               if job.preview_faces else None)
    return JobResult(answer, report, timings, preview, model, routing)
