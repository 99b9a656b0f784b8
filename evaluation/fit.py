"""Fitting a model's calibration from ``subdivnet evaluate --calibrate``'s answers and
writing it into the model (:func:`calibrate_answers` for a classifier or segmenter,
:func:`calibrate_embedder` for an embedder), and fitting it again from saved answers
(:func:`replay_calibration`, ``subdivnet replay-calibration``). The statistics themselves are
:mod:`evaluation.calibration`'s."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from remesh.metrics import TEMPERATURE_SCORES

from .predict import Sample, face_targets

__all__ = ["CALIBRATION_TURNS", "calibrate_answers", "calibrate_embedder", "write_calibration",
           "replay_calibration", "replay_main"]

log = logging.getLogger(__name__)

#: the turns whose answers ``--calibrate`` pools (those of the run's ``--turn`` are reused)
CALIBRATION_TURNS = ("none", "so3")


def calibrate_answers(model_dir: Path, entry: Any, queries: list[Sample],
                      by_turn: dict[str, dict], train: list[Sample], train_results: dict,
                      score: str, save_answers: Path | None = None) -> dict:
    """Fit the calibration (feature statistics on ``train``, temperature and threshold on the
    evaluated ``queries``' answers under every turn of ``by_turn``, ``{turn: results}``) and
    write it into the model's manifest and ``ood.npz``; ``save_answers``: keep the answers."""
    from .calibration import fit_calibration

    m = entry.manifest
    logits, targets, features, groups = [], [], [], []
    index = {name: i for i, name in enumerate(m.labels)}
    for s in queries:
        if entry.task == "classify":
            if s.label not in index:
                continue
            target = index[s.label]
        else:
            truth = np.loadtxt(s.face_labels, dtype=np.int64).reshape(-1)
            target = face_targets(truth, list(m.label_ids), list(m.label_groups), s.label)
        for results in by_turn.values():
            r = results.get(s.id, {})
            if "logits" in r:
                targets.append(target)
                logits.append(r["logits"])
                features.append(r.get("features"))
                groups.append(s.id)
    train_features = [r["features"] for s in train
                      if (r := train_results.get(s.id, {})).get("features") is not None]
    if save_answers is not None:
        from .answers import save_answers as _save

        _save(save_answers, entry.task, logits, targets, features, train_features, groups,
              m.rotations, sorted(by_turn))  # fmt: skip
        log.info("answers kept in %s", save_answers)
    cal = fit_calibration(entry.task, logits, targets, features, train_features, model_dir,
                          groups=groups, rotations=m.rotations, score=score)
    cal["turns"] = sorted(by_turn)
    write_calibration(model_dir, cal)
    return cal


def calibrate_embedder(model_dir: Path, entry: Any, samples: list[Sample],
                       queries: list[Sample], results: dict, votes: int, turn: str,
                       train_ids: set[str] | None, workers: int, progress: bool,
                       ray: str | None, save_answers: Path | None = None) -> dict:
    """Fit an embedder's calibration (:func:`evaluation.calibration.fit_embed_calibration`):
    the database is every shape of the folder as uploaded (this run's results when it did
    not turn them), the answers are the queries' remeshings under every turn of
    ``CALIBRATION_TURNS``; write it into the manifest and ``ood.npz``; ``save_answers``: keep
    what it was fitted on."""
    from .calibration import fit_embed_calibration
    from .predict import run_samples

    by_turn = {turn: results}
    if "none" not in by_turn:
        by_turn["none"] = run_samples(entry, samples, 1, "none", workers, progress, ray)
    for other in CALIBRATION_TURNS:
        if other not in by_turn:
            by_turn[other] = run_samples(entry, queries, votes, other, workers, progress, ray)
    stored = [s for s in samples if "outputs" in by_turn["none"].get(s.id, {})]
    row = {s.id: i for i, s in enumerate(stored)}
    database = np.stack([by_turn["none"][s.id]["outputs"][0] for s in stored])
    r = max(1, int(entry.manifest.rotations))
    turns = sorted(t for t in by_turn if t in CALIBRATION_TURNS)
    answers, labels, rows, groups, features = [], [], [], [], []
    for s in queries:
        if s.id not in row:
            continue
        for t in turns:
            res = by_turn[t].get(s.id, {})
            for k, emb in enumerate(res.get("outputs", [])):  # one remeshing: r model inputs
                answers.append(emb)
                features.append(res["features"][k * r:(k + 1) * r])
                labels.append(s.label)
                rows.append(row[s.id])
                groups.append(s.id)
    train = [by_turn["none"][s.id]["features"] for s in stored if s.id in (train_ids or ())]
    args = (np.stack(answers), labels, rows, groups, database, [s.label for s in stored],
            features, train)
    if save_answers is not None:
        from .answers import save_embed_answers

        save_embed_answers(save_answers, r, turns, *args)
        log.info("answers kept in %s", save_answers)
    cal = fit_embed_calibration(*args, model_dir)
    cal["turns"] = turns
    write_calibration(model_dir, cal)
    return cal


def write_calibration(model_dir: Path, cal: dict) -> None:
    import dataclasses

    from remesh.manifest import Manifest

    path = model_dir / "manifest.json"
    dataclasses.replace(Manifest.load(path), calibration=cal).save(path)  # valid before we touch it
    log.info("calibration written to %s: %s", path, cal)


def replay_calibration(answers: Path, score: str = TEMPERATURE_SCORES[0],
                       model_dir: Path | None = None) -> dict:
    """Fit the calibration again from answers saved by ``evaluate(save_answers=)``; with
    ``model_dir`` write it there (manifest and ``ood.npz``; the model must have the answers'
    task), else only return it (the feature statistics go to a scratch folder)."""
    import tempfile

    from remesh.manifest import Manifest

    from .answers import load_answers
    from .calibration import fit_calibration, fit_embed_calibration

    a = load_answers(answers)
    if model_dir is not None:
        m = Manifest.load(model_dir / "manifest.json")
        if m.task != a["task"] or m.rotations != a["rotations"]:
            raise ValueError(f"{model_dir} is a {m.task} model with {m.rotations} rotations; "
                             f"the answers are {a['task']} with {a['rotations']}")  # fmt: skip
    with tempfile.TemporaryDirectory() as scratch:
        if a["task"] == "embed":
            cal = fit_embed_calibration(a["queries"], a["query_labels"], a["query_rows"],
                                        a["groups"], a["database"], a["database_labels"],
                                        a["features"], a["train_features"],
                                        model_dir or Path(scratch))  # fmt: skip
        else:
            cal = fit_calibration(a["task"], a["logits"], a["targets"], a["features"],
                                  a["train_features"], model_dir or Path(scratch),
                                  groups=a["groups"], rotations=a["rotations"], score=score)
    cal["turns"] = a["turns"]
    if model_dir is not None:
        write_calibration(model_dir, cal)
    return cal


def replay_main(args: argparse.Namespace) -> int:
    try:
        cal = replay_calibration(args.answers, args.temperature_score, args.write)
    except (OSError, ValueError) as e:
        log.error("%s", e)
        return 2
    print(json.dumps(cal, indent=1))  # noqa: T201 - the command's output
    return 0
