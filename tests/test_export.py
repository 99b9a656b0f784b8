"""ONNX export: BN folding, one file for every base size, parity torch <-> onnxruntime,
malformed index inputs rejected before onnxruntime. The checkpoint -> model.onnx +
manifest.json round trip through ``subdivnet export`` is in test_train.py."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from model_export.export import (
    OPSET,
    export_onnx,
    fold_batchnorm,
    make_session,
    parity_check,
    run_onnx,
    tensor_specs,
)
from model_export.networks import DeepLabV3Plus, VGGClassifier
from model_export.synthetic import synthetic_inputs
from remesh.errors import IndexRangeError, ModelInputError

#: torch.onnx's export (about 5-10 s a model on 2 cores): run with ``pytest -m export``
#: (``.ci/run`` does), out of the default suite
pytestmark = pytest.mark.export


def _trained_bn(net: torch.nn.Module) -> torch.nn.Module:
    """Give BatchNorm non-trivial running statistics (a few training-mode passes)."""
    net.train()
    with torch.no_grad():
        for s in range(3):
            ex = synthetic_inputs([20, 12], net.depth, net.input_names, seed=s)
            net(*[torch.from_numpy(ex[n]) for n in net.input_names])
    return net.eval()


@pytest.fixture(scope="module")
def vgg(tmp_path_factory):
    torch.manual_seed(0)
    net = _trained_bn(VGGClassifier(5, depth=2, channels=(8, 16, 16), hidden=16))
    path = export_onnx(net, tmp_path_factory.mktemp("vgg") / "model.onnx")
    return net, path


@pytest.fixture(scope="module")
def deeplab(tmp_path_factory):
    torch.manual_seed(1)
    net = DeepLabV3Plus(
        4, depth=3, widths=(8, 16, 16), blocks=(1, 1, 1, 1), aspp_channels=8, low_channels=8
    )
    net = _trained_bn(net)
    path = export_onnx(net, tmp_path_factory.mktemp("deeplab") / "model.onnx")
    return net, path


def _torch(net, ex):
    with torch.no_grad():
        return net(*[torch.from_numpy(ex[n]) for n in net.input_names]).numpy()


@pytest.mark.parametrize("arch", ["vgg", "deeplab"])
def test_fold_batchnorm_keeps_outputs(arch, vgg, deeplab) -> None:
    net = (vgg if arch == "vgg" else deeplab)[0]
    folded = fold_batchnorm(net)
    assert not any("MaskedBatchNorm" in type(m).__name__ for m in folded.modules())
    ex = synthetic_inputs([20, 12], net.depth, net.input_names, seed=9)
    np.testing.assert_allclose(_torch(folded, ex), _torch(net, ex), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("arch", ["vgg", "deeplab"])
def test_single_file_dynamic_axes_opset(arch, vgg, deeplab) -> None:
    net, path = vgg if arch == "vgg" else deeplab
    assert sorted(p.name for p in Path(path).parent.iterdir()) == ["model.onnx"]
    model = onnx.load(str(path))
    assert any(o.domain in ("", "ai.onnx") and o.version == OPSET for o in model.opset_import)
    assert [i.name for i in model.graph.input] == net.input_names
    for i in model.graph.input:
        dims = i.type.tensor_type.shape.dim
        assert dims[0].dim_param  # batch is symbolic
        face_axis = 2 if i.name == "feats" else 1
        assert dims[face_axis].dim_param, (i.name, dims)  # face axis is symbolic
    assert not any(n.op_type == "GatherND" for n in model.graph.node)


@pytest.mark.parametrize("arch", ["vgg", "deeplab"])
def test_exported_file_does_not_depend_on_where_the_checkout_lies(arch, vgg, deeplab) -> None:
    """torch.onnx.export writes stack traces with this checkout's file paths into every node;
    they are dropped, so a checkpoint exports to the same bytes in CI's checkout as here."""
    path = (vgg if arch == "vgg" else deeplab)[1]
    root = str(Path(__file__).resolve().parents[1]).encode()
    assert root not in Path(path).read_bytes()
    model = onnx.load(str(path))
    assert not any(len(n.metadata_props) or n.doc_string for n in model.graph.node)
    assert model.graph.node  # the graph itself is kept


