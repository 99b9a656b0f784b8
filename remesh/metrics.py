"""Evaluation figures shared by training (model_export) and ``subdivnet evaluate`` (service).

Pure numpy: classification accuracy and confusion matrix, majority voting, and the standard
shape-retrieval figures of the Princeton Shape Benchmark (NN, first tier, second tier, DCG, mAP),
where each shape queries all others and a retrieved shape is relevant when its class matches.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["confusion_matrix", "majority_vote", "retrieval_metrics"]


def confusion_matrix(y_true: Sequence[int], y_pred: Sequence[int], n_classes: int) -> np.ndarray:
    """``[K, K] int64``: row = true class, column = predicted class."""
    cm = np.zeros((n_classes, n_classes), dtype=np.int64)
    np.add.at(cm, (np.asarray(y_true, dtype=np.int64), np.asarray(y_pred, dtype=np.int64)), 1)
    return cm


def majority_vote(predictions: Sequence[int], scores: np.ndarray | None = None) -> int:
    """Most frequent prediction; ties broken by the larger summed score, then the smaller id."""
    preds = np.asarray(predictions, dtype=np.int64)
    counts = np.bincount(preds)
    best = np.flatnonzero(counts == counts.max())
    if len(best) > 1 and scores is not None:
        summed = np.asarray(scores, dtype=np.float64).sum(axis=0)
        return int(best[np.argmax(summed[best])])
    return int(best[0])


def retrieval_metrics(embeddings: np.ndarray, labels: Sequence[int],
                      queries: Sequence[int] | None = None) -> dict[str, float]:
    """Retrieval figures with cosine similarity; ``queries`` (indices) default to every shape.

    Each query ranks all other shapes. With ``C`` the number of other shapes of its class:
    NN = top-1 relevant; first tier = relevant share in the top ``C``; second tier = in the top
    ``2C``; DCG = sum over relevant ranks ``i`` (1-based) of ``1 / log2(i + 1)`` (rank 1 counts 1),
    normalised by its ideal value; mAP = mean of the average precision.
    """
    x = np.asarray(embeddings, dtype=np.float64)
    x = x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
    y = np.asarray(labels)
    q_idx = np.arange(len(x)) if queries is None else np.asarray(queries, dtype=np.int64)
    sims = x[q_idx] @ x.T
    out = {"nn": [], "first_tier": [], "second_tier": [], "dcg": [], "map": []}
    for row, q in enumerate(q_idx):
        s = sims[row].copy()
        s[q] = -np.inf
        order = np.argsort(-s, kind="stable")[:-1]  # drop the query itself (ranked last)
        rel = (y[order] == y[q]).astype(np.float64)
        c = int(rel.sum())
        if c == 0:
            continue
        out["nn"].append(rel[0])
        out["first_tier"].append(rel[:c].sum() / c)
        out["second_tier"].append(rel[: 2 * c].sum() / c)
        disc = 1.0 / np.log2(np.arange(2, len(rel) + 2))
        out["dcg"].append(float((rel * disc).sum() / disc[:c].sum()))
        hits = np.cumsum(rel)
        ranks = np.flatnonzero(rel) + 1
        out["map"].append(float(np.mean(hits[ranks - 1] / ranks)))
    return {k: float(np.mean(v)) if v else float("nan") for k, v in out.items()}
