"""Golden values for the evaluation figures on tiny hand-made cases."""

import numpy as np
import pytest

from remesh.metrics import confusion_matrix, retrieval_metrics, softmax, vote


def test_confusion_matrix():
    cm = confusion_matrix([0, 0, 1, 2], [0, 1, 1, 0], 3)
    assert cm.tolist() == [[1, 1, 0], [0, 1, 0], [1, 0, 0]]


def test_vote_is_the_mean_probability_not_a_majority():
    # two votes lean weakly to class 1, one is sure of class 2: soft voting picks 2
    p = np.array([[0.0, 0.55, 0.45], [0.0, 0.55, 0.45], [0.0, 0.0, 1.0]])
    assert vote(p).tolist() == pytest.approx([0.0, 1.1 / 3, 1.9 / 3])
    assert int(vote(p).argmax()) == 2
    # per face: [R=2, F=2, K=2]
    pf = np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.6, 0.4]]])
    np.testing.assert_allclose(vote(pf), [[0.7, 0.3], [0.4, 0.6]])
    with pytest.raises(ValueError):
        vote(np.zeros((0, 3)))


def test_softmax_golden():
    got = softmax(np.array([[0.0, np.log(3.0)], [1000.0, 1000.0]]), axis=1)
    np.testing.assert_allclose(got, [[0.25, 0.75], [0.5, 0.5]])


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


def test_ece_golden_values() -> None:
    from remesh.metrics import expected_calibration_error

    # two samples in bin 0.9-0.967 (conf 0.95, one right) and one in 0.6 (conf 0.6, right):
    p = np.array([[0.95, 0.05], [0.95, 0.05], [0.4, 0.6]])
    y = np.array([0, 1, 1])
    # bins: |0.95 - 0.5| * 2/3 + |0.6 - 1.0| * 1/3
    assert expected_calibration_error(p, y) == pytest.approx(0.45 * 2 / 3 + 0.4 / 3)
    perfect = np.array([[1.0, 0.0], [0.0, 1.0]])
    assert expected_calibration_error(perfect, np.array([0, 1])) == 0.0


@pytest.mark.parametrize("score", ["nll", "brier"])
def test_fit_temperature_recovers_the_generating_temperature(score) -> None:
    from remesh.metrics import expected_calibration_error, fit_temperature, softmax

    rng = np.random.default_rng(0)
    z = rng.normal(0.0, 3.0, size=(4000, 6))
    true_t = 2.5  # labels drawn from softmax(z / 2.5): the logits are over-confident
    p = softmax(z / true_t, axis=1)
    y = np.array([rng.choice(6, p=row) for row in p])
    t = fit_temperature(z, y, score)
    assert t == pytest.approx(true_t, rel=0.1)
    before = expected_calibration_error(softmax(z, axis=1), y)
    after = expected_calibration_error(softmax(z / t, axis=1), y)
    assert after < 0.03 < before


