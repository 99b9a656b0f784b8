"""Quality of a remeshing against its input: distances, flipped faces, angles.

Used by the tests (invariants with stated bounds) and by ``benchmarks/remesh.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import point_cloud_utils as pcu

from .sampling import sample_surface

__all__ = ["RemeshQuality", "remesh_quality", "face_normals", "min_angles"]


@dataclass(frozen=True)
class RemeshQuality:
    #: two-sided Hausdorff distance, % of the input's bounding-box diagonal
    hausdorff_pct: float
    #: mean of the two one-sided mean distances, % of the diagonal
    mean_pct: float
    #: share of remeshed faces whose normal opposes the input's at the closest point
    flipped_share: float
    #: smallest interior angle of the remeshed faces, degrees
    min_angle_deg: float


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``[F, 3]`` unit normals (zero for degenerate faces)."""
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def min_angles(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``[F]`` smallest interior angle of each face, degrees."""
    tri = vertices[faces]
    angles = []
    for k in range(3):
        a = tri[:, (k + 1) % 3] - tri[:, k]
        b = tri[:, (k + 2) % 3] - tri[:, k]
        cos = np.einsum("ij,ij->i", a, b) / np.maximum(
            np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300
        )
        angles.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return np.min(angles, axis=0)


def _sample(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int) -> np.ndarray:
    pts, _ = sample_surface(vertices, faces, n, np.random.default_rng(seed))
    # the face centres too, so that every face is probed at least once
    return np.concatenate([pts, vertices[faces].mean(axis=1)])


def remesh_quality(
    input_vertices: np.ndarray,
    input_faces: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    samples: int = 20_000,
    seed: int = 0,
) -> RemeshQuality:
    """Compare a remeshing ``(vertices, faces)`` with its input surface."""
    vi = np.ascontiguousarray(input_vertices, dtype=np.float64)
    fi = np.ascontiguousarray(input_faces, dtype=np.int64)
    vo = np.ascontiguousarray(vertices, dtype=np.float64)
    fo = np.ascontiguousarray(faces, dtype=np.int64)
    diag = float(np.linalg.norm(vi.max(axis=0) - vi.min(axis=0)))
    p_out = _sample(vo, fo, samples, seed)
    p_in = _sample(vi, fi, samples, seed + 1)
    d_out, _, _ = pcu.closest_points_on_mesh(p_out, vi, fi)
    d_in, _, _ = pcu.closest_points_on_mesh(p_in, vo, fo)
    centres = vo[fo].mean(axis=1)
    _, fid, _ = pcu.closest_points_on_mesh(centres, vi, fi)
    dots = np.einsum("ij,ij->i", face_normals(vo, fo), face_normals(vi, fi)[fid])
    return RemeshQuality(
        hausdorff_pct=100.0 * max(float(d_out.max()), float(d_in.max())) / diag,
        mean_pct=100.0 * 0.5 * (float(d_out.mean()) + float(d_in.mean())) / diag,
        flipped_share=float(np.mean(dots < 0)),
        min_angle_deg=float(min_angles(vo, fo).min()),
    )
