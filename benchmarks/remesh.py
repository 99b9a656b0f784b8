"""Remeshing benchmark: median time per stage and quality, over input sizes and datasets.

    python benchmarks/remesh.py [--data ../shared/data] [--repeats 3] [--psb-count 20] [--cold]
    python benchmarks/remesh.py --shapedb [--limit N] [--rows OUT.jsonl]   # real-world table
    python benchmarks/remesh.py --psb-folds [--psb-step 1] [--no-fold-retry]   # flipped faces

Prints one table of timings (warm process: every kernel compiled / loaded from cache before timing),
one of quality (Hausdorff and mean distance to the input as % of the bounding-box diagonal, share
of flipped faces, minimum angle), and with ``--cold`` the first-call time in a fresh process.

``--shapedb`` remeshes every mesh of ``shapedb/`` (real-world, multi-part, open, messy) once at
base 96 / depth 3 and prints the success rate, total time (median, 95th percentile) and the
two-sided distance to the *whole* input (median, 90th percentile), overall and by strategy.
``--no-fold-retry`` / ``--no-tiny-edge-chart`` run it with ``RemeshConfig.fold_retry`` /
``tiny_edge_chart`` off (the remesher before them).

``--psb-folds`` remeshes every 6th psb mesh (42, the set of ``tests/test_datasets.py``) at base
96 / depth 3 (``--psb-step 1``: all of psb) and prints each mesh over 1% flipped faces against
the input, with the medians.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from remesh.config import LATER_FEATURES, RemeshConfig  # noqa: E402
from remesh.features import hierarchy_features  # noqa: E402
from remesh.io import load  # noqa: E402
from remesh.pipeline import STAGES, remesh_mesh  # noqa: E402
from remesh.quality import remesh_quality  # noqa: E402

COLUMNS = (*STAGES, "features", "total")


def _cases(data: Path, psb_count: int) -> list[tuple[str, Path, RemeshConfig]]:
    """Named inputs: psb meshes closest to 5k/20k/50k faces, a human_seg mesh, a psb sample."""
    psb = sorted((data / "psb" / "meshes").glob("*.off"), key=lambda p: int(p.stem))
    sizes = {p: _face_count(p) for p in psb}
    cases = []
    hs = sorted((data / "human_seg" / "meshes").glob("*.obj"))
    if hs:
        cases.append(("human_seg 1.5k", hs[0], RemeshConfig(base_faces=256, depth=3)))
    for target in (5_000, 20_000, 50_000):
        p = min(sizes, key=lambda q: abs(sizes[q] - target))
        cases.append((f"psb {sizes[p] // 1000}k (#{p.stem})", p, RemeshConfig(base_faces=96)))
    step = max(1, len(psb) // max(psb_count, 1))
    for p in psb[::step][:psb_count]:
        cases.append((f"psb sample #{p.stem} {sizes[p] // 1000}k", p, RemeshConfig(base_faces=96)))
    return cases


def _face_count(path: Path) -> int:
    with open(path) as f:
        header = f.readline().strip()
        counts = header[3:].split() if len(header) > 3 else f.readline().split()
    return int(counts[1])


def run_case(path: Path, config: RemeshConfig, repeats: int) -> tuple[dict, object, int]:
    data = path.read_bytes()
    runs = []
    result = vertices = faces = None
    for r in range(repeats):
        t0 = time.perf_counter()
        vertices, faces = load(data, path.suffix[1:])
        t_load = time.perf_counter() - t0
        result = remesh_mesh(vertices, faces, config.__class__(**{**config.__dict__, "seed": r}))
        t1 = time.perf_counter()
        hierarchy_features(result.hierarchy)
        t_feat = time.perf_counter() - t1
        timings = dict(result.report.timings, load=t_load, features=t_feat)
        timings["total"] = sum(timings[c] for c in COLUMNS[:-1])
        runs.append(timings)
    med = {c: statistics.median(r[c] for r in runs) for c in COLUMNS}
    h = result.hierarchy
    q = remesh_quality(vertices, faces, h.vertices, h.faces[-1])
    return med, (q, result.report), len(faces)


def cold_start(path: Path, config: RemeshConfig) -> float:
    code = (
        "import time,sys; t=time.perf_counter();"
        "from remesh.io import load_path; from remesh.pipeline import remesh_mesh;"
        "from remesh.features import hierarchy_features; from remesh.config import RemeshConfig;"
        f"v,f=load_path({str(path)!r});"
        f"r=remesh_mesh(v,f,RemeshConfig(base_faces={config.base_faces},depth={config.depth}));"
        "hierarchy_features(r.hierarchy); print(time.perf_counter()-t)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    return float(out.stdout.strip().splitlines()[-1]) if out.returncode == 0 else float("nan")


def shapedb_row(path: Path, config: RemeshConfig) -> dict:
    """One real-world mesh: remesh once (warm), time it, measure it against the whole input."""
    row: dict = {"name": path.stem, "class": path.stem.split("__")[0]}
    t0 = time.perf_counter()
    try:
        vertices, faces = load(path.read_bytes(), path.suffix[1:])
        row["faces_in"] = int(len(faces))
        result = remesh_mesh(vertices, faces, config)
        hierarchy_features(result.hierarchy)
    except Exception as e:  # a typed error is a result too: the table counts them
        row.update(status="error", error=type(e).__name__, message=str(e)[:200],
                   seconds=time.perf_counter() - t0)
        return row
    row["seconds"] = time.perf_counter() - t0
    rep, h = result.report, result.hierarchy
    q = remesh_quality(vertices, faces, h.vertices, h.faces[-1])
    strategies = sorted({p["strategy"] for p in rep.parts if p["kept"]})
    row.update(
        status="ok", base_faces=rep.base_faces, parts=rep.n_parts,
        parts_dropped=sum(not p["kept"] for p in rep.parts), area_kept=rep.area_kept,
        reconstructed=rep.reconstructed, strategies=strategies,
        hausdorff_pct=q.hausdorff_pct, mean_pct=q.mean_pct,
        # folded against the repaired surface (the remesher's own check; an open input has no
        # outside, so the input-normal test of remesh_quality says little there)
        flipped_pct=100 * rep.flipped_faces / rep.faces,
        flipped_vs_input_pct=100 * q.flipped_share, faces=rep.faces,
        retried=(rep.fold_retry or {}).get("kept"),
    )  # fmt: skip
    return row


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def _features(config: RemeshConfig) -> str:
    """The later remesher features of ``config``, as the tables' headers name them."""
    return (f"fold retry: {'on' if config.fold_retry else 'off'}, "
            f"tiny-edge chart: {'on' if config.tiny_edge_chart else 'off'}, "
            f"input fold retry: {'on' if config.input_fold_retry else 'off'}")  # fmt: skip


