"""ONNX export of a trained network: ``model.onnx`` (one file, weights inside) + ``manifest.json``.

Facts this relies on (DESIGN.md "Export facts", torch 2.13 / onnxruntime 1.32): the dynamo
exporter (opset 20) with ``dynamic_shapes`` naming each face axis as a multiple of ``F_0``
(``F_d = 4**d * F_0``) gives one file for every base size; ``external_data=False`` keeps the
weights inside; BatchNorm is folded here (:func:`fold_batchnorm`) because neither the exporter
nor onnxruntime folds it after a ``Linear`` on reshaped tensors; negative indices wrap silently in
ONNX ``Gather``, so :func:`run_onnx` validates index ranges before onnxruntime sees them.
"""

from __future__ import annotations

import copy
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from remesh.batching import validate_inputs
from remesh.manifest import Manifest, TensorSpec, parse_index_name, sha256_file

from .ensemble import Ensemble
from .features_output import FEATURES
from .layers import MaskedBatchNorm, MeshConv
from .networks import ConvBNReLU, MeshNetwork, build_network
from .synthetic import synthetic_inputs

__all__ = [
    "OPSET",
    "fold_batchnorm",
    "dynamic_shapes",
    "checkpoint_metrics",
    "tensor_specs",
    "export_onnx",
    "make_session",
    "check_index_inputs",
    "run_onnx",
    "parity_check",
    "load_checkpoint_model",
    "export_checkpoint",
    "export_ensemble",
]

log = logging.getLogger(__name__)

OPSET = 20


class _NoBN(nn.Module):
    """Placeholder for a BatchNorm folded into the preceding linear map."""

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        return x


def _fold_into(linear: nn.Linear, bn: MaskedBatchNorm) -> nn.Linear:
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)  # [C_out]
    bias = linear.bias if linear.bias is not None else torch.zeros_like(bn.running_mean)
    out = nn.Linear(linear.in_features, linear.out_features, bias=True)
    with torch.no_grad():
        out.weight.copy_(linear.weight * scale[:, None])
        out.bias.copy_((bias - bn.running_mean) * scale + bn.bias)
    return out


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """Eval-mode copy of ``model`` with every ``ConvBNReLU``'s BatchNorm folded into its conv's
    ``Linear`` (``W' = W * s``, ``b' = (b - mean) * s + beta``, ``s = gamma / sqrt(var + eps)``)."""
    model = copy.deepcopy(model).eval()
    for m in model.modules():
        if isinstance(m, ConvBNReLU) and isinstance(m.bn, MaskedBatchNorm):
            if isinstance(m.conv, MeshConv):
                m.conv.linear = _fold_into(m.conv.linear, m.bn)
            else:
                assert isinstance(m.conv, nn.Linear)
                m.conv = _fold_into(m.conv, m.bn)
            m.bn = _NoBN()
    return model


def _level(name: str, depth: int) -> int:
    if name == "feats":
        return depth
    if name == "mask":
        return 0
    spec = parse_index_name(name)
    assert spec is not None, name
    return spec.level


def dynamic_shapes(net: MeshNetwork) -> tuple[Any, ...]:
    """``torch.export`` dynamic shapes for ``net(feats, mask, *indices)``: batch ``B`` and one base
    dimension ``F_0``; the face axis of level ``d`` is ``4**d * F_0``."""
    b = torch.export.Dim("B", min=1, max=1024)
    f0 = torch.export.Dim("F_0", min=4, max=1 << 20)

    def face(d: int) -> Any:
        return f0 * 4**d if d else f0

    shapes = []
    for n in net.input_names:
        axis = 2 if n == "feats" else 1
        shapes.append({0: b, axis: face(_level(n, net.depth))})
    return (shapes[0], shapes[1], tuple(shapes[2:]))


