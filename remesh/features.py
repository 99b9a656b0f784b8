"""Input features of SubdivNet (paper Sec. 3.8): the same code for training and serving.

``face_features(vertices, faces) -> [13, F] float32``, channels in this order::

    0      face area
    1-3    interior angles at corners 0, 1, 2 (radians)
    4-6    face normal . vertex normal at corners 0, 1, 2 (curvature; vertex normal = area-weighted
           mean of the incident face normals, normalised)
    7-9    face centre (mean of the corners)
    10-12  face normal (unit)

Channels 0-6 describe shape, 7-12 pose. Degenerate faces (zero area, repeated corners) give 0 for
area, normal and normal products and finite angles (``atan2``); no NaN ever comes out.
Bump ``FEATURE_VERSION`` whenever a channel changes: it is written into every model manifest and
the service refuses a model whose feature version differs.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .hierarchy import MeshHierarchy
from .manifest import FRAMES
from .tolerances import tol

__all__ = [
    "FEATURE_VERSION",
    "N_FEATURES",
    "normalize_unit_cube",
    "face_features",
    "hierarchy_features",
    "CUBE_ROTATIONS",
    "ROTATION_MODES",
    "random_rotation",
    "FRAMES",
    "canonical_rotation",
    "signed_principal_axes",
    "triangle_areas",
    "frame_rotation",
]

FEATURE_VERSION = 1
N_FEATURES = 13


def _cube_rotations() -> np.ndarray:
    """The 24 rotations of the cube (signed permutation matrices with determinant +1): the
    identity and the three half turns about the axes first (the diagonal ones: the sign flips
    that a pca frame cannot tell apart, a group of four), then the rest by rotation angle (90,
    120, 180 degrees) and lexicographically."""
    import itertools

    mats = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            m[np.arange(3), perm] = signs
            if np.linalg.det(m) > 0:
                mats.append(m)
    angle = [np.arccos(np.clip((np.trace(m) - 1) / 2, -1, 1)) for m in mats]
    flips = [bool(np.allclose(m, np.diag(np.diag(m)))) for m in mats]
    order = sorted(range(len(mats)), key=lambda i: (not flips[i], round(angle[i], 6),
                                                    mats[i].ravel().tolist()))
    return np.stack([mats[i] for i in order])


#: ``[24, 3, 3]``: the rotations by multiples of 90 degrees about the axes (the training-time
#: rotation augmentation); ``CUBE_ROTATIONS[0]`` is the identity, ``[:4]`` the sign flips of a
#: pca frame. A manifest's ``rotations = R`` runs every remeshing in the first R of them and
#: averages the outputs (test-time voting).
CUBE_ROTATIONS = _cube_rotations()

#: kinds of random rotation: ``axis`` (random multiples of pi/2 about x, y and z: the 24 turns of
#: the cube) and ``so3`` (uniform over all rotations); ``none`` is the identity
ROTATION_MODES = ("none", "axis", "so3")


def random_rotation(rng: np.random.Generator, mode: str = "axis") -> np.ndarray:
    """A random rotation ``[3, 3]`` (apply as ``v @ R.T``), for training augmentation and for
    turning evaluation inputs alike. ``axis``: random multiples of pi/2 about x, y, z in turn
    (three integer draws); ``so3``: uniform (Shoemake: a normalised Gaussian quaternion)."""
    if mode == "none":
        return np.eye(3)
    if mode == "axis":
        r = np.eye(3)
        for axis in range(3):
            k = int(rng.integers(4))
            c, s = np.round(np.cos(k * np.pi / 2)), np.round(np.sin(k * np.pi / 2))
            i, j = [a for a in range(3) if a != axis]
            m = np.eye(3)
            m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
            r = m @ r
        return r
    if mode == "so3":
        w, x, y, z = rng.normal(size=4)
        n = np.sqrt(w * w + x * x + y * y + z * z) or 1.0
        w, x, y, z = w / n, x / n, y / n, z / n
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])  # fmt: skip
    raise ValueError(f"rotation mode must be one of {ROTATION_MODES}, got {mode!r}")


def canonical_rotation(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The rotation ``[3, 3]`` (apply as ``v @ R.T``) taking the surface to its principal axes.

    Rows are the eigenvectors of the area-weighted second moment of the surface about its
    area-weighted centroid, largest first (exact for a triangle: the centroid, corner and
    mid-edge moments), each signed so the surface's third moment along it is positive, the last
    one then signed for determinant +1. Turning the input by any rotation ``Q`` turns the result
    by ``Q.T`` on the right (``canonical_rotation(v @ Q.T) @ Q == canonical_rotation(v)``) except
    where two moments (nearly) tie: a symmetric axis order or sign stays ambiguous, which is why
    a model in this frame still trains with the 24 cube turns.
    """
    v = np.asarray(vertices, dtype=np.float64)
    tri = v[np.asarray(faces, dtype=np.int64)]  # [F, 3, 3]
    area = triangle_areas(tri)
    total = float(area.sum())
    if total <= tol.zero:
        return np.eye(3)
    w = area / total
    centre = np.einsum("f,fc->c", w, tri.mean(axis=1))
    d = tri - centre  # [F, 3, 3]
    # second moment of a triangle per unit area: (sum_i p_i p_i^T + (sum p)(sum p)^T) / 12
    s = d.sum(axis=1)
    m2 = (np.einsum("fkc,fkd->fcd", d, d) + np.einsum("fc,fd->fcd", s, s)) / 12.0
    cov = np.einsum("f,fcd->cd", w, m2)
    # third moment along each axis, from a 7-point triangle rule (corners, mid-edges, centroid)
    mid = 0.5 * (d + d[:, [1, 2, 0]])
    pts = np.concatenate([d, mid, d.mean(axis=1, keepdims=True)], axis=1)  # [F, 7, 3]
    wts = np.array([3, 3, 3, 8, 8, 8, 27], dtype=np.float64) / 60.0
    return signed_principal_axes(cov, lambda r: np.einsum("f,k,fkc->c", w, wts, (pts @ r.T) ** 3))


