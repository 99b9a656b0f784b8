"""Stage 4, answers: model outputs -> the task's answer, as typed dataclasses.

Every task votes the same way, by ``remesh.metrics.vote`` (the mean probability over the model
inputs: remeshings x rotations; training validation and ``subdivnet evaluate`` call it too):

* classify: ``logits [B*R, K]`` -> softmax -> voted label, top-k mean probabilities, and how
  many remeshings (each averaged over its rotations) put each class first;
* segment: per-face ``[B*R, K, F]`` -> each input's probabilities taken to the *uploaded* faces
  through its ``input_to_remeshed [F_in]`` -> voted label per uploaded face (and a coloured mesh);
* embed: ``[B*R, E]`` -> the mean, L2-normalised.

Scores are calibrated by the model's temperature (``manifest.calibration``, fitted on its
validation split by ``subdivnet evaluate --calibrate``): ``softmax(logits / T)``. ``confidence``
is the voted top probability (segment: its mean over the uploaded faces); ``in_distribution``
says whether the out-of-distribution score (``remesh.metrics.Calibration``: the Mahalanobis
distance of the penultimate features to the training features) is at most the threshold set on
validation (None when the model has no threshold). An embedder's score is that of its hidden
features too (its embedding cannot tell: ``model_export.features_output``), and a search hit's
cosine becomes ``match_probability`` (``Calibration.match_probabilities``, the service's search).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from remesh.batching import unpad_faces
from remesh.manifest import Manifest
from remesh.metrics import Calibration, vote

from .inference import per_mesh_faces
from .legend import face_shares, legend, part_colors

__all__ = [
    "ClassifyAnswer",
    "SegmentAnswer",
    "EmbedAnswer",
    "Answer",
    "as_dict",
    "classify",
    "segment",
    "embed",
    "part_colors",
]


@dataclass(frozen=True)
class ClassifyAnswer:
    label: str
    label_index: int
    #: top-k ``{"label", "score"}``, score = the voted (mean) probability, highest first
    scores: list[dict[str, Any]]
    #: label -> how many remeshings put it first (labels with none left out)
    votes: dict[str, int]
    #: the calibrated top probability (``scores[0]["score"]``)
    confidence: float = 0.0
    #: the input looks like the training data (energy below the validation threshold); None
    #: for a model without a threshold
    in_distribution: bool | None = None
    #: offline tools only (``Job.raw``): the raw logits ``[B*R, K]``
    logits: np.ndarray | None = None
    #: offline tools only: the penultimate features ``[B*R, C]``
    features: np.ndarray | None = None


@dataclass(frozen=True)
class SegmentAnswer:
    #: one label id per uploaded face, in the upload's face order
    labels: list[int]
    #: label id (as text) -> part name
    label_names: dict[str, str]
    #: ``[F_in, K]`` voted probabilities, when asked for
    probabilities: list[list[float]] | None = None
    #: the upload coloured by part (``ply`` or ``glb`` bytes), when asked for
    mesh: bytes | None = None
    #: mean over the uploaded faces of the calibrated top probability
    confidence: float = 0.0
    #: see :class:`ClassifyAnswer`
    in_distribution: bool | None = None
    #: the out-of-distribution score over its threshold (at most 1: in distribution); what the
    #: routing of a segmentation without ``?model=`` compares; None without a threshold
    ood_ratio: float | None = None
    #: a model over several part sets (``Manifest.label_groups``): ``{"name", "probability"}``
    #: of the set the answer is given in (its share of the probability over the faces)
    part_set: dict[str, Any] | None = None
    #: ``[{"id", "name", "color", "faces"}]``: each part of the answer's set, its colour (as in
    #: the coloured mesh) and share of the uploaded faces (``legend.face_shares``)
    legend: list[dict[str, Any]] | None = None
    #: offline tools only: ``[F_in, K]`` voted probabilities over every output channel
    channel_probabilities: np.ndarray | None = None
    #: offline tools only (``Job.raw``): raw logits on the uploaded faces ``[B*R, F_in, K]``
    logits: np.ndarray | None = None
    #: offline tools only: the decoder's features, averaged over the faces ``[B*R, C]``
    features: np.ndarray | None = None


@dataclass(frozen=True)
class EmbedAnswer:
    #: ``[E]`` L2-normalised
    embedding: list[float]
    #: see :class:`ClassifyAnswer` (the embedder's hidden features); None for a model without
    #: a threshold
    in_distribution: bool | None = None
    #: offline tools only (``Job.raw``): the hidden features ``[B*R, C]``
    features: np.ndarray | None = None


Answer = ClassifyAnswer | SegmentAnswer | EmbedAnswer


def as_dict(obj: Any) -> dict[str, Any]:
    """A dataclass's fields as a dict, ``None`` fields left out (shallow: no list is copied)."""
    return {f.name: v for f in fields(obj) if (v := getattr(obj, f.name)) is not None}


