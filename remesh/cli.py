"""``subdivnet remesh``: remesh a dataset (files or folders) with several seeds, in parallel.

Writes ``OUT/<stem>_s<seed>.npz`` (a :class:`MeshHierarchy`), with ``--save-mesh`` the finest
level as ``OUT/<stem>_s<seed>.obj`` (faces in hierarchy order, vertices as built), and
``OUT/report.json``: one entry per (input, seed) with ``input, seed, status, error, seconds,
base_faces, faces, steps``, and for a remeshed input ``area_kept``, ``reconstructed`` and
``parts`` (one row per part: faces in, area fraction, strategy, base faces, kept or dropped
and why).
``OUT/remesh_config.json`` records the :class:`RemeshConfig` used (without the seed).
Resumable: work whose ``.npz`` exists and whose report entry says "ok" is skipped.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from .config import LATER_FEATURES, RemeshConfig

__all__ = ["register", "remesh_dataset", "expand_inputs", "remesh_one"]

log = logging.getLogger(__name__)


def _suffixes() -> tuple[str, ...]:
    from .io import SUPPORTED_FORMATS  # (trimesh: loaded when a command runs, not for --help)

    return tuple(f".{ext}" for ext in SUPPORTED_FORMATS)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("remesh", help="remesh meshes to Loop subdivision sequence connectivity",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                       description="Remesh every mesh given (files, folders of meshes) with "
                       "each seed; exit status 0 all remeshed, 1 some failed (each reason "
                       "printed, and in OUT/report.json), 2 nothing to do (a missing path).")
    p.add_argument("inputs", nargs="+", help="mesh files or folders of meshes")
    p.add_argument("--base", type=int, default=RemeshConfig.base_faces, help="base faces F_0")
    p.add_argument("--depth", type=int, default=RemeshConfig.depth, help="subdivision depth D")
    p.add_argument("--seeds", type=int, default=1, help="remeshings per input (seeds 0..N-1)")
    p.add_argument("--work-faces", type=int, default=RemeshConfig.work_faces,
                   help="faces the input is simplified to before the base mesh is made")
    p.add_argument("--timeout", type=float, default=RemeshConfig.timeout_s,
                   help="seconds per remesh")
    p.add_argument("--no-fold-retry", action="store_true",
                   help="never remesh again at twice the base when the output folds "
                        "(RemeshConfig.fold_retry; the remesher before it)")
    p.add_argument("--no-tiny-edge-chart", action="store_true",
                   help="never flatten a tiny edge's patch with the fallback chart "
                        "(RemeshConfig.tiny_edge_chart; the remesher before it)")
    p.add_argument("--no-input-fold-retry", action="store_true",
                   help="trigger and choose the fold retry by the remesher's own check only, "
                        "one retry (RemeshConfig.input_fold_retry; the remesher before it)")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="processes (this machine's cores)")
    p.add_argument("--save-mesh", action="store_true", help="also write the finest level as OBJ")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run on a Ray cluster (auto | local | ray://host:10001); inputs may "
                   "then be URIs (docs/deploy.md)")
    p.set_defaults(handler=_main)


def expand_inputs(inputs: list[str]) -> list[Path | str]:
    """Files as given, folders expanded to their mesh files (sorted by name); a URI
    (``s3://...``, ``file://...``: :mod:`batch.uris`) stays a string."""
    out: list[Path | str] = []
    suffixes = _suffixes()
    for item in inputs:
        if "://" in str(item):
            from batch.uris import list_files

            suffix = Path(str(item)).suffix.lower()
            out += [item] if suffix in suffixes else list_files(item, suffixes)
            continue
        p = Path(item)
        if not p.exists():
            raise FileNotFoundError(f"no such file or folder: {p}")
        if p.is_dir():
            out += sorted(q for q in p.iterdir() if q.suffix.lower() in suffixes)
        else:
            out.append(p)
    return out


def _out_stem(path: Path, seed: int) -> str:
    return f"{path.stem}_s{seed}"


def remesh_one(path: str, seed: int, config: RemeshConfig, out: str, save_mesh: bool) -> dict:
    """Remesh one input with one seed and write its outputs under ``out``: the per-item job of
    ``subdivnet remesh``, local or on Ray (:func:`batch.executor.executor`). ``path`` may be a
    URI (:mod:`batch.uris`): it is copied here first and the outputs put back under ``out``
    (a folder every Ray node sees). Never raises: errors are the entry's."""
    from batch.uris import is_uri, local_copy, put_file

    if not is_uri(path):
        return _remesh_file(path, seed, config, out, save_mesh)
    import tempfile

    with local_copy(path) as local, tempfile.TemporaryDirectory(prefix="subdivnet-") as tmp:
        entry = _remesh_file(local, seed, config, tmp, save_mesh)
        entry["input"] = path
        for f in sorted(Path(tmp).glob(f"{_out_stem(Path(local), seed)}.*")):
            put_file(str(f), str(Path(out) / f.name))
    return entry


def _remesh_file(path: str, seed: int, config: RemeshConfig, out: str, save_mesh: bool) -> dict:
    from dataclasses import replace

    from .errors import MeshError
    from .io import load_path, save_obj
    from .pipeline import remesh_mesh

    if logging.getLogger().getEffectiveLevel() > logging.DEBUG:
        logging.getLogger("remesh").setLevel(logging.WARNING)
    entry: dict[str, Any] = {"input": str(path), "seed": seed, "status": "ok", "error": None}
    t0 = time.monotonic()
    try:
        vertices, faces = load_path(path)
        result = remesh_mesh(vertices, faces, replace(config, seed=seed))
        stem = Path(out) / _out_stem(Path(path), seed)
        result.hierarchy.save(f"{stem}.npz")
        if save_mesh:
            save_obj(f"{stem}.obj", result.hierarchy.vertices, result.hierarchy.faces[-1])
        rep = result.report.as_dict()  # the report's fields, all typed (RemeshReport)
        entry.update({k: rep[k] for k in _ENTRY_FIELDS})
    except MeshError as e:
        entry.update(status="error", error={"type": type(e).__name__, "message": str(e)})
    except Exception as e:  # a bug, not a user error: record it, keep the batch going
        log.exception("unexpected failure on %s seed %d", path, seed)
        entry.update(status="error", error={"type": type(e).__name__, "message": str(e)})
    entry["seconds"] = time.monotonic() - t0
    entry.setdefault("base_faces", None)
    entry.setdefault("faces", None)
    entry.setdefault("steps", [])
    return entry


#: the :class:`remesh.pipeline.RemeshReport` fields a ``report.json`` entry keeps
_ENTRY_FIELDS = ("base_faces", "faces", "steps", "timings", "flipped_faces", "fold_retry",
                 "reconstructed", "area_kept", "parts")


def _write_report(path: Path, entries: dict[tuple[str, int], dict]) -> None:
    tmp = path.with_suffix(".json.tmp")
    rows = sorted(entries.values(), key=lambda e: (e["input"], e["seed"]))
    tmp.write_text(json.dumps(rows, indent=1))
    os.replace(tmp, path)


def _load_report(path: Path) -> dict[tuple[str, int], dict]:
    if not path.exists():
        return {}
    try:
        rows = json.loads(path.read_text())
    except json.JSONDecodeError:
        log.warning("ignoring unreadable %s", path)
        return {}
    return {(r["input"], int(r["seed"])): r for r in rows}


def remesh_dataset(
    inputs: list[Path | str],
    out: Path,
    config: RemeshConfig,
    seeds: int,
    workers: int,
    save_mesh: bool = False,
    progress: bool = True,
    ray: str | None = None,
) -> list[dict]:
    """Remesh every (input, seed) not already done; returns the full report. ``ray``: a Ray
    cluster address (``auto``, ``local``, ...) to run the jobs on instead of local processes
    (``workers`` actors). A job that crashes or hangs its worker is tried once more, then its
    entry is the executor's typed failure (``WorkerCrashedError`` / ``BatchTimeoutError``)."""
    out.mkdir(parents=True, exist_ok=True)
    # the settings every file of this folder was made with (training records them in its model)
    settings = {**asdict(config), "seeds": seeds}
    (out / "remesh_config.json").write_text(json.dumps(settings, indent=1))
    report_path = out / "report.json"
    entries = _load_report(report_path)
    todo: list[tuple[str, int]] = []
    for path in inputs:
        for seed in range(seeds):
            key = (str(path), seed)
            done = entries.get(key, {}).get("status") == "ok"
            if done and (out / f"{_out_stem(Path(path), seed)}.npz").exists():
                continue
            todo.append(key)
    from batch.executor import executor, hard_limit_s

    from .pipeline import warmup

    last_write = time.monotonic()
    jobs = ((key, (key[0], key[1], config, str(out), save_mesh)) for key in todo)
    with executor(ray, workers, init=warmup, timeout_s=hard_limit_s(config.timeout_s),
                  name="remesh") as pool:
        for key, entry in pool.imap(remesh_one, jobs, progress="remesh" if progress else None,
                                    total=len(todo)):
            if not isinstance(entry, dict):  # a TaskFailure: crashed or hung its worker twice
                entry = {"input": key[0], "seed": key[1], "status": "error",
                         "error": entry.row(), "seconds": None, "base_faces": None,
                         "faces": None, "steps": []}
            entries[key] = entry
            if time.monotonic() - last_write > 2.0:
                _write_report(report_path, entries)
                last_write = time.monotonic()
    _write_report(report_path, entries)
    return sorted(entries.values(), key=lambda e: (e["input"], e["seed"]))


def _main(args: argparse.Namespace) -> int:
    if not args.verbose:  # per-mesh library logs would drown the progress bar
        logging.getLogger("remesh").setLevel(logging.WARNING)
    config = RemeshConfig(
        base_faces=args.base, depth=args.depth, work_faces=max(args.work_faces, args.base),
        timeout_s=args.timeout,
        **{k: not getattr(args, f"no_{k}") for k in LATER_FEATURES},  # --no-fold-retry, ...
    )
    try:
        inputs = expand_inputs(args.inputs)
    except (OSError, ValueError) as e:  # a URI that cannot be listed
        log.error("%s", e)
        return 2
    if args.ray is None and any(isinstance(p, str) for p in inputs):
        log.error("URI inputs (%s) need --ray", args.inputs)
        return 2
    if not inputs:
        log.error("no mesh files found in %s", args.inputs)
        return 2
    from batch.executor import BatchSetupError

    try:
        rows = remesh_dataset(inputs, args.out, config, args.seeds, args.workers,
                              args.save_mesh, ray=args.ray)
    except BatchSetupError as e:  # --ray: no cluster there, a worker that cannot start
        log.error("%s", e)
        return 2
    ok = sum(r["status"] == "ok" for r in rows)
    for r in rows:  # each failure's reason, not only a count (also in OUT/report.json)
        if r["status"] != "ok":
            err = r.get("error") or {}
            log.error("failed: %s seed %s: %s: %s", r["input"], r["seed"], err.get("type"),
                      err.get("message"))
    log.info("remeshed %d/%d (%s)", ok, len(rows), json.dumps(asdict(config)))
    return 0 if ok == len(rows) else 1
