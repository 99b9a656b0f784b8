"""The shapes ``subdivnet evaluate`` reads (:func:`read_dataset`) and its per-shape job
(:func:`predict_sample`: the service's own code path, the ``votes=N`` answer beside one
remeshing's, never raises), run
on every shape by :func:`run_samples` through the one executor (``batch.executor``: local
processes or Ray actors)."""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Sample", "read_dataset", "face_targets", "predict_sample", "run_samples"]


@dataclass(frozen=True)
class Sample:
    id: str
    path: Path
    #: class name (psb-style) or None
    label: str | None = None
    #: per-face label file (human_seg-style) or None
    face_labels: Path | None = None
    #: MeshCNN's soft per-edge labels (``edge_labels/<id>.seseg``) or None
    soft_edge_labels: Path | None = None


def read_dataset(folder: Path, faces: bool = False) -> tuple[str, list[Sample]]:
    """``("classes", samples)`` for a psb-style folder, ``("faces", samples)`` for human_seg, or
    with ``faces`` for a folder that has both (psb: the class of each shape kept beside its
    face labels)."""
    meshes = folder / "meshes"
    if not meshes.is_dir():
        raise FileNotFoundError(f"{folder} has no meshes/ folder")
    from remesh.io import SUPPORTED_FORMATS

    files = {p.stem: p for p in sorted(meshes.iterdir())
             if p.suffix.lower().lstrip(".") in SUPPORTED_FORMATS}
    labels: dict[str, str] = {}
    if (folder / "labels.csv").is_file():
        with open(folder / "labels.csv", newline="") as f:
            labels = {row["id"]: row["class"] for row in csv.DictReader(f)}
    if (folder / "face_labels").is_dir() and (faces or not labels):
        soft = folder / "edge_labels"
        return "faces", [
            Sample(stem, path, label=labels.get(stem),
                   face_labels=folder / "face_labels" / f"{stem}.txt",
                   soft_edge_labels=(soft / f"{stem}.seseg"
                                     if (soft / f"{stem}.seseg").is_file() else None))
            for stem, path in files.items()
            if (folder / "face_labels" / f"{stem}.txt").is_file()
        ]
    if labels:
        return "classes", [Sample(i, files[i], label=c) for i, c in labels.items() if i in files]
    raise FileNotFoundError(f"{folder} has neither labels.csv nor face_labels/")


def predict_sample(entry: Any, sample: Sample, votes: int, turn: str = "none",
                   candidates: tuple = ()) -> dict:
    """The per-item job of ``subdivnet evaluate`` (local or on Ray: :func:`run_samples`) for
    one shape (never raises: errors are returned): ``outputs``, the answer of one remeshing
    (seed 0) first, and for a classifier or segmenter ``voted``, the answer the service gives
    for ``votes=N`` (one job of N remeshings, scaled by the N-vote temperature: what a user
    gets), with the raw logits and features of every model input for calibration. An embedder
    (the service's embed takes no votes) gives one answer per seed in ``outputs``.
    ``candidates`` (segment, ``--route``, one vote): the answer is the routed default's
    (``service.jobs.RouteCandidate``); a shape answered by another model than ``entry`` or by
    none (``no-part-model``) is recorded in ``routed_to`` and scored as all wrong."""
    from remesh.errors import MeshError

    from .calibration import turned_upload

    t0 = time.monotonic()
    try:
        data, ext = turned_upload(sample.path, turn, sample.id)
        if entry.task == "embed" or candidates:
            out = _per_seed(entry, data, ext, votes, candidates)
        else:
            out = _served_vote(entry, data, ext, votes)
    except MeshError as e:
        return {"id": sample.id, "error": f"{type(e).__name__}: {e}"}
    return {"id": sample.id, **out, "seconds": time.monotonic() - t0}


def _output(m: Any, ans: Any) -> np.ndarray:
    """One answer as evaluate scores it: a classifier's calibrated scores in label order, a
    segmenter's ``[F_in, K]`` probabilities over every channel (a model over part sets: its
    set is chosen by the figures), an embedding."""
    if m.task == "classify":
        scores = {s["label"]: s["score"] for s in ans.scores}
        return np.array([scores.get(name, 0.0) for name in m.labels], dtype=np.float32)
    if m.task == "segment":
        return np.asarray(ans.channel_probabilities, dtype=np.float32)
    return np.asarray(ans.embedding, dtype=np.float32)


