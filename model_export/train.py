"""Training: ``subdivnet train --task classify|segment|embed --data DIR --labels ... --out DIR``.

AdamW (optionally a cosine schedule with warm-up), seeded; tqdm progress; validation every
epoch with test-time voting over the remeshings of each shape (``remesh.metrics.vote``);
``OUT/best.pt`` (best validation metric) and ``OUT/last.pt`` (for ``--resume``) hold the
resolved config, the architecture and its kwargs, the label names in their fixed order, metrics
and the training history; ``OUT/log.csv`` and ``OUT/curves.png``.
"""

from __future__ import annotations

import csv
import json
import logging
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from remesh.batching import pad_face_ids
from remesh.features import FEATURE_VERSION
from remesh.io import load_path
from remesh.metrics import retrieval_metrics, softmax, vote

from .config import DEFAULT_ARCH, KEY_METRIC, TrainConfig
from .data import (
    IGNORE,
    Augment,
    MeshDataset,
    Sample,
    balanced_batches,
    collate,
    find_raw_mesh,
    list_remeshed,
    read_class_csv,
    read_split,
    resolve_label_names,
)
from .losses import supcon_loss, triplet_loss
from .networks import MeshNetwork, build_network

__all__ = ["TrainConfig", "train", "validate", "DEFAULT_ARCH", "KEY_METRIC"]

log = logging.getLogger(__name__)


