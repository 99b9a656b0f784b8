"""The paper's networks (Sec. 3.7, App. A) on the named ONNX inputs of ``remesh/manifest.py``.

Every network is called as ``net(feats, mask, *indices)`` with ``feats: [B, 13, F_D]``,
``mask: [B, F_0]`` and the index tensors in the order of ``net.input_names[2:]``
(= ``required_inputs(depth)[2:]``, sorted by level, then ``nbr``, ``ring``, ``dil`` by
dilation). Outputs: classifier ``logits [B, K]``; segmenters ``logits [B, K, F_D]``;
embedder ``embedding [B, E]`` (unit L2 norm). Internally features are ``[B, F_d, C]``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from remesh.manifest import IndexSpec, index_name, parse_index_name

from .layers import (
    BilinearUpsample,
    MaskedBatchNorm,
    MeshConv,
    MeshPool,
    MeshUnpool,
    level_mask,
    masked_global_pool,
    spread_to_faces,
)

__all__ = [
    "ConvBNReLU",
    "BasicBlock",
    "MeshNetwork",
    "VGGClassifier",
    "UNet",
    "DeepLabV3Plus",
    "Embedder",
    "ARCHITECTURES",
    "build_network",
    "sort_input_names",
]


def sort_input_names(names: set[str]) -> list[str]:
    """``feats``, ``mask``, then index names by level, kind (nbr, ring, dil) and dilation."""
    kinds = {"nbr": 0, "ring": 1, "dil": 2}

    def key(n: str) -> tuple[int, int, int]:
        s = parse_index_name(n)
        assert s is not None, n
        return (s.level, kinds[s.kind], s.dilation)

    return ["feats", "mask", *sorted(names - {"feats", "mask"}, key=key)]


class ConvBNReLU(nn.Module):
    """``MeshConv`` (or a per-face ``Linear`` when ``kernel_size == 1``) + masked BN + ReLU.

    forward: ``x: [B, F, C_in]``, ``idx`` (unused for ``kernel_size == 1``), ``mask`` at the
    output level ``[B, F_out]`` -> ``[B, F_out, C_out]``.
    """

    def __init__(self, c_in: int, c_out: int, kernel_size: int = 3, dilation: int = 1,
                 stride: int = 1, relu: bool = True) -> None:
        super().__init__()
        self.kernel_size = kernel_size
        if kernel_size == 1:
            if stride != 1:
                raise ValueError("a 1x1 ConvBNReLU has no stride")
            self.conv: nn.Module = nn.Linear(c_in, c_out, bias=False)
        else:
            self.conv = MeshConv(c_in, c_out, kernel_size, dilation, stride, bias=False)
        self.bn = MaskedBatchNorm(c_out)
        self.relu = relu

    def forward(self, x: Tensor, idx: Tensor | None, mask: Tensor | None) -> Tensor:
        if self.kernel_size == 1:
            lead = x.shape[:-1]
            y = self.conv(x.reshape(-1, x.shape[-1])).view(*lead, -1)  # 2-D: one Gemm
        else:
            y = self.conv(x, idx)
        y = self.bn(y, mask)
        return F.relu(y) if self.relu else y


class BasicBlock(nn.Module):
    """ResNet BasicBlock with mesh convs: conv3(stride)-BN-ReLU-conv3-BN + shortcut, ReLU.

    ``stride=2`` maps level d to d-1 (first conv evaluated at central children, shortcut =
    central children through a per-face ``Linear`` + BN). forward: ``x [B, F_d, C_in]``,
    ``nbr_in`` (level of ``x``), ``nbr_out`` (output level), ``mask_out`` -> ``[B, F_out, C_out]``.
    """

    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__()
        self.stride = stride
        self.a = ConvBNReLU(c_in, c_out, 3, stride=stride)
        self.b = ConvBNReLU(c_out, c_out, 3, relu=False)
        self.short = (
            ConvBNReLU(c_in, c_out, 1, relu=False) if stride != 1 or c_in != c_out else None
        )

    def forward(
        self, x: Tensor, nbr_in: Tensor, nbr_out: Tensor, mask_out: Tensor | None
    ) -> Tensor:
        y = self.b(self.a(x, nbr_in, mask_out), nbr_out, mask_out)
        s = x
        if self.stride == 2:
            s = x[:, 3 * (x.shape[1] // 4) :, :]  # central children = coarse faces
        if self.short is not None:
            s = self.short(s, None, mask_out)
        return F.relu(y + s)


class MeshNetwork(nn.Module):
    """Base: named inputs, per-level masks. Subclasses implement ``_forward(inp, masks)``."""

    task: str = ""
    architecture: str = ""

    def __init__(self, depth: int, in_channels: int = 13) -> None:
        super().__init__()
        self.depth, self.in_channels = depth, in_channels
        self.input_names = self.required_inputs(depth)

    @classmethod
    def required_inputs(cls, depth: int) -> list[str]:
        """ONNX input names this network reads at subdivision depth ``depth``."""
        raise NotImplementedError

    @property
    def output_name(self) -> str:
        return "embedding" if self.task == "embed" else "logits"

    def forward(self, feats: Tensor, mask: Tensor, *indices: Tensor) -> Tensor:
        return self._forward(*self._prepare(feats, mask, indices))

    def _prepare(self, feats: Tensor, mask: Tensor, indices: tuple[Tensor, ...]
                 ) -> tuple[Tensor, dict[str, Tensor], list[Tensor]]:
        """``x [B, F_D, C]``, the index tensors by name and the per-level masks."""
        names = self.input_names[2:]
        if len(indices) != len(names):
            raise ValueError(f"expected {len(names)} index tensors {names}, got {len(indices)}")
        inp = dict(zip(names, indices, strict=True))
        masks = [level_mask(mask.to(feats.dtype), d) for d in range(self.depth + 1)]
        return feats.transpose(1, 2), inp, masks

    def _forward(self, x: Tensor, inp: dict[str, Tensor], masks: list[Tensor]) -> Tensor:
        raise NotImplementedError


def _nbr_names(levels: range) -> set[str]:
    return {index_name(IndexSpec("nbr", d)) for d in levels}


class _VGGTrunk(nn.Module):
    """Two ConvBNReLU per level from D down to 0, max pooling between levels -> ``[B, C]``."""

    def __init__(self, depth: int, in_channels: int, channels: tuple[int, ...]) -> None:
        super().__init__()
        if len(channels) != depth + 1:
            raise ValueError(f"need {depth + 1} channel widths (levels D..0), got {channels}")
        blocks = []
        c = in_channels
        for w in channels:
            blocks.append(nn.ModuleList([ConvBNReLU(c, w), ConvBNReLU(w, w)]))
            c = w
        self.blocks = nn.ModuleList(blocks)
        self.pool = MeshPool("max")
        self.depth, self.out_channels = depth, c

    def forward(self, x: Tensor, inp: dict[str, Tensor], masks: list[Tensor]) -> Tensor:
        for i, (c1, c2) in enumerate(self.blocks):
            d = self.depth - i
            nbr = inp[f"nbr{d}"]
            x = c2(c1(x, nbr, masks[d]), nbr, masks[d])
            if d > 0:
                x = self.pool(x)
        return masked_global_pool(x, masks[0], "mean")


class VGGClassifier(MeshNetwork):
    """VGG-like classifier (App. A): 2 x (conv-BN-ReLU) per level, max-pool, global pool, MLP."""

    task, architecture = "classify", "vgg"

    def __init__(
        self,
        n_classes: int,
        depth: int = 4,
        channels: tuple[int, ...] | None = None,
        hidden: int = 256,
        dropout: float = 0.5,
        in_channels: int = 13,
    ) -> None:
        super().__init__(depth, in_channels)
        channels = channels or tuple(min(32 * 2**i, 128) for i in range(depth + 1))
        self.trunk = _VGGTrunk(depth, in_channels, channels)
        self.fc = ConvBNReLU(self.trunk.out_channels, hidden, kernel_size=1)
        self.drop = nn.Dropout(dropout)
        self.head = nn.Linear(hidden, n_classes)

    @classmethod
    def required_inputs(cls, depth: int) -> list[str]:
        return sort_input_names(_nbr_names(range(depth + 1)))

    def hidden(self, x: Tensor, inp: dict[str, Tensor], masks: list[Tensor]) -> Tensor:
        """The MLP's hidden layer after its ReLU, ``[B, hidden]``: the input of ``head``."""
        return self.fc(self.trunk(x, inp, masks), None, None)

    def _forward(self, x: Tensor, inp: dict[str, Tensor], masks: list[Tensor]) -> Tensor:
        return self.head(self.drop(self.hidden(x, inp, masks)))