def _served_vote(entry: Any, data: bytes, ext: str, votes: int) -> dict[str, Any]:
    """Classify / segment: the service's ``votes=N`` job, and its first remeshing's answer
    from the same job's raw logits (its ``R`` rotations, the one-remeshing temperature: what
    ``votes=1`` answers, the same seed-0 remesh)."""
    from pathlib import Path

    from remesh.metrics import Calibration
    from service import answers
    from service.jobs import make_job, run_job

    m = entry.manifest
    r = max(1, int(m.rotations))
    job = make_job(entry, m.task, data, ext, seeds=tuple(range(votes)), raw=True,
                   top_k=len(m.labels) or 1, probabilities=m.task == "segment")
    ans = run_job(job).answer
    model_dir = str(Path(entry.path).parent)
    if m.task == "classify":
        feats = None if ans.features is None else ans.features[:r]
        first = _output(m, answers.classify(m, ans.logits[:r], len(m.labels), r,
                                            features=feats, model_dir=model_dir))
    else:
        cal = Calibration.from_manifest(m.calibration, model_dir)
        first = answers.face_probabilities(cal, ans.logits[:r], votes=1).astype(np.float32)
    out = {"outputs": [first], "voted": _output(m, ans), "logits": ans.logits,
           "in_distribution": [ans.in_distribution]}
    if ans.features is not None:
        out["features"] = ans.features
    return out


def _per_seed(entry: Any, data: bytes, ext: str, votes: int, candidates: tuple
              ) -> dict[str, Any]:  # fmt: skip
    """One one-remeshing job per seed (an embedder's remeshings, or ``--route``)."""
    from remesh.errors import NoPartModelError
    from service.jobs import make_job, run_job

    m = entry.manifest
    per_seed, logits, ood, feats, routed = [], [], [], [], []
    for seed in range(votes):
        job = make_job(entry, m.task, data, ext, seeds=(seed,), top_k=len(m.labels) or 1,
                       probabilities=m.task == "segment", raw=True, candidates=candidates)
        try:
            result = run_job(job)
        except NoPartModelError:
            if not candidates:
                raise
            routed.append(None)
            continue
        if candidates:
            routed.append(result.model)
            if result.model != entry.name:
                continue
        ans = result.answer
        per_seed.append(_output(m, ans))
        if m.task != "embed":
            logits.append(ans.logits)
        ood.append(ans.in_distribution)
        feats.append(ans.features)
    out: dict[str, Any] = {"outputs": per_seed, "in_distribution": ood}
    if candidates:
        out["routed_to"] = routed
    if logits:
        out["logits"] = np.concatenate(logits)  # [votes * R, K] or [votes * R, F_in, K]
    if feats and all(f is not None for f in feats):
        out["features"] = np.concatenate(feats)  # [votes * R, C]
    return out


def run_samples(entry: Any, samples: list[Sample], votes: int, turn: str, workers: int,
                progress: bool, ray: str | None = None, candidates: tuple = ()
                ) -> dict[str, dict]:  # fmt: skip
    """:func:`predict_sample` on every sample, in spawned local workers or on a Ray cluster
    (``ray``), through the one executor (``batch.executor``: a shape that hangs or crashes its
    worker twice is an ``{"id", "error"}`` row, the run goes on): ``{id: result}``."""
    from batch.executor import executor, hard_limit_s
    from service.jobs import OFFLINE_REMESH_TIMEOUT_S
    from service.worker import init_worker

    results: dict[str, dict] = {}
    jobs = ((s.id, (entry, s, votes, turn, candidates)) for s in samples)
    with executor(ray, workers, init_worker, (1, {entry.name: str(entry.path)}, True),
                  timeout_s=hard_limit_s(OFFLINE_REMESH_TIMEOUT_S, votes),
                  start_method="spawn", name="evaluate") as pool:
        for sid, r in pool.imap(predict_sample, jobs, total=len(samples),
                                progress=f"evaluate {entry.name}" if progress else None):
            if not isinstance(r, dict):  # a TaskFailure
                r = {"id": sid, "error": f"{r.type}: {r.message}"}
            r["label_ids"] = list(entry.manifest.label_ids)
            results[r["id"]] = r
    return results


def face_targets(truth: np.ndarray, label_ids: list[int], groups: list[dict] | None,
                 shape_class: str | None) -> np.ndarray:
    """The output channel each face of a label file should get (-1: never right): a file
    label is its channel by ``label_ids``, or for a model over part sets (``groups``, the
    manifest's ``label_groups``) by the set named as the shape's class (psb: ``labels.csv``)
    and the label id within it. The one rule of the figures and of the calibration targets."""
    if groups:
        g = next((g for g in groups if g["name"] == shape_class), None)
        column = {} if g is None else dict(zip(g["label_ids"], g["channels"], strict=True))
    else:
        column = {int(i): k for k, i in enumerate(label_ids)}
    return np.array([column.get(int(t), -1) for t in np.asarray(truth).reshape(-1)],
                    dtype=np.int64)
