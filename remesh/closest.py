"""Exact closest triangle of a mesh for many query points (numba, uniform grid).

Used by :mod:`remesh.hierarchy` to map each uploaded face to the remeshed face that holds the
closest surface point to its centroid (nearest face *centre* picks the right face only 70-90% of
the time, DESIGN.md item 7).

Method: face bounding boxes are binned into a uniform grid (cell size about the median face
extent; each face is listed in every cell its box overlaps). A query visits cells in Chebyshev
shells around its own cell, skips cells whose box is farther than the best distance so far, scores
the listed triangles with the exact point-triangle distance, and stops after shell ``s`` once
``s * h + w`` (``w`` the distance from the point to the nearest wall of its own cell: a lower
bound on the distance to any cell of the next shell) reaches the best distance.
A triangle closer than the best has its closest point inside its box, hence in a visited cell, so
the answer is exact. Ties go to the smaller face id.

Why not ``point_cloud_utils.closest_points_on_mesh`` (a dependency already): measured by
``benchmarks/closest.py`` (``benchmarks/results/closest.txt``: 50k points x 82k faces, 2 cores)
it gives the same distances (to 2e-16) but takes 0.47 s against 0.31 s here, and it breaks the
ties between faces that share the closest point (8.6% of those points) arbitrarily, where the
input -> remeshed map must be the same on every run and machine.
"""

from __future__ import annotations

import logging

import numpy as np
from numba import njit

__all__ = ["closest_faces", "warmup"]

log = logging.getLogger(__name__)


@njit(cache=True, nogil=True)
def _tri_d2(p: np.ndarray, t: np.ndarray) -> float:  # pragma: no cover - numba
    """Squared distance from ``p [3]`` to triangle ``t [3, 3]`` by Voronoi regions (Ericson,
    Real-Time Collision Detection, 5.1.5). Degenerate triangles end in a vertex or edge region, or
    in their nearest corner, so the result is always finite."""
    ab0, ab1, ab2 = t[1, 0] - t[0, 0], t[1, 1] - t[0, 1], t[1, 2] - t[0, 2]
    ac0, ac1, ac2 = t[2, 0] - t[0, 0], t[2, 1] - t[0, 1], t[2, 2] - t[0, 2]
    ap0, ap1, ap2 = p[0] - t[0, 0], p[1] - t[0, 1], p[2] - t[0, 2]
    bp0, bp1, bp2 = p[0] - t[1, 0], p[1] - t[1, 1], p[2] - t[1, 2]
    cp0, cp1, cp2 = p[0] - t[2, 0], p[1] - t[2, 1], p[2] - t[2, 2]
    d1 = ab0 * ap0 + ab1 * ap1 + ab2 * ap2
    d2 = ac0 * ap0 + ac1 * ap1 + ac2 * ap2
    d3 = ab0 * bp0 + ab1 * bp1 + ab2 * bp2
    d4 = ac0 * bp0 + ac1 * bp1 + ac2 * bp2
    d5 = ab0 * cp0 + ab1 * cp1 + ab2 * cp2
    d6 = ac0 * cp0 + ac1 * cp1 + ac2 * cp2
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    if d1 <= 0.0 and d2 <= 0.0:  # vertex a
        return ap0 * ap0 + ap1 * ap1 + ap2 * ap2
    if d3 >= 0.0 and d4 <= d3:  # vertex b
        return bp0 * bp0 + bp1 * bp1 + bp2 * bp2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0 and d1 - d3 > 0.0:  # edge ab
        s = d1 / (d1 - d3)
        x0, x1, x2 = ap0 - s * ab0, ap1 - s * ab1, ap2 - s * ab2
        return x0 * x0 + x1 * x1 + x2 * x2
    if d6 >= 0.0 and d5 <= d6:  # vertex c
        return cp0 * cp0 + cp1 * cp1 + cp2 * cp2
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0 and d2 - d6 > 0.0:  # edge ac
        s = d2 / (d2 - d6)
        x0, x1, x2 = ap0 - s * ac0, ap1 - s * ac1, ap2 - s * ac2
        return x0 * x0 + x1 * x1 + x2 * x2
    e43, e56 = d4 - d3, d5 - d6
    if va <= 0.0 and e43 >= 0.0 and e56 >= 0.0 and e43 + e56 > 0.0:  # edge bc
        s = e43 / (e43 + e56)
        x0 = bp0 - s * (t[2, 0] - t[1, 0])
        x1 = bp1 - s * (t[2, 1] - t[1, 1])
        x2 = bp2 - s * (t[2, 2] - t[1, 2])
        return x0 * x0 + x1 * x1 + x2 * x2
    den = va + vb + vc
    if den > 0.0:  # interior
        v = vb / den
        w = vc / den
        x0, x1, x2 = ap0 - ab0 * v - ac0 * w, ap1 - ab1 * v - ac1 * w, ap2 - ab2 * v - ac2 * w
        return x0 * x0 + x1 * x1 + x2 * x2
    da = ap0 * ap0 + ap1 * ap1 + ap2 * ap2
    db = bp0 * bp0 + bp1 * bp1 + bp2 * bp2
    dc = cp0 * cp0 + cp1 * cp1 + cp2 * cp2
    return min(da, db, dc)


