"""Batch throughput: ``subdivnet gallery add`` on the local process pool vs on Ray.

Fills a fresh gallery from a folder (default: the 252 meshes of ``../shared/data/psb/meshes``)
with a bundled embedder (``--model``, default ``psb-embedder``), through
:func:`service.gallery.fill.index_folder`: the local pool with 2 processes, Ray with 2
actors and with 1 actor (a private local cluster of 2 CPUs, started once and not timed: a cluster is
long-lived; each run's worker set-up is timed, for both). Runs alternate (local, ray 2, local,
ray 2, ..., then ray 1) so a changing machine load hits both alike; the 1-minute load average
is printed beside each run. The embeddings of the Ray runs are checked to equal the local
run's.

Then the overhead Ray adds per mesh, measured, not guessed: the same job arguments (model
entry, location, settings) and a 128-float answer sent through a 1-actor pool to a job that does
nothing (``round trip``), and through a 2-actor pool (what one driver can absorb: its ceiling).

    python benchmarks/batch.py                      # psb folder, 2 rounds
    python benchmarks/batch.py --limit 40 --rounds 1
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
# this file is called batch.py: keep its folder off sys.path so `import batch` is the package
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(ROOT))
DATA = ROOT.parent / "shared" / "data"


def _noop(entry, location, settings) -> dict:  # noqa: ARG001 - the real job's arguments
    return {"embedding": [0.0] * 128}


def _folder(src: Path, limit: int | None, tmp: Path) -> Path:
    if limit is None:
        return src
    dst = tmp / "meshes"
    dst.mkdir()
    for p in sorted(src.iterdir())[:limit]:
        (dst / p.name).symlink_to(p.resolve())
    return dst


def _run(folder: Path, gallery: str, workers: int, ray: str | None,
         model: str) -> tuple[float, dict, float]:
    from service.gallery.fill import index_folder

    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    counts = index_folder(str(folder) if ray else folder, gallery, model, workers=workers, ray=ray)
    return time.perf_counter() - t0, counts, load


def _embeddings(gallery: str, ids: list[str]) -> dict[str, list[float]]:
    from service.config import Settings
    from service.gallery import open_store

    store = open_store(Settings())
    try:
        return {i: store.get(gallery, i).embedding for i in ids}
    finally:
        store.close()


def _overhead(n: int, model: str) -> tuple[float, float]:
    """(seconds per no-op job through 1 actor, no-op jobs per second through 2 actors)."""
    from batch.ray_runner import RayPool
    from service.config import Settings
    from service.registry import ModelRegistry

    settings = Settings()
    entry = ModelRegistry.load(settings.models_dir).resolve("embed", model)
    jobs = [(i, (entry, f"/data/meshes/{i}.off", settings)) for i in range(n)]
    out = []
    for workers in (1, 2):
        with RayPool("auto", workers) as pool:
            list(pool.imap(_noop, jobs[:20]))  # warm
            t0 = time.perf_counter()
            list(pool.imap(_noop, jobs))
            out.append(time.perf_counter() - t0)
    return out[0] / n, n / out[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--folder", type=Path, default=DATA / "psb" / "meshes")
    ap.add_argument("--limit", type=int, default=None, help="first N meshes only")
    ap.add_argument("--rounds", type=int, default=2, help="local / ray-2 pairs")
    ap.add_argument("--noop-jobs", type=int, default=300)
    ap.add_argument("--model", default="psb-embedder",
                    help="embedding model of the galleries (docs/deploy.md: psb-embedder)")
    args = ap.parse_args()

    from batch.ray_runner import connect

    tmp = Path(tempfile.mkdtemp(prefix="batch-bench-", dir="/tmp"))
    os.environ["SUBDIVNET_MODELS_DIR"] = str(ROOT / "models")
    os.environ["SUBDIVNET_GALLERY_DIR"] = str(tmp / "gallery")
    folder = _folder(args.folder, args.limit, tmp)
    n = sum(1 for p in folder.iterdir() if p.is_file())
    connect("local", 2, temp_dir=str(tmp / "ray"))  # the cluster: started once, not timed

    plan = [("local pool", 2, None), ("ray", 2, "auto")] * args.rounds + [("ray", 1, "auto")]
    rows = []
    for i, (name, workers, ray) in enumerate(plan):
        secs, counts, load = _run(folder, f"g{i}", workers, ray, args.model)
        rows.append((name, workers, secs, counts, load, f"g{i}"))
        print(f"  {name} x{workers}: {secs:.1f} s {counts} load {load:.1f}", flush=True)

    ids = sorted(p.stem for p in folder.iterdir() if p.is_file())
    ref = _embeddings("g0", ids)
    same = all(_embeddings(g, ids) == ref for *_, g in rows[1:])
    per_job, ceiling = _overhead(args.noop_jobs, args.model)

    print(f"\nbatch throughput: gallery add of {n} meshes ({folder}), {args.model}, "
          f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    print(f"{'run':<14}{'workers':>8}{'seconds':>9}{'meshes/s':>10}{'added':>7}{'failed':>7}"
          f"{'load':>6}")
    for name, workers, secs, counts, load, _ in rows:
        print(f"{name:<14}{workers:>8}{secs:>9.1f}{n / secs:>10.2f}{counts['added']:>7}"
              f"{counts['failed']:>7}{load:>6.1f}")
    local = [n / s for name, _, s, *_ in rows if name == "local pool"]
    ray2 = [n / s for name, w, s, *_ in rows if name == "ray" and w == 2]
    ray1 = [n / s for name, w, s, *_ in rows if name == "ray" and w == 1]
    print(f"\nmean meshes/s: local pool x2 {np.mean(local):.2f}, ray x2 {np.mean(ray2):.2f} "
          f"({np.mean(ray2) / np.mean(local):.0%} of local), ray x1 {np.mean(ray1):.2f}")
    print(f"embeddings of every Ray run identical to the local run's: {same}")
    print(f"Ray overhead per mesh (no-op job, real arguments, 1 actor): {per_job * 1e3:.2f} ms; "
          f"one driver absorbs {ceiling:.0f} no-op jobs/s (2 actors)")
    print(f"load average (1 min) at the end: {os.getloadavg()[0]:.1f} "
          "(a 2-thread training job shared the machine)")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
