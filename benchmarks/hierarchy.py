"""Hierarchy benchmark: index arrays, input -> remeshed map, features, batching.

    python benchmarks/hierarchy.py [--repeats 7] [--input-faces 20000] [--data DIR] [--cpu]

Synthetic closed meshes (no data needed): a genus-1 torus base mesh of F_0 = 48 / 96 / 256 faces
subdivided D = 3 / 4 times in block order (vertices pushed onto a bumpy torus), and an "uploaded"
torus of about 20k faces with noisy vertices for ``input_to_remeshed``. Prints the median over
repeats (warm: numba kernels compiled before timing) of

- ``nbr``: ``face_neighbours`` on every level; ``rings``: kernel-5 rings on every level;
- ``dil0``: zig-zag dilations 6, 12, 18 at level 0 (the ASPP level of the segmentation nets);
- ``build``: ``build_hierarchy`` without the input map (nbr + rings + checks);
- ``i2r``: ``map_faces_to_surface`` (exact closest point, F_in input faces);
- ``feats``: ``hierarchy_features``; ``valid``: ``MeshHierarchy.validate``;
- ``batch``: ``model_inputs`` of one mesh with nbr/ring at every level and the 3 dilations;
- ``npz``: size of the saved ``.npz``.

With the data folder present, a second table remeshes a few psb meshes (base 96, depth 3) and times
``map_faces_to_surface`` from the real input faces, with the share of input faces for which the
nearest face *centre* is the exact closest face (what a centre-only lookup would get right).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from meshes import subdivide_levels, torus  # noqa: E402

from remesh.batching import model_inputs  # noqa: E402
from remesh.features import hierarchy_features  # noqa: E402
from remesh.hierarchy import build_hierarchy, map_faces_to_surface  # noqa: E402
from remesh.rings import kernel5_rings, zigzag_dilated  # noqa: E402
from remesh.topology import face_neighbours  # noqa: E402

BASES = {48: (6, 4), 96: (8, 6), 256: (16, 8)}  # F_0 -> torus grid (2 * n * m faces)


def _bumpy(v: np.ndarray) -> np.ndarray:
    """Push points of the (1, 0.35) torus onto a bumpy torus (radial minor-circle offset)."""
    u = np.arctan2(v[:, 1], v[:, 0])
    axis = np.stack([np.cos(u), np.sin(u), np.zeros_like(u)], axis=1)
    rel = v - axis
    w = np.arctan2(rel[:, 2], np.einsum("ij,ij->i", rel, axis))
    r = 0.35 * (1 + 0.15 * np.sin(5 * u) * np.cos(3 * w))
    return axis + r[:, None] * (np.cos(w)[:, None] * axis + np.sin(w)[:, None] * [0, 0, 1])


CLOCK = time.perf_counter


def _median(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up (numba compile / caches)
    times = []
    for _ in range(repeats):
        t = CLOCK()
        fn()
        times.append(CLOCK() - t)
    return statistics.median(times) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--input-faces", type=int, default=20000)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    ap.add_argument("--psb-count", type=int, default=4)
    ap.add_argument("--cpu", action="store_true", help="time with process CPU time, not wall")
    args = ap.parse_args()
    if args.cpu:
        global CLOCK
        CLOCK = time.process_time
    _synthetic(args)
    if (args.data / "psb" / "meshes").is_dir():
        _real(args)


def _real(args: argparse.Namespace) -> None:
    from scipy.spatial import cKDTree

    from remesh.config import RemeshConfig
    from remesh.io import load
    from remesh.pipeline import remesh_mesh

    paths = sorted((args.data / "psb" / "meshes").glob("*.off"), key=lambda p: int(p.stem))
    step = max(1, len(paths) // max(args.psb_count, 1))
    print("\npsb meshes, base 96, depth 3: input -> remeshed map")
    print(" ".join(f"{c:>10}" for c in ["mesh", "F_in", "F_D", "i2r ms", "centre ok"]))
    for path in paths[::step][: args.psb_count]:
        v, f = load(path.read_bytes(), "off")
        try:
            h = remesh_mesh(v, f, RemeshConfig(base_faces=96, depth=3)).hierarchy
        except Exception as e:  # noqa: BLE001 - a benchmark reports and goes on
            print(f"{path.name:>10} remesh failed: {type(e).__name__}: {e}")
            continue
        top = h.faces[-1]
        t = _median(
            lambda v=v, f=f, h=h, top=top: map_faces_to_surface(v, f, h.vertices, top), args.repeats
        )
        exact = map_faces_to_surface(v, f, h.vertices, top)
        _, by_centre = cKDTree(h.vertices[top].mean(axis=1)).query(v[f].mean(axis=1))
        ok = float(np.mean(by_centre == exact))
        print(" ".join(f"{x:>10}" for x in [path.name, len(f), len(top), f"{t:.1f}", f"{ok:.3f}"]))


def _synthetic(args: argparse.Namespace) -> None:

    n = int(round(np.sqrt(args.input_faces / 2)))
    iv, if_ = torus(n, n)
    rng = np.random.default_rng(0)
    iv = _bumpy(iv) + rng.normal(scale=2e-3, size=iv.shape)
    print(
        f"machine: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} cpus, "
        f"python {platform.python_version()}, numpy {np.__version__}"
    )
    clock = "process CPU time" if CLOCK is time.process_time else "wall time"
    print(f"load average {os.getloadavg()[0]:.1f}; {clock}, median of {args.repeats} runs, ms")
    print(f"input mesh for i2r: {len(if_)} faces\n")
    cols = [
        "F_0",
        "D",
        "F_D",
        "nbr",
        "rings",
        "dil0",
        "build",
        "i2r",
        "feats",
        "valid",
        "batch",
        "npz KiB",
    ]
    print(" ".join(f"{c:>8}" for c in cols))
    for f0, (nm, nn) in BASES.items():
        bv, bf = torus(nm, nn)
        for depth in (3, 4):
            v, levels = subdivide_levels(bv, bf, depth)
            v = _bumpy(v)
            h = build_hierarchy(v, levels)
            names = ["feats", "mask"] + [f"nbr{d}" for d in range(depth + 1)]
            names += [f"ring{d}" for d in range(depth + 1)] + ["dil6_0", "dil12_0", "dil18_0"]
            feats = hierarchy_features(h)
            with tempfile.TemporaryDirectory() as tmp:
                h.save(Path(tmp) / "h.npz")
                size = (Path(tmp) / "h.npz").stat().st_size / 1024
            row = {
                "nbr": _median(lambda lv=levels: [face_neighbours(f) for f in lv], args.repeats),
                "rings": _median(
                    lambda h=h: [
                        kernel5_rings(f, nb) for f, nb in zip(h.faces, h.neighbours, strict=True)
                    ],
                    args.repeats,
                ),
                "dil0": _median(
                    lambda h=h: [
                        zigzag_dilated(h.faces[0], h.neighbours[0], r) for r in (6, 12, 18)
                    ],
                    args.repeats,
                ),
                "build": _median(lambda v=v, lv=levels: build_hierarchy(v, lv), args.repeats),
                "i2r": _median(
                    lambda v=v, f=levels[-1]: map_faces_to_surface(iv, if_, v, f), args.repeats
                ),
                "feats": _median(lambda h=h: hierarchy_features(h), args.repeats),
                "valid": _median(lambda h=h: h.validate(), args.repeats),
                "batch": _median(
                    lambda h=h, x=feats, nm=names: model_inputs([h], [x], nm), args.repeats
                ),
            }
            vals = [f0, depth, len(levels[-1])] + [f"{row[c]:.1f}" for c in cols[3:-1]]
            vals.append(f"{size:.0f}")
            print(" ".join(f"{x:>8}" for x in vals))


if __name__ == "__main__":
    main()