def _split(cfg: TrainConfig, stems: list[str]) -> tuple[list[str], list[str]]:
    if cfg.split:
        sp = read_split(cfg.split)
        avail = set(stems)
        return [s for s in sp["train"] if s in avail], [s for s in sp["val"] if s in avail]
    order = np.random.default_rng(cfg.seed).permutation(len(stems))
    n_val = max(1, len(stems) // 5) if len(stems) > 1 else 0
    val = sorted(stems[i] for i in order[:n_val])
    return [s for s in stems if s not in set(val)], val


def _build_datasets(cfg: TrainConfig) -> tuple[MeshDataset, MeshDataset, dict[str, Any]]:
    files = list_remeshed(cfg.data)
    if not files:
        raise FileNotFoundError(f"no <stem>_s<seed>.npz files in {cfg.data}")
    given = [s.strip() for s in cfg.label_names.split(",") if s.strip()] or None
    info: dict[str, Any] = {"label_ids": []}
    raw: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    if cfg.task == "segment":
        for stem in files:
            v, f = load_path(find_raw_mesh(cfg.raw, stem))
            lab = np.loadtxt(Path(cfg.labels) / f"{stem}.txt", dtype=np.int64).reshape(-1)
            raw[stem] = (v, f, lab)
        ids = sorted({int(x) for _, _, lab in raw.values() for x in np.unique(lab)})
        info["label_ids"] = ids
        info["labels"] = list(given) if given else [str(i) for i in ids]
        if cfg.label_groups:
            info["labels"], info["label_groups"] = read_label_groups(cfg.label_groups, ids)
        if len(info["labels"]) != len(ids):
            raise ValueError(f"{len(info['labels'])} label names for label ids {ids}")
        cls_of: dict[str, int] = {}
    else:
        table = read_class_csv(cfg.labels)
        missing = [s for s in files if s not in table]
        if missing:
            raise ValueError(f"{len(missing)} shapes have no class in {cfg.labels}: {missing[:5]}")
        info["labels"] = resolve_label_names([table[s] for s in files], given)
        cls_of = {s: info["labels"].index(table[s]) for s in files}
    train_stems, val_stems = _split(cfg, list(files))

    def samples(stems: list[str]) -> list[Sample]:
        return [Sample(s, seed, p, cls_of.get(s, -1)) for s in stems for seed, p in files[s]]

    aug = Augment(cfg.scale_std, cfg.rotate, cfg.rotate_mode, cfg.part_scale_std,
                  cfg.part_shift_std, cfg.pose_std)
    tr = MeshDataset(samples(train_stems), cfg.task, aug, cfg.seed, raw, info["label_ids"],
                     cfg.frame)
    va = MeshDataset(samples(val_stems), cfg.task, None, cfg.seed, raw, info["label_ids"],
                     cfg.frame)
    first = tr[0]["h"] if len(tr) else va[0]["h"]
    remesh_cfg = {"base_faces": first.base_faces, "depth": first.depth}
    settings = Path(cfg.data) / "remesh_config.json"  # written by `subdivnet remesh`
    if settings.is_file():
        remesh_cfg = {**json.loads(settings.read_text()), "depth": first.depth}
    info.update(
        depth=first.depth, base_faces=int(remesh_cfg.get("base_faces", 0)) or first.base_faces
    )
    info["remesh"] = remesh_cfg
    return tr, va, info


def read_label_groups(path: str, ids: list[int]) -> tuple[list[str], list[dict[str, Any]]]:
    """``(names of the channels, Manifest.label_groups)`` from a part-set file (``--label-groups``)
    over the files' label ``ids`` (channel ``c`` is file label ``ids[c]``); every id in one set."""
    groups = json.loads(Path(path).read_text())["groups"]
    names: dict[int, str] = {}
    out = []
    for g in groups:
        if not len(g["file_ids"]) == len(g["label_ids"]) == len(g["names"]):
            raise ValueError(f"part set {g['name']!r}: file_ids, label_ids and names differ")
        out.append({"name": g["name"], "channels": [ids.index(int(i)) for i in g["file_ids"]
                                                    if int(i) in ids],
                    "label_ids": [int(j) for i, j in zip(g["file_ids"], g["label_ids"],
                                                         strict=True) if int(i) in ids]})
        names.update({int(i): n for i, n in zip(g["file_ids"], g["names"], strict=True)})
    if sorted(names) != sorted(set(names)) or set(ids) - set(names):
        raise ValueError(f"label ids {sorted(set(ids) - set(names))} are in no part set")
    return [names[i] for i in ids], [g for g in out if g["channels"]]


def _model_kwargs(cfg: TrainConfig, info: dict[str, Any]) -> dict[str, Any]:
    if cfg.task == "embed":
        return {"embedding_dim": cfg.embedding_dim, "depth": info["depth"]}
    return {"n_classes": len(info["labels"]), "depth": info["depth"]}


def _loss(cfg: TrainConfig, out: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    if cfg.task == "embed":
        if cfg.loss == "triplet":
            return triplet_loss(out, target, cfg.margin)
        return supcon_loss(out, target, cfg.temperature)
    return F.cross_entropy(out, target, ignore_index=IGNORE, label_smoothing=cfg.label_smoothing)


def learning_rate(cfg: TrainConfig, step: int, steps_per_epoch: int) -> float:
    """Learning rate for optimiser step ``step`` (0-based): linear warm-up over
    ``warmup_epochs``, then constant or a cosine decay reaching 0 after ``epochs`` epochs.
    A function of the step alone, so ``--resume`` continues the same schedule."""
    total = max(1, cfg.epochs * steps_per_epoch)
    warm = cfg.warmup_epochs * steps_per_epoch
    lr = cfg.lr * min(1.0, (step + 1) / warm) if warm else cfg.lr
    if cfg.schedule == "cosine" and step >= warm:
        progress = min(1.0, (step - warm) / max(1, total - warm))
        lr = cfg.lr * 0.5 * (1.0 + np.cos(np.pi * progress))
    return float(lr)


def load_matching_weights(net: torch.nn.Module, path: str) -> list[str]:
    """Copy every tensor of checkpoint ``path`` whose name and shape match one of ``net``'s;
    returns the names copied. ``ValueError`` when nothing matches (a wrong checkpoint)."""
    ck = torch.load(path, map_location="cpu", weights_only=False)
    src = ck.get("state_dict", ck)
    own = net.state_dict()
    copied = [k for k, v in src.items() if k in own and own[k].shape == v.shape]
    if not copied:
        raise ValueError(f"{path}: no weights match {net.architecture}")
    own.update({k: src[k] for k in copied})
    net.load_state_dict(own)
    return copied


def _batches(cfg: TrainConfig, ds: MeshDataset, rng: np.random.Generator) -> list[list[int]]:
    if cfg.task == "embed":
        return balanced_batches([s.target for s in ds.samples], cfg.batch_size, rng)
    order = rng.permutation(len(ds))
    return [order[i : i + cfg.batch_size].tolist() for i in range(0, len(ds), cfg.batch_size)]


@torch.no_grad()
def validate(net: MeshNetwork, ds: MeshDataset, batch_size: int = 8) -> dict[str, float]:
    """Validation metrics, voted over the remeshings of each shape by the service's rule
    (``remesh.metrics.vote``: the mean class probability).

    classify: ``val_acc`` (per remeshing), ``val_vote_acc`` (per shape); segment: ``val_acc``
    (remeshed faces) and, when the files hold ``input_to_remeshed``, ``val_raw_vote_acc`` (raw
    faces, per-face vote over remeshings); embed: retrieval on the per-shape mean embedding.
    """
    net.eval()
    per_shape: dict[str, list[np.ndarray]] = {}  # shape -> per remeshing: probs [K] | emb [E]
    correct = total = 0
    raw_probs: dict[str, list[np.ndarray]] = {}  # shape -> per remeshing: [F_in, K]
    for i in range(0, len(ds), batch_size):
        items = [ds[j] for j in range(i, min(i + batch_size, len(ds)))]
        args, target, meta = collate(items, net.input_names, ds.task, packed=True)
        out = net(*args)
        if ds.task == "segment":
            pred = out.argmax(1)
            ok = target != IGNORE
            correct += int((pred[ok] == target[ok]).sum())
            total += int(ok.sum())
            probs = softmax(out.numpy(), axis=1)  # [rows, K, N * 4**D]
            for m in meta:
                h = m["h"]
                if h.input_to_remeshed is not None:  # [F_in]
                    f = pad_face_ids(h.input_to_remeshed, h.base_faces, m["n"], m["offset"])
                    raw_probs.setdefault(m["shape"], []).append(probs[m["row"]][:, f].T)
            continue
        for b, m in enumerate(meta):
            o = out[b].numpy()
            per_shape.setdefault(m["shape"], []).append(
                softmax(o) if ds.task == "classify" else o)
        if ds.task == "classify":
            correct += int((out.argmax(1) == target).sum())
            total += len(items)
    cls = {s.shape: s.target for s in ds.samples}
    if ds.task == "segment":
        res = {"val_acc": correct / max(total, 1)}
        if raw_probs:
            ok = n = 0
            for shape, probs in raw_probs.items():
                lab = np.asarray(ds.raw[shape][2])
                want = np.array([ds._lut.get(int(x), IGNORE) for x in lab])
                ok += int((vote(probs).argmax(1) == want).sum())
                n += len(want)
            res["val_raw_vote_acc"] = ok / max(n, 1)
        return res
    if ds.task == "classify":
        votes = [int(vote(p).argmax()) == cls[s] for s, p in per_shape.items()]
        return {"val_acc": correct / max(total, 1), "val_vote_acc": float(np.mean(votes))}
    shapes = sorted(per_shape)
    emb = np.stack([np.mean(per_shape[s], axis=0) for s in shapes])
    r = retrieval_metrics(emb, [cls[s] for s in shapes])
    return {f"val_{k}": v for k, v in r.items()}


def _write_log(out: Path, history: list[dict[str, Any]]) -> None:
    keys = list(dict.fromkeys(k for row in history for k in row))
    with open(out / "log.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(history)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover - matplotlib is in the train extra
        return
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    ep = [r["epoch"] for r in history]
    a1.plot(ep, [r["train_loss"] for r in history], label="train loss")
    a1.set_xlabel("epoch")
    a1.legend()
    for k in keys:
        if k.startswith("val_") or k == "train_acc":
            a2.plot(ep, [r.get(k, np.nan) for r in history], label=k)
    a2.set_xlabel("epoch")
    a2.legend()
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=80)
    plt.close(fig)


def _checkpoint(net, opt, cfg, info, epoch, step, metrics, best, history) -> dict[str, Any]:
    return {
        "architecture": net.architecture,
        "model_kwargs": _model_kwargs(cfg, info),
        "state_dict": net.state_dict(),
        "optimizer": opt.state_dict(),
        "epoch": epoch,
        "step": step,
        "config": asdict(cfg),
        "labels": info["labels"],
        "label_ids": info["label_ids"],
        "label_groups": info.get("label_groups", []),
        "metrics": metrics,
        "best": best,
        "history": history,
        "remesh": info["remesh"],
        "feature_version": FEATURE_VERSION,
        "name": cfg.name or f"{cfg.task}-{net.architecture}",
        "torch_rng": torch.get_rng_state(),
    }


def train(cfg: TrainConfig) -> dict[str, Any]:
    """Run training; returns the best validation metrics. Writes into ``cfg.out``."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    tr, va, info = _build_datasets(cfg)
    net = build_network(cfg.arch, **_model_kwargs(cfg, info))
    if cfg.init and not cfg.resume:
        copied = load_matching_weights(net, cfg.init)
        n_all = len(net.state_dict())
        log.info("initialised %d of %d tensors from %s", len(copied), n_all, cfg.init)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    start, step, best, history = 0, 0, -np.inf, []
    best_metrics: dict[str, Any] = {}
    if cfg.resume:
        ck = torch.load(cfg.resume, map_location="cpu", weights_only=False)
        net.load_state_dict(ck["state_dict"])
        opt.load_state_dict(ck["optimizer"])
        start, step, best = ck["epoch"] + 1, ck["step"], ck["best"]
        history, best_metrics = ck["history"], ck["metrics"]
        torch.set_rng_state(ck["torch_rng"])
        log.info("resumed from %s at epoch %d", cfg.resume, start)
    key = KEY_METRIC[cfg.task]
    rng = np.random.default_rng(cfg.seed + 1000 * start)
    for epoch in range(start, cfg.epochs):
        net.train()
        t0, losses, hits, seen = time.time(), [], 0, 0
        batches = _batches(cfg, tr, rng)
        bar = tqdm(batches, desc=f"epoch {epoch + 1}/{cfg.epochs}", leave=False)
        for idx in bar:
            for group in opt.param_groups:
                group["lr"] = learning_rate(cfg, step, len(batches))
            args, target, _ = collate(
                [tr[i] for i in idx], net.input_names, cfg.task, packed=not cfg.padded)
            outp = net(*args)
            loss = _loss(cfg, outp, target)
            opt.zero_grad()
            loss.backward()
            opt.step()
            step += 1
            losses.append(float(loss.detach()))
            if cfg.task != "embed":
                ok = target != IGNORE
                hits += int((outp.argmax(1)[ok] == target[ok]).sum())
                seen += int(ok.sum())
            bar.set_postfix(loss=f"{np.mean(losses):.4f}")
            if cfg.max_steps and step >= cfg.max_steps:
                break
        row: dict[str, Any] = {
            "epoch": epoch + 1,
            "step": step,
            "train_loss": float(np.mean(losses)),
            "lr": opt.param_groups[0]["lr"],
        }
        if seen:
            row["train_acc"] = hits / seen
        row.update(validate(net, va, cfg.batch_size) if len(va) else {})
        row["seconds"] = round(time.time() - t0, 2)
        history.append(row)
        log.info("epoch %d: %s", epoch + 1, {k: round(v, 4) for k, v in row.items()})
        score = float(row.get(key, np.nan))
        if not np.isfinite(score):  # no validation figure (e.g. no positives): use the loss
            score = -row["train_loss"]
        if score > best:
            best, best_metrics = score, {k: v for k, v in row.items() if k != "seconds"}
            torch.save(
                _checkpoint(net, opt, cfg, info, epoch, step, best_metrics, best, history),
                out / "best.pt",
            )
        torch.save(
            _checkpoint(net, opt, cfg, info, epoch, step, best_metrics, best, history),
            out / "last.pt",
        )
        _write_log(out, history)
        if cfg.max_steps and step >= cfg.max_steps:
            break
    return best_metrics