@njit(cache=True, nogil=True)
def _boxes(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - numba
    """Bounding boxes ``(lo [F, 3], hi [F, 3])`` of triangles ``tri [F, 3, 3]``."""
    lo = np.empty((len(tri), 3))
    hi = np.empty((len(tri), 3))
    for f in range(len(tri)):
        for a in range(3):
            x0, x1, x2 = tri[f, 0, a], tri[f, 1, a], tri[f, 2, a]
            lo[f, a] = min(x0, x1, x2)
            hi[f, a] = max(x0, x1, x2)
    return lo, hi


@njit(cache=True, nogil=True)
def _bin_faces(
    lo: np.ndarray, hi: np.ndarray, dims: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - numba
    """CSR ``(indptr [C+1], faces)`` of the faces listed in each cell; face ``f`` covers the
    cells ``lo[f] <= (i, j, k) <= hi[f]`` (inclusive)."""
    n_cells = dims[0] * dims[1] * dims[2]
    count = np.zeros(n_cells + 1, dtype=np.int64)
    for f in range(len(lo)):
        for i in range(lo[f, 0], hi[f, 0] + 1):
            for j in range(lo[f, 1], hi[f, 1] + 1):
                for k in range(lo[f, 2], hi[f, 2] + 1):
                    count[(i * dims[1] + j) * dims[2] + k + 1] += 1
    for c in range(n_cells):
        count[c + 1] += count[c]
    fill = count[:-1].copy()
    out = np.empty(count[-1], dtype=np.int64)
    for f in range(len(lo)):
        for i in range(lo[f, 0], hi[f, 0] + 1):
            for j in range(lo[f, 1], hi[f, 1] + 1):
                for k in range(lo[f, 2], hi[f, 2] + 1):
                    c = (i * dims[1] + j) * dims[2] + k
                    out[fill[c]] = f
                    fill[c] += 1
    return count, out


@njit(cache=True, nogil=True)
def _query(
    p: np.ndarray,
    tri: np.ndarray,
    origin: np.ndarray,
    h: float,
    dims: np.ndarray,
    indptr: np.ndarray,
    cell_faces: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - numba
    """Best face and squared distance for each point (module docstring)."""
    n = len(p)
    face = np.full(n, -1, dtype=np.int64)
    best = np.full(n, np.inf)
    for q in range(n):
        c = np.empty(3, dtype=np.int64)
        for a in range(3):
            c[a] = np.int64(np.floor((p[q, a] - origin[a]) / h))
        s_min, s_max = 0, 0  # shells before s_min / after s_max hold no cell of the grid
        wall = np.inf  # distance from the point to the nearest wall of its own cell
        for a in range(3):
            s_min = max(s_min, -c[a], c[a] - (dims[a] - 1))
            s_max = max(s_max, abs(c[a]), abs(dims[a] - 1 - c[a]))
            below = p[q, a] - (origin[a] + c[a] * h)
            wall = min(wall, below, h - below)
        wall = max(wall, 0.0)
        b2, bf = np.inf, np.int64(-1)
        s = s_min
        while s <= s_max:
            for di in range(max(-s, -c[0]), min(s, dims[0] - 1 - c[0]) + 1):
                i = c[0] + di
                for dj in range(max(-s, -c[1]), min(s, dims[1] - 1 - c[1]) + 1):
                    j = c[1] + dj
                    if abs(di) == s or abs(dj) == s:  # on a side of the shell: the whole column
                        k_lo, k_hi, k_step = max(-s, -c[2]), min(s, dims[2] - 1 - c[2]), 1
                    else:  # inside: only the top and bottom cells
                        k_lo, k_hi, k_step = -s, s, max(2 * s, 1)
                    for dk in range(k_lo, k_hi + 1, k_step):
                        k = c[2] + dk
                        if k < 0 or k >= dims[2]:
                            continue
                        # squared distance from the point to the cell box
                        g2 = 0.0
                        for a, ia in ((0, i), (1, j), (2, k)):
                            lo_a = origin[a] + ia * h
                            x = p[q, a]
                            if x < lo_a:
                                g2 += (lo_a - x) ** 2
                            elif x > lo_a + h:
                                g2 += (x - lo_a - h) ** 2
                        if g2 > b2:
                            continue
                        cell = (i * dims[1] + j) * dims[2] + k
                        for m in range(indptr[cell], indptr[cell + 1]):
                            g = cell_faces[m]
                            d2 = _tri_d2(p[q], tri[g])
                            if d2 < b2 or (d2 == b2 and g < bf):
                                b2, bf = d2, g
            if s * h + wall >= np.sqrt(b2):  # every cell of shell s + 1 is farther
                break
            s += 1
        face[q], best[q] = bf, b2
    return face, best


@njit(cache=True, nogil=True)
def _brute(p: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
    """Best face and squared distance of each point over all triangles (far-away points)."""
    face = np.zeros(len(p), dtype=np.int64)
    best = np.full(len(p), np.inf)
    for q in range(len(p)):
        for g in range(len(tri)):
            d2 = _tri_d2(p[q], tri[g])
            if d2 < best[q]:
                best[q], face[q] = d2, g
    return face, best


def _grid(tri: np.ndarray) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, np.ndarray]:
    """``(origin [3], h, dims [3], indptr, cell_faces)`` for triangles ``tri [F, 3, 3]``."""
    lo_xyz, hi_xyz = _boxes(tri)  # [F, 3] each
    origin = lo_xyz.min(axis=0)
    extent = np.maximum(hi_xyz.max(axis=0) - origin, 1e-300)
    h = float(np.median((hi_xyz - lo_xyz).max(axis=1)))
    # not too many cells (<= 4 F), and not a zero size
    h = max(h, float(np.prod(extent) / (4.0 * len(tri))) ** (1.0 / 3.0), float(extent.max()) / 1e4)
    while True:
        dims = np.maximum(np.floor(extent / h).astype(np.int64) + 1, 1)
        lo = np.clip(np.floor((lo_xyz - origin) / h).astype(np.int64), 0, dims - 1)
        hi = np.clip(np.floor((hi_xyz - origin) / h).astype(np.int64), 0, dims - 1)
        listed = int(np.prod(hi - lo + 1, axis=1).sum())
        if listed <= 64 * len(tri) + 1024:
            break
        h *= 2.0  # a few huge faces: coarser cells
    indptr, cell_faces = _bin_faces(lo, hi, dims)
    return origin, h, dims, indptr, cell_faces


def closest_faces(
    points: np.ndarray, vertices: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Exact closest triangle for each of ``points: [N, 3]`` on the mesh ``faces: [F, 3] int64``
    over ``vertices: [V, 3]``. Returns ``(face [N] int64, dist [N] float64)``; ties go to the
    smaller face id. Faces need not form a closed or even connected mesh. A point with a NaN or
    infinite coordinate gets face 0 at distance ``inf``; points more than a million grid widths
    away are scored against every face."""
    p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        raise ValueError("closest_faces needs at least one face")
    tri = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64)[f])  # [F, 3, 3]
    origin, h, dims, indptr, cell_faces = _grid(tri)
    span = float(dims.max()) * h
    finite = np.isfinite(p).all(axis=1)
    far = np.zeros(len(p), dtype=bool)
    far[finite] = (np.abs(p[finite] - origin) > 1e6 * span).any(axis=1)
    near = finite & ~far
    face = np.zeros(len(p), dtype=np.int64)
    d2 = np.full(len(p), np.inf)
    if near.all():
        face, d2 = _query(p, tri, origin, h, dims, indptr, cell_faces)
    else:  # non-finite points keep face 0 at infinite distance; far ones are brute-forced
        face[near], d2[near] = _query(p[near], tri, origin, h, dims, indptr, cell_faces)
        if far.any():
            face[far], d2[far] = _brute(np.ascontiguousarray(p[far]), tri)
        if not finite.all():
            log.warning(
                "closest_faces: %d non-finite points mapped to face 0", int((~finite).sum())
            )
    log.debug("closest_faces: %d points, %d faces, grid %s, h=%.3g", len(p), len(f), dims, h)
    return face, np.sqrt(d2)


def warmup() -> None:
    """Compile (or load from the numba cache) the kernels; call at service start."""
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    closest_faces(np.zeros((1, 3)), v, np.array([[0, 1, 2]]))
