"""The triangle-soup rule (``remesh.cleaning.MIN_SURFACE_SHARE``) measured: the surface share of
every real mesh of ``../shared/data`` against random triangle soups, welded as repair welds.

    python -m benchmarks.surface_share [--data ../shared/data] [--soups 20]

(``benchmarks/results/surface_share.txt``)

Prints, per folder, how many meshes, the lowest share (and which), the 1st and 5th percentile
and how many fall under the threshold; then the soups' range (500 random triangles on 300
Gaussian points each, seeds 0..N-1). The threshold must lie well between the two.
"""

from __future__ import annotations

import argparse
import platform
from pathlib import Path

import numpy as np

from remesh.cleaning import MIN_SURFACE_SHARE, clean
from remesh.errors import MeshError
from remesh.io import load_path

FOLDERS = ("shapedb/meshes", "shapedb_extra/meshes", "psb/meshes", "human_seg/meshes",
           "coseg/chairs/meshes", "coseg/vases/meshes", "coseg/aliens/meshes", "test_meshes")


def welded_share(v: np.ndarray, f: np.ndarray) -> float:
    """The share :func:`remesh.repair.repair` reports (after its welding and cleaning)."""
    return clean(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64), [])[4]


def soup(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    v, f = rng.normal(size=(300, 3)), rng.integers(0, 300, size=(500, 3))
    return v, f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared"
                    / "data")
    ap.add_argument("--soups", type=int, default=20)
    args = ap.parse_args()
    print(f"# machine: {platform.machine()}, python {platform.python_version()}; "  # noqa: T201
          f"threshold {MIN_SURFACE_SHARE}")
    print("| folder | meshes | lowest | p1 | p5 | under the threshold |\n"  # noqa: T201
          "|---|---|---|---|---|---|")
    total = 0
    for folder in FOLDERS:
        files = sorted(p for p in (args.data / folder).glob("*") if p.is_file())
        shares = []
        for p in files:
            try:
                shares.append((welded_share(*load_path(p)), p.name))
            except MeshError:
                continue  # unreadable or empty: the service answers it with a typed error
        if not shares:
            continue
        total += len(shares)
        x = np.array([s for s, _ in shares])
        low = min(shares)
        print(f"| {folder} | {len(x)} | {low[0]:.3f} ({low[1]}) | {np.percentile(x, 1):.3f} | "  # noqa: T201
              f"{np.percentile(x, 5):.3f} | {int((x < MIN_SURFACE_SHARE).sum())} |")
    soups = [welded_share(*soup(s)) for s in range(args.soups)]
    print(f"\n{total} real meshes; {args.soups} soups: {min(soups):.4f} to {max(soups):.4f}")  # noqa: T201


if __name__ == "__main__":
    main()
