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
from dataclasses import asdict, dataclass, field
from typing import Any, TypeVar

import numpy as np

from .config import RemeshConfig
from .errors import (
    BaseSizeUnreachableError,
    RemeshTimeoutError,
    TooManyFacesError,
)
from .fold_retry import by_input_folds, fold_retry
from .hierarchy import MeshHierarchy, build_hierarchy
from .io import load
from .maps import TINY_EDGE, SelfParameterization, decimate
from .parts import KEEP_AREA, MIN_PART_FACES, part_budget, union
from .repair import RepairResult, repair
from .simplify import simplify
from .subdivide import remesh_surface
from .topology import compact

__all__ = ["RemeshReport", "RemeshResult", "remesh_mesh", "remesh_repaired", "remesh_bytes",
           "warmup", "STAGES"]

log = logging.getLogger(__name__)

#: stage names, in order, as they appear in ``RemeshReport.timings``
STAGES = ("load", "repair", "simplify", "decimate", "subdivide", "hierarchy")

T = TypeVar("T")

#: seed offset between consecutive parts of one mesh (part 0 uses the seed itself)
PART_SEED_STRIDE = 1_000_003
@dataclass(frozen=True)
class RemeshReport:
    """What one remeshing did: the one typed report that ``subdivnet remesh`` writes
    (``report.json``, :meth:`as_dict`) and the service answers from (``service.jobs``)."""

    #: repair, part and fold-retry steps, in order, in words
    steps: list[str]
    #: a watertight reconstruction was used
    reconstructed: bool
    #: faces uploaded, after repair, and simplified to (the kept parts' sum)
    input_faces: int
    repaired_faces: int
    working_faces: int
    #: how the parts were simplified (``fast-simplification``, ...; joined by ``+``)
    simplify_method: str
    #: base size ``F_0`` asked for and reached (larger for many parts, genus or folds)
    requested_base_faces: int
    base_faces: int
    base_grew: bool
    #: faces of the finest level, the subdivision depth and the seed
    faces: int
    depth: int
    seed: int
    #: finest-level faces folded over their neighbours (``remesh_surface``'s check)
    flipped_faces: int
    #: ``RemeshConfig.fold_retry``'s attempts and which was kept; None when it did not run
    fold_retry: dict[str, Any] | None
    #: kept parts, their share of the area, and one row per part (kept first, then dropped)
    n_parts: int
    area_kept: float
    parts: list[dict[str, Any]]
    #: seconds per stage (:data:`STAGES`; ``load`` and ``repair`` when this run did them)
    timings: dict[str, float] = field(default_factory=dict)
    #: the upload's :func:`remesh.cleaning.surface_share` (under ``MIN_SURFACE_SHARE``: a
    #: triangle soup, out of distribution for every model)
    surface_share: float = 1.0

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class RemeshResult:
    hierarchy: MeshHierarchy
    report: RemeshReport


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
    return remesh_repaired(rep, vertices, faces, config, _clock=clock)


