"""Multi-part meshes: every part that matters is kept, each made a closed 2-manifold on its own.

Real uploads are mostly several parts (a chair's legs, a plane's wheels, a lamp's shade). After
the cleaning steps of :mod:`remesh.repair`, the mesh is split into its components (connected
across manifold edges) and each kept component becomes one *part*, a closed, oriented
2-manifold, by one of these strategies:

- ``closed``: already closed; only oriented outward.
- ``holes filled``: open with small holes only (:data:`remesh.repair.HOLE_AREA_FRACTION`),
  each closed by a fan around its centroid.
- ``doubled``: any other orientable open part (a sheet, a shell with large openings, a single
  triangle) is glued to a reversed copy of itself along its boundary: a zero-thickness closed
  surface that lies exactly on the input (genus ``2g + b - 1`` for a sheet of genus ``g`` with
  ``b`` boundary loops). Interior edges joining two boundary vertices are split first, so the
  two copies share only boundary edges.
- ``reconstructed``: non-orientable parts (and, when too much area would be dropped, the
  whole shape) go through the watertight reconstruction (Huang et al. 2018).

The base-mesh budget is shared by area (:func:`part_budget`, at least :data:`MIN_PART_FACES`
faces a part, more for a higher genus). Parts under :data:`KEEP_AREA` of the surface area may
be dropped when the budget has no room for them (:data:`MAX_PARTS`); the report says how much
area was dropped. :func:`union` joins the parts' bijective maps into one, so subdivision,
hierarchy and networks see one closed (disconnected) base mesh.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .maps import SelfParameterization

__all__ = [
    "KEEP_AREA",
    "MIN_PART_FACES",
    "PartInfo",
    "component_labels",
    "double_sheet",
    "part_budget",
    "select_components",
    "union",
]

#: a component with at least this share of the surface area is always kept
KEEP_AREA = 0.01
#: a smaller component is kept only while the budget has room, and never under this share of
#: the area (slivers and fins of a closed surface cost base faces and carry no shape)
MIN_AREA = 5e-4
#: fewest base faces a part gets (a tetrahedron)
MIN_PART_FACES = 4


def max_parts(base_faces: int, max_base_growth: float) -> int:
    """Most parts a base of ``base_faces`` (allowed to grow by ``max_base_growth``) holds."""
    return max(1, int(base_faces * max_base_growth) // MIN_PART_FACES)


@dataclass(frozen=True)
class PartInfo:
    """One component of the cleaned upload and what became of it (a row of the report).

    ``faces_in``: its faces after cleaning; ``area_fraction``: its share of the surface area;
    ``strategy``: ``closed``, ``holes filled``, ``doubled``, ``reconstructed`` or ``dropped``;
    ``reason``: why it was dropped (None if kept); ``group``: parts made together (one
    reconstruction) share a group; uploaded faces map only onto remeshed faces of their group.
    """

    faces_in: int
    area_fraction: float
    strategy: str
    reason: str | None = None
    group: int = -1
    genus: int = 0
    steps: tuple[str, ...] = ()

    @property
    def kept(self) -> bool:
        return self.reason is None

    def as_dict(self) -> dict:
        return {
            "faces_in": int(self.faces_in),
            "area_fraction": round(float(self.area_fraction), 6),
            "strategy": self.strategy,
            "kept": self.kept,
            "reason": self.reason,
            "genus": int(self.genus),
            "steps": list(self.steps),
        }


def component_labels(h1: np.ndarray, h2: np.ndarray, n_faces: int) -> tuple[int, np.ndarray]:
    """``(n, labels [F])``: components of faces joined across the manifold edges given by the
    twin half-edge pairs ``h1, h2`` (half-edge ``3 f + k``)."""
    g = coo_matrix((np.ones(len(h1)), (h1 // 3, h2 // 3)), shape=(n_faces, n_faces))
    n, lab = connected_components(g, directed=False)
    return int(n), lab.astype(np.int64)


def select_components(area: np.ndarray, limit: int) -> tuple[np.ndarray, np.ndarray]:
    """``(kept, dropped)`` component ids: by decreasing ``area [C]``, every component with at
    least :data:`KEEP_AREA` of the total, then smaller ones (of at least :data:`MIN_AREA`)
    while fewer than ``limit`` are kept."""
    total = float(area.sum())
    order = np.argsort(-area, kind="stable")
    share = area[order] / total
    must = int((share >= KEEP_AREA).sum())
    n_keep = max(must, min(limit, int((share >= MIN_AREA).sum())))
    return order[:n_keep], order[n_keep:]


def double_sheet(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Close an oriented open manifold ``(v [V, 3], f [F, 3])`` by gluing a reversed copy
    along its boundary. Returns ``(vertices, faces)``: the sheet's vertices (plus midpoints of
    split edges and centroids), then the copies of its interior vertices; the sheet's faces
    (refined where needed) first, then the reversed copies."""
    v = np.asarray(v, dtype=np.float64)
    f = np.asarray(f, dtype=np.int64)
    bnd_v, inner = _boundary(f, len(v))
    bad = inner & bnd_v[f] & bnd_v[np.roll(f, -1, axis=1)]  # interior edge, boundary ends
    if bad.any():
        v, f = _split_edges(v, f, bad)
    bnd_v, inner = _boundary(f, len(v))
    lone = ~inner.any(axis=1)  # a face whose three edges are all boundary: a lone triangle
    if lone.any():
        c = len(v) + np.arange(int(lone.sum()))
        v = np.concatenate([v, v[f[lone]].mean(axis=1)])
        t = f[lone]
        fan = np.concatenate([np.stack([t[:, k], t[:, (k + 1) % 3], c], 1) for k in range(3)])
        f = np.concatenate([f[~lone], fan])
        bnd_v, _ = _boundary(f, len(v))
    used = np.zeros(len(v), dtype=bool)
    used[f.reshape(-1)] = True
    copy = used & ~bnd_v
    twin = np.arange(len(v))
    twin[copy] = len(v) + np.arange(int(copy.sum()))
    back = twin[f[:, ::-1]]
    return np.concatenate([v, v[copy]]), np.concatenate([f, back])


