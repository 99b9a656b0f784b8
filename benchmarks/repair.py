"""Front of the pipeline: median wall time of load / repair / simplify on psb meshes by size,
the QEM failure rate, and the outcome of every test_meshes/*.obj.

    python benchmarks/repair.py [--repeats 5] [--per-bin 3] [--all-psb]

Reads ../shared/data (never copies it). Times are wall-clock medians over ``--repeats`` runs in
one warm process (numba of the collapse fallback compiled before timing).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

# benchmarks/remesh.py would shadow the remesh package when this runs as a script
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

from remesh.config import RemeshConfig  # noqa: E402
from remesh.errors import MeshError  # noqa: E402
from remesh.io import load  # noqa: E402
from remesh.repair import repair  # noqa: E402
from remesh.simplify import simplify  # noqa: E402
from remesh.topology import genus  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
BINS = [(0, 5_000), (5_000, 12_000), (12_000, 25_000), (25_000, 40_000), (40_000, 60_000)]


def _median_time(fn, repeats: int):
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def _face_count(path: Path) -> int:
    with open(path) as fh:
        first = fh.readline().split()
        counts = first[1:] if len(first) > 1 else fh.readline().split()
    return int(counts[1])


def bench_psb(repeats: int, per_bin: int, all_psb: bool, target: int) -> None:
    paths = sorted((DATA / "psb" / "meshes").glob("*.off"))
    sizes = {p: _face_count(p) for p in paths}
    print(f"\n## psb: median seconds over {repeats} runs (simplify target {target} faces)\n")
    print("| faces in | mesh | load | repair | simplify | method | faces out |")
    print("|---:|---|---:|---:|---:|---|---:|")
    rows = []
    for lo, hi in BINS:
        in_bin = [p for p in paths if lo <= sizes[p] < hi]
        step = max(1, len(in_bin) // max(per_bin, 1))
        for p in in_bin[::step][:per_bin]:
            data = p.read_bytes()
            t_load, (v, f) = _median_time(lambda d=data: load(d, "off"), repeats)
            t_rep, rep = _median_time(lambda v=v, f=f: repair(v, f, RemeshConfig()), repeats)
            t_simp, s = _median_time(
                lambda r=rep: simplify(r.vertices, r.faces, target), max(1, repeats // 2)
            )
            rows.append((len(f), t_load, t_rep, t_simp))
            print(
                f"| {len(f)} | {p.stem} | {t_load:.3f} | {t_rep:.3f} | {t_simp:.3f} | "
                f"{s.method} | {len(s.faces)} |"
            )
    if all_psb:
        methods: dict[str, int] = {}
        for p in paths:
            v, f = load(p.read_bytes(), "off")
            rep = repair(v, f)
            m = simplify(rep.vertices, rep.faces, target).method
            methods[m] = methods.get(m, 0) + 1
        n = methods.get("qem", 0) + methods.get("collapse", 0)
        print(
            f"\nQEM verification failures (all {len(paths)} psb meshes -> {target} faces): "
            f"{methods.get('collapse', 0)} / {n} = {100 * methods.get('collapse', 0) / n:.1f}% "
            f"fell back to edge collapse; methods {methods}"
        )


def bench_reconstruction(repeats: int) -> None:
    """Open meshes: psb meshes with the top 30% of their faces (by centroid z) removed."""
    print(f"\n## reconstruction of open meshes: median seconds over {repeats} runs\n")
    print("| mesh | open faces | repair (reconstruct) | faces out | genus | steps |")
    print("|---|---:|---:|---:|---:|---:|")
    paths = sorted((DATA / "psb" / "meshes").glob("*.off"))
    sizes = {p: _face_count(p) for p in paths}
    for want in (5_000, 20_000, 28_000, 50_000):
        p = min(paths, key=lambda q: abs(0.7 * sizes[q] - want))
        v, f = load(p.read_bytes(), "off")
        z = v[f].mean(axis=1)[:, 2]
        f = f[z < np.quantile(z, 0.7)]
        t, rep = _median_time(lambda v=v, f=f: repair(v, f, RemeshConfig()), repeats)
        print(
            f"| {p.stem} | {len(f)} | {t:.2f} ({'yes' if rep.reconstructed else 'no'}) | "
            f"{len(rep.faces)} | {genus(rep.faces)} | {len(rep.steps)} |"
        )


def bench_test_meshes(target: int) -> None:
    print("\n## test_meshes: outcome of repair (one run each)\n")
    print("| mesh | faces in | outcome | seconds | faces out | genus | simplify | steps |")
    print("|---|---:|---|---:|---:|---:|---|---|")
    for p in sorted((DATA / "test_meshes").glob("*.obj")):
        v, f = load(p.read_bytes(), "obj")
        t = time.perf_counter()
        try:
            rep = repair(v, f, RemeshConfig())
        except MeshError as e:
            dt = time.perf_counter() - t
            print(f"| {p.stem} | {len(f)} | {type(e).__name__}: {e} | {dt:.2f} | | | | |")
            continue
        dt = time.perf_counter() - t
        outcome = (
            "reconstructed" if rep.reconstructed else ("repaired" if rep.steps else "unchanged")
        )
        s = simplify(rep.vertices, rep.faces, target)
        steps = "; ".join(rep.steps) if rep.steps else "-"
        print(
            f"| {p.stem} | {len(f)} | {outcome} | {dt:.2f} | {len(rep.faces)} | "
            f"{genus(rep.faces)} | {s.method} | {steps} |"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--per-bin", type=int, default=3)
    ap.add_argument("--target", type=int, default=4000)
    ap.add_argument("--all-psb", action="store_true", help="QEM failure rate over all of psb")
    args = ap.parse_args()
    if not DATA.is_dir():
        raise SystemExit(f"{DATA} not present")
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"python {platform.python_version()}, numpy {np.__version__}"
    )
    # warm-up: numba compile / cache load of the collapse fallback, fast-simplification import
    from remesh.maps import decimate

    wv, wf = load(sorted((DATA / "psb" / "meshes").glob("*.off"))[0].read_bytes(), "off")
    decimate(wv, wf, 2000, record=False)
    simplify(wv, wf, 2000)
    bench_psb(args.repeats, args.per_bin, args.all_psb, args.target)
    bench_reconstruction(max(1, args.repeats // 2))
    bench_test_meshes(args.target)


if __name__ == "__main__":
    main()