def classify(manifest: Manifest, logits: np.ndarray, top_k: int, rotations: int = 1,
             raw: bool = False, features: np.ndarray | None = None,
             model_dir: Any = None) -> ClassifyAnswer:
    """``logits [B*R, K]`` (B remeshings, R rotations of each, remeshing-major); ``features
    [B*R, C]`` the penultimate features (the out-of-distribution score), ``model_dir`` the
    model's folder (its calibration statistics)."""
    cal = Calibration.from_manifest(manifest.calibration, model_dir)
    z = np.asarray(logits).reshape(len(logits), -1)
    probs = cal.probabilities(z, axis=1, votes=len(z) // rotations)  # [B*R, K]
    mean = vote(probs)  # [K]
    best = int(mean.argmax())
    firsts = probs.reshape(-1, rotations, probs.shape[1]).mean(axis=1).argmax(axis=1)  # [B]
    counts = np.bincount(firsts, minlength=len(mean))
    order = np.argsort(-mean, kind="stable")[: max(1, top_k)]
    labels = list(manifest.labels) or [str(i) for i in range(len(mean))]
    return ClassifyAnswer(
        label=labels[best],
        label_index=best,
        scores=[{"label": labels[int(i)], "score": float(mean[i])} for i in order],
        votes={labels[int(i)]: int(c) for i, c in enumerate(counts) if c},
        confidence=float(mean[best]),
        in_distribution=cal.in_distribution(z, features),
        logits=z.astype(np.float32) if raw else None,
        features=None if features is None or not raw else np.asarray(features, np.float32),
    )


def face_probabilities(cal: Calibration, z: np.ndarray, votes: int) -> np.ndarray:
    """``[F_in, K]``: the voted probabilities of a segment answer's inputs ``z [B*R, F_in, K]``
    (logits on the uploaded faces), each scaled by the temperature of ``votes`` remeshings."""
    return vote(cal.probabilities(zi, axis=1, votes=votes) for zi in z)


def pooled_features(features: np.ndarray | None, hierarchies: list[Any], padded_base: int
                    ) -> np.ndarray | None:  # fmt: skip
    """``[B*R, C]``: a segmenter's per-face ``features [B*R, F_l, C]`` averaged over each
    input's real faces (what its out-of-distribution score sees); None without them."""
    if features is None:
        return None
    bases = [int(h.base_faces) for h in hierarchies]
    per = unpad_faces(np.asarray(features).transpose(0, 2, 1), bases, padded_base)
    return np.stack([p.mean(axis=1) for p in per])


def segment_ood_ratio(manifest: Manifest, features: np.ndarray | None, hierarchies: list[Any],
                      padded_base: int, model_dir: Any = None) -> float | None:
    """The ``ood_ratio`` that :func:`segment`'s answer would carry, without the answer (what
    routing compares: no labels taken to the uploaded faces for the models not chosen)."""
    cal = Calibration.from_manifest(manifest.calibration, model_dir)
    return cal.ood_ratio(None, pooled_features(features, hierarchies, padded_base))


def segment(manifest: Manifest, logits: np.ndarray, padded_base: int, hierarchies: list[Any],
            vertices: np.ndarray, faces: np.ndarray, probabilities: bool = False,
            fmt: str = "json", raw: bool = False, features: np.ndarray | None = None,
            model_dir: Any = None) -> SegmentAnswer:
    """Per-face labels on the uploaded ``faces [F_in, 3]``; ``hierarchies`` has one entry per
    model input (a remeshing repeated for each of its rotations); ``features [B*R, F_l, C]``
    the decoder's per-face features (averaged over each input's real faces for the
    out-of-distribution score)."""
    k = len(manifest.labels)
    cal = Calibration.from_manifest(manifest.calibration, model_dir)
    pooled = pooled_features(features, hierarchies, padded_base)
    per_mesh = per_mesh_faces(logits, k, [int(h.base_faces) for h in hierarchies], padded_base)
    # [B*R, F_in, K]: each input's logits taken to the uploaded faces
    z = np.stack([own.T[np.asarray(h.input_to_remeshed, dtype=np.int64)]
                  for h, own in zip(hierarchies, per_mesh, strict=True)])  # fmt: skip
    votes = len(z) // manifest.rotations  # remeshings voted over (rotations >= 1)
    face_probs = face_probabilities(cal, z, votes)  # [F_in, K]
    every = face_probs
    names, ids = list(manifest.labels), np.asarray(
        manifest.label_ids if manifest.label_ids else range(k), dtype=np.int64)
    part_set = None
    if manifest.label_groups:  # one part set answers: the most probable one
        from remesh.metrics import choose_group

        g, share, face_probs = choose_group(face_probs, manifest.label_groups)
        group = manifest.label_groups[g]
        names = [manifest.labels[c] for c in group["channels"]]
        ids = np.asarray(group["label_ids"], dtype=np.int64)
        part_set = {"name": group["name"], "probability": round(share, 6)}
    channel = face_probs.argmax(axis=1)  # [F_in]
    labels = ids[channel].tolist()
    parts = face_shares(labels, legend(manifest, part_set and part_set["name"]))
    mesh = None
    if fmt in ("ply", "glb"):  # a GLB carries its legend (and model) in asset.extras
        from remesh.io import export_bytes

        extras = {"legend": parts, "model": manifest.name} if fmt == "glb" else None
        mesh = export_bytes(vertices, faces, fmt, part_colors(len(names))[channel],  # [F_in, 4]
                            extras=extras)
    return SegmentAnswer(
        labels=labels,
        label_names={str(int(ids[i])): name for i, name in enumerate(names)},
        probabilities=np.round(face_probs, 5).tolist() if probabilities else None,
        mesh=mesh,
        confidence=float(face_probs.max(axis=1).mean()),
        in_distribution=cal.in_distribution(z, pooled),
        ood_ratio=cal.ood_ratio(z, pooled),
        part_set=part_set,
        legend=parts,
        channel_probabilities=every.astype(np.float32) if raw else None,
        logits=z.astype(np.float32) if raw else None,
        features=None if pooled is None or not raw else pooled.astype(np.float32),
    )


def embed(emb: np.ndarray, manifest: Manifest | None = None, model_dir: Any = None,
          features: np.ndarray | None = None, raw: bool = False) -> EmbedAnswer:
    """``[B*R, E]`` -> the mean over the inputs, L2-normalised; ``in_distribution`` by the
    calibration of an embed ``manifest`` from the inputs' hidden ``features [B*R, C]`` (the
    embedding output of a classify model is not judged: its calibration is its logits')."""
    v = np.asarray(emb, dtype=np.float64).reshape(len(emb), -1).mean(axis=0)
    n = float(np.linalg.norm(v))
    if n > 0:
        v = v / n
    flag = None
    if manifest is not None and manifest.task == "embed":
        cal = Calibration.from_manifest(manifest.calibration, model_dir)
        flag = cal.in_distribution(None, features)
    keep = None if features is None or not raw else np.asarray(features, np.float32)
    return EmbedAnswer(v.astype(np.float32).tolist(), flag, keep)