@pytest.mark.parametrize("arch", ["vgg", "deeplab"])
def test_parity_three_sizes_one_file(arch, vgg, deeplab) -> None:
    """One ONNX file; meshes of base 12, 20, 48 (3 mesh sizes) and a mixed padded batch."""
    net, path = vgg if arch == "vgg" else deeplab
    sess = make_session(path)
    res = parity_check(net, sess, base_sets=([12], [20], [48], [12, 20]), atol=1e-4)
    assert res["max_abs_diff"] <= 1e-4 and res["argmax_agreement"] == 1.0


@pytest.mark.parametrize("bad", ["negative", "too_big", "dtype"])
def test_malformed_index_rejected_before_onnxruntime(vgg, bad) -> None:
    net, path = vgg
    sess = make_session(path)
    ex = synthetic_inputs([20], net.depth, net.input_names)
    if bad == "negative":
        ex["nbr1"][0, 5, 1] = -1  # ONNX Gather would silently wrap this
    elif bad == "too_big":
        ex["nbr2"][0, 0, 0] = ex["nbr2"].shape[1]
    else:
        ex["nbr0"] = ex["nbr0"].astype(np.int32)
    with pytest.raises(ModelInputError if bad == "dtype" else IndexRangeError):
        run_onnx(sess, ex)


def test_tensor_specs_symbolic(deeplab) -> None:
    net, _ = deeplab
    ins, outs = tensor_specs(net, 4)
    by = {t.name: t for t in ins}
    assert by["feats"].shape == ["B", 13, "F_3"] and by["feats"].dtype == "float32"
    assert by["ring3"].shape == ["B", "F_3", 9] and by["ring3"].dtype == "int64"
    assert by["dil18_0"].shape == ["B", "F_0", 3]
    assert outs[0].name == "logits" and outs[0].shape == ["B", 4, "F_3"]


@pytest.mark.parametrize("arch", ["vgg", "deeplab"])
def test_features_output_is_the_input_of_the_last_linear(arch, vgg, deeplab, tmp_path) -> None:
    """The added ``features`` output is what the network's final linear layer reads (checked
    against torch by a forward hook), the first output is unchanged, adding it twice is a
    no-op."""
    import shutil

    from model_export.features_output import FEATURES, add_features_output

    net, path = vgg if arch == "vgg" else deeplab
    task = "classify" if arch == "vgg" else "segment"
    copy = tmp_path / "model.onnx"
    shutil.copy(path, copy)
    shape = add_features_output(copy, task)
    assert add_features_output(copy, task) == shape  # already there: unchanged
    linears = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
    seen: list[torch.Tensor] = []
    hook = linears[-1].register_forward_hook(lambda m, i, o: seen.append(i[0].detach()))
    ex = synthetic_inputs([20, 12], net.depth, net.input_names, seed=3)
    ref = _torch(net, ex)
    hook.remove()
    sess = make_session(copy)
    out, feats = sess.run([net.output_name, FEATURES], {n: ex[n] for n in net.input_names})
    np.testing.assert_allclose(out, ref, atol=1e-4)
    np.testing.assert_allclose(feats.reshape(-1), seen[-1].numpy().reshape(-1), atol=1e-4)
    assert shape[0] == "B" and feats.shape[0] == 2 and shape[-1] == feats.shape[-1]
    if task == "segment":
        assert shape[1].startswith("F_") and feats.shape[1] == 20 * 4 ** int(shape[1][2:])


def test_adding_features_to_an_embedder_keeps_its_galleries_valid(service_models_dir,
                                                                   tmp_path) -> None:
    """``subdivnet add-features`` on an embedder changes its file but not its embedding (checked
    by running both graphs): the manifest keeps the old file's sha256 as ``output_sha256``, so
    ``output_version``, which names the galleries it filled, stays the same."""
    import shutil

    from model_export.features_output import expose_features
    from remesh.manifest import Manifest
    from service.gallery.base import GalleryInfo, check_model
    from service.registry import ModelRegistry

    d = tmp_path / "tiny_embed"
    shutil.copytree(service_models_dir / "tiny_embed", d)
    before = Manifest.load(d / "manifest.json")
    assert expose_features(d) == ["B", 13]
    after = Manifest.load(d / "manifest.json")
    assert after.sha256 != before.sha256 and after.output_sha256 == before.sha256
    assert after.output_version == before.output_version
    assert [o.name for o in after.outputs] == ["embedding", "features"]
    entry = ModelRegistry.load(tmp_path).entries["tiny_embed"]  # the new file validates
    old = GalleryInfo("g", 8, "tiny_embed", model_version=before.output_version)
    check_model(old, entry.name, entry.manifest.output_version)  # a gallery it filled: fine
    expose_features(d)  # again: nothing changes
    assert Manifest.load(d / "manifest.json") == after


