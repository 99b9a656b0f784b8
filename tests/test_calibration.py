"""evaluation.calibration: the fitted temperature and the in-sample vs cross-fitted ECE."""

import numpy as np
import pytest

pytest.importorskip("evaluation.calibration")
from evaluation.calibration import calibrated_eces, fit_calibration  # noqa: E402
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


def _calibrated(n: int, seed: int, remeshings: int = 1) -> tuple[list[np.ndarray], list[int]]:
    """``n`` shapes whose labels are drawn from their own softmax: calibrated at T = 1."""
    rng = np.random.default_rng(seed)
    logits, labels = [], []
    for _ in range(n):
        z = rng.normal(0.0, 2.0, size=5)
        labels.append(int(rng.choice(5, p=softmax(z, axis=0))))
        logits.append(np.repeat(z[None], remeshings, axis=0))
    return logits, labels


def test_noise_floor_falls_with_the_answers_and_bounds_a_calibrated_model() -> None:
    few = fit_calibration("classify", *_calibrated(60, 1))
    many = fit_calibration("classify", *_calibrated(6000, 1))
    # a calibrated model on 60 answers: its ECE is noise, of the size of the floor
    assert 0.03 < few["ece_noise_floor"] < 0.15
    assert few["ece_before"] < 3 * few["ece_noise_floor"]
    assert many["ece_noise_floor"] < few["ece_noise_floor"] / 4
    assert many["ece_before"] < 0.03 and many["temperature"] == pytest.approx(1.0, rel=0.1)


def test_noise_floor_by_shape_draws_the_answers_of_a_shape_together() -> None:
    """Two entries of one shape with the same answers (as uploaded and turned, where the frame
    makes them alike): by shape, the floor is that of one copy; drawn as independent answers,
    it falls by about sqrt(2), so only the by-shape p-value is fair to such a model."""
    logits, labels = _calibrated(80, 2, remeshings=2)
    groups = [str(i) for i in range(80)]
    once = fit_calibration("classify", logits, labels, groups=groups)
    twice = fit_calibration("classify", logits * 2, labels * 2, groups=groups * 2)
    for key in ("ece_noise_floor_by_shape", "ece_voted_noise_floor_by_shape"):
        assert twice[key] == pytest.approx(once[key], rel=0.15), key
    for key in ("ece_noise_floor", "ece_voted_noise_floor"):
        assert twice[key] < 0.85 * twice[f"{key}_by_shape"], key
    assert twice["ece_voted_noise_floor"] < 0.85 * once["ece_voted_noise_floor"]


def test_p_value_tells_miscalibration_from_noise() -> None:
    from remesh.metrics import expected_calibration_error as ece

    rng = np.random.default_rng(7)
    z = rng.normal(0.0, 3.0, size=(400, 6))
    p = softmax(z, axis=1)
    fair = np.array([rng.choice(6, p=row) for row in p])  # drawn from the answers themselves
    sure = np.array([rng.choice(6, p=row) for row in softmax(z / 2.5, axis=1)])  # 2.5x too sure
    draws = calibrated_eces(p, np.random.default_rng(0))
    assert np.mean(draws >= ece(p, fair)) > 0.05
    assert np.mean(draws >= ece(p, sure)) == 0.0
    # calibrated shapes answered twice alike: the by-shape p-value is that of fair answers
    # (spread over (0, 1], median about 0.5); counted as two answers each, they look worse
    cals = [fit_calibration("classify", *_calibrated(300, seed, remeshings=2))
            for seed in range(10)]
    by_shape = np.array([c["ece_p_value_by_shape"] for c in cals])
    apart = np.array([c["ece_p_value"] for c in cals])
    assert 0.2 < np.median(by_shape) < 0.8
    assert np.median(apart) < np.median(by_shape) and np.all(apart <= by_shape + 0.05)


