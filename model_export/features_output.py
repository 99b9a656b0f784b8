"""The penultimate features of an exported model as a second ONNX output, ``features``.

The service scores how far an upload is from the training data by the Mahalanobis distance of
these features (Lee et al. 2018), so every model exports them:

* classify, embed: the input of the final ``Gemm`` / ``MatMul`` that makes the output, ``[B, C]``
  (the MLP's hidden layer after its ReLU). An embedder's own output cannot tell: measured on
  shapedb-embedder, a lone triangle, a sphere, a box and a noise blob all lie inside the bulk of
  the validation embeddings (Mahalanobis, and the cosine to the nearest training shapes), while
  its hidden features put them at 2 to 10 times the validation threshold;
* segment: the input of the last ``Gemm`` / ``MatMul`` of the graph (the decoder's per-face
  features before the classifier, on a level ``l`` of the hierarchy), ``[B, F_l, C]``; the
  service averages it over each input's real faces.

A graph edit on the exported file (an ``Identity`` node from that tensor to a new graph output),
so it also applies to a model whose training checkpoint is gone; the weights and the first
output are untouched, which ``add_features_output`` checks by running both graphs. An embedder's
file sha256 names the galleries it filled (``Manifest.output_version``), so ``expose_features``
records the sha256 of the file before the edit as ``output_sha256``: those galleries stay valid.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["FEATURES", "add_features_output", "features_tensor"]

#: name of the added output
FEATURES = "features"
_LINEAR = ("Gemm", "MatMul")


def features_tensor(model: object, task: str) -> str:
    """Name of the tensor that holds the penultimate features of ``model`` (an ``onnx``
    ModelProto) for ``task``; ``ValueError`` when the graph has no such linear layer."""
    nodes = list(model.graph.node)  # type: ignore[attr-defined]
    if task in ("classify", "embed"):
        produced = {o: n for n in nodes for o in n.output}
        name = model.graph.output[0].name  # type: ignore[attr-defined]
        # walk back from the output through element-wise / reshaping ops to the final linear
        seen = 0
        while name in produced and seen < 16:
            node = produced[name]
            if node.op_type in _LINEAR:
                return str(node.input[0])
            name = node.input[0]
            seen += 1
        raise ValueError("no final Gemm/MatMul found before the output")
    linear = [n for n in nodes if n.op_type in _LINEAR]
    if not linear:
        raise ValueError("the graph has no Gemm/MatMul")
    return str(linear[-1].input[0])


def add_features_output(onnx_path: str | Path, task: str) -> list[str | int]:
    """Add the ``features`` output to the model at ``onnx_path`` (in place, checked by
    ``onnx.checker`` and by a run on a synthetic input: the first output must not change).
    Returns its symbolic shape (``["B", C]`` or ``["B", "F_l", C]``). A model that already has
    the output is left as it is."""
    import onnx
    from onnx import TensorProto, helper

    from onnxsession import open_session as make_session

    path = Path(onnx_path)
    model = onnx.load(str(path))
    outputs = [o.name for o in model.graph.output]
    before = make_session(path)
    feed = _synthetic_feed(before)
    if FEATURES not in outputs:
        src = features_tensor(model, task)
        model.graph.node.append(helper.make_node("Identity", [src], [FEATURES]))
        dims = ["B", "F", "C"] if task == "segment" else ["B", "C"]
        model.graph.output.append(helper.make_tensor_value_info(FEATURES, TensorProto.FLOAT, dims))
        onnx.checker.check_model(model, full_check=False)
        onnx.save(model, str(path))
    after = make_session(path)
    ref = before.run([outputs[0]], feed)[0]
    first, feats = after.run([outputs[0], FEATURES], feed)
    if not np.array_equal(first, ref):
        raise AssertionError("adding the features output changed the model's first output")
    if task == "segment":
        level = _level(feats.shape[1], feed)
        return ["B", f"F_{level}", int(feats.shape[2])]
    return ["B", int(feats.shape[1])]


def _synthetic_feed(session: object) -> dict[str, np.ndarray]:
    """A valid two-mesh input for ``session`` (``model_export.synthetic``)."""
    from remesh.manifest import parse_index_name

    from .synthetic import synthetic_inputs

    names = [i.name for i in session.get_inputs()]  # type: ignore[attr-defined]
    depth = max(s.level for n in names if (s := parse_index_name(n)) is not None)
    return synthetic_inputs([20, 12], depth, names, seed=7)


def _level(n_faces: int, feed: dict[str, np.ndarray]) -> int:
    """The hierarchy level whose padded face count (``F_0 * 4**l``) is ``n_faces``."""
    f0 = feed["mask"].shape[1]
    level = int(round(np.log(n_faces / f0) / np.log(4)))
    if f0 * 4**level != n_faces:
        raise ValueError(f"{n_faces} faces is no level of a base of {f0}")
    return level


def expose_features(model_dir: str | Path) -> list[str | int]:
    """``subdivnet add-features``: add the output to ``MODEL_DIR/model.onnx`` and record it in
    ``MODEL_DIR/manifest.json`` (outputs, sha256). Returns the output's shape."""
    import dataclasses

    from remesh.manifest import Manifest, TensorSpec, sha256_file

    model_dir = Path(model_dir)
    manifest = Manifest.load(model_dir / "manifest.json")
    shape = add_features_output(model_dir / "model.onnx", manifest.task)
    outs = [o for o in manifest.outputs if o.name != FEATURES]
    outs.append(TensorSpec(FEATURES, "float32", shape))
    digest = sha256_file(model_dir / "model.onnx")
    # the first output is unchanged (checked above): answers stay comparable with the old file's
    same = manifest.output_sha256 or (manifest.sha256 if digest != manifest.sha256 else "")
    dataclasses.replace(manifest, outputs=outs, sha256=digest,
                        output_sha256=same).save(model_dir / "manifest.json")
    return shape
