"""``subdivnet evaluate MODEL_DIR DATA_DIR``: a model's figures on a labelled folder, through the
service's own code path (load -> repair -> remesh -> features -> onnxruntime -> labels on the
uploaded faces: :func:`service.jobs.run_job`). ``--votes N`` scores the answer the service
gives for ``votes=N`` (one job of N remeshings, scaled by the N-vote temperature and voted by
the service's one rule, ``remesh.metrics.vote``), beside the answer of one remeshing (seed 0);
an embedder's embedding is the mean of its N remeshings' (the service's embed takes no votes).

Folder layouts (as in ``../shared/data``):

* psb-style — ``meshes/<id>.<ext>`` + ``labels.csv`` (``id,class``): classification accuracy with
  and without voting, confusion matrix (PNG); for an embedding model the retrieval figures NN,
  first tier, second tier, DCG and mAP (each query shape against every other shape of the folder).
* human_seg-style — ``meshes/<name>.obj`` + ``face_labels/<name>.txt`` (one label per face, in the
  file's face order): per-face accuracy on the raw meshes, with and without voting, per part
  (the share of each true part's faces labelled right) and the confusion matrix of the faces
  (PNG); with ``edge_labels/<name>.seseg`` beside (COSEG as MeshCNN published it) also MeshCNN's
  soft per-edge accuracy (``evaluation.meshcnn.soft_edge_accuracy``); with a ``labels.csv`` beside
  (psb with its Labeled-PSB ``face_labels/``) also the mean accuracy per class.

``--split FILE --subset val`` restricts the evaluated (query) shapes to a split list of
``splits/``; retrieval still searches the whole folder. Meshes that fail are listed in the result.

``--folds SPLITS_DIR`` (segment) judges a recipe by leave-one-source-out: ``MODEL`` is then a
folder of one model per fold, each scored on its own fold's held-out shapes
(:mod:`evaluation.folds`), with the mean over folds and the worst fold.

``--turn axis|so3`` turns every input by a random rotation (seeded by the shape id) before the
upload, as real uploads come in any orientation. ``--calibrate`` (classify / segment, on the
validation subset) fits the temperature and the out-of-distribution threshold
(:mod:`evaluation.calibration`) on the answers as uploaded and under SO(3) turns
(``CALIBRATION_TURNS``, the run's own turn reused) and writes them into the model's
``manifest.json``; the result reports the expected calibration error (ECE) before and after.
For an embedder (the whole folder as the database) it fits the out-of-distribution threshold
of its hidden features and the match calibration of search hits
(:func:`evaluation.calibration.fit_embed_calibration`).
``--save-answers A.npz`` keeps the answers it fitted on; ``subdivnet replay-calibration A.npz``
fits again from them without running the model (``--temperature-score``, ``--write MODEL``).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from remesh.metrics import TEMPERATURE_SCORES

from . import fit as fitting
from .fit import replay_calibration
from .predict import Sample, face_targets, read_dataset, run_samples

__all__ = ["register", "evaluate", "read_dataset", "replay_calibration", "Sample"]

log = logging.getLogger(__name__)

def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="evaluate a model on a labelled folder of meshes",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("model", type=Path, help="model folder (model.onnx + manifest.json)")
    p.add_argument("data", type=Path, help="psb-style or human_seg-style folder")
    p.add_argument("--votes", type=int, default=4,
                   help="score the service's votes=N answer (seeds 0..N-1) beside one remeshing")
    p.add_argument("--split", type=Path, default=None, help="split JSON (e.g. splits/psb.json)")
    p.add_argument("--subset", default="val", help="key of the split to evaluate (train|val)")
    p.add_argument("--limit", type=int, default=None, help="evaluate at most N shapes")
    p.add_argument("--workers", type=int, default=2, help="processes (with --ray: actors)")
    p.add_argument("--rotations", type=int, default=None,
                   help="test-time rotations per remeshing (None: the manifest's)")
    p.add_argument("--turn", default="none", choices=("none", "axis", "so3"),
                   help="turn each input by a random rotation (seeded by its id) before upload")
    p.add_argument("--calibrate", action="store_true",
                   help="fit temperature (embed: match calibration) + OOD threshold on "
                   "these shapes, write the manifest")
    p.add_argument("--temperature-score", default=TEMPERATURE_SCORES[0], choices=TEMPERATURE_SCORES,
                   help="what --calibrate fits the temperatures by (NLL or Brier score)")
    p.add_argument("--save-answers", type=Path, default=None, metavar="NPZ",
                   help="--calibrate: also keep the answers it fits on, for replay-calibration")
    p.add_argument("--out", type=Path, default=None, help="write results JSON (+ PNG) here")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run on a Ray cluster (auto | local | ray://host:10001), --workers actors")
    p.add_argument("--baseline", action="store_true",
                   help="classify / embed, with --split: also the classic descriptors' figures "
                   "(random forest on the split's train shapes; retrieval by distance) beside")
    p.add_argument("--baseline-extra", type=Path, action="append", default=[], metavar="DIR",
                   help="--baseline: more psb-style folders the forest trains on "
                   "(e.g. ../shared/data/shapedb_extra)")
    p.add_argument("--folds", type=Path, default=None, metavar="SPLITS_DIR",
                   help="segment: leave-one-source-out; MODEL is a folder of one model per "
                   "split file of SPLITS_DIR (e.g. splits/human_seg_loso), named as it, each "
                   "scored on its fold's held-out shapes: per fold, mean and worst")
    p.add_argument("--route", action="store_true",
                   help="segment, --votes 1: score the answer without ?model= (routed between "
                   "the segmentation models beside MODEL); shapes routed elsewhere count wrong")
    p.set_defaults(handler=_main)
    r = sub.add_parser("replay-calibration",
                       help="fit a calibration again from answers saved by evaluate --calibrate",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    r.add_argument("answers", type=Path, help="the .npz of evaluate --save-answers")
    r.add_argument("--temperature-score", default=TEMPERATURE_SCORES[0], choices=TEMPERATURE_SCORES,
                   help="what the temperatures are fitted by")
    r.add_argument("--write", type=Path, default=None, metavar="MODEL_DIR",
                   help="write the fit into this model's manifest (and its ood.npz)")
    r.set_defaults(handler=fitting.replay_main)


def _classification(samples, results, labels) -> dict[str, Any]:
    from remesh.metrics import confusion_matrix, vote

    index = {name: i for i, name in enumerate(labels)}
    y, single, voted, top5 = [], [], [], []
    for s in samples:
        r = results.get(s.id)
        if r is None or "outputs" not in r or s.label not in index:
            continue
        scores = np.asarray(r["outputs"])  # [seeds, K]
        served = np.asarray(r["voted"]) if "voted" in r else vote(scores)  # as votes=N answers
        y.append(index[s.label])
        single.append(int(scores[0].argmax()))
        voted.append(int(served.argmax()))
        top5.append(index[s.label] in np.argsort(-served)[:5])
    y, single, voted = map(np.asarray, (y, single, voted))
    cm = confusion_matrix(y, voted, len(labels))
    per_class = {name: float(cm[i, i] / cm[i].sum()) for i, name in enumerate(labels)
                 if cm[i].sum()}  # fmt: skip
    return {
        "accuracy": float(np.mean(single == y)) if len(y) else float("nan"),
        "accuracy_voted": float(np.mean(voted == y)) if len(y) else float("nan"),
        "top5_voted": float(np.mean(top5)) if len(y) else float("nan"),
        "per_class_accuracy_voted": per_class,
        "evaluated": int(len(y)),
        "confusion_matrix": cm.tolist(),
        "labels": list(labels),
    }


def _channels(p: np.ndarray, groups: list[dict]) -> np.ndarray:
    """The output channel each face is answered with: the argmax, or for a model over part
    sets (``label_groups``) the argmax within the set the service answers in."""
    if not groups:
        return p.argmax(axis=1)
    from remesh.metrics import choose_group

    g, _, within = choose_group(p, groups)
    return np.asarray(groups[g]["channels"])[within.argmax(axis=1)]


def _segmentation(samples, results, label_ids: list[int], labels: list[str],
                  groups: list[dict] | None = None) -> dict[str, Any]:
    """Per-face figures on the raw meshes. Faces are compared by output channel: a file label
    is its channel by ``label_ids``, or for a model over part sets (``groups``) by the set named
    as the shape's class (psb: ``labels.csv``) and the label id within it."""
    from remesh.io import load_path
    from remesh.metrics import confusion_matrix, vote

    from .meshcnn import soft_edge_accuracy

    groups = list(groups or [])
    ids = np.asarray(label_ids, dtype=np.int64)
    names = list(labels)
    if groups:  # a part is named with its set: "Airplane/wing"
        for g in groups:
            for c in g["channels"]:
                names[c] = f"{g['name']}/{labels[c]}"
    correct = correct_voted = total = 0
    cm = np.zeros((len(ids), len(ids)), dtype=np.int64)  # faces: true part x voted part
    per_mesh: dict[str, float] = {}
    edge, edge_voted = [], []
    by_class: dict[str, list[float]] = {}
    for s in samples:
        r = results.get(s.id)
        if r is None or "outputs" not in r:
            continue
        truth = np.loadtxt(s.face_labels, dtype=np.int64).reshape(-1)
        if not r["outputs"]:  # --route: answered by another model or none: every face wrong
            total += len(truth)
            per_mesh[s.id] = 0.0
            if s.label is not None:
                by_class.setdefault(s.label, []).append(0.0)
            continue
        probs = np.stack(r["outputs"])  # [seeds, F_in, K]
        voted_p = np.asarray(r["voted"]) if "voted" in r else vote(probs)  # as votes=N answers
        if len(truth) != probs.shape[1]:
            r["error"] = f"label file has {len(truth)} labels for {probs.shape[1]} faces"
            continue
        want = face_targets(truth, list(ids), groups, s.label)  # -1: never right
        single, voted = _channels(probs[0], groups), _channels(voted_p, groups)
        correct += int((single == want).sum())
        correct_voted += int((voted == want).sum())
        total += len(truth)
        per_mesh[s.id] = float((voted == want).mean())
        known = want >= 0
        cm += confusion_matrix(want[known], voted[known], len(ids))
        if s.label is not None:
            by_class.setdefault(s.label, []).append(per_mesh[s.id])
        if s.soft_edge_labels is not None and not groups:
            _, faces = load_path(s.path)
            soft = np.loadtxt(s.soft_edge_labels, dtype=np.float64, ndmin=2)
            edge.append(soft_edge_accuracy(faces, probs[0], ids, soft))
            edge_voted.append(soft_edge_accuracy(faces, voted_p, ids, soft))
    rows = cm.sum(axis=1)
    out: dict[str, Any] = {
        "face_accuracy": correct / total if total else float("nan"),
        "face_accuracy_voted": correct_voted / total if total else float("nan"),
        "evaluated": len(per_mesh),
        "faces": total,
        "labels": names,
        "label_ids": [int(i) for i in ids],
        "per_part_accuracy_voted": {
            name: float(cm[k, k] / rows[k]) for k, name in enumerate(names) if rows[k]},
        "confusion_matrix": cm.tolist(),
        "per_mesh_accuracy_voted": per_mesh,
    }
    if edge:  # MeshCNN's metric, mean over meshes as MeshCNN reports it
        out["soft_edge_accuracy"] = float(np.mean(edge))
        out["soft_edge_accuracy_voted"] = float(np.mean(edge_voted))
    if by_class:
        per_class = {c: float(np.mean(v)) for c, v in sorted(by_class.items())}
        out["per_class_accuracy_voted"] = per_class
        out["mean_class_accuracy_voted"] = float(np.mean(list(per_class.values())))
    return out


