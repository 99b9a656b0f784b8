"""Score calibration of a classifier or segmenter, fitted on its validation answers.

Temperature scaling (Guo et al. 2017) fits one ``T`` by the negative log-likelihood (or, with
``score="brier"``, the Brier score; the manifest records which: ``temperature_score``) of the
answers the service gives by default: **one remeshing per request** (``votes=1``; with test-time
``rotations`` the answer is already their vote). Every remeshing of a validation shape is one
such answer, and ``subdivnet evaluate --calibrate`` pools them as uploaded and under random
SO(3) turns, as real uploads come in any orientation. For a segmenter the fit samples every
mesh's uploaded faces. A vote over several remeshings is less sure than each of them, so the
answers voted over ``v`` = 2..R of the validation remeshings get their own ``T``
(``temperature_by_votes``), which the service applies to a ``votes=v`` request
(``remesh.metrics.Calibration.temperature_for``).

The ECE (15 bins) is reported for single answers and for answers voted over all R remeshings
(with their own ``T``), each with its **noise floor**: the
mean ECE that a perfectly calibrated model with the same confidences would show on as many
answers (labels drawn right with probability = confidence), and a **p-value**: the share of
such draws whose ECE is at least the measured one (under 0.05: miscalibrated beyond noise).
Answers of one shape (its remeshings, its turns) are not independent: a hard shape is hard in
every orientation. So the floor and p-value come twice: drawn as independent answers (the
lower bound of the floor) and ``_by_shape``, every answer of a shape drawn with one uniform
number (right where it is under the answer's confidence: a shape is easy or hard for all its
answers alike; for a segmenter, per shape and face), the upper bound. Measured on
shapedb-classifier's 284 validation shapes: the 4-vote answers as uploaded and turned agree on
right or wrong for 95% of the shapes (confidence correlation 0.97), and their floor is 0.064 by
shape against 0.052 as 568 independent answers. On a few dozen shapes the floor of the voted
answers is 0.05 to 0.07, so only a figure well above its floor says the model is
miscalibrated. ``ece_after`` is in-sample
(``T`` fitted on the same shapes); ``ece_after_cross_fitted`` scores each half of the shapes
with the ``T`` of the other half (a shape's entries under several turns stay in one half).

The out-of-distribution score is the squared Mahalanobis distance of the penultimate features
(``model_export.features_output``) to a Gaussian of the training shapes' features (Lee et al.
2018; shrunk covariance), averaged over the model inputs of one answer as the service does; for
a model without the features output, the free energy ``-T logsumexp(logits / T)`` (Liu et al.
2020). The threshold is the ``1 - FALSE_ALARM`` quantile over the validation answers, so at
most that share of them is flagged. Measured on psb-classifier (validation 95th percentile vs a
lone triangle, a sphere, a box, noise blobs): the energy flagged only the blobs, the Mahalanobis
distance all of them. The fitted values go into ``manifest.json`` (``calibration``);
``service.answers`` applies them through ``remesh.metrics.Calibration``.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from remesh.manifest import sha256_file
from remesh.metrics import (
    MATCH_TERMS,
    TEMPERATURE_SCORES,
    energy,
    expected_calibration_error,
    fit_match,
    fit_temperature,
    gaussian_fit,
    load_stats,
    mahalanobis,
    ranked_match_probabilities,
    save_stats,
    softmax,
    vote,
)

__all__ = ["FALSE_ALARM", "MATCH_TOP", "fit_calibration", "fit_embed_calibration",
           "calibrated_eces", "reliability_error", "turned_upload"]

#: share of validation answers the out-of-distribution threshold flags
FALSE_ALARM = 0.05
#: faces sampled per segmentation answer for the temperature fit (the ECE: all of them, or
#: :data:`_ECE_FACES_PER_MESH`)
_FACES_PER_MESH = 2000
#: a segmenter's answers on a mesh with more labelled faces are scored on this many of them
#: (a seeded sample, the same under every turn of the shape): the calibration of psb-parts'
#: 144 answers of up to 54k faces x 86 channels otherwise needs more than this machine's 24 GB
_ECE_FACES_PER_MESH = 4000
#: label draws of the noise floor
_FLOOR_DRAWS = 100
#: the hits of each validation answer an embedder's match calibration is fitted on (a
#: search's default ``k``)
MATCH_TOP = 10


def fit_calibration(task: str, logits: list[np.ndarray], targets: list[np.ndarray],
                    features: list[np.ndarray | None] | None = None,
                    train_features: list[np.ndarray] | None = None,
                    model_dir: Any = None, groups: Sequence[str] | None = None,
                    rotations: int = 1, score: str = "nll") -> dict:
    """``logits[i]``: the raw logits of validation entry ``i`` (one shape, as uploaded or turned)
    over its remeshings, ``rotations`` consecutive rows per remeshing (classify ``[A * r, K]``;
    segment ``[A * r, F_in, K]``); ``targets[i]`` its class index (classify) or per-face channel
    ids ``[F_in]`` (segment, -1 for faces without a label); ``groups[i]`` the shape it is (entries
    of one shape under several turns share a group: the cross-fitting splits by shape; default:
    every entry its own shape). Every temperature minimises ``score`` (``brier`` or ``nll``:
    ``remesh.metrics.fit_temperature``); the cross-fitted ECE is reported under both scores
    (``ece_after_cross_fitted_by_score``). Returns the manifest's ``calibration``: ``temperature``,
    ``temperature_by_votes``, ``ood_threshold``, ``false_alarm_rate`` and the ECE figures of the
    module docstring, with the numbers of shapes and answers used.

    With the pooled penultimate ``features[i] [A * r, C]`` of the validation entries and those
    of the training shapes (``train_features``), the score is the Mahalanobis distance to a
    Gaussian of the training features, saved as ``model_dir/ood.npz``; else the energy."""
    if task not in ("classify", "segment") or not logits:
        raise ValueError(f"calibration needs classify/segment answers, got {task!r}")
    groups = list(groups) if groups is not None else [str(i) for i in range(len(logits))]
    if len(groups) != len(logits):
        raise ValueError(f"{len(groups)} groups for {len(logits)} entries")
    rng = np.random.default_rng(0)
    answers, ys, picks = [], [], []
    for z, y, g in zip(logits, targets, groups, strict=True):
        z = np.asarray(z)
        if len(z) % rotations:
            raise ValueError(f"{len(z)} logit rows are not whole answers of {rotations} rows")
        if task == "classify":
            ys.append(np.array([int(y)]))
            picks.append(None)
        else:
            y = np.asarray(y, dtype=np.int64)
            ok = np.flatnonzero(y >= 0)
            if len(ok) > _ECE_FACES_PER_MESH:  # a large mesh: the same faces under every turn
                keep = np.sort(np.random.default_rng(zlib.crc32(str(g).encode())).choice(
                    ok, _ECE_FACES_PER_MESH, replace=False))
                z, y = z[:, keep], y[keep]
                ok = np.arange(len(keep))
            ys.append(y)
            picks.append(rng.choice(ok, min(len(ok), _FACES_PER_MESH), replace=False))
        z = np.asarray(z, dtype=np.float32 if task == "segment" else np.float64)
        answers.append(z.reshape(len(z) // rotations, rotations, *z.shape[1:]))  # [A, r, ...]

    def fit(votes: int, entries: Sequence[int], by: str = score) -> float:
        """T of the answers voted over ``votes`` remeshings (every remeshing its own answer
        when 1), fitted on ``entries``."""
        zs, ts = [], []
        for i in entries:
            z, y, pick = answers[i], ys[i], picks[i]
            n = len(z) // votes  # whole answers of ``votes`` remeshings
            z = z[: n * votes].reshape(n, votes * rotations, *z.shape[2:])  # [n, v*r, ...]
            if task == "classify":
                zs.append(z.transpose(1, 0, 2))  # [v*r, n, K]
                ts.append(np.repeat(y, n))
            else:
                zs.append(np.concatenate(list(z[:, :, pick]), axis=1))  # [v*r, n * faces, K]
                ts.append(np.tile(y[pick], n))
        return fit_temperature(np.concatenate(zs, axis=1), np.concatenate(ts), by)

    everyone = range(len(answers))
    t = fit(1, everyone)
    most = min(len(z) for z in answers)  # remeshings every entry has
    by_votes = {v: fit(v, everyone) for v in range(2, most + 1)}
    # cross-fitting: fit T on one half of the shapes, score the other half
    names = sorted(set(groups))
    half = dict(zip(names, rng.permutation(len(names)) % 2, strict=True))
    fold = np.array([half[g] for g in groups])

    def cross_fitted(by: str) -> float:
        temps = np.ones(len(answers))
        for k in (0, 1):
            if np.any(fold != k):
                temps[fold == k] = fit(1, np.flatnonzero(fold != k), by)
        return _ece(_answers(task, answers, ys, temps, votes=1))

    by_score = {by: cross_fitted(by) for by in TEMPERATURE_SCORES}
    ones = np.ones(len(answers))
    shape_of = np.array([names.index(g) for g in groups])

    def floors(prefix: str, scored: tuple[np.ndarray, ...]) -> dict[str, float]:
        """Noise floor and p-value of the answers ``scored``, independent and by shape."""
        out = {}
        for suffix, questions in (("", None), ("_by_shape", scored[2])):
            draws = calibrated_eces(scored[0], rng, questions)
            out[f"{prefix}noise_floor{suffix}"] = float(draws.mean())
            out[f"{prefix}p_value{suffix}"] = float(np.mean(draws >= _ece(scored)))
        return out

    single = _answers(task, answers, ys, np.full(len(answers), t), votes=1, shapes=shape_of)
    ece = {
        "ece_before": _ece(_answers(task, answers, ys, ones, votes=1)),
        "ece_after": _ece(single),
        "ece_after_cross_fitted": by_score[score],
        **floors("ece_", single),
    }
    if by_votes:  # the answers voted over every remeshing, scaled by the T of that count
        voted = _answers(task, answers, ys, np.full(len(answers), by_votes[most]), votes=most,
                         shapes=shape_of)  # fmt: skip
        ece |= {"ece_voted_before": _ece(_answers(task, answers, ys, ones, votes=most)),
                "ece_voted_after": _ece(voted), **floors("ece_voted_", voted)}
    extra: dict[str, Any] = {"ood_score": "energy"}
    if features and train_features and all(f is not None for f in features):
        # one score per answer: its rows (the rotations of one remeshing) averaged
        per_answer = [a for f in features for a in f.reshape(-1, rotations, f.shape[-1])]
        extra, scores = _ood_stats(model_dir, np.concatenate(train_features), per_answer)
        extra["train_shapes"] = len(train_features)
    else:
        scores = np.array([float(np.mean(energy(a, t))) for z in answers for a in z])
    extra["temperature_by_votes"] = {str(v): round(tv, 6) for v, tv in by_votes.items()}
    thr = _threshold(scores)
    return {
        "temperature": round(t, 6),
        "ood_threshold": thr["ood_threshold"],
        **extra,
        "false_alarm_rate": thr["false_alarm_rate"],
        **{k: round(v, 6) for k, v in ece.items()},
        "ece_after_cross_fitted_by_score": {k: round(v, 6) for k, v in by_score.items()},
        "temperature_score": score,
        "fitted_on": "single answers (votes=1)",
        "votes_voted": most,
        "shapes": len(names),
        "answers": int(sum(len(z) for z in answers)),
    }


def _ood_stats(model_dir: Any, train: np.ndarray, answers: list[np.ndarray]
               ) -> tuple[dict[str, Any], np.ndarray]:  # fmt: skip
    """Fit the Gaussian of the training features ``train [N, C]``, save it as
    ``model_dir/ood.npz`` and score each validation answer's features ``answers[i] [n_i, C]``
    (mean over its rows) as the service will, from the saved float32 statistics."""
    mean, precision = gaussian_fit(train)
    stats = Path(model_dir) / "ood.npz"
    save_stats(stats, mean, precision)
    mean, precision = load_stats(str(stats))
    scores = np.array([float(np.mean(mahalanobis(f, mean, precision))) for f in answers])
    return {"ood_score": "mahalanobis", "ood_stats": stats.name,
            "ood_stats_sha256": sha256_file(stats)}, scores  # fmt: skip


def _threshold(scores: np.ndarray) -> dict[str, float]:
    """The out-of-distribution threshold flagging at most ``FALSE_ALARM`` of ``scores``."""
    threshold = float(np.quantile(scores, 1.0 - FALSE_ALARM, method="higher"))
    return {"ood_threshold": round(threshold, 6),
            "false_alarm_rate": float(np.mean(scores > threshold))}  # fmt: skip


def fit_embed_calibration(queries: np.ndarray, query_labels: Sequence[Any],
                          query_rows: Sequence[int], groups: Sequence[str],
                          database: np.ndarray, database_labels: Sequence[Any],
                          features: Sequence[np.ndarray], train_features: Sequence[np.ndarray],
                          model_dir: Any) -> dict:
    """The calibration of an embedder, fitted on its validation answers.

    ``queries [M, E]``: the service's answers (one remeshing each, L2-normalised) of the
    validation shapes, as uploaded and turned; ``query_labels[i]`` the class, ``groups[i]`` the
    shape (its answers stay in one half of the cross-fitting), ``query_rows[i]`` its own row
    of ``database [N, E]`` (every shape of the folder as a gallery stores it: as uploaded, one
    remeshing; ``database_labels [N]`` their classes) and ``features[i] [r, C]`` the hidden
    features of its model inputs (its rotations); ``train_features`` those of the training
    shapes.

    * Out of distribution: the squared Mahalanobis distance of an answer's hidden features to
      a Gaussian of the training shapes' (saved as ``model_dir/ood.npz``; the mean over the
      answer's inputs, as the service scores it); the threshold flags at most ``FALSE_ALARM``
      of the validation answers. The embedding itself cannot tell (module
      ``model_export.features_output``).
    * ``match``: Platt scaling of each answer's top ``MATCH_TOP`` hits (what a search shows)
      to "of the query's class", on their cosine and the log of their rank
      (:func:`remesh.metrics.fit_match`), so it carries this folder's class odds. The
      calibration error is cross-fitted (each half of the shapes scored by the fit of the
      other half) over the first hits and over the top ``MATCH_TOP``: the gap between the
      probability and how often such hits are right, over 15 bins of the probability
      (:func:`reliability_error`), each with its noise floor (a hit shown again under another
      turn shares its draw) and p-value."""
    q = np.asarray(queries, dtype=np.float64)
    db = np.asarray(database, dtype=np.float64)
    rows = np.asarray(query_rows, dtype=np.int64)
    db_y = np.asarray(database_labels)
    if not (len(q) == len(query_labels) == len(rows) == len(groups) == len(features)
            ) or len(q) == 0:  # fmt: skip
        raise ValueError("queries, their labels, rows, groups and features must have one entry "
                         "each")
    if len(train_features) < 2:
        raise ValueError(f"{len(train_features)} training shapes: the out-of-distribution "
                         "statistics need at least 2")
    rng = np.random.default_rng(0)
    extra, scores = _ood_stats(model_dir, np.concatenate(train_features), features)
    sims = q @ db.T  # [M, N]
    sims[np.arange(len(q)), rows] = -np.inf  # a shape is not its own hit
    shown = min(MATCH_TOP, len(db) - 1)  # the shape itself is never among them
    if shown < 1:
        raise ValueError("the database holds no other shape to search")
    top = np.argsort(-sims, axis=1, kind="stable")[:, :shown]  # [M, shown], best first
    s_top = np.take_along_axis(sims, top, axis=1)
    y_top = np.asarray(query_labels)[:, None] == db_y[top]
    ranks = np.broadcast_to(np.arange(1, top.shape[1] + 1), top.shape)
    names = sorted(set(groups))
    if len(names) < 2:
        raise ValueError("the match calibration is cross-fitted over halves of the validation "
                         f"shapes: it needs at least 2, got {len(names)}")
    half = dict(zip(names, rng.permutation(len(names)) % 2, strict=True))
    fold = np.array([half[g] for g in groups])
    w = fit_match(s_top, ranks, y_top)
    crossed = np.full(s_top.shape, np.nan)  # each answer's hits scored by the other half's fit
    for k in (0, 1):
        other = fit_match(s_top[fold != k], ranks[fold != k], y_top[fold != k])
        crossed[fold == k] = ranked_match_probabilities(s_top[fold == k], *other)
    shape_of = np.array([names.index(g) for g in groups])
    questions = shape_of[:, None] * len(db) + top  # (shape, hit): the same hit under a turn
    figures: dict[str, Any] = {}
    for k in (1, MATCH_TOP):  # (the top MATCH_TOP: all ``shown`` in a smaller database)
        p, y = crossed[:, :k].reshape(-1), y_top[:, :k].reshape(-1)
        err = reliability_error(p, y)
        floor = _reliability_floor(p, questions[:, :k].reshape(-1), rng)
        figures |= {f"match_ece_top{k}_cross_fitted": round(err, 6),
                    f"match_ece_top{k}_noise_floor_by_shape": round(float(floor.mean()), 6),
                    f"match_ece_top{k}_p_value_by_shape": float(np.mean(floor >= err))}
    return {
        **extra,
        **_threshold(scores),
        "train_shapes": len(train_features),
        "match": dict(zip(MATCH_TERMS, (round(v, 6) for v in w), strict=True)),
        "match_hits": int(y_top.size),
        f"match_top{MATCH_TOP}_same_class_rate": round(float(y_top.mean()), 6),
        **figures,
        "match_top1_mean_probability": round(float(crossed[:, 0].mean()), 6),
        "match_top1_right": round(float(y_top[:, 0].mean()), 6),
        "fitted_on": "single answers (votes=1)",
        "shapes": len(names),
        "answers": len(q),
    }


def reliability_error(p: np.ndarray, y: np.ndarray, bins: int = 15) -> float:
    """The calibration error of probabilities ``p [N]`` of a yes/no outcome ``y [N]``: over
    ``bins`` equal-width bins of ``p``, the gap between the mean probability and the share of
    yes, weighted by the bin's share (unlike the top-label ECE of ``[1 - p, p]``, a bin of
    p = 0.3 does not pool with p = 0.7, where the errors of the two could cancel)."""
    p = np.asarray(p, dtype=np.float64).reshape(-1)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    if len(p) != len(y) or len(p) == 0:
        raise ValueError(f"need probabilities and outcomes of one length, got {len(p)}, {len(y)}")
    which = np.clip((p * bins).astype(np.int64), 0, bins - 1)
    gap = np.abs(np.bincount(which, p, bins) - np.bincount(which, y, bins))
    return float(gap.sum() / len(p))


def _reliability_floor(p: np.ndarray, questions: np.ndarray, rng: np.random.Generator
                       ) -> np.ndarray:  # fmt: skip
    """``[_FLOOR_DRAWS]`` :func:`reliability_error` of outcomes drawn yes with probability
    ``p`` (perfect calibration), one uniform number per ``questions`` id."""
    _, q = np.unique(questions, return_inverse=True)
    q = q.reshape(-1)
    n = int(q.max()) + 1 if len(q) else 0
    return np.array([reliability_error(p, rng.random(n)[q] < p) for _ in range(_FLOOR_DRAWS)])


def _answers(task: str, answers: list[np.ndarray], ys: list[np.ndarray], temps: np.ndarray,
             votes: int, shapes: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """The service's answers voted over ``votes`` remeshings, scaled by ``temps[i]``:
    ``(probabilities [M, K], labels [M], questions [M])``, one row per answer (each entry's
    remeshings taken ``votes`` at a time) and labelled face (segment). ``questions`` numbers
    what each row is about: shape ``shapes[i]`` (default: entry ``i``) and, for a segmenter,
    face ``j``; every answer of a shape (its remeshings, its turns) shares it."""
    shapes = np.arange(len(answers)) if shapes is None else np.asarray(shapes)
    probs, labels, keys = [], [], []
    for z, y, temp, shape in zip(answers, ys, temps, shapes, strict=True):
        per = [vote(softmax(zr / temp, axis=-1) for zr in a) for a in z]  # one per remeshing
        faces = np.zeros(1, dtype=np.int64) if task == "classify" else np.flatnonzero(y >= 0)
        for k in range(len(per) // votes):
            p = vote(per[k * votes:(k + 1) * votes])
            p = p[None] if task == "classify" else p[y >= 0]
            probs.append(p)
            labels.append(y if task == "classify" else y[y >= 0])
            keys.append(np.stack([np.full(len(faces), shape), faces], 1))
    _, questions = np.unique(np.concatenate(keys), axis=0, return_inverse=True)
    return np.concatenate(probs), np.concatenate(labels), questions.reshape(-1)


def _ece(answers: tuple[np.ndarray, ...]) -> float:
    return expected_calibration_error(answers[0], answers[1])


def calibrated_eces(probabilities: np.ndarray, rng: np.random.Generator | None = None,
                    questions: np.ndarray | None = None) -> np.ndarray:
    """``[_FLOOR_DRAWS]`` ECEs (15 bins) of a perfectly calibrated model with these answers'
    ``probabilities [M, K]``: each answer's top class drawn right with probability equal to its
    confidence. Rows with the same ``questions`` id (default: all different) share one draw:
    the same question asked again (a shape's turns) is answered right or wrong alike."""
    rng = rng or np.random.default_rng(0)
    p = np.asarray(probabilities, dtype=np.float64)
    top = p.argmax(axis=1)
    wrong = (top + 1) % p.shape[1]
    conf = p[np.arange(len(p)), top]
    _, q = np.unique(np.arange(len(p)) if questions is None else questions, return_inverse=True)
    q = q.reshape(-1)
    n = int(q.max()) + 1 if len(q) else 0
    return np.array([
        expected_calibration_error(p, np.where(rng.random(n)[q] < conf, top, wrong))
        for _ in range(_FLOOR_DRAWS)
    ])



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
