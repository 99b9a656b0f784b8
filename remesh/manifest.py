"""The contract between training and serving: ``manifest.json`` next to ``model.onnx``.

A torch-free dataclass, imported by ``model_export`` (which writes it) and ``service`` (which
validates it at start-up and refuses to start on a mismatch).

ONNX input names (all int64 indices are per-mesh local face ids, batch-first):

=================  ======================  ==============================================
name               shape                   meaning
=================  ======================  ==============================================
``feats``          ``[B, 13, F_D]`` f32    input features (``remesh.features``)
``mask``           ``[B, F_0]`` f32        1 for a real base face, 0 for batch padding
``nbr{d}``         ``[B, F_d, 3]`` i64     edge neighbours at level ``d`` (CCW ring)
``ring{d}``        ``[B, F_d, 9]`` i64     kernel-5 ring at level ``d``
``dil{r}_{d}``     ``[B, F_d, 3]`` i64     zig-zag ring of dilation ``r`` at level ``d``
=================  ======================  ==============================================

Level ``d`` has ``F_d = F_0 * 4**d`` faces; padding is added at the base level, so a padded
base face ``i`` pads faces ``k * F_{d-1} + i`` at every finer level too (block layout).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "MANIFEST_SCHEMA_VERSION",
    "TASKS",
    "FRAMES",
    "calibration_temperatures",
    "calibration_match",
    "TensorSpec",
    "Manifest",
    "IndexSpec",
    "parse_index_name",
    "index_name",
    "sha256_file",
    "ManifestError",
]

MANIFEST_SCHEMA_VERSION = 1
TASKS = ("classify", "segment", "embed")
#: the frame a model's features are computed in: ``input`` (as uploaded) or ``pca`` (the
#: remeshed surface's principal axes, ``remesh.features.canonical_rotation``: the same for every
#: orientation of the upload)
FRAMES = ("input", "pca")
_INDEX_RE = re.compile(r"^(?:(nbr|ring)(\d+)|dil(\d+)_(\d+))$")


class ManifestError(ValueError):
    """The manifest is malformed or does not match this code (feature version, inputs, depth)."""


def calibration_temperatures(calibration: dict[str, Any]
                             ) -> tuple[float, tuple[tuple[int, float], ...]]:  # fmt: skip
    """``(temperature, ((votes, T), ...) ascending)`` of a manifest's ``calibration``: the
    temperature of one remeshing's answer (1 when absent) and ``temperature_by_votes`` (answers
    voted over at least ``votes`` >= 2 remeshings); every ``T`` a positive number."""
    t = calibration.get("temperature", 1.0)
    by_votes = calibration.get("temperature_by_votes") or {}
    if not isinstance(by_votes, dict):
        raise ManifestError(f"calibration temperature_by_votes must be an object, got {by_votes!r}")
    for value in (t, *by_votes.values()):
        if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
            raise ManifestError(f"calibration temperatures must be positive, got {value!r}")
    if not all(str(v).isdigit() and int(v) >= 2 for v in by_votes):
        raise ManifestError(f"temperature_by_votes keys must be vote counts >= 2: {list(by_votes)}")
    return float(t), tuple(sorted((int(v), float(tv)) for v, tv in by_votes.items()))


def calibration_match(calibration: dict[str, Any]) -> tuple[float, float, float] | None:
    """``(slope, intercept, rank)`` of an embedder's ``calibration["match"]`` (search hits ->
    probability of the query's class: ``remesh.metrics.fit_match``), None when absent; the
    slope is a positive number (a closer hit is likelier a match), the others numbers
    (``rank`` 0 when left out)."""
    match = calibration.get("match")
    if match is None:
        return None
    values = ([match.get("slope"), match.get("intercept"), match.get("rank", 0.0)]
              if isinstance(match, dict) else [])  # fmt: skip
    if len(values) != 3 or not all(isinstance(v, int | float) and not isinstance(v, bool)
                                   and math.isfinite(v) for v in values) or not values[0] > 0:
        raise ManifestError(f"calibration match must be {{slope > 0, intercept, rank}}, got "
                            f"{match!r}")
    return float(values[0]), float(values[1]), float(values[2])


@dataclass(frozen=True)
class IndexSpec:
    """What one index input holds: ``kind`` in {"nbr", "ring", "dil"}, its level and dilation."""

    kind: str
    level: int
    dilation: int = 1

    @property
    def width(self) -> int:
        return 9 if self.kind == "ring" else 3


def parse_index_name(name: str) -> IndexSpec | None:
    """``"nbr2"`` -> IndexSpec("nbr", 2); ``"dil6_0"`` -> IndexSpec("dil", 0, 6); else None."""
    m = _INDEX_RE.match(name)
    if m is None:
        return None
    if m.group(1):
        return IndexSpec(m.group(1), int(m.group(2)))
    return IndexSpec("dil", int(m.group(4)), int(m.group(3)))


def index_name(spec: IndexSpec) -> str:
    if spec.kind == "dil":
        return f"dil{spec.dilation}_{spec.level}"
    return f"{spec.kind}{spec.level}"


@dataclass(frozen=True)
class TensorSpec:
    name: str
    dtype: str  # "float32" | "int64"
    shape: list[str | int]  # symbolic: "B", "F_0", "F_3", or ints


@dataclass(frozen=True)
class Manifest:
    name: str
    task: str
    #: class names (classify / embed: training classes) or part names (segment), in output order
    labels: list[str]
    feature_version: int
    depth: int
    #: base-size policy: the remesher's requested base size and the range the model accepts
    base_faces: int
    base_faces_min: int
    base_faces_max: int
    inputs: list[TensorSpec]
    outputs: list[TensorSpec]
    opset: int
    sha256: str
    #: segment: dataset label id of each output channel (human_seg: 1..8); else empty
    label_ids: list[int] = field(default_factory=list)
    #: segment over a union of part sets (psb-parts: each class its own parts): ``[{"name",
    #: "channels", "label_ids"}]``, each set's output channels and the label ids it answers
    #: them with (the dataset's own, 1..k a set); an answer is given in one set, the one with
    #: the most probability (``remesh.metrics.choose_group``); empty: one set, every channel
    label_groups: list[dict[str, Any]] = field(default_factory=list)
    #: remeshing settings used in training (RemeshConfig fields)
    remesh: dict[str, Any] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    architecture: str = ""
    embedding_dim: int = 0
    #: test-time rotations: every remeshing is run in the first ``rotations`` of the 24
    #: ``remesh.features.CUBE_ROTATIONS`` and the outputs are averaged (1: as uploaded only)
    rotations: int = 1
    #: the frame the features are computed in (:data:`FRAMES`)
    frame: str = "input"
    #: score calibration fitted on the validation split (``subdivnet evaluate --calibrate``):
    #: ``temperature``, ``ood_threshold`` (and ``ood_score``), an embedder's ``match``, and the
    #: figures measured while fitting
    calibration: dict[str, Any] = field(default_factory=dict)
    schema_version: int = MANIFEST_SCHEMA_VERSION
    #: sha256 of the ONNX file whose first output this one reproduces bit for bit, where the
    #: file was edited after it filled galleries (``subdivnet add-features`` on an embedder:
    #: an output added, the embedding checked unchanged); empty: the file's own ``sha256``
    output_sha256: str = ""
    #: segment: whether the default segmentation (a request without ``?model=``) may route to
    #: this model (``service.registry.ModelRegistry.segment_candidates``); a part model kept
    #: out until it meets its bar says false (psb-parts) and is served by ``?model=`` only
    routed: bool = True
    #: remeshings voted over when a request does not say (``votes=``): more where voting pays
    #: and stays fast (every bundled model: 1; human-seg's card measures why), answered with
    #: the calibration's ``temperature_by_votes``
    votes: int = 1

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ManifestError(f"task must be one of {TASKS}, got {self.task!r}")
        names = [t.name for t in self.inputs]
        if not names or names[0] != "feats":
            raise ManifestError(f"first input must be 'feats', got {names[:1]}")
        for n in names[1:]:
            if n != "mask" and parse_index_name(n) is None:
                raise ManifestError(f"unknown input name {n!r}")
            spec = parse_index_name(n)
            if spec is not None and spec.level > self.depth:
                raise ManifestError(f"input {n!r} needs level {spec.level} > depth {self.depth}")
        if not 1 <= int(self.rotations) <= 24:
            raise ManifestError(f"rotations must be in 1..24, got {self.rotations}")
        if not isinstance(self.votes, int) or isinstance(self.votes, bool) or self.votes < 1:
            raise ManifestError(f"votes must be a whole number >= 1, got {self.votes!r}")
        if self.frame not in FRAMES:
            raise ManifestError(f"frame must be one of {FRAMES}, got {self.frame!r}")
        if self.task == "segment" and self.label_ids and len(self.label_ids) != len(self.labels):
            raise ManifestError("label_ids and labels differ in length")
        if self.label_groups:
            chans = sorted(c for g in self.label_groups for c in g.get("channels", []))
            if chans != list(range(len(self.labels))) or any(
                    len(g.get("channels", [])) != len(g.get("label_ids", [])) or not g.get("name")
                    for g in self.label_groups):
                raise ManifestError("label_groups must split the output channels into named "
                                    "sets, a label id for each channel")
        if not isinstance(self.routed, bool):
            raise ManifestError(f"routed must be true or false, got {self.routed!r}")
        if not isinstance(self.calibration, dict):
            raise ManifestError(f"calibration must be an object, got {self.calibration!r}")
        calibration_temperatures(self.calibration)
        calibration_match(self.calibration)

    @property
    def output_version(self) -> str:
        """What makes two answers of this model comparable (a gallery's ``model_version``): the
        ONNX file's sha256 (``output_sha256`` where the file was edited without changing its
        first output), plus the feature frame and test-time rotations where they are not
        the defaults (the same file in another frame embeds differently)."""
        extra = [] if self.frame == "input" else [f"frame={self.frame}"]
        extra += [] if int(self.rotations) == 1 else [f"rotations={int(self.rotations)}"]
        return "+".join([self.output_sha256 or self.sha256, *extra])

    @property
    def index_inputs(self) -> list[IndexSpec]:
        return [s for t in self.inputs if (s := parse_index_name(t.name)) is not None]

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2, sort_keys=False)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_json() + "\n")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Manifest:
        d = dict(d)
        if d.get("schema_version") != MANIFEST_SCHEMA_VERSION:
            raise ManifestError(
                f"manifest schema_version {d.get('schema_version')} != {MANIFEST_SCHEMA_VERSION}"
            )
        try:
            d["inputs"] = [TensorSpec(**t) for t in d["inputs"]]
            d["outputs"] = [TensorSpec(**t) for t in d["outputs"]]
            return cls(**d)
        except (KeyError, TypeError) as e:
            raise ManifestError(f"malformed manifest: {e}") from e

    @classmethod
    def load(cls, path: str | Path) -> Manifest:
        return cls.from_dict(json.loads(Path(path).read_text()))


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
