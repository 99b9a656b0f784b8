"""The paper's networks: declared inputs, output shapes, gradients, padding invariance."""

from __future__ import annotations

import pytest
import torch

from model_export.losses import supcon_loss, triplet_loss
from model_export.networks import (
    DeepLabV3Plus,
    Embedder,
    UNet,
    VGGClassifier,
    build_network,
    sort_input_names,
)
from model_export.synthetic import synthetic_inputs
from remesh.manifest import parse_index_name


def _small(arch: str) -> torch.nn.Module:
    torch.manual_seed(0)
    if arch == "vgg":
        return VGGClassifier(5, depth=2, channels=(8, 8, 16), hidden=16)
    if arch == "unet":
        return UNet(4, depth=2, channels=(8, 16, 16))
    if arch == "deeplabv3plus":
        return DeepLabV3Plus(
            4, depth=3, widths=(8, 16, 16), blocks=(1, 1, 1, 1), aspp_channels=8, low_channels=8
        )
    return Embedder(embedding_dim=6, depth=2, channels=(8, 8, 16), hidden=16)


def _args(net, bases, seed=0, pad_to=None):
    ex = synthetic_inputs(bases, net.depth, net.input_names, seed=seed, pad_to=pad_to)
    return [torch.from_numpy(ex[n]) for n in net.input_names]


ARCHS = ["vgg", "unet", "deeplabv3plus", "vgg-embed"]


def test_required_inputs_names() -> None:
    assert VGGClassifier.required_inputs(4) == [
        "feats",
        "mask",
        "nbr0",
        "nbr1",
        "nbr2",
        "nbr3",
        "nbr4",
    ]
    assert DeepLabV3Plus.required_inputs(3) == [
        "feats", "mask", "nbr0", "dil6_0", "dil12_0", "dil18_0", "nbr1", "nbr2", "ring3",
    ]  # fmt: skip
    assert UNet.required_inputs(3, n_levels=2) == ["feats", "mask", "nbr2", "nbr3"]
    for arch in ARCHS:
        names = build_network(arch, **({} if arch == "vgg-embed" else {"n_classes": 3})).input_names
        assert names[:2] == ["feats", "mask"]
        assert all(parse_index_name(n) is not None for n in names[2:])
        assert sort_input_names(set(names)) == names


@pytest.mark.parametrize("arch", ARCHS)
def test_forward_shapes_and_backward(arch) -> None:
    net = _small(arch).train()
    args = _args(net, [20, 12])
    out = net(*args)
    f_d = 20 * 4**net.depth
    expected = {
        "vgg": (2, 5),
        "unet": (2, 4, f_d),
        "deeplabv3plus": (2, 4, f_d),
        "vgg-embed": (2, 6),
    }
    assert tuple(out.shape) == expected[arch]
    out.square().sum().backward()
    grads = [p.grad for p in net.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0
    if arch == "vgg-embed":
        torch.testing.assert_close(out.norm(dim=1), torch.ones(2))


@pytest.mark.parametrize("arch", ARCHS)
@pytest.mark.parametrize("mode", ["train", "eval"])
def test_padding_does_not_change_real_outputs(arch, mode) -> None:
    """A mesh alone and the same mesh padded to a larger base give the same outputs on its real
    faces, in eval mode and in training mode (masked BN statistics)."""
    net = _small(arch)
    net.train(mode == "train")
    for m in net.modules():
        if isinstance(m, torch.nn.Dropout):
            m.p = 0.0
    alone = _args(net, [12], seed=3)
    padded = _args(net, [12], seed=3, pad_to=20)
    a, p = net(*alone), net(*padded)
    if net.task == "segment":
        real = padded[1][0].repeat(4**net.depth).bool()
        p = p[:, :, real]
    torch.testing.assert_close(p, a, rtol=1e-4, atol=1e-5)


def test_deeplab_needs_three_levels() -> None:
    with pytest.raises(ValueError):
        DeepLabV3Plus(3, depth=2)


def test_wrong_number_of_inputs() -> None:
    net = _small("vgg")
    args = _args(net, [12])
    with pytest.raises(ValueError):
        net(*args[:-1])


def test_metric_losses() -> None:
    torch.manual_seed(0)
    labels = torch.tensor([0, 0, 1, 1])
    good = torch.nn.functional.normalize(
        torch.tensor([[1.0, 0], [1, 0.1], [0, 1], [0.1, 1]]), dim=1
    )
    bad = good[[0, 2, 1, 3]]
    assert supcon_loss(good, labels) < supcon_loss(bad, labels)
    assert triplet_loss(good, labels) < triplet_loss(bad, labels)
    assert triplet_loss(good, labels).item() == 0.0
    e = torch.nn.functional.normalize(torch.randn(6, 4), dim=1).requires_grad_(True)
    supcon_loss(e, torch.tensor([0, 0, 1, 1, 2, 2])).backward()
    assert torch.isfinite(e.grad).all()
