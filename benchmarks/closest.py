"""Closest triangle for many points: ``remesh.closest.closest_faces`` (our numba grid) against
``point_cloud_utils.closest_points_on_mesh`` (already a dependency), on the same inputs.

    python benchmarks/closest.py [--points 50000] [--subdivisions 6] [--repeats 5]

The mesh is an icosphere (``--subdivisions 6``: 81,920 faces) with noisy vertices; the queries
are face centroids moved off the surface. Prints the median over repeats (warm: numba kernels
compiled first), the largest difference of the distances, and the share of points whose face
differs with the distance equal (a tie between faces sharing the closest point: ours gives it
to the smaller face id, so the input -> remeshed map and every answer built on it are the same
from run to run and machine to machine), and with the distance not equal (a wrong face).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=50_000)
    ap.add_argument("--subdivisions", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    import point_cloud_utils as pcu
    import trimesh

    from remesh.closest import closest_faces, warmup

    warmup()
    rng = np.random.default_rng(0)
    m = trimesh.creation.icosphere(args.subdivisions)
    v = np.asarray(m.vertices) * (1 + 0.05 * rng.standard_normal((len(m.vertices), 1)))
    f = np.asarray(m.faces, dtype=np.int64)
    picks = rng.choice(len(f), args.points, replace=len(f) < args.points)
    p = v[f].mean(axis=1)[picks] + 0.01 * rng.standard_normal((args.points, 3))
    runs = {"remesh.closest.closest_faces": lambda: closest_faces(p, v, f),
            "pcu.closest_points_on_mesh": lambda: pcu.closest_points_on_mesh(
                p, v, f.astype(np.int32))[:2][::-1]}
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.2f}; {args.points} points x {len(f)} faces, "
          f"median of {args.repeats}")
    print(f"{'method':32s} {'median s':>9s}")
    out = {}
    for name, fn in runs.items():
        ts = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            out[name] = fn()
            ts.append(time.perf_counter() - t0)
        print(f"{name:32s} {statistics.median(ts):9.3f}")
    (fa, da), (fb, db) = out.values()
    fb = np.asarray(fb, dtype=np.int64)
    same_d = np.isclose(da, db, rtol=0, atol=1e-12)
    print(f"largest distance difference {np.abs(da - db).max():.3g}; faces differ on "
          f"{np.mean((fa != fb) & same_d):.2%} of points at equal distance (ties), on "
          f"{np.mean((fa != fb) & ~same_d):.2%} at unequal distance")


if __name__ == "__main__":
    main()
