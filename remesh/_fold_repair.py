"""Fold check and repair of a remeshed surface (private to ``remesh.subdivide``).

Where the parameterization is strongly distorted, a few output faces can come out folded:
their normal opposes the fine surface's where their corners were mapped. The repair moves the
finest-level vertices of folded faces toward the mean of their neighbours and puts them back
on the fine surface (closest point over the fine faces near the vertex and its neighbours),
keeping an iteration only when it lowers the fold count. Every vertex stays on the fine surface.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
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
    folds = fold_faces(verts, faces, fine_n[where[faces]])
    n_before = len(folds)
    n_v = len(verts)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    adj = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_v, n_v)).tocsr()
    adj.data[:] = 1.0
    deg = np.asarray(adj.sum(axis=1)).ravel()
    for _ in range(iterations):
        if len(folds) == 0:
            break
        move = np.unique(faces[folds])
        move = move[move >= first_movable]
        if len(move) == 0:
            break
        target = (adj[move] @ verts) / deg[move, None]
        cand_v, cand_f = [], []
        for i, u in enumerate(move):
            ring = adj.indices[adj.indptr[u] : adj.indptr[u + 1]]
            near = np.unique(np.concatenate([where[ring], [where[u]]]))
            near = np.unique(np.concatenate([near, fine_nbr[near].ravel()]))
            cand_v.append(np.full(len(near), i))
            cand_f.append(near)
        cv, cf = np.concatenate(cand_v), np.concatenate(cand_f)
        pts = closest_point(tri_fine[cf], target[cv])
        dist = np.linalg.norm(pts - target[cv], axis=1)
        order = np.lexsort((dist, cv))
        first = order[np.r_[True, cv[order][1:] != cv[order][:-1]]]
        new_verts, new_where = verts.copy(), where.copy()
        new_verts[move] = pts[first]
        new_where[move] = cf[first]
        new_folds = fold_faces(new_verts, faces, fine_n[new_where[faces]])
        if len(new_folds) >= len(folds):
            break
        verts, where, folds = new_verts, new_where, new_folds
    return verts, where, folds, n_before
