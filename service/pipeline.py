"""The request pipeline, as plain functions (no web framework): bytes -> mesh -> remesh (N seeds)
-> features -> one onnxruntime call -> the task's answer.

These run in worker processes (:mod:`service.pool`); each worker warms the numba kernels once and
keeps one onnxruntime session per model (module-level cache, per process). They also run inline
for the CLI and benchmarks.

    load (limits checked) -> remesh_mesh per seed -> hierarchy_features -> model_inputs
        -> validate_inputs -> session.run -> classify | segment | embed post-processing
"""

from __future__ import annotations

import logging
import os
import re
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from remesh.errors import EmptyMeshError, MeshError, RemeshFailedError, TooManyFacesError
from remesh.manifest import Manifest

from .models import open_session, remesh_config

__all__ = [
    "Job",
    "run_job",
    "init_worker",
    "warm_worker",
    "warm_jobs",
    "load_mesh",
    "header_counts",
    "check_limits",
    "softmax",
    "part_colors",
    "REMESH_STAGES",
]

log = logging.getLogger(__name__)

#: stages summed into the "remesh" timing
REMESH_STAGES = ("simplify", "decimate", "subdivide", "hierarchy")

# per-process state of a worker
_SESSIONS: dict[str, Any] = {}
_THREADS = 1


@dataclass(frozen=True)
class Job:
    """One unit of worker work. ``task`` in {"classify", "segment", "embed"}."""

    task: str
    model: str
    onnx_path: str
    manifest: Manifest
    data: bytes
    file_type: str
    seeds: tuple[int, ...] = (0,)
    top_k: int = 5
    #: segment: "json" | "ply" | "glb"
    fmt: str = "json"
    probabilities: bool = False
    max_faces: int = 1_000_000
    max_vertices: int = 1_000_000
    remesh_timeout_s: float = 30.0
    #: embed: which output holds the embedding
    embedding_output: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def init_worker(threads: int = 1, models: dict[str, str] | None = None, warm: bool = True,
                jobs: tuple[Job, ...] = ()) -> None:
    """Worker initializer: thread count, then (``warm``) numba kernels, a session per model and
    the warm-up ``jobs`` (:func:`warm_jobs`), so a worker's first request is not its slowest."""
    global _THREADS
    _THREADS = threads
    if warm:
        warm_worker(models or {}, jobs)


def warm_worker(models: dict[str, str], jobs: tuple[Job, ...] = ()) -> int:
    """Compile / load the numba kernels, open a session per model and run ``jobs`` (failures are
    logged, never raised); returns the worker's pid."""
    from remesh.pipeline import warmup

    warmup()
    for path in models.values():
        _session(path)
    for job in jobs:
        try:
            run_job(job)
        except Exception as e:  # noqa: BLE001 - warm-up must not stop a worker
            log.warning("warm-up job %s/%s failed: %s", job.task, job.model, e)
    return os.getpid()


def warm_jobs(entries: list[tuple[str, str, Manifest, str | None]]) -> tuple[Job, ...]:
    """One small real job per model ``(name, onnx path, manifest, embedding output)``: a
    1,280-face icosphere through the full pipeline (compiles every numba kernel on the path)."""
    import trimesh

    data = trimesh.creation.icosphere(subdivisions=3).export(file_type="obj").encode()
    return tuple(
        Job(task="embed" if m.task == "embed" else m.task, model=name, onnx_path=path,
            manifest=m, data=data, file_type="obj", embedding_output=emb, remesh_timeout_s=120.0)
        for name, path, m, emb in entries
    )


def _session(path: str) -> Any:
    sess = _SESSIONS.get(path)
    if sess is None:
        sess = _SESSIONS[path] = open_session(path, _THREADS)
    return sess


_PLY_ELEMENT = re.compile(rb"^element\s+(vertex|face)\s+(\d+)\s*$", re.MULTILINE)


