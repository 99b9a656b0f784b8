"""evaluation.calibration: the fitted temperature and the in-sample vs cross-fitted ECE."""

import numpy as np
import pytest

pytest.importorskip("evaluation.calibration")
from evaluation.calibration import fit_calibration  # noqa: E402
from remesh.metrics import softmax  # noqa: E402


def _overconfident(n: int, seed: int) -> tuple[list[np.ndarray], list[int]]:
    """``n`` shapes, 3 remeshings each, logits 2.5x too sure of the classes they are drawn from."""
    rng = np.random.default_rng(seed)
    logits, labels = [], []
    for _ in range(n):
        z = rng.normal(0.0, 3.0, size=6)
        labels.append(int(rng.choice(6, p=softmax(z / 2.5, axis=0))))
        logits.append(z[None] + rng.normal(0.0, 0.05, size=(3, 6)))
    return logits, labels


def test_many_shapes_cross_fitted_ece_agrees_with_the_in_sample_one() -> None:
    cal = fit_calibration("classify", *_overconfident(3000, 0))
    assert cal["temperature"] == pytest.approx(2.5, rel=0.1)
    assert cal["ece_before"] > 0.1
    assert cal["ece_after"] < 0.03 and cal["ece_after_cross_fitted"] < 0.03
    assert cal["shapes"] == 3000


def test_few_shapes_the_cross_fitted_ece_is_not_the_flattering_in_sample_one() -> None:
    # 30 shapes: a T fitted on the shapes it is scored on looks better than it is, on average
    # (an in-sample "cross-fitted" figure would equal ece_after exactly)
    gaps = []
    for seed in range(20):
        cal = fit_calibration("classify", *_overconfident(30, seed))
        gaps.append(cal["ece_after_cross_fitted"] - cal["ece_after"])
    assert np.count_nonzero(gaps) == len(gaps)
    assert np.mean(gaps) > 0.005
