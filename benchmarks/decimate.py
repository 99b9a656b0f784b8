"""Benchmark of ``remesh.maps.decimate`` + ``remesh.subdivide.remesh_surface``.

Prints a table: per input set, median warm time of decimate and of remesh_surface (over meshes x
seeds), the first call in a fresh process (numba cache load included), and quality: two-sided
Hausdorff and mean distance to the fine (decimation input) surface in % of the bounding-box
diagonal (sampled), base size reached, and flipped output faces (fold check of remesh_surface
and, independently, against the input's closest face).

    python benchmarks/decimate.py [--meshes 8] [--seeds 3]
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

# benchmarks/remesh.py would shadow the remesh package when this runs as a script
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from remesh.maps import decimate, warmup  # noqa: E402
from remesh.subdivide import remesh_surface  # noqa: E402
from remesh.topology import is_closed_manifold  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def _load(fn: str) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.load(fn, process=False, force="mesh")
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def _simplified(v: np.ndarray, f: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray] | None:
    import fast_simplification

    if len(f) <= n:
        return v, f
    v2, f2 = fast_simplification.simplify(v, f, 1.0 - n / len(f))
    v2, f2 = np.asarray(v2, dtype=np.float64), np.asarray(f2, dtype=np.int64)
    return (v2, f2) if is_closed_manifold(f2) else None


def input_sets(n_meshes: int) -> list[tuple[str, int, list[tuple[np.ndarray, np.ndarray]]]]:
    """``(name, base faces, meshes)``: 1.5k-face sets -> base 256, 5k-face sets -> base 96."""
    sets = []
    torus = trimesh.creation.torus(1.0, 0.35, major_sections=48, minor_sections=16)
    sphere = trimesh.creation.icosphere(subdivisions=4)
    gen15 = [(np.asarray(torus.vertices), np.asarray(torus.faces, dtype=np.int64))]
    gen5 = [(np.asarray(sphere.vertices), np.asarray(sphere.faces, dtype=np.int64))]
    sets.append(("torus 1.5k -> 256", 256, gen15))
    sets.append(("icosphere 5k -> 96", 96, gen5))
    hs = [fn for fn in sorted(glob.glob(str(DATA / "human_seg/meshes/*.obj"))) if "scape" not in fn]
    if hs:
        meshes = [_load(fn) for fn in hs[:: max(len(hs) // n_meshes, 1)][:n_meshes]]
        sets.append(("human_seg 1.5k -> 256", 256, meshes))
    psb = sorted(glob.glob(str(DATA / "psb/meshes/*.off")))
    if psb:
        meshes = [_simplified(*_load(fn), 5000) for fn in psb[:: max(len(psb) // n_meshes, 1)]]
        sets.append(("psb (QEM to 5k) -> 96", 96, [m for m in meshes if m][:n_meshes]))
    return sets


def quality(v: np.ndarray, f: np.ndarray, verts: np.ndarray, faces: np.ndarray) -> tuple:
    """``(hausdorff %, mean %, flipped % vs closest input face)`` of the remeshed surface."""
    fine = trimesh.Trimesh(v, f, process=False)
    out = trimesh.Trimesh(verts, faces, process=False)
    diag = float(np.linalg.norm(fine.extents))
    pts_in = fine.sample(5000, seed=0)
    pts_out = out.sample(5000, seed=0)
    d_in = trimesh.proximity.closest_point(out, pts_in)[1]
    d_out, tri = trimesh.proximity.closest_point(fine, out.triangles_center)[1:]
    d_out2 = trimesh.proximity.closest_point(fine, pts_out)[1]
    flip = np.einsum("ij,ij->i", out.face_normals, fine.face_normals[tri]) < 0
    haus = max(d_in.max(), d_out.max(), d_out2.max()) / diag * 100
    return haus, np.concatenate([d_in, d_out2]).mean() / diag * 100, flip.mean() * 100


def cold_first_call() -> dict:
    """Time of the first decimate + remesh_surface in a fresh interpreter (cache warm on disk)."""
    code = (
        "import time; t0 = time.perf_counter()\n"
        "import numpy as np, trimesh\n"
        "from remesh.maps import decimate; from remesh.subdivide import remesh_surface\n"
        "t1 = time.perf_counter()\n"
        "m = trimesh.creation.icosphere(subdivisions=4)\n"
        "p = decimate(np.asarray(m.vertices), np.asarray(m.faces), 96)\n"
        "remesh_surface(p, 3)\n"
        "t2 = time.perf_counter()\n"
        "import json; print(json.dumps({'import_s': t1 - t0, 'first_call_s': t2 - t1}))\n"
    )
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res["process_s"] = time.perf_counter() - t
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", type=int, default=8, help="meshes per data set")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--depth", type=int, default=3)
    args = ap.parse_args()
    t = time.perf_counter()
    warmup()
    print(f"warmup (compile or cache load): {time.perf_counter() - t:.2f} s")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"python {platform.python_version()}")  # fmt: skip
    cold = [cold_first_call() for _ in range(3)]
    imp, first, proc = (
        np.median([c[k] for c in cold]) for k in ("import_s", "first_call_s", "process_s")
    )
    print(f"cold process (median of 3): import {imp:.2f} s, first decimate(5k->96) + "
          f"remesh_surface(depth 3) {first:.3f} s, whole process {proc:.2f} s")  # fmt: skip
    print()
    head = (
        "| input | n | faces | base med/max | decimate ms med | p90 | remesh_surface ms med "
        "| Hausdorff % med/max | mean % | flips(fold) % med/max | flips(closest) % med |"
    )
    print(head)
    print("|---" * (head.count("|") - 1) + "|")
    for name, base, meshes in input_sets(args.meshes):
        rows = []
        for v, f in meshes:
            for seed in range(args.seeds):
                t0 = time.perf_counter()
                p = decimate(v, f, base, seed=seed)
                t1 = time.perf_counter()
                rep: dict = {}
                verts, levels = remesh_surface(p, args.depth, report=rep)
                t2 = time.perf_counter()
                haus, mean, flip_cp = quality(v, f, verts, levels[-1])
                fold = rep["flipped"] / len(levels[-1]) * 100
                rows.append((len(f), p.n_base_faces, (t1 - t0) * 1e3, (t2 - t1) * 1e3,
                             haus, mean, fold, flip_cp))  # fmt: skip
        r = np.array(rows)
        med = np.median(r, axis=0)
        print(f"| {name} | {len(r)} | {med[0]:.0f} | {med[1]:.0f}/{r[:, 1].max():.0f} "
              f"| {med[2]:.1f} | {np.percentile(r[:, 2], 90):.1f} | {med[3]:.1f} "
              f"| {med[4]:.2f}/{r[:, 4].max():.2f} | {med[5]:.3f} "
              f"| {med[6]:.2f}/{r[:, 6].max():.2f} | {med[7]:.2f} |")  # fmt: skip


if __name__ == "__main__":
    main()
