"""Datasets over remeshed ``.npz`` files written by ``subdivnet remesh``.

Files are ``DIR/<stem>_s<seed>.npz`` (one per remeshing; several seeds per shape), loadable with
``MeshHierarchy.load``. Labels never come from filesystem order:

- classify / embed: a CSV ``id,class`` (e.g. ``psb/labels.csv``) maps each stem to a class name;
  the class order is the one passed in (``label_names``) or else the class names sorted
  alphabetically (``sorted(set(...))``), stored in the checkpoint and the manifest.
- segment: a folder of ``<stem>.txt`` files (one integer label per raw face, raw OBJ face order)
  plus the raw meshes (``<stem>.obj|off|ply|...``); each remeshed face takes the label of the raw
  face nearest to its centre (:func:`remeshed_face_labels`). Output channel ``k`` is dataset
  label ``label_ids[k]`` (the label ids sorted numerically).

Augmentation (paper Sec. 4): random rotation by multiples of pi/2 about each axis (optional),
unit-cube normalisation, then random anisotropic scaling ``N(1, scale_std)`` per axis. For
multi-part remeshes (a disjoint union of closed parts), optionally first a part-preserving
jitter (:func:`jitter_parts`): each part scaled about its centre and shifted on its own.
"""

from __future__ import annotations

import csv
import json
import logging
import re
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from remesh.batching import batch_layout, model_inputs, pad_face_ids
from remesh.errors import MeshError
from remesh.features import hierarchy_features, random_rotation, triangle_areas
from remesh.hierarchy import MeshHierarchy, map_faces_to_surface
from remesh.io import SUPPORTED_FORMATS
from remesh.topology import face_components

from .articulation import articulate

__all__ = [
    "IGNORE",
    "Sample",
    "Augment",
    "parse_remeshed_name",
    "list_remeshed",
    "read_class_csv",
    "read_split",
    "resolve_label_names",
    "remeshed_face_labels",
    "find_raw_mesh",
    "jitter_parts",
    "augmented_features",
    "MeshDataset",
    "collate",
    "balanced_batches",
]

log = logging.getLogger(__name__)

#: target value of faces without a label (padding); ignored by the loss and the metrics
IGNORE = -100
_NAME_RE = re.compile(r"^(?P<stem>.+)_s(?P<seed>\d+)$")
_MESH_SUFFIXES = tuple(f".{ext}" for ext in SUPPORTED_FORMATS)


@dataclass(frozen=True)
class Sample:
    """One remeshing of one shape: ``target`` is a class index (classify / embed) or -1."""

    shape: str
    seed: int
    path: Path
    target: int = -1


@dataclass(frozen=True)
class Augment:
    scale_std: float = 0.1
    rotate: bool = False
    #: ``axis`` or ``so3`` (:func:`remesh.features.random_rotation`)
    rotate_mode: str = "axis"
    #: multi-part remeshes: each part scaled by ``N(1, this)`` per axis about its centre
    part_scale_std: float = 0.0
    #: multi-part remeshes: each part shifted by ``N(0, this)`` per axis, in bounding-box diagonals
    part_shift_std: float = 0.0
    #: segment: each labelled part turned about its joint by ``N(0, this)`` radians
    #: (:func:`model_export.articulation.articulate`)
    pose_std: float = 0.0


def parse_remeshed_name(path: str | Path) -> tuple[str, int]:
    """``DIR/<stem>_s<seed>.npz`` -> ``(stem, seed)``; ``ValueError`` on another name."""
    m = _NAME_RE.match(Path(path).stem)
    if m is None:
        raise ValueError(f"not a remeshed file name <stem>_s<seed>.npz: {path}")
    return m.group("stem"), int(m.group("seed"))


def list_remeshed(data_dir: str | Path) -> dict[str, list[tuple[int, Path]]]:
    """``stem -> [(seed, path), ...]`` sorted by stem and seed (deterministic)."""
    out: dict[str, list[tuple[int, Path]]] = defaultdict(list)
    for p in Path(data_dir).glob("*.npz"):
        try:
            stem, seed = parse_remeshed_name(p)
        except ValueError:
            log.warning("skipping %s: not <stem>_s<seed>.npz", p)
            continue
        out[stem].append((seed, p))
    return {k: sorted(v) for k, v in sorted(out.items())}


