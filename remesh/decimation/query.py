"""Numba query walk of the self-parameterization (private to ``remesh.maps``).

A point is a face slot and barycentric coordinates in the slot's corner order. Walking back
over the collapses that touched its face (newest first), the point's UV in the collapse's
after-chart is located in the before-chart, which gives an older face and new barycentric
coordinates, until no older collapse touched the face: then it is a face of the fine mesh.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def face_records(a_ptr: np.ndarray, a_face: np.ndarray, n_coll: int, n_faces: int) -> tuple:
    """CSR of after-records per face slot: ``(ptr [F+1], rec [R], coll [R])``; ``rec[ptr[f]:
    ptr[f+1]]`` are the after-records naming slot ``f``, ascending (so by collapse);
    ``coll[r]`` is the collapse that wrote after-record ``r``."""
    n_rec = a_ptr[n_coll]
    coll = np.empty(n_rec, dtype=np.int64)
    for c in range(n_coll):
        for r in range(a_ptr[c], a_ptr[c + 1]):
            coll[r] = c
    cnt = np.zeros(n_faces + 1, dtype=np.int64)
    for r in range(n_rec):
        cnt[a_face[r] + 1] += 1
    ptr = np.cumsum(cnt)
    fill = ptr[:-1].copy()
    rec = np.empty(n_rec, dtype=np.int64)
    for r in range(n_rec):
        f = a_face[r]
        rec[fill[f]] = r
        fill[f] += 1
    return ptr, rec, coll


@njit(cache=True)
def _bary2(u, v, t) -> tuple:
    """Barycentric coordinates of (u, v) in the UV triangle ``t = [u0 v0 u1 v1 u2 v2]``."""
    d = (t[2] - t[0]) * (t[5] - t[1]) - (t[3] - t[1]) * (t[4] - t[0])
    if d == 0.0:
        return -1e300, 0.0, 0.0
    l1 = ((u - t[0]) * (t[5] - t[1]) - (v - t[1]) * (t[4] - t[0])) / d
    l2 = ((t[2] - t[0]) * (v - t[1]) - (t[3] - t[1]) * (u - t[0])) / d
    return 1.0 - l1 - l2, l1, l2


@njit(cache=True)
def locate(slot, bary, f_ptr, f_rec, a_coll, a_uv, b_ptr, b_face, b_uv, n_coll) -> tuple:
    """``slot [N]``, ``bary [N, 3]`` at the end of decimation -> fine face ``[N]``,
    barycentric ``[N, 3]`` (non-negative, summing to 1) at the start, and the most negative
    barycentric weight snapped on the way (0 when every point fell inside a chart triangle)."""
    n = slot.shape[0]
    out_f = np.empty(n, dtype=np.int64)
    out_b = np.empty((n, 3))
    worst = 0.0
    for i in range(n):
        f = slot[i]
        b0, b1, b2 = bary[i, 0], bary[i, 1], bary[i, 2]
        t_max = n_coll
        while True:
            lo, hi = f_ptr[f], f_ptr[f + 1]
            while lo < hi:  # first record of f with collapse >= t_max
                mid = (lo + hi) >> 1
                if a_coll[f_rec[mid]] < t_max:
                    lo = mid + 1
                else:
                    hi = mid
            if lo == f_ptr[f]:
                break
            r = f_rec[lo - 1]
            c = a_coll[r]
            u = b0 * a_uv[r, 0] + b1 * a_uv[r, 2] + b2 * a_uv[r, 4]
            v = b0 * a_uv[r, 1] + b1 * a_uv[r, 3] + b2 * a_uv[r, 5]
            best = -1e308
            bf = -1
            c0, c1, c2 = 1.0, 0.0, 0.0
            for rr in range(b_ptr[c], b_ptr[c + 1]):
                l0, l1, l2 = _bary2(u, v, b_uv[rr])
                s = min(l0, min(l1, l2))
                if s > best:
                    best, bf, c0, c1, c2 = s, rr, l0, l1, l2
            worst = min(worst, best)
            c0, c1, c2 = max(c0, 0.0), max(c1, 0.0), max(c2, 0.0)
            tot = c0 + c1 + c2
            if tot <= 0.0:
                c0, c1, c2, tot = 1.0, 1.0, 1.0, 3.0
            b0, b1, b2 = c0 / tot, c1 / tot, c2 / tot
            f = b_face[bf]
            t_max = c
        out_f[i] = f
        out_b[i, 0], out_b[i, 1], out_b[i, 2] = b0, b1, b2
    return out_f, out_b, worst
