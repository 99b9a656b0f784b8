"""Numba collapse loop of the self-parameterization (private to ``remesh.maps``).

State layout: see ``remesh.decimation.kernels``. Chart records: collapse ``c`` owns before-records
``b_ptr[c]:b_ptr[c+1]`` and after-records ``a_ptr[c]:a_ptr[c+1]``; record ``r`` names a face
slot (``*_face[r]``) and the UVs of its 3 corners in the slot's corner order (``*_uv[r]`` =
``u0 v0 u1 v1 u2 v2``). A before-record describes the face as it was just before collapse ``c``,
an after-record as it is just after.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .geometry import best_point, lscm_coeffs, signed_area2, stretch, tri_normal, tri_quality
from .kernels import (
    BUDGET,
    DONE,
    HEAP_FULL,
    RECORDS_FULL,
    STALLED,
    _angle_sum,
    _gather,
    _heap_pop,
    _lscm_patch,
    _push_edge,
    _refill,
    tutte_patch,
)

#: why a collapse was rejected; ``st[7 + code]`` counts rejections with ``code``
REJECT_REASONS = (
    "valence", "link", "lscm", "uv-flip", "uv-fold", "normal", "quality-3d", "new-uv",
    "uv-after", "stretch",
)  # fmt: skip


#: squared edge of an equilateral triangle of unit area
_EQ_EDGE2 = 4.0 / np.sqrt(3.0)


@njit(cache=True)
def _unit(n):
    ln = np.sqrt(n[0] ** 2 + n[1] ** 2 + n[2] ** 2)
    return n / ln if ln > 0.0 else n


@njit(cache=True)
def _new_uv(Pn, lf, is_del, m, uv) -> tuple:
    """One-vertex LSCM: UV of the merged vertex (local 0) with the ring fixed."""
    nre = 0.0
    nim = 0.0
    den = 0.0
    for t in range(m):
        if is_del[t]:
            continue
        co = lscm_coeffs(Pn[t, 0], Pn[t, 1], Pn[t, 2])
        kre = 0.0
        kim = 0.0
        ks = -1
        for k in range(3):
            loc = lf[t, k]
            if loc < 2:
                ks = k
            else:
                a, b = co[0, k], co[1, k]
                kre += a * uv[loc, 0] - b * uv[loc, 1]
                kim += b * uv[loc, 0] + a * uv[loc, 1]
        a, b = co[0, ks], co[1, ks]
        nre += a * kre + b * kim
        nim += a * kim - b * kre
        den += a * a + b * b
    if den <= 0.0:
        return False, 0.0, 0.0
    return True, -nre / den, -nim / den


@njit(cache=True)
def _chart_stats(P, lv, lf, m, uv, eps) -> tuple:
    """Validity of a before-chart: ``(code, worst 3D quality, worst UV quality, worst stretch)``;
    code 4 for a flipped or degenerate UV triangle, 5 for a fold-over at vi or vj, else 0."""
    q3 = 1.0
    quv = 1.0
    sb = 1.0
    tuv = np.empty((3, 2))
    for t in range(m):
        a, b, c = uv[lf[t, 0]], uv[lf[t, 1]], uv[lf[t, 2]]
        if signed_area2(a, b, c) <= eps:
            return 4, q3, quv, sb
        quv = min(quv, tri_quality(a, b, c))
        tuv[0], tuv[1], tuv[2] = a, b, c
        p0, p1, p2 = P[lv[lf[t, 0]]], P[lv[lf[t, 1]]], P[lv[lf[t, 2]]]
        sb = max(sb, stretch(p0, p1, p2, tuv))
        q3 = min(q3, tri_quality(p0, p1, p2))
    two_pi = 2.0 * np.pi + 1e-6
    if _angle_sum(uv, lf, m, 0) > two_pi or _angle_sum(uv, lf, m, 1) > two_pi:
        return 5, q3, quv, sb
    return 0, q3, quv, sb


@njit(cache=True)
def _after_check(Pn, lf, is_del, m, uv, uvn, eps, thruv, smax) -> int:
    """Validity of the after-chart with the merged vertex at ``uvn``: 0, 9 (flipped or poor UV
    triangle) or 10 (too much stretch)."""
    c3 = np.empty((3, 2))
    for t in range(m):
        if is_del[t]:
            continue
        for k in range(3):
            if lf[t, k] < 2:
                c3[k] = uvn
            else:
                c3[k] = uv[lf[t, k]]
        if signed_area2(c3[0], c3[1], c3[2]) <= eps or tri_quality(c3[0], c3[1], c3[2]) < thruv:
            return 9
        if stretch(Pn[t, 0], Pn[t, 1], Pn[t, 2], c3) > smax:
            return 10
    return 0


@njit(cache=True)
def _place(P, lv, lf, is_del, n, m, uv, pn, thr3, thruv, smax, eps, fp, ip, fallback) -> tuple:
    """3D and after-chart checks with the merged vertex at ``pn``: ``(code, Pn [m, 3, 3],
    uvn [2])``; code 0 when every check passes (6 normal, 7 quality, 8/9/10 after-chart).
    ``fallback``: when the one-vertex LSCM UV fails, try the mean of the ring."""
    Pn = np.empty((m, 3, 3))
    uvn = np.zeros(2)
    for t in range(m):
        if is_del[t]:
            continue
        for k in range(3):
            if lf[t, k] < 2:
                Pn[t, k] = pn
            else:
                Pn[t, k] = P[lv[lf[t, k]]]
        n_old = _unit(tri_normal(P[lv[lf[t, 0]]], P[lv[lf[t, 1]]], P[lv[lf[t, 2]]]))
        n_new = _unit(tri_normal(Pn[t, 0], Pn[t, 1], Pn[t, 2]))
        if n_old[0] * n_new[0] + n_old[1] * n_new[1] + n_old[2] * n_new[2] < fp[4]:
            return 6, Pn, uvn  # large normal change
        if tri_quality(Pn[t, 0], Pn[t, 1], Pn[t, 2]) < thr3:
            return 7, Pn, uvn
    if not ip[2]:
        return 0, Pn, uvn
    ok, un, vn = _new_uv(Pn, lf, is_del, m, uv)
    uvn[0], uvn[1] = un, vn
    code = _after_check(Pn, lf, is_del, m, uv, uvn, eps, thruv, smax) if ok else 8
    if code and fallback:  # the mean of the ring (inside a convex ring)
        uvn[0], uvn[1] = uv[2:n, 0].mean(), uv[2:n, 1].mean()
        code = _after_check(Pn, lf, is_del, m, uv, uvn, eps, thruv, smax)
    return code, Pn, uvn


@njit(cache=True)
def try_collapse(P, Fc, falive, valive, vf, vfn, Q, vstamp, hc, hv, st, fp, ip, rng,
                 b_ptr, b_face, b_uv, a_ptr, a_face, a_uv, vi, vj) -> int:  # fmt: skip
    """Check and (when every test passes) perform the collapse of edge ``vi -> vj`` into vi.

    Returns 0 on success, else the reason of the rejection (``REJECT_REASONS[code - 1]``).
    """
    if vfn[vi] + vfn[vj] - 4 > ip[1]:
        return 1
    ok, lv, n, lf, slots, is_del, m = _gather(Fc, vf, vfn, vi, vj)
    if not ok:
        return 2
    pi, pj = P[vi], P[vj]
    L = np.sqrt((pi[0] - pj[0]) ** 2 + (pi[1] - pj[1]) ** 2 + (pi[2] - pj[2]) ** 2)
    if L <= 0.0:
        return 3
    code, q3, quv, sb = 3, 1.0, 1.0, 1.0
    eps = fp[5] * L * L
    # a tiny edge (fp[8] of the typical edge length of the current mesh, the surface area
    # fp[9] over the live faces) may use the fallback chart: its patch holds near-degenerate
    # triangles, whose LSCM chart is degenerate too, and they would never go otherwise
    fallback = ip[4] != 0 or L * L < fp[8] * fp[8] * _EQ_EDGE2 * fp[9] / st[1]
    if ip[2]:  # charts are recorded: flatten and check them
        ok, uv = _lscm_patch(P, lv, lf, n, m, L)
        if ok:
            code, q3, quv, sb = _chart_stats(P, lv, lf, m, uv, eps)
        if code and fallback:  # Tutte embedding on a circle (valid in exact arithmetic)
            ok, uv = tutte_patch(P, lv, lf, is_del, n, m)
            eps = fp[5]
            if ok:
                code, q3, quv, sb = _chart_stats(P, lv, lf, m, uv, eps)
        if code:
            return code
    else:  # topology-preserving decimation only: 3D checks
        uv = np.zeros((n, 2))
        for t in range(m):
            q3 = min(q3, tri_quality(P[lv[lf[t, 0]]], P[lv[lf[t, 1]]], P[lv[lf[t, 2]]]))
    _, x, y, z = best_point(Q[vi] + Q[vj], pi, pj, fp[0])
    thr3 = min(fp[2], fp[3] * q3)
    thruv = min(fp[2], fp[3] * quv)
    smax = max(fp[6], fp[7] * sb)
    cand = np.empty((4, 3))  # QEM choice first, then the midpoint and both end points
    cand[0, 0], cand[0, 1], cand[0, 2] = x, y, z
    cand[1] = 0.5 * (pi + pj)
    cand[2] = pi
    cand[3] = pj
    n_try = ip[5] if ip[5] > 0 else 1
    pn, code, Pn, uvn = cand[0].copy(), 0, np.empty((m, 3, 3)), np.zeros(2)
    for ci in range(min(n_try, 4)):
        pn = cand[ci].copy()
        code, Pn, uvn = _place(P, lv, lf, is_del, n, m, uv, pn, thr3, thruv, smax, eps, fp, ip,
                               fallback)  # fmt: skip
        if code == 0:
            break
    if code:
        return code
    # --- commit -------------------------------------------------------------------------------
    c = st[2]
    if ip[2]:
        rb, ra = st[5], st[6]
        for t in range(m):
            b_face[rb] = slots[t]
            for k in range(3):
                b_uv[rb, 2 * k], b_uv[rb, 2 * k + 1] = uv[lf[t, k], 0], uv[lf[t, k], 1]
            rb += 1
            if is_del[t]:
                continue
            a_face[ra] = slots[t]
            for k in range(3):
                if lf[t, k] < 2:
                    a_uv[ra, 2 * k], a_uv[ra, 2 * k + 1] = uvn[0], uvn[1]
                else:
                    a_uv[ra, 2 * k], a_uv[ra, 2 * k + 1] = uv[lf[t, k], 0], uv[lf[t, k], 1]
            ra += 1
        st[5], st[6] = rb, ra
        b_ptr[c + 1], a_ptr[c + 1] = rb, ra
    nd = 0
    for t in range(m):
        s = slots[t]
        if is_del[t]:
            falive[s] = False
            for k in range(3):  # drop s from the fan of its third vertex
                o = Fc[s, k]
                if o != vi and o != vj:
                    w = 0
                    for j in range(vfn[o]):
                        if vf[o, j] != s:
                            vf[o, w] = vf[o, j]
                            w += 1
                    vfn[o] = w
            continue
        for k in range(3):
            if Fc[s, k] == vj:
                Fc[s, k] = vi
        vf[vi, nd] = s
        nd += 1
    vfn[vi] = nd
    vfn[vj] = 0
    valive[vj] = False
    P[vi] = pn
    Q[vi] += Q[vj]
    vstamp[vi] += 1
    st[1] -= 2
    st[2] += 1
    st[3] += 1
    for q in range(2, n):
        _push_edge(P, Q, vstamp, hc, hv, st, fp, rng, vi, lv[q])
    return 0


@njit(cache=True)
def run(P, Fc, falive, valive, vf, vfn, Q, vstamp, hc, hv, st, fp, ip, rng,
        b_ptr, b_face, b_uv, a_ptr, a_face, a_uv, max_pops) -> int:  # fmt: skip
    """Pop and try collapses until the target, a full buffer, a stall or ``max_pops`` pops."""
    valcap = ip[1]
    for _ in range(max_pops):
        if st[1] <= ip[0]:
            return DONE
        if st[0] + valcap + 2 > hc.shape[0]:
            return HEAP_FULL
        if ip[2] and (st[5] + valcap + 2 > b_face.shape[0] or st[6] + valcap > a_face.shape[0]):
            return RECORDS_FULL
        if st[0] == 0:
            if st[3] == 0 or st[4] >= ip[3]:
                return STALLED
            if st[0] + 2 * st[1] > hc.shape[0]:
                return HEAP_FULL
            _refill(P, Fc, falive, Q, vstamp, hc, hv, st, fp, rng)
            continue
        a, b, sa, sb = hv[0, 0], hv[0, 1], hv[0, 2], hv[0, 3]
        st[0] = _heap_pop(hc, hv, st[0])
        if not (valive[a] and valive[b] and vstamp[a] == sa and vstamp[b] == sb):
            continue
        # the checks are symmetric in (a, b): LSCM pinning differs only by a rigid motion
        code = try_collapse(P, Fc, falive, valive, vf, vfn, Q, vstamp, hc, hv, st, fp, ip, rng,
                            b_ptr, b_face, b_uv, a_ptr, a_face, a_uv, a, b)  # fmt: skip
        if code:
            st[7 + code] += 1
    return BUDGET
