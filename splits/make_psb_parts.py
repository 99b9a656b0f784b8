"""The Labeled-PSB part sets of the 18 psb classes as one label space, for ``psb-parts``.

    python splits/make_psb_parts.py [--data ../shared/data] [--out data_cache/psb_parts]

Each psb class has its own parts, numbered 1..k in ``psb/face_labels/<id>.txt`` and named in
``psb/part_names.json``. The union model predicts every (class, part) pair as one channel: file
label ``offset(class) + local id``, classes in sorted order. This writes

* ``splits/psb_parts_groups.json`` (kept here: names and ids only, never data): for each class
  its file ids, the label ids it answers with (the dataset's own 1..k) and the part names, as
  ``subdivnet train --label-groups`` reads them;
* ``OUT/face_labels/<id>.txt``: each psb mesh's face labels in the union numbering, and
  ``OUT/meshes`` linking to the raw meshes (derived data: outside the repository).
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

HERE = Path(__file__).resolve().parent


def part_groups(data: Path) -> list[dict]:
    """One entry per psb class (sorted): ``name, file_ids, label_ids, names``."""
    with open(data / "psb" / "labels.csv", newline="") as f:
        classes = sorted({row["class"] for row in csv.DictReader(f)})
    names = json.loads((data / "psb" / "part_names.json").read_text())
    groups, offset = [], 0
    for c in classes:
        parts = names[c]
        groups.append({"name": c, "file_ids": [offset + i for i in range(1, len(parts) + 1)],
                       "label_ids": list(range(1, len(parts) + 1)), "names": list(parts)})
        offset += len(parts)
    return groups


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=HERE.parent.parent / "shared" / "data")
    ap.add_argument("--out", type=Path, default=HERE.parent / "data_cache" / "psb_parts")
    args = ap.parse_args()
    groups = part_groups(args.data)
    (HERE / "psb_parts_groups.json").write_text(json.dumps({"groups": groups}, indent=1) + "\n")
    offset = {g["name"]: g["file_ids"][0] - 1 for g in groups}
    with open(args.data / "psb" / "labels.csv", newline="") as f:
        cls = {row["id"]: row["class"] for row in csv.DictReader(f)}
    (args.out / "face_labels").mkdir(parents=True, exist_ok=True)
    (args.out / "meshes").mkdir(parents=True, exist_ok=True)
    for sid, c in cls.items():
        src = args.data / "psb" / "face_labels" / f"{sid}.txt"
        local = [int(x) for x in src.read_text().split()]
        (args.out / "face_labels" / f"{sid}.txt").write_text(
            "\n".join(str(offset[c] + x) for x in local) + "\n")
        link = args.out / "meshes" / f"{sid}.off"
        if not link.exists():
            link.symlink_to((args.data / "psb" / "meshes" / f"{sid}.off").resolve())
    (args.out / "labels.csv").write_text(
        "id,class\n" + "".join(f"{i},{c}\n" for i, c in cls.items()))


if __name__ == "__main__":
    main()
