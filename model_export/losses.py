"""Metric-learning losses for the retrieval embedder (class labels as supervision)."""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["supcon_loss", "triplet_loss"]


def supcon_loss(emb: Tensor, labels: Tensor, temperature: float = 0.1) -> Tensor:
    """Supervised contrastive loss (Khosla et al. 2020, "L_out").

    ``emb: [B, E]`` unit-norm, ``labels: [B]`` int. For each anchor with at least one positive:
    ``-mean_p log( exp(s_ap / t) / sum_{a != k} exp(s_ak / t) )``; anchors without a positive are
    skipped (0 when none has one).
    """
    b = emb.shape[0]
    sim = emb @ emb.t() / temperature  # [B, B]
    eye = torch.eye(b, dtype=torch.bool, device=emb.device)
    sim = sim.masked_fill(eye, float("-inf"))
    log_prob = sim - torch.logsumexp(sim, dim=1, keepdim=True)
    pos = (labels[:, None] == labels[None, :]) & ~eye
    n_pos = pos.sum(dim=1)
    has = n_pos > 0
    if not bool(has.any()):
        return emb.sum() * 0.0
    per_anchor = -(log_prob.masked_fill(~pos, 0.0)).sum(dim=1) / n_pos.clamp(min=1)
    return per_anchor[has].mean()


def triplet_loss(emb: Tensor, labels: Tensor, margin: float = 0.2) -> Tensor:
    """Batch-hard triplet loss (Hermans et al. 2017): for each anchor, hardest positive and
    hardest negative by Euclidean distance, ``relu(d_ap - d_an + margin)`` averaged over anchors
    having both. ``emb: [B, E]``, ``labels: [B]``."""
    d = torch.cdist(emb, emb)  # [B, B]
    b = emb.shape[0]
    eye = torch.eye(b, dtype=torch.bool, device=emb.device)
    same = labels[:, None] == labels[None, :]
    pos, neg = same & ~eye, ~same
    ok = pos.any(dim=1) & neg.any(dim=1)
    if not bool(ok.any()):
        return emb.sum() * 0.0
    d_ap = d.masked_fill(~pos, float("-inf")).amax(dim=1)
    d_an = d.masked_fill(~neg, float("inf")).amin(dim=1)
    return torch.relu(d_ap - d_an + margin)[ok].mean()
