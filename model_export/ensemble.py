"""Classifiers trained apart, served as one model (:class:`Ensemble`): ``subdivnet export``
of several checkpoints (``model_export.export``)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .networks import MeshNetwork, VGGClassifier

__all__ = ["Ensemble"]


class Ensemble(MeshNetwork):
    """Classifiers trained apart, answering together: the mean of their class probabilities.

    Every member reads the same inputs (one depth, one input layout), so one remesh feeds them
    all and the cost of an answer grows only by the networks' share of it.

    * ``task="classify"`` (at least 2 members): the output is the log of the mean probability,
      ``logsumexp_i(log_softmax(z_i)) - log n``, so ``softmax(output)`` is that mean exactly and
      a temperature acts on it as on any logits.
    * ``task="embed"`` (one member or more): the output is the mean probability scaled to unit
      length, a ``K``-d embedding: two shapes are as close as what the classifiers believe
      them to be (retrieval by class posterior; see the shapedb-posterior card for what it does
      on classes the members never saw).

    :meth:`forward_with_features` also returns the members' hidden layers side by side, the
    ``features`` output that the out-of-distribution score reads.
    """

    architecture = "ensemble"

    def __init__(self, members: list[MeshNetwork], task: str = "classify") -> None:
        if task not in ("classify", "embed"):
            raise ValueError(f"an ensemble classifies or embeds, not {task!r}")
        least = 2 if task == "classify" else 1
        if len(members) < least:
            raise ValueError(f"a {task} ensemble needs at least {least} members, got "
                             f"{len(members)}")
        first = members[0]
        for i, m in enumerate(members):
            if not isinstance(m, VGGClassifier):
                raise ValueError(f"member {i} is {m.architecture!r}; members must be 'vgg'")
            if (m.depth, m.in_channels, m.input_names) != (
                first.depth, first.in_channels, first.input_names):
                raise ValueError(f"member {i} reads other inputs than member 0 (depth "
                                 f"{m.depth} against {first.depth})")
            if m.head.out_features != first.head.out_features:
                raise ValueError(f"member {i} has {m.head.out_features} classes, member 0 "
                                 f"{first.head.out_features}")
        super().__init__(first.depth, first.in_channels)
        self.task = task
        self.members = nn.ModuleList(members)  # their input_names: required_inputs(depth)
        if task == "embed":
            self.embedding_dim = first.head.out_features

    @classmethod
    def required_inputs(cls, depth: int) -> list[str]:
        return VGGClassifier.required_inputs(depth)

    def _both(self, x: Tensor, inp: dict[str, Tensor], masks: list[Tensor]
              ) -> tuple[Tensor, Tensor]:
        hidden = [m.hidden(x, inp, masks) for m in self.members]  # n x [B, H]
        logp = torch.stack([F.log_softmax(m.head(h), dim=1)
                            for m, h in zip(self.members, hidden, strict=True)])
        # log n in float32, as the shipped files were exported with: the same checkpoints
        # give the same file
        mean = torch.logsumexp(logp, dim=0) - float(torch.log(torch.tensor(len(hidden))))
        if self.task == "embed":
            p = mean.exp()
            mean = p / p.norm(dim=1, keepdim=True).clamp(min=1e-12)
        return mean, torch.cat(hidden, dim=1)

    def _forward(self, x: Tensor, inp: dict[str, Tensor], masks: list[Tensor]) -> Tensor:
        return self._both(x, inp, masks)[0]

    def forward_with_features(self, feats: Tensor, mask: Tensor, *indices: Tensor
                              ) -> tuple[Tensor, Tensor]:
        """``(output [B, K], features [B, n * hidden])`` on the inputs of :meth:`forward`."""
        return self._both(*self._prepare(feats, mask, indices))