def header_counts(data: bytes, file_type: str) -> tuple[int, int]:
    """Lower bounds ``(vertices, faces)`` read from the header alone (0 when unknown): PLY
    ``element`` lines, the OFF counts line, the binary STL triangle count. O(1): run before
    any parsing to refuse oversize meshes early."""
    head = data[:4096]
    try:
        if file_type == "ply":
            counts = {k.decode(): int(n) for k, n in _PLY_ELEMENT.findall(
                head.split(b"end_header")[0])}
            return counts.get("vertex", 0), counts.get("face", 0)
        if file_type == "off":
            tokens = [t for line in head.decode("ascii", "replace").splitlines()[:20]
                      if (t := line.split("#")[0].strip())]
            first = tokens[0].split()
            nums = first[1:] if first[0].upper().endswith("OFF") else first
            if len(nums) < 2:
                nums = tokens[1].split()
            return max(0, int(nums[0])), max(0, int(nums[1]))
        if file_type == "stl" and len(data) >= 84 and not head.lstrip().startswith(b"solid"):
            n = int.from_bytes(data[80:84], "little")
            if 84 + 50 * n == len(data):
                return 3 * n if n else 0, n
    except (ValueError, IndexError):  # malformed headers are the parser's business
        pass
    return 0, 0


def check_limits(data: bytes, file_type: str, max_faces: int, max_vertices: int) -> None:
    """Refuse by header counts (and, for OBJ, a count of ``f``/``v`` lines) before parsing."""
    nv, nf = header_counts(data, file_type)
    if file_type == "obj":
        nf, nv = data.count(b"\nf "), data.count(b"\nv ")
    if nf > max_faces:
        raise TooManyFacesError(f"mesh declares {nf} faces, the limit is {max_faces}")
    if nv > max_vertices:
        raise TooManyFacesError(f"mesh declares {nv} vertices, the limit is {max_vertices}")


def load_mesh(data: bytes, file_type: str, max_faces: int, max_vertices: int
              ) -> tuple[np.ndarray, np.ndarray]:
    """Parse an upload: ``(V [V,3] f64, F [F_in,3] i64)``, limits checked before parsing (by
    header counts) and after it (exact), so no oversize mesh reaches the remesher."""
    from remesh.io import load

    check_limits(data, file_type, max_faces, max_vertices)
    vertices, faces = load(data, file_type)
    if len(faces) == 0 or len(vertices) == 0:
        raise EmptyMeshError(f"the {file_type} file holds no triangles")
    if len(faces) > max_faces:
        raise TooManyFacesError(f"mesh has {len(faces)} faces, the limit is {max_faces}")
    if len(vertices) > max_vertices:
        raise TooManyFacesError(
            f"mesh has {len(vertices)} vertices, the limit is {max_vertices}"
        )
    return vertices, faces