def tensor_specs(net: MeshNetwork, n_out: int) -> tuple[list[TensorSpec], list[TensorSpec]]:
    """Manifest input and output specs (symbolic ``B``, ``F_d``)."""
    ins = []
    for n in net.input_names:
        d = _level(n, net.depth)
        if n == "feats":
            ins.append(TensorSpec(n, "float32", ["B", net.in_channels, f"F_{d}"]))
        elif n == "mask":
            ins.append(TensorSpec(n, "float32", ["B", "F_0"]))
        else:
            spec = parse_index_name(n)
            assert spec is not None
            ins.append(TensorSpec(n, "int64", ["B", f"F_{d}", spec.width]))
    shape: list[str | int] = ["B", n_out]
    if net.task == "segment":
        shape.append(f"F_{net.depth}")
    return ins, [TensorSpec(net.output_name, "float32", shape)]


def _example(net: MeshNetwork, base_faces: list[int], seed: int = 0) -> dict[str, np.ndarray]:
    return synthetic_inputs(base_faces, net.depth, net.input_names, net.in_channels, seed)


class _WithFeatures(nn.Module):
    """``Ensemble.forward_with_features`` as ``forward``: what ``torch.onnx.export`` traces."""

    def __init__(self, net: Ensemble) -> None:
        super().__init__()
        self.net = net

    def forward(self, feats: Tensor, mask: Tensor, *indices: Tensor) -> tuple[Tensor, Tensor]:
        return self.net.forward_with_features(feats, mask, *indices)


def export_onnx(net: MeshNetwork, path: str | Path) -> Path:
    """Fold BN, export with dynamic ``B`` / ``F_0`` (opset ``OPSET``, weights inside) and run
    ``onnx.checker``, without the exporter's debug metadata. Returns the path of the written
    file. An :class:`Ensemble` gets its ``features`` output here; every other network gets it
    by a graph edit (``features_output.add_features_output``)."""
    import onnx
    from onnx_ir.passes.common import ClearMetadataAndDocStringPass

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    folded = fold_batchnorm(net)
    names = [net.output_name]
    if isinstance(folded, Ensemble):  # its features are the members' hidden layers side by side
        folded, names = _WithFeatures(folded), [*names, FEATURES]
    ex = _example(net, [20, 12])  # B = 2 and F_0 > 1: nothing specialises to 1
    args = tuple(torch.from_numpy(ex[n]) for n in net.input_names)
    t0 = time.perf_counter()
    program = torch.onnx.export(
        folded,
        args,
        dynamo=True,
        opset_version=OPSET,
        input_names=list(net.input_names),
        output_names=names,
        dynamic_shapes=dynamic_shapes(net),
        optimize=True,
        verbose=False,
    )
    # the nodes' debug metadata holds stack traces with this checkout's file paths: without
    # it the same checkpoint exports to the same bytes wherever the repository lies
    ClearMetadataAndDocStringPass()(program.model)
    program.save(str(path), external_data=False)
    onnx.checker.check_model(onnx.load(str(path)), full_check=True)
    log.info("exported %s to %s in %.1f s", net.architecture, path, time.perf_counter() - t0)
    return path


def make_session(path: str | Path, threads: int = 1) -> Any:
    """The onnxruntime session the service would open (``onnxsession.open_session``: the
    same options), so the parity check runs the model as served."""
    from onnxsession import open_session

    return open_session(path, threads)


def check_index_inputs(inputs: dict[str, np.ndarray]) -> None:
    """Raise :class:`remesh.errors.ModelInputError` when an input has the wrong dtype or shape,
    its subclass :class:`remesh.errors.IndexRangeError` for an index outside ``[0, F_d)`` of its
    level (``remesh.batching.validate_inputs``, the same check the service runs)."""
    validate_inputs(inputs)


def run_onnx(session: Any, inputs: dict[str, np.ndarray]) -> np.ndarray:
    """Validate the index inputs, then run the session on the inputs it declares."""
    names = [i.name for i in session.get_inputs()]
    feed = {n: inputs[n] for n in names}
    check_index_inputs(feed)
    return session.run(None, feed)[0]


