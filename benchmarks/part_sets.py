"""What the choice of the part set costs a model over a union of part sets (``psb-parts``).

    python -m benchmarks.part_sets [--model models/psb-parts] [--data ../shared/data/psb] \\
        [--split splits/psb.json]

For every validation shape: the service's one-remeshing answer over every channel
(``evaluation.predict.predict_sample``), scored per face in the shape's own class set
(``evaluation.predict.face_targets``) when the set is chosen by the probability mass over the
faces (what the service does, ``remesh.metrics.choose_group``), by the product of the faces'
set probabilities (the sum of their logs), and when the right set is given (an oracle: what a
perfect classifier in front would allow). Prints the mean per-class accuracy of each rule and
a row per class with the share of its shapes answered in their own set.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=Path("models/psb-parts"))
    ap.add_argument("--data", type=Path, default=Path("../shared/data/psb"))
    ap.add_argument("--split", type=Path, default=Path("splits/psb.json"))
    args = ap.parse_args()
    from evaluation.predict import face_targets, predict_sample, read_dataset
    from service.registry import ModelRegistry
    from service.worker import init_worker

    e = ModelRegistry.load(args.model.parent).resolve("segment", args.model.name)
    init_worker(1, {e.name: str(e.path)}, True)
    groups = list(e.manifest.label_groups)
    val = {str(i) for i in json.loads(args.split.read_text())["val"]}
    _, samples = read_dataset(args.data, faces=True)

    def score(p: np.ndarray, g: int, want: np.ndarray) -> float:
        chans = np.asarray(groups[g]["channels"])
        return float((chans[p[:, chans].argmax(1)] == want).mean())

    rows: dict[str, list[tuple[float, float, float, bool]]] = {}
    for s in samples:
        if s.id not in val:
            continue
        r = predict_sample(e, s, 1)
        if "error" in r:
            print(f"{s.id}: {r['error']}")
            continue
        p = np.asarray(r["voted"], dtype=np.float64)
        truth = np.loadtxt(s.face_labels, dtype=np.int64)
        want = face_targets(truth, list(e.manifest.label_ids), groups, s.label)
        mass = np.array([p[:, g["channels"]].sum() for g in groups])
        logm = np.array([np.log(p[:, g["channels"]].sum(1) + 1e-9).sum() for g in groups])
        own = next(i for i, g in enumerate(groups) if g["name"] == s.label)
        rows.setdefault(s.label, []).append((score(p, int(mass.argmax()), want),
                                             score(p, int(logm.argmax()), want),
                                             score(p, own, want), int(mass.argmax()) == own))
    print(f"# machine: {platform.machine()}, {os.cpu_count()} cores; model {e.name}, "
          f"{sum(map(len, rows.values()))} validation shapes, one remeshing")
    print("| class | by mass (served) | by log-mass | right set given | own set chosen |")
    print("|---|---|---|---|---|")
    for name, v in sorted(rows.items()):
        a = np.array(v, dtype=np.float64)
        print(f"| {name} | {a[:, 0].mean():.1%} | {a[:, 1].mean():.1%} | {a[:, 2].mean():.1%} "
              f"| {a[:, 3].mean():.0%} |")
    means = np.array([np.array(v, dtype=np.float64)[:, :3].mean(0) for v in rows.values()])
    m = means.mean(0)
    print(f"| **mean per class** | {m[0]:.1%} | {m[1]:.1%} | {m[2]:.1%} | |")


if __name__ == "__main__":
    main()
