r"""Convolution neighbourhoods on a closed triangle mesh: kernel-5 rings and zig-zag dilated rings.

All functions take ``faces: [F, 3] int64, counter-clockwise`` and
``neighbours: [F, 3] int64`` from :func:`remesh.topology.face_neighbours`
(``neighbours[f, k] = g`` means face ``g`` shares edge ``(faces[f, k], faces[f, (k+1) % 3])``
with ``f``; ``k = 0, 1, 2`` walks counter-clockwise around ``f``).

Entry index. ``entry[f, k] = j`` means ``neighbours[g, j] == f`` for ``g = neighbours[f, k]``:
the edge of ``g`` by which a walk from ``f`` enters ``g``. It is computed from the vertices of the
shared edge, so it stays right even where two faces share more than one edge.

Kernel-5 ring ``[F, 9]`` (paper Sec. 3.2 and Appendix A: in-order walk of the depth-2 binary DFS
tree). For each neighbour ``g = n_k`` (k = 0, 1, 2) entered by edge ``j``::

    ring[f, 3k + 0] = neighbours[g, (j + 1) % 3]   # the face after the entry (CCW in g)
    ring[f, 3k + 1] = g
    ring[f, 3k + 2] = neighbours[g, (j + 2) % 3]   # the face before the entry

Around a face f = (v0, v1, v2) with valence-6 corners the nine faces sweep counter-clockwise
(``r1 = n0`` across (v0, v1), ``r4 = n1`` across (v1, v2), ``r7 = n2`` across (v2, v0))::

                 r5  r6
                   v2
           r7     /  \     r4
                 / f  \
          r8    /______\    r3
              v0        v1
            r0     r1     r2

Consecutive entries inside one triple are edge-adjacent; the last entry of triple k and the first
of triple k+1 share the corner ``v_{k+1}`` of ``f`` (they are edge-adjacent only at valence 5 and
equal at valence 4). Duplicates are kept (valence <= 4), so the width is always 9.

Zig-zag dilated ring of dilation ``r`` ``[F, 3]``: start from ``n_k`` and walk ``r - 1`` more
faces, leaving the current face alternately by the edge after the entry edge (``(j + 1) % 3``,
counter-clockwise, "zig") and by the edge before it (``(j + 2) % 3``, clockwise, "zag"), zig first.
Alternating turns is a straight line in the dual hexagonal grid, so on valence-6 regions every entry
lies at face distance exactly ``r`` from ``f``. ``r = 1`` gives ``neighbours``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["entry_index", "kernel5_rings", "zigzag_dilated"]


def entry_index(faces: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
    """``entry: [F, 3] int64`` with ``neighbours[neighbours[f, k], entry[f, k]] == f``.

    The shared edge ``(a, b) = (faces[f, k], faces[f, k+1])`` is ``(b, a)`` in the neighbour, so
    ``entry[f, k]`` is the position of ``b`` in ``faces[neighbours[f, k]]``.
    """
    faces = np.asarray(faces, dtype=np.int64)
    nbr = np.asarray(neighbours, dtype=np.int64)
    b = np.roll(faces, -1, axis=1)  # [F, 3]: b[f, k] = faces[f, (k+1) % 3]
    g_faces = faces[nbr]  # [F, 3, 3]
    return np.argmax(g_faces == b[:, :, None], axis=2).astype(np.int64)


def kernel5_rings(
    faces: np.ndarray, neighbours: np.ndarray, entry: np.ndarray | None = None
) -> np.ndarray:
    """Kernel-5 rings ``[F, 9] int64`` (see the module docstring for the order)."""
    nbr = np.asarray(neighbours, dtype=np.int64)
    if entry is None:
        entry = entry_index(faces, nbr)
    after = nbr[nbr, (entry + 1) % 3]  # [F, 3]
    before = nbr[nbr, (entry + 2) % 3]  # [F, 3]
    return np.stack([after, nbr, before], axis=2).reshape(len(nbr), 9)


def zigzag_dilated(
    faces: np.ndarray, neighbours: np.ndarray, dilation: int, entry: np.ndarray | None = None
) -> np.ndarray:
    """Zig-zag dilated ring ``[F, 3] int64`` of dilation ``r = dilation >= 1``.

    Entry ``k`` is reached from ``f`` through ``neighbours[f, k]`` and ``r - 1`` alternating
    counter-clockwise / clockwise turns (module docstring).
    """
    if int(dilation) < 1:
        raise ValueError(f"dilation must be >= 1, got {dilation}")
    nbr = np.asarray(neighbours, dtype=np.int64)
    if entry is None:
        entry = entry_index(faces, nbr)
    cur = nbr.copy()  # [F, 3] current face of each walk
    j = np.asarray(entry, dtype=np.int64).copy()  # [F, 3] edge of cur we entered by
    for step in range(1, int(dilation)):
        exit_edge = (j + (1 if step % 2 == 1 else 2)) % 3
        cur, j = nbr[cur, exit_edge], entry[cur, exit_edge]
    return cur