def parity_check(
    net: MeshNetwork,
    session: Any,
    base_sets: tuple[list[int], ...] = ([20], [12, 20], [48]),
    atol: float = 1e-4,
) -> dict[str, float]:
    """torch (eval, unfolded) vs onnxruntime on several base-size batches: max abs diff and
    argmax agreement. Raises ``AssertionError`` past ``atol`` times the largest output
    magnitude (at least 1: float32 sums of large logits differ in their last bits) or on a
    different argmax."""
    net = net.eval()
    worst, agree = 0.0, 1.0
    for i, bases in enumerate(base_sets):
        ex = _example(net, list(bases), seed=100 + i)
        with torch.no_grad():
            ref = net(*[torch.from_numpy(ex[n]) for n in net.input_names]).numpy()
        out = run_onnx(session, ex)
        diff = float(np.abs(out - ref).max())
        worst = max(worst, diff)
        same = float((out.argmax(1) == ref.argmax(1)).mean())
        agree = min(agree, same)
        if diff > atol * max(1.0, float(np.abs(ref).max())) or same < 1.0:
            raise AssertionError(f"parity failed on bases {bases}: max diff {diff}, argmax {same}")
    return {"max_abs_diff": worst, "argmax_agreement": agree}


def load_checkpoint_model(path: str | Path) -> tuple[MeshNetwork, dict[str, Any]]:
    """Rebuild the network from a checkpoint alone (architecture + kwargs + weights)."""
    ckpt = torch.load(str(path), map_location="cpu", weights_only=False)
    net = build_network(ckpt["architecture"], **ckpt["model_kwargs"])
    net.load_state_dict(ckpt["state_dict"])
    return net.eval(), ckpt


def checkpoint_metrics(ckpt: dict[str, Any]) -> dict[str, Any]:
    """The training-time figures of the epoch whose weights ``ckpt`` holds: its own row of the
    history (a ``last.pt`` also carries the best epoch's ``metrics``, which are not its own)."""
    epoch = ckpt.get("epoch")
    for row in ckpt.get("history") or []:
        if epoch is not None and row.get("epoch") == epoch + 1:
            return {k: v for k, v in row.items() if k != "seconds"}
    return dict(ckpt.get("metrics") or {})


def export_checkpoint(
    checkpoint: str | Path, out_dir: str | Path, name: str | None = None, rotations: int = 1,
    label_names: list[str] | None = None,
) -> Manifest:
    """``subdivnet export``: ``OUT/model.onnx`` + ``OUT/manifest.json`` from a checkpoint.

    ``rotations > 1`` (test-time voting over cube rotations, see ``Manifest.rotations``) is only
    meaningful for a model trained with ``--rotate``, and is refused otherwise.
    ``label_names`` replace the checkpoint's names (as many, in output order)."""
    net, ckpt = load_checkpoint_model(checkpoint)
    if label_names is not None:
        if len(label_names) != len(ckpt["labels"]):
            raise ValueError(f"{len(label_names)} label names for the checkpoint's "
                             f"{len(ckpt['labels'])} outputs")
        ckpt = {**ckpt, "labels": list(label_names)}
    return _export(net, ckpt, out_dir, name, rotations, checkpoint_metrics(ckpt))