@pytest.fixture(scope="module")
def ensemble(tmp_path_factory):
    from model_export.ensemble import Ensemble

    members = []
    for seed in range(3):
        torch.manual_seed(10 + seed)
        members.append(_trained_bn(VGGClassifier(5, depth=2, channels=(8, 16, 16), hidden=16)))
    net = Ensemble(members).eval()
    return net, export_onnx(net, tmp_path_factory.mktemp("ensemble") / "model.onnx")


def test_ensemble_answers_the_mean_of_its_members_probabilities(ensemble) -> None:
    """softmax(output) is the mean of the members' softmaxes (golden: computed member by member),
    the features are their hidden layers side by side, and onnxruntime gives both."""
    from scipy.special import softmax

    from model_export.features_output import FEATURES

    net, path = ensemble
    ex = synthetic_inputs([20, 12], net.depth, net.input_names, seed=4)
    mean = np.mean([softmax(_torch(m, ex), axis=1) for m in net.members], axis=0)
    np.testing.assert_allclose(softmax(_torch(net, ex), axis=1), mean, atol=1e-6)
    np.testing.assert_allclose(np.exp(_torch(net, ex)).sum(1), 1.0, atol=1e-5)  # log-probs
    seen: list[torch.Tensor] = []
    hooks = [m.head.register_forward_hook(lambda mod, i, o: seen.append(i[0].detach()))
             for m in net.members]
    args = [torch.from_numpy(ex[n]) for n in net.input_names]
    with torch.no_grad():
        logits, feats = net.forward_with_features(*args)
    for h in hooks:
        h.remove()
    np.testing.assert_allclose(feats.numpy(), torch.cat(seen, 1).numpy(), atol=1e-6)
    assert feats.shape == (2, 3 * 16)
    sess = make_session(path)
    assert [o.name for o in sess.get_outputs()] == ["logits", FEATURES]
    out, got = sess.run(None, {n: ex[n] for n in net.input_names})
    np.testing.assert_allclose(out, logits.numpy(), atol=1e-4)
    np.testing.assert_allclose(got, feats.numpy(), atol=1e-4)
    parity = parity_check(net, sess, base_sets=([12], [48], [12, 20]))
    assert parity["argmax_agreement"] == 1.0


def test_ensemble_refuses_members_that_read_or_answer_differently() -> None:
    from model_export.ensemble import Ensemble
    from model_export.networks import Embedder

    a = VGGClassifier(5, depth=2, channels=(8, 16, 16), hidden=16)
    with pytest.raises(ValueError, match="at least 2"):
        Ensemble([a])
    with pytest.raises(ValueError, match="other inputs"):
        Ensemble([a, VGGClassifier(5, depth=3, channels=(8, 8, 16, 16), hidden=16)])
    with pytest.raises(ValueError, match="classes"):
        Ensemble([a, VGGClassifier(4, depth=2, channels=(8, 16, 16), hidden=16)])
    with pytest.raises(ValueError, match="'vgg'"):
        Ensemble([a, Embedder(8, depth=2, channels=(8, 16, 16), hidden=16)])


def test_posterior_embedding_is_the_mean_probability_at_unit_length(ensemble, tmp_path) -> None:
    from scipy.special import softmax

    from model_export.ensemble import Ensemble

    members = list(ensemble[0].members)
    for ms in (members, members[:1]):  # one classifier is enough for an embedding
        net = Ensemble(ms, task="embed").eval()
        assert net.output_name == "embedding" and net.embedding_dim == 5
        ex = synthetic_inputs([20, 12], net.depth, net.input_names, seed=6)
        mean = np.mean([softmax(_torch(m, ex), axis=1) for m in ms], axis=0)
        want = mean / np.linalg.norm(mean, axis=1, keepdims=True)
        np.testing.assert_allclose(_torch(net, ex), want, atol=1e-6)
    path = export_onnx(net, tmp_path / "model.onnx")
    sess = make_session(path)
    assert [o.name for o in sess.get_outputs()] == ["embedding", "features"]
    parity_check(net, sess, base_sets=([12], [12, 20]))
    with pytest.raises(ValueError, match="classifies or embeds"):
        Ensemble(members, task="segment")