def test_energy_and_calibration_flag() -> None:
    from remesh.metrics import Calibration, energy

    z = np.array([[10.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    e = energy(z)
    assert e[0] < e[1]  # a confident input has the lower energy
    np.testing.assert_allclose(e, -np.log(np.exp(z).sum(axis=1)))
    cal = Calibration.from_manifest(
        {"temperature": 2.0, "ood_threshold": float(energy(z[:1], 2.0)[0])}
    )
    assert cal.in_distribution(z[:1]) is True and cal.in_distribution(z[1:]) is False
    assert Calibration.from_manifest({}).in_distribution(z) is None
    np.testing.assert_allclose(cal.probabilities(z).sum(axis=1), 1.0)
    with pytest.raises(ValueError):
        Calibration.from_manifest({"temperature": 0.0})


def test_the_temperature_of_a_vote_is_that_of_the_largest_count_up_to_it() -> None:
    from remesh.metrics import Calibration, softmax

    cal = Calibration.from_manifest({"temperature": 1.5,
                                     "temperature_by_votes": {"4": 0.7, "2": 1.1, "3": 0.9}})
    assert [cal.temperature_for(v) for v in (1, 2, 3, 4, 8)] == [1.5, 1.1, 0.9, 0.7, 0.7]
    z = np.array([[2.0, 0.0, -1.0]])
    np.testing.assert_allclose(cal.probabilities(z, votes=5), softmax(z / 0.7, axis=1))
    np.testing.assert_allclose(cal.probabilities(z), softmax(z / 1.5, axis=1))
    for bad in ({"1": 0.5}, {"2": 0.0}):
        with pytest.raises(ValueError):
            Calibration.from_manifest({"temperature": 1.0, "temperature_by_votes": bad})


def test_fit_temperature_of_the_voted_answer() -> None:
    """With several votes per sample, T minimises the NLL of the mean probability (what the
    service answers), and one vote gives the plain fit."""
    from remesh.metrics import fit_temperature, softmax

    rng = np.random.default_rng(1)
    base = rng.normal(0.0, 3.0, size=(500, 5))
    y = base.argmax(axis=1)
    y[:100] = rng.integers(0, 5, 100)  # some wrong: a finite temperature
    z = base[None] + rng.normal(0.0, 2.0, size=(4, 500, 5))  # four noisy votes

    def nll(t: float) -> float:
        p = softmax(z / t, axis=-1).mean(axis=0)
        return float(-np.mean(np.log(p[np.arange(500), y])))

    t = fit_temperature(z, y)
    assert nll(t) <= min(nll(0.9 * t), nll(1.1 * t))
    assert fit_temperature(z[:1], y) == pytest.approx(fit_temperature(z[0], y))

    def brier(t: float) -> float:  # by hand: squared distance to the one-hot label
        p = softmax(z / t, axis=-1).mean(axis=0)
        return float(np.mean(((p - np.eye(5)[y]) ** 2).sum(axis=1)))

    tb = fit_temperature(z, y, "brier")
    assert brier(tb) <= min(brier(0.9 * tb), brier(1.1 * tb))
    assert abs(tb - t) > 0.01  # a different minimum
    with pytest.raises(ValueError, match="temperature score"):
        fit_temperature(z, y, "ece")


def test_match_calibration_recovers_the_logistic_it_was_drawn_from() -> None:
    """Platt scaling of search hits: hits drawn "of the query's class" with probability
    ``sigmoid(9 s - 6 + 0.3 log r)`` give back those coefficients, and its probabilities are
    the service's ``match_probability`` (hits in order: ranks 1, 2, ...)."""
    from scipy.special import expit

    from remesh.metrics import Calibration, fit_match, match_probability

    rng = np.random.default_rng(0)
    s = rng.uniform(-0.2, 1.0, 200_000)
    r = rng.integers(1, 11, len(s))
    same = rng.random(len(s)) < expit(9.0 * s - 6.0 + 0.3 * np.log(r))
    slope, intercept, rank = fit_match(s, r, same)
    assert slope == pytest.approx(9.0, rel=0.03) and intercept == pytest.approx(-6.0, rel=0.03)
    assert rank == pytest.approx(0.3, abs=0.03)
    cal = Calibration.from_manifest({"match": {"slope": slope, "intercept": intercept,
                                               "rank": rank}})
    got = cal.match_probabilities([0.9, 0.5, 0.1])
    assert got == sorted(got, reverse=True)  # a closer hit is the likelier match
    np.testing.assert_allclose(got, match_probability([0.9, 0.5, 0.1], [1, 2, 3], slope,
                                                      intercept, rank))
    assert got[1] == pytest.approx(expit(9.0 * 0.5 - 6.0 + 0.3 * np.log(2)), abs=0.01)
    assert Calibration.from_manifest({}).match_probabilities([0.5]) is None
    with pytest.raises(ValueError, match="both outcomes"):
        fit_match(s[:10], r[:10], np.zeros(10, dtype=bool))


def test_match_probabilities_never_rise_down_the_hit_list() -> None:
    """With the rank term positive (as fitted on the shipped embedders), two hits of nearly
    equal cosine (1.000, 0.998) came out 0.72 then 0.84: the list is made non-increasing by a
    running minimum, which only lowers a probability to its better-ranked neighbour's."""
    from remesh.metrics import Calibration, match_probability, ranked_match_probabilities

    w = (11.0, -9.4, 0.36)  # shapedb-embedder's fit
    s = [1.0, 0.999, 0.998, 0.997, 0.5]
    raw = match_probability(s, np.arange(1, 6), *w)
    assert raw[1] > raw[0]  # the defect: as fitted, a later near-tie is surer
    got = Calibration.from_manifest({"match": dict(zip(("slope", "intercept", "rank"), w,
                                                       strict=True))}).match_probabilities(s)
    assert all(a >= b for a, b in zip(got, got[1:], strict=False))
    assert got[0] == pytest.approx(raw[0]) and got[-1] == pytest.approx(raw[-1])
    assert np.all(np.asarray(got) <= raw + 1e-12)
    batch = ranked_match_probabilities(np.array([s, s[::-1]]), *w)  # rows of hit lists
    np.testing.assert_allclose(batch[0], got)
    assert np.all(np.diff(batch, axis=1) <= 0)


@pytest.mark.parametrize("bad", [{"slope": -1.0, "intercept": 0.0}, {"slope": 2.0},
                                 {"slope": "2", "intercept": 0.0}, [2.0, 0.0],
                                 {"slope": float("nan"), "intercept": 0.0},
                                 {"slope": 2.0, "intercept": 0.0, "rank": None}])
def test_a_bad_match_calibration_is_refused(bad) -> None:
    """Refused where the manifest loads (the registry at start-up), not at a search."""
    import dataclasses
    from pathlib import Path

    from remesh.manifest import Manifest, ManifestError
    from remesh.metrics import Calibration

    with pytest.raises(ManifestError, match="match"):
        Calibration.from_manifest({"match": bad})
    m = Manifest.load(Path(__file__).parents[1] / "models" / "shapedb-embedder" / "manifest.json")
    with pytest.raises(ManifestError, match="match"):
        dataclasses.replace(m, calibration={**m.calibration, "match": bad})


def test_meshcnn_edges_match_a_scan_by_hand():
    """MeshCNN's edge order (first appearance, edges (0,1), (1,2), (2,0) of each face) and the
    faces beside each edge, against a plain loop; a border edge names its one face twice."""
    from evaluation.meshcnn import meshcnn_edges

    faces = np.array([[0, 1, 2], [2, 1, 3], [3, 4, 2]])
    edges, ef = meshcnn_edges(faces)
    assert edges.tolist() == [[0, 1], [1, 2], [0, 2], [1, 3], [2, 3], [3, 4], [2, 4]]
    assert ef.tolist() == [[0, 0], [0, 1], [0, 0], [1, 1], [1, 2], [2, 2], [2, 2]]


def test_soft_edge_accuracy_golden():
    """An edge takes the label of its two faces' mean probability and is right when that label
    is among its soft labels."""
    from evaluation.meshcnn import soft_edge_accuracy

    faces = np.array([[0, 1, 2], [2, 1, 3]])  # edges 01, 12, 02, 13, 23; 12 is shared
    p = np.array([[0.9, 0.1], [0.2, 0.8]])  # face 0 -> id 1, face 1 -> id 2; edge 12: mean .55/.45
    soft = np.array([[1, 0], [0, 1], [1, 0], [0, 1], [1, 1]])
    # predicted: 1, 1, 1, 2, 2 -> right: yes, no, yes, yes, yes
    assert soft_edge_accuracy(faces, p, [1, 2], soft) == pytest.approx(0.8)
    # label ids other than 1..K pick the soft column id - 1
    assert soft_edge_accuracy(faces, p[:, ::-1], [2, 1], soft) == pytest.approx(0.8)
