"""Generated test meshes (no downloads): closed, open, pinched, unwelded, flipped, multi-part.

Every function returns ``(vertices [V, 3] float64, faces [F, 3] int64)``, faces counter-clockwise
seen from outside (positive signed volume) unless the name says otherwise.
"""

from __future__ import annotations

import numpy as np
import trimesh

__all__ = [
    "icosphere",
    "torus",
    "cube",
    "tetrahedron",
    "open_mesh",
    "pinched",
    "duplicated_vertices",
    "flipped_faces",
    "components",
    "signed_volume",
]


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume of a closed mesh; > 0 when faces are counter-clockwise seen from outside."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def tetrahedron() -> tuple[np.ndarray, np.ndarray]:
    """4 vertices, 4 faces, outward."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.int64)
    return v, f


def icosphere(subdivisions: int = 2, radius: float = 1.0, center=(0.0, 0.0, 0.0)):
    """Closed genus-0 sphere with ``20 * 4**subdivisions`` faces."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    v = np.asarray(m.vertices, dtype=np.float64) + np.asarray(center, dtype=np.float64)
    return v, np.asarray(m.faces, dtype=np.int64)


def torus(n_major: int = 24, n_minor: int = 12, major: float = 1.0, minor: float = 0.35):
    """Closed genus-1 torus, ``2 * n_major * n_minor`` faces, outward."""
    i, j = np.meshgrid(np.arange(n_major), np.arange(n_minor), indexing="ij")
    u = 2 * np.pi * i / n_major
    w = 2 * np.pi * j / n_minor
    x = (major + minor * np.cos(w)) * np.cos(u)
    y = (major + minor * np.cos(w)) * np.sin(u)
    z = minor * np.sin(w)
    v = np.stack([x, y, z], axis=-1).reshape(-1, 3)

    def idx(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return (a % n_major) * n_minor + (b % n_minor)

    a, b, c, d = idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)
    f = np.concatenate([np.stack([a, b, c], -1), np.stack([a, c, d], -1)], axis=0).reshape(-1, 3)
    f = f.astype(np.int64)
    if signed_volume(v, f) < 0:
        f = f[:, ::-1].copy()
    return v, f


def cube(size: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """8 vertices, 12 faces, outward."""
    m = trimesh.creation.box(extents=(size, size, size))
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def open_mesh(subdivisions: int = 3, n_remove: int = 10):
    """An icosphere with the first ``n_remove`` faces removed (one hole; unreferenced vertices
    are kept)."""
    v, f = icosphere(subdivisions)
    return v, f[n_remove:].copy()


def pinched() -> tuple[np.ndarray, np.ndarray]:
    """Two icospheres touching in one shared vertex (a non-manifold pinch vertex)."""
    v1, f1 = icosphere(2)
    top = int(np.argmax(v1[:, 2]))
    v2 = v1.copy()
    v2[:, 2] = -v2[:, 2]  # mirrored: its bottom vertex is at z = -1 ...
    v2 += np.array([0.0, 0.0, 2.0]) * v1[top, 2]  # ... moved onto the first one's top vertex
    f2 = f1[:, ::-1] + len(v1)  # mirroring flips orientation: flip back
    f2 = np.where(f2 == top + len(v1), top, f2)  # weld the shared vertex
    v = np.concatenate([v1, v2])
    return v, np.concatenate([f1, f2]).astype(np.int64)


def duplicated_vertices(subdivisions: int = 2):
    """A triangle soup: an icosphere with 3 unshared vertices per face."""
    v, f = icosphere(subdivisions)
    return v[f].reshape(-1, 3).copy(), np.arange(3 * len(f), dtype=np.int64).reshape(-1, 3)


def flipped_faces(subdivisions: int = 2, every: int = 3):
    """An icosphere with every ``every``-th face reversed."""
    v, f = icosphere(subdivisions)
    f = f.copy()
    f[::every] = f[::every, ::-1]
    return v, f


def components(radii=(1.0, 0.5, 0.25)) -> tuple[np.ndarray, np.ndarray]:
    """Several disjoint icospheres (same face count, different sizes: the first is largest)."""
    vs, fs, off = [], [], 0
    for k, r in enumerate(radii):
        v, f = icosphere(2, radius=r, center=(3.0 * k, 0.0, 0.0))
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs)
