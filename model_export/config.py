"""Training configuration (torch-free, so the CLI can build its flags without importing torch)."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

from remesh.manifest import FRAMES

__all__ = ["TrainConfig", "DEFAULT_ARCH", "KEY_METRIC", "config_fields"]

DEFAULT_ARCH = {"classify": "vgg", "segment": "deeplabv3plus", "embed": "vgg-embed"}
#: validation metric that selects the best checkpoint (higher is better)
KEY_METRIC = {"classify": "val_vote_acc", "segment": "val_acc", "embed": "val_map"}


@dataclass
class TrainConfig:
    """Flat training configuration; every field is a ``subdivnet train`` flag."""

    task: str = "classify"
    data: str = ""  # folder of <stem>_s<seed>.npz
    labels: str = ""  # classify/embed: CSV id,class; segment: folder of <stem>.txt
    raw: str = ""  # segment: folder of the raw meshes <stem>.obj|off|...
    split: str = ""  # JSON with train / val stem lists; empty: seeded 80/20 split by shape
    out: str = "runs/train"
    arch: str = ""  # default per task (DEFAULT_ARCH)
    label_names: str = ""  # comma-separated fixed order (default: sorted)
    label_groups: str = ""  # segment: JSON of part sets over the label ids (psb-parts)
    epochs: int = 30
    batch_size: int = 8
    lr: float = 1e-3
    weight_decay: float = 0.0  # decoupled (AdamW)
    schedule: str = "constant"  # constant | cosine (per step, to 0 at the last epoch)
    warmup_epochs: int = 0  # linear learning-rate warm-up over this many epochs
    label_smoothing: float = 0.0  # classify / segment cross-entropy
    seed: int = 0
    scale_std: float = 0.1
    part_scale_std: float = 0.0  # multi-part remeshes: per-part scaling N(1, this) per axis
    part_shift_std: float = 0.0  # multi-part remeshes: per-part shift N(0, this) diagonals
    pose_std: float = 0.0  # segment: each labelled part turned about its joint, N(0, this) rad
    rotate: bool = False
    rotate_mode: str = "axis"  # with --rotate: axis (the 24 cube turns) | so3 (uniform)
    frame: str = "input"  # features in the upload's frame (input) or its principal axes (pca)
    loss: str = "supcon"  # embed: supcon | triplet
    temperature: float = 0.1
    margin: float = 0.2
    embedding_dim: int = 128
    padded: bool = False  # pad batches to their largest base (slower; packing gives the same)
    max_steps: int = 0  # stop after this many optimiser steps in all (0: no limit)
    resume: str = ""  # a last.pt to continue from
    init: str = ""  # a checkpoint whose matching weights (same name and shape) start this run
    name: str = ""

    def __post_init__(self) -> None:
        if self.task not in DEFAULT_ARCH:
            raise ValueError(f"task must be one of {sorted(DEFAULT_ARCH)}, got {self.task!r}")
        if self.loss not in ("supcon", "triplet"):
            raise ValueError(f"loss must be supcon or triplet, got {self.loss!r}")
        if self.rotate_mode not in ("axis", "so3"):
            raise ValueError(f"rotate_mode must be axis or so3, got {self.rotate_mode!r}")
        if self.frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {self.frame!r}")
        if self.schedule not in ("constant", "cosine"):
            raise ValueError(f"schedule must be constant or cosine, got {self.schedule!r}")
        self.arch = self.arch or DEFAULT_ARCH[self.task]


def config_fields() -> list[tuple[str, type, Any]]:
    """``(name, type, default)`` of every :class:`TrainConfig` field (for the CLI)."""
    hints = {"str": str, "int": int, "float": float, "bool": bool}
    return [(f.name, hints[str(f.type)], f.default) for f in fields(TrainConfig)]
