"""Synthetic meshes with subdivision sequence connectivity, for tests, tracing and benchmarks.

numpy only (no torch). A closed genus-0 base mesh with any even number of faces ``F_0 >= 4``
(convex hull of a Fibonacci sphere), subdivided ``D`` times 1-to-4 in the block child order of
``layers.py``, with the index tensors of the ONNX contract (``nbr{d}``, ``ring{d}``,
``dil{r}_{d}``) and base-level padding for batches of different base sizes. Export uses it to
build example inputs; the real pipeline builds the same tensors in ``remesh/``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull

from remesh.batching import pad_face_ids
from remesh.manifest import parse_index_name
from remesh.rings import kernel5_rings, zigzag_dilated
from remesh.topology import face_neighbours

__all__ = [
    "sphere_base",
    "subdivide_block",
    "sphere_levels",
    "level_indices",
    "synthetic_inputs",
]


def sphere_base(n_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed outward-oriented triangle mesh with ``n_faces`` faces (even, >= 4):
    ``(vertices [V, 3] f64, faces [F_0, 3] i64)`` with ``V = F_0 / 2 + 2``."""
    if n_faces < 4 or n_faces % 2:
        raise ValueError(f"n_faces must be even and >= 4, got {n_faces}")
    n_v = n_faces // 2 + 2
    i = np.arange(n_v) + 0.5
    phi = np.arccos(1 - 2 * i / n_v)
    theta = np.pi * (1 + 5**0.5) * i
    v = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
    faces = ConvexHull(v).simplices.astype(np.int64)
    normals = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    flip = (normals * v[faces].mean(axis=1)).sum(axis=1) < 0
    faces[flip] = faces[flip][:, ::-1]
    assert len(faces) == n_faces, (len(faces), n_faces)
    return v, faces


def subdivide_block(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """1-to-4 midpoint split; child ``k`` of face ``i`` is ``k * F + i``:
    ``k < 3``: ``(v_k, m_k, m_{k-1})``, ``k = 3``: ``(m_0, m_1, m_2)``, ``m_k`` = midpoint of
    edge ``(v_k, v_{k+1})``. Returns ``(vertices [V', 3], faces [4F, 3])``."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.stack([f, np.roll(f, -1, axis=1)], axis=2).reshape(-1, 2)  # edge k of face i
    key = np.sort(e, axis=1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    mid = len(vertices) + inv.reshape(-1, 3)  # [F, 3]: m_k
    new_v = np.concatenate([vertices, 0.5 * (vertices[uniq[:, 0]] + vertices[uniq[:, 1]])])
    kids = [np.stack([f[:, k], mid[:, k], mid[:, (k - 1) % 3]], 1) for k in range(3)]
    kids.append(mid)
    return new_v, np.concatenate(kids)


def sphere_levels(base_faces: int, depth: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """``(vertices, level_faces)`` with ``level_faces[d]: [F_0 * 4**d, 3]``."""
    v, f = sphere_base(base_faces)
    levels = [f]
    for _ in range(depth):
        v, f = subdivide_block(v, f)
        levels.append(f)
    return v, levels


def level_indices(level_faces: list[np.ndarray], names: list[str]) -> dict[str, np.ndarray]:
    """Named index arrays (``nbr{d}``, ``ring{d}``, ``dil{r}_{d}``) of one mesh, ``[F_d, n]``."""
    nbrs: dict[int, np.ndarray] = {}
    out: dict[str, np.ndarray] = {}
    for name in names:
        spec = parse_index_name(name)
        if spec is None:
            continue
        if spec.level not in nbrs:
            nbrs[spec.level] = face_neighbours(level_faces[spec.level])
        nbr = nbrs[spec.level]
        if spec.kind == "nbr":
            out[name] = nbr
        elif spec.kind == "ring":
            out[name] = kernel5_rings(level_faces[spec.level], nbr)
        else:
            out[name] = zigzag_dilated(level_faces[spec.level], nbr, spec.dilation)
    return out


def synthetic_inputs(
    base_faces: list[int],
    depth: int,
    names: list[str],
    channels: int = 13,
    seed: int = 0,
    pad_to: int | None = None,
) -> dict[str, np.ndarray]:
    """A padded batch (one mesh per entry of ``base_faces``) of named model inputs:
    ``feats [B, C, F_D]`` f32 (random), ``mask [B, P_0]`` f32, index arrays ``[B, P_d, n]`` i64,
    with ``P_0 = max(base_faces + [pad_to])``. Padded faces index themselves, have zero features."""
    rng = np.random.default_rng(seed)
    p0 = max([*base_faces, pad_to or 0])
    b = len(base_faces)
    out: dict[str, np.ndarray] = {
        "feats": np.zeros((b, channels, p0 * 4**depth), np.float32),
        "mask": np.zeros((b, p0), np.float32),
    }
    idx_names = [n for n in names if parse_index_name(n) is not None]
    for n in idx_names:
        spec = parse_index_name(n)
        assert spec is not None
        f_d = p0 * 4**spec.level
        out[n] = np.repeat(np.arange(f_d, dtype=np.int64)[None, :, None], b, 0)
        out[n] = np.ascontiguousarray(np.repeat(out[n], spec.width, 2))
    for i, f0 in enumerate(base_faces):
        _, levels = sphere_levels(f0, depth)
        out["mask"][i, :f0] = 1.0
        real = pad_face_ids(np.arange(f0 * 4**depth), f0, p0)
        out["feats"][i][:, real] = rng.standard_normal((channels, len(real))).astype(np.float32)
        for n, a in level_indices(levels, idx_names).items():
            rows = pad_face_ids(np.arange(len(a)), f0, p0)
            out[n][i, rows] = pad_face_ids(a, f0, p0)
    return {k: v for k, v in out.items() if k in names or k == "feats"}
