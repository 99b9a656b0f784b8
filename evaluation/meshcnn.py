"""MeshCNN's soft per-edge accuracy (Hanocka et al. 2019), the COSEG figure the paper's table
sets beside per-face accuracy: the edges in MeshCNN's order (:func:`meshcnn_edges`, the order
of its ``.eseg`` / ``.seseg`` files) and a per-face answer scored on them
(:func:`soft_edge_accuracy`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["meshcnn_edges", "soft_edge_accuracy"]


def meshcnn_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The edges of a triangle mesh in MeshCNN's order (first appearance while scanning the
    faces, each face's edges ``(0, 1), (1, 2), (2, 0)``), the order of its ``.eseg`` / ``.seseg``
    files: ``(edges [E, 2] sorted vertex pairs, edge_faces [E, 2])``, the two faces beside each
    edge (the same face twice on a border edge; the first two on a non-manifold one)."""
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    pairs = np.sort(np.stack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1).reshape(-1, 2),
                    axis=1)  # [3F, 2], scan order
    _, first, inverse = np.unique(pairs, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(first, kind="stable")  # unique edges by first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    edge_of = rank[inverse]  # scan slot -> edge in MeshCNN order
    face_of = np.repeat(np.arange(len(f)), 3)
    edge_faces = np.full((len(order), 2), -1, dtype=np.int64)
    slot = np.argsort(edge_of, kind="stable")  # slots grouped by edge, in scan order
    starts = np.searchsorted(edge_of[slot], np.arange(len(order)))
    edge_faces[:, 0] = face_of[slot[starts]]
    nxt = np.minimum(starts + 1, len(slot) - 1)
    second = face_of[slot[nxt]]
    same_edge = edge_of[slot[nxt]] == np.arange(len(order))
    edge_faces[:, 1] = np.where(same_edge & (starts + 1 < len(slot)), second, edge_faces[:, 0])
    return pairs[first[order]], edge_faces


def soft_edge_accuracy(faces: np.ndarray, face_probabilities: np.ndarray, label_ids: Sequence[int],
                       soft_labels: np.ndarray) -> float:
    """MeshCNN's soft per-edge accuracy of a per-face answer: each edge (MeshCNN's order,
    :func:`meshcnn_edges`) takes the label of the mean probability of its two faces, and counts
    right when that label is one of its soft labels (``soft_labels [E, >=K]``, column ``id - 1``
    nonzero for label ``id``, as in MeshCNN's ``.seseg`` files)."""
    _, edge_faces = meshcnn_edges(faces)
    soft = np.asarray(soft_labels, dtype=np.float64).reshape(len(edge_faces), -1)
    p = np.asarray(face_probabilities, dtype=np.float64)
    pred = np.asarray(label_ids, dtype=np.int64)[(p[edge_faces[:, 0]] + p[edge_faces[:, 1]])
                                                 .argmax(axis=1)]
    col = pred - 1
    ok = (col >= 0) & (col < soft.shape[1])
    right = np.zeros(len(pred), dtype=bool)
    right[ok] = soft[np.flatnonzero(ok), col[ok]] > 0
    return float(right.mean()) if len(right) else float("nan")
