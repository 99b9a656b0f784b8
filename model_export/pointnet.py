"""A PointNet-style scan encoder (#33): a partial point cloud to an L2-normalised embedding.

Input ``points [B, N, 3]`` (a scan as :func:`remesh.scans.scan_inputs` gives it: centred, unit
RMS radius, in its principal axes) and ``mask [B, N]`` (1 for a point, 0 for padding, so scans of
any size batch together). A shared per-point MLP lifts each point to ``widths[-1]`` features;
a masked max and a masked mean over the points (the max sees the extremes, the mean the bulk: a
partial scan's missing side moves the max more) are joined and a head maps them to
``embedding_dim``, L2-normalised. The output does not depend on the order of the points or on
the padding (tested), and ONNX export keeps ``N`` dynamic.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["PointNetEncoder"]


class PointNetEncoder(nn.Module):
    """``(points [B, N, 3], mask [B, N]) -> embedding [B, E]`` (unit length)."""

    task, architecture = "scan", "pointnet"
    input_names = ("points", "mask")

    def __init__(self, embedding_dim: int = 128, widths: Sequence[int] = (64, 128, 256, 512),
                 hidden: int = 256) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c = 3
        for w in widths:
            layers += [nn.Linear(c, w), nn.LayerNorm(w), nn.ReLU(inplace=True)]
            c = w
        self.point_mlp = nn.Sequential(*layers)
        self.head = nn.Sequential(
            nn.Linear(2 * c, hidden), nn.LayerNorm(hidden), nn.ReLU(inplace=True),
            nn.Linear(hidden, embedding_dim))
        self.embedding_dim = int(embedding_dim)

    def forward(self, points: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        h = self.point_mlp(points)  # [B, N, C]
        m = mask.unsqueeze(-1).to(h.dtype)  # [B, N, 1]
        # padding never wins the max: it is pushed below every real feature
        top = (h * m + (m - 1.0) * 1e4).amax(dim=1)
        mean = (h * m).sum(dim=1) / m.sum(dim=1).clamp_min(1.0)
        z = self.head(torch.cat([top, mean], dim=1))
        return z / z.norm(dim=1, keepdim=True).clamp_min(1e-12)
