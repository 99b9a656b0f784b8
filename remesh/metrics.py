"""Evaluation figures shared by training (model_export) and ``subdivnet evaluate`` (service).

Pure numpy: classification accuracy and confusion matrix, the voting rule, and the standard
shape-retrieval figures of the Princeton Shape Benchmark (NN, first tier, second tier, DCG, mAP),
where each shape queries all others and a retrieved shape is relevant when its class matches.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "confusion_matrix",
    "softmax",
    "vote",
    "retrieval_metrics",
    "expected_calibration_error",
    "fit_temperature",
    "TEMPERATURE_SCORES",
    "energy",
    "mahalanobis",
    "gaussian_fit",
    "fit_match",
    "match_probability",
    "ranked_match_probabilities",
    "MATCH_TERMS",
    "Calibration",
    "load_stats",
    "save_stats",
    "choose_group",
]


def confusion_matrix(y_true: Sequence[int], y_pred: Sequence[int], n_classes: int) -> np.ndarray:
    """``[K, K] int64``: row = true class, column = predicted class."""
    cm = np.zeros((n_classes, n_classes), dtype=np.int64)
    np.add.at(cm, (np.asarray(y_true, dtype=np.int64), np.asarray(y_pred, dtype=np.int64)), 1)
    return cm


def choose_group(face_probabilities: np.ndarray, groups: Sequence[dict[str, Any]]
                 ) -> tuple[int, float, np.ndarray]:  # fmt: skip
    """The part set an answer over a union of sets is given in: ``(set index, its share of the
    probability over the faces, [F, k] the faces' probabilities within it, renormalised)``;
    the set with the largest total probability (``groups[i]["channels"]``: its channels)."""
    p = np.asarray(face_probabilities, dtype=np.float64)
    mass = np.array([p[:, g["channels"]].sum() for g in groups]) / max(1, len(p))
    best = int(mass.argmax())
    within = p[:, groups[best]["channels"]]
    within = within / np.maximum(within.sum(axis=1, keepdims=True), 1e-12)
    return best, float(mass[best]), within


def softmax(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Numerically stable softmax along ``axis`` (float64)."""
    x = np.asarray(x, dtype=np.float64)
    x = x - x.max(axis=axis, keepdims=True)
    e = np.exp(x)
    return e / e.sum(axis=axis, keepdims=True)


def vote(probabilities: np.ndarray | Iterable[np.ndarray]) -> np.ndarray:
    """The one voting rule (training validation, ``subdivnet evaluate`` and the service): the
    mean of the class probabilities over the votes (remeshings, rotations).

    ``probabilities [R, ..., K]`` (``R`` votes; ``...`` empty for a shape, ``F_in`` for faces),
    or an iterable of ``R`` arrays ``[..., K]`` (summed one at a time, never stacked) ->
    ``[..., K]``; the voted label is its argmax over ``K``. Soft voting, not a majority of hard
    labels: a vote that is almost undecided weighs less than a confident one."""
    total: np.ndarray | None = None
    n = 0
    for p in probabilities:
        p = np.asarray(p, dtype=np.float64)
        if total is None:
            total = p.copy()
        elif p.shape != total.shape:
            raise ValueError(f"votes of shapes {total.shape} and {p.shape}")
        else:
            total += p
        n += 1
    if total is None or total.ndim < 1:
        raise ValueError("need at least one vote of class probabilities [..., K]")
    return total / n


def expected_calibration_error(
    probabilities: np.ndarray, labels: Sequence[int], bins: int = 15
) -> float:
    """ECE (Guo et al. 2017): over ``bins`` equal-width bins of the top probability, the mean
    gap between confidence and accuracy, weighted by the bin's share of the samples.
    ``probabilities [N, K]``, ``labels [N]`` class indices."""
    p = np.asarray(probabilities, dtype=np.float64)
    y = np.asarray(labels, dtype=np.int64)
    if p.ndim != 2 or len(p) != len(y) or len(y) == 0:
        raise ValueError(f"need probabilities [N, K] and labels [N], got {p.shape}, {y.shape}")
    conf = p.max(axis=1)
    right = (p.argmax(axis=1) == y).astype(np.float64)
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.searchsorted(edges, conf, side="left") - 1, 0, bins - 1)
    n = np.bincount(which, minlength=bins).astype(np.float64)
    gap = np.abs(np.bincount(which, conf, bins) - np.bincount(which, right, bins))
    return float(gap.sum() / len(y)) if n.sum() else 0.0


