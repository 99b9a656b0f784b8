"""One model's run on one upload, and the routing between part models: the middle of
:func:`service.jobs.run_job`. A job's models share what they can (``remeshed``): the remeshing
per setting and seed, and its features per setting, seeds, rotations and frame."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from remesh.manifest import Manifest

from . import answers
from .inference import model_features, run_model
from .remeshing import remesh_seeds

#: a :class:`service.jobs.Job` (not imported: jobs imports this module)
Job = Any

__all__ = ["ModelRun", "is_soup", "remesh_key", "route", "run_model_on"]


def remesh_key(m: Manifest) -> str:
    """Models whose remeshings are the same (settings, base, depth) share them in one job."""
    import json

    return json.dumps({"remesh": {k: v for k, v in m.remesh.items() if k != "seeds"},
                       "base": m.base_faces, "range": [m.base_faces_min, m.base_faces_max],
                       "depth": m.depth}, sort_keys=True, default=str)


@dataclass
class ModelRun:
    """One model's outputs on one upload (the inputs of its answer)."""

    manifest: Manifest
    onnx_path: str
    outputs: Any
    per_input: list[Any]
    summaries: list[Any]
    #: the remeshings' seeds (one answer voted over them)
    seeds: tuple[int, ...] = (0,)

    def segment(self, vertices: Any, faces: Any, job: Job, fmt: str = "json",
                probabilities: bool = False) -> answers.SegmentAnswer:
        m = self.manifest
        return answers.segment(m, self.outputs.outputs[m.outputs[0].name],
                               self.outputs.padded_base, self.per_input, vertices, faces,
                               probabilities, fmt, raw=job.raw,
                               features=self.outputs.outputs.get("features"),
                               model_dir=str(Path(self.onnx_path).parent))

    def ood_ratio(self) -> float | None:
        """The segment answer's ``ood_ratio``, without making the answer."""
        return answers.segment_ood_ratio(self.manifest, self.outputs.outputs.get("features"),
                                         self.per_input, self.outputs.padded_base,
                                         str(Path(self.onnx_path).parent))


def run_model_on(job: Job, m: Manifest, onnx_path: str, vertices: Any, faces: Any,
                 timings: dict[str, float], remeshed: dict[str, Any], deadline: float,
                 seeds: tuple[int, ...] | None = None) -> ModelRun:
    """Remesh and run one model on the remeshings of ``seeds`` (default: the job's). What the
    job's models share is computed once (``remeshed`` keeps it): the remeshing per setting and
    seed, and its features per setting, seeds, rotations and frame (the COSEG models, routed
    together, share both)."""
    from remesh.errors import RemeshTimeoutError

    seeds = tuple(job.seeds if seeds is None else seeds)
    have = remeshed.setdefault(remesh_key(m), {})  # seed -> (hierarchy, summary)
    todo = tuple(s for s in seeds if s not in have)
    if todo:
        left = deadline - time.monotonic()
        if left <= 0:
            raise RemeshTimeoutError(f"remeshing exceeded its {job.remesh_timeout_s:.1f} s "
                                     f"budget (before the remeshing for {m.name or 'a model'})")
        made, summaries = remesh_seeds(vertices, faces, m, todo, left, job.limits.max_faces)
        have.update(zip(todo, zip(made, summaries, strict=True), strict=True))
        for s in summaries:
            for k, v in s.timings.items():
                timings[k] = timings.get(k, 0.0) + v
    hierarchies = [have[s][0] for s in seeds]
    summaries = [have[s][1] for s in seeds]
    t1 = time.perf_counter()
    rotations = max(1, int(m.rotations))
    fkey = ("features", remesh_key(m), seeds, rotations, m.frame)
    if fkey not in remeshed:
        remeshed[fkey] = model_features(hierarchies, rotations, m.frame)
    per_input, feats = remeshed[fkey]
    timings["features"] = timings.get("features", 0.0) + time.perf_counter() - t1
    t2 = time.perf_counter()
    out = run_model(onnx_path, m, per_input, feats, rotations)
    timings["inference"] = timings.get("inference", 0.0) + time.perf_counter() - t2
    return ModelRun(m, onnx_path, out, per_input, summaries, seeds)


def route(job: Job, vertices: Any, faces: Any, timings: dict[str, float],
          remeshed: dict[str, Any], deadline: float) -> tuple[ModelRun, str, dict[str, Any]]:
    """Every candidate's out-of-distribution ratio; the lowest answers
    (``registry.ROUTING_RULE``), or :class:`remesh.errors.NoPartModelError` when no candidate
    takes the upload as its own."""
    from remesh.errors import NoPartModelError

    from .registry import ROUTING_RULE

    scored = []
    for c in job.candidates:
        run = run_model_on(job, c.manifest, c.onnx_path, vertices, faces, timings, remeshed,
                           deadline)
        if is_soup(run.summaries):  # the upload's, not a model's: no candidate is scored
            table = [{"model": k.model, "ood_ratio": None, "in_distribution": False}
                     for k in job.candidates]
            raise NoPartModelError(
                "no part model fits this upload: it is not a surface, its triangles share "
                "(almost) no edges (a triangle soup; report: surface_share); ask for a model "
                "with ?model= to have its parts anyway",
                routing={"rule": ROUTING_RULE, "chosen": None, "candidates": table})
        ratio = run.ood_ratio()  # only the chosen one's answer is made
        scored.append((float("inf") if ratio is None else ratio, c.model, run))
    scored.sort(key=lambda t: t[0])
    table = [{"model": name, "ood_ratio": round(r, 4) if r < float("inf") else None,
              "in_distribution": bool(r <= 1.0)} for r, name, _ in scored]
    best_ratio, best, run = scored[0]
    routing = {"rule": ROUTING_RULE, "chosen": best if best_ratio <= 1.0 else None,
               "candidates": table}
    if best_ratio > 1.0:
        raise NoPartModelError(
            f"no part model fits this kind of shape: the nearest is {best} (its "
            f"out-of-distribution score is {best_ratio:.2f}x its threshold); ask for a model "
            f"with ?model= to have its parts anyway", routing=routing)
    return run, best, routing


def is_soup(summaries: list[Any]) -> bool:
    """The upload is a triangle soup (``remesh.cleaning.MIN_SURFACE_SHARE``)."""
    from remesh.cleaning import MIN_SURFACE_SHARE

    return bool(summaries) and float(summaries[0].surface_share) < MIN_SURFACE_SHARE
