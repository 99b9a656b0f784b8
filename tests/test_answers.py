"""Saved calibration answers (``evaluation.answers``): exact round trip of ragged entries."""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.answers import load_answers, save_answers


def _entries(task: str, rng: np.random.Generator):
    if task == "classify":
        logits = [rng.normal(size=(n, 5)).astype(np.float32) for n in (2, 4, 3)]
        targets = [1, 4, 0]
    else:  # per-face logits of meshes of different face counts
        logits = [rng.normal(size=(2, f, 3)).astype(np.float32) for f in (7, 11, 5)]
        targets = [rng.integers(-1, 3, size=f) for f in (7, 11, 5)]
    features = [rng.normal(size=(len(z), 6)).astype(np.float32) for z in logits]
    features[1] = None  # an answer without features
    train = [rng.normal(size=(1, 6)).astype(np.float32) for _ in range(4)]
    return logits, targets, features, train


@pytest.mark.parametrize("task", ["classify", "segment"])
def test_round_trip_is_exact(tmp_path, task):
    rng = np.random.default_rng(0)
    logits, targets, features, train = _entries(task, rng)
    path = tmp_path / "a.npz"
    save_answers(path, task, logits, targets, features, train, ["s0", "s1", "s0"], 1,
                 ["none", "so3"])
    a = load_answers(path)
    assert (a["task"], a["rotations"], a["groups"], a["turns"]) == (
        task, 1, ["s0", "s1", "s0"], ["none", "so3"])
    for got, want in zip(a["logits"], logits, strict=True):
        assert got.shape == want.shape and np.array_equal(got, want)
    if task == "classify":
        assert a["targets"] == targets and all(type(t) is int for t in a["targets"])
    else:
        assert all(np.array_equal(g, w) for g, w in zip(a["targets"], targets, strict=True))
    assert a["features"][1] is None and np.array_equal(a["features"][2], features[2])
    assert len(a["train_features"]) == 4 and np.array_equal(a["train_features"][3], train[3])


def test_bad_files_are_refused_with_the_reason(tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not an npz")
    with pytest.raises(ValueError, match="not a saved answers file"):
        load_answers(junk)
    old = tmp_path / "old.npz"
    np.savez(old, version=np.int64(0))
    with pytest.raises(ValueError, match="layout"):
        load_answers(old)
    with pytest.raises(ValueError, match="one entry each"):
        save_answers(tmp_path / "x.npz", "classify", [np.zeros((1, 2))], [0, 1], [None], [],
                     ["a"], 1, ["none"])


def test_an_embedders_answers_round_trip(tmp_path):
    from evaluation.answers import save_embed_answers

    rng = np.random.default_rng(1)
    q, db = rng.normal(size=(3, 4)), rng.normal(size=(5, 4))
    feats = [rng.normal(size=(2, 6)) for _ in range(3)]
    train = [rng.normal(size=(2, 6)) for _ in range(2)]
    path = tmp_path / "e.npz"
    save_embed_answers(path, 2, ["none", "so3"], q, ["A", "B", "A"], [0, 3, 0], ["s0", "s3", "s0"],
                       db, list("ABABA"), feats, train)
    a = load_answers(path)
    assert (a["task"], a["rotations"], a["turns"], a["groups"]) == ("embed", 2, ["none", "so3"],
                                                                   ["s0", "s3", "s0"])
    assert np.allclose(a["queries"], q, atol=1e-6) and np.allclose(a["database"], db, atol=1e-6)
    assert a["query_labels"] == ["A", "B", "A"] and a["database_labels"] == list("ABABA")
    assert a["query_rows"].tolist() == [0, 3, 0]
    assert all(np.allclose(g, w, atol=1e-6) for g, w in zip(a["features"], feats, strict=True))
    assert len(a["train_features"]) == 2
    with pytest.raises(ValueError, match="one entry each"):
        save_embed_answers(path, 2, ["none"], q, ["A"], [0], ["s0"], db, list("ABABA"), feats,
                           train)
