"""``subdivnet evaluate MODELS DATA --folds SPLITS``: a recipe's figures on held-out sources.

One held-out source predicts the next one badly (FAUST held out said 94 %, bodies from a new
source scored 88.5 %), so a recipe is judged by leave-one-source-out: one model trained per
fold, each fold holding one source out (``splits/human_seg_loso/<source>.json``), each model
scored on its own fold's held-out shapes through the service's path (by the scorer passed in:
``subdivnet evaluate`` passes :func:`evaluation.evaluate.evaluate`, which imports this
module). ``MODELS`` holds one model folder per fold, named as the fold's split file
(``MODELS/faust/``, ``MODELS/adobe/``, ...). The figures come per fold, as the mean over folds
(each source weighs the same, however many shapes it has) and as the worst fold.
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FOLD_FIGURES", "evaluate_folds", "fold_splits", "folds_main", "summarise_folds"]

log = logging.getLogger(__name__)

#: the per-fold figures summarised (segment: one remeshing and the N-vote answer)
FOLD_FIGURES = ("face_accuracy", "face_accuracy_voted")


def fold_splits(folds_dir: Path) -> dict[str, list[str]]:
    """``{fold: held-out shape ids}`` of every ``<fold>.json`` in ``folds_dir``."""
    files = sorted(Path(folds_dir).glob("*.json"))
    if not files:
        raise ValueError(f"--folds {folds_dir}: no split files <fold>.json there")
    return {p.stem: [str(i) for i in json.loads(p.read_text())["val"]] for p in files}


def summarise_folds(per_fold: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Mean over folds and the worst fold of each of :data:`FOLD_FIGURES` present."""
    out: dict[str, Any] = {"mean": {}, "worst": {}}
    for key in FOLD_FIGURES:
        vals = {f: float(r[key]) for f, r in per_fold.items() if key in r}
        if not vals:
            continue
        worst = min(vals, key=vals.get)
        out["mean"][key] = float(np.mean(list(vals.values())))
        out["worst"][key] = {"fold": worst, "value": vals[worst]}
    return out


def evaluate_folds(models_dir: Path, data_dir: Path, folds_dir: Path,
                   evaluate: Callable[..., dict[str, Any]], **kwargs: Any) -> dict[str, Any]:
    """Score ``models_dir/<fold>`` on the held-out shapes of each fold of ``folds_dir`` with
    ``evaluate(model_dir, data_dir, subset_ids=..., **kwargs)`` (:func:`evaluation.evaluate.
    evaluate`: votes, turn, workers, ...)."""
    folds = fold_splits(folds_dir)
    missing = [f for f in folds if not (Path(models_dir) / f / "manifest.json").is_file()]
    if missing:
        raise ValueError(f"--folds: no model for fold(s) {missing} in {models_dir} (one model "
                         f"folder per split file of {folds_dir}, named as it)")
    results = {f: evaluate(Path(models_dir) / f, data_dir, subset_ids=set(ids), **kwargs)
               for f, ids in folds.items()}
    task = {r["task"] for r in results.values()}
    if task != {"segment"}:
        raise ValueError(f"--folds scores segmentation models; these are {sorted(task)}")
    head = next(iter(results.values()))
    out: dict[str, Any] = {"model": f"{Path(models_dir).name} (folds)", "task": "segment",
                           "folds_dir": str(folds_dir), "data": str(data_dir),
                           "votes": head["votes"], "turn": head["turn"],
                           "shapes": sum(r["shapes"] for r in results.values())}
    out["folds"] = {f: {k: r[k] for k in (*FOLD_FIGURES, "evaluated", "faces",
                                          "per_part_accuracy_voted", "failed") if k in r}
                    for f, r in results.items()}
    out.update(summarise_folds(out["folds"]))
    out["fold_results"] = results
    out["failed"] = {f"{f}/{i}": e for f, r in results.items() for i, e in r["failed"].items()}
    return out


def folds_main(args: argparse.Namespace, evaluate: Callable[..., dict[str, Any]]) -> int:
    """The ``--folds`` branch of ``subdivnet evaluate`` (its flags, its output)."""
    from batch.executor import BatchSetupError

    clash = [flag for flag, on in (("--split", args.split), ("--calibrate", args.calibrate),
                                   ("--route", args.route), ("--baseline", args.baseline),
                                   ("--limit", args.limit)) if on]
    if clash:
        log.error("--folds takes each fold's own split; it does not go with %s", ", ".join(clash))
        return 2
    try:
        res = evaluate_folds(args.model, args.data, args.folds, evaluate, votes=args.votes,
                             workers=args.workers, rotations=args.rotations, turn=args.turn,
                             ray=args.ray)
    except (BatchSetupError, ValueError) as e:
        log.error("%s", e)
        return 2
    print(json.dumps({k: v for k, v in res.items() if k != "fold_results"}, indent=1))  # noqa: T201
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        tag = "" if args.turn == "none" else f"_turn-{args.turn}"
        (args.out / f"folds_eval{tag}.json").write_text(json.dumps(res, indent=1))
    return 0 if not res["failed"] else 1