def read_class_csv(path: str | Path) -> dict[str, str]:
    """``id,class`` CSV (header row) -> ``{id: class}``."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows or not {"id", "class"} <= set(rows[0]):
        raise ValueError(f"{path}: expected a CSV with columns id,class")
    return {r["id"].strip(): r["class"].strip() for r in rows}


def read_split(path: str | Path) -> dict[str, list[str]]:
    """A split JSON with ``train`` and ``val`` lists of stems (``splits/*.json``)."""
    d = json.loads(Path(path).read_text())
    if "train" not in d or "val" not in d:
        raise ValueError(f"{path}: a split needs 'train' and 'val' lists")
    return {"train": [str(s) for s in d["train"]], "val": [str(s) for s in d["val"]]}


def resolve_label_names(values: Sequence[str], given: Sequence[str] | None = None) -> list[str]:
    """The fixed label order: ``given`` (checked to cover ``values``) or ``sorted(set(values))``."""
    if given:
        missing = sorted(set(values) - set(given))
        if missing:
            raise ValueError(f"labels {missing} are not in the given label names {list(given)}")
        return list(given)
    return sorted(set(values))


def remeshed_face_labels(
    h: MeshHierarchy,
    raw_vertices: np.ndarray,
    raw_faces: np.ndarray,
    raw_labels: np.ndarray,
) -> np.ndarray:
    """``[F_D] int64``: for each finest remeshed face, the label of the raw face holding the
    surface point closest to its centre (``raw_labels: [F_in]``, raw face order)."""
    raw_labels = np.asarray(raw_labels, dtype=np.int64)
    if len(raw_labels) != len(raw_faces):
        raise ValueError(f"{len(raw_labels)} labels for {len(raw_faces)} raw faces")
    nearest = map_faces_to_surface(h.vertices, h.faces[-1], raw_vertices, raw_faces)
    return raw_labels[nearest]


def find_raw_mesh(raw_dir: str | Path, stem: str) -> Path:
    """The raw mesh file ``<stem>.<mesh suffix>`` in ``raw_dir``."""
    for suffix in _MESH_SUFFIXES:
        p = Path(raw_dir) / f"{stem}{suffix}"
        if p.exists():
            return p
    raise FileNotFoundError(f"no raw mesh {stem}.* ({', '.join(_MESH_SUFFIXES)}) in {raw_dir}")


def jitter_parts(
    h: MeshHierarchy, rng: np.random.Generator, scale_std: float, shift_std: float
) -> np.ndarray:
    """``[V_D, 3] float64``: the finest vertices of ``h`` with each part (connected component of
    the finest level: the parts of a multi-part remesh are disjoint closed surfaces) scaled by
    ``N(1, scale_std)`` per axis about its area-weighted centre and shifted by ``N(0, shift_std)``
    bounding-box diagonals per axis. A one-part remesh comes back unchanged: the global
    scaling of the augmentation covers it, and no part moves against another."""
    v = np.asarray(h.vertices, dtype=np.float64)
    faces = h.faces[-1]
    part = face_components(faces)
    n_parts = int(part.max()) + 1
    if n_parts < 2:
        return v
    tri = v[faces]  # [F, 3, 3]
    area = triangle_areas(tri)
    w = np.bincount(part, area, n_parts)
    centre = np.stack([np.bincount(part, area * tri.mean(1)[:, k], n_parts) for k in range(3)], 1)
    centre /= np.maximum(w, 1e-300)[:, None]
    diag = float(np.linalg.norm(v.max(0) - v.min(0)))
    size = (n_parts, 3)
    scale = rng.normal(1.0, scale_std, size) if scale_std > 0 else np.ones(size)
    shift = rng.normal(0.0, shift_std * diag, size) if shift_std > 0 else np.zeros(size)
    vpart = np.zeros(len(v), dtype=np.int64)
    vpart[faces.reshape(-1)] = np.repeat(part, 3)
    c = centre[vpart]
    return c + (v - c) * scale[vpart] + shift[vpart]


def augmented_features(
    h: MeshHierarchy, rng: np.random.Generator | None, aug: Augment | None, frame: str = "input",
    face_labels: np.ndarray | None = None,
) -> np.ndarray:
    """``[13, F_D] float32``: features in ``frame`` after the optional augmentation (none when
    ``aug`` or ``rng`` is None): part jitter (:func:`jitter_parts`, multi-part remeshes), the
    pose (``aug.pose_std``, with the finest faces' ``face_labels``: :func:`articulate`), then
    rotation, then unit cube, then scale (``hierarchy_features``)."""
    on = aug is not None and rng is not None
    rotation = random_rotation(rng, aug.rotate_mode) if on and aug.rotate else None  # first
    scale = rng.normal(1.0, aug.scale_std, size=3) if on and aug.scale_std > 0 else None
    if on and (aug.part_scale_std > 0 or aug.part_shift_std > 0):  # drawn last: runs without
        # it draw the same turns and scales as before it existed
        h = replace(h, vertices=jitter_parts(h, rng, aug.part_scale_std, aug.part_shift_std))
    if on and aug.pose_std > 0:  # after the jitter, for the same reason
        if face_labels is None:
            raise ValueError("a pose augmentation needs the remesh's face labels")
        h = replace(h, vertices=articulate(h.vertices, h.faces[-1], h.neighbours[-1],
                                           face_labels, rng, aug.pose_std))
    return hierarchy_features(h, scale=scale, rotation=rotation, frame=frame)


class MeshDataset(torch.utils.data.Dataset):
    """Remeshed samples; items are dicts ``{"h", "feats", "target", "shape", "seed"}``.

    ``target``: class index (classify / embed) or ``[F_D] int64`` channel ids with ``IGNORE``
    where unknown (segment, from ``face_labels[shape]`` via :func:`remeshed_face_labels`).
    """

    def __init__(
        self,
        samples: Sequence[Sample],
        task: str,
        augment: Augment | None = None,
        seed: int = 0,
        raw: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None,
        label_ids: Sequence[int] = (),
        frame: str = "input",
    ) -> None:
        self.samples = list(samples)
        self.frame = frame
        self.task, self.augment = task, augment
        self.rng = np.random.default_rng(seed)
        self.raw = raw or {}
        self.label_ids = list(label_ids)
        self._lut = {int(v): k for k, v in enumerate(self.label_ids)}
        self._face_targets: dict[Path, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.samples)

    def _segment_target(self, s: Sample, h: MeshHierarchy) -> np.ndarray:
        if s.path not in self._face_targets:
            rv, rf, rl = self.raw[s.shape]
            lab = remeshed_face_labels(h, rv, rf, rl)
            self._face_targets[s.path] = np.array([self._lut.get(int(x), IGNORE) for x in lab])
        return self._face_targets[s.path]

    def __getitem__(self, i: int) -> dict:
        s = self.samples[i]
        try:
            h = MeshHierarchy.load(s.path)
        except MeshError as e:
            raise MeshError(f"sample {s.path}: {e}") from e
        target: int | np.ndarray = s.target
        if self.task == "segment":
            target = self._segment_target(s, h)
        feats = augmented_features(h, self.rng if self.augment else None, self.augment,
                                   self.frame, target if self.task == "segment" else None)
        return {"h": h, "feats": feats, "target": target, "shape": s.shape, "seed": s.seed}


def collate(
    items: Sequence[dict], input_names: Sequence[str], task: str, packed: bool = False
) -> tuple[list[torch.Tensor], torch.Tensor, list[dict]]:
    """Batch items: network arguments in ``input_names`` order (``remesh.batching``: padded at
    the base level, or with ``packed`` side by side in one row, so a batch costs its real faces
    only and the outputs are the padded batch's), targets (``[B]``, or ``[rows, N * 4**D]``
    face labels with ``IGNORE`` on padding) and meta: per item its ``shape``, ``seed``, ``h``
    and where its faces are, ``row`` and ``offset`` in rows of ``n`` base faces
    (``pad_face_ids(f, h.base_faces, n, offset)``)."""
    hs = [it["h"] for it in items]
    inp = model_inputs(hs, [it["feats"] for it in items], list(input_names), packed=packed)
    args = [torch.from_numpy(inp[n]) for n in input_names]
    n_rows = inp["feats"].shape[0]
    rows, offsets, n = batch_layout([h.base_faces for h in hs], packed=packed)
    meta = [
        {"shape": it["shape"], "seed": it["seed"], "h": it["h"], "row": r, "offset": o, "n": n}
        for it, r, o in zip(items, rows, offsets, strict=True)
    ]
    if task == "segment":
        depth = hs[0].depth
        t = np.full((n_rows, n * 4**depth), IGNORE, dtype=np.int64)
        for h, it, m in zip(hs, items, meta, strict=True):
            f = np.arange(len(h.faces[-1]))
            t[m["row"], pad_face_ids(f, h.base_faces, n, m["offset"])] = it["target"]
        target = torch.from_numpy(t)
    else:
        target = torch.tensor([int(it["target"]) for it in items], dtype=torch.long)
    return args, target, meta


def balanced_batches(
    classes: Sequence[int], batch_size: int, rng: np.random.Generator, per_class: int = 2
) -> list[list[int]]:
    """Index batches of ``batch_size // per_class`` classes x ``per_class`` samples (so every
    anchor has a positive for metric learning); covers each sample about once per epoch."""
    by: dict[int, list[int]] = defaultdict(list)
    for i, c in enumerate(classes):
        by[int(c)].append(i)
    n_cls = max(1, min(batch_size // per_class, len(by)))
    batches = []
    for _ in range(max(1, len(classes) // (n_cls * per_class))):
        chosen = rng.choice(sorted(by), size=n_cls, replace=False)
        batch = []
        for c in chosen:
            pool = by[int(c)]
            batch += [
                int(x) for x in rng.choice(pool, size=per_class, replace=len(pool) < per_class)
            ]
        batches.append(batch)
    return batches
