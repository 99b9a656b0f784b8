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
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components
from scipy.spatial import cKDTree

from .config import RemeshConfig
from .errors import EmptyMeshError, MeshParseError, NonManifoldError, TooManyFacesError
from .tolerances import tol
from .topology import half_edges, is_closed_manifold

__all__ = ["RepairResult", "repair"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RepairResult:
    """``vertices: [V, 3] f64``, ``faces: [F, 3] i64`` (closed, CCW seen from outside, one
    component); ``steps``: what was done, in order; ``reconstructed``: watertight remesh used."""

    vertices: np.ndarray
    faces: np.ndarray
    steps: tuple[str, ...]
    reconstructed: bool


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


def _areas(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)


def _repeated(f: np.ndarray) -> np.ndarray:
    return (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])


def _fix_degenerate(v: np.ndarray, f: np.ndarray, diag: float, steps: list[str]) -> np.ndarray:
    n_collapsed = 0
    for _ in range(4):
        zero = (_areas(v, f) < tol.area * diag * diag) & ~_repeated(f)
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
        f = f[~bad]
    return f


def _drop_duplicates(f: np.ndarray, steps: list[str]) -> np.ndarray:
    s = np.sort(f, axis=1)
    order = np.lexsort((s[:, 2], s[:, 1], s[:, 0]))
    ss = s[order]
    new = np.r_[True, np.any(ss[1:] != ss[:-1], axis=1)]
    if new.all():
        return f
    first = order[new]
    steps.append(f"dropped {_n(len(f) - len(first), 'duplicate face')}")
    return f[np.sort(first)]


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


