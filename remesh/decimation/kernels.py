"""Numba kernels of the edge-collapse self-parameterization (private to ``remesh.maps``).

All state lives in arrays owned by the caller, so the collapse loop runs in bounded chunks
(``run(..., max_pops)``) and the caller can check its deadline and grow buffers in between.

``st [20] int64`` counters: 0 heap size, 1 live faces, 2 collapses done, 3 collapses since the
last heap refill, 4 refill rounds, 5 before-chart records, 6 after-chart records, 8..17
rejections by reason (``remesh.decimation.collapse.REJECT_REASONS``).
``fp [10] f64``: lam (edge-length term), sigma (order perturbation), quality floor, relative
quality factor, normal dot floor, zero, stretch floor, relative stretch factor, tiny-edge share
(of the typical edge: fallback chart below it), surface area of the input.
``ip [6] int64``: target faces, valence cap, record (0/1), max refill rounds, fallback chart
(0/1), merged-vertex positions to try (1..4).
``rng [1] uint64``: xorshift state (seeded by the caller).
Heap entries: ``hc [cap]`` cost, ``hv [cap, 4]`` = (a, b, stamp of a, stamp of b).

Numba caches each jitted entry point (``collapse.run``, ``query.locate``, ...) by its
own file only; the helpers it calls are compiled into that cache. After editing this file, also
touch ``collapse.py`` and ``query.py`` (or clear ``remesh/decimation/__pycache__``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .geometry import (
    best_point,
    cholesky_solve,
    lscm_coeffs,
    tri_normal,
)

DONE, BUDGET, HEAP_FULL, RECORDS_FULL, STALLED = 0, 1, 2, 3, 4


@njit(cache=True)
def _rand(rng: np.ndarray) -> float:
    x = rng[0]
    x ^= x << np.uint64(13)
    x ^= x >> np.uint64(7)
    x ^= x << np.uint64(17)
    rng[0] = x
    return float(x >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def _heap_push(hc, hv, n, cost, a, b, sa, sb) -> int:
    i = n
    while i > 0:
        p = (i - 1) >> 1
        if hc[p] <= cost:
            break
        hc[i] = hc[p]
        hv[i, :] = hv[p, :]
        i = p
    hc[i] = cost
    hv[i, 0], hv[i, 1], hv[i, 2], hv[i, 3] = a, b, sa, sb
    return n + 1


@njit(cache=True)
def _heap_pop(hc, hv, n) -> int:
    """Removes the minimum (caller read it at index 0). Returns the new size."""
    n -= 1
    cost = hc[n]
    a, b, sa, sb = hv[n, 0], hv[n, 1], hv[n, 2], hv[n, 3]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= n:
            break
        if c + 1 < n and hc[c + 1] < hc[c]:
            c += 1
        if hc[c] >= cost:
            break
        hc[i] = hc[c]
        hv[i, :] = hv[c, :]
        i = c
    if n > 0:
        hc[i] = cost
        hv[i, 0], hv[i, 1], hv[i, 2], hv[i, 3] = a, b, sa, sb
    return n


@njit(cache=True)
def _push_edge(P, Q, vstamp, hc, hv, st, fp, rng, a, b) -> None:
    cost = best_point(Q[a] + Q[b], P[a], P[b], fp[0])[0]
    cost *= 1.0 + fp[1] * _rand(rng)
    st[0] = _heap_push(hc, hv, st[0], cost, a, b, vstamp[a], vstamp[b])


@njit(cache=True)
def init_quadrics(P: np.ndarray, Fc: np.ndarray) -> np.ndarray:
    """``[V, 10]`` area-weighted plane quadrics (weights normalised by the mean face area)."""
    n_f = Fc.shape[0]
    Q = np.zeros((P.shape[0], 10))
    areas = np.empty(n_f)
    planes = np.zeros((n_f, 4))
    for f in range(n_f):
        n = tri_normal(P[Fc[f, 0]], P[Fc[f, 1]], P[Fc[f, 2]])
        ln = np.sqrt(n[0] ** 2 + n[1] ** 2 + n[2] ** 2)
        areas[f] = 0.5 * ln
        if ln > 0.0:
            n /= ln
            planes[f, :3] = n
            planes[f, 3] = -(n[0] * P[Fc[f, 0], 0] + n[1] * P[Fc[f, 0], 1] + n[2] * P[Fc[f, 0], 2])
    mean = max(areas.mean(), 1e-300)
    for f in range(n_f):
        w = areas[f] / mean
        a, b, c, d = planes[f, 0], planes[f, 1], planes[f, 2], planes[f, 3]
        q = np.array([a * a, a * b, a * c, a * d, b * b, b * c, b * d, c * c, c * d, d * d]) * w
        for k in range(3):
            Q[Fc[f, k]] += q
    return Q


@njit(cache=True)
def _refill(P, Fc, falive, Q, vstamp, hc, hv, st, fp, rng) -> None:
    for f in range(Fc.shape[0]):
        if falive[f]:
            for k in range(3):
                a, b = Fc[f, k], Fc[f, (k + 1) % 3]
                if a < b:
                    _push_edge(P, Q, vstamp, hc, hv, st, fp, rng, a, b)
    st[3] = 0
    st[4] += 1


@njit(cache=True)
def _lscm_patch(P, lv, lf, n, m, L) -> tuple:
    """LSCM of the patch with local vertex 0 at (0,0) and 1 at (L,0). Returns ``(ok, uv [n,2])``."""
    nu = 2 * (n - 2)
    M = np.zeros((nu, nu))
    r = np.zeros(nu)
    uv = np.zeros((n, 2))
    uv[1, 0] = L
    idx = np.empty(6, dtype=np.int64)
    cre = np.empty(6)
    cim = np.empty(6)
    for t in range(m):
        co = lscm_coeffs(P[lv[lf[t, 0]]], P[lv[lf[t, 1]]], P[lv[lf[t, 2]]])
        if co[3, 0] <= 0.0:
            return False, uv
        kre = 0.0
        kim = 0.0
        for k in range(3):
            a, b = co[0, k], co[1, k]
            loc = lf[t, k]
            if loc < 2:
                kre += a * uv[loc, 0] - b * uv[loc, 1]
                kim += b * uv[loc, 0] + a * uv[loc, 1]
                idx[2 * k] = -1
                idx[2 * k + 1] = -1
            else:
                idx[2 * k], idx[2 * k + 1] = 2 * (loc - 2), 2 * (loc - 2) + 1
                cre[2 * k], cre[2 * k + 1] = a, -b
                cim[2 * k], cim[2 * k + 1] = b, a
        for p in range(6):
            ip_ = idx[p]
            if ip_ < 0:
                continue
            r[ip_] -= cre[p] * kre + cim[p] * kim
            for q in range(6):
                iq = idx[q]
                if iq >= 0:
                    M[ip_, iq] += cre[p] * cre[q] + cim[p] * cim[q]
    if not cholesky_solve(M, r):
        return False, uv
    for loc in range(2, n):
        uv[loc, 0] = r[2 * (loc - 2)]
        uv[loc, 1] = r[2 * (loc - 2) + 1]
    return True, uv


@njit(cache=True)
def _angle_sum(uv, lf, m, loc) -> float:
    s = 0.0
    for t in range(m):
        for k in range(3):
            if lf[t, k] == loc:
                a, b, c = uv[lf[t, k]], uv[lf[t, (k + 1) % 3]], uv[lf[t, (k + 2) % 3]]
                ux, uy, vx, vy = b[0] - a[0], b[1] - a[1], c[0] - a[0], c[1] - a[1]
                s += np.arctan2(ux * vy - uy * vx, ux * vx + uy * vy)
    return s


@njit(cache=True)
def _gather(Fc, vf, vfn, vi, vj):
    """Local patch of edge (vi, vj): ``(ok, lv [n], n, lf [m, 3], slots [m], is_del [m], m)``.
    Local vertex 0 is vi, 1 is vj; ``ok`` is False when the link condition fails."""
    di, dj = vfn[vi], vfn[vj]
    cap = di + dj
    lv = np.empty(cap, dtype=np.int64)
    mark = np.zeros(cap, dtype=np.int64)
    lf = np.empty((cap, 3), dtype=np.int64)
    slots = np.empty(cap, dtype=np.int64)
    is_del = np.zeros(cap, dtype=np.bool_)
    lv[0], lv[1] = vi, vj
    n, m, n_del = 2, 0, 0
    for side in range(2):
        v = vi if side == 0 else vj
        for j in range(vfn[v]):
            f = vf[v, j]
            has_i = Fc[f, 0] == vi or Fc[f, 1] == vi or Fc[f, 2] == vi
            has_j = Fc[f, 0] == vj or Fc[f, 1] == vj or Fc[f, 2] == vj
            if side == 1 and has_i:
                continue  # already taken from vi's fan
            slots[m] = f
            if has_i and has_j:
                is_del[m] = True
                n_del += 1
            for k in range(3):
                g = Fc[f, k]
                loc = -1
                for q in range(n):
                    if lv[q] == g:
                        loc = q
                        break
                if loc < 0:
                    loc = n
                    lv[n] = g
                    n += 1
                lf[m, k] = loc
                mark[loc] |= 1 << side
            m += 1
    common = 0
    for q in range(2, n):
        if mark[q] == 3:
            common += 1
    ok = n_del == 2 and common == 2 and n - 2 == di + dj - 4
    return ok, lv, n, lf, slots, is_del, m


@njit(cache=True)
def tutte_patch(P, lv, lf, is_del, n, m) -> tuple:
    """Fallback flattening, valid by Tutte's theorem: the patch boundary (local 2..n-1) on the
    unit circle by 3D arc length, vi and vj (local 0, 1) at the mean of their neighbours.
    Returns ``(ok, uv [n, 2])``."""
    nxt = np.full(n, -1, dtype=np.int64)
    for t in range(m):
        if is_del[t]:
            continue
        for k in range(3):
            a, b = lf[t, k], lf[t, (k + 1) % 3]
            if a >= 2 and b >= 2:
                nxt[a] = b
    uv = np.zeros((n, 2))
    order = np.empty(n - 2, dtype=np.int64)
    cum = np.zeros(n - 1)
    cur = 2
    for q in range(n - 2):
        if cur < 0:
            return False, uv
        order[q] = cur
        b = nxt[cur]
        if b < 0:
            return False, uv
        d = P[lv[b]] - P[lv[cur]]
        cum[q + 1] = cum[q] + np.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
        cur = b
    if cur != 2 or cum[n - 2] <= 0.0:
        return False, uv
    for q in range(n - 2):
        ang = 2.0 * np.pi * cum[q] / cum[n - 2]
        uv[order[q], 0] = np.cos(ang)
        uv[order[q], 1] = np.sin(ang)
    # uniform weights: deg_i x_i - [i~j] x_j = sum of ring neighbours, same for j
    s = np.zeros((2, 2))
    deg = np.zeros(2)
    for t in range(m):
        for k in range(3):
            a = lf[t, k]
            if a < 2:
                b = lf[t, (k + 1) % 3]  # each directed edge a->b once per face
                if b >= 2:
                    s[a] += uv[b]
                deg[a] += 1.0
    a00, a01, a11 = deg[0], -1.0, deg[1]
    det = a00 * a11 - a01 * a01
    if det <= 0.0:
        return False, uv
    for c in range(2):
        r0, r1 = s[0, c], s[1, c]
        uv[0, c] = (a11 * r0 - a01 * r1) / det
        uv[1, c] = (a00 * r1 - a01 * r0) / det
    return True, uv
