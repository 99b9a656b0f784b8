"""Golden values for the evaluation figures on tiny hand-made cases."""

import numpy as np
import pytest

from remesh.metrics import confusion_matrix, majority_vote, retrieval_metrics


def test_confusion_matrix():
    cm = confusion_matrix([0, 0, 1, 2], [0, 1, 1, 0], 3)
    assert cm.tolist() == [[1, 1, 0], [0, 1, 0], [1, 0, 0]]


def test_majority_vote_ties():
    assert majority_vote([2, 1, 2, 1, 0]) == 1  # tie 1 vs 2 without scores: smaller id
    scores = np.array([[0, 0.1, 0.9], [0, 0.4, 0.6]])
    assert majority_vote([2, 1], scores) == 2


def test_retrieval_perfect_and_golden():
    # two well separated classes: everything perfect
    e = np.array([[1, 0], [0.9, 0.1], [0, 1], [0.1, 0.9]])
    m = retrieval_metrics(e, [0, 0, 1, 1])
    assert m == {"nn": 1.0, "first_tier": 1.0, "second_tier": 1.0, "dcg": 1.0, "map": 1.0}
    # query 0 of class a; ranking of the others by hand: b (0.99), a (0.5), b (-1)
    e = np.array([[1.0, 0.0], [0.5, np.sqrt(0.75)], [0.99, np.sqrt(1 - 0.99**2)], [-1.0, 0.0]])
    m = retrieval_metrics(e, ["a", "a", "b", "b"], queries=[0])
    assert m["nn"] == 0.0 and m["first_tier"] == 0.0 and m["second_tier"] == 1.0
    assert m["map"] == pytest.approx(0.5)  # relevant at rank 2: precision 1/2
    assert m["dcg"] == pytest.approx(1 / np.log2(3))
