"""Small numba geometry helpers of the edge-collapse decimator (private to ``remesh.maps``).

Quadrics are stored as 10 floats ``[a2, ab, ac, ad, b2, bc, bd, c2, cd, d2]`` of the symmetric
4x4 matrix ``sum w * [n; d][n; d]^T`` of the planes ``n . x + d = 0``.

Numba caches each jitted entry point (``collapse.run``, ``query.locate``, ...) by its
own file only; the helpers it calls are compiled into that cache. After editing this file, also
touch ``collapse.py`` and ``query.py`` (or clear ``remesh/decimation/__pycache__``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_SQRT3x4 = 4.0 * np.sqrt(3.0)


@njit(cache=True)
def tri_quality(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> float:
    """``4 sqrt(3) area / sum of squared edges`` of a 2D or 3D triangle: 1 equilateral, 0 flat."""
    s = 0.0
    for k in range(p0.shape[0]):
        s += (p1[k] - p0[k]) ** 2 + (p2[k] - p1[k]) ** 2 + (p0[k] - p2[k]) ** 2
    if s <= 0.0:
        return 0.0
    if p0.shape[0] == 2:
        a = 0.5 * abs(signed_area2(p0, p1, p2))
    else:
        n = tri_normal(p0, p1, p2)
        a = 0.5 * np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    return _SQRT3x4 * a / s


@njit(cache=True)
def tri_normal(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """Unnormalised normal ``(p1 - p0) x (p2 - p0)`` (length = twice the area)."""
    ax, ay, az = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    bx, by, bz = p2[0] - p0[0], p2[1] - p0[1], p2[2] - p0[2]
    out = np.empty(3)
    out[0] = ay * bz - az * by
    out[1] = az * bx - ax * bz
    out[2] = ax * by - ay * bx
    return out


@njit(cache=True)
def signed_area2(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """Twice the signed area of the 2D triangle ``(a, b, c)`` (positive when CCW)."""
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


@njit(cache=True)
def local_frame(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> tuple[float, float, float]:
    """Isometric 2D coordinates of a 3D triangle: ``p0 -> (0,0)``, ``p1 -> (x1,0)``,
    ``p2 -> (x2,y2)`` with ``y2 >= 0``. Returns ``(x1, x2, y2)``."""
    ex, ey, ez = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    fx, fy, fz = p2[0] - p0[0], p2[1] - p0[1], p2[2] - p0[2]
    x1 = np.sqrt(ex * ex + ey * ey + ez * ez)
    if x1 <= 0.0:
        return 0.0, 0.0, 0.0
    x2 = (ex * fx + ey * fy + ez * fz) / x1
    cx, cy, cz = ey * fz - ez * fy, ez * fx - ex * fz, ex * fy - ey * fx
    y2 = np.sqrt(cx * cx + cy * cy + cz * cz) / x1
    return x1, x2, y2


@njit(cache=True)
def lscm_coeffs(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """``[4, 3]``: rows ``(a_k, b_k)`` of the complex LSCM weights ``W_k = z_{k+2} - z_{k+1}``
    of the triangle's isometric local coordinates ``z_k``, scaled by ``1/sqrt(2 area)``; row 3
    holds twice the area. The conformal residual of a map ``U_k = u_k + i v_k`` is
    ``sum_k W_k U_k`` (zero for similarities)."""
    x1, x2, y2 = local_frame(p0, p1, p2)
    out = np.zeros((4, 3))
    a2 = x1 * y2
    out[3, 0] = a2
    if a2 <= 0.0:
        return out
    w = 1.0 / np.sqrt(a2)
    zx = (0.0, x1, x2)
    zy = (0.0, 0.0, y2)
    for k in range(3):
        k1 = (k + 1) % 3
        k2 = (k + 2) % 3
        out[0, k] = (zx[k2] - zx[k1]) * w
        out[1, k] = (zy[k2] - zy[k1]) * w
    return out


@njit(cache=True)
def cholesky_solve(m: np.ndarray, rhs: np.ndarray) -> bool:
    """Solve ``m x = rhs`` in place (``rhs`` becomes ``x``) for symmetric positive definite
    ``m [n, n]`` (destroyed). Returns False when ``m`` is not positive definite."""
    n = m.shape[0]
    for j in range(n):
        s = m[j, j]
        for k in range(j):
            s -= m[j, k] * m[j, k]
        if s <= 1e-300:
            return False
        d = np.sqrt(s)
        m[j, j] = d
        for i in range(j + 1, n):
            t = m[i, j]
            for k in range(j):
                t -= m[i, k] * m[j, k]
            m[i, j] = t / d
    for i in range(n):
        t = rhs[i]
        for k in range(i):
            t -= m[i, k] * rhs[k]
        rhs[i] = t / m[i, i]
    for i in range(n - 1, -1, -1):
        t = rhs[i]
        for k in range(i + 1, n):
            t -= m[k, i] * rhs[k]
        rhs[i] = t / m[i, i]
    return True


@njit(cache=True)
def quadric_eval(q: np.ndarray, x: float, y: float, z: float) -> float:
    """``[x y z 1] Q [x y z 1]^T`` of a 10-float quadric."""
    return (
        q[0] * x * x + 2.0 * q[1] * x * y + 2.0 * q[2] * x * z + 2.0 * q[3] * x
        + q[4] * y * y + 2.0 * q[5] * y * z + 2.0 * q[6] * y
        + q[7] * z * z + 2.0 * q[8] * z + q[9]
    )  # fmt: skip


@njit(cache=True)
def best_point(q: np.ndarray, pa: np.ndarray, pb: np.ndarray, lam: float) -> tuple:
    """Collapse target of edge ``(pa, pb)`` under quadric ``q``: the cheapest of the optimal
    point (when well conditioned and near the edge), both end points and the midpoint.
    Returns ``(cost, x, y, z)``; ``cost`` adds ``lam * |pa - pb|^2``."""
    ll = (pa[0] - pb[0]) ** 2 + (pa[1] - pb[1]) ** 2 + (pa[2] - pb[2]) ** 2
    mx, my, mz = 0.5 * (pa[0] + pb[0]), 0.5 * (pa[1] + pb[1]), 0.5 * (pa[2] + pb[2])
    best = quadric_eval(q, mx, my, mz)
    bx, by, bz = mx, my, mz
    c = quadric_eval(q, pa[0], pa[1], pa[2])
    if c < best:
        best, bx, by, bz = c, pa[0], pa[1], pa[2]
    c = quadric_eval(q, pb[0], pb[1], pb[2])
    if c < best:
        best, bx, by, bz = c, pb[0], pb[1], pb[2]
    a00, a01, a02, a11, a12, a22 = q[0], q[1], q[2], q[4], q[5], q[7]
    det = (
        a00 * (a11 * a22 - a12 * a12)
        - a01 * (a01 * a22 - a12 * a02)
        + a02 * (a01 * a12 - a11 * a02)
    )
    tr = (a00 + a11 + a22) / 3.0
    if tr > 0.0 and abs(det) > 1e-6 * tr * tr * tr:
        r0, r1, r2 = -q[3], -q[6], -q[8]
        x = (r0 * (a11 * a22 - a12 * a12) - a01 * (r1 * a22 - a12 * r2)
             + a02 * (r1 * a12 - a11 * r2)) / det  # fmt: skip
        y = (a00 * (r1 * a22 - a12 * r2) - r0 * (a01 * a22 - a12 * a02)
             + a02 * (a01 * r2 - r1 * a02)) / det  # fmt: skip
        z = (a00 * (a11 * r2 - r1 * a12) - a01 * (a01 * r2 - r1 * a02)
             + r0 * (a01 * a12 - a11 * a02)) / det  # fmt: skip
        if (x - mx) ** 2 + (y - my) ** 2 + (z - mz) ** 2 <= ll:
            c = quadric_eval(q, x, y, z)
            if c < best:
                best, bx, by, bz = c, x, y, z
    return max(best, 0.0) + lam * ll, bx, by, bz


@njit(cache=True)
def stretch(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, uv: np.ndarray) -> float:
    """Anisotropy ``s_max / s_min`` of the affine map from the UV triangle ``uv [3, 2]`` to the
    3D triangle ``(p0, p1, p2)`` (1 for a similarity, inf when degenerate)."""
    x1, x2, y2 = local_frame(p0, p1, p2)
    a00, a01 = uv[1, 0] - uv[0, 0], uv[2, 0] - uv[0, 0]
    a10, a11 = uv[1, 1] - uv[0, 1], uv[2, 1] - uv[0, 1]
    det_u = a00 * a11 - a01 * a10
    det_x = x1 * y2
    if det_u == 0.0 or det_x <= 0.0:
        return np.inf
    # J = X U^-1 with X = [[x1, x2], [0, y2]]
    i00, i01, i10, i11 = a11 / det_u, -a01 / det_u, -a10 / det_u, a00 / det_u
    j00 = x1 * i00 + x2 * i10
    j01 = x1 * i01 + x2 * i11
    j10 = y2 * i10
    j11 = y2 * i11
    s = j00 * j00 + j01 * j01 + j10 * j10 + j11 * j11
    det = abs(j00 * j11 - j01 * j10)
    if det <= 0.0:
        return np.inf
    h = s / (2.0 * det)  # (r + 1/r) / 2
    return h + np.sqrt(max(h * h - 1.0, 0.0))
