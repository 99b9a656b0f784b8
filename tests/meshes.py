r"""Tiny literal meshes for tests: tetrahedron, octahedron, icosahedron, subdivided icosahedron.

Everything here is written by hand or generated, closed, and oriented counter-clockwise seen from
outside. Each function returns fresh arrays ``vertices: [V, 3] float64, faces: [F, 3] int64``.

The 1-to-4 subdivision in this file is a small, obvious stand-in for ``remesh/subdivide.py`` so that
tests do not depend on it. It uses the block child order of the hierarchy::

                 v2
                 /\
                /  \
               / c2 \
          m2  /______\  m1          coarse face i = (v0, v1, v2), F coarse faces
             /\      /\             m_k = midpoint of edge (v_k, v_{k+1})
            /  \ c3 /  \            child k (k = 0, 1, 2) = (v_k, m_k, m_{k-1}) is fine face k*F + i
           / c0 \  / c1 \           child 3 = (m0, m1, m2)                  is fine face 3*F + i
          /______\/______\
        v0       m0       v1

Level ``d`` uses a prefix of the vertex array: coarse vertices keep their ids, and the midpoint of
the ``e``-th edge of level ``d`` (edges sorted by ``(min id, max id)``) gets id ``V_d + e``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "tetrahedron",
    "octahedron",
    "icosahedron",
    "subdivide_block",
    "split_by_definition",
    "subdivide_levels",
    "subdivided_icosahedron",
    "subdivided_octahedron",
    "torus",
]


def tetrahedron() -> tuple[np.ndarray, np.ndarray]:
    """Corner tetrahedron ``(0,0,0), (1,0,0), (0,1,0), (0,0,1)``: easy to compute by hand.

    Faces: 0 = z=0 plane, 1 = y=0 plane, 2 = x=0 plane, 3 = the slanted face x+y+z=1.
    """
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.int64)
    return v, f


def octahedron() -> tuple[np.ndarray, np.ndarray]:
    """Unit octahedron. Vertices ``0:+x 1:-x 2:+y 3:-y 4:+z 5:-z``.

    Faces 0-3 are the upper half (around +z, CCW seen from above starting in the +x+y octant),
    faces 4-7 the lower half, each lower face ``4 + i`` below upper face ``i``::

        face: 0 (+x,+y,+z)  1 (+y,-x,+z)  2 (-x,-y,+z)  3 (-y,+x,+z)
              4 (+y,+x,-z)  5 (-x,+y,-z)  6 (-y,-x,-z)  7 (+x,-y,-z)
    """
    v = np.array(
        [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64
    )
    f = np.array(
        [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]],
        dtype=np.int64,
    )
    return v, f


def icosahedron() -> tuple[np.ndarray, np.ndarray]:
    """Regular icosahedron with vertices on the unit sphere (12 vertices, 20 faces)."""
    p = (1.0 + 5.0**0.5) / 2.0
    v = np.array(
        [
            [-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0],
            [0, -1, p], [0, 1, p], [0, -1, -p], [0, 1, -p],
            [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1],
        ],
        dtype=np.float64,
    )  # fmt: skip
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    f = np.array(
        [
            [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
            [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
            [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
            [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1],
        ],
        dtype=np.int64,
    )  # fmt: skip
    return v, f


def subdivide_block(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """One 1-to-4 split in block child order (see the module drawing).

    ``faces: [F, 3] int64`` -> ``(faces_fine [4F, 3] int64, edges [E, 2] int64)``; vertex
    ``n_vertices + e`` is the midpoint of ``edges[e]``.
    """
    faces = np.asarray(faces, dtype=np.int64)
    n_f = len(faces)
    a = faces.reshape(-1)
    b = np.roll(faces, -1, axis=1).reshape(-1)
    keys = np.minimum(a, b) * n_vertices + np.maximum(a, b)  # [3F], half-edge 3f+k = (v_k, v_k+1)
    uniq, inv = np.unique(keys, return_inverse=True)
    edges = np.stack([uniq // n_vertices, uniq % n_vertices], axis=1)
    m = (n_vertices + inv).reshape(n_f, 3)  # m[:, k] = midpoint of (v_k, v_k+1)
    fine = np.empty((4, n_f, 3), dtype=np.int64)
    for k in range(3):
        fine[k] = np.stack([faces[:, k], m[:, k], m[:, (k - 1) % 3]], axis=1)
    fine[3] = m
    return fine.reshape(-1, 3), edges


def split_by_definition(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """The reference 1-to-4 split, face by face from the definition in the module drawing (and
    DESIGN.md, Remeshing 5): an edge's midpoint is ``n_vertices + `` its rank among the sorted
    ``(min id, max id)`` edges; coarse face ``i = (a, b, c)`` with ``F`` faces has children
    ``0*F+i = (a, m(a,b), m(c,a))``, ``1*F+i = (b, m(b,c), m(a,b))``,
    ``2*F+i = (c, m(c,a), m(b,c))`` and the central ``3*F+i = (m(a,b), m(b,c), m(c,a))``.
    A slow loop, on purpose: nothing in it is shared with ``subdivide_block`` or
    ``remesh/subdivide.py``."""
    tris = [tuple(int(x) for x in f) for f in np.asarray(faces)]
    sides = [(p, q) for a, b, c in tris for p, q in ((a, b), (b, c), (c, a))]
    edges = sorted({(min(p, q), max(p, q)) for p, q in sides})
    rank = {e: i for i, e in enumerate(edges)}

    def m(p: int, q: int) -> int:
        return n_vertices + rank[(min(p, q), max(p, q))]

    n_f = len(tris)
    fine = [[0, 0, 0]] * (4 * n_f)
    for i, (a, b, c) in enumerate(tris):
        fine[0 * n_f + i] = [a, m(a, b), m(c, a)]
        fine[1 * n_f + i] = [b, m(b, c), m(a, b)]
        fine[2 * n_f + i] = [c, m(c, a), m(b, c)]
        fine[3 * n_f + i] = [m(a, b), m(b, c), m(c, a)]
    return (np.array(fine, dtype=np.int64).reshape(-1, 3),
            np.array(edges, dtype=np.int64).reshape(-1, 2))


def subdivide_levels(
    vertices: np.ndarray, faces: np.ndarray, depth: int, *, sphere: bool = False
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Subdivide ``depth`` times. Returns ``(vertices [V_D, 3], level_faces [F_0 * 4**d, 3] for
    d = 0..depth)``; level ``d`` uses a prefix of ``vertices``. New vertices are edge midpoints,
    pushed onto the unit sphere when ``sphere`` (coarse vertices are never moved)."""
    verts = np.asarray(vertices, dtype=np.float64).copy()
    levels = [np.asarray(faces, dtype=np.int64).copy()]
    for _ in range(depth):
        fine, edges = subdivide_block(levels[-1], len(verts))
        mid = 0.5 * (verts[edges[:, 0]] + verts[edges[:, 1]])
        if sphere:
            mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        verts = np.concatenate([verts, mid], axis=0)
        levels.append(fine)
    return verts, levels


