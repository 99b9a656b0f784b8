"""The answers a calibration is fitted on, saved so the fit can be replayed without the model.

``subdivnet evaluate --calibrate --save-answers A.npz`` keeps what ``fit_calibration`` was given
(the raw logits of every validation entry under every turn, its targets and shape, the pooled
features of the validation and training shapes); ``subdivnet replay-calibration A.npz`` fits
again from them in seconds, under another temperature score, and can write the result into the
model's manifest. One ``.npz`` holds each ragged list as its arrays' values concatenated
(``NAME_data``) and their shapes (``NAME_shapes [N, ndim]``); a list entry may be missing
(``NAME_present``: the features of an answer without them).

An embedder's file holds what ``fit_embed_calibration`` is given instead (``task`` "embed"):
the validation answers' embeddings, classes, database rows, shapes and hidden features, the
database's embeddings and classes, the training shapes' features (shapedb, 568 answers against
1,125 shapes: about 1 MB).

A classify entry of ``A`` answers over ``K`` classes is ``A * r * K`` floats (psb, 72 shapes, 3
turns: about 0.1 MB); a segment entry is ``A * r * F_in * K`` (human_seg, 1,500 faces, 4 votes:
about 0.2 MB a shape and turn).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ANSWERS_VERSION", "load_answers", "save_answers", "save_embed_answers"]

#: layout of the file (bump when it changes; older files are refused with the reason)
ANSWERS_VERSION = 1
_RAGGED = ("logits", "targets", "features", "train_features")


def _pack(name: str, arrays: Sequence[np.ndarray | None]) -> dict[str, np.ndarray]:
    present = np.array([a is not None for a in arrays], dtype=bool)
    kept = [np.asarray(a) for a in arrays if a is not None]
    ndim = max((a.ndim for a in kept), default=1)
    if any(a.ndim != ndim for a in kept):
        raise ValueError(f"{name}: entries of different ranks")
    shapes = np.array([a.shape for a in kept], dtype=np.int64).reshape(len(kept), ndim)
    dtype = np.float32 if name != "targets" else np.int64
    data = (np.concatenate([a.ravel() for a in kept]) if kept else np.zeros(0)).astype(dtype)
    return {f"{name}_data": data, f"{name}_shapes": shapes, f"{name}_present": present}


def _unpack(z: Any, name: str) -> list[np.ndarray | None]:
    data, shapes, present = z[f"{name}_data"], z[f"{name}_shapes"], z[f"{name}_present"]
    sizes = np.prod(shapes, axis=1) if len(shapes) else np.zeros(0, dtype=np.int64)
    if int(sizes.sum()) != len(data) or int(present.sum()) != len(shapes):
        raise ValueError(f"{name}: its data, shapes and entries do not agree")
    ends = np.cumsum(sizes)
    parts = iter(data[e - s : e].reshape(sh) for s, e, sh in zip(sizes, ends, shapes, strict=True))
    return [next(parts) if p else None for p in present]


def save_answers(path: Path, task: str, logits: Sequence[np.ndarray], targets: Sequence[Any],
                 features: Sequence[np.ndarray | None], train_features: Sequence[np.ndarray],
                 groups: Sequence[str], rotations: int, turns: Sequence[str]) -> None:
    """Write the inputs of :func:`evaluation.calibration.fit_calibration` to ``path``."""
    if not (len(logits) == len(targets) == len(features) == len(groups)):
        raise ValueError("logits, targets, features and groups must have one entry each")
    arrays: dict[str, np.ndarray] = {}
    for name, values in (("logits", logits), ("targets", [np.atleast_1d(t) for t in targets]),
                         ("features", features), ("train_features", train_features)):
        arrays.update(_pack(name, values))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, version=np.int64(ANSWERS_VERSION), task=np.str_(task),
                        rotations=np.int64(rotations), groups=np.array(list(groups), dtype=str),
                        turns=np.array(list(turns), dtype=str), **arrays)


def save_embed_answers(path: Path, rotations: int, turns: Sequence[str], queries: np.ndarray,
                       query_labels: Sequence[str], query_rows: Sequence[int],
                       groups: Sequence[str], database: np.ndarray,
                       database_labels: Sequence[str], features: Sequence[np.ndarray],
                       train_features: Sequence[np.ndarray]) -> None:
    """Write the inputs of :func:`evaluation.calibration.fit_embed_calibration` to ``path``."""
    if not (len(queries) == len(query_labels) == len(query_rows) == len(groups)
            == len(features)):  # fmt: skip
        raise ValueError("queries, labels, rows, groups and features must have one entry each")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        path, version=np.int64(ANSWERS_VERSION), task=np.str_("embed"),
        rotations=np.int64(rotations), turns=np.array(list(turns), dtype=str),
        groups=np.array(list(groups), dtype=str),
        queries=np.asarray(queries, np.float32), query_labels=np.array(list(query_labels), str),
        query_rows=np.asarray(query_rows, np.int64), database=np.asarray(database, np.float32),
        database_labels=np.array(list(database_labels), dtype=str),
        **_pack("features", features), **_pack("train_features", train_features))


def load_answers(path: Path) -> dict[str, Any]:
    """The saved answers: ``task``, ``rotations``, ``turns``, ``groups`` and the lists
    ``logits``, ``targets`` (an int per classify entry, per-face ids for segment), ``features``,
    ``train_features``, as :func:`fit_calibration` takes them. A file of another layout or a
    damaged one raises ``ValueError`` naming the reason."""
    try:
        z = np.load(Path(path), allow_pickle=False)
    except (OSError, ValueError) as e:
        raise ValueError(f"{path} is not a saved answers file: {e}") from e
    with z:
        if "version" not in z or int(z["version"]) != ANSWERS_VERSION:
            raise ValueError(f"{path}: answers layout {z.get('version')}, this version reads "
                             f"{ANSWERS_VERSION}")  # fmt: skip
        out: dict[str, Any] = {"task": str(z["task"]), "rotations": int(z["rotations"]),
                               "groups": [str(g) for g in z["groups"]],
                               "turns": [str(t) for t in z["turns"]]}  # fmt: skip
        if out["task"] == "embed":
            for name in ("queries", "query_rows", "database"):
                out[name] = np.asarray(z[name])
            for name in ("query_labels", "database_labels"):
                out[name] = [str(v) for v in z[name]]
            out["features"] = _unpack(z, "features")
            out["train_features"] = _unpack(z, "train_features")
            return out
        for name in _RAGGED:
            out[name] = _unpack(z, name)
    if out["task"] == "classify":
        out["targets"] = [int(t[0]) for t in out["targets"]]
    out["train_features"] = [f for f in out["train_features"] if f is not None]
    if len(out["groups"]) != len(out["logits"]):
        raise ValueError(f"{path}: {len(out['groups'])} groups for {len(out['logits'])} answers")
    return out