def export_ensemble(
    checkpoints: list[str | Path], out_dir: str | Path, name: str | None = None,
    rotations: int = 1, task: str = "classify",
) -> Manifest:
    """``subdivnet export`` of classifier checkpoints as one :class:`Ensemble` model:
    ``task="classify"`` answers their mean probability (2 checkpoints or more), ``"embed"``
    that probability at unit length as an embedding (``--posterior-embedding``, one or more).

    The members must agree on what they answer and how they read an upload: task ``classify``,
    the label names in their order, the feature version, the depth and the frame. The first
    checkpoint gives the remesh settings and the name; ``metrics`` lists each member's own
    training-time figures under ``members``."""
    if not checkpoints:
        raise ValueError("an ensemble needs at least one checkpoint")
    loaded = [load_checkpoint_model(p) for p in checkpoints]
    first = loaded[0][1]

    def reads(ck: dict[str, Any]) -> tuple[Any, ...]:
        cfg = ck.get("config") or {}
        return (list(ck["labels"]), ck.get("feature_version"), cfg.get("frame", "input"))

    for path, (net, ck) in zip(checkpoints, loaded, strict=True):
        if net.task != "classify":
            raise ValueError(f"{path}: a {net.task} model; an ensemble is of classifiers")
        if reads(ck) != reads(first):
            raise ValueError(f"{path}: other labels, feature version or frame than "
                             f"{checkpoints[0]}")
    net = Ensemble([n for n, _ in loaded], task)
    members = [{"checkpoint": str(p), **checkpoint_metrics(ck)}
               for p, (_, ck) in zip(checkpoints, loaded, strict=True)]
    config = {**(first.get("config") or {}),
              "rotate": all((ck.get("config") or {}).get("rotate") for _, ck in loaded)}
    return _export(net, {**first, "config": config}, out_dir, name, rotations,
                   {"members": members})


def _export(
    net: MeshNetwork, ckpt: dict[str, Any], out_dir: str | Path, name: str | None,
    rotations: int, metrics: dict[str, Any],
) -> Manifest:
    from remesh.config import RemeshConfig, recorded_features
    from remesh.features import FEATURE_VERSION
    from remesh.fold_retry import FOLD_RETRY_GROWTHS

    from .features_output import add_features_output  # every answer's OOD score

    if rotations > 1 and not (ckpt.get("config") or {}).get("rotate"):
        raise ValueError(f"rotations={rotations} needs a model trained with --rotate")
    out = Path(out_dir)
    onnx_path = export_onnx(net, out / "model.onnx")
    parity = parity_check(net, make_session(onnx_path))
    log.info("parity torch vs onnxruntime: %s", parity)
    labels = list(ckpt["labels"])
    n_out = getattr(net, "embedding_dim", 0) if net.task == "embed" else len(labels)
    ins, outs = tensor_specs(net, n_out)
    outs.append(TensorSpec(FEATURES, "float32", add_features_output(onnx_path, net.task)))
    remesh_cfg = dict(ckpt.get("remesh") or {})
    remesh_cfg.update(recorded_features(remesh_cfg))
    base = int(remesh_cfg.get("base_faces", RemeshConfig().base_faces))
    growth = float(remesh_cfg.get("max_base_growth", RemeshConfig().max_base_growth))
    if remesh_cfg["fold_retry"]:  # the retry grows the base: doubled, or up to 16x by input folds
        growth *= FOLD_RETRY_GROWTHS[-1 if remesh_cfg["input_fold_retry"] else 0]
    manifest = Manifest(
        name=name or ckpt.get("name") or f"{net.task}-{net.architecture}",
        task=net.task,
        labels=labels,
        feature_version=int(ckpt.get("feature_version", FEATURE_VERSION)),
        depth=net.depth,
        base_faces=base,
        base_faces_min=4,
        base_faces_max=int(base * growth),
        inputs=ins,
        outputs=outs,
        opset=OPSET,
        sha256=sha256_file(onnx_path),
        label_ids=[int(i) for i in ckpt.get("label_ids", [])],
        label_groups=list(ckpt.get("label_groups", [])),
        remesh=remesh_cfg,
        metrics={**metrics, "parity": parity},
        architecture=net.architecture,
        embedding_dim=int(getattr(net, "embedding_dim", 0) or 0),
        rotations=int(rotations),
        frame=str((ckpt.get("config") or {}).get("frame", "input")),
    )
    manifest.save(out / "manifest.json")
    return manifest