class Embedder(MeshNetwork):
    """Retrieval descriptor: the VGG trunk, a projection MLP, L2 normalisation -> ``[B, E]``."""

    task, architecture = "embed", "vgg-embed"

    def __init__(
        self,
        embedding_dim: int = 128,
        depth: int = 4,
        channels: tuple[int, ...] | None = None,
        hidden: int = 256,
        in_channels: int = 13,
    ) -> None:
        super().__init__(depth, in_channels)
        channels = channels or tuple(min(32 * 2**i, 128) for i in range(depth + 1))
        self.trunk = _VGGTrunk(depth, in_channels, channels)
        self.fc = ConvBNReLU(self.trunk.out_channels, hidden, kernel_size=1)
        self.head = nn.Linear(hidden, embedding_dim)
        self.embedding_dim = embedding_dim

    @classmethod
    def required_inputs(cls, depth: int) -> list[str]:
        return sort_input_names(_nbr_names(range(depth + 1)))

    def _forward(self, x: Tensor, inp: dict[str, Tensor], masks: list[Tensor]) -> Tensor:
        e = self.head(self.fc(self.trunk(x, inp, masks), None, None))
        return e / e.norm(dim=1, keepdim=True).clamp(min=1e-12)


class UNet(MeshNetwork):
    """U-Net: encoder 2 x conv per level + max-pool down to level ``depth - n_down``, decoder
    nearest/bilinear upsampling + skip concat + 2 x conv, per-face ``Linear`` head at level D."""

    task, architecture = "segment", "unet"

    def __init__(self, n_classes: int, depth: int = 3, channels: tuple[int, ...] | None = None,
                 upsample: str = "bilinear", in_channels: int = 13) -> None:
        super().__init__(depth, in_channels)
        channels = channels or (32, 64, 128, 256)[: min(depth + 1, 4)]
        if len(channels) > depth + 1:
            raise ValueError(f"at most {depth + 1} levels at depth {depth}, got {channels}")
        if upsample not in ("nearest", "bilinear"):
            raise ValueError(f"upsample must be nearest or bilinear, got {upsample!r}")
        self.channels, self.upsample = channels, upsample
        self.input_names = self.required_inputs(depth, len(channels))
        c, enc = in_channels, []
        for w in channels:
            enc.append(nn.ModuleList([ConvBNReLU(c, w), ConvBNReLU(w, w)]))
            c = w
        self.enc = nn.ModuleList(enc)
        dec = []
        for w_skip in reversed(channels[:-1]):
            dec.append(nn.ModuleList([ConvBNReLU(c + w_skip, w_skip), ConvBNReLU(w_skip, w_skip)]))
            c = w_skip
        self.dec = nn.ModuleList(dec)
        self.pool, self.near, self.bil = MeshPool("max"), MeshUnpool(), BilinearUpsample()
        self.head = nn.Linear(c, n_classes)

    @classmethod
    def required_inputs(cls, depth: int, n_levels: int = 4) -> list[str]:
        return sort_input_names(_nbr_names(range(max(depth - n_levels + 1, 0), depth + 1)))

    def _forward(self, x: Tensor, inp: dict[str, Tensor], masks: list[Tensor]) -> Tensor:
        skips = []
        for i, (c1, c2) in enumerate(self.enc):
            d = self.depth - i
            x = c2(c1(x, inp[f"nbr{d}"], masks[d]), inp[f"nbr{d}"], masks[d])
            if i < len(self.enc) - 1:
                skips.append(x)
                x = self.pool(x)
        d = self.depth - len(self.enc) + 1
        for c1, c2 in self.dec:
            x = self.bil(x, inp[f"nbr{d}"]) if self.upsample == "bilinear" else self.near(x)
            d += 1
            x = torch.cat([x, skips.pop()], dim=-1)
            x = c2(c1(x, inp[f"nbr{d}"], masks[d]), inp[f"nbr{d}"], masks[d])
        return self.head(x).transpose(1, 2)  # [B, K, F_D]


