"""Stage 3, inference: hierarchies -> features -> one or a few onnxruntime calls -> outputs.

* Sessions: ``onnxsession.session_options`` is the one set of onnxruntime options (the
  export's parity check opens its session with ``onnxsession.open_session`` too, so it runs
  as served; that module sits below both, so training never imports the service); each process
  keeps one session per model (:func:`session`), its thread count set once (:func:`set_threads`).
* Inputs: one model input per (remeshing, rotation), remeshing-major ``[seed0 r0, seed0 r1, ...]``
  (:func:`model_features`).
* Batching and padding: :func:`run_model` pads every input to one base size ``N`` (the largest
  ``F_0`` of the job), chosen once and returned as :attr:`ModelOutputs.padded_base`, and runs
  chunks of whole remeshings of at most :data:`MAX_BATCH` inputs.
* Block split: :func:`per_mesh_faces` takes padded per-face outputs back to each mesh (through
  ``remesh.batching.unpad_faces``, with that same ``N``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from onnxsession import open_session, session_options
from remesh.manifest import Manifest

__all__ = [
    "MAX_BATCH",
    "ModelOutputs",
    "session_options",
    "open_session",
    "set_threads",
    "session",
    "model_features",
    "run_model",
    "per_mesh_faces",
]

#: most (remeshing, rotation) inputs in one onnxruntime call (bounds activation memory)
MAX_BATCH = 8

# per-process state: one session per model path, the intra-op threads they are opened with
_SESSIONS: dict[str, Any] = {}
_THREADS = 1


def set_threads(threads: int) -> None:
    """The intra-op threads of the sessions this process opens from now on."""
    global _THREADS
    _THREADS = int(threads)


def session(path: str | Path) -> Any:
    """This process's session of the model at ``path`` (opened on first use, then kept)."""
    key = str(path)
    sess = _SESSIONS.get(key)
    if sess is None:
        sess = _SESSIONS[key] = open_session(key, _THREADS)
    return sess


@dataclass(frozen=True)
class ModelOutputs:
    """The model's outputs over all inputs of a job, by output name, in input order; per-face
    outputs are laid out on ``padded_base`` base faces."""

    outputs: dict[str, np.ndarray]
    padded_base: int


def model_features(hierarchies: list[Any], rotations: int, frame: str = "input"
                   ) -> tuple[list[Any], list[np.ndarray]]:
    """``(hierarchy per input, feats [13, F_D] per input)``: each remeshing in the model's
    ``frame`` and the first ``rotations`` of ``CUBE_ROTATIONS``, remeshing-major."""
    from remesh.features import CUBE_ROTATIONS, frame_rotation, hierarchy_features

    turns = CUBE_ROTATIONS[: max(1, int(rotations))]
    per_input = [h for h in hierarchies for _ in turns]
    feats = []
    for h in hierarchies:  # the frame once per remeshing, composed with each turn
        pre = frame_rotation(h, frame)
        feats += [hierarchy_features(h, rotation=r if pre is None else r @ pre) for r in turns]
    return per_input, feats


def run_model(onnx_path: str, manifest: Manifest, hierarchies: list[Any],
              feats: list[np.ndarray], group: int) -> ModelOutputs:
    """Run the model on every (hierarchy, feats) pair, in chunks of whole groups of ``group``
    inputs (the rotations of one remeshing) of at most :data:`MAX_BATCH` (or one group), all
    padded to the same base size; inputs validated (dtypes, shapes, index ranges) first."""
    from remesh.batching import model_inputs, validate_inputs

    names = [t.name for t in manifest.inputs]
    out_names = [o.name for o in manifest.outputs]
    sess = session(onnx_path)
    pad_to = max(int(h.base_faces) for h in hierarchies)
    step = max(group, MAX_BATCH // group * group)
    chunks: list[list[np.ndarray]] = []
    for i in range(0, len(hierarchies), step):
        inputs = model_inputs(hierarchies[i : i + step], feats[i : i + step], names, pad_to=pad_to)
        validate_inputs(inputs, manifest.inputs)
        chunks.append(sess.run(out_names, inputs))
    outputs = {n: np.concatenate([c[k] for c in chunks]) for k, n in enumerate(out_names)}
    return ModelOutputs(outputs, pad_to)


def per_mesh_faces(per_face: np.ndarray, n_classes: int, base_faces: list[int],
                   padded_base: int) -> list[np.ndarray]:
    """Each input's per-face output ``[K, F_D(b)]`` in its own face order, from ``[B, K, F]``
    or ``[B, F, K]`` on ``padded_base`` base faces."""
    from remesh.batching import unpad_faces

    x = np.asarray(per_face)
    if x.ndim != 3:
        raise ValueError(f"segment output must be [B, K, F] or [B, F, K], got {x.shape}")
    if x.shape[2] == n_classes and x.shape[1] != n_classes:
        x = x.transpose(0, 2, 1)  # [B, K, F]
    return unpad_faces(x, base_faces, padded_base)