def subdivided_icosahedron(depth: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """Icosahedron subdivided ``depth`` times (block order), all vertices on the unit sphere.

    ``F_d = 20 * 4**d``; 12 valence-5 vertices, all others valence 6.
    """
    v, f = icosahedron()
    return subdivide_levels(v, f, depth, sphere=True)


def subdivided_octahedron(depth: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """Octahedron subdivided ``depth`` times (block order), vertices on the unit sphere."""
    v, f = octahedron()
    return subdivide_levels(v, f, depth, sphere=True)


def torus(
    n_major: int = 12, n_minor: int = 8, radii: tuple[float, float] = (1.0, 0.35)
) -> tuple[np.ndarray, np.ndarray]:
    """Genus-1 torus grid (valence 6 everywhere): ``2 * n_major * n_minor`` faces, CCW outward.

    Returns ``(vertices [n_major * n_minor, 3] float64, faces [F, 3] int64)``.
    """
    big, small = radii
    u = np.arange(n_major) * (2 * np.pi / n_major)
    w = np.arange(n_minor) * (2 * np.pi / n_minor)
    uu, ww = np.meshgrid(u, w, indexing="ij")
    ring = big + small * np.cos(ww)
    v = np.stack([ring * np.cos(uu), ring * np.sin(uu), small * np.sin(ww)], axis=-1)
    i, j = np.meshgrid(np.arange(n_major), np.arange(n_minor), indexing="ij")
    a = i * n_minor + j
    b = ((i + 1) % n_major) * n_minor + j
    c = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor
    d = i * n_minor + (j + 1) % n_minor
    f = np.concatenate(
        [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
    )
    return v.reshape(-1, 3), f.astype(np.int64)


def closed_human_seg_meshes(data_dir):
    """Dataset-wide tests: ``(path, vertices, faces)`` of every closed-manifold human_seg mesh
    under ``data_dir`` (the SCAPE pinch vertex is repair's job, so those are left out); skips the
    calling test when the shared data folder is absent."""
    import glob
    from pathlib import Path

    import pytest
    import trimesh

    from remesh.topology import is_closed_manifold

    files = sorted(glob.glob(str(Path(data_dir) / "human_seg" / "meshes" / "*.obj")))
    if not files:
        pytest.skip(f"no human_seg meshes under {data_dir} (shared data folder absent)")
    for fn in files:
        m = trimesh.load(fn, process=False, force="mesh")
        v, f = np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
        if is_closed_manifold(f):
            yield fn, v, f