def test_entries_of_one_shape_are_cross_fitted_together() -> None:
    """The same shapes entered twice (as uploaded and turned, here with equal logits) give the
    figures of one entry each when grouped by shape; ungrouped, copies leak across the halves."""
    logits, labels = _overconfident(40, 3)
    groups = [str(i) for i in range(40)]
    once = fit_calibration("classify", logits, labels, groups=groups)
    twice = fit_calibration("classify", logits * 2, labels * 2, groups=groups * 2)
    assert twice["shapes"] == once["shapes"] == 40 and twice["answers"] == 2 * once["answers"]
    for key in ("temperature", "ece_after", "ece_after_cross_fitted"):
        assert twice[key] == pytest.approx(once[key], abs=1e-6), key
    leaky = fit_calibration("classify", logits * 2, labels * 2)
    assert leaky["shapes"] == 80
    assert leaky["ece_after_cross_fitted"] != pytest.approx(once["ece_after_cross_fitted"])


def test_rotation_rows_form_one_answer() -> None:
    logits, labels = _overconfident(50, 4)
    doubled = [np.repeat(z, 2, axis=0) for z in logits]  # every remeshing run in 2 rotations
    one = fit_calibration("classify", logits, labels)
    two = fit_calibration("classify", doubled, labels, rotations=2)
    assert two["answers"] == one["answers"] == 150
    for key in ("temperature", "ece_before", "ece_after", "ece_voted_after"):
        assert two[key] == pytest.approx(one[key], abs=1e-6), key
    with pytest.raises(ValueError, match="whole answers"):
        fit_calibration("classify", [z[:3] for z in doubled], labels, rotations=2)


@pytest.mark.parametrize("score", ["brier", "nll"])
def test_single_answers_are_what_the_temperature_fits(score) -> None:
    """Remeshings that disagree: the T of single answers is the score's minimum over every
    remeshing as its own answer, not over their vote."""
    from remesh.metrics import fit_temperature

    rng = np.random.default_rng(5)
    logits = [rng.normal(0.0, 4.0, size=(4, 6)) for _ in range(200)]
    labels = [int(z.mean(0).argmax()) if rng.random() < 0.7 else int(rng.integers(6))
              for z in logits]
    cal = fit_calibration("classify", logits, labels, score=score)
    assert cal["temperature_score"] == score
    single = fit_temperature(np.concatenate(logits), np.repeat(labels, 4), score)
    voted = fit_temperature(np.stack(logits, axis=1), np.array(labels), score)
    assert cal["temperature"] == pytest.approx(single, rel=1e-3)
    assert abs(single - voted) > 0.05  # the two fits differ on this data
    # answers voted over all four remeshings get their own T, over two the T of pairs
    assert cal["votes_voted"] == 4 and sorted(cal["temperature_by_votes"]) == ["2", "3", "4"]
    assert cal["temperature_by_votes"]["4"] == pytest.approx(voted, rel=1e-3)
    pairs = fit_temperature(np.concatenate([np.stack([z[:2], z[2:]], axis=1) for z in logits],
                                           axis=1), np.repeat(labels, 2), score)
    assert cal["temperature_by_votes"]["2"] == pytest.approx(pairs, rel=1e-3)


def test_the_cross_fitted_ece_is_reported_under_both_scores() -> None:
    """A model sure and wrong on a few answers: the NLL cools it for them, the Brier score
    much less, and the manifest records both cross-fitted ECEs and which one it fitted by."""
    logits, labels = _calibrated(600, 7, remeshings=2)
    rng = np.random.default_rng(8)
    for i in rng.choice(600, 30, replace=False):  # 5% confidently wrong
        z = logits[i][0]
        labels[i] = int((z.argmax() + 1) % 5)
        logits[i] = np.repeat((z + 12.0 * (np.arange(5) == z.argmax()))[None], 2, axis=0)
    brier = fit_calibration("classify", logits, labels, score="brier")
    nll = fit_calibration("classify", logits, labels)
    assert brier["temperature_score"] == "brier" and nll["temperature_score"] == "nll"
    assert brier["ece_after_cross_fitted_by_score"] == nll["ece_after_cross_fitted_by_score"]
    by = brier["ece_after_cross_fitted_by_score"]
    assert brier["ece_after_cross_fitted"] == by["brier"]
    assert nll["ece_after_cross_fitted"] == by["nll"]
    # measured: T 2.39 by NLL, 0.95 by Brier; cross-fitted ECE 0.27 against 0.11
    assert abs(np.log(brier["temperature"])) < 0.1 < 0.5 < np.log(nll["temperature"])
    assert by["brier"] < 0.5 * by["nll"]


