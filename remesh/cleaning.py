"""The cleaning steps of :func:`remesh.repair.repair`, each applied only when needed and
reported in its ``steps``:

1. weld vertices closer than ``tol.merge * bbox diagonal``;
2. collapse zero-area faces (area < ``tol.area * diag**2``: the shortest edge of each is welded,
   which keeps a closed surface closed) and drop faces with a repeated vertex;
3. drop duplicate faces (same three vertices, any order; the first one is kept);
4. split non-manifold edges (more than two faces) and non-manifold vertices (several fans):
   every fan of faces around a vertex, connected across manifold edges, gets its own vertex;

(:func:`clean`), and for one part: orient it consistently (face-adjacency BFS) and outward
(positive signed volume, :func:`orient`), and close its holes when all are small
(:data:`HOLE_AREA_FRACTION`, :func:`fill_small_holes`). None of them changes the topology of a
valid closed manifold (nor touches anything in it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components
from scipy.spatial import cKDTree

from .errors import EmptyMeshError
from .features import triangle_areas
from .tolerances import tol
from .topology import half_edges

__all__ = ["clean", "orient", "edges", "Edges", "fill_small_holes", "n_used", "count_text",
           "HOLE_AREA_FRACTION", "MIN_SURFACE_SHARE", "surface_share"]

#: an upload whose surface share (:func:`surface_share`) is below this is no surface but a
#: triangle soup: every model's answer about it is out of distribution. Measured as repair
#: welds (``python -m benchmarks.surface_share``): 20 random soups (500 triangles on 300
#: Gaussian points) 0.000-0.015; the lowest of 2,991 real meshes (every folder of the data)
#: 0.171, a shapedb_extra building, then 0.199, a tree whose leaves are loose quads
MIN_SURFACE_SHARE = 0.05

def count_text(n: int, singular: str, plural: str | None = None) -> str:
    return f"{n} {singular if n == 1 else (plural or singular + 's')}"


def n_used(faces: np.ndarray, n_v: int) -> int:
    """Number of distinct vertex ids in ``faces`` (ids < ``n_v``)."""
    return int(np.count_nonzero(np.bincount(faces.reshape(-1), minlength=n_v)))


def _weld(faces: np.ndarray, pairs: np.ndarray, n_v: int) -> tuple[np.ndarray, int]:
    """Rewrite faces so each group of vertices joined by ``pairs [P, 2]`` uses its lowest id."""
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n_v, n_v))
    n_c, lab = connected_components(g, directed=False)
    rep = np.full(n_c, n_v, dtype=np.int64)
    np.minimum.at(rep, lab, np.arange(n_v, dtype=np.int64))
    new = rep[lab][faces]
    return new, n_used(faces, n_v) - n_used(new, n_v)


def _merge_close(v: np.ndarray, f: np.ndarray, diag: float, steps: list[str]) -> np.ndarray:
    used = np.flatnonzero(np.bincount(f.reshape(-1), minlength=len(v)))
    pairs = cKDTree(v[used], balanced_tree=False, compact_nodes=False).query_pairs(
        tol.merge * diag, output_type="ndarray"
    )
    if len(pairs) == 0:
        return f
    f, n = _weld(f, used[pairs], len(v))
    steps.append(f"merged {count_text(n, 'duplicate vertex', 'duplicate vertices')}")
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
        steps.append(f"collapsed the shortest edge of {count_text(n_collapsed, 'zero-area face')}")
    bad = _repeated(f)
    if bad.any():
        steps.append(f"dropped {count_text(int(bad.sum()), 'degenerate face')} (repeated vertex)")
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
    steps.append(f"dropped {count_text(len(f) - len(first), 'duplicate face')}")
    return f[first], first


@dataclass(frozen=True)
class Edges:
    """Half-edges of ``faces`` grouped by undirected edge. ``h1[i], h2[i]``: the two half-edges
    of the i-th edge with exactly two faces; ``opposite[i]``: they run in opposite directions."""

    he: np.ndarray
    h1: np.ndarray
    h2: np.ndarray
    opposite: np.ndarray
    n_boundary: int
    n_multi: int
    boundary: np.ndarray  # half-edges of the edges with one face


def edges(f: np.ndarray, n_v: int) -> Edges:
    he = half_edges(f)
    und = np.minimum(he[:, 0], he[:, 1]) * n_v + np.maximum(he[:, 0], he[:, 1])
    order = np.argsort(und)
    key = und[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    counts = np.diff(np.r_[starts, len(key)])
    two = starts[counts == 2]
    h1, h2 = order[two], order[two + 1]
    one = order[starts[counts == 1]]
    return Edges(he, h1, h2, he[h1, 0] == he[h2, 1], len(one), int((counts > 2).sum()), one)


def _split_non_manifold(
    v: np.ndarray, f: np.ndarray, steps: list[str], e: Edges
) -> tuple[np.ndarray, np.ndarray, Edges | None]:
    """Give every fan of faces around a vertex its own vertex (``e``: the edge table of
    ``f``). Faces are connected around a vertex only across edges with exactly two faces, so
    edges with more are cut open too."""
    n_f, n_v = len(f), len(v)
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
        steps.append(f"cut {count_text(n_nm_edges, 'non-manifold edge')} (more than two faces)")
    n_split = len(np.unique(owner[order_u][~is_first]))
    steps.append(
        f"split {count_text(n_split, 'non-manifold vertex', 'non-manifold vertices')} into "
        f"{n_split + n_extra}"
    )
    return v, new_id[inv].reshape(-1, 3), None


def orient(v: np.ndarray, f: np.ndarray, steps: list[str], e: Edges | None) -> np.ndarray:
    """Consistent orientation by BFS over manifold edges, then outward by signed volume.
    ``e``: the edge table of ``f`` when already known."""
    n_f = len(f)
    e = edges(f, int(f.max()) + 1) if e is None else e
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
            steps.append(f"reoriented {count_text(n, 'face')} consistently")
    a, b, c = (v[f[:, k]] for k in range(3))
    if np.einsum("ij,ij->i", a - a.mean(0), np.cross(b - a.mean(0), c - a.mean(0))).sum() < 0:
        f = f[:, ::-1].copy()
        steps.append("flipped all faces to face outward (signed volume was negative)")
    return f


def surface_share(v: np.ndarray, f: np.ndarray, e: Edges | None = None) -> float:
    """The share of the area in faces that meet other faces along at least two of their three
    edges: about 1 for any mesh (open, multi-part, non-manifold alike), about 0 for a triangle
    soup, whose triangles share no edges (:data:`MIN_SURFACE_SHARE`). ``e``: the edge table of
    ``f`` where it is at hand (:func:`edges`)."""
    if len(f) == 0:
        return 0.0
    e = edges(f, len(v)) if e is None else e
    # every edge but the one-face (boundary) ones is shared: half-edge 3f+k is face f's
    shared = 3 - np.bincount(e.boundary // 3, minlength=len(f))
    area = triangle_areas(v[f])
    total = float(area.sum())
    return float(area[shared >= 2].sum()) / total if total > 0 else 0.0


def clean(
    v: np.ndarray, f: np.ndarray, steps: list[str]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, Edges | None, float]:
    """Steps 1-4 (all components kept): ``(vertices, faces, origin, edges, surface share)``;
    ``origin [F]`` is the row of ``f`` each face came from; ``edges`` the edge table when
    nothing was split; the :func:`surface_share` of the welded faces, before step 4."""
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
    e = edges(f, len(v))
    share = surface_share(v, f, e)
    v, f, e = _split_non_manifold(v, f, steps, e)
    return v, f, origin[rows], e, share


#: a hole is filled with a fan (instead of reconstructing the mesh) when a disc with the hole's
#: perimeter would cover at most this fraction of the surface area. Measured on test_meshes:
#: bunny <= 0.018, ogre 0.006, suzanne's eyes 0.008; open shells: teapot body 0.16, woody 2.7.
HOLE_AREA_FRACTION = 0.05


def fill_small_holes(
    v: np.ndarray, f: np.ndarray, steps: list[str]
) -> tuple[np.ndarray, np.ndarray] | None:
    """Close every small boundary loop (:data:`HOLE_AREA_FRACTION`) with a fan around a new
    vertex at the loop's centroid, if ``f`` is consistently oriented and its boundary is made
    of simple loops; None if no loop was filled. Large loops stay open."""
    n_v = len(v)
    e = edges(f, n_v)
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
    left = "" if small.all() else f", left {count_text(n_loops - n_fill, 'large opening')}"
    steps.append(
        f"filled {count_text(n_fill, 'hole')} ({count_text(len(bnd), 'boundary edge')}; the "
        f"largest a {100 * frac[small].max():.1f}%-of-area disc) with fans around the hole "
        f"centroids{left}"
    )
    return np.concatenate([v, centre]), np.concatenate([f, fill])


#: when the parts that fit the base budget (:func:`remesh.parts.select_components`) leave more
#: than this share of the surface area out, the whole shape is reconstructed watertight instead
