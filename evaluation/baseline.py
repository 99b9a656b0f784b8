"""The classic baseline beside every shapedb figure: global shape descriptors
(:mod:`remesh.descriptors`) of each upload, classified by a random forest trained on the
split's training shapes, and retrieved by their standardised distance with no training.

``subdivnet evaluate MODEL DATA --split S --baseline`` computes it in the same run, on the same
uploads (turned the same way under ``--turn``), and prints it beside the model's figures:

* classification: a 500-tree random forest (scikit-learn, ``random_state=0``) on the
  descriptors of the split's ``train`` shapes (plus ``--baseline-extra`` folders, e.g.
  ``shapedb_extra``), top-1 / top-5 / per class on the evaluated shapes;
* retrieval: each column standardised over the database, each block (the globals, each
  histogram) weighted to the same total, Euclidean distance: NN, first / second tier, DCG, mAP
  (``remesh.metrics.retrieval_metrics``) of the evaluated shapes against the whole folder.
"""

from __future__ import annotations

import logging
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["descriptors_of", "baseline_figures", "standardised"]

log = logging.getLogger(__name__)

N_TREES = 500


def _one(path: str, turn: str, sid: str) -> np.ndarray | None:
    from remesh.descriptors import shape_descriptors
    from remesh.errors import MeshError
    from remesh.io import load

    from .calibration import turned_upload

    try:
        data, ext = turned_upload(Path(path), turn, sid)
        v, f = load(data, ext)
        return shape_descriptors(v, f, seed=0)
    except (MeshError, ValueError) as e:
        log.warning("no descriptors for %s: %s", sid, e)
        return None


def descriptors_of(samples: list[Any], turn: str = "none", workers: int = 2
                   ) -> dict[str, np.ndarray]:  # fmt: skip
    """``{id: descriptor vector}`` of every sample that loads (``Sample.path``, turned as the
    evaluation turns it)."""
    ctx = get_context("spawn")
    with ProcessPoolExecutor(max(1, workers), mp_context=ctx) as pool:
        rows = pool.map(_one, [str(s.path) for s in samples], [turn] * len(samples),
                        [s.id for s in samples], chunksize=8)
        return {s.id: d for s, d in zip(samples, rows, strict=True) if d is not None}


def standardised(x: np.ndarray) -> np.ndarray:
    """Columns to zero mean and unit variance over the rows, then each descriptor block scaled
    so that all blocks weigh the same in a Euclidean distance."""
    from remesh.descriptors import descriptor_blocks

    z = (x - x.mean(axis=0)) / np.maximum(x.std(axis=0), 1e-9)
    for b in descriptor_blocks():
        z[:, b] /= np.sqrt(b.stop - b.start)
    return z


def baseline_figures(desc: dict[str, np.ndarray], database: list[Any], queries: list[Any],
                     train: list[Any], workers: int = 2) -> dict[str, Any]:
    """The baseline's classification (trained on ``train``) and retrieval (``queries`` against
    ``database``) figures."""
    from sklearn.ensemble import RandomForestClassifier

    from remesh.metrics import retrieval_metrics

    out: dict[str, Any] = {"descriptors": "remesh.descriptors (6 globals + A3, D1..D4 x 20 bins)"}
    fit = [s for s in train if s.id in desc]
    test = [s for s in queries if s.id in desc]
    if fit and test:
        classes = sorted({s.label for s in fit})
        rf = RandomForestClassifier(n_estimators=N_TREES, random_state=0, n_jobs=workers)
        rf.fit(np.stack([desc[s.id] for s in fit]), [s.label for s in fit])
        p = rf.predict_proba(np.stack([desc[s.id] for s in test]))
        order = np.argsort(-p, axis=1)
        names = np.asarray(rf.classes_)
        y = np.array([s.label for s in test])
        top1 = names[order[:, 0]] == y
        top5 = np.array([y[i] in names[order[i, :5]] for i in range(len(y))])
        per_class = {c: float(top1[y == c].mean()) for c in classes if (y == c).any()}
        out["classification"] = {"model": f"random forest, {N_TREES} trees", "trained_on":
                                 len(fit), "evaluated": len(test), "accuracy": float(top1.mean()),
                                 "top5": float(top5.mean()), "per_class_accuracy": per_class}
    db = [s for s in database if s.id in desc]
    if db:
        z = standardised(np.stack([desc[s.id] for s in db]))
        ids = {s.id: i for i, s in enumerate(db)}
        q = [ids[s.id] for s in queries if s.id in ids]
        out["retrieval"] = {**retrieval_metrics(z, [s.label for s in db], q, metric="euclidean"),
                            "queries": len(q), "database": len(db)}
    return out