def test_the_service_scales_a_voted_answer_by_the_temperature_of_its_count() -> None:
    import dataclasses
    from pathlib import Path

    from remesh.manifest import Manifest
    from service.answers import classify

    m = Manifest.load(Path(__file__).parents[1] / "models" / "psb-classifier" / "manifest.json")
    m = dataclasses.replace(m, calibration={"temperature": 2.0,
                                            "temperature_by_votes": {"2": 0.5}})
    z = np.random.default_rng(6).normal(0.0, 2.0, size=(2, len(m.labels)))  # two remeshings
    one, two = classify(m, z[:1], top_k=3), classify(m, z, top_k=3)
    assert one.confidence == pytest.approx(softmax(z[0] / 2.0, axis=0).max())
    assert two.confidence == pytest.approx(softmax(z / 0.5, axis=1).mean(axis=0).max())


@pytest.mark.parametrize("bad", [{"temperature": -1.0}, {"temperature": "1"},
                                 {"temperature_by_votes": {"1": 0.5}},
                                 {"temperature_by_votes": {"two": 0.5}},
                                 {"temperature_by_votes": {"2": 0.0}},
                                 {"temperature_by_votes": [0.5]}])
def test_a_manifest_with_bad_temperatures_is_refused_when_loaded(bad, tmp_path) -> None:
    """The registry refuses such a model at start-up (the manifest does not load), rather than
    a request failing when it reaches the scaling."""
    import dataclasses
    import json
    from pathlib import Path

    from remesh.manifest import Manifest, ManifestError

    src = Path(__file__).parents[1] / "models" / "psb-classifier" / "manifest.json"
    good = Manifest.load(src)
    with pytest.raises(ManifestError, match="temperature"):
        dataclasses.replace(good, calibration={**good.calibration, **bad})
    raw = json.loads(src.read_text())
    raw["calibration"] = {**raw["calibration"], **bad}
    (tmp_path / "manifest.json").write_text(json.dumps(raw))
    with pytest.raises(ManifestError, match="temperature"):
        Manifest.load(tmp_path / "manifest.json")


