"""Score calibration of a classifier or segmenter, fitted on its validation answers.

Temperature scaling (Guo et al. 2017) fits one ``T`` by the negative log-likelihood of the
*voted* answer (``remesh.metrics.fit_temperature`` on ``[R, N, K]``: the mean of
``softmax(logits / T)`` over the remeshings, as the service answers; for a segmenter on a sample
of every mesh's uploaded faces). The out-of-distribution score is the squared Mahalanobis
distance of the penultimate features (``model_export.features_output``) to a Gaussian of the
training shapes' features (Lee et al. 2018; shrunk covariance), averaged over the model inputs
as the service does; for a model without the features output, the free energy
``-T logsumexp(logits / T)`` (Liu et al. 2020). The threshold is the ``1 - FALSE_ALARM``
quantile of the validation shapes, so at most that share of validation answers is flagged.
Measured on psb-classifier (validation 95th percentile vs a lone triangle, a sphere, a box,
noise blobs): the energy flagged only the blobs, the Mahalanobis distance all of them. The
fitted values go into ``manifest.json``
(``calibration``); ``service.answers`` applies them through ``remesh.metrics.Calibration``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from remesh.manifest import sha256_file
from remesh.metrics import (
    energy,
    expected_calibration_error,
    fit_temperature,
    gaussian_fit,
    load_stats,
    mahalanobis,
    save_stats,
    softmax,
    vote,
)

__all__ = ["FALSE_ALARM", "fit_calibration", "turned_upload"]

#: share of validation shapes the out-of-distribution threshold flags
FALSE_ALARM = 0.05
#: faces sampled per segmentation mesh for the temperature fit (all of them for the ECE)
_FACES_PER_MESH = 2000


def fit_calibration(task: str, logits: list[np.ndarray], targets: list[np.ndarray],
                    features: list[np.ndarray | None] | None = None,
                    train_features: list[np.ndarray] | None = None,
                    model_dir: Any = None) -> dict:
    """``logits[i]``: the raw logits of validation shape ``i`` (classify ``[R, K]``; segment
    ``[R, F_in, K]``), ``targets[i]`` its class index (classify) or per-face channel ids
    ``[F_in]`` (segment, -1 for faces without a label). Returns the manifest's ``calibration``:
    ``temperature``, ``ood_threshold``, ``false_alarm_rate`` and the ECE (15 bins) of the voted
    answers before and after scaling, with the number of shapes and samples used. The "after"
    ECE is in-sample (T was fitted on the same shapes); ``ece_after_cross_fitted`` is the honest
    one: the shapes split in two seeded halves, each scored with the T fitted on the other.

    With the pooled penultimate ``features[i] [R, C]`` of the validation shapes and those of the
    training shapes (``train_features``), the score is the Mahalanobis distance to a Gaussian of
    the training features, saved as ``model_dir/ood.npz``; else the energy of the logits."""
    if task not in ("classify", "segment") or not logits:
        raise ValueError(f"calibration needs classify/segment answers, got {task!r}")
    rng = np.random.default_rng(0)
    fit_z, fit_y, all_z, all_y = [], [], [], []
    for z, y in zip(logits, targets, strict=True):
        z = np.asarray(z, dtype=np.float64)
        if task == "classify":
            fit_z.append(z[:, None, :])  # [R, 1, K]
            fit_y.append(np.array([int(y)]))
        else:
            y = np.asarray(y, dtype=np.int64)
            ok = np.flatnonzero(y >= 0)
            pick = rng.choice(ok, min(len(ok), _FACES_PER_MESH), replace=False)
            fit_z.append(z[:, pick])  # [R, n, K]
            fit_y.append(y[pick])
        all_z.append(z)
        all_y.append(y)
    t = fit_temperature(np.concatenate(fit_z, axis=1), np.concatenate(fit_y))
    ece = {"before": _voted_ece(task, all_z, all_y, np.ones(len(all_z))),
           "after": _voted_ece(task, all_z, all_y, np.full(len(all_z), t))}  # fmt: skip
    # the in-sample "after" flatters: fit T on one half of the shapes, score the other half
    fold = rng.permutation(len(all_z)) % 2
    temps = np.ones(len(all_z))
    for k in (0, 1):
        on = np.flatnonzero(fold != k)
        if len(on):
            t_k = fit_temperature(np.concatenate([fit_z[i] for i in on], axis=1),
                                  np.concatenate([fit_y[i] for i in on]))  # fmt: skip
            temps[fold == k] = t_k
    ece["cross"] = _voted_ece(task, all_z, all_y, temps)
    extra: dict[str, Any] = {"ood_score": "energy"}
    if features and train_features and all(f is not None for f in features):
        mean, precision = gaussian_fit(np.concatenate(train_features))
        stats = Path(model_dir) / "ood.npz"
        save_stats(stats, mean, precision)
        mean, precision = load_stats(str(stats))  # as the service will read them (float32)
        scores = np.array([float(np.mean(mahalanobis(f, mean, precision))) for f in features])
        extra = {"ood_score": "mahalanobis", "ood_stats": stats.name,
                 "ood_stats_sha256": sha256_file(stats),
                 "train_shapes": len(train_features)}  # fmt: skip
    else:
        scores = np.array([float(np.mean(energy(z, t))) for z in all_z])
    threshold = float(np.quantile(scores, 1.0 - FALSE_ALARM, method="higher"))
    return {
        "temperature": round(t, 6),
        "ood_threshold": round(threshold, 6),
        **extra,
        "false_alarm_rate": float(np.mean(scores > threshold)),
        "ece_before": round(ece["before"], 6),
        "ece_after": round(ece["after"], 6),
        "ece_after_cross_fitted": round(ece["cross"], 6),
        "shapes": len(logits),
        "fit_samples": int(sum(len(y) for y in fit_y)),
    }


def _voted_ece(task: str, logits: list[np.ndarray], targets: list, temps: np.ndarray) -> float:
    """ECE (15 bins) of the service's voted answers, shape ``i`` scaled by ``temps[i]``."""
    probs, ys = [], []
    for z, y, temp in zip(logits, targets, temps, strict=True):
        p = vote(softmax(zi / temp, axis=-1) for zi in z)  # the service's answer
        if task == "classify":
            probs.append(p[None])
            ys.append(np.array([int(y)]))
        else:
            probs.append(p[y >= 0])
            ys.append(y[y >= 0])
    return expected_calibration_error(np.concatenate(probs), np.concatenate(ys))


def turned_upload(path: Any, turn: str, key: str) -> tuple[bytes, str]:
    """The upload bytes of ``path`` turned by a random rotation of kind ``turn`` (``none``,
    ``axis``, ``so3``: ``remesh.features.random_rotation``) seeded by ``key`` (the shape id), so
    every run turns a shape the same way. ``none``: the file as it is. The turned mesh is sent
    as binary PLY with the faces in the file's order (per-face labels stay valid)."""
    import zlib

    from remesh.features import random_rotation
    from remesh.io import export_bytes, load

    data = path.read_bytes()
    ext = path.suffix[1:].lower()
    if turn == "none":
        return data, ext
    vertices, faces = load(data, ext)
    rot = random_rotation(np.random.default_rng(zlib.crc32(key.encode())), turn)
    return export_bytes(vertices @ rot.T, faces, "ply"), "ply"
