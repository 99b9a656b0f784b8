"""SubdivNet layers on meshes with Loop subdivision sequence connectivity (paper Sec. 3).

Layout. Inside the networks features are **channels-last** ``x: [B, F, C]`` (one row per face),
so every neighbourhood gather is a row gather (``index_select`` on ``[B*F, C]`` with per-mesh
offsets) and every mesh convolution is one ``Linear`` on rows; the network boundary
(``feats [B, 13, F_D]``, per-face logits ``[B, K, F_D]``) is channels-first as in the ONNX
contract (``remesh/manifest.py``). Index tensors are per-mesh local face ids, batch-first:
``nbr: [B, F_d, 3]``, ``ring: [B, F_d, 9]``, ``dil: [B, F_d, 3]`` int64.

Block child order (level d-1 -> d), ``F = F_{d-1}``::

            v2                 child k of coarse face i is fine face k*F + i;
           /  \\                child k = (v_k, m_k, m_{k-1}) sits at corner v_k between
          / c2 \\               coarse edges k-1 and k (edge k = (v_k, v_{k+1}), midpoint m_k);
        m2 ---- m1             child 3 = (m0, m1, m2) is the central one.
        / \\ c3 / \\
       / c0 \\/ c1 \\           so pooling is ``x.view(B, 4, F, C)`` reduced over dim 1, and the
     v0 ---- m0 ---- v1        base ancestor of face f at any level is f % F_0.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = [
    "gather_faces",
    "gather_positions",
    "level_mask",
    "MeshConv",
    "MaskedBatchNorm",
    "MeshPool",
    "MeshUnpool",
    "BilinearUpsample",
    "FeaturePropagation",
    "masked_global_pool",
    "spread_to_faces",
]


def gather_faces(x: Tensor, idx: Tensor) -> Tensor:
    """Row gather of face features: ``x: [B, F, C]``, ``idx: [B, G, K]`` local ids in ``[0, F)``
    -> ``[B, G, K, C]`` with ``out[b, g, k] = x[b, idx[b, g, k]]``."""
    b, f, c = x.shape
    g, k = idx.shape[1], idx.shape[2]
    offsets = torch.arange(b, device=idx.device, dtype=idx.dtype).view(b, 1, 1) * f
    flat = (idx + offsets).reshape(-1)
    return x.reshape(b * f, c).index_select(0, flat).view(b, g, k, c)


def gather_positions(x: Tensor, idx: Tensor) -> list[Tensor]:
    """One row gather per ring position: ``x: [B, F, C]``, ``idx: [B, G, n]`` -> ``n`` tensors
    ``[B, G, C]`` with ``out[j][b, g] = x[b, idx[b, g, j]]`` (no split or concat copies)."""
    b, f, c = x.shape
    g, n = idx.shape[1], idx.shape[2]
    offsets = torch.arange(b, device=idx.device, dtype=idx.dtype).view(1, b, 1) * f
    flat = (idx.permute(2, 0, 1) + offsets).reshape(n, b * g)
    rows = x.reshape(b * f, c)
    return [rows.index_select(0, fj).view(b, g, c) for fj in flat.unbind(0)]


def _chain_sum(ts: list[Tensor]) -> Tensor:
    s = ts[0]
    for t in ts[1:]:
        s = s + t
    return s


def _sum_leading(z: Tensor) -> Tensor:
    """Sum over dim 0 as a chain of adds of contiguous blocks (onnxruntime's ReduceSum over a
    short axis is several times slower): ``[n, ...] -> [...]``."""
    parts = z.split(1, dim=0)
    s = parts[0]
    for p in parts[1:]:
        s = s + p
    return s.squeeze(0)


def _max_leading(z: Tensor) -> Tensor:
    parts = z.split(1, dim=0)
    s = parts[0]
    for p in parts[1:]:
        s = torch.maximum(s, p)
    return s.squeeze(0)


def level_mask(mask: Tensor, level: int) -> Tensor:
    """Tile the base mask ``[B, F_0]`` to level ``d``: ``[B, F_0 * 4**d]`` (block layout)."""
    return mask.repeat(1, 4**level) if level > 0 else mask


class MeshConv(nn.Module):
    """Order-invariant mesh convolution (paper Eq. 2) as one ``Linear`` on ``4C`` stacked features.

    ``out_i = W [e_i ; sum_j e_j ; sum_j |e_{j+1} - e_j| ; sum_j |e_i - e_j|] + b`` over the
    ordered (closed) ring ``j = 1..n`` given by ``idx`` (``n = 3`` for ``nbr``/``dil``, 9 for
    ``ring``). ``stride=2`` evaluates the convolution at the central child (child 3) of each
    coarse face and returns the coarse level.

    forward: ``x: [B, F_d, C_in]``, ``idx: [B, F_d, n]`` -> ``[B, F_d, C_out]`` (stride 1) or
    ``[B, F_{d-1}, C_out]`` (stride 2).
    """

    def __init__(
        self,
        c_in: int,
        c_out: int,
        kernel_size: int = 3,
        dilation: int = 1,
        stride: int = 1,
        bias: bool = True,
    ) -> None:
        super().__init__()
        if kernel_size not in (3, 5):
            raise ValueError(f"kernel_size must be 3 or 5, got {kernel_size}")
        if stride not in (1, 2):
            raise ValueError(f"stride must be 1 or 2, got {stride}")
        if kernel_size == 5 and dilation != 1:
            raise ValueError("dilated kernel-5 convolutions are not supported")
        self.c_in, self.c_out = c_in, c_out
        self.kernel_size, self.dilation, self.stride = kernel_size, dilation, stride
        self.linear = nn.Linear(4 * c_in, c_out, bias=bias)

    @property
    def ring_width(self) -> int:
        return 9 if self.kernel_size == 5 else 3

    def forward(self, x: Tensor, idx: Tensor) -> Tensor:
        if self.stride == 2:
            fc = idx.shape[1] // 4
            centre = x[:, 3 * fc :, :]  # [B, F_{d-1}, C] central children
            idx = idx[:, 3 * fc :, :]
        else:
            centre = x
        e = gather_positions(x, idx)  # n tensors [B, G, C]: e[j] = e_j
        n = len(e)
        s1 = _chain_sum(e)
        s2 = _chain_sum([(e[(j + 1) % n] - e[j]).abs() for j in range(n)])
        s3 = _chain_sum([(centre - e[j]).abs() for j in range(n)])
        stacked = torch.cat([centre, s1, s2, s3], dim=-1)  # [B, G, 4C]
        b, g = stacked.shape[0], stacked.shape[1]
        # 2-D rows: exported as one Gemm with the bias (and a following ReLU) fused
        return self.linear(stacked.reshape(b * g, 4 * self.c_in)).view(b, g, self.c_out)

    def extra_repr(self) -> str:
        return (
            f"{self.c_in}, {self.c_out}, kernel_size={self.kernel_size}, "
            f"dilation={self.dilation}, stride={self.stride}"
        )


class MaskedBatchNorm(nn.Module):
    """BatchNorm over faces that ignores padded faces in training statistics.

    forward: ``x: [B, F, C]``, ``mask: [B, F]`` (1 real, 0 padding) or None -> ``[B, F, C]``.
    In eval it is the affine map of the running statistics (foldable into the preceding
    ``Linear``, see :func:`model_export.export.fold_batchnorm`).
    """

    def __init__(self, c: int, momentum: float = 0.1, eps: float = 1e-5) -> None:
        super().__init__()
        self.c, self.momentum, self.eps = c, momentum, eps
        self.weight = nn.Parameter(torch.ones(c))
        self.bias = nn.Parameter(torch.zeros(c))
        self.register_buffer("running_mean", torch.zeros(c))
        self.register_buffer("running_var", torch.ones(c))
        self.register_buffer("num_batches_tracked", torch.tensor(0, dtype=torch.long))

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        if not self.training:
            scale = self.weight * torch.rsqrt(self.running_var + self.eps)
            return x * scale + (self.bias - self.running_mean * scale)
        c = x.shape[-1]
        rows = x.reshape(-1, c)
        if mask is None:
            n = torch.tensor(float(rows.shape[0]), dtype=x.dtype, device=x.device)
            mean = rows.mean(dim=0)
            var = ((rows - mean) ** 2).mean(dim=0)
        else:
            if mask.shape[0] != x.shape[0]:  # a packed row: one mask row per mesh
                mask = mask.sum(dim=0, keepdim=True)
            m = mask.reshape(-1, 1).to(x.dtype)
            n = m.sum()
            mean = (rows * m).sum(dim=0) / n
            var = (((rows - mean) ** 2) * m).sum(dim=0) / n
        with torch.no_grad():
            unbiased = var * n / torch.clamp(n - 1, min=1)
            self.running_mean.lerp_(mean.detach(), self.momentum)
            self.running_var.lerp_(unbiased.detach(), self.momentum)
            self.num_batches_tracked += 1
        return (x - mean) * torch.rsqrt(var + self.eps) * self.weight + self.bias


class MeshPool(nn.Module):
    """Pool the 4 children of each coarse face: ``[B, F_d, C] -> [B, F_{d-1}, C]``."""

    def __init__(self, mode: str = "max") -> None:
        super().__init__()
        if mode not in ("max", "mean"):
            raise ValueError(f"mode must be 'max' or 'mean', got {mode!r}")
        self.mode = mode

    def forward(self, x: Tensor) -> Tensor:
        b, f, c = x.shape
        v = x.view(b, 4, f // 4, c).transpose(0, 1)  # [4, B, F/4, C]; a view when B == 1
        return _max_leading(v) if self.mode == "max" else 0.25 * _sum_leading(v)


class MeshUnpool(nn.Module):
    """Nearest upsampling: copy each coarse face to its 4 children, ``[B, F, C] -> [B, 4F, C]``."""

    def forward(self, x: Tensor) -> Tensor:
        return x.repeat(1, 4, 1)


class BilinearUpsample(nn.Module):
    """Bilinear upsampling (paper Eq. 3): central child = parent; corner child k of face i =
    1/2 e_i + 1/4 e_{nbr[i,k-1]} + 1/4 e_{nbr[i,k]} (the two other coarse faces it touches).

    forward: ``x: [B, F, C]``, ``nbr: [B, F, 3]`` (coarse level) -> ``[B, 4F, C]``.
    """

    def forward(self, x: Tensor, nbr: Tensor) -> Tensor:
        b, f, c = x.shape
        nb = gather_faces(x, nbr.transpose(1, 2))  # [B, 3, F, C]: nb[:, k] = e_{nbr[:, :, k]}
        prev = torch.cat([nb[:, 2:, :, :], nb[:, :2, :, :]], dim=1)  # k -> nbr[:, :, k-1]
        corners = 0.5 * x.unsqueeze(1) + 0.25 * (nb + prev)  # [B, 3, F, C]
        return torch.cat([corners, x.unsqueeze(1)], dim=1).reshape(b, 4 * f, c)


class FeaturePropagation(nn.Module):
    """Feature propagation to the raw mesh (paper Eq. 4) with precomputed inputs.

    forward: ``x: [B, F_D, C]``, ``idx: [B, F_in, 4]`` (nearest remeshed face and its 3
    neighbours), ``weight: [B, F_in, 4]`` (inverse squared centre distances) ->
    ``[B, F_in, C]`` = ``sum_k w_k x[idx_k] / sum_k w_k``.
    """

    def forward(self, x: Tensor, idx: Tensor, weight: Tensor) -> Tensor:
        nb = gather_faces(x, idx)  # [B, F_in, 4, C]
        w = weight.to(x.dtype)
        return (nb * w.unsqueeze(-1)).sum(dim=2) / w.sum(dim=2, keepdim=True)


def masked_global_pool(x: Tensor, mask: Tensor | None, mode: str = "mean") -> Tensor:
    """Global pooling over real faces: ``x: [B, F, C]``, ``mask: [B, F]`` -> ``[B, C]``; a
    packed row (``x: [1, F, C]``, ``mask: [M, F]``, ``remesh.batching``) -> ``[M, C]``."""
    if mode not in ("max", "mean"):
        raise ValueError(f"mode must be 'max' or 'mean', got {mode!r}")
    if mask is None:
        return x.amax(dim=1) if mode == "max" else x.mean(dim=1)
    m = mask.to(x.dtype).unsqueeze(-1)  # [B, F, 1]
    if mode == "max":
        return (x + (m - 1.0) * 1e30).amax(dim=1)
    return (x * m).sum(dim=1) / m.sum(dim=1).clamp(min=1.0)


def spread_to_faces(g: Tensor, mask: Tensor, x: Tensor) -> Tensor:
    """Per-mesh vectors ``g: [M, C]`` (a global pool's) on the faces of ``x: [B, F, *]``:
    ``[B, F, C]``, each face its mesh's row. Padded layout (``B == M``): a broadcast; a packed
    row (``B == 1``, ``mask: [M, F]``, ``remesh.batching``): each face takes its mesh's row."""
    if x.shape[0] == mask.shape[0]:
        return g.unsqueeze(1).expand(-1, x.shape[1], -1)
    return (mask.transpose(0, 1).to(g.dtype) @ g).unsqueeze(0)