def _clusters(classes: int, per: int, spread: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``classes`` clusters of ``per`` unit vectors in 16-d around random centres."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(classes, 16))
    x = np.repeat(centres, per, axis=0) + spread * rng.normal(size=(classes * per, 16))
    return x / np.linalg.norm(x, axis=1, keepdims=True), np.repeat(np.arange(classes), per)


def test_embedder_calibration_predicts_how_often_a_hit_is_of_the_query_class(tmp_path) -> None:
    """On a gallery of overlapping clusters the match probability of the top hit is, on
    average, how often the top hit is of the query's class (scored cross-fitted), and the
    out-of-distribution statistics flag a vector unlike every cluster but at most 5% of the
    validation answers."""
    from evaluation.calibration import fit_embed_calibration
    from remesh.metrics import Calibration

    db, y = _clusters(20, 15, 0.9, 0)
    val = np.arange(len(db)) % 3 == 0  # a third of each class queries, as a validation split
    rng = np.random.default_rng(1)
    q_rows = np.flatnonzero(val)
    turned = db[q_rows] + 0.2 * rng.normal(size=(len(q_rows), 16))  # a second, noisier answer
    queries = np.concatenate([db[q_rows], turned / np.linalg.norm(turned, axis=1, keepdims=True)])
    rows = np.concatenate([q_rows, q_rows])
    # the hidden features: here the embeddings themselves, one model input an answer
    cal = fit_embed_calibration(queries, y[rows], rows, [str(r) for r in rows], db, y,
                                list(queries[:, None]), list(db[~val][:, None]), tmp_path)
    assert 0.2 < cal["match_top1_right"] < 0.95  # neither trivial nor hopeless
    assert cal["match_top1_mean_probability"] == pytest.approx(cal["match_top1_right"], abs=0.08)
    for k in (1, 10):  # within noise of a perfectly calibrated score
        floor = cal[f"match_ece_top{k}_noise_floor_by_shape"]
        assert cal[f"match_ece_top{k}_cross_fitted"] < 2 * floor, (k, cal)
    assert cal["match"]["slope"] > 0 and cal["match_hits"] == len(rows) * 10
    assert set(cal["match"]) == {"slope", "intercept", "rank"}
    assert cal["false_alarm_rate"] <= 0.05 and cal["train_shapes"] == int((~val).sum())
    served = Calibration.from_manifest(cal, tmp_path)  # as the service reads it
    assert served.in_distribution(None, db[:1]) is True
    _, vecs = np.linalg.eigh(np.cov(db[~val], rowvar=False))
    assert served.in_distribution(None, vecs[:, :1].T) is False  # where no training shape lies
    with pytest.raises(ValueError, match="training shapes"):
        fit_embed_calibration(queries, y[rows], rows, [str(r) for r in rows], db, y,
                              list(queries[:, None]), [db[:1]], tmp_path)


def test_an_embed_answer_is_judged_by_its_own_model_calibration_only(tmp_path) -> None:
    """``answers.embed``: the mean of the inputs' embeddings, re-normalised, flagged by an embed
    model's threshold; the embedding output of a classify model (whose calibration is about
    its logits) and a model without a threshold leave ``in_distribution`` None."""
    import dataclasses
    from pathlib import Path

    from remesh.manifest import Manifest, sha256_file
    from remesh.metrics import save_stats
    from service.answers import embed

    models = Path(__file__).parents[1] / "models"
    m = Manifest.load(models / "shapedb-embedder" / "manifest.json")
    save_stats(tmp_path / "ood.npz", np.array([1.0, 0.0]), np.eye(2))
    cal = {"ood_score": "mahalanobis", "ood_stats": "ood.npz", "ood_threshold": 0.5,
           "ood_stats_sha256": sha256_file(tmp_path / "ood.npz")}
    m = dataclasses.replace(m, calibration=cal)
    e = np.array([[3.0, 0.4], [1.0, 0.1]])  # two model inputs' embeddings
    near = embed(e, m, tmp_path, features=np.array([[1.2, 0.1], [0.9, -0.1]]), raw=True)
    np.testing.assert_allclose(near.embedding, np.array([4.0, 0.5]) / np.hypot(4.0, 0.5),
                               rtol=1e-6)
    assert near.in_distribution is True  # mean of 0.05 and 0.02 per input
    assert near.features.shape == (2, 2)
    far = np.array([[0.0, 1.0], [1.0, 0.0]])  # distances 2 and 0: mean 1
    assert embed(e, m, tmp_path, features=far).in_distribution is False
    assert embed(e, m, tmp_path, features=far).features is None  # served answers keep none
    assert embed(e).in_distribution is None
    clf = Manifest.load(models / "shapedb-classifier" / "manifest.json")
    assert embed(e, clf, models / "shapedb-classifier", features=far).in_distribution is None
    plain = dataclasses.replace(m, calibration={})
    assert embed(e, plain, tmp_path, features=far).in_distribution is None


def test_reliability_error_does_not_let_the_two_sides_cancel() -> None:
    """Hits at p = 0.3 that are right 10% of the time (too unsure that they are wrong) and hits
    at p = 0.7 right 50% of the time (too sure): the top-label ECE of ``[1 - p, p]`` pools
    both in its 0.7 bin and reads 0; the reliability error reads their 0.2 gaps."""
    from evaluation.calibration import reliability_error
    from remesh.metrics import expected_calibration_error

    p = np.repeat([0.3, 0.7], 10)
    y = np.concatenate([np.arange(10) < 1, np.arange(10) < 5]).astype(int)
    assert expected_calibration_error(np.stack([1 - p, p], 1), y) == pytest.approx(0.0)
    assert reliability_error(p, y) == pytest.approx(0.2)
    assert reliability_error(np.full(4, 0.5), np.array([0, 1, 0, 1])) == 0.0
