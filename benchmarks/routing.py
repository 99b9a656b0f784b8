"""Where the default segmentation (``POST /v1/segment`` without ``?model=``) sends each kind of
shape: a table of routed model (or ``none``: 422 no-part-model) per folder, and per class
where the folder has a ``labels.csv``, through the service's own job path (``run_job`` with
``ModelRegistry.segment_candidates``; one remeshing, seed 0, as uploaded or ``--turn so3``).

    python -m benchmarks.routing [--models models] [--turn none|so3] [--workers 2] \\
        FOLDER[:SPLIT.json] ...

``FOLDER`` holds ``meshes/`` (or the mesh files themselves); ``FOLDER:SPLIT.json`` takes the
split's ``val`` shapes only. Each row also gives the median of
every candidate's ``ood_ratio`` (score over threshold: at most 1 is in its distribution).
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import os
import platform
import statistics
from collections import Counter, defaultdict
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path


@functools.cache
def _candidates(models: str) -> tuple:
    """The registry's routing candidates, loaded (and validated) once per worker process."""
    from service.jobs import RouteCandidate
    from service.registry import ModelRegistry

    reg = ModelRegistry.load(models)
    return reg, tuple(RouteCandidate(e.name, str(e.path), e.manifest)
                      for e in reg.segment_candidates())


def _route_one(models: str, path: str, turn: str) -> dict:
    from evaluation.calibration import turned_upload
    from remesh.errors import MeshError, NoPartModelError
    from service.jobs import make_job, run_job

    reg, cands = _candidates(models)
    data, ext = turned_upload(Path(path), turn, Path(path).stem)
    job = make_job(reg.entries[cands[0].model], "segment", data, ext, candidates=cands)
    try:
        res = run_job(job)
        return {"to": res.model, "ratios": {c["model"]: c["ood_ratio"]
                                           for c in res.routing["candidates"]}}
    except NoPartModelError as e:
        return {"to": "none", "ratios": {c["model"]: c["ood_ratio"]
                                         for c in e.routing["candidates"]}}
    except MeshError as e:
        return {"to": f"error: {type(e).__name__}", "ratios": {}}


def _shapes(spec: str) -> tuple[str, list[Path], dict[str, str]]:
    folder, _, split = spec.partition(":")
    root = Path(folder)
    where = root / "meshes" if (root / "meshes").is_dir() else root  # test_meshes: files in it
    meshes = sorted(p for p in where.iterdir() if p.is_file() and p.suffix != ".csv")
    if split:
        keep = {str(i) for i in json.loads(Path(split).read_text())["val"]}
        meshes = [p for p in meshes if p.stem in keep]
    classes: dict[str, str] = {}
    if (root / "labels.csv").is_file():
        with open(root / "labels.csv", newline="") as f:
            classes = {r["id"]: r["class"] for r in csv.DictReader(f)}
    return (f"{root.parent.name}/{root.name}" if root.parent.name == "coseg" else root.name,
            meshes, classes)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+")
    ap.add_argument("--models", default="models")
    ap.add_argument("--turn", default="none", choices=("none", "axis", "so3"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--by-class", action="store_true", help="a row per class of labels.csv")
    args = ap.parse_args()
    from service.registry import ModelRegistry

    names = [e.name for e in ModelRegistry.load(args.models).segment_candidates()]
    print(f"# python -m benchmarks.routing {' '.join(args.folders)} --turn {args.turn}")
    print(f"# {platform.node()} {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores; candidates: {', '.join(names)}")
    cols = [*names, "none"]
    print("| shapes | n | " + " | ".join(f"to {c}" for c in cols)
          + " | " + " | ".join(f"median ratio {c}" for c in names) + " |")
    print("|---|---|" + "---|" * (2 * len(names) + 1))
    ctx = get_context("spawn")
    with ProcessPoolExecutor(args.workers, mp_context=ctx) as pool:
        for spec in args.folders:
            label, meshes, classes = _shapes(spec)
            futs = {pool.submit(_route_one, args.models, str(p), args.turn): p for p in meshes}
            rows: dict[str, list[dict]] = defaultdict(list)
            for fut in as_completed(futs):
                p = futs[fut]
                key = f"{label} {classes[p.stem]}" if args.by_class and classes else label
                rows[key].append(fut.result())
            for key in sorted(rows):
                got = rows[key]
                to = Counter(r["to"] for r in got)
                med = [statistics.median([r["ratios"][n] for r in got if n in r["ratios"]] or
                                         [float("nan")]) for n in names]
                other = sum(v for k, v in to.items() if k not in cols)
                print(f"| {key} | {len(got)} | " + " | ".join(str(to.get(c, 0)) for c in cols)
                      + " | " + " | ".join(f"{m:.2f}" for m in med) + " |"
                      + (f" ({other} failed)" if other else ""))


if __name__ == "__main__":
    main()