def remesh_repaired(
    rep: RepairResult,
    vertices: np.ndarray,
    faces: np.ndarray,
    config: RemeshConfig | None = None,
    *,
    _clock: _Clock | None = None,
) -> RemeshResult:
    """:func:`remesh_mesh` after its repair: ``rep = repair(vertices, faces, config)`` done once
    and reused for several seeds (only simplify / decimate / subdivide depend on the seed).
    ``vertices, faces`` are the uploaded mesh (``input_to_remeshed`` refers to them); the report's
    ``timings`` hold no ``repair`` entry unless ``_clock`` timed it."""
    config = config or RemeshConfig()
    clock = _clock or _Clock(config.timeout_s)
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    att = _attempt(rep, config, clock)
    retry_steps: list[str] = []
    retry: dict[str, Any] | None = None
    if config.fold_retry:
        att, retry, retry_steps = fold_retry(rep, config, clock, att, _attempt)
    param, rows, surf_report = att.decimated, att.rows, att.surface_report
    out_vertices, level_faces = att.vertices, att.level_faces
    done = [r for r in rows if r["kept"]]
    spent = [r for r in rows if not r["kept"]]
    rep_steps_extra = [
        f"dropped {len(spent)} more small parts "
        f"({100 * sum(r['area_fraction'] for r in spent):.2f}% of the area): the base "
        f"budget was spent on larger parts"
    ] if spent else []  # fmt: skip
    flipped = int(surf_report.get("flipped", 0))
    hierarchy = clock.run(
        "hierarchy",
        lambda: build_hierarchy(
            out_vertices, level_faces, vertices, faces,
            input_group=rep.input_group, remeshed_group=param.base_group,
        ),  # fmt: skip
    )
    base = int(hierarchy.base_faces)
    steps = list(rep.steps) + rep_steps_extra + retry_steps
    if base > config.base_faces:
        steps.append(
            f"base size grew from {config.base_faces} to {base} faces "
            f"({_grew_why(done, retry is not None and retry['kept'] == 'retry')})"
        )
    report = RemeshReport(
        steps=steps, reconstructed=bool(rep.reconstructed), input_faces=int(len(faces)),
        repaired_faces=int(len(rep.faces)),
        working_faces=int(sum(r["working_faces"] for r in done)),
        simplify_method=_joined(r["simplify_method"] for r in done),
        requested_base_faces=int(config.base_faces), base_faces=base,
        base_grew=base > config.base_faces, faces=int(len(level_faces[-1])),
        depth=int(config.depth), seed=int(config.seed), flipped_faces=flipped,
        fold_retry=retry, n_parts=len(done),
        area_kept=round(float(sum(r["area_fraction"] for r in done)), 6),
        parts=rows + [p.as_dict() for p in rep.parts if not p.kept],
        timings=dict(clock.timings), surface_share=round(float(rep.surface_share), 6),
    )  # fmt: skip
    return RemeshResult(hierarchy=hierarchy, report=report)


@dataclass(frozen=True)
class _Decimated:
    """The parts' joined bijective map and the group of each base face."""

    param: SelfParameterization
    base_group: np.ndarray


@dataclass(frozen=True)
class _Attempt:
    """One remesh of the repaired mesh: decimated parts, their report rows, the subdivided
    surface and its fold report (``remesh_surface``)."""

    decimated: _Decimated
    rows: list[dict[str, Any]]
    vertices: np.ndarray
    level_faces: list[np.ndarray]
    surface_report: dict[str, Any]

    @property
    def base_faces(self) -> int:
        return int(len(self.level_faces[0]))

    @property
    def fold_share(self) -> float:
        """Share of the output faces left folded (the remesher's own check)."""
        return self.surface_report.get("flipped", 0) / max(1, len(self.level_faces[-1]))


def _attempt(rep: RepairResult, config: RemeshConfig, clock: _Clock,
             check_folds: bool = False) -> _Attempt:
    param, rows = _decimate_parts(rep, config, clock, check_folds=check_folds)
    report: dict[str, Any] = {}
    vertices, levels = clock.run(
        "subdivide", lambda: remesh_surface(param.param, config.depth, report=report)
    )
    return _Attempt(param, rows, vertices, levels, report)


