"""The shapes ``subdivnet evaluate`` reads (:func:`read_dataset`) and its per-shape job
(:func:`predict_sample`: the service's own code path, one answer per seed, never raises), run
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
    """The per-item job of ``subdivnet evaluate`` (local or on Ray: :func:`run_samples`): one
    answer per seed for one shape (never raises: errors are returned), with the
    raw logits of every model input (classify / segment) for calibration. ``candidates``
    (segment, ``--route``): the answer is the routed default's (``service.jobs.RouteCandidate``);
    a seed answered by another model than ``entry`` or by none (``no-part-model``) is recorded
    in ``routed_to`` and scored as all wrong."""
    from remesh.errors import MeshError, NoPartModelError
    from service.jobs import make_job, run_job

    from .calibration import turned_upload

    m, task = entry.manifest, entry.task
    per_seed, logits, ood, feats, routed = [], [], [], [], []
    t0 = time.monotonic()
    try:
        data, ext = turned_upload(sample.path, turn, sample.id)
        for seed in range(votes):
            job = make_job(entry, task, data, ext, seeds=(seed,), top_k=len(m.labels) or 1,
                           probabilities=task == "segment", raw=True, candidates=candidates)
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
            if task == "classify":
                scores = {s["label"]: s["score"] for s in ans.scores}
                per_seed.append([scores.get(name, 0.0) for name in m.labels])
            elif task == "segment":  # a model over part sets: every channel, the set chosen later
                per_seed.append(np.asarray(ans.channel_probabilities if m.label_groups
                                           else ans.probabilities, dtype=np.float32))
            else:
                per_seed.append(np.asarray(ans.embedding, dtype=np.float32))
            if task != "embed":
                logits.append(ans.logits)
            ood.append(ans.in_distribution)
            feats.append(ans.features)
    except MeshError as e:
        return {"id": sample.id, "error": f"{type(e).__name__}: {e}"}
    out = {"id": sample.id, "outputs": per_seed, "seconds": time.monotonic() - t0,
           "in_distribution": ood}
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
