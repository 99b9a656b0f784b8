"""Combinatorial queries on triangle meshes: half-edges, face adjacency, manifoldness, Euler.

All functions are vectorised numpy on ``faces: [F, 3] int64, counter-clockwise``.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .errors import NonManifoldError

__all__ = [
    "half_edges",
    "face_neighbours",
    "is_closed_manifold",
    "euler_characteristic",
    "face_components",
    "genus",
]


def half_edges(faces: np.ndarray) -> np.ndarray:
    """``[3F, 2]``: half-edge ``3 * f + k`` goes ``faces[f, k] -> faces[f, (k + 1) % 3]``."""
    f = np.asarray(faces, dtype=np.int64)
    return np.stack([f, np.roll(f, -1, axis=1)], axis=2).reshape(-1, 2)


def _edge_keys(he: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Directed and undirected integer keys of half-edges."""
    n = np.int64(max(n_vertices, 1))
    directed = he[:, 0] * n + he[:, 1]
    undirected = np.minimum(he[:, 0], he[:, 1]) * n + np.maximum(he[:, 0], he[:, 1])
    return directed, undirected


def face_neighbours(faces: np.ndarray) -> np.ndarray:
    """Edge-adjacent faces of a closed, consistently oriented 2-manifold.

    Returns ``neighbours: [F, 3] int64`` where ``neighbours[f, k] = g`` means face ``g`` shares
    edge ``(faces[f, k], faces[f, (k+1) % 3])`` with face ``f``; walking ``k = 0, 1, 2`` goes
    counter-clockwise around ``f``. Raises :class:`NonManifoldError` when an edge is not shared
    by exactly two faces with opposite orientation.
    """
    faces = np.asarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise NonManifoldError(f"expected faces [F, 3] with F > 0, got shape {faces.shape}")
    n_v = int(faces.max()) + 1
    he = half_edges(faces)
    directed, _ = _edge_keys(he, n_v)
    order = np.argsort(directed, kind="stable")
    sorted_keys = directed[order]
    if np.any(sorted_keys[1:] == sorted_keys[:-1]):
        raise NonManifoldError(
            "a directed edge is used twice: faces are not consistently oriented or an edge "
            "has more than two faces"
        )
    twin_keys = he[:, 1] * n_v + he[:, 0]
    pos = np.searchsorted(sorted_keys, twin_keys)
    pos = np.minimum(pos, len(sorted_keys) - 1)
    found = sorted_keys[pos] == twin_keys
    if not np.all(found):
        missing = int((~found).sum())
        raise NonManifoldError(f"{missing} half-edges have no opposite: the mesh is not closed")
    return (order[pos] // 3).reshape(-1, 3)


def is_closed_manifold(faces: np.ndarray) -> bool:
    """True when every edge has exactly two faces of opposite orientation and every vertex
    has a single fan of faces (no pinched vertices)."""
    faces = np.asarray(faces, dtype=np.int64)
    try:
        nbr = face_neighbours(faces)
    except NonManifoldError:
        return False
    if np.any(nbr == np.arange(len(faces))[:, None]):
        return False
    # Vertex manifoldness: the number of faces around v equals the length of one fan walk.
    # Each corner (f, k) at v = faces[f, k]; the next face CCW around v is across edge k-1.
    n_v = int(faces.max()) + 1
    corner_v = faces.reshape(-1)
    nxt_face = nbr[np.arange(len(faces))[:, None], (np.arange(3)[None, :] + 2) % 3].reshape(-1)
    # corner of v in the next face
    nf = faces[nxt_face]
    k_next = np.argmax(nf == corner_v[:, None], axis=1)
    nxt_corner = nxt_face * 3 + k_next
    # count fan cycles per vertex = number of cycles of the permutation restricted to v
    n_c = len(corner_v)
    g = coo_matrix((np.ones(n_c), (np.arange(n_c), nxt_corner)), shape=(n_c, n_c))
    n_cycles, labels = connected_components(g, directed=True, connection="weak")
    cycles_per_vertex = np.zeros(n_v, dtype=np.int64)
    first = np.unique(labels, return_index=True)[1]
    np.add.at(cycles_per_vertex, corner_v[first], 1)
    used = np.zeros(n_v, dtype=bool)
    used[corner_v] = True
    return bool(np.all(cycles_per_vertex[used] == 1))


def euler_characteristic(faces: np.ndarray) -> int:
    """V - E + F over the vertices referenced by ``faces``."""
    faces = np.asarray(faces, dtype=np.int64)
    n_v = len(np.unique(faces))
    he = half_edges(faces)
    _, und = _edge_keys(he, int(faces.max()) + 1)
    return int(n_v - len(np.unique(und)) + len(faces))


def compact(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The vertices ``faces`` uses (in their order) and ``faces`` renumbered onto them; the
    arrays themselves when every vertex is used."""
    used = np.zeros(len(vertices), dtype=bool)
    used[faces.reshape(-1)] = True
    if used.all():
        return vertices, faces
    return vertices[used], (np.cumsum(used) - 1)[faces]


def genus(faces: np.ndarray) -> int:
    """Genus of a closed connected orientable surface: ``(2 - chi) / 2``."""
    return (2 - euler_characteristic(faces)) // 2


def face_components(faces: np.ndarray) -> np.ndarray:
    """``[F] int64`` component label of each face (faces connected through shared vertices)."""
    faces = np.asarray(faces, dtype=np.int64)
    n_f = len(faces)
    n_v = int(faces.max()) + 1
    rows = np.repeat(np.arange(n_f), 3)
    g = coo_matrix((np.ones(3 * n_f), (rows, n_f + faces.reshape(-1))), shape=(n_f + n_v,) * 2)
    _, labels = connected_components(g, directed=False)
    return labels[:n_f].astype(np.int64)