def signed_principal_axes(cov: np.ndarray, third_moment: Callable[[np.ndarray], np.ndarray]
                          ) -> np.ndarray:  # fmt: skip
    """``[3, 3]`` rows: the eigenvectors of the second moment ``cov``, largest first, each
    signed so that ``third_moment(rows) [3]`` (the shape's third moment along each row) is
    positive, the last then signed for determinant +1: the one sign rule of the pca frame of
    a surface (:func:`canonical_rotation`) and of a point cloud (``remesh.scans``)."""
    _, vecs = np.linalg.eigh(cov)
    r = vecs[:, ::-1].T.copy()  # rows: axes, largest moment first
    r[third_moment(r) < 0] *= -1.0
    if np.linalg.det(r) < 0:
        r[2] *= -1.0
    return r


def frame_rotation(h: MeshHierarchy, frame: str) -> np.ndarray | None:
    """The rotation ``[3, 3]`` (apply as ``v @ R.T``) into ``frame`` (:data:`FRAMES`) of the
    finest surface of ``h``: :func:`canonical_rotation` for ``pca``, None for ``input``."""
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
    return canonical_rotation(h.vertices, h.faces[-1]) if frame == "pca" else None


def triangle_areas(tri: np.ndarray) -> np.ndarray:
    """``[F]`` areas of the triangles ``tri [F, 3, 3]`` (corners, e.g. ``vertices[faces]``)."""
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def normalize_unit_cube(vertices: np.ndarray) -> np.ndarray:
    """``[V, 3] -> [V, 3] float64``: bounding box centred at 0, longest side scaled to 1.

    A mesh whose bounding box has no extent is only centred.
    """
    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    side = float((hi - lo).max())
    scale = 1.0 / side if side > tol.zero else 1.0
    return (v - 0.5 * (lo + hi)) * scale


def _unit(x: np.ndarray) -> np.ndarray:
    """Rows of ``x [N, 3]`` scaled to unit length; rows of (near) zero length become 0."""
    n = np.linalg.norm(x, axis=1, keepdims=True)
    return np.where(n > tol.zero, x / np.maximum(n, tol.zero), 0.0)


def face_features(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``[13, F] float32`` features of ``faces: [F, 3] int64, CCW`` over ``vertices: [V, 3]``
    (channel order in the module docstring). Vertices are used as given (no normalisation)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]  # [F, 3, 3] corners
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # [F, 3], |cross| = 2 area
    area = 0.5 * np.linalg.norm(cross, axis=1)  # [F]
    normal = _unit(cross)  # [F, 3]

    angles = np.empty((len(f), 3))
    for k in range(3):
        e1 = tri[:, (k + 1) % 3] - tri[:, k]
        e2 = tri[:, (k + 2) % 3] - tri[:, k]
        angles[:, k] = np.arctan2(np.linalg.norm(np.cross(e1, e2), axis=1), (e1 * e2).sum(axis=1))

    # area-weighted vertex normals: sum of (2 * area * unit normal) = sum of cross products
    n_v = len(v)
    corner = f.reshape(-1)
    vn = np.stack(
        [np.bincount(corner, weights=np.repeat(cross[:, c], 3), minlength=n_v) for c in range(3)],
        axis=1,
    )
    vn = _unit(vn)  # [V, 3]
    curv = np.einsum("fc,fkc->fk", normal, vn[f])  # [F, 3]

    centre = tri.mean(axis=1)  # [F, 3]
    out = np.concatenate([area[:, None], angles, curv, centre, normal], axis=1)  # [F, 13]
    return np.ascontiguousarray(out.T, dtype=np.float32)


def hierarchy_features(
    h: MeshHierarchy,
    scale: np.ndarray | None = None,
    rotation: np.ndarray | None = None,
    frame: str = "input",
) -> np.ndarray:
    """``[13, F_D] float32`` features of the finest level of ``h``.

    With ``frame="pca"`` the vertices are first turned into the finest surface's principal axes
    (:func:`frame_rotation`). Then they are rotated by ``rotation: [3, 3]`` when given
    (``v @ rotation.T``: augmentation or test-time turns; the two compose into one turn),
    normalised to the unit cube (:func:`normalize_unit_cube`) and multiplied by ``scale: [3]``
    when given (random anisotropic scaling for training augmentation). A caller turning one
    hierarchy many times passes ``rotation @ frame_rotation(h, frame)`` with the ``input`` frame
    instead, so the frame is computed once.
    """
    pre = frame_rotation(h, frame)
    if rotation is not None:
        rotation = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    turn = pre if rotation is None else rotation if pre is None else rotation @ pre
    v = np.asarray(h.vertices, dtype=np.float64)
    if turn is not None:
        v = v @ turn.T
    v = normalize_unit_cube(v)
    if scale is not None:
        s = np.asarray(scale, dtype=np.float64).reshape(3)
        v = v * s[None, :]
    return face_features(v, h.faces[-1])
