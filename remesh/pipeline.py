"""The remeshing pipeline: uploaded mesh -> :class:`MeshHierarchy` with Loop subdivision sequence
connectivity, plus a report of what was done and how long each stage took.

    bytes -> load -> repair -> simplify -> decimate (bijective map) -> subdivide + map back
          -> hierarchy (neighbour / ring indices, input_to_remeshed)

Plain functions, no web framework: the service runs them in worker processes, the CLI in a batch
pool, the benchmarks directly.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from .config import RemeshConfig
from .errors import RemeshTimeoutError, TooManyFacesError
from .hierarchy import MeshHierarchy, build_hierarchy
from .io import load
from .maps import decimate
from .repair import repair
from .simplify import simplify
from .subdivide import remesh_surface

__all__ = ["RemeshResult", "remesh_mesh", "remesh_bytes", "warmup", "STAGES"]

log = logging.getLogger(__name__)

#: stage names, in order, as they appear in ``report["timings"]``
STAGES = ("load", "repair", "simplify", "decimate", "subdivide", "hierarchy")

T = TypeVar("T")


@dataclass(frozen=True)
class RemeshResult:
    hierarchy: MeshHierarchy
    #: ``steps`` (repair steps), ``timings`` (seconds per stage), ``requested_base_faces``,
    #: ``base_faces``, ``base_grew``, ``input_faces``, ``working_faces``, ``simplify_method``,
    #: ``flipped_faces``, ``seed``, ``depth``
    report: dict[str, Any] = field(default_factory=dict)


class _Clock:
    """Times stages and enforces the overall deadline between stages."""

    def __init__(self, timeout_s: float) -> None:
        self.start = time.monotonic()
        self.deadline = self.start + timeout_s
        self.timeout_s = timeout_s
        self.timings: dict[str, float] = {}

    def run(self, stage: str, fn: Callable[[], T]) -> T:
        t0 = time.monotonic()
        out = fn()
        t1 = time.monotonic()
        self.timings[stage] = self.timings.get(stage, 0.0) + (t1 - t0)
        if t1 > self.deadline:
            raise RemeshTimeoutError(
                f"remeshing exceeded its {self.timeout_s:.1f} s budget (during {stage})"
            )
        return out


def remesh_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    config: RemeshConfig | None = None,
    *,
    _clock: _Clock | None = None,
) -> RemeshResult:
    """Remesh ``vertices [V,3], faces [F_in,3]`` (as uploaded) to subdivision sequence connectivity.

    The hierarchy's ``input_to_remeshed [F_in]`` refers to the faces given here, in their order, so
    per-face predictions can be returned on the uploaded mesh.
    """
    config = config or RemeshConfig()
    clock = _clock or _Clock(config.timeout_s)
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) > config.max_input_faces:
        raise TooManyFacesError(
            f"mesh has {len(faces)} faces, the limit is {config.max_input_faces}"
        )

    rep = clock.run("repair", lambda: repair(vertices, faces, config))
    simp = clock.run(
        "simplify",
        lambda: simplify(rep.vertices, rep.faces, config.work_faces, seed=config.seed),
    )
    max_faces = int(config.base_faces * config.max_base_growth)
    param = clock.run(
        "decimate",
        lambda: decimate(
            simp.vertices,
            simp.faces,
            config.base_faces,
            seed=config.seed,
            max_faces=max_faces,
            deadline=clock.deadline,
        ),
    )
    surf_report: dict[str, Any] = {}
    out_vertices, level_faces = clock.run(
        "subdivide", lambda: remesh_surface(param, config.depth, report=surf_report)
    )
    flipped = int(surf_report.get("flipped", 0))
    hierarchy = clock.run(
        "hierarchy",
        lambda: build_hierarchy(out_vertices, level_faces, vertices, faces),
    )
    base = int(hierarchy.base_faces)
    report = {
        "steps": list(rep.steps),
        "reconstructed": bool(rep.reconstructed),
        "input_faces": int(len(faces)),
        "repaired_faces": int(len(rep.faces)),
        "working_faces": int(len(simp.faces)),
        "simplify_method": simp.method,
        "requested_base_faces": int(config.base_faces),
        "base_faces": base,
        "base_grew": base > config.base_faces,
        "faces": int(len(level_faces[-1])),
        "depth": int(config.depth),
        "seed": int(config.seed),
        "flipped_faces": flipped,
        "timings": dict(clock.timings),
    }
    if report["base_grew"]:
        report["steps"].append(
            f"base size grew from {config.base_faces} to {base} faces (genus or geometry)"
        )
    return RemeshResult(hierarchy=hierarchy, report=report)


def remesh_bytes(data: bytes, file_type: str, config: RemeshConfig | None = None) -> RemeshResult:
    """Load ``data`` as ``file_type`` and remesh it; the load time is part of the report."""
    config = config or RemeshConfig()
    clock = _Clock(config.timeout_s)
    vertices, faces = clock.run("load", lambda: load(data, file_type))
    return remesh_mesh(vertices, faces, config, _clock=clock)


def warmup() -> None:
    """Compile (or load from the numba cache) every JIT kernel of the pipeline: the decimator,
    the chart walk and the closest-face search. Call once per process before timing matters."""
    from . import closest, maps

    maps.warmup()
    closest.warmup()
