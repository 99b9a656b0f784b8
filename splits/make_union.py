"""Build the psb + human_seg + shapedb union for pretraining the shapedb classifier (issue 12).

    python splits/make_union.py --shapedb data_cache/shapedb_b96_d2_s2 \
        --psb data_cache/psb_b96_d2 --human-seg data_cache/hs_b96_d2 \
        --out data_cache/union_b96_d2 [--data ../shared/data]

The three remesh caches (``subdivnet remesh`` outputs, the same base, depth and remesher
settings) are linked into one folder, which ``subdivnet train --data`` reads as one cache. Beside
them it writes ``labels.csv`` (``id,class``) and ``split.json``: train = the shapedb train split
(``splits/shapedb.json``) + every psb shape + every human_seg body in ``--human-seg``; val = the
shapedb validation split alone, so a union run's validation figures read as a shapedb run's.

Class names: a psb class with a shapedb class of the same kind takes that name (``PSB_TO_SHAPEDB``);
the other psb classes keep their own names with a ``psb:`` prefix, so they are extra classes the
network learns to tell apart but never answers for shapedb. The human_seg bodies are
``Humanoid``. Pick the bodies with :func:`human_seg_subset` (``--pick-human-seg N`` prints them).
Everything written goes under ``--out`` (``data_cache/``, untracked): no data enters the repository.
"""

from __future__ import annotations

import argparse
import csv
import json
import random
import sys
from collections import defaultdict
from pathlib import Path

from model_export.data import list_remeshed, read_class_csv

HERE = Path(__file__).resolve().parent
SEED = 0

# psb class -> the shapedb class of the same kind (by name, or for FourLeg and Ant by kind)
PSB_TO_SHAPEDB = {
    "Bird": "Bird",
    "Cup": "Cup",
    "Fish": "Fish",
    "Glasses": "Glasses",
    "Hand": "Hand",
    "Vase": "Vase",
    "FourLeg": "Quadruped",
    "Ant": "Insect",
}
HUMAN_SEG_CLASS = "Humanoid"


def human_seg_subset(names: list[str], n: int, seed: int = SEED) -> list[str]:
    """``n`` body names spread evenly over the sources (the text before ``__``), seeded."""
    by_source: dict[str, list[str]] = defaultdict(list)
    for name in sorted(names):
        by_source[name.split("__")[0]].append(name)
    rng = random.Random(seed)
    for group in by_source.values():
        rng.shuffle(group)
    picked: list[str] = []
    while len(picked) < min(n, len(names)):
        for source in sorted(by_source):
            if by_source[source] and len(picked) < n:
                picked.append(by_source[source].pop())
    return sorted(picked)


def build(shapedb: Path, psb: Path, human_seg: Path, out: Path, data: Path,
          split_path: Path = HERE / "shapedb.json") -> dict:
    """Link the three caches into ``out`` and write ``labels.csv``, ``split.json`` and
    ``remesh_config.json`` there; returns the split."""
    caches = (shapedb, psb, human_seg)
    configs = {c: json.loads((c / "remesh_config.json").read_text()) for c in caches}
    first = configs[shapedb]
    for cache, cfg in configs.items():
        if cfg != first:
            raise SystemExit(f"{cache}: remesh settings {cfg} differ from {shapedb}'s {first}")
    shape_cls = read_class_csv(data / "shapedb" / "labels.csv")
    psb_cls = read_class_csv(data / "psb" / "labels.csv")
    split = json.loads(split_path.read_text())
    out.mkdir(parents=True, exist_ok=True)
    labels: dict[str, str] = {}
    extra: list[str] = []
    class_of = (  # cache -> the union class of one of its stems
        (shapedb, shape_cls.__getitem__),
        (psb, lambda stem: PSB_TO_SHAPEDB.get(psb_cls[stem], f"psb:{psb_cls[stem]}")),
        (human_seg, lambda stem: HUMAN_SEG_CLASS),
    )
    for cache, name in class_of:
        for stem, seeds in list_remeshed(cache).items():
            labels[stem] = name(stem)
            if cache is not shapedb:
                extra.append(stem)
            for _, p in seeds:
                link = out / p.name
                if link.is_symlink() or link.exists():
                    link.unlink()
                link.symlink_to(p.resolve())
    (out / "remesh_config.json").write_text(json.dumps(first, indent=1))
    with open(out / "labels.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["id", "class"])
        for stem in sorted(labels):
            w.writerow([stem, labels[stem]])
    union = {
        "seed": split["seed"],
        "classes": len(set(labels.values())),
        "train": sorted(set(split["train"]) | set(extra)),
        "val": list(split["val"]),
    }
    (out / "split.json").write_text(json.dumps(union, indent=1))
    return union


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=HERE.parent.parent / "shared" / "data")
    ap.add_argument("--pick-human-seg", type=int, metavar="N",
                    help="print N human_seg mesh paths (spread over sources) and exit")
    ap.add_argument("--shapedb", type=Path)
    ap.add_argument("--psb", type=Path)
    ap.add_argument("--human-seg", type=Path)
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    if a.pick_human_seg:
        meshes = a.data / "human_seg" / "meshes"
        names = [p.stem for p in meshes.glob("*.obj")]
        for name in human_seg_subset(names, a.pick_human_seg):
            sys.stdout.write(f"{meshes / name}.obj\n")
        return
    if not (a.shapedb and a.psb and a.human_seg and a.out):
        ap.error("--shapedb, --psb, --human-seg and --out are needed to build the union")
    u = build(a.shapedb, a.psb, a.human_seg, a.out, a.data)
    sys.stdout.write(
        f"{a.out}: {len(u['train'])} train shapes, {len(u['val'])} val, {u['classes']} classes\n")


if __name__ == "__main__":
    main()
