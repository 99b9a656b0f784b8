"""Make the seeded train/validation splits of ../shared/data kept in this folder.

    python splits/make_splits.py [--data ../shared/data]

psb: stratified, 10 train / 4 validation shapes per class (ids sorted numerically, then shuffled
per class with ``random.Random(SEED)``). human_seg: 341 train / 40 validation names (sorted, then
shuffled); human_seg_by_source: every body of one source (FAUST, ``faust__*``: 100 scans of 10
people the other sources do not have, in 10 poses) held out for validation, the other sources
(MIT, SCAPE, Adobe Fuse) for training. Not Adobe Fuse: its 41 bodies are the only ones in a
T-pose (arm span = height: bounding-box extents 1 : 1 : 0.15, the others 1 : 0.3-0.6 : 0.2-0.5),
so holding them out tests a pose no training body has, not a new source, and T-posed uploads
(rigged characters) are common. human_seg_loso/<source>.json: the four leave-one-source-out
folds (MIT_animation, adobe, faust, scape: each source held out in turn, the other three for
training), the validation that predicts a new source (``subdivnet evaluate --folds``); its
faust fold is human_seg_by_source. shapedb: stratified, a quarter of each
class (at least 2) for validation. coseg_<set> (aliens, chairs, vases): a seeded 4:1 split of
MeshCNN's published training meshes of each set (names sorted, then shuffled), as the paper
splits chairs and vases; its test meshes are kept back. Only ids and names are written here,
never data.
"""

from __future__ import annotations

import argparse
import csv
import json
import random
from collections import defaultdict
from pathlib import Path

SEED = 0
HERE = Path(__file__).resolve().parent


def _by_class(labels_csv: Path) -> dict[str, list[str]]:
    by_class: dict[str, list[str]] = defaultdict(list)
    with open(labels_csv, newline="") as f:
        for row in csv.DictReader(f):
            by_class[row["class"]].append(row["id"])
    return by_class


def psb_split(data: Path, n_val: int = 4) -> dict:
    by_class = _by_class(data / "psb" / "labels.csv")
    rng = random.Random(SEED)
    train, val = [], []
    for cls in sorted(by_class):
        ids = sorted(by_class[cls], key=int)
        rng.shuffle(ids)
        val += sorted(ids[:n_val], key=int)
        train += sorted(ids[n_val:], key=int)
    return {"seed": SEED, "classes": sorted(by_class), "train": sorted(train, key=int),
            "val": sorted(val, key=int)}


def human_seg_split(data: Path, n_val: int = 40) -> dict:
    names = sorted(p.stem for p in (data / "human_seg" / "meshes").glob("*.obj"))
    rng = random.Random(SEED)
    shuffled = names[:]
    rng.shuffle(shuffled)
    return {"seed": SEED, "train": sorted(shuffled[n_val:]), "val": sorted(shuffled[:n_val])}


def human_seg_by_source(data: Path, source: str = "faust") -> dict:
    names = sorted(p.stem for p in (data / "human_seg" / "meshes").glob("*.obj"))
    val = [n for n in names if n.split("__", 1)[0] == source]
    return {"seed": SEED, "held_out_source": source,
            "train": [n for n in names if n not in set(val)], "val": val}


#: the name prefixes of human_seg's four sources (``<source>__<name>``)
HUMAN_SEG_SOURCES = ("MIT_animation", "adobe", "faust", "scape")


def shapedb_split(data: Path, val_share: float = 0.25) -> dict:
    by_class = _by_class(data / "shapedb" / "labels.csv")
    rng = random.Random(SEED)
    train, val = [], []
    for cls in sorted(by_class):
        ids = sorted(by_class[cls])
        rng.shuffle(ids)
        n_val = max(2, round(val_share * len(ids)))
        val += ids[:n_val]
        train += ids[n_val:]
    return {"seed": SEED, "classes": sorted(by_class), "train": sorted(train), "val": sorted(val)}


COSEG_SETS = ("aliens", "chairs", "vases")


def coseg_split(data: Path, name: str, val_share: float = 0.2) -> dict:
    names = sorted(p.stem for p in (data / "coseg" / name / "meshes").glob("*.obj"))
    rng = random.Random(SEED)
    shuffled = names[:]
    rng.shuffle(shuffled)
    n_val = round(val_share * len(names))
    return {"seed": SEED, "set": name, "train": sorted(shuffled[n_val:]),
            "val": sorted(shuffled[:n_val])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=HERE.parent.parent / "shared" / "data")
    args = ap.parse_args()
    for name, split in (
        ("psb", psb_split(args.data)),
        ("human_seg", human_seg_split(args.data)),
        ("human_seg_by_source", human_seg_by_source(args.data)),
        ("shapedb", shapedb_split(args.data)),
        *((f"coseg_{name}", coseg_split(args.data, name)) for name in COSEG_SETS),
    ):
        (HERE / f"{name}.json").write_text(json.dumps(split, indent=1) + "\n")
    (HERE / "human_seg_loso").mkdir(exist_ok=True)
    for source in HUMAN_SEG_SOURCES:
        split = human_seg_by_source(args.data, source)
        (HERE / "human_seg_loso" / f"{source}.json").write_text(json.dumps(split, indent=1) + "\n")


if __name__ == "__main__":
    main()