def _decimate_parts(
    rep: RepairResult, config: RemeshConfig, clock: _Clock, check_folds: bool = False
) -> tuple[_Decimated, list[dict[str, Any]]]:
    """Simplify and decimate every kept part on its own (the base budget shared by area, see
    :func:`remesh.parts.part_budget`) and join their maps. Part ``k`` uses seed
    ``seed + k * PART_SEED_STRIDE``, so a one-part mesh remeshes exactly as before."""
    kept = rep.kept_parts
    order = np.argsort(rep.face_part, kind="stable")
    bounds = np.searchsorted(rep.face_part[order], np.arange(len(kept) + 1))
    meshes = [compact(rep.vertices, rep.faces[order[bounds[k] : bounds[k + 1]]])
              for k in range(len(kept))]  # fmt: skip
    area = np.array([p.area_fraction for p in kept])
    # the budget (base and working faces) is shared by area or by detail (faces), whichever
    # gives a part more: a small but detailed part (a bed's slatted headboard) keeps its shape
    n_faces = np.array([len(pf) for _, pf in meshes], dtype=np.float64)
    share = np.maximum(area / area.sum(), n_faces / n_faces.sum())
    targets = part_budget(share, np.array([p.genus for p in kept]), config.base_faces)
    work = np.maximum(np.round(config.work_faces * share).astype(np.int64), 8 * targets)
    params, rows, kept_groups = [], [], []
    budget = int(config.base_faces * config.part_budget_growth)
    tiny = TINY_EDGE if config.tiny_edge_chart else 0.0
    total = 0
    for k, ((pv, pf), info) in enumerate(zip(meshes, kept, strict=True)):
        if info.area_fraction < KEEP_AREA and total >= budget:
            rows.append({**info.as_dict(), "kept": False, "strategy": "dropped",
                         "reason": f"under {100 * KEEP_AREA:g}% of the area; the base budget "
                         f"({budget} faces) is spent on larger parts"})  # fmt: skip
            continue
        seed = config.seed + k * PART_SEED_STRIDE
        t = int(targets[k])
        w = max(int(work[k]), t) if len(kept) > 1 else config.work_faces
        simp = clock.run("simplify", lambda pv=pv, pf=pf, w=w, seed=seed: simplify(
            pv, pf, w, seed=seed, check_folds=check_folds,
            fold_free=check_folds and by_input_folds(config, rep)))  # fmt: skip
        cap = int(t * config.max_base_growth) if len(kept) == 1 else max(
            int(t * config.max_base_growth), t + 8 + 16 * info.genus)  # fmt: skip
        try:
            param = _decimate_part(simp, t, seed, cap, clock, tiny)
        except BaseSizeUnreachableError:
            if len(kept) > 1:  # one small part of many stalled: the whole budget counts
                param = _decimate_part(simp, t, seed, 4 * cap, clock, tiny)
            elif rep.reconstructed:  # a whole shape rebuilt as one surface (foliage: high
                # genus) may take the budget of the parts it replaced
                whole = int(config.base_faces * config.part_budget_growth)
                param = _decimate_part(simp, t, seed, max(cap, whole), clock, tiny)
            else:
                raise
        params.append(param)
        kept_groups.append(info.group)
        total += param.n_base_faces
        rows.append({
            **info.as_dict(), "working_faces": int(len(simp.faces)),
            "simplify_method": simp.method, "requested_base_faces": t,
            "base_faces": int(param.n_base_faces),
        })  # fmt: skip
    joined, base_part = union(params)
    groups = np.array(kept_groups, dtype=np.int64)
    return _Decimated(joined, groups[base_part]), rows


def _decimate_part(simp: Any, target: int, seed: int, cap: int, clock: _Clock,
                   tiny_edge: float) -> Any:  # fmt: skip
    def run() -> SelfParameterization:
        return decimate(simp.vertices, simp.faces, target, seed=seed, max_faces=cap,
                        deadline=clock.deadline, tiny_edge=tiny_edge)  # fmt: skip

    return clock.run("decimate", run)


def _joined(methods: Any) -> str:
    """One method name, or the distinct names joined by '+' (parts simplified differently)."""
    seen = list(dict.fromkeys(methods))
    return "+".join(seen) if seen else "none"


def _grew_why(rows: list[dict[str, Any]], folds: bool = False) -> str:
    if folds:
        return "remeshed at a larger base size: too many folded faces"
    if len(rows) > 1:
        return f"{len(rows)} parts, at least {MIN_PART_FACES} faces each, genus or geometry"
    return "genus or geometry"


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