class DeepLabV3Plus(MeshNetwork):
    """DeepLabv3+ (App. A): kernel-5 stride-2 stem, BasicBlock stages with two more stride-2
    downsamplings (three in all), ASPP (dilations 1, 6, 12, 18 + masked global pooling) at level
    D-3, decoder with low-level features at level D-1, bilinear upsampling of the logits to D."""

    task, architecture = "segment", "deeplabv3plus"
    dilations = (6, 12, 18)

    def __init__(
        self,
        n_classes: int,
        depth: int = 3,
        widths: tuple[int, int, int] = (64, 128, 256),
        blocks: tuple[int, int, int, int] = (2, 2, 2, 2),
        aspp_channels: int = 128,
        low_channels: int = 48,
        dropout: float = 0.1,
        in_channels: int = 13,
    ) -> None:
        super().__init__(depth, in_channels)
        w1, w2, w3 = widths
        self.stem = ConvBNReLU(in_channels, w1, kernel_size=5, stride=2)
        self.layer1 = nn.ModuleList([BasicBlock(w1, w1) for _ in range(blocks[0])])
        self.layer2 = nn.ModuleList(
            [BasicBlock(w1, w2, 2)] + [BasicBlock(w2, w2) for _ in range(blocks[1] - 1)]
        )
        self.layer3 = nn.ModuleList(
            [BasicBlock(w2, w3, 2)] + [BasicBlock(w3, w3) for _ in range(blocks[2] - 1)]
        )
        self.layer4 = nn.ModuleList([BasicBlock(w3, w3) for _ in range(blocks[3])])
        a = aspp_channels
        self.aspp = nn.ModuleList(
            [ConvBNReLU(w3, a, 3)] + [ConvBNReLU(w3, a, 3, dilation=r) for r in self.dilations]
        )
        self.aspp_pool = ConvBNReLU(w3, a, kernel_size=1)
        self.aspp_proj = ConvBNReLU(5 * a, a, kernel_size=1)
        self.drop = nn.Dropout(dropout)
        self.low = ConvBNReLU(w1, low_channels, kernel_size=1)
        self.dec1 = ConvBNReLU(a + low_channels, a, 3)
        self.dec2 = ConvBNReLU(a, a, 3)
        self.head = nn.Linear(a, n_classes)
        self.bil = BilinearUpsample()

    @classmethod
    def required_inputs(cls, depth: int) -> list[str]:
        if depth < 3:
            raise ValueError(f"DeepLabv3+ downsamples 3 times: depth >= 3, got {depth}")
        d3 = depth - 3
        names = {f"ring{depth}"} | _nbr_names(range(d3, depth))
        names |= {index_name(IndexSpec("dil", d3, r)) for r in cls.dilations}
        return sort_input_names(names)

    @staticmethod
    def _stage(
        blocks: nn.ModuleList, x: Tensor, nbr_in: Tensor, nbr_out: Tensor, m: Tensor
    ) -> Tensor:
        for i, blk in enumerate(blocks):
            x = blk(x, nbr_in if i == 0 else nbr_out, nbr_out, m)
        return x

    def _forward(self, x: Tensor, inp: dict[str, Tensor], masks: list[Tensor]) -> Tensor:
        d = self.depth
        n1, n2, n3 = inp[f"nbr{d - 1}"], inp[f"nbr{d - 2}"], inp[f"nbr{d - 3}"]
        x = self.stem(x, inp[f"ring{d}"], masks[d - 1])  # level D-1
        low = self._stage(self.layer1, x, n1, n1, masks[d - 1])
        x = self._stage(self.layer2, low, n1, n2, masks[d - 2])  # level D-2
        x = self._stage(self.layer3, x, n2, n3, masks[d - 3])  # level D-3
        x = self._stage(self.layer4, x, n3, n3, masks[d - 3])
        m3 = masks[d - 3]
        branches = [self.aspp[0](x, n3, m3)]
        for conv, r in zip(self.aspp[1:], self.dilations, strict=True):
            branches.append(conv(x, inp[f"dil{r}_{d - 3}"], m3))
        g = self.aspp_pool(masked_global_pool(x, m3, "mean"), None, None)  # [B, A]
        branches.append(spread_to_faces(g, m3, x))
        y = self.drop(self.aspp_proj(torch.cat(branches, dim=-1), None, m3))
        y = self.bil(self.bil(y, n3), n2)  # level D-1
        y = torch.cat([y, self.low(low, None, masks[d - 1])], dim=-1)
        y = self.dec2(self.dec1(y, n1, masks[d - 1]), n1, masks[d - 1])
        logits = self.bil(self.head(y), n1)  # [B, F_D, K]
        return logits.transpose(1, 2)


ARCHITECTURES: dict[str, type[MeshNetwork]] = {
    "vgg": VGGClassifier,
    "unet": UNet,
    "deeplabv3plus": DeepLabV3Plus,
    "vgg-embed": Embedder,
}


def build_network(architecture: str, **kwargs: object) -> MeshNetwork:
    """Construct a network by name (``ARCHITECTURES``) with its keyword arguments."""
    if architecture not in ARCHITECTURES:
        raise ValueError(f"unknown architecture {architecture!r}; one of {sorted(ARCHITECTURES)}")
    return ARCHITECTURES[architecture](**kwargs)  # type: ignore[arg-type]