def _retrieval(all_samples, results, query_ids) -> dict[str, Any]:
    from remesh.metrics import retrieval_metrics

    ok = [s for s in all_samples if "outputs" in results.get(s.id, {})]
    emb = np.stack([np.mean(results[s.id]["outputs"], axis=0) for s in ok])
    single = np.stack([results[s.id]["outputs"][0] for s in ok])
    labels = [s.label for s in ok]
    queries = [i for i, s in enumerate(ok) if s.id in query_ids]
    return {
        "voted": retrieval_metrics(emb, labels, queries),
        "single": retrieval_metrics(single, labels, queries),
        "queries": len(queries),
        "database": len(ok),
    }


def _confusion_png(cm: list[list[int]], labels: list[str], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = np.asarray(cm)
    fig, ax = plt.subplots(figsize=(0.45 * len(labels) + 3, 0.45 * len(labels) + 2.5))
    ax.imshow(a, cmap="Blues")
    ax.set_xticks(range(len(labels)), labels, rotation=90)
    ax.set_yticks(range(len(labels)), labels)
    for (i, j), v in np.ndenumerate(a):
        if v:
            ax.text(j, i, str(v), ha="center", va="center", fontsize=7,
                    color="white" if v > a.max() / 2 else "black")
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def evaluate(model_dir: Path, data_dir: Path, votes: int = 4, subset_ids: set[str] | None = None,
             limit: int | None = None, workers: int = 2, progress: bool = True,
             rotations: int | None = None, turn: str = "none",
             calibrate: bool = False, train_ids: set[str] | None = None,
             ray: str | None = None, temperature_score: str = "nll",
             save_answers: Path | None = None, route: bool = False, baseline: bool = False,
             baseline_extra: list[Path] | None = None) -> dict[str, Any]:
    """Run the model on the folder; returns the figures (see the module docstring).
    ``rotations`` overrides the manifest's test-time rotations (``Manifest.rotations``);
    ``turn`` turns the inputs; ``calibrate`` fits and writes the manifest's calibration (the
    feature statistics on ``train_ids``, temperature and threshold on the evaluated shapes;
    the temperatures minimise ``temperature_score``, ``brier`` or ``nll``; ``save_answers``:
    keep the answers fitted on there, :mod:`evaluation.answers`).
    ``ray``: a Ray cluster address to run the shapes on (``batch.executor``).
    ``route`` (segment, one vote): score the default answer of a request without ``?model=``,
    routed between the segmentation models beside ``model_dir``
    (``ModelRegistry.segment_candidates``): a shape routed to another model or refused
    (``no-part-model``) counts all its faces wrong; ``routing`` says where each went.
    ``baseline`` (classify / embed, with ``train_ids``): also the classic descriptors' figures
    (:mod:`evaluation.baseline`) on the same uploads, the forest trained on ``train_ids`` and
    the psb-style folders ``baseline_extra``."""
    import dataclasses

    from service.registry import ModelRegistry

    registry = ModelRegistry.load(model_dir.parent)
    entry = registry.resolve(_task_of(model_dir), name=model_dir.name)
    candidates: tuple = ()
    if route:
        from service.jobs import RouteCandidate

        if entry.task != "segment" or votes != 1 or calibrate:
            raise ValueError("--route scores a segmentation's default answer: one vote, "
                             "no --calibrate")
        candidates = tuple(RouteCandidate(e.name, str(e.path), e.manifest)
                           for e in registry.segment_candidates())
        if entry.name not in {c.model for c in candidates}:
            raise ValueError(f"{entry.name} is not among the routed segmentation models "
                             f"{[c.model for c in candidates]}")
    manifest = entry.manifest
    if rotations is not None:
        manifest = dataclasses.replace(manifest, rotations=rotations)  # validated there
    task = entry.task
    kind, samples = read_dataset(data_dir, faces=task == "segment")
    if task == "segment" and kind != "faces":
        raise ValueError(f"a segmentation model needs a human_seg-style folder, {data_dir} is not")
    if task in ("classify", "embed") and kind != "classes":
        raise ValueError(f"a {task} model needs a psb-style folder, {data_dir} is not")
    if calibrate and not train_ids:
        raise ValueError("--calibrate needs the split's training shapes (--split)")
    if calibrate and task == "embed" and "features" not in {o.name for o in manifest.outputs}:
        raise ValueError(f"{entry.name} has no features output (the out-of-distribution "
                         f"score's): run `subdivnet add-features {model_dir}` first")
    queries = [s for s in samples if subset_ids is None or s.id in subset_ids][:limit]
    # retrieval: the database is the whole folder; classify / segment: only the queries
    todo = samples if task == "embed" and limit is None else queries
    run_entry = dataclasses.replace(entry, manifest=manifest)
    results = run_samples(run_entry, todo, votes, turn, workers, progress, ray, candidates)
    out: dict[str, Any] = {"model": entry.name, "task": task, "data": str(data_dir),
                           "votes": votes, "rotations": manifest.rotations, "turn": turn,
                           "shapes": len(queries)}
    if route:
        went = [str(r["routed_to"][0]) for r in results.values() if r.get("routed_to")]
        out["routing"] = {"candidates": [c.model for c in candidates],
                          "routed_to": {k: went.count(k) for k in sorted(set(went))},
                          "accuracy": went.count(entry.name) / len(went) if went else None}
    if task == "classify":
        out.update(_classification(queries, results, entry.manifest.labels))
    elif task == "segment":
        out.update(_segmentation(queries, results, list(manifest.label_ids)
                                 or list(range(1, len(manifest.labels) + 1)),
                                 list(manifest.labels), list(manifest.label_groups)))
    else:
        out.update(_retrieval(todo, results, {s.id for s in queries}))
        if calibrate:
            out["calibration"] = fitting.calibrate_embedder(
                model_dir, run_entry, samples, queries, results, votes, turn, train_ids,
                workers, progress, ray, save_answers)
    flags = [f for s in queries for f in results.get(s.id, {}).get("in_distribution", [])]
    if flags and flags[0] is not None:  # the manifest's threshold, as served
        out["flagged_out_of_distribution"] = float(np.mean([not f for f in flags]))
    if task != "embed":
        if calibrate:
            train = [s for s in samples if s.id in train_ids]
            fit = run_samples(run_entry, train, 1, "none", workers, progress, ray)
            by_turn = {turn: results}
            for other in fitting.CALIBRATION_TURNS:  # uploads come as they are and turned
                if other not in by_turn:
                    by_turn[other] = run_samples(run_entry, queries, votes, other, workers,
                                                 progress, ray)
            out["calibration"] = fitting.calibrate_answers(
                model_dir, run_entry, queries, by_turn, train, fit, temperature_score,
                save_answers)
    if baseline:
        if task == "segment" or not train_ids:
            raise ValueError("--baseline is for classify / embed models, with --split")
        from .baseline import baseline_figures, descriptors_of

        extra = [s for folder in baseline_extra or [] for s in read_dataset(folder)[1]]
        train = [s for s in samples if s.id in train_ids] + extra
        desc = descriptors_of(list({s.id: s for s in samples + extra}.values()), turn, workers)
        out["baseline"] = baseline_figures(desc, samples, queries, train, workers)
    out["failed"] = {i: r["error"] for i, r in results.items() if "error" in r}
    secs = [r["seconds"] for r in results.values() if "seconds" in r]
    out["median_seconds_per_shape"] = float(np.median(secs)) if secs else None
    return out


def _task_of(model_dir: Path) -> str:
    from remesh.manifest import Manifest

    return Manifest.load(model_dir / "manifest.json").task


def _main(args: argparse.Namespace) -> int:
    if args.save_answers is not None and not args.calibrate:
        log.error("--save-answers keeps the answers --calibrate fits on: add --calibrate")
        return 2
    if args.folds is not None:
        from .folds import folds_main

        return folds_main(args, evaluate)
    subset = None
    if args.split is not None:
        subset = {str(i) for i in json.loads(args.split.read_text())[args.subset]}
    train_ids = None
    if (args.calibrate or args.baseline) and args.split is not None:
        train_ids = {str(i) for i in json.loads(args.split.read_text())["train"]}
    from batch.executor import BatchSetupError

    try:
        res = evaluate(args.model, args.data, args.votes, subset, args.limit, args.workers,
                       rotations=args.rotations, turn=args.turn, calibrate=args.calibrate,
                       train_ids=train_ids, ray=args.ray,
                       temperature_score=args.temperature_score, save_answers=args.save_answers,
                       route=args.route, baseline=args.baseline,
                       baseline_extra=args.baseline_extra)
    except (BatchSetupError, ValueError) as e:  # --ray: no cluster there; bad options
        log.error("%s", e)
        return 2
    _report(res, args)
    return 0 if not res["failed"] else 1


def _report(res: dict[str, Any], args: argparse.Namespace) -> None:
    """Print the summary of one model's figures; with ``--out`` write them (+ confusion PNG)."""
    summary = {k: v for k, v in res.items()
               if k not in ("confusion_matrix", "per_mesh_accuracy_voted",
                            "per_class_accuracy_voted", "labels", "label_ids")
               and not (k == "per_part_accuracy_voted" and len(v) > 12)}
    if "baseline" in summary:  # beside the model's figures, without its per-class table
        summary["baseline"] = {k: ({kk: vv for kk, vv in v.items() if kk != "per_class_accuracy"}
                                   if isinstance(v, dict) else v)
                               for k, v in summary["baseline"].items()}
    print(json.dumps(summary, indent=1))  # noqa: T201 - the command's output
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        tag = ("" if args.turn == "none" else f"_turn-{args.turn}") + (
            "_routed" if args.route else "")
        (args.out / f"{res['model']}_eval{tag}.json").write_text(json.dumps(res, indent=1))
        if res["task"] == "classify":
            _confusion_png(res["confusion_matrix"], res["labels"],
                           args.out / f"{res['model']}_confusion.png",
                           f"{res['model']}: {res['accuracy_voted']:.1%} with {args.votes} votes")
        elif res["task"] == "segment":
            _confusion_png(res["confusion_matrix"], res["labels"],
                           args.out / f"{res['model']}_confusion{tag}.png",
                           f"{res['model']}: faces, {res['face_accuracy_voted']:.1%} with "
                           f"{args.votes} votes")
