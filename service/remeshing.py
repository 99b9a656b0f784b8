"""Stage 2, remesh: the parsed upload -> one :class:`~remesh.hierarchy.MeshHierarchy` per seed:
one ``remesh.repair.repair``, then ``remesh.pipeline.remesh_repaired`` per seed, with the
configuration the model was trained with. Each remeshing's typed
``remesh.pipeline.RemeshReport`` comes back as it is, its timings with the one repair's.
"""

from __future__ import annotations

from dataclasses import fields, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from remesh.config import RemeshConfig, recorded_features
from remesh.manifest import Manifest

if TYPE_CHECKING:  # pragma: no cover - the remesher is loaded by the workers' jobs
    from remesh.pipeline import RemeshReport

__all__ = [
    "REMESH_STAGES", "PART_FIELDS", "answered_parts", "remesh_config", "remesh_seeds",
    "preview_geometry",
]

#: the remesher's stages summed into the "remesh" timing (the one repair included)
REMESH_STAGES = ("repair", "simplify", "decimate", "subdivide", "hierarchy")
_REMESH_FIELDS = {f.name for f in fields(RemeshConfig)}


#: the fields of a report's part rows that the service answers with
PART_FIELDS = ("faces_in", "area_fraction", "strategy", "kept", "reason", "genus", "base_faces")


def answered_parts(report: RemeshReport) -> list[dict[str, Any]]:
    """A remeshing's part rows as answered (:data:`PART_FIELDS`): kept parts first, then the
    dropped ones."""
    return [{k: p.get(k, 0 if k == "base_faces" else None) for k in PART_FIELDS}
            for p in report.parts]


def remesh_config(manifest: Manifest, seed: int = 0, timeout_s: float | None = None,
                  max_input_faces: int | None = None) -> RemeshConfig:
    """The :class:`RemeshConfig` a model was trained with (manifest remesh, depth, base)."""
    kw: dict[str, Any] = {k: v for k, v in manifest.remesh.items() if k in _REMESH_FIELDS}
    kw.update(recorded_features(manifest.remesh))
    kw["base_faces"] = manifest.base_faces
    kw["depth"] = manifest.depth
    if manifest.base_faces_max and "max_base_growth" not in manifest.remesh:
        kw["max_base_growth"] = max(1.0, manifest.base_faces_max / manifest.base_faces)
    kw["seed"] = seed
    if timeout_s is not None:
        kw["timeout_s"] = timeout_s
    if max_input_faces is not None:
        kw["max_input_faces"] = max_input_faces
    kw["work_faces"] = max(int(kw.get("work_faces", RemeshConfig.work_faces)), kw["base_faces"])
    return RemeshConfig(**kw)


def remesh_seeds(vertices: np.ndarray, faces: np.ndarray, manifest: Manifest,
                 seeds: tuple[int, ...], timeout_s: float, max_input_faces: int
                 ) -> tuple[list[Any], list[RemeshReport]]:
    """One remeshing per seed: ``(hierarchies, reports)`` in seed order.

    The upload is repaired once (repair does not depend on the seed) and every seed's seeded
    steps (simplify / decimate / subdivide) start from that repair, all within one
    ``timeout_s`` budget; the first report's timings carry the one repair's time (the others
    a repair of 0 s)."""
    import time

    from remesh.errors import RemeshTimeoutError
    from remesh.pipeline import remesh_repaired
    from remesh.repair import repair

    if not seeds:
        return [], []
    deadline = time.monotonic() + timeout_s
    first = remesh_config(manifest, seed=seeds[0], timeout_s=timeout_s,
                          max_input_faces=max_input_faces)
    t0 = time.monotonic()
    rep = repair(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64), first)
    repair_s = time.monotonic() - t0
    hierarchies, summaries = [], []
    for i, seed in enumerate(seeds):
        left = deadline - time.monotonic()
        if left <= 0:
            raise RemeshTimeoutError(f"remeshing exceeded its {timeout_s:.1f} s budget "
                                     f"(before seed {seed})")
        cfg = remesh_config(manifest, seed=seed, timeout_s=left, max_input_faces=max_input_faces)
        res = remesh_repaired(rep, vertices, faces, cfg)
        hierarchies.append(res.hierarchy)
        timings = {"repair": repair_s if i == 0 else 0.0, **res.report.timings}
        summaries.append(replace(res.report, timings=timings))
    return hierarchies, summaries


def preview_geometry(h: Any, max_faces: int) -> bytes:
    """A small mesh of a remeshing for a gallery preview: the finest level of hierarchy ``h``
    with at most ``max_faces`` faces (the base mesh if every level is larger), packed by
    :func:`service.upload.pack_geometry`."""
    from .upload import pack_geometry

    level = 0
    for d, f in enumerate(h.faces):
        if len(f) <= max_faces:
            level = d
    faces = np.asarray(h.faces[level], dtype=np.int64)
    n = int(faces.max()) + 1 if len(faces) else 0
    return pack_geometry(np.asarray(h.vertices)[:n], faces)
