"""The fold-retry policy of the remesher (``RemeshConfig.fold_retry`` and
``input_fold_retry``): when a remesh comes out with too many folded faces, remesh again at a
larger base size and keep the least folded attempt (``docs/remeshing.md``). The attempts
themselves are :mod:`remesh.pipeline`'s; this module decides when to retry, at which bases,
and which attempt stands.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from typing import Any

import numpy as np

from .config import RemeshConfig
from .errors import RemeshFailedError, RemeshTimeoutError
from .hierarchy import map_faces_to_surface
from .quality import face_normals
from .repair import RepairResult

__all__ = ["fold_retry", "by_input_folds", "input_fold_share", "FOLD_RETRY_SHARE",
           "INPUT_FOLD_SHARE", "FOLD_RETRY_GROWTHS", "RETRY_TIME_MARGIN",
           "INPUT_FOLD_STRATEGIES"]

log = logging.getLogger(__name__)

#: ``RemeshConfig.fold_retry``: remesh again at twice the base size when more than this share
#: of the output faces is folded. Measured on 42 psb meshes (every 6th, base 96, depth 3):
#: 12 of them retry, and the meshes over 1% flipped faces against the input go from 6 to 2
#: (``docs/remeshing.md``)
FOLD_RETRY_SHARE = 0.005
#: ``RemeshConfig.input_fold_retry``: retry while more than this share of the output faces on
#: closed parts is folded against the repaired input (the psb bar: at most 1% flipped faces)
INPUT_FOLD_SHARE = 0.01
#: base sizes the fold retry tries, as multiples of the requested one; without
#: ``input_fold_retry`` only the first. Measured on all 252 psb meshes at base 96
#: (``docs/remeshing.md``): 7 over 1% flipped faces with the first retry alone, 2 with up to
#: 8x, none with 16x (258 Bird, thin feathers, needs base 1,536)
FOLD_RETRY_GROWTHS = (2, 4, 8, 16)
#: a further fold-retry attempt starts only with this many times the previous one's duration
#: left before the deadline (``RemeshConfig.timeout_s``): the attempts so far stand, where a
#: larger base could time the whole remesh out
RETRY_TIME_MARGIN = 3.0
#: part strategies whose remesh is compared with the repaired input for folds: real closed
#: surfaces (a doubled open sheet has no outside, a reconstruction is not the input's surface)
INPUT_FOLD_STRATEGIES = ("closed", "holes filled")


def fold_retry(
    rep: RepairResult, config: RemeshConfig, clock: Any, att: Any, attempt: Any
) -> tuple[Any, dict[str, Any] | None, list[str]]:
    """``RemeshConfig.fold_retry``: when the remesh has too many folded faces (own check over
    :data:`FOLD_RETRY_SHARE`, or with ``input_fold_retry`` against the repaired input on closed
    parts over :data:`INPUT_FOLD_SHARE`), remesh at twice the base (refusing folded
    simplifications); with ``input_fold_retry`` (one kept part: :func:`by_input_folds`) go on to the
    next base of :data:`FOLD_RETRY_GROWTHS` while the folds against the input stay over theirs.
    Keeps the attempt whose larger fold share is lowest. ``att``: the first attempt,
    ``attempt(rep, config, clock, check_folds=True)`` makes another (``remesh.pipeline``'s).
    Returns ``(kept, report row or None, steps)``."""
    by_input = by_input_folds(config, rep)
    growths = FOLD_RETRY_GROWTHS if by_input else FOLD_RETRY_GROWTHS[:1]

    def folds(a: Any) -> tuple[float, float]:  # (own, against the input)
        return a.fold_share, input_fold_share(rep, a) if by_input else 0.0

    def too_many(f: tuple[float, float]) -> bool:
        return f[0] > FOLD_RETRY_SHARE or f[1] > INPUT_FOLD_SHARE

    first_f = folds(att)
    if not too_many(first_f):
        return att, None, []
    tried: list[tuple[int, Any, tuple[float, float]]] = []
    last_s = 0.0
    for g in growths:
        grown = g * config.base_faces
        if any(a is not None and a.base_faces >= grown for _, a, _ in tried):
            continue  # an attempt already stalled above this base: it would come out the same
        left = clock.deadline - time.monotonic()
        if tried and left < RETRY_TIME_MARGIN * last_s:  # a larger base takes longer still;
            log.info("fold retry: %.1f s left, no attempt at base %d", left, grown)
            break  # the remesh would time out where the attempts so far stand
        t0 = time.monotonic()
        try:
            nxt = attempt(rep, dataclasses.replace(
                config, base_faces=grown, work_faces=max(config.work_faces, grown)),
                clock, check_folds=True)  # fmt: skip
        except (RemeshFailedError, RemeshTimeoutError) as e:
            log.info("fold retry at base %d failed: %s", grown, e)
            tried.append((grown, None, (np.nan, np.nan)))
            break  # a larger base fails the same way or later
        tried.append((grown, nxt, folds(nxt)))
        last_s = time.monotonic() - t0
        if tried[-1][2][1] <= INPUT_FOLD_SHARE:  # the own check asks for one retry only: on
            break  # doubled open sheets it stays near 1% at any base (shapedb fold p50 1.3%)
    done = [t for t in tried if t[1] is not None]
    best = min(done, key=lambda t: max(t[2]), default=None)
    kept = best is not None and max(best[2]) < max(first_f)
    _, second, second_f = best if best is not None else tried[-1]
    row = {"first_base_faces": att.base_faces, "first_folded": round(first_f[0], 6),
           "first_input_folded": round(first_f[1], 6) if by_input else None,
           "retry_base_faces": second.base_faces if second else None,
           "retry_folded": round(second_f[0], 6) if second else None,
           "retry_input_folded": round(second_f[1], 6) if second and by_input else None,
           "kept": "retry" if kept else "first",
           "attempts": [{"requested_base_faces": g, "base_faces": a.base_faces if a else None,
                         "folded": round(f[0], 6) if a else None,
                         "input_folded": round(f[1], 6) if a and by_input else None}
                        for g, a, f in tried]}  # fmt: skip
    steps = [fold_step(att.base_faces, first_f, by_input, first=True)]
    for g, a, f in tried:
        steps.append(f"the retry at base {g} failed" if a is None
                     else fold_step(a.base_faces, f, by_input))  # fmt: skip
    end = ", kept the first" if not kept else (
        f", kept base {second.base_faces}" if len(done) > 1 else "")  # fmt: skip
    return (second if kept else att), row, ["; ".join(steps) + end]


def by_input_folds(config: RemeshConfig, rep: RepairResult) -> bool:
    """``RemeshConfig.input_fold_retry`` applies: on, and one kept part. Several parts share
    the base budget with per-part floors and caps, so a larger base does not refine the folded
    ones (shapedb, the 6 slowest of 200: the input folds stayed level in 3, for 3-5x the time),
    and the check alone, retrying at twice the base, changed no figure there (Hausdorff p90
    6.85% against 6.65%) for 0.1 s a check: such meshes remesh as without it."""
    return config.input_fold_retry and len(rep.kept_parts) == 1


def fold_step(base: int, f: tuple[float, float], by_input: bool, first: bool = False) -> str:
    vs = f", {100 * f[1]:.2f}% against the input" if by_input else ""
    if first:
        return f"{100 * f[0]:.2f}% of the output faces folded at base {base}" + (
            f" ({vs[2:]})" if vs else "")  # fmt: skip
    return f"remeshed at base {base} ({100 * f[0]:.2f}% folded{vs})"


def input_fold_share(rep: RepairResult, att: Any) -> float:
    """Share of the finest faces on closed parts (:data:`INPUT_FOLD_STRATEGIES`) whose normal
    opposes that of the closest repaired input face *of their own part group* to their centre
    (where parts pass through each other, another part's face may be closer); 0 where no kept
    part is closed."""
    kept = rep.kept_parts
    part_group = np.array([p.group for p in kept], dtype=np.int64)
    closed = np.unique([p.group for p in kept if p.strategy in INPUT_FOLD_STRATEGIES])
    if not len(closed):
        return 0.0
    fine, f0 = att.level_faces[-1], len(att.level_faces[0])
    fine_group = att.decimated.base_group[np.arange(len(fine)) % f0]
    on = np.isin(fine_group, closed)
    ref_group = part_group[rep.face_part]
    ref = np.isin(ref_group, closed)
    if not on.any() or not ref.any():
        return 0.0
    ref_faces = rep.faces[ref]
    # one grid a part group: as fast as one over all of them (the parts' grids are small)
    nearest = map_faces_to_surface(att.vertices, fine[on], rep.vertices, ref_faces,
                                   input_group=fine_group[on], remeshed_group=ref_group[ref])
    dots = np.einsum("ij,ij->i", face_normals(att.vertices, fine[on]),
                     face_normals(rep.vertices, ref_faces)[nearest])  # fmt: skip
    return float(np.mean(dots < 0.0))
