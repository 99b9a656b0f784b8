"""An ensemble model's ``training_log.csv`` and ``curves.png``: its members' own training
histories (the ``history`` of each checkpoint: the last run of each), one row per member epoch.

    python checkpoints/shapedb-classifier-ensemble/member_logs.py OUT_DIR CHECKPOINT...
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import matplotlib
import torch

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 - after choosing the backend


def main(out: Path, checkpoints: list[str]) -> None:
    rows = []
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    for i, path in enumerate(checkpoints):
        history = torch.load(path, map_location="cpu", weights_only=False)["history"]
        rows += [{"member": i, "checkpoint": path, **r} for r in history]
        epochs = [r["epoch"] for r in history]
        a1.plot(epochs, [r["train_acc"] for r in history], label=f"member {i}: train_acc")
        a2.plot(epochs, [r["val_vote_acc"] for r in history], label=f"member {i}: val_vote_acc")
    for a in (a1, a2):
        a.set_xlabel("epoch (of each member's own run)")
        a.legend(fontsize=7)
    fig.suptitle(f"{out.name}: its members' training histories")
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=80)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(out / "training_log.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2:])
