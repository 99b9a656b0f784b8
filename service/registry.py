"""Model registry: every ``models/<name>/{model.onnx, manifest.json}``, validated at start-up.

Validation (a mismatch refuses start-up with :class:`remesh.manifest.ManifestError`):
the file's sha256 equals ``manifest.sha256``; the onnxruntime session's input and output names
equal the manifest's (same order); ``manifest.feature_version`` equals
``remesh.features.FEATURE_VERSION``; index inputs only name levels ``<= depth``.

The parent process keeps only manifests; each worker process opens one
``onnxruntime.InferenceSession`` per model (``service.inference.session``) and keeps it.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from remesh.manifest import TASKS, Manifest, ManifestError, sha256_file
from remesh.metrics import Calibration

from .errors import BadParameterError, ModelNotFoundError
from .inference import open_session
from .legend import legend, legends

__all__ = ["ModelEntry", "ModelRegistry", "ROUTING_RULE", "feature_version"]

log = logging.getLogger(__name__)


def feature_version() -> int:
    """The feature version of this code (``remesh.features.FEATURE_VERSION``)."""
    from remesh.features import FEATURE_VERSION

    return int(FEATURE_VERSION)


@dataclass(frozen=True)
class ModelEntry:
    """One validated model: its folder name, manifest and ONNX path."""

    name: str
    manifest: Manifest
    path: Path

    @property
    def task(self) -> str:
        return self.manifest.task

    @property
    def embedding_output(self) -> str | None:
        """Name of the output holding an embedding (an ``embed`` model's first output)."""
        names = [o.name for o in self.manifest.outputs]
        if "embedding" in names:
            return "embedding"
        return names[0] if self.task == "embed" else None

    @property
    def embedding_dim(self) -> int:
        """Size ``E`` of the embedding (manifest ``embedding_dim``, else the output's last axis);
        0 when the model has no embedding output or does not state its size."""
        if self.manifest.embedding_dim:
            return int(self.manifest.embedding_dim)
        out = next((o for o in self.manifest.outputs if o.name == self.embedding_output), None)
        if out is not None and out.shape and isinstance(out.shape[-1], int):
            return int(out.shape[-1])
        return 0

    def describe(self) -> dict[str, Any]:
        m = self.manifest
        return {
            "name": self.name,
            "task": m.task,
            "labels": list(m.labels),
            "label_ids": list(m.label_ids),
            "depth": m.depth,
            "base_faces": m.base_faces,
            "base_faces_range": [m.base_faces_min, m.base_faces_max],
            "inputs": [t.name for t in m.inputs],
            "outputs": [t.name for t in m.outputs],
            "feature_version": m.feature_version,
            "embedding_dim": m.embedding_dim,
            "architecture": m.architecture,
            "metrics": dict(m.metrics),
            "sha256": m.sha256,
            "votes": m.votes,
            "evaluation": self.evaluation(),
            **({"legend": legend(m)} if m.task == "segment" else {}),
            **({"legends": legends(m)} if m.label_groups else {}),
        }

    def evaluation(self) -> dict[str, Any]:
        """The figures of ``subdivnet evaluate`` on the service path, from ``evaluation.json``
        beside the model (what the README and the model card quote): its numbers and its
        small one-level dicts of numbers (not the per-shape lists); ``{}`` without the file."""
        path = self.path.parent / "evaluation.json"
        try:
            raw = json.loads(path.read_text())
        except (OSError, ValueError):
            return {}

        def number(v: Any) -> bool:
            return isinstance(v, int | float) and not isinstance(v, bool)

        return {k: v for k, v in raw.items() if number(v) or isinstance(v, str) or (
            isinstance(v, dict) and 0 < len(v) <= 8 and all(number(x) for x in v.values()))}


def _validate(name: str, manifest: Manifest, onnx_path: Path, expected_fv: int) -> None:
    if not onnx_path.is_file():
        raise ManifestError(f"model {name!r}: {onnx_path} is missing")
    digest = sha256_file(onnx_path)
    if digest != manifest.sha256:
        raise ManifestError(
            f"model {name!r}: sha256 of model.onnx is {digest}, manifest says {manifest.sha256}"
        )
    if manifest.feature_version != expected_fv:
        raise ManifestError(
            f"model {name!r}: feature_version {manifest.feature_version} != this code's "
            f"{expected_fv} (re-export the model)"
        )
    cal = manifest.calibration
    if (cal.get("ood_score") == "mahalanobis" and cal.get("ood_threshold") is not None
            and "features" not in [t.name for t in manifest.outputs]):
        raise ManifestError(f"model {name!r}: its out-of-distribution score needs a `features` "
                            f"output (subdivnet add-features)")
    stats = cal.get("ood_stats")
    if stats:  # the out-of-distribution statistics must be the ones fitted with the manifest
        path = onnx_path.parent / str(stats)
        if not path.is_file() or sha256_file(path) != cal.get("ood_stats_sha256"):
            raise ManifestError(f"model {name!r}: {path} is missing or not the one calibrated")
    session = open_session(onnx_path, 1)
    got_in = [i.name for i in session.get_inputs()]
    got_out = [o.name for o in session.get_outputs()]
    want_in = [t.name for t in manifest.inputs]
    want_out = [t.name for t in manifest.outputs]
    if got_in != want_in:
        raise ManifestError(f"model {name!r}: ONNX inputs {got_in} != manifest inputs {want_in}")
    if got_out != want_out:
        raise ManifestError(
            f"model {name!r}: ONNX outputs {got_out} != manifest outputs {want_out}"
        )
    if manifest.task == "segment" and manifest.label_ids and (
        len(manifest.label_ids) != len(manifest.labels)
    ):
        raise ManifestError(f"model {name!r}: label_ids and labels differ in length")


#: how a segmentation without ``?model=`` picks its model (``Job.candidates``)
ROUTING_RULE = ("every segmentation model with an out-of-distribution threshold judges the "
                "upload; the one whose score is lowest relative to its threshold answers, "
                "when that is at most 1 (in its distribution); else no part model fits")


#: the bundled models a task falls back to, the first of them loaded, when no default is
#: configured (``SUBDIVNET_DEFAULT_*_MODEL``): the everyday-object models, before the first
#: model of the task by name
PREFERRED_DEFAULTS = {"classify": ("shapedb-classifier",),
                      "embed": ("shapedb-posterior", "shapedb-embedder")}


class ModelRegistry:
    """The validated models of a folder, by name; picks the default model of a task."""

    def __init__(self, entries: list[ModelEntry], defaults: dict[str, str] | None = None) -> None:
        self.entries: dict[str, ModelEntry] = {e.name: e for e in entries}
        self._defaults = {k: v for k, v in (defaults or {}).items() if v}
        for task, name in self._defaults.items():
            if name not in self.entries:
                raise ManifestError(f"default {task} model {name!r} is not in the registry")

    @classmethod
    def load(cls, models_dir: str | Path, defaults: dict[str, str] | None = None) -> ModelRegistry:
        """Validate every ``models_dir/*/manifest.json``; raise ``ManifestError`` on a mismatch."""
        root = Path(models_dir)
        entries: list[ModelEntry] = []
        if not root.is_dir():
            log.warning("models folder %s does not exist: no models loaded", root)
            return cls(entries, {})
        expected_fv = feature_version()
        for mpath in sorted(root.glob("*/manifest.json")):
            name = mpath.parent.name
            manifest = Manifest.load(mpath)
            onnx_path = mpath.parent / "model.onnx"
            _validate(name, manifest, onnx_path, expected_fv)
            entries.append(ModelEntry(name, manifest, onnx_path))
            log.info("model %s: task=%s depth=%d", name, manifest.task, manifest.depth)
        return cls(entries, defaults)

    def __len__(self) -> int:
        return len(self.entries)

    def names(self) -> list[str]:
        return sorted(self.entries)

    def gallery_calibration(self, info: Any) -> Calibration:
        """The calibration of the model that filled the gallery ``info`` (``GalleryInfo``),
        when that model and version are loaded; else none (``Calibration()``: a cosine in
        another model's space means nothing to this one's match calibration)."""
        entry = self.entries.get(info.model)
        if entry is None or (info.model_version
                             and info.model_version != entry.manifest.output_version):
            return Calibration()
        return Calibration.from_manifest(entry.manifest.calibration, entry.path.parent)

    def resolve(self, task: str, name: str | None = None) -> ModelEntry:
        """The model called ``name`` (checked to serve ``task``), or the task's default model.

        ``embed`` is also served by a classify model that has an ``embedding`` output.
        """
        if name:
            entry = self.entries.get(name)
            if entry is None:
                raise ModelNotFoundError(f"no model {name!r}; available: {self.names()}")
            if not self._serves(entry, task):
                raise BadParameterError(f"model {name!r} is a {entry.task} model, not {task}")
            return entry
        if task in self._defaults:
            return self.entries[self._defaults[task]]
        for preferred in PREFERRED_DEFAULTS.get(task, ()):
            if preferred in self.entries:
                return self.entries[preferred]
        candidates = [e for e in self.entries.values() if e.task == task]
        if not candidates:
            candidates = [e for e in self.entries.values() if self._serves(e, task)]
        if not candidates:
            raise ModelNotFoundError(f"no {task} model is loaded")
        return sorted(candidates, key=lambda e: e.name)[0]

    def segment_candidates(self) -> list[ModelEntry]:
        """The segmentation models a request without ``?model=`` is routed between
        (:data:`ROUTING_RULE`): every segment model with a mahalanobis
        out-of-distribution threshold whose manifest does not keep it out (``routed: false``),
        by name; none (no routing) when a default segment model is configured or fewer than
        two such models are loaded."""
        if "segment" in self._defaults:
            return []
        found = [e for e in self.entries.values() if e.task == "segment" and e.manifest.routed
                 and e.manifest.calibration.get("ood_threshold") is not None
                 and e.manifest.calibration.get("ood_score") == "mahalanobis"]
        return sorted(found, key=lambda e: e.name) if len(found) >= 2 else []

    def routing(self) -> dict[str, Any]:
        """``{task: {"rule", "candidates"}}`` for the tasks routed by the upload (segment)."""
        found = self.segment_candidates()
        return {"segment": {"rule": ROUTING_RULE, "candidates": [e.name for e in found]}
                } if found else {}

    def defaults(self) -> dict[str, str]:
        """The model each task gets without ``?model=`` (:meth:`resolve`), for every task that
        some loaded model serves; ``"route"`` for a task routed by the upload (:meth:`routing`)."""
        out = {task: "route" for task in self.routing()}
        for task in TASKS:
            if task in out:
                continue
            try:
                out[task] = self.resolve(task).name
            except ModelNotFoundError:
                pass
        return out

    @staticmethod
    def _serves(entry: ModelEntry, task: str) -> bool:
        if task == "embed":
            return entry.embedding_output is not None
        return entry.task == task
