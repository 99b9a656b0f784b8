"""Turn an uploaded triangle mesh into closed, consistently (outward) oriented 2-manifold
parts: the cleaning steps (:mod:`remesh.cleaning`: weld, degenerate and duplicate faces,
non-manifold edges and vertices), then the part policy.

The part policy (:func:`repair`): the cleaned mesh is split into its connected components and
every one with enough of the area is kept as its own part (:mod:`remesh.parts`: at least 1% of
the area, as many as the base-face budget has room for; slivers and the rest are dropped and
reported). Each kept part is oriented consistently and outward; an open part whose holes are
all small is closed by a fan around each hole's centroid, an open sheet may be doubled into a
zero-thickness shell (``RemeshConfig.open_parts``). A part that still cannot be closed (large
openings, non-orientable, cut non-manifold edges) is reconstructed watertight (Huang et al.
2018, ``point_cloud_utils.make_mesh_watertight``, the method used for Manifold40) together with
the other such parts, beside the parts that were fine; when too much of the area would be
dropped (:data:`WHOLE_RECONSTRUCTION_DROP`) or no part is left, the whole mesh is
reconstructed. A closed genus-g input stays genus g, and a valid closed one-part input is
returned unchanged.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np

from .cleaning import (
    MIN_SURFACE_SHARE,
    Edges,
    clean,
    count_text,
    edges,
    fill_small_holes,
    n_used,
    orient,
)
from .config import RemeshConfig
from .errors import EmptyMeshError, MeshParseError, NonManifoldError, TooManyFacesError
from .features import triangle_areas
from .parts import (
    KEEP_AREA,
    MIN_AREA,
    PartInfo,
    component_labels,
    double_sheet,
    max_parts,
    select_components,
)
from .topology import compact, genus, is_closed_manifold

__all__ = ["RepairResult", "repair"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RepairResult:
    """``vertices: [V, 3] f64``, ``faces: [F, 3] i64``: the disjoint union of the kept parts,
    each closed and consistently oriented (CCW seen from outside, where it has an inside);
    ``steps``: what was done, in order; ``reconstructed``: watertight reconstruction used.

    ``face_part [F]``: the part of each face (an index into the kept rows of ``parts``);
    ``parts``: one row per component, the kept parts first (in part order), then the dropped;
    ``input_group [F_in]``: for each uploaded face the group of parts it belongs to (-1: none
    known, e.g. a face dropped as degenerate); ``area_kept``: share of the area kept."""

    vertices: np.ndarray
    faces: np.ndarray
    steps: tuple[str, ...]
    reconstructed: bool
    face_part: np.ndarray
    parts: tuple[PartInfo, ...]
    input_group: np.ndarray
    area_kept: float
    #: :func:`remesh.cleaning.surface_share` of the welded upload (about 0: a triangle soup)
    surface_share: float = 1.0

    @property
    def kept_parts(self) -> tuple[PartInfo, ...]:
        return tuple(p for p in self.parts if p.kept)


WHOLE_RECONSTRUCTION_DROP = 0.10


def _make_part(
    v: np.ndarray, f: np.ndarray, steps: list[str], open_parts: str
) -> tuple[np.ndarray, np.ndarray, str] | str:
    """One component ``(v, f)`` (local ids) -> ``(vertices, faces, strategy)`` of a closed
    oriented 2-manifold, or the reason it must be reconstructed."""
    f = orient(v, f, steps, None)
    e = edges(f, len(v))
    if e.n_multi or not e.opposite.all():
        return "not orientable"
    if e.n_boundary == 0:
        return (v, f, "closed") if is_closed_manifold(f) else "not a manifold after splitting"
    filled = fill_small_holes(v, f, steps)
    if filled is not None:
        ff = orient(filled[0], filled[1], steps, None)
        if is_closed_manifold(ff):
            return filled[0], ff, "holes filled"
        v, f = filled[0], ff
        e = edges(f, len(v))
    if open_parts != "double":
        return f"open surface: {count_text(e.n_boundary, 'boundary edge')}"
    vd, fd = double_sheet(v, f)
    if not is_closed_manifold(fd):
        return "open surface that could not be doubled"
    steps.append(
        f"doubled an open surface ({count_text(e.n_boundary, 'boundary edge')}) into a closed "
        f"zero-thickness shell ({len(f)} -> {len(fd)} faces)"
    )
    return vd, fd, "doubled"


@dataclass
class _Parts:
    """Parts made from the components of one mesh: ``meshes`` (closed, local ids), their report
    rows ``info`` (kept first, then dropped), ``face_part [F]`` the part of each face of the
    mesh (-1: dropped or to reconstruct), ``redo`` the faces to reconstruct, ``dropped`` the
    share of the area left out by the budget."""

    meshes: list[tuple[np.ndarray, np.ndarray]]
    info: list[PartInfo]
    face_part: np.ndarray
    redo: np.ndarray
    dropped: float
    redo_reasons: list[str]


def _build_parts(
    v: np.ndarray,
    f: np.ndarray,
    e: Edges | None,
    config: RemeshConfig,
    steps: list[str],
    strategy: str | None = None,
    first_group: int = 0,
) -> _Parts:
    """Split ``(v, f)`` into components and make each kept one a closed part (its own group,
    numbered from ``first_group``; ``strategy`` overrides the strategy name)."""
    e = edges(f, len(v)) if e is None else e
    n_c, lab = component_labels(e.h1, e.h2, len(f))
    area = np.bincount(lab, weights=triangle_areas(v[f]), minlength=n_c)
    total = float(area.sum())
    keep, drop = select_components(area, max_parts(config.base_faces, config.part_budget_growth))
    out = _Parts([], [], np.full(len(f), -1, dtype=np.int64), np.zeros(len(f), bool), 0.0, [])
    order = np.argsort(lab, kind="stable")
    bounds = np.searchsorted(lab[order], np.arange(n_c + 1))
    for c in keep:
        rows = order[bounds[c] : bounds[c + 1]]
        pv, pf = compact(v, f[rows])
        part_steps: list[str] = []
        made = _make_part(pv, pf, part_steps, config.open_parts)
        if isinstance(made, str):
            out.redo[rows] = True
            out.redo_reasons.append(made)
            continue
        if n_c > 1:
            part_steps = [f"part {len(out.meshes)} ({len(rows)} faces): {t}" for t in part_steps]
        steps.extend(part_steps)
        out.face_part[rows] = len(out.meshes)
        out.info.append(PartInfo(
            faces_in=len(rows), area_fraction=float(area[c] / total),
            strategy=strategy or made[2], group=first_group + len(out.meshes),
            genus=max(0, genus(made[1])), steps=tuple(part_steps),
        ))  # fmt: skip
        out.meshes.append((made[0], made[1]))
    if len(drop):
        out.dropped = float(area[drop].sum() / total)
        steps.append(
            f"dropped {count_text(len(drop), 'small part')} ({100 * out.dropped:.2f}% of the area, "
            f"each under {100 * KEEP_AREA:g}%: slivers under {100 * MIN_AREA:g}% or no room "
            f"left in the base budget)"
        )
    for c in drop:
        share = float(area[c] / total)
        why = (
            f"a sliver: under {100 * MIN_AREA:g}% of the area" if share < MIN_AREA
            else f"under {100 * KEEP_AREA:g}% of the area, no room left in the base budget"
        )  # fmt: skip
        out.info.append(PartInfo(
            faces_in=int(bounds[c + 1] - bounds[c]), area_fraction=share,
            strategy="dropped", reason=why,
        ))  # fmt: skip
    return out


def _result(
    v: np.ndarray,
    f: np.ndarray,
    parts: _Parts,
    input_group: np.ndarray,
    steps: list[str] | tuple[str, ...],
    reconstructed: bool,
    original: tuple[np.ndarray, np.ndarray] | None = None,
    share: float = 1.0,
) -> RepairResult:
    """Join the parts into one mesh (``original``: return these arrays, nothing changed)."""
    kept = [i for i in parts.info if i.kept]
    if original is not None:
        vu, fu = original
        face_part = np.zeros(len(fu), dtype=np.int64)
    else:
        offs = np.cumsum([0] + [len(m[0]) for m in parts.meshes])
        vu = np.concatenate([m[0] for m in parts.meshes])
        fu = np.concatenate([m[1] + o for m, o in zip(parts.meshes, offs, strict=False)])
        face_part = np.repeat(np.arange(len(parts.meshes)), [len(m[1]) for m in parts.meshes])
        n_unused = len(v) - n_used(f, len(v))
        if n_unused > 0:
            unref = count_text(n_unused, "unreferenced vertex", "unreferenced vertices")
            steps = [*steps, f"removed {unref}"]
    area_kept = float(sum(i.area_fraction for i in kept))
    return RepairResult(
        vertices=vu, faces=fu, steps=tuple(steps), reconstructed=reconstructed,
        face_part=face_part, parts=tuple(parts.info), input_group=input_group,
        area_kept=min(1.0, area_kept), surface_share=share,
    )  # fmt: skip


def repair(
    vertices: np.ndarray, faces: np.ndarray, config: RemeshConfig | None = None
) -> RepairResult:
    """Repair ``vertices: [V, 3]``, ``faces: [F, 3]`` into closed oriented 2-manifold parts.

    A valid closed input (welded, no degenerate or duplicate faces, one component, manifold,
    outward) is returned unchanged: the same arrays, ``steps == ()``. Every component with at
    least 1% of the area is kept (:mod:`remesh.parts`). Raises :class:`NonManifoldError` when
    a part needs the watertight reconstruction and it is disabled
    (``config.allow_reconstruction``) or fails, :class:`EmptyMeshError` when nothing is left,
    :class:`TooManyFacesError` above ``config.max_input_faces``.
    """
    config = RemeshConfig() if config is None else config
    v_in = np.asarray(vertices, dtype=np.float64)
    f_in = np.asarray(faces, dtype=np.int64)
    if v_in.ndim != 2 or v_in.shape[1] != 3 or f_in.ndim != 2 or f_in.shape[1] != 3:
        raise MeshParseError(f"expected [V, 3] and [F, 3] arrays, got {v_in.shape}, {f_in.shape}")
    if len(f_in) == 0:
        raise EmptyMeshError("the mesh has no faces")
    if len(f_in) > config.max_input_faces:
        raise TooManyFacesError(f"{len(f_in)} faces > limit {config.max_input_faces}")
    if f_in.min() < 0 or f_in.max() >= len(v_in) or not np.isfinite(v_in[f_in]).all():
        raise MeshParseError("face index out of range or non-finite vertex coordinates")
    steps: list[str] = []
    v, f, origin, e, share = clean(v_in, f_in, steps)
    if share < MIN_SURFACE_SHARE:
        steps.append(f"a triangle soup, not a surface: {100 * share:.1f}% of the area in faces "
                     f"that share edges with others (every answer about it is out of "
                     f"distribution)")
    n_clean = len(steps)
    parts = _build_parts(v, f, e, config, steps)
    input_group = np.full(len(f_in), -1, dtype=np.int64)
    input_group[origin] = parts.face_part  # a part is its own group
    whole = parts.dropped > WHOLE_RECONSTRUCTION_DROP or not parts.meshes
    if not parts.redo.any() and not whole:
        if not steps and len(parts.meshes) == 1 and len(f) == len(f_in):
            return _result(v, f, parts, input_group, (), False, original=(v_in, f_in),
                           share=share)
        return _result(v, f, parts, input_group, steps, False, share=share)
    reason = (
        f"{100 * parts.dropped:.1f}% of the area in small parts beyond the base budget"
        if parts.dropped > WHOLE_RECONSTRUCTION_DROP
        else "; ".join(sorted(set(parts.redo_reasons)))
    )
    if not config.allow_reconstruction:
        raise NonManifoldError(
            f"not a closed 2-manifold after repair ({reason}); reconstruction is disabled"
        )
    if whole:
        del steps[n_clean:]
        vw, fw = _reconstruct(v, f, config, steps, reason)
        rec = _build_parts(vw, fw, None, config, steps, "reconstructed")
        if not rec.meshes or rec.redo.any():
            raise NonManifoldError(f"{reason}; still not a closed manifold after reconstruction")
        # one group: an uploaded face maps to the closest point of any reconstructed part
        rec.info = [replace(i, group=0) for i in rec.info]
        return _result(vw, fw, rec, np.zeros(len(f_in), dtype=np.int64), steps, True,
                       share=share)
    # the components that cannot be closed are reconstructed together, beside the other parts
    rows = np.flatnonzero(parts.redo)
    vw, fw = _reconstruct(v, f[rows], config, steps, reason)
    group = len(parts.meshes)
    rec = _build_parts(vw, fw, None, config, steps, "reconstructed", first_group=group)
    share = float(triangle_areas(v[f[rows]]).sum() / triangle_areas(v[f]).sum())
    kept_info = [i for i in parts.info if i.kept]
    rest = [i for i in parts.info if not i.kept]
    for mesh, info in zip(rec.meshes, rec.info, strict=False):
        parts.meshes.append(mesh)
        kept_info.append(replace(info, area_fraction=info.area_fraction * share, group=group))
    parts.info = (
        kept_info
        + rest
        + [replace(i, area_fraction=i.area_fraction * share) for i in rec.info if not i.kept]
    )
    input_group[origin[rows]] = group
    return _result(v, f, parts, input_group, steps, True, share=share)


def _reconstruct(
    v: np.ndarray, f: np.ndarray, config: RemeshConfig, steps: list[str], reason: str
) -> tuple[np.ndarray, np.ndarray]:
    """Watertight reconstruction of ``(v, f)`` (Huang et al. 2018), cleaned (steps 1-4)."""
    import point_cloud_utils as pcu

    vl, fl = compact(v, f)
    try:
        vw, fw = pcu.make_mesh_watertight(
            np.ascontiguousarray(vl), np.ascontiguousarray(fl.astype(np.int32)),
            resolution=float(config.reconstruction_resolution), seed=0,
        )  # fmt: skip
    except Exception as e:  # the C++ extension may raise anything
        raise NonManifoldError(f"watertight reconstruction failed: {e}") from e
    vw = np.asarray(vw, dtype=np.float64)
    fw = np.asarray(fw, dtype=np.int64)
    if len(fw) == 0:
        raise NonManifoldError(f"{reason}; watertight reconstruction produced no faces")
    steps.append(
        f"watertight reconstruction ({reason}): {len(f)} -> {len(fw)} faces "
        f"(resolution {config.reconstruction_resolution})"
    )
    after: list[str] = []
    vw, fw, _, _, _ = clean(vw, fw, after)
    steps.extend(f"after reconstruction: {t}" for t in after)
    log.info("repair: reconstructed %d -> %d faces", len(f), len(fw))
    return vw, fw