def shapedb_table(
    data: Path, limit: int | None, rows_out: Path | None, open_parts: str = "double",
    **features: bool,
) -> None:
    root = data / "shapedb" / "meshes"
    paths = sorted(root.glob("*.ply"))
    if limit:
        paths = paths[:: max(1, len(paths) // limit)][:limit]
    config = RemeshConfig(base_faces=96, depth=3, open_parts=open_parts, **features)
    shapedb_row(paths[0], config)  # warm every kernel before timing
    rows = []
    out = rows_out.open("w") if rows_out else None
    for i, p in enumerate(paths):
        rows.append(shapedb_row(p, config))
        if out:
            out.write(json.dumps(rows[-1]) + "\n")
            out.flush()
        if (i + 1) % 50 == 0:
            print(f"  {i + 1}/{len(paths)}", file=sys.stderr, flush=True)
    ok = [r for r in rows if r["status"] == "ok"]
    errors: dict[str, int] = {}
    for r in rows:
        if r["status"] != "ok":
            errors[r["error"]] = errors.get(r["error"], 0) + 1
    print(f"\nshapedb, base 96 / depth 3, open parts: {open_parts}, {_features(config)}, one seed: "
          f"{len(ok)}/{len(rows)} remeshed "
          f"({100 * len(ok) / max(len(rows), 1):.1f}%); typed errors: {errors or 'none'}")
    groups = {
        "all": ok,
        "one part": [r for r in ok if r["parts"] == 1 and not r["reconstructed"]],
        "several parts": [r for r in ok if r["parts"] > 1 and not r["reconstructed"]],
        "with doubled parts": [r for r in ok if "doubled" in r["strategies"]],
        "reconstructed": [r for r in ok if r["reconstructed"]],
    }
    print(f"{'meshes':20s} {'n':>5s} {'t p50':>7s} {'t p95':>7s} {'H p50%':>7s} {'H p90%':>7s} "
          f"{'mean p50%':>9s} {'kept p10':>8s} {'base p50':>8s} {'base p90':>8s} "
          f"{'parts p50':>9s} {'fold p50%':>9s} {'retried%':>8s} {'kept%':>6s}")
    for name, g in groups.items():
        if not g:
            continue
        t = [r["seconds"] for r in g]
        hd = [r["hausdorff_pct"] for r in g]
        print(f"{name:20s} {len(g):5d} {_pct(t, 50):7.3f} {_pct(t, 95):7.3f} {_pct(hd, 50):7.2f} "
              f"{_pct(hd, 90):7.2f} {_pct([r['mean_pct'] for r in g], 50):9.3f} "
              f"{_pct([r['area_kept'] for r in g], 10):8.3f} "
              f"{_pct([r['base_faces'] for r in g], 50):8.0f} "
              f"{_pct([r['base_faces'] for r in g], 90):8.0f} "
              f"{_pct([r['parts'] for r in g], 50):9.0f} "
              f"{_pct([r['flipped_pct'] for r in g], 50):9.2f} "
              f"{100 * np.mean([r['retried'] is not None for r in g]):8.1f} "
              f"{100 * np.mean([r['retried'] == 'retry' for r in g]):6.1f}")
    worst = sorted(ok, key=lambda r: -r["hausdorff_pct"])[:8]
    print("largest Hausdorff: "
          + ", ".join(f"{r['name']} {r['hausdorff_pct']:.1f}%" for r in worst))


def psb_folds_table(data: Path, step: int = 6, **features: bool) -> None:
    paths = sorted((data / "psb" / "meshes").glob("*.off"))[::step]
    config = RemeshConfig(base_faces=96, depth=3, **features)
    rows = []
    for i, p in enumerate(paths):
        vertices, faces = load(p.read_bytes(), "off")
        t0 = time.perf_counter()
        result = remesh_mesh(vertices, faces, config)
        seconds = time.perf_counter() - t0
        h = result.hierarchy
        q = remesh_quality(vertices, faces, h.vertices, h.faces[-1], samples=10000)
        rows.append((p.stem, q, seconds, h.base_faces, result.report.fold_retry))
        if i == 0:  # the first call compiled the kernels: time it again, warm
            t0 = time.perf_counter()
            remesh_mesh(vertices, faces, config)
            rows[-1] = (*rows[-1][:2], time.perf_counter() - t0, *rows[-1][3:])
    every = "every mesh" if step == 1 else f"every {step}th mesh"
    print(f"\npsb, {every} ({len(rows)}), base 96 / depth 3, {_features(config)}")
    print(f"{'mesh':>6s} {'flip%':>7s} {'hausd%':>7s} {'base':>5s} {'secs':>6s} retry")
    for name, q, secs, base, retry in rows:
        if q.flipped_share > 0.01:
            print(f"{name:>6s} {100 * q.flipped_share:7.2f} {q.hausdorff_pct:7.2f} {base:5d} "
                  f"{secs:6.2f} {(retry or {}).get('kept', '-')}")
    hd = [q.hausdorff_pct for _, q, *_ in rows]
    print(f"over 1% flipped: {sum(q.flipped_share > 0.01 for _, q, *_ in rows)} of {len(rows)}; "
          f"retried {sum(r[4] is not None for r in rows)}; "
          f"median flipped {100 * np.median([q.flipped_share for _, q, *_ in rows]):.2f}%; "
          f"Hausdorff p50 {_pct(hd, 50):.2f}% p90 {_pct(hd, 90):.2f}% max {max(hd):.2f}%; "
          f"mean p50 {np.median([q.mean_pct for _, q, *_ in rows]):.3f}%; "
          f"time p50 {np.median([r[2] for r in rows]):.2f} s max {max(r[2] for r in rows):.2f} s; "
          f"base p50 {_pct([r[3] for r in rows], 50):.0f} p90 {_pct([r[3] for r in rows], 90):.0f} "
          f"max {max(r[3] for r in rows)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--psb-count", type=int, default=10)
    ap.add_argument("--cold", action="store_true", help="also time a first call in a new process")
    ap.add_argument("--shapedb", action="store_true", help="the real-world table (shapedb/)")
    ap.add_argument("--limit", type=int, default=None, help="--shapedb: an even sample of N")
    ap.add_argument("--rows", type=Path, default=None, help="--shapedb: write rows as JSON lines")
    ap.add_argument("--open-parts", default="double", choices=("double", "reconstruct"),
                    help="--shapedb: what becomes of open parts (RemeshConfig.open_parts)")
    ap.add_argument("--psb-folds", action="store_true",
                    help="flipped faces on every 6th psb mesh (the tests' 42)")
    ap.add_argument("--psb-step", type=int, default=6,
                    help="--psb-folds: every Nth psb mesh (6: the 42 of the tests; 1: all)")
    ap.add_argument("--no-fold-retry", action="store_true",
                    help="--shapedb, --psb-folds: RemeshConfig.fold_retry off")
    ap.add_argument("--no-tiny-edge-chart", action="store_true",
                    help="--shapedb, --psb-folds: RemeshConfig.tiny_edge_chart off")
    ap.add_argument("--no-input-fold-retry", action="store_true",
                    help="--shapedb, --psb-folds: RemeshConfig.input_fold_retry off")
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, "
          f"{__import__('os').cpu_count()} cores, python {platform.python_version()}")
    features = {k: not getattr(args, f"no_{k}") for k in LATER_FEATURES}
    if args.psb_folds:
        psb_folds_table(args.data, step=args.psb_step, **features)
        return
    if args.shapedb:
        shapedb_table(args.data, args.limit, args.rows, args.open_parts, **features)
        return
    cases = _cases(args.data, args.psb_count)
    # warm every kernel (numba cache load / compile) before timing
    run_case(cases[0][1], cases[0][2], 1)
    header = f"{'input':34s} {'F_in':>6s} " + " ".join(f"{c[:9]:>9s}" for c in COLUMNS)
    print("\nmedian seconds per stage (warm)\n" + header)
    quality_rows, totals = [], {"psb": [], "human_seg": []}
    for name, path, cfg in cases:
        try:
            med, (q, rep), n_in = run_case(path, cfg, args.repeats)
        except Exception as e:  # report and go on: a benchmark shows failures too
            print(f"{name:34s} FAILED {type(e).__name__}: {e}")
            continue
        print(f"{name:34s} {n_in:6d} " + " ".join(f"{med[c]:9.3f}" for c in COLUMNS))
        totals["human_seg" if name.startswith("human") else "psb"].append(med["total"])
        quality_rows.append((name, q, rep))
    print("\nquality (last repeat)")
    print(f"{'input':34s} {'base':>5s} {'hausd%':>7s} {'mean%':>7s} {'flip%':>7s} {'minang':>7s}")
    for name, q, rep in quality_rows:
        print(f"{name:34s} {rep.base_faces:5d} {q.hausdorff_pct:7.3f} {q.mean_pct:7.3f} "
              f"{100 * q.flipped_share:7.3f} {q.min_angle_deg:7.2f}")
    qs = [q for _, q, _ in quality_rows]
    if qs:
        print(f"\nmedian Hausdorff {np.median([q.hausdorff_pct for q in qs]):.3f}%  "
              f"median mean {np.median([q.mean_pct for q in qs]):.3f}%  "
              f"max flipped {100 * max(q.flipped_share for q in qs):.3f}%")
    for k, v in totals.items():
        if v:
            print(f"median total {k}: {statistics.median(v):.3f} s over {len(v)} inputs")
    if args.cold:
        print("\ncold process, first call (import + compile-cache load + remesh + features)")
        for name, path, cfg in cases[:4]:
            print(f"{name:34s} {cold_start(path, cfg):7.2f} s")


if __name__ == "__main__":
    main()
