"""Turn an uploaded triangle mesh into a closed, consistently (outward) oriented 2-manifold.

Steps, each applied only when needed and then reported in ``RepairResult.steps``:

1. weld vertices closer than ``tol.merge * bbox diagonal``;
2. collapse zero-area faces (area < ``tol.area * diag**2``: the shortest edge of each is welded,
   which keeps a closed surface closed) and drop faces with a repeated vertex;
3. drop duplicate faces (same three vertices, any order; the first one is kept);
4. split non-manifold edges (more than two faces) and non-manifold vertices (several fans):
   every fan of faces around a vertex, connected across manifold edges, gets its own vertex;
5. keep the largest connected component by area;
6. orient consistently (face-adjacency BFS) and outward (positive signed volume).

A closed genus-g input stays genus g: steps 1-6 change no topology of a valid closed
manifold (and touch nothing in it). If the largest component is open but all its holes are small
(:data:`HOLE_AREA_FRACTION`), each is closed by a fan around its centroid. Otherwise, if it is
still not a closed manifold (large openings, open sheets, non-orientable, cut non-manifold
edges), the whole welded mesh is reconstructed watertight (Huang et al. 2018,
``point_cloud_utils.make_mesh_watertight``, the method used for Manifold40) and steps 1-6 run
again on the result.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components
from scipy.spatial import cKDTree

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
from .tolerances import tol
from .topology import compact, genus, half_edges, is_closed_manifold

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

    @property
    def kept_parts(self) -> tuple[PartInfo, ...]:
        return tuple(p for p in self.parts if p.kept)


def _n(n: int, singular: str, plural: str | None = None) -> str:
    return f"{n} {singular if n == 1 else (plural or singular + 's')}"


def _n_used(faces: np.ndarray, n_v: int) -> int:
    """Number of distinct vertex ids in ``faces`` (ids < ``n_v``)."""
    return int(np.count_nonzero(np.bincount(faces.reshape(-1), minlength=n_v)))


def _weld(faces: np.ndarray, pairs: np.ndarray, n_v: int) -> tuple[np.ndarray, int]:
    """Rewrite faces so each group of vertices joined by ``pairs [P, 2]`` uses its lowest id."""
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n_v, n_v))
    n_c, lab = connected_components(g, directed=False)
    rep = np.full(n_c, n_v, dtype=np.int64)
    np.minimum.at(rep, lab, np.arange(n_v, dtype=np.int64))
    new = rep[lab][faces]
    return new, _n_used(faces, n_v) - _n_used(new, n_v)


def _merge_close(v: np.ndarray, f: np.ndarray, diag: float, steps: list[str]) -> np.ndarray:
    used = np.flatnonzero(np.bincount(f.reshape(-1), minlength=len(v)))
    pairs = cKDTree(v[used], balanced_tree=False, compact_nodes=False).query_pairs(
        tol.merge * diag, output_type="ndarray"
    )
    if len(pairs) == 0:
        return f
    f, n = _weld(f, used[pairs], len(v))
    steps.append(f"merged {_n(n, 'duplicate vertex', 'duplicate vertices')}")
    return f


def _repeated(f: np.ndarray) -> np.ndarray:
    return (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])


def _fix_degenerate(
    v: np.ndarray, f: np.ndarray, diag: float, steps: list[str]
) -> tuple[np.ndarray, np.ndarray]:
    """Collapse zero-area faces; returns the faces left and their rows in ``f``."""
    n_collapsed = 0
    for _ in range(4):
        zero = (triangle_areas(v[f]) < tol.area * diag * diag) & ~_repeated(f)
        if not zero.any():
            break
        d = f[zero]
        length = np.stack(
            [np.linalg.norm(v[d[:, k]] - v[d[:, (k + 1) % 3]], axis=1) for k in range(3)], axis=1
        )
        k = np.argmin(length, axis=1)
        pairs = np.stack([d[np.arange(len(d)), k], d[np.arange(len(d)), (k + 1) % 3]], axis=1)
        f, _ = _weld(f, pairs, len(v))
        n_collapsed += int(zero.sum())
    if n_collapsed:
        steps.append(f"collapsed the shortest edge of {_n(n_collapsed, 'zero-area face')}")
    bad = _repeated(f)
    if bad.any():
        steps.append(f"dropped {_n(int(bad.sum()), 'degenerate face')} (repeated vertex)")
    return f[~bad], np.flatnonzero(~bad)


def _drop_duplicates(f: np.ndarray, steps: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Drop repeated faces (any corner order); returns the faces left and their rows in ``f``."""
    s = np.sort(f, axis=1)
    order = np.lexsort((s[:, 2], s[:, 1], s[:, 0]))
    ss = s[order]
    new = np.r_[True, np.any(ss[1:] != ss[:-1], axis=1)]
    if new.all():
        return f, np.arange(len(f))
    first = np.sort(order[new])
    steps.append(f"dropped {_n(len(f) - len(first), 'duplicate face')}")
    return f[first], first


