r"""1-to-4 subdivision in block child order, and the remeshed surface of a parameterization.

One split of coarse face ``i = (v0, v1, v2)`` of ``F`` coarse faces::

                 v2
                 /\
                /  \
               / c2 \                 m_k = midpoint of edge (v_k, v_{k+1})
          m2  /______\  m1
             /\      /\               child k = (v_k, m_k, m_{k-1}), k = 0, 1, 2,
            /  \ c3 /  \                  is fine face k * F + i (corner vertex first, CCW)
           / c0 \  / c1 \             child 3 = (m0, m1, m2) is fine face 3 * F + i
          /______\/______\
        v0       m0       v1

Coarse vertices keep their ids; the midpoint of ``edges[e]`` (unique undirected edges sorted by
``(min id, max id)``) is vertex ``n_vertices + e``. So level ``d`` uses a prefix of the vertex
array, and the base ancestor of face ``f`` at any level is ``f % F_0``.
"""

from __future__ import annotations

import logging

import numpy as np

from ._fold_repair import repair_folds
from .maps import SelfParameterization
from .topology import face_neighbours

__all__ = ["subdivide", "remesh_surface"]

log = logging.getLogger(__name__)

#: relaxation rounds of the fold repair (each keeps only moves that lower the local folds)
_REPAIR_ITERATIONS = 6


def _split(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(faces_fine [4F, 3], edges [E, 2], mid [F, 3])``; ``mid[f, k]`` is the new vertex on
    edge ``(faces[f, k], faces[f, (k+1) % 3])``."""
    faces = np.asarray(faces, dtype=np.int64)
    n_f = len(faces)
    a = faces.reshape(-1)
    b = np.roll(faces, -1, axis=1).reshape(-1)
    n = np.int64(max(n_vertices, 1))
    keys = np.minimum(a, b) * n + np.maximum(a, b)
    uniq, inv = np.unique(keys, return_inverse=True)
    edges = np.stack([uniq // n, uniq % n], axis=1)
    mid = (n_vertices + inv.reshape(-1)).reshape(n_f, 3)
    fine = np.empty((4, n_f, 3), dtype=np.int64)
    for k in range(3):
        fine[k, :, 0] = faces[:, k]
        fine[k, :, 1] = mid[:, k]
        fine[k, :, 2] = mid[:, (k - 1) % 3]
    fine[3] = mid
    return fine.reshape(-1, 3), edges, mid


def subdivide(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """One 1-to-4 split in block child order (see the module drawing).

    ``faces [F, 3] int64`` on vertices ``0..n_vertices-1`` -> ``(faces_fine [4F, 3] int64,
    edges [E, 2] int64)``; new vertex ``n_vertices + e`` is the midpoint of ``edges[e]``.
    """
    faces = np.asarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"expected faces [F, 3], got {faces.shape}")
    if len(faces) and (faces.min() < 0 or faces.max() >= n_vertices):
        raise ValueError(f"face ids must lie in [0, {n_vertices})")
    fine, edges, _ = _split(faces, n_vertices)
    return fine, edges


def _split_bary(cb: np.ndarray) -> np.ndarray:
    """Corner barycentrics ``[F, 3, 3]`` of a level -> ``[4F, 3, 3]`` of the next (block order);
    ``cb[f, k]`` is corner ``k`` of face ``f`` in base face ``f % F_0``."""
    m = 0.5 * (cb + np.roll(cb, -1, axis=1))  # m[:, k] = midpoint of corners k, k+1
    out = np.empty((4,) + cb.shape)
    for k in range(3):
        out[k, :, 0] = cb[:, k]
        out[k, :, 1] = m[:, k]
        out[k, :, 2] = m[:, (k - 1) % 3]
    out[3] = m
    return out.reshape(-1, 3, 3)


def remesh_surface(
    param: SelfParameterization, depth: int, *, report: dict | None = None, repair: bool = True
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Subdivide the base mesh ``depth`` times and map every vertex onto the fine surface.

    Midpoints are taken in the parameterization: every face at any level lies inside base face
    ``f % F_0``; each corner carries its barycentric coordinate in that base face, a midpoint is
    the mean of two corner coordinates, and every vertex is mapped once via ``param.locate``.
    Returns ``(vertices [V_D, 3], level_faces)`` with ``level_faces[d]: [F_0 * 4**d, 3]``;
    level ``d`` uses the prefix of ``vertices`` referenced by its faces.

    Final fold check: a finest face is flipped when its normal opposes the fine surface's at
    its mapped corners. With ``repair`` the finest-level vertices of flipped faces are relaxed
    on the fine surface (``remesh._fold_repair``; they stay on it, but are then no longer exact
    parameter-space midpoints). When ``report`` is a dict it receives ``flipped`` (count after
    the repair), ``flipped_faces`` (their indices), ``flipped_before_repair`` and ``moved``
    (vertices the repair moved).
    """
    if depth < 0:
        raise ValueError(f"depth must be >= 0, got {depth}")
    base = np.asarray(param.base_faces, dtype=np.int64)
    f0, v0 = len(base), len(param.base_vertices)
    levels = [base]
    # (base face, bary) of each vertex, base vertices first
    vert_face = np.empty(v0, dtype=np.int64)
    vert_bary = np.empty((v0, 3))
    eye = np.eye(3)
    vert_face[base.reshape(-1)] = np.repeat(np.arange(f0), 3)
    vert_bary[base.reshape(-1)] = np.tile(eye, (f0, 1))
    vf_list, vb_list = [vert_face], [vert_bary]
    cb = np.broadcast_to(eye, (f0, 3, 3)).copy()
    n_v = v0
    for _ in range(depth):
        faces = levels[-1]
        fine, edges, mid = _split(faces, n_v)
        # one (face, corner pair) per new vertex: the first face-edge naming it
        owner = np.full(len(edges), -1, dtype=np.int64)
        fe = (mid - n_v).reshape(-1)
        owner[fe[::-1]] = np.arange(len(fe))[::-1]
        f_own, k_own = owner // 3, owner % 3
        bary = 0.5 * (cb[f_own, k_own] + cb[f_own, (k_own + 1) % 3])
        vf_list.append(f_own % f0)
        vb_list.append(bary)
        cb = _split_bary(cb)
        levels.append(fine)
        n_v += len(edges)
    all_face = np.concatenate(vf_list)
    all_bary = np.concatenate(vb_list)
    fine_face, fine_bary = param.locate(all_face, all_bary)
    fv = np.asarray(param.vertices)[np.asarray(param.faces)[fine_face]]  # [V_D, 3, 3]
    vertices = np.einsum("nk,nkc->nc", fine_bary, fv)
    fine_v, fine_f = np.asarray(param.vertices), np.asarray(param.faces)
    first_movable = int(levels[-2].max()) + 1 if depth else len(vertices)
    fixed, _, flips, n_before = repair_folds(
        vertices, levels[-1], fine_face, fine_v, fine_f, face_neighbours(fine_f), first_movable,
        iterations=_REPAIR_ITERATIONS if repair else 0,
    )  # fmt: skip
    moved = np.flatnonzero(np.any(fixed != vertices, axis=1))
    if len(flips) or len(moved):
        log.info("remesh_surface: %d of %d output faces flipped (%d vertices moved)",
                 len(flips), len(levels[-1]), len(moved))  # fmt: skip
    if report is not None:
        report["flipped"] = int(len(flips))
        report["flipped_faces"] = flips
        report["flipped_before_repair"] = n_before
        report["moved"] = int(len(moved))
    return fixed, levels
