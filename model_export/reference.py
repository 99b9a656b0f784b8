"""Slow, obvious references (Python loops over faces) for every layer in ``layers.py``.

Only for tests on tiny meshes: each function follows the paper's formula literally, face by
face, with the same ``[B, F, C]`` channels-last layout and the same parameters as the layer.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .layers import MaskedBatchNorm, MeshConv

__all__ = [
    "mesh_conv_ref",
    "batchnorm_ref",
    "pool_ref",
    "unpool_ref",
    "bilinear_ref",
    "propagate_ref",
    "global_pool_ref",
]


def mesh_conv_ref(conv: MeshConv, x: Tensor, idx: Tensor) -> Tensor:
    """Eq. 2 face by face. ``x: [B, F, C]``, ``idx: [B, F, n]`` -> ``[B, F or F/4, C_out]``."""
    b_sz, f_sz, _ = x.shape
    centres = range(f_sz) if conv.stride == 1 else range(3 * f_sz // 4, f_sz)
    out = []
    for b in range(b_sz):
        rows = []
        for i in centres:
            e_i = x[b, i]
            ring = [x[b, int(j)] for j in idx[b, i]]
            n = len(ring)
            s1 = sum(ring)
            s2 = sum((ring[(j + 1) % n] - ring[j]).abs() for j in range(n))
            s3 = sum((e_i - e_j).abs() for e_j in ring)
            rows.append(conv.linear(torch.cat([e_i, s1, s2, s3])))
        out.append(torch.stack(rows))
    return torch.stack(out)


def batchnorm_ref(bn: MaskedBatchNorm, x: Tensor, mask: Tensor | None) -> Tensor:
    """Training-mode statistics over the real faces only (no running-stat update)."""
    b_sz, f_sz, c = x.shape
    real = [x[b, f] for b in range(b_sz) for f in range(f_sz) if mask is None or mask[b, f] > 0]
    mean = sum(real) / len(real)
    var = sum((r - mean) ** 2 for r in real) / len(real)
    return (x - mean) / torch.sqrt(var + bn.eps) * bn.weight + bn.bias


def pool_ref(x: Tensor, mode: str) -> Tensor:
    """Coarse face i = max / mean of fine faces k*F + i, k = 0..3."""
    b_sz, f_sz, _ = x.shape
    fc = f_sz // 4
    out = []
    for b in range(b_sz):
        rows = []
        for i in range(fc):
            kids = torch.stack([x[b, k * fc + i] for k in range(4)])
            rows.append(kids.max(dim=0).values if mode == "max" else kids.mean(dim=0))
        out.append(torch.stack(rows))
    return torch.stack(out)


def unpool_ref(x: Tensor) -> Tensor:
    """Fine face k*F + i copies coarse face i."""
    b_sz, f_sz, _ = x.shape
    return torch.stack(
        [torch.stack([x[b, f % f_sz] for f in range(4 * f_sz)]) for b in range(b_sz)]
    )


def bilinear_ref(x: Tensor, nbr: Tensor) -> Tensor:
    """Eq. 3: child 3 = parent; child k = 1/2 parent + 1/4 nbr[i, k-1] + 1/4 nbr[i, k]."""
    b_sz, f_sz, _ = x.shape
    out = []
    for b in range(b_sz):
        rows = []
        for f in range(4 * f_sz):
            k, i = divmod(f, f_sz)
            if k == 3:
                rows.append(x[b, i])
            else:
                a, c = int(nbr[b, i, (k - 1) % 3]), int(nbr[b, i, k])
                rows.append(0.5 * x[b, i] + 0.25 * x[b, a] + 0.25 * x[b, c])
        out.append(torch.stack(rows))
    return torch.stack(out)


def propagate_ref(x: Tensor, idx: Tensor, weight: Tensor) -> Tensor:
    """Eq. 4: weighted mean of 4 remeshed faces per raw face."""
    b_sz, n_in, _ = idx.shape
    out = []
    for b in range(b_sz):
        rows = []
        for r in range(n_in):
            num = sum(weight[b, r, k] * x[b, int(idx[b, r, k])] for k in range(4))
            rows.append(num / weight[b, r].sum())
        out.append(torch.stack(rows))
    return torch.stack(out)


def global_pool_ref(x: Tensor, mask: Tensor | None, mode: str) -> Tensor:
    """Max / mean over the real faces of each mesh."""
    out = []
    for b in range(x.shape[0]):
        real = [x[b, f] for f in range(x.shape[1]) if mask is None or mask[b, f] > 0]
        st = torch.stack(real)
        out.append(st.max(dim=0).values if mode == "max" else st.mean(dim=0))
    return torch.stack(out)
