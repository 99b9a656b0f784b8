"""The mesh pyramid of a remeshed shape and every index array the network needs.

``MeshHierarchy`` holds levels ``d = 0..D`` of a mesh with Loop subdivision sequence connectivity in
block child order (child ``k`` of coarse face ``i`` is fine face ``k * F_{d-1} + i``; children 0-2
are the corner triangles at coarse vertices 0-2, child 3 the central one; see
``remesh/subdivide.py``). Level ``d`` uses a prefix of ``vertices``. Per level it stores
``neighbours [F_d, 3]`` (CCW ring, :func:`remesh.topology.face_neighbours`) and kernel-5 rings
``[F_d, 9]`` (:mod:`remesh.rings`); zig-zag dilated rings are computed on demand by
:meth:`MeshHierarchy.dilated`. ``input_to_remeshed [F_in]`` maps each uploaded face to the finest
remeshed face nearest to its centroid (:func:`map_faces_to_surface`, exact closest point:
:mod:`remesh.closest`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

import numpy as np

from .closest import closest_faces
from .errors import NonManifoldError, RemeshFailedError
from .rings import entry_index, kernel5_rings, zigzag_dilated
from .tolerances import tol
from .topology import euler_characteristic, face_neighbours, is_closed_manifold

__all__ = [
    "HIERARCHY_VERSION",
    "MeshHierarchy",
    "build_hierarchy",
    "closest_faces",
    "map_faces_to_surface",
    "propagation_inputs",
]

log = logging.getLogger(__name__)

#: bump when the ``.npz`` layout or the meaning of a stored array changes
HIERARCHY_VERSION = 1


def _fail(msg: str) -> NoReturn:
    raise RemeshFailedError(f"invalid hierarchy: {msg}")


@dataclass(frozen=True, eq=False)
class MeshHierarchy:
    """Levels ``0..D`` of a remeshed shape with their index arrays.

    - ``vertices: [V_D, 3] float64`` finest level; level ``d`` uses the prefix ``[:V_d]``.
    - ``faces[d]: [F_d, 3] int64``, CCW, ``F_d = F_0 * 4**d``, block child order.
    - ``neighbours[d]: [F_d, 3] int64``: ``neighbours[d][f, k] = g`` means face ``g`` shares edge
      ``(faces[d][f, k], faces[d][f, (k+1) % 3])`` with ``f``.
    - ``rings[d]: [F_d, 9] int64`` kernel-5 rings (:func:`remesh.rings.kernel5_rings`).
    - ``input_to_remeshed: [F_in] int64 | None``: finest face nearest to each input face centroid.
    - ``input_vertices / input_faces``: the uploaded mesh, kept in memory only (not saved).
    """

    vertices: np.ndarray
    faces: tuple[np.ndarray, ...]
    neighbours: tuple[np.ndarray, ...]
    rings: tuple[np.ndarray, ...]
    input_to_remeshed: np.ndarray | None = None
    input_vertices: np.ndarray | None = None
    input_faces: np.ndarray | None = None

    @property
    def depth(self) -> int:
        """``D``: number of subdivision levels above the base."""
        return len(self.faces) - 1

    @property
    def base_faces(self) -> int:
        """``F_0``."""
        return int(len(self.faces[0]))

    def dilated(self, level: int, r: int) -> np.ndarray:
        """Zig-zag dilated ring of dilation ``r`` at ``level``: ``[F_level, 3] int64``.

        Recomputed on every call (cheap, vectorised); callers that need it often keep the result.
        """
        return zigzag_dilated(self.faces[level], self.neighbours[level], r)

    def validate(self) -> None:
        """Check every invariant; raise :class:`RemeshFailedError` saying which one broke."""
        _validate(self)

    def save(self, path: str | Path) -> None:
        """Write a compressed ``.npz`` (exact round trip with :meth:`load`; no input mesh)."""
        arrays: dict[str, np.ndarray] = {
            "version": np.array(HIERARCHY_VERSION, dtype=np.int64),
            "depth": np.array(self.depth, dtype=np.int64),
            "vertices": np.asarray(self.vertices, dtype=np.float64),
        }
        for d in range(self.depth + 1):
            arrays[f"faces_{d}"] = np.asarray(self.faces[d], dtype=np.int64)
            arrays[f"neighbours_{d}"] = np.asarray(self.neighbours[d], dtype=np.int64)
            arrays[f"rings_{d}"] = np.asarray(self.rings[d], dtype=np.int64)
        if self.input_to_remeshed is not None:
            arrays["input_to_remeshed"] = np.asarray(self.input_to_remeshed, dtype=np.int64)
        with open(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> MeshHierarchy:
        """Read a file written by :meth:`save`; :class:`RemeshFailedError` on a bad file."""
        try:
            with np.load(path, allow_pickle=False) as z:
                version = int(z["version"])
                if version != HIERARCHY_VERSION:
                    _fail(f"file version {version}, this code reads {HIERARCHY_VERSION}")
                depth = int(z["depth"])
                lv = range(depth + 1)
                return cls(
                    vertices=z["vertices"],
                    faces=tuple(z[f"faces_{d}"] for d in lv),
                    neighbours=tuple(z[f"neighbours_{d}"] for d in lv),
                    rings=tuple(z[f"rings_{d}"] for d in lv),
                    input_to_remeshed=z["input_to_remeshed"] if "input_to_remeshed" in z else None,
                )
        except (KeyError, ValueError, OSError) as e:
            if isinstance(e, RemeshFailedError):
                raise
            raise RemeshFailedError(f"cannot read hierarchy file {path}: {e}") from e


def build_hierarchy(
    vertices: np.ndarray,
    level_faces: Sequence[np.ndarray],
    input_vertices: np.ndarray | None = None,
    input_faces: np.ndarray | None = None,
    *,
    input_group: np.ndarray | None = None,
    remeshed_group: np.ndarray | None = None,
) -> MeshHierarchy:
    """Neighbours, kernel-5 rings and (given the input mesh) ``input_to_remeshed``.

    ``vertices: [V_D, 3]``, ``level_faces[d]: [F_0 * 4**d, 3] int64`` in block child order.
    Raises :class:`RemeshFailedError` when a level is not a closed, oriented 2-manifold or the face
    counts are not ``F_0 * 4**d``. Run :meth:`MeshHierarchy.validate` for the full check.
    ``input_group [F_in]`` and ``remeshed_group [F_0]`` (parts of a multi-part mesh): an input
    face of group ``g >= 0`` maps only onto finest faces whose base face is of group ``g``.
    """
    verts = np.ascontiguousarray(vertices, dtype=np.float64)
    levels = tuple(np.ascontiguousarray(f, dtype=np.int64) for f in level_faces)
    if not levels:
        _fail("no levels")
    n0 = len(levels[0])
    for d, f in enumerate(levels):
        if f.ndim != 2 or f.shape[1] != 3 or len(f) != n0 * 4**d:
            _fail(f"level {d}: expected faces [{n0 * 4**d}, 3], got {f.shape}")
        if f.min() < 0 or f.max() >= len(verts):
            _fail(f"level {d}: vertex ids outside [0, {len(verts)})")
    nbrs, rings = [], []
    for d, f in enumerate(levels):
        try:
            nbr = face_neighbours(f)
        except NonManifoldError as e:
            raise RemeshFailedError(f"invalid hierarchy: level {d}: {e}") from e
        nbrs.append(nbr)
        rings.append(kernel5_rings(f, nbr, entry_index(f, nbr)))
    i2r = None
    if input_vertices is not None and input_faces is not None:
        i2r = map_faces_to_surface(
            input_vertices, input_faces, verts, levels[-1],
            input_group=input_group, remeshed_group=remeshed_group,
        )  # fmt: skip
    return MeshHierarchy(
        vertices=verts,
        faces=levels,
        neighbours=tuple(nbrs),
        rings=tuple(rings),
        input_to_remeshed=i2r,
        input_vertices=None if input_vertices is None else np.asarray(input_vertices),
        input_faces=None if input_faces is None else np.asarray(input_faces),
    )


def _validate(h: MeshHierarchy) -> None:
    """All invariants of a hierarchy (see :meth:`MeshHierarchy.validate`)."""
    n_lv = len(h.faces)
    if n_lv == 0 or len(h.neighbours) != n_lv or len(h.rings) != n_lv:
        _fail(f"levels: {n_lv} faces, {len(h.neighbours)} neighbours, {len(h.rings)} rings")
    v = np.asarray(h.vertices)
    if v.ndim != 2 or v.shape[1] != 3 or not np.all(np.isfinite(v)):
        _fail(f"vertices must be finite [V, 3], got {v.shape}")
    n0 = h.base_faces
    chi0 = None
    for d in range(n_lv):
        f, nbr, ring = h.faces[d], h.neighbours[d], h.rings[d]
        n_f = n0 * 4**d
        for name, a, w in (("faces", f, 3), ("neighbours", nbr, 3), ("rings", ring, 9)):
            if a.shape != (n_f, w) or a.dtype != np.int64:
                _fail(f"level {d}: {name} must be int64 [{n_f}, {w}], got {a.dtype} {a.shape}")
        used = np.unique(f)
        if used[0] != 0 or used[-1] != len(used) - 1 or used[-1] >= len(v):
            _fail(f"level {d}: vertex ids must be the prefix [0, V_d) of {len(v)} vertices")
        if not is_closed_manifold(f):
            _fail(f"level {d}: not a closed, consistently oriented 2-manifold")
        chi = euler_characteristic(f)
        if chi0 is not None and chi != chi0:
            _fail(f"level {d}: Euler characteristic {chi} != {chi0} at level 0")
        chi0 = chi
        if nbr.min() < 0 or nbr.max() >= n_f or ring.min() < 0 or ring.max() >= n_f:
            _fail(f"level {d}: neighbour or ring index outside [0, {n_f})")
        own = np.arange(n_f)[:, None]
        s = np.sort(np.concatenate([own, nbr], axis=1), axis=1)
        if np.any(s[:, 1:] == s[:, :-1]):
            _fail(f"level {d}: a face does not have 3 distinct neighbours other than itself")
        if not np.array_equal(nbr, face_neighbours(f)):
            _fail(f"level {d}: neighbours do not match the faces")
        entry = entry_index(f, nbr)
        if not np.all(nbr[nbr, entry] == own):
            _fail(f"level {d}: adjacency is not symmetric")
        if not np.array_equal(ring, kernel5_rings(f, nbr, entry)):
            _fail(f"level {d}: kernel-5 rings do not match the neighbours")
        if d > 0:
            _check_children(h.faces[d - 1], f, nbr, d)
    i2r = h.input_to_remeshed
    if i2r is not None:
        n_top = n0 * 4 ** (n_lv - 1)
        if (
            i2r.ndim != 1
            or i2r.dtype != np.int64
            or len(i2r)
            and (i2r.min() < 0 or i2r.max() >= n_top)
        ):
            _fail(f"input_to_remeshed must be int64 [F_in] in [0, {n_top})")


def _check_children(coarse: np.ndarray, fine: np.ndarray, nbr: np.ndarray, d: int) -> None:
    """Block order: children ``k * F + i`` of coarse face ``i``; child ``k < 3`` starts at the
    coarse corner ``k`` and is edge-adjacent to the central child 3, whose vertices it uses."""
    n_c = len(coarse)
    ch = fine.reshape(4, n_c, 3)  # [4, F, 3]: ch[k, i] = child k of coarse face i
    ids = np.arange(4 * n_c).reshape(4, n_c)
    for k in range(3):
        if not np.array_equal(ch[k, :, 0], coarse[:, k]):
            _fail(f"level {d}: child {k} of a coarse face does not start at its corner {k}")
        shares = (ch[k, :, 1:, None] == ch[3][:, None, :]).any(axis=2).all(axis=1)  # [F]
        if not np.all(shares):
            _fail(f"level {d}: child {k} does not share an edge with the central child")
    centre_nbr = np.sort(nbr[ids[3]], axis=1)  # [F, 3]
    expect = np.sort(ids[:3].T, axis=1)
    if not np.array_equal(centre_nbr, expect):
        _fail(f"level {d}: the central child is not adjacent to the three corner children")


# --- input faces -> remeshed faces (closest point on the remeshed surface) -------------------


def map_faces_to_surface(
    input_vertices: np.ndarray,
    input_faces: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    input_group: np.ndarray | None = None,
    remeshed_group: np.ndarray | None = None,
) -> np.ndarray:
    """``[F_in] int64``: the face of ``faces`` holding the closest surface point to the centroid
    of each input face (``input_faces: [F_in, 3]``, ``faces: [F, 3]`` over ``vertices``).

    With groups (``input_group [F_in]``, ``remeshed_group [F_0]`` for the base faces of the
    block layout, finest face ``i`` lying in base face ``i % F_0``), an input face of group
    ``g >= 0`` gets the closest face of group ``g`` only (a wheel's faces land on the wheel,
    not on the body beside it); group -1 (or a group with no remeshed face) searches all."""
    iv = np.asarray(input_vertices, dtype=np.float64)
    fi = np.asarray(input_faces, dtype=np.int64)
    centres = iv[fi].mean(axis=1)
    if input_group is None or remeshed_group is None:
        return closest_faces(centres, vertices, faces)[0]
    ig = np.asarray(input_group, dtype=np.int64)
    rg = np.asarray(remeshed_group, dtype=np.int64)[np.arange(len(faces)) % len(remeshed_group)]
    if len(np.unique(rg)) == 1 and np.all((ig == rg[0]) | (ig < 0)):
        return closest_faces(centres, vertices, faces)[0]
    out = np.full(len(fi), -1, dtype=np.int64)
    order = np.argsort(rg, kind="stable")
    groups, starts = np.unique(rg[order], return_index=True)
    ends = np.r_[starts[1:], len(order)]
    for g, a, b in zip(groups, starts, ends, strict=True):
        rows = np.flatnonzero(ig == g)
        if len(rows) and g >= 0:
            sub = order[a:b]
            out[rows] = sub[closest_faces(centres[rows], vertices, faces[sub])[0]]
    rest = np.flatnonzero(out < 0)  # group -1, or a group with no remeshed face: search all
    if len(rest):
        out[rest] = closest_faces(centres[rest], vertices, faces)[0]
    return out


def propagation_inputs(
    h: MeshHierarchy,
    input_vertices: np.ndarray,
    input_faces: np.ndarray,
    face_map: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Indices and weights of the feature-propagation layer (paper Eq. 4).

    For each input face: ``idx [F_in, 4] int64`` = the nearest finest face ``f0`` (``face_map``,
    or computed by :func:`map_faces_to_surface`) and its three neighbours; ``weight [F_in, 4]
    float32`` = ``1 / D^2`` with ``D`` the distance between face centres, normalised to sum 1.
    A zero distance is clamped to ``tol.zero`` times the bounding-box diagonal, so that face
    takes (almost) all the weight.
    """
    iv = np.asarray(input_vertices, dtype=np.float64)
    fi = np.asarray(input_faces, dtype=np.int64)
    top = h.faces[-1]
    f0 = map_faces_to_surface(iv, fi, h.vertices, top) if face_map is None else face_map
    f0 = np.asarray(f0, dtype=np.int64)
    idx = np.concatenate([f0[:, None], h.neighbours[-1][f0]], axis=1)  # [F_in, 4]
    centre = h.vertices[top].mean(axis=1)  # [F_D, 3]
    c_in = iv[fi].mean(axis=1)  # [F_in, 3]
    d2 = ((centre[idx] - c_in[:, None, :]) ** 2).sum(axis=2)  # [F_in, 4]
    diag = float(np.linalg.norm(np.ptp(h.vertices, axis=0)))
    floor = (tol.zero * max(diag, 1.0)) ** 2
    lam = 1.0 / np.maximum(d2, floor)
    return idx, (lam / lam.sum(axis=1, keepdims=True)).astype(np.float32)