#: what a temperature can be fitted by (:func:`fit_temperature`), the default first
TEMPERATURE_SCORES = ("nll", "brier")


def fit_temperature(logits: np.ndarray, labels: Sequence[int], score: str = "nll") -> float:
    """Temperature scaling (Guo et al. 2017): the ``T > 0`` minimising the mean ``score`` of
    ``softmax(logits / T)``, searched on ``log T`` in ``[log 0.05, log 20]``: ``nll``, the
    negative log-likelihood, or ``brier``, the Brier score (squared distance of the
    probabilities to the one-hot label, Brier 1950). Both are proper scores. The log-likelihood
    is ruled by the few answers that are sure and wrong, so where those are many it can cool a
    model more than its calibration gap asks, which the Brier score does not (measured on
    shapedb-classifier, 50% right: cross-fitted ECE 0.0505 by NLL, 0.035 by Brier). But on
    psb-classifier's 144 answers voted over 4 remeshings (92% right) the Brier fit came out at
    T 0.089, every score near 1, where the NLL fit gave 0.764: a bounded score lets a few wrong
    answers cost little at any sharpness, which the log-likelihood of a wrong answer forbids.
    So ``nll`` is the default.

    ``logits [N, K]``, or ``[R, N, K]`` for ``R`` votes of each sample: then the score is
    that of the voted answer (:func:`vote`, the mean probability, as the service answers); a
    vote of several remeshings is less sure than each of them, so a ``T`` fitted on single
    votes over-corrects it. ``labels [N]``."""
    from scipy.optimize import minimize_scalar

    if score not in TEMPERATURE_SCORES:
        raise ValueError(f"temperature score {score!r} is not one of {TEMPERATURE_SCORES}")
    z = np.asarray(logits, dtype=np.float64)
    z = z[None] if z.ndim == 2 else z
    y = np.asarray(labels, dtype=np.int64)
    if z.ndim != 3 or z.shape[1] != len(y) or len(y) == 0:
        raise ValueError(f"need logits [N, K] or [R, N, K], labels [N]; got {z.shape}, {y.shape}")
    rows = np.arange(len(y))

    def loss(log_t: float) -> float:
        p = softmax(z / np.exp(log_t), axis=-1).mean(axis=0)  # [N, K]
        if score == "nll":
            return float(-np.mean(np.log(np.maximum(p[rows, y], 1e-300))))
        p[rows, y] -= 1.0
        return float(np.mean(np.sum(p * p, axis=1)))

    res = minimize_scalar(loss, bounds=(np.log(0.05), np.log(20.0)), method="bounded",
                          options={"xatol": 1e-4})  # fmt: skip
    return float(np.exp(res.x))


def energy(logits: np.ndarray, temperature: float = 1.0) -> np.ndarray:
    """Free energy ``-T logsumexp(logits / T)`` over the last axis (Liu et al. 2020, "Energy-
    based out-of-distribution detection"): low on inputs like the training data, high on
    others."""
    from scipy.special import logsumexp

    return -temperature * logsumexp(np.asarray(logits, dtype=np.float64) / temperature, axis=-1)


def mahalanobis(features: np.ndarray, mean: np.ndarray, precision: np.ndarray) -> np.ndarray:
    """``[N]`` squared Mahalanobis distances of ``features [N, C]`` to a Gaussian of the
    training features (``mean [C]``, ``precision [C, C]``; Lee et al. 2018)."""
    d = np.asarray(features, dtype=np.float64) - mean
    return np.einsum("nc,cd,nd->n", d, precision, d)


