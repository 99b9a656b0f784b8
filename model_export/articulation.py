"""Pose-like deformation of a labelled remesh: each part turns about the joint with its parent.

A segmentation's labels cut a surface into parts (connected regions of one label: a body's
thighs, calves, arms, head); the parts meet at joints. Bodies from a new source differ most in
pose (arms down, T-posed, crouched), which a global turn or scale does not change, so
:func:`articulate` bends the training shape at its joints: the largest part is the root (the
torso), the others hang off it in a tree (breadth first over the parts' shared edges); each part
big enough to be a limb turns by a random rotation about its joint (the mean of the vertices it
shares with its parent part), carrying everything further from the root with it.

The surface keeps its connectivity (the same remesh, faces and labels); only the finest
vertices move. A vertex on a joint stays with the part nearer the root, so the faces along a
joint stretch, as skin does.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components

from remesh.features import triangle_areas

__all__ = ["label_regions", "articulate", "axis_angle_matrix"]


def label_regions(neighbours: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """``[F] int64``: the region of each face, regions being the connected sets of faces of one
    label (through shared edges, ``neighbours[f, k]`` as in :class:`remesh.hierarchy.MeshHierarchy`;
    ``-1`` for no neighbour)."""
    nbr = np.asarray(neighbours, dtype=np.int64)
    labels = np.asarray(labels)
    f = np.repeat(np.arange(len(nbr)), nbr.shape[1])
    g = nbr.reshape(-1)
    keep = (g >= 0) & (labels[f] == labels[np.clip(g, 0, None)])
    n = len(nbr)
    adj = coo_matrix((np.ones(int(keep.sum())), (f[keep], g[keep])), shape=(n, n))
    _, region = connected_components(adj, directed=False)
    return region.astype(np.int64)


def axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """``[3, 3]`` rotation by ``angle`` radians about the unit vector ``axis`` (Rodrigues)."""
    x, y, z = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def articulate(
    vertices: np.ndarray,
    faces: np.ndarray,
    neighbours: np.ndarray,
    labels: np.ndarray,
    rng: np.random.Generator,
    angle_std: float,
    min_share: float = 0.01,
) -> np.ndarray:
    """``[V, 3] float64``: ``vertices`` with every part of at least ``min_share`` of the area
    (other than the root, the largest) turned about its joint by ``N(0, angle_std)`` radians
    about a uniformly random axis; parts are the :func:`label_regions` of the per-face
    ``labels``. Parts that no shared edge joins to the root (another piece of a multi-part
    remesh) stay where they are. ``angle_std <= 0``: the vertices unchanged."""
    v = np.asarray(vertices, dtype=np.float64).copy()
    if angle_std <= 0:
        return v
    faces = np.asarray(faces, dtype=np.int64)
    nbr = np.asarray(neighbours, dtype=np.int64)
    region = label_regions(nbr, labels)
    n_reg = int(region.max()) + 1
    if n_reg < 2:
        return v
    area = np.bincount(region, triangle_areas(v[faces]), n_reg)
    # region adjacency across label borders, weighted by nothing: the tree is breadth first
    f = np.repeat(np.arange(len(nbr)), nbr.shape[1])
    g = nbr.reshape(-1)
    ok = g >= 0
    a, b = region[f[ok]], region[g[ok]]
    cross = a != b
    adj = coo_matrix((np.ones(int(cross.sum())), (a[cross], b[cross])), shape=(n_reg, n_reg))
    root = int(np.argmax(area))
    order, parent = breadth_first_order(adj.tocsr(), root, directed=False,
                                        return_predecessors=True)
    depth = np.full(n_reg, np.iinfo(np.int64).max, dtype=np.int64)
    depth[root] = 0
    for r in order[1:]:
        depth[r] = depth[parent[r]] + 1
    # each vertex goes with the part nearest the root among the faces around it
    corner_depth = np.repeat(depth[region], 3)
    corner_region = np.repeat(region, 3)
    corners = faces.reshape(-1)
    vdepth = np.full(len(v), np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(vdepth, corners, corner_depth)
    vreg = np.full(len(v), -1, dtype=np.int64)
    nearest = corner_depth == vdepth[corners]
    vreg[corners[nearest]] = corner_region[nearest]
    # the subtree of each region: itself and every region below it, leaves first
    below: list[list[int]] = [[int(r)] for r in range(n_reg)]
    for r in order[:0:-1]:
        below[int(parent[r])] += below[int(r)]
    share = area / max(float(area.sum()), 1e-300)
    for r in order[1:]:
        r = int(r)
        if share[r] < min_share:
            continue  # a sliver of label noise: it moves with its parent, never on its own
        p = int(parent[r])
        # the joint: vertices of r's faces that belong to the parent
        on_joint = np.zeros(len(v), dtype=bool)
        on_joint[faces[region == r].reshape(-1)] = True
        on_joint &= vreg == p
        if not on_joint.any():
            continue
        joint = v[on_joint].mean(axis=0)
        axis = rng.normal(size=3)
        rot = axis_angle_matrix(axis, float(rng.normal(0.0, angle_std)))
        moving = np.isin(vreg, below[r])
        v[moving] = joint + (v[moving] - joint) @ rot.T
    return v