def _boundary(f: np.ndarray, n_v: int) -> tuple[np.ndarray, np.ndarray]:
    """``(boundary_vertex [V] bool, interior_edge [F, 3] bool)``; edge ``k`` of face ``i``
    runs from corner ``k`` to corner ``k + 1``."""
    a, b = f.reshape(-1), np.roll(f, -1, axis=1).reshape(-1)
    key = np.minimum(a, b) * n_v + np.maximum(a, b)
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    inner = (cnt[inv] >= 2).reshape(-1, 3)
    bnd = np.zeros(n_v, dtype=bool)
    bnd[a[cnt[inv] == 1]] = True
    bnd[b[cnt[inv] == 1]] = True
    return bnd, inner


def _split_edges(v: np.ndarray, f: np.ndarray, bad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split every marked edge (``bad [F, 3]``, edge ``k`` from corner ``k`` to ``k + 1``) at
    its midpoint, one new vertex per edge shared by both of its faces; a face with 1, 2 or 3
    split edges becomes 2, 3 or 4 faces (same orientation). New edges all end at a midpoint."""
    n_v = len(v)
    rows = np.flatnonzero(bad.any(axis=1))
    fr, br = f[rows], bad[rows]
    n = br.sum(axis=1)
    # rotate each face: one split -> edge 0; two -> edges 0 and 1; three -> as is
    r = np.where(
        n == 1, np.argmax(br, axis=1), np.where(n == 2, (np.argmin(br, axis=1) + 1) % 3, 0)
    )
    idx = (r[:, None] + np.arange(3)[None, :]) % 3
    fr = np.take_along_axis(fr, idx, axis=1)
    br = np.take_along_axis(br, idx, axis=1)
    a, b = fr, np.roll(fr, -1, axis=1)
    key = np.minimum(a, b) * n_v + np.maximum(a, b)
    uniq, inv = np.unique(key[br], return_inverse=True)
    mid = np.full(fr.shape, -1, dtype=np.int64)
    mid[br] = n_v + inv
    v = np.concatenate([v, 0.5 * (v[uniq // n_v] + v[uniq % n_v])])
    c0, c1, c2 = fr[:, 0], fr[:, 1], fr[:, 2]
    m0, m1, m2 = mid[:, 0], mid[:, 1], mid[:, 2]
    one, two, three = n == 1, n == 2, n == 3
    new = [
        np.stack([c0, m0, c2], 1)[one], np.stack([m0, c1, c2], 1)[one],
        np.stack([m0, c1, m1], 1)[two], np.stack([c0, m0, m1], 1)[two],
        np.stack([c0, m1, c2], 1)[two],
        np.stack([c0, m0, m2], 1)[three], np.stack([m0, c1, m1], 1)[three],
        np.stack([m2, m1, c2], 1)[three], np.stack([m0, m1, m2], 1)[three],
    ]  # fmt: skip
    keep = np.ones(len(f), dtype=bool)
    keep[rows] = False
    return v, np.concatenate([f[keep], *new])


def minimum_faces(genus: int) -> int:
    """Fewest faces a closed triangulated surface of ``genus`` can have (Heawood's bound on the
    vertex count, ``F = 2 V - 4 + 4 g``); 4 (a tetrahedron) for genus 0."""
    if genus <= 0:
        return MIN_PART_FACES
    n_v = int(np.ceil((7 + np.sqrt(1 + 48 * genus)) / 2))
    return 2 * n_v - 4 + 4 * genus


def part_budget(area: np.ndarray, genus: np.ndarray, base_faces: int) -> np.ndarray:
    """``[P]`` even base-face targets: ``base_faces`` shared by the weights ``area [P]`` (the
    pipeline passes the larger of each part's area and face shares), at least
    :func:`minimum_faces` of each part's genus. A single part gets exactly ``base_faces`` (its
    genus is the decimation's business, as for any one-part mesh)."""
    if len(area) == 1:
        return np.array([base_faces], dtype=np.int64)
    share = np.asarray(area, dtype=np.float64) / float(np.sum(area))
    t = 2 * np.round(0.5 * base_faces * share).astype(np.int64)
    floor = np.array([minimum_faces(int(g)) for g in genus], dtype=np.int64)
    return np.maximum(t, floor + floor % 2)


def union(params: Sequence[SelfParameterization]) -> tuple[SelfParameterization, np.ndarray]:
    """One parameterization of the disjoint union of ``params`` (each a closed part with its
    recorded map), and ``base_part [F0]``: the part of each base face. Faces, vertices, face
    slots and collapses are renumbered by offsets; a point of part ``k`` still walks back over
    part ``k``'s collapses only."""
    if len(params) == 1:
        return params[0], np.zeros(params[0].n_base_faces, dtype=np.int64)
    if not all(p.recorded for p in params):
        raise ValueError("union() needs recorded charts")
    vo = fo = bvo = co = bro = aro = 0
    acc: dict[str, list[np.ndarray]] = {k: [] for k in _UNION_FIELDS}
    parts = []
    for k, p in enumerate(params):
        acc["vertices"].append(p.vertices)
        acc["faces"].append(p.faces + vo)
        acc["base_vertices"].append(p.base_vertices)
        acc["base_faces"].append(p.base_faces + bvo)
        acc["base_slot"].append(p.base_slot + fo)
        acc["base_vertex_id"].append(p.base_vertex_id + vo)
        acc["before_ptr"].append(p.before_ptr[:-1] + bro)
        acc["before_face"].append(p.before_face + fo)
        acc["before_uv"].append(p.before_uv)
        acc["after_ptr"].append(p.after_ptr[:-1] + aro)
        acc["after_face"].append(p.after_face + fo)
        acc["after_uv"].append(p.after_uv)
        acc["after_coll"].append(p.after_coll + co)
        acc["face_ptr"].append(p.face_ptr[:-1] + aro)
        acc["face_rec"].append(p.face_rec + aro)
        parts.append(np.full(p.n_base_faces, k, dtype=np.int64))
        vo += len(p.vertices)
        fo += len(p.faces)
        bvo += len(p.base_vertices)
        co += p.n_collapses
        bro += int(p.before_ptr[-1])
        aro += int(p.after_ptr[-1])
    acc["before_ptr"].append(np.array([bro], dtype=np.int64))
    acc["after_ptr"].append(np.array([aro], dtype=np.int64))
    acc["face_ptr"].append(np.array([aro], dtype=np.int64))
    cat = {k: np.concatenate(a) for k, a in acc.items()}
    joined = SelfParameterization(
        **cat,
        n_collapses=co,
        recorded=True,
        seed=params[0].seed,
        target_faces=sum(p.target_faces for p in params),
    )
    return joined, np.concatenate(parts)


_UNION_FIELDS = (
    "vertices", "faces", "base_vertices", "base_faces", "base_slot", "base_vertex_id",
    "before_ptr", "before_face", "before_uv", "after_ptr", "after_face", "after_uv",
    "after_coll", "face_ptr", "face_rec",
)  # fmt: skip
