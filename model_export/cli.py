"""``subdivnet train`` and ``subdivnet export``; torch is imported only when they run."""

from __future__ import annotations

import argparse
import json
import logging

from .config import TrainConfig, config_fields

__all__ = ["register"]

log = logging.getLogger(__name__)

_HELP = {
    "task": "classify | segment | embed",
    "data": "folder of remeshed <stem>_s<seed>.npz files (subdivnet remesh)",
    "labels": "classify/embed: CSV id,class; segment: folder of <stem>.txt face labels",
    "raw": "segment: folder of the raw meshes <stem>.obj|off|ply|...",
    "split": "JSON with 'train' and 'val' stem lists (default: seeded 80/20 split by shape)",
    "out": "output folder (best.pt, last.pt, log.csv, curves.png)",
    "arch": "vgg | unet | deeplabv3plus | vgg-embed (default per task)",
    "label_names": "comma-separated label names in output order (default: sorted)",
    "label_groups": "segment: JSON {\"groups\": [{name, file_ids, label_ids, names}]}: the "
    "label ids of the files split into named part sets (e.g. one a psb class), each answered "
    "with its own ids and names (splits/make_psb_parts.py writes one)",
    "padded": "pad each batch to its largest base instead of packing its meshes side by side "
    "(the same outputs and gradients, slower where base sizes differ; remesh.batching)",
    "max_steps": "stop after this many optimiser steps (0: no limit)",
    "resume": "continue from this last.pt",
    "init": "start from the weights of this checkpoint that match by name and shape "
    "(e.g. the embedder from a classifier's trunk)",
    "schedule": "learning rate: constant | cosine (decays to 0 at the last epoch)",
    "weight_decay": "decoupled weight decay (AdamW)",
    "rotate": "augment with random rotations (see --rotate-mode)",
    "rotate_mode": "axis: random multiples of 90 degrees about x, y, z; so3: uniform rotations",
    "frame": "input: features as uploaded; pca: in the remeshed surface's principal axes "
    "(remesh.features.canonical_rotation; then --rotate turns it), the same for any upload turn",
    "epochs": "passes over the training shapes",
    "batch_size": "remeshed shapes per optimiser step",
    "lr": "peak learning rate (Adam / AdamW)",
    "warmup_epochs": "linear learning-rate warm-up over this many epochs",
    "label_smoothing": "classify / segment: cross-entropy label smoothing",
    "seed": "seed of the split, the augmentation and the initial weights",
    "scale_std": "augment with random anisotropic scaling, N(1, this) per axis",
    "part_scale_std": "multi-part remeshes: augment by scaling each part about its centre, "
    "N(1, this) per axis (0: off)",
    "part_shift_std": "multi-part remeshes: augment by shifting each part, N(0, this) "
    "bounding-box diagonals per axis (0: off)",
    "pose_std": "segment: augment the pose, each labelled part (a connected region of one "
    "label) turned about its joint with the part nearer the largest by N(0, this) radians about "
    "a random axis (model_export.articulation; 0: off)",
    "loss": "embed: supcon (supervised contrastive) | triplet",
    "temperature": "embed, supcon: softmax temperature",
    "margin": "embed, triplet: margin",
    "embedding_dim": "embed: size of the L2-normalised embedding",
    "name": "model name written into the checkpoint and the manifest (default: the task)",
}


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``train`` and ``export`` subcommands to the ``subdivnet`` dispatcher."""
    p = sub.add_parser("train", help="train a SubdivNet model on remeshed .npz files")
    for name, typ, default in config_fields():
        flag = "--" + name.replace("_", "-")
        text = _HELP.get(name, "")
        if default not in ("", None, False) and "default" not in text:
            text += f" (default: {default})"
        if typ is bool:
            p.add_argument(flag, action="store_true", default=default, help=text)
        else:
            p.add_argument(flag, type=typ, default=default, help=text)
    p.set_defaults(handler=_train)
    e = sub.add_parser("export", help="export a checkpoint to OUTDIR/model.onnx + manifest.json")
    e.add_argument("checkpoint", nargs="+",
                   help="a best.pt or last.pt written by subdivnet train; several classifiers' "
                   "checkpoints make one ensemble model (the mean of their probabilities; the "
                   "first gives the remesh settings)")
    e.add_argument("outdir", help="output folder")
    e.add_argument("--name", default=None, help="model name in the manifest")
    e.add_argument("--label-names", default=None,
                   help="comma-separated class / part names in output order for the manifest, "
                   "replacing the checkpoint's (e.g. parts named after training)")
    e.add_argument(
        "--rotations",
        type=int,
        default=1,
        help="test-time voting over this many of the 24 cube rotations (models trained with "
        "--rotate; 1: none)",
    )
    e.add_argument(
        "--posterior-embedding",
        action="store_true",
        help="export the classifiers' (mean) class probability, scaled to unit length, as an "
        "embedding model (task embed, one dimension per class)",
    )
    e.set_defaults(handler=_export)
    f = sub.add_parser(
        "add-features",
        help="add the penultimate-features output (for out-of-distribution scores) to an "
        "exported model; updates its manifest.json",
    )
    f.add_argument("model", help="model folder (model.onnx + manifest.json)")
    f.set_defaults(handler=_add_features)


def _train(args: argparse.Namespace) -> int:
    from .train import train

    cfg = TrainConfig(**{name: getattr(args, name) for name, _, _ in config_fields()})
    best = train(cfg)
    log.info("best validation metrics: %s", json.dumps(best))
    return 0


def _add_features(args: argparse.Namespace) -> int:
    from .features_output import expose_features

    print(f"{args.model}: features {expose_features(args.model)}")  # noqa: T201 - the output
    return 0


def _export(args: argparse.Namespace) -> int:
    from .export import export_checkpoint, export_ensemble

    if len(args.checkpoint) == 1 and not args.posterior_embedding:
        names = ([n.strip() for n in args.label_names.split(",")]
                 if args.label_names else None)
        m = export_checkpoint(args.checkpoint[0], args.outdir, name=args.name,
                              rotations=args.rotations, label_names=names)
    else:
        m = export_ensemble(args.checkpoint, args.outdir, name=args.name,
                            rotations=args.rotations,
                            task="embed" if args.posterior_embedding else "classify")
    log.info("wrote %s/model.onnx (sha256 %s) and manifest.json", args.outdir, m.sha256[:12])
    return 0