def _largest_component(
    v: np.ndarray, f: np.ndarray, steps: list[str], e: _Edges | None
) -> tuple[np.ndarray, bool]:
    """Faces of the largest component by area (connected across manifold edges, which after
    :func:`_split_non_manifold` is the same as through shared vertices); True if any dropped."""
    e = _edges(f, int(f.max()) + 1) if e is None else e
    n_f = len(f)
    g = coo_matrix((np.ones(len(e.h1)), (e.h1 // 3, e.h2 // 3)), shape=(n_f, n_f))
    n_c, lab = connected_components(g, directed=False)
    if n_c == 1:
        return f, False
    area = np.bincount(lab, weights=_areas(v, f), minlength=n_c)
    best = int(np.argmax(area))
    keep = lab == best
    steps.append(
        f"kept the largest of {n_c} components by area ({int(keep.sum())} faces, "
        f"{100 * area[best] / area.sum():.1f}% of the area), dropped {int((~keep).sum())} faces"
    )
    return f[keep], True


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


def _compact(v: np.ndarray, f: np.ndarray, steps: list[str]) -> tuple[np.ndarray, np.ndarray]:
    used = np.zeros(len(v), dtype=bool)
    used[f.reshape(-1)] = True
    if used.all():
        return v, f
    remap = np.cumsum(used) - 1
    n = int((~used).sum())
    steps.append(f"removed {_n(n, 'unreferenced vertex', 'unreferenced vertices')}")
    return v[used], remap[f]


def _clean(
    v: np.ndarray, f: np.ndarray, steps: list[str]
) -> tuple[np.ndarray, np.ndarray, _Edges | None]:
    """Steps 1-4 (all components kept); the edge table of the result when nothing was split."""
    used = np.zeros(len(v), dtype=bool)
    used[f.reshape(-1)] = True
    diag = float(np.linalg.norm(np.ptp(v[used], axis=0)))
    if not diag > 0:
        raise EmptyMeshError("all vertices coincide: the mesh has no extent")
    f = _merge_close(v, f, diag, steps)
    f = _fix_degenerate(v, f, diag, steps)
    if len(f) == 0:
        raise EmptyMeshError("no non-degenerate faces left")
    f = _drop_duplicates(f, steps)
    return _split_non_manifold(v, f, steps)


def _closed_candidate(
    v: np.ndarray, f: np.ndarray, steps: list[str], e: _Edges | None
) -> tuple[np.ndarray, np.ndarray, str | None]:
    """Steps 5-6; returns the mesh and None if it is a closed manifold, else the reason."""
    f, dropped = _largest_component(v, f, steps, e)
    e = None if dropped else e
    n_steps = len(steps)
    f = _orient(v, f, steps, e)
    if e is None or any(t.startswith("reoriented") for t in steps[n_steps:]):
        e = _edges(f, int(f.max()) + 1)  # (flipping all faces keeps the edge table's verdicts)
    # single fans were checked by the split; edges: each exactly two faces, opposite directions
    closed = e.n_boundary == 0 and e.n_multi == 0 and bool(e.opposite.all())
    if closed and (not steps or is_closed_manifold(f)):
        v, f = _compact(v, f, steps)
        return v, f, None
    if e.n_boundary:
        return v, f, f"open surface: {_n(e.n_boundary, 'boundary edge')}"
    if not e.opposite.all():
        return v, f, "not orientable"
    return v, f, "not a manifold after splitting"


#: a hole is filled with a fan (instead of reconstructing the mesh) when a disc with the hole's
#: perimeter would cover at most this fraction of the surface area. Measured on test_meshes:
#: bunny <= 0.018, ogre 0.006, suzanne's eyes 0.008; open shells: teapot body 0.16, woody 2.7.
HOLE_AREA_FRACTION = 0.05


def _fill_small_holes(
    v: np.ndarray, f: np.ndarray, steps: list[str]
) -> tuple[np.ndarray, np.ndarray] | None:
    """Close every boundary loop with a fan around a new vertex at the loop's centroid, if all
    loops are small (:data:`HOLE_AREA_FRACTION`) and ``f`` is consistently oriented; else None."""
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
    frac = perimeter**2 / (4 * np.pi) / _areas(v, f).sum()
    if frac.max() > HOLE_AREA_FRACTION:
        return None
    count = np.bincount(loop, minlength=n_loops)[:, None]
    centre = np.stack([np.bincount(loop, v[bnd[:, 0], k], n_loops) for k in range(3)], 1) / count
    fill = np.stack([bnd[:, 1], bnd[:, 0], n_v + loop], axis=1)  # (b, a, centre) twins (a, b)
    steps.append(
        f"filled {_n(n_loops, 'hole')} ({_n(len(bnd), 'boundary edge')}; the largest a "
        f"{100 * frac.max():.1f}%-of-area disc) with fans around the hole centroids"
    )
    return np.concatenate([v, centre]), np.concatenate([f, fill])


def repair(
    vertices: np.ndarray, faces: np.ndarray, config: RemeshConfig | None = None
) -> RepairResult:
    """Repair ``vertices: [V, 3]``, ``faces: [F, 3]`` into a closed oriented 2-manifold.

    A valid closed input (welded, no degenerate or duplicate faces, one component, manifold,
    outward) is returned unchanged: the same arrays, ``steps == ()``. Raises
    :class:`NonManifoldError` when no closed manifold could be made (reconstruction disabled
    by ``config.allow_reconstruction`` or failed), :class:`EmptyMeshError` when nothing is left,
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
    v, f, e = _clean(v_in, f_in, steps)
    n_clean = len(steps)
    vc, fc, reason = _closed_candidate(v, f, steps, e)
    if reason is None:
        if not steps:
            return RepairResult(v_in, f_in, (), False)
        return RepairResult(vc, fc, tuple(steps), False)
    filled = _fill_small_holes(vc, fc, steps) if reason.startswith("open") else None
    if filled is not None:
        vf, ff = filled[0], _orient(filled[0], filled[1], steps, None)
        if is_closed_manifold(ff):
            vf, ff = _compact(vf, ff, steps)
            return RepairResult(vf, ff, tuple(steps), False)
    del steps[n_clean:]  # the candidate's component/orientation steps are moot now
    if not config.allow_reconstruction:
        raise NonManifoldError(
            f"not a closed 2-manifold after repair ({reason}); reconstruction is disabled"
        )
    return _reconstruct(v, f, config, steps, reason)


def _reconstruct(
    v: np.ndarray, f: np.ndarray, config: RemeshConfig, steps: list[str], reason: str
) -> RepairResult:
    import point_cloud_utils as pcu

    used = np.flatnonzero(np.bincount(f.reshape(-1), minlength=len(v)))
    remap = np.zeros(len(v), dtype=np.int64)
    remap[used] = np.arange(len(used))
    try:
        vw, fw = pcu.make_mesh_watertight(
            np.ascontiguousarray(v[used]),
            np.ascontiguousarray(remap[f].astype(np.int32)),
            resolution=float(config.reconstruction_resolution),
            seed=0,
        )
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
    vw, fw, ew = _clean(vw, fw, after)
    vc, fc, why = _closed_candidate(vw, fw, after, ew)
    steps.extend(f"after reconstruction: {t}" for t in after)
    if why is not None:
        raise NonManifoldError(f"{reason}; still not a closed manifold after reconstruction: {why}")
    log.info("repair: reconstructed %d -> %d faces", len(f), len(fc))
    return RepairResult(vc, fc, tuple(steps), True)