def gaussian_fit(features: np.ndarray, shrinkage: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """``(mean [C], precision [C, C])`` of ``features [N, C]``; the covariance is shrunk toward
    its mean variance (``(1 - s) S + s tr(S) / C I``), so it stays invertible with fewer
    samples than channels."""
    x = np.asarray(features, dtype=np.float64)
    if x.ndim != 2 or len(x) < 2:
        raise ValueError(f"need features [N >= 2, C], got {x.shape}")
    mean = x.mean(axis=0)
    cov = np.cov(x, rowvar=False)
    c = cov.shape[0]
    cov = (1 - shrinkage) * cov + shrinkage * np.trace(cov) / c * np.eye(c)
    return mean, np.linalg.inv(cov)


#: the match calibration's coefficients, in :func:`match_probability`'s order
MATCH_TERMS = ("slope", "intercept", "rank")


def match_probability(similarities: Any, ranks: Any, slope: float, intercept: float,
                      rank: float = 0.0) -> np.ndarray:
    """``sigmoid(slope * s + intercept + rank * log(r))``: the probability that a search hit of
    cosine similarity ``s`` at rank ``r`` (1 = the first hit) is of the query's class
    (:func:`fit_match`)."""
    from scipy.special import expit

    s = np.asarray(similarities, dtype=np.float64)
    r = np.asarray(ranks, dtype=np.float64)
    return expit(slope * s + intercept + rank * np.log(np.maximum(r, 1.0)))


def ranked_match_probabilities(similarities: Any, slope: float, intercept: float,
                               rank: float = 0.0) -> np.ndarray:
    """:func:`match_probability` of hits listed best first (``similarities [..., K]``, ranks
    1..K along the last axis), made non-increasing down the list by a running minimum. The
    fitted rank term is positive on the shipped embedders (at one cosine, a later hit sits in
    a denser, more often same-class neighbourhood), so two hits of nearly equal cosine came out
    surer the lower they ranked; a list a user reads top down must not promise more further
    down, and the minimum only ever lowers a probability, to its better-ranked neighbour's."""
    s = np.asarray(similarities, dtype=np.float64)
    ranks = np.arange(1, s.shape[-1] + 1) if s.ndim else np.ones(())
    return np.minimum.accumulate(match_probability(s, ranks, slope, intercept, rank), axis=-1)


def fit_match(similarities: np.ndarray, ranks: np.ndarray, same: np.ndarray
              ) -> tuple[float, float, float]:  # fmt: skip
    """Platt scaling (Platt 1999) of search hits: ``(slope, intercept, rank)`` of the logistic
    regression of ``same [N]`` (the hit is of the query's class) on its cosine similarity
    ``similarities [N]`` and the log of its rank ``ranks [N]`` (1-based), by maximum
    likelihood (``scipy.optimize.minimize``, L-BFGS, exact gradient; Platt's smoothed
    targets). The rank term is there because one cosine means less in a dense part of the
    gallery: measured on shapedb-embedder, fitted on the cosine alone the first hits came out
    9 points surer than they were right. The probability carries the class odds of the
    gallery it is fitted on."""
    from scipy.optimize import minimize
    from scipy.special import expit, log_expit

    s = np.asarray(similarities, dtype=np.float64).reshape(-1)
    r = np.log(np.maximum(np.asarray(ranks, dtype=np.float64).reshape(-1), 1.0))
    y = np.asarray(same, dtype=np.float64).reshape(-1)
    if not (len(s) == len(r) == len(y)) or len(s) == 0 or not (0 < y.sum() < len(y)):
        raise ValueError(f"need similarities, ranks and labels of one length with both "
                         f"outcomes, got {len(s)}, {len(r)}, {len(y)} ({int(y.sum())} same)")
    # optimised on standardised terms (a term that does not vary is left out), mapped back
    mu = np.array([s.mean(), r.mean()])
    sd = np.array([s.std(), r.std()])
    on = sd > 1e-9
    terms = (np.stack([s, r], axis=1) - mu) / np.where(on, sd, 1.0)
    x = np.column_stack([np.ones_like(s), terms[:, on]])
    # Platt's targets, (N+ + 1) / (N+ + 2) and 1 / (N- + 2): a finite fit where the classes
    # separate (a small gallery), and no change to speak of with many hits
    pos = float(y.sum())
    y = np.where(y > 0, (pos + 1) / (pos + 2), 1 / (len(y) - pos + 2))

    def loss(w: np.ndarray) -> tuple[float, np.ndarray]:
        z = x @ w
        nll = -np.mean(y * log_expit(z) + (1 - y) * log_expit(-z))
        return float(nll), x.T @ (expit(z) - y) / len(y)  # d nll / d w

    prior = float(np.clip(y.mean(), 1e-6, 1 - 1e-6))
    w0 = np.zeros(x.shape[1])
    w0[0] = np.log(prior / (1 - prior))
    res = minimize(loss, w0, jac=True, method="L-BFGS-B")
    if not np.all(np.isfinite(res.x)) or np.linalg.norm(loss(res.x)[1]) > 1e-3:
        raise ValueError(f"the match calibration did not converge: {res.message}")
    coef = np.zeros(2)
    coef[on] = res.x[1:] / sd[on]
    if not coef[0] > 0:
        raise ValueError(f"closer hits are not likelier matches (slope {coef[0]:.3g}): the "
                         "embedding does not rank these shapes")
    slope, rank = (float(v) for v in coef)
    intercept = float(res.x[0] - coef @ mu)
    return slope, intercept, rank


_STATS: dict[str, tuple[np.ndarray, np.ndarray]] = {}


@dataclass(frozen=True)
class Calibration:
    """A model's calibration (``manifest.calibration``): scores are ``softmax(logits / T)``,
    ``T`` the ``temperature`` of one remeshing's answer, or for an answer voted over ``votes``
    remeshings the ``temperature_by_votes`` entry of the largest count up to ``votes`` (a vote
    is less sure than each of its remeshings; without entries, ``temperature`` serves all). An
    input is in distribution when its out-of-distribution score is at most ``ood_threshold``
    (set on validation so that ``false_alarm_rate`` of it is flagged). The score
    (``ood_score``) is ``mahalanobis``, the mean over the model inputs of the squared
    Mahalanobis distance of their penultimate features to the training features (statistics in
    the model folder's ``ood_stats`` file), or ``energy``, the mean energy of the logits (an
    embedder's features are its hidden layer's, as a classifier's). An embedder's ``match``
    (``{"slope", "intercept", "rank"}``: :func:`fit_match`) turns a search hit's cosine and
    rank into the probability that it is of the query's class."""

    temperature: float = 1.0
    ood_threshold: float | None = None
    ood_score: str = "energy"
    #: ``(mean [C], precision [C, C])`` of the training features (mahalanobis)
    stats: tuple[np.ndarray, np.ndarray] | None = None
    #: ``((votes, T), ...)`` ascending, for answers voted over at least ``votes`` remeshings
    by_votes: tuple[tuple[int, float], ...] = ()
    #: embed: ``(slope, intercept, rank)`` of :func:`match_probability`
    match: tuple[float, float, float] | None = None

    @classmethod
    def from_manifest(cls, calibration: dict[str, Any] | None, model_dir: Any = None
                      ) -> Calibration:  # fmt: skip
        from .manifest import calibration_match, calibration_temperatures

        c = calibration or {}
        t, by_votes = calibration_temperatures(c)  # ManifestError (a ValueError) when bad
        thr = c.get("ood_threshold")
        score = str(c.get("ood_score", "energy"))
        stats = None
        if score == "mahalanobis" and thr is not None:
            if model_dir is None or not c.get("ood_stats"):
                raise ValueError("a mahalanobis calibration needs its model folder and stats")
            stats = load_stats(f"{model_dir}/{c['ood_stats']}")
        elif score not in ("energy", "mahalanobis"):
            raise ValueError(f"unknown ood_score {score!r}")
        match = calibration_match(c)  # ManifestError when bad
        return cls(t, None if thr is None else float(thr), score, stats, by_votes, match)

    def temperature_for(self, votes: int = 1) -> float:
        """``T`` of an answer voted over ``votes`` remeshings."""
        return next((tv for v, tv in reversed(self.by_votes) if v <= votes), self.temperature)

    def probabilities(self, logits: np.ndarray, axis: int = -1, votes: int = 1) -> np.ndarray:
        """``softmax(logits / T)`` with the ``T`` of an answer voted over ``votes``."""
        return softmax(np.asarray(logits, dtype=np.float64) / self.temperature_for(votes),
                       axis=axis)

    def score(self, logits: np.ndarray, features: np.ndarray | None) -> float:
        """The out-of-distribution score of one answer: ``logits [N, ..., K]`` and pooled
        ``features [N, C]`` of its ``N`` model inputs."""
        if self.ood_score == "mahalanobis":
            if features is None or self.stats is None:
                raise ValueError("the mahalanobis score needs the model's features output")
            return float(np.mean(mahalanobis(features, *self.stats)))
        return float(np.mean(energy(logits, self.temperature)))

    def match_probabilities(self, similarities: Sequence[float]) -> list[float] | None:
        """Search hits' cosines, best first -> the probability of each that it is of the
        query's class (:func:`ranked_match_probabilities`); None for a model without a match
        calibration."""
        if self.match is None:
            return None
        return [float(p) for p in ranked_match_probabilities(list(similarities), *self.match)]

    def in_distribution(self, logits: np.ndarray | None, features: np.ndarray | None = None
                        ) -> bool | None:  # fmt: skip
        """None without a threshold; else whether the score is at most the threshold."""
        if self.ood_threshold is None:
            return None
        return bool(self.score(logits, features) <= self.ood_threshold)

    def ood_ratio(self, logits: np.ndarray | None, features: np.ndarray | None = None
                  ) -> float | None:  # fmt: skip
        """The mahalanobis score over its threshold (at most 1: in distribution), comparable
        between models; None without such a threshold (an energy score may be negative)."""
        if self.ood_threshold is None or self.ood_score != "mahalanobis":
            return None
        return float(self.score(logits, features) / self.ood_threshold)


def load_stats(path: str) -> tuple[np.ndarray, np.ndarray]:
    """``(mean, precision)`` from an ``.npz`` written by :func:`save_stats` (cached)."""
    if path not in _STATS:
        with np.load(path) as z:
            _STATS[path] = (z["mean"].astype(np.float64), z["precision"].astype(np.float64))
    return _STATS[path]


def save_stats(path: Any, mean: np.ndarray, precision: np.ndarray) -> None:
    """Write the Gaussian of the training features (float32) for :func:`load_stats`."""
    np.savez(path, mean=mean.astype(np.float32), precision=precision.astype(np.float32))
    _STATS.pop(str(path), None)


def retrieval_metrics(embeddings: np.ndarray, labels: Sequence[int],
                      queries: Sequence[int] | None = None, metric: str = "cosine"
                      ) -> dict[str, float]:  # fmt: skip
    """Retrieval figures with cosine similarity (or ``metric="euclidean"``: the nearest by
    distance, for descriptors that are not directions); ``queries`` (indices) default to every
    shape.

    Each query ranks all other shapes. With ``C`` the number of other shapes of its class:
    NN = top-1 relevant; first tier = relevant share in the top ``C``; second tier = in the top
    ``2C``; DCG = sum over relevant ranks ``i`` (1-based) of ``1 / log2(i + 1)`` (rank 1 counts 1),
    normalised by its ideal value; mAP = mean of the average precision.
    """
    x = np.asarray(embeddings, dtype=np.float64)
    y = np.asarray(labels)
    q_idx = np.arange(len(x)) if queries is None else np.asarray(queries, dtype=np.int64)
    if metric == "euclidean":
        sq = (x ** 2).sum(axis=1)
        sims = -np.sqrt(np.maximum(sq[q_idx, None] + sq[None] - 2.0 * x[q_idx] @ x.T, 0.0))
    elif metric == "cosine":
        x = x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
        sims = x[q_idx] @ x.T
    else:
        raise ValueError(f"metric must be cosine or euclidean, got {metric!r}")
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
