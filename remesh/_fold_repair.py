"""Fold check and repair of a remeshed surface (private to ``remesh.subdivide``).

Where the parameterization is strongly distorted, a few output faces can come out folded:
their normal opposes the fine surface's where their corners were mapped. The repair moves the
finest-level vertices of folded faces toward the mean of their neighbours and puts them back
on the fine surface (closest point over the fine faces near the vertex and its neighbours),
keeping an iteration only when it lowers the fold count. Every vertex stays on the fine surface.
"""

from __future__ import annotations

import numpy as np
from trimesh.triangles import closest_point

__all__ = ["fold_faces", "repair_folds"]


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-300)


def fold_faces(vertices: np.ndarray, faces: np.ndarray, corner_normals: np.ndarray) -> np.ndarray:
    """Indices ``[K]`` of faces whose normal has a negative dot product with the sum of
    ``corner_normals [F, 3, 3]`` (unit normals of the fine faces their corners lie in)."""
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return np.flatnonzero(np.einsum("fc,fc->f", n, corner_normals.sum(axis=1)) < 0.0)


def _is_fold(verts, tri, where, fine_n) -> np.ndarray:
    """``[K] bool`` fold test of the faces ``tri [K, 3]``."""
    p = verts[tri]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    ref = fine_n[where[tri]].sum(axis=1)
    return np.einsum("fc,fc->f", n, ref) < 0.0


def _relax_step(verts, where, faces, move, tri_fine, fine_nbr) -> tuple:
    """Targets of ``move`` (umbrella mean) put back on the fine surface: ``(touch, pos, face)``
    with ``touch`` the faces around the moved vertices."""
    n_v = len(verts)
    is_move = np.zeros(n_v, dtype=bool)
    is_move[move] = True
    touch = np.flatnonzero(is_move[faces].any(axis=1))
    tf = faces[touch]
    acc = np.zeros((n_v, 3))
    cnt = np.zeros(n_v)
    pv, pf = [move], [where[move]]
    for k in range(3):
        a, b, c = tf[:, k], tf[:, (k + 1) % 3], tf[:, (k + 2) % 3]
        np.add.at(acc, a, verts[b] + verts[c])
        np.add.at(cnt, a, 2.0)
        sel = is_move[a]
        pv += [a[sel], a[sel]]
        pf += [where[b[sel]], where[c[sel]]]
    target = acc / np.maximum(cnt, 1.0)[:, None]
    pv, pf = np.concatenate(pv), np.concatenate(pf)
    pv = np.concatenate([pv, np.repeat(pv, 3)])  # and the fine faces' edge neighbours
    pf = np.concatenate([pf, fine_nbr[pf].ravel()])
    key = np.unique(pv * np.int64(len(tri_fine)) + pf)
    pv, pf = key // len(tri_fine), key % len(tri_fine)
    pts = closest_point(tri_fine[pf], target[pv])
    dist = np.einsum("ij,ij->i", pts - target[pv], pts - target[pv])
    order = np.lexsort((dist, pv))
    first = order[np.r_[True, pv[order][1:] != pv[order][:-1]]]
    return touch, pv[first], pts[first], pf[first]


def repair_folds(
    vertices: np.ndarray,
    faces: np.ndarray,
    vert_fine_face: np.ndarray,
    fine_vertices: np.ndarray,
    fine_faces: np.ndarray,
    fine_nbr: np.ndarray,
    first_movable: int,
    iterations: int = 4,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Move vertices ``>= first_movable`` of folded faces; returns ``(vertices [V, 3],
    vert_fine_face [V], folded face ids [K], folds before the repair)`` (inputs unchanged).

    ``faces [F, 3]`` the finest level, ``vert_fine_face [V]`` the fine face each vertex lies in,
    ``fine_nbr [F_fine, 3]`` edge neighbours of the fine faces.
    """
    verts = vertices.copy()
    where = vert_fine_face.copy()
    tri_fine = fine_vertices[fine_faces]
    fine_n = _unit(np.cross(tri_fine[:, 1] - tri_fine[:, 0], tri_fine[:, 2] - tri_fine[:, 0]))
    fold = _is_fold(verts, faces, where, fine_n)
    n_before = int(fold.sum())
    for _ in range(iterations):
        move = np.unique(faces[fold])
        move = move[move >= first_movable]
        if len(move) == 0:
            break
        touch, moved, pos, face = _relax_step(verts, where, faces, move, tri_fine, fine_nbr)
        new_verts_all, new_where_all = verts.copy(), where.copy()
        new_verts_all[moved], new_where_all[moved] = pos, face
        # keep the move of a vertex only where it lowers the folds around it
        trial = _is_fold(new_verts_all, faces[touch], new_where_all, fine_n)
        old_cnt, new_cnt = np.zeros(len(verts)), np.zeros(len(verts))
        for k in range(3):
            np.add.at(old_cnt, faces[touch, k], fold[touch])
            np.add.at(new_cnt, faces[touch, k], trial)
        keep = moved[new_cnt[moved] < old_cnt[moved]]
        new_verts, new_where = verts.copy(), where.copy()
        new_verts[keep], new_where[keep] = new_verts_all[keep], new_where_all[keep]
        new_fold = fold.copy()
        new_fold[touch] = _is_fold(new_verts, faces[touch], new_where, fine_n)
        if len(keep) == 0 or new_fold.sum() >= fold.sum():
            break
        verts, where, fold = new_verts, new_where, new_fold
    return verts, where, np.flatnonzero(fold), n_before