def softmax(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Numerically stable softmax along ``axis``."""
    x = np.asarray(x, dtype=np.float64)
    x = x - x.max(axis=axis, keepdims=True)
    e = np.exp(x)
    return e / e.sum(axis=axis, keepdims=True)


def run_job(job: Job) -> dict[str, Any]:
    """Run one job end to end; returns the task's answer plus ``timings`` (s) and ``report``.

    Typed :class:`MeshError` subclasses pass through; any other failure on an input (a bug or a
    case the remesher does not handle) is logged with its traceback and answered as
    :class:`RemeshFailedError` (422), so no upload yields a 500 or kills the worker.
    """
    try:
        return _run_job(job)
    except MeshError:
        raise
    except Exception as e:  # noqa: BLE001 - the boundary of untrusted input
        log.exception("job %s on a %s upload failed", job.task, job.file_type)
        raise RemeshFailedError(
            f"this mesh could not be processed ({type(e).__name__}: {str(e)[:300]})"
        ) from None


def _run_job(job: Job) -> dict[str, Any]:
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    vertices, faces = load_mesh(job.data, job.file_type, job.max_faces, job.max_vertices)
    timings["load"] = time.perf_counter() - t0

    from remesh.features import CUBE_ROTATIONS, hierarchy_features
    from remesh.pipeline import remesh_mesh

    m = job.manifest
    hierarchies, reports = [], []
    for seed in job.seeds:
        cfg = remesh_config(m, seed=seed, timeout_s=job.remesh_timeout_s,
                            max_input_faces=job.max_faces)
        res = remesh_mesh(vertices, faces, cfg)
        for k, v in res.report.get("timings", {}).items():
            timings[k] = timings.get(k, 0.0) + float(v)
        hierarchies.append(res.hierarchy)
        reports.append(res.report)
    timings["remesh"] = sum(timings.get(s, 0.0) for s in REMESH_STAGES)

    t1 = time.perf_counter()
    rotations = CUBE_ROTATIONS[: max(1, int(m.rotations))]
    # one model input per (remeshing, rotation), remeshing-major: [seed0 r0, seed0 r1, ...]
    feats = [hierarchy_features(h, rotation=r) for h in hierarchies for r in rotations]
    timings["features"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    outputs = _infer(job, [h for h in hierarchies for _ in rotations], feats, len(rotations))
    timings["inference"] = time.perf_counter() - t2
    out_names = [o.name for o in m.outputs]

    report = {
        "input_faces": int(len(faces)),
        "input_vertices": int(len(vertices)),
        "base_faces": [int(r.get("base_faces", 0)) for r in reports],
        "steps": reports[0].get("steps", []) if reports else [],
        "seeds": list(job.seeds),
        "rotations": len(rotations),
    }
    if job.task == "classify":
        answer = _classify(m, outputs[out_names[0]], job.top_k, len(rotations))
    elif job.task == "segment":
        t3 = time.perf_counter()
        rotated = [h for h in hierarchies for _ in rotations]
        answer = _segment(job, outputs[out_names[0]], rotated, vertices, faces)
        timings["export"] = time.perf_counter() - t3
    else:
        answer = _embed(outputs[job.embedding_output or out_names[0]])
    answer["timings"] = timings
    answer["report"] = report
    return answer


#: most (remeshing, rotation) inputs in one onnxruntime call (bounds activation memory)
MAX_BATCH = 8


def _infer(job: Job, hierarchies: list[Any], feats: list[np.ndarray], group: int
           ) -> dict[str, np.ndarray]:
    """Run the model on every (hierarchy, feats) pair, in chunks of whole groups of ``group``
    inputs (the rotations of one remeshing) of at most ``MAX_BATCH`` (or one group), all padded
    to the same base size; the outputs concatenated in input order, by output name."""
    from remesh.batching import model_inputs, validate_inputs

    m = job.manifest
    names = [t.name for t in m.inputs]
    out_names = [o.name for o in m.outputs]
    session = _session(job.onnx_path)
    pad_to = max(int(h.base_faces) for h in hierarchies)
    step = max(group, MAX_BATCH // group * group)
    chunks: list[list[np.ndarray]] = []
    for i in range(0, len(hierarchies), step):
        inputs = model_inputs(hierarchies[i : i + step], feats[i : i + step], names, pad_to=pad_to)
        validate_inputs(inputs, m.inputs)
        chunks.append(session.run(out_names, inputs))
    return {n: np.concatenate([c[k] for c in chunks]) for k, n in enumerate(out_names)}


def _classify(m: Manifest, logits: np.ndarray, top_k: int, rotations: int = 1) -> dict[str, Any]:
    """``logits [B * R, K]`` (B = votes, R = rotations of each, remeshing-major) -> probabilities
    averaged over each remeshing's rotations, then label by majority vote over the B remeshings
    (ties: mean probability)."""
    probs = softmax(np.asarray(logits).reshape(len(logits), -1), axis=1)  # [B * R, K]
    probs = probs.reshape(-1, rotations, probs.shape[1]).mean(axis=1)  # [B, K]
    mean = probs.mean(axis=0)  # [K]
    counts = np.bincount(probs.argmax(axis=1), minlength=probs.shape[1])
    best = int(np.lexsort((mean, counts))[-1])  # most votes, then highest mean probability
    order = np.argsort(-mean, kind="stable")[: max(1, top_k)]
    labels = list(m.labels) or [str(i) for i in range(len(mean))]
    return {
        "label": labels[best],
        "label_index": best,
        "scores": [{"label": labels[int(i)], "score": float(mean[i])} for i in order],
        "votes": {labels[int(i)]: int(c) for i, c in enumerate(counts) if c},
    }


def _per_face_probs(logits: np.ndarray, n_classes: int, base_faces: list[int]
                    ) -> list[np.ndarray]:
    """Each mesh's per-face probabilities ``[F_D(b), K]`` from ``[B,K,F]`` or ``[B,F,K]``
    (batch padding at the base level removed with ``remesh.batching.unpad_faces``)."""
    from remesh.batching import unpad_faces

    x = np.asarray(logits)
    if x.ndim != 3:
        raise ValueError(f"segment output must be [B, K, F] or [B, F, K], got {x.shape}")
    if x.shape[2] == n_classes and x.shape[1] != n_classes:
        x = x.transpose(0, 2, 1)  # [B, K, F]
    return [softmax(own.T, axis=1) for own in unpad_faces(x, base_faces)]


def part_colors(n: int) -> np.ndarray:
    """``[n, 4] uint8`` RGBA colours, one crisp colour per part (tab10, then golden-angle hues)."""
    base = [
        (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
        (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
    ]
    out = np.zeros((n, 4), dtype=np.uint8)
    out[:, 3] = 255
    for i in range(n):
        if i < len(base):
            out[i, :3] = base[i]
        else:
            import colorsys

            r, g, b = colorsys.hsv_to_rgb((i * 0.618034) % 1.0, 0.65, 0.9)
            out[i, :3] = (int(r * 255), int(g * 255), int(b * 255))
    return out


def _segment(job: Job, logits: np.ndarray, hierarchies: list[Any], vertices: np.ndarray,
             faces: np.ndarray) -> dict[str, Any]:
    """Per-face labels on the UPLOADED faces, through each remeshing's
    ``input_to_remeshed [F_in]``; with several seeds (votes) or rotations (one entry of
    ``hierarchies`` per model input) the probabilities are averaged."""
    m = job.manifest
    k = len(m.labels)
    per_mesh = _per_face_probs(logits, k, [int(h.base_faces) for h in hierarchies])
    face_probs = np.zeros((len(faces), k))  # [F_in, K]
    for h, probs in zip(hierarchies, per_mesh, strict=True):  # probs [F_D, K]
        face_probs += probs[np.asarray(h.input_to_remeshed, dtype=np.int64)]
    face_probs /= len(hierarchies)
    channel = face_probs.argmax(axis=1)  # [F_in]
    ids = np.asarray(m.label_ids if m.label_ids else range(k), dtype=np.int64)
    answer: dict[str, Any] = {
        "labels": ids[channel].tolist(),
        "label_names": {str(int(ids[i])): name for i, name in enumerate(m.labels)},
    }
    if job.probabilities:
        answer["probabilities"] = np.round(face_probs, 5).tolist()
    if job.fmt in ("ply", "glb"):
        from remesh.io import export_bytes

        colors = part_colors(k)[channel]  # [F_in, 4]
        answer["mesh"] = export_bytes(vertices, faces, job.fmt, colors)
    return answer


def _embed(emb: np.ndarray) -> dict[str, Any]:
    """``[B, E]`` -> the mean over B, L2-normalised, as a list."""
    v = np.asarray(emb, dtype=np.float64).reshape(len(emb), -1).mean(axis=0)
    n = float(np.linalg.norm(v))
    if n > 0:
        v = v / n
    return {"embedding": v.astype(np.float32).tolist()}