@dataclass(frozen=True)
class _Edges:
    """Half-edges of ``faces`` grouped by undirected edge. ``h1[i], h2[i]``: the two half-edges
    of the i-th edge with exactly two faces; ``opposite[i]``: they run in opposite directions."""

    he: np.ndarray
    h1: np.ndarray
    h2: np.ndarray
    opposite: np.ndarray
    n_boundary: int
    n_multi: int
    boundary: np.ndarray  # half-edges of the edges with one face


def _edges(f: np.ndarray, n_v: int) -> _Edges:
    he = half_edges(f)
    und = np.minimum(he[:, 0], he[:, 1]) * n_v + np.maximum(he[:, 0], he[:, 1])
    order = np.argsort(und)
    key = und[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    counts = np.diff(np.r_[starts, len(key)])
    two = starts[counts == 2]
    h1, h2 = order[two], order[two + 1]
    one = order[starts[counts == 1]]
    return _Edges(he, h1, h2, he[h1, 0] == he[h2, 1], len(one), int((counts > 2).sum()), one)


def _split_non_manifold(
    v: np.ndarray, f: np.ndarray, steps: list[str]
) -> tuple[np.ndarray, np.ndarray, _Edges | None]:
    """Give every fan of faces around a vertex its own vertex. Faces are connected around a
    vertex only across edges with exactly two faces, so edges with more are cut open too."""
    n_f, n_v = len(f), len(v)
    e = _edges(f, n_v)
    h1, h2, opposite = e.h1, e.h2, e.opposite
    # half-edge 3f+k starts at corner 3f+k and ends at corner 3f+(k+1)%3
    e1, e2 = 3 * (h1 // 3) + (h1 % 3 + 1) % 3, 3 * (h2 // 3) + (h2 % 3 + 1) % 3
    a = np.concatenate([h1, e1])
    b = np.concatenate([np.where(opposite, e2, h2), np.where(opposite, h2, e2)])
    g = coo_matrix((np.ones(len(a)), (a, b)), shape=(3 * n_f, 3 * n_f))
    _, fan = connected_components(g, directed=False)
    corner_v = f.reshape(-1)
    # one (vertex, fan) pair per new vertex; the fan with the lowest corner keeps the old id
    pair_key = corner_v * (3 * n_f) + fan
    uniq, first, inv = np.unique(pair_key, return_index=True, return_inverse=True)
    n_used = int(np.count_nonzero(np.bincount(corner_v, minlength=n_v)))
    if len(uniq) == n_used:
        return v, f, e
    owner = corner_v[first]
    order_u = np.lexsort((first, owner))
    is_first = np.r_[True, owner[order_u][1:] != owner[order_u][:-1]]
    new_id = np.empty(len(uniq), dtype=np.int64)
    n_extra = int((~is_first).sum())
    new_id[order_u[is_first]] = owner[order_u][is_first]
    new_id[order_u[~is_first]] = n_v + np.arange(n_extra)
    v = np.concatenate([v, v[owner[order_u][~is_first]]])
    n_nm_edges = e.n_multi
    if n_nm_edges:
        steps.append(f"cut {_n(n_nm_edges, 'non-manifold edge')} (more than two faces)")
    n_split = len(np.unique(owner[order_u][~is_first]))
    steps.append(
        f"split {_n(n_split, 'non-manifold vertex', 'non-manifold vertices')} into "
        f"{n_split + n_extra}"
    )
    return v, new_id[inv].reshape(-1, 3), None


def _orient(v: np.ndarray, f: np.ndarray, steps: list[str], e: _Edges | None) -> np.ndarray:
    """Consistent orientation by BFS over manifold edges, then outward by signed volume.
    ``e``: the edge table of ``f`` when already known."""
    n_f = len(f)
    e = _edges(f, int(f.max()) + 1) if e is None else e
    h1, h2 = e.h1, e.h2
    same = (~e.opposite).astype(np.int8)  # same direction: one of the two faces must flip
    if same.any():
        f1, f2 = h1 // 3, h2 // 3
        pair, first = np.unique(np.r_[f1 * n_f + f2, f2 * n_f + f1], return_index=True)
        sign = np.r_[same, same][first]
        g = coo_matrix((sign + 1, (pair // n_f, pair % n_f)), shape=(n_f, n_f)).tocsr()
        flip = np.zeros(n_f, dtype=np.int8)
        done = np.zeros(n_f, dtype=bool)
        for root in range(n_f):  # one BFS per component (one component in practice)
            if done[root]:
                continue
            nodes, pred = breadth_first_order(g, root, directed=False, return_predecessors=True)
            done[nodes] = True
            kids = nodes[1:]
            anc = np.arange(n_f)
            anc[kids] = pred[kids]
            bit = np.zeros(n_f, dtype=np.int8)
            bit[kids] = np.asarray(g[kids, pred[kids]]).ravel() - 1
            # pointer jumping: bit[n] becomes the XOR of the edge signs on the path to the root
            while not np.all(anc[nodes] == root):
                up = anc[nodes]
                bit[nodes] ^= bit[up]
                anc[nodes] = anc[up]
            flip[nodes] = bit[nodes]
        # keep the majority orientation of the input where nothing else decides
        if flip.sum() * 2 > n_f:
            flip ^= 1
        n = int(flip.sum())
        if n:
            f = np.where(flip[:, None].astype(bool), f[:, ::-1], f)
            steps.append(f"reoriented {_n(n, 'face')} consistently")
    a, b, c = (v[f[:, k]] for k in range(3))
    if np.einsum("ij,ij->i", a - a.mean(0), np.cross(b - a.mean(0), c - a.mean(0))).sum() < 0:
        f = f[:, ::-1].copy()
        steps.append("flipped all faces to face outward (signed volume was negative)")
    return f


def _clean(
    v: np.ndarray, f: np.ndarray, steps: list[str]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, _Edges | None]:
    """Steps 1-4 (all components kept): ``(vertices, faces, origin, edges)``; ``origin [F]`` is
    the row of ``f`` each face came from; ``edges`` the edge table when nothing was split."""
    used = np.zeros(len(v), dtype=bool)
    used[f.reshape(-1)] = True
    diag = float(np.linalg.norm(np.ptp(v[used], axis=0)))
    if not diag > 0:
        raise EmptyMeshError("all vertices coincide: the mesh has no extent")
    f = _merge_close(v, f, diag, steps)
    f, origin = _fix_degenerate(v, f, diag, steps)
    if len(f) == 0:
        raise EmptyMeshError("no non-degenerate faces left")
    f, rows = _drop_duplicates(f, steps)
    v, f, e = _split_non_manifold(v, f, steps)
    return v, f, origin[rows], e


#: a hole is filled with a fan (instead of reconstructing the mesh) when a disc with the hole's
#: perimeter would cover at most this fraction of the surface area. Measured on test_meshes:
#: bunny <= 0.018, ogre 0.006, suzanne's eyes 0.008; open shells: teapot body 0.16, woody 2.7.
HOLE_AREA_FRACTION = 0.05


def _fill_small_holes(
    v: np.ndarray, f: np.ndarray, steps: list[str]
) -> tuple[np.ndarray, np.ndarray] | None:
    """Close every small boundary loop (:data:`HOLE_AREA_FRACTION`) with a fan around a new
    vertex at the loop's centroid, if ``f`` is consistently oriented and its boundary is made
    of simple loops; None if no loop was filled. Large loops stay open."""
    n_v = len(v)
    e = _edges(f, n_v)
    if e.n_multi or not e.opposite.all():
        return None
    bnd = e.he[e.boundary]  # half-edges without a twin
    nodes = np.sort(bnd[:, 0])
    if np.any(nodes[1:] == nodes[:-1]):  # a vertex with two boundary fans: not simple loops
        return None
    ia, ib = np.searchsorted(nodes, bnd[:, 0]), np.searchsorted(nodes, bnd[:, 1])
    g = coo_matrix((np.ones(len(bnd)), (ia, ib)), shape=(len(nodes),) * 2)
    n_loops, lab = connected_components(g, directed=False)
    loop = lab[ia]
    perimeter = np.bincount(loop, np.linalg.norm(v[bnd[:, 1]] - v[bnd[:, 0]], axis=1), n_loops)
    frac = perimeter**2 / (4 * np.pi) / triangle_areas(v[f]).sum()
    small = frac <= HOLE_AREA_FRACTION
    if not small.any():
        return None
    sel = small[loop]
    bnd, loop = bnd[sel], loop[sel]
    new_id = np.cumsum(small) - 1  # loop -> index of its centroid among the filled loops
    n_fill = int(small.sum())
    count = np.bincount(loop, minlength=n_loops)[small][:, None]
    centre = np.stack(
        [np.bincount(loop, v[bnd[:, 0], k], n_loops)[small] for k in range(3)], 1
    ) / count
    fill = np.stack([bnd[:, 1], bnd[:, 0], n_v + new_id[loop]], axis=1)  # (b, a, c) twins (a, b)
    left = "" if small.all() else f", left {_n(n_loops - n_fill, 'large opening')}"
    steps.append(
        f"filled {_n(n_fill, 'hole')} ({_n(len(bnd), 'boundary edge')}; the largest a "
        f"{100 * frac[small].max():.1f}%-of-area disc) with fans around the hole centroids{left}"
    )
    return np.concatenate([v, centre]), np.concatenate([f, fill])


#: when the parts that fit the base budget (:func:`remesh.parts.select_components`) leave more
#: than this share of the surface area out, the whole shape is reconstructed watertight instead
WHOLE_RECONSTRUCTION_DROP = 0.10


def _make_part(
    v: np.ndarray, f: np.ndarray, steps: list[str], open_parts: str
) -> tuple[np.ndarray, np.ndarray, str] | str:
    """One component ``(v, f)`` (local ids) -> ``(vertices, faces, strategy)`` of a closed
    oriented 2-manifold, or the reason it must be reconstructed."""
    f = _orient(v, f, steps, None)
    e = _edges(f, len(v))
    if e.n_multi or not e.opposite.all():
        return "not orientable"
    if e.n_boundary == 0:
        return (v, f, "closed") if is_closed_manifold(f) else "not a manifold after splitting"
    filled = _fill_small_holes(v, f, steps)
    if filled is not None:
        ff = _orient(filled[0], filled[1], steps, None)
        if is_closed_manifold(ff):
            return filled[0], ff, "holes filled"
        v, f = filled[0], ff
        e = _edges(f, len(v))
    if open_parts != "double":
        return f"open surface: {_n(e.n_boundary, 'boundary edge')}"
    vd, fd = double_sheet(v, f)
    if not is_closed_manifold(fd):
        return "open surface that could not be doubled"
    steps.append(
        f"doubled an open surface ({_n(e.n_boundary, 'boundary edge')}) into a closed "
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
    e: _Edges | None,
    config: RemeshConfig,
    steps: list[str],
    strategy: str | None = None,
    first_group: int = 0,
) -> _Parts:
    """Split ``(v, f)`` into components and make each kept one a closed part (its own group,
    numbered from ``first_group``; ``strategy`` overrides the strategy name)."""
    e = _edges(f, len(v)) if e is None else e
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
            f"dropped {_n(len(drop), 'small part')} ({100 * out.dropped:.2f}% of the area, "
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
        n_unused = len(v) - _n_used(f, len(v))
        if n_unused > 0:
            unref = _n(n_unused, "unreferenced vertex", "unreferenced vertices")
            steps = [*steps, f"removed {unref}"]
    area_kept = float(sum(i.area_fraction for i in kept))
    return RepairResult(
        vertices=vu, faces=fu, steps=tuple(steps), reconstructed=reconstructed,
        face_part=face_part, parts=tuple(parts.info), input_group=input_group,
        area_kept=min(1.0, area_kept),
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
    v, f, origin, e = _clean(v_in, f_in, steps)
    n_clean = len(steps)
    parts = _build_parts(v, f, e, config, steps)
    input_group = np.full(len(f_in), -1, dtype=np.int64)
    input_group[origin] = parts.face_part  # a part is its own group
    whole = parts.dropped > WHOLE_RECONSTRUCTION_DROP or not parts.meshes
    if not parts.redo.any() and not whole:
        if not steps and len(parts.meshes) == 1 and len(f) == len(f_in):
            return _result(v, f, parts, input_group, (), False, original=(v_in, f_in))
        return _result(v, f, parts, input_group, steps, False)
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
        return _result(vw, fw, rec, np.zeros(len(f_in), dtype=np.int64), steps, True)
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
    return _result(v, f, parts, input_group, steps, True)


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
    vw, fw, _, _ = _clean(vw, fw, after)
    steps.extend(f"after reconstruction: {t}" for t in after)
    log.info("repair: reconstructed %d -> %d faces", len(f), len(fw))
    return vw, fw
