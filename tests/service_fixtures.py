"""Fixtures of the service tests: tiny ONNX models on the real input contract, mesh bytes.

The models are built with ``onnx.helper`` from the ONNX input contract of ``remesh.manifest``:
``feats [B, 13, F_D]`` and ``nbr{D} [B, F_D, 3]``; each face's features are averaged with its
three edge neighbours (GatherND with ``batch_dims=1``), then

* classify: global mean over faces, ``MatMul [13, K]`` -> ``logits [B, K]``;
* segment: per-face ``MatMul [13, K]`` -> ``logits [B, K, F_D]`` (channels first);
* embed: global mean, ``MatMul [13, E]``, ``LpNormalization`` -> ``embedding [B, E]``.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import trimesh

__all__ = [
    "build_model",
    "build_models_dir",
    "mesh_bytes",
    "quad_sphere",
    "quad_obj",
    "holey_plate",
    "routed_segmenters",
    "sleep_then_pid",
    "wait_ready",
    "FORMATS",
]

FORMATS = ("obj", "off", "ply", "stl", "glb")
BASE_FACES = 64
DEPTH = 2
CLASSES = ["Sphere", "Torus", "Cube", "Blob"]
PARTS = ["head", "torso", "arm"]
PART_IDS = [1, 2, 5]
EMBED_DIM = 16


def _extra_spec(name: str, depth: int) -> list[str | int]:
    from remesh.manifest import parse_index_name

    if name == "mask":
        return ["B", "F_0"]
    spec = parse_index_name(name)
    assert spec is not None, name
    return ["B", f"F_{spec.level}", spec.width]


def build_model(task: str, path: Path, n_out: int, depth: int = DEPTH, seed: int = 0,
                extra_inputs: tuple[str, ...] = (), features: bool = False) -> None:
    """Write ``path`` (model.onnx) for ``task`` with ``n_out`` classes / embedding size.
    ``extra_inputs`` (``mask``, ``ring1``, ``dil2_0`` ...) are declared graph inputs the graph
    does not read: they exercise the batching of every input kind. ``features`` (classify,
    embed): also the pooled ``features [B, 13]`` output (the out-of-distribution score's);
    segment: the per-face ``features [B, F_D, 13]``."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(seed)
    w = numpy_helper.from_array(rng.normal(size=(13, n_out)).astype(np.float32), "W")
    two = numpy_helper.from_array(np.array([-1], dtype=np.int64), "last")
    nbr = f"nbr{depth}"
    nodes = [
        helper.make_node("Transpose", ["feats"], ["x"], perm=[0, 2, 1]),  # [B, F, 13]
        helper.make_node("Unsqueeze", [nbr, "last"], ["idx"]),  # [B, F, 3, 1]
        helper.make_node("GatherND", ["x", "idx"], ["g"], batch_dims=1),  # [B, F, 3, 13]
        helper.make_node("ReduceMean", ["g"], ["gm"], axes=[2], keepdims=0),  # [B, F, 13]
        helper.make_node("Add", ["gm", "x"], ["h"]),
    ]
    if task == "segment":
        nodes += [helper.make_node("MatMul", ["h", "W"], ["y"]),  # [B, F, K]
                  helper.make_node("Transpose", ["y"], ["logits"], perm=[0, 2, 1])]
        out = helper.make_tensor_value_info("logits", TensorProto.FLOAT, ["B", n_out, "F"])
    else:
        nodes += [helper.make_node("ReduceMean", ["h"], ["p"], axes=[1], keepdims=0)]  # [B, 13]
        if task == "classify":
            nodes += [helper.make_node("MatMul", ["p", "W"], ["logits"])]
            out = helper.make_tensor_value_info("logits", TensorProto.FLOAT, ["B", n_out])
        else:
            nodes += [helper.make_node("MatMul", ["p", "W"], ["e"]),
                      helper.make_node("LpNormalization", ["e"], ["embedding"], axis=1, p=2)]
            out = helper.make_tensor_value_info("embedding", TensorProto.FLOAT, ["B", n_out])
    graph = helper.make_graph(
        nodes, f"tiny_{task}",
        [helper.make_tensor_value_info("feats", TensorProto.FLOAT, ["B", 13, "F"]),
         helper.make_tensor_value_info(nbr, TensorProto.INT64, ["B", "F", 3])]
        + [helper.make_tensor_value_info(
            n, TensorProto.FLOAT if n == "mask" else TensorProto.INT64,
            [str(x) for x in _extra_spec(n, depth)[:2]] + _extra_spec(n, depth)[2:])
           for n in extra_inputs],
        [out], initializer=[w, two],
    )
    if features and task == "segment":
        graph.node.append(helper.make_node("Identity", ["h"], ["features"]))
        graph.output.append(helper.make_tensor_value_info("features", TensorProto.FLOAT,
                                                          ["B", "F", 13]))
    elif features:
        graph.node.append(helper.make_node("Identity", ["p"], ["features"]))
        graph.output.append(helper.make_tensor_value_info("features", TensorProto.FLOAT,
                                                          ["B", 13]))
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))


def build_models_dir(root: Path, feature_version: int | None = None, base_faces: int = BASE_FACES,
                     depth: int = DEPTH, extra_inputs: tuple[str, ...] = (),
                     tasks: tuple[str, ...] = ("classify", "segment", "embed")) -> Path:
    """``root/{tiny_classify, tiny_segment, tiny_embed}/{model.onnx, manifest.json}``, with the
    remeshing policy ``base_faces`` (up to 2x) and ``depth``."""
    from remesh.manifest import Manifest, TensorSpec, sha256_file

    if feature_version is None:
        from remesh.features import FEATURE_VERSION as feature_version
    specs = {
        "classify": (CLASSES, [], len(CLASSES), ["B", len(CLASSES)]),
        "segment": (PARTS, PART_IDS, len(PARTS), ["B", len(PARTS), f"F_{depth}"]),
        "embed": (CLASSES, [], EMBED_DIM, ["B", EMBED_DIM]),
    }
    for task, (labels, ids, n_out, oshape) in specs.items():
        if task not in tasks:
            continue
        d = root / f"tiny_{task}"
        build_model(task, d / "model.onnx", n_out, depth=depth, extra_inputs=extra_inputs)
        Manifest(
            name=f"tiny_{task}", task=task, labels=labels, label_ids=ids,
            feature_version=int(feature_version), depth=depth, base_faces=base_faces,
            base_faces_min=base_faces, base_faces_max=2 * base_faces,
            inputs=[TensorSpec("feats", "float32", ["B", 13, f"F_{depth}"]),
                    TensorSpec(f"nbr{depth}", "int64", ["B", f"F_{depth}", 3])]
            + [TensorSpec(n, "float32" if n == "mask" else "int64", _extra_spec(n, depth))
               for n in extra_inputs],
            outputs=[TensorSpec("logits" if task != "embed" else "embedding", "float32", oshape)],
            opset=17, sha256=sha256_file(d / "model.onnx"),
            remesh={"work_faces": 2000 if base_faces < 96 else 4000},
            metrics={"note": "test model"},
            architecture="tiny", embedding_dim=EMBED_DIM if task == "embed" else 0,
        ).save(d / "manifest.json")
    return root


def holey_plate(nx: int = 6, ny: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """A closed voxel plate with ``nx * ny`` square holes: genus ``nx * ny``, outward faces.

    A closed genus-g triangle mesh has ``F = 2V + 4g - 4`` faces, so genus 30 needs more than
    ``116 + 2V`` faces: no base of at most 128 faces exists (a guaranteed
    ``base-size-unreachable``)."""
    occ = np.zeros((4 * nx + 3, 4 * ny + 3, 5), bool)
    occ[1:-1, 1:-1, 1:-1] = True
    for i in range(nx):
        for j in range(ny):
            occ[3 + 4 * i:5 + 4 * i, 3 + 4 * j:5 + 4 * j, :] = False
    tris = []
    for idx in np.argwhere(occ):
        for ax in range(3):
            for sg in (1, -1):
                nb = idx.copy()
                nb[ax] += sg
                if occ[tuple(nb)]:
                    continue
                u, v = (a for a in range(3) if a != ax)
                c = idx.astype(float)
                c[ax] += sg > 0
                quad = []
                for du, dv in ((0, 0), (1, 0), (1, 1), (0, 1)):
                    q = c.copy()
                    q[u] += du
                    q[v] += dv
                    quad.append(q)
                if np.cross(quad[1] - quad[0], quad[2] - quad[0])[ax] * sg < 0:
                    quad = quad[::-1]
                tris += [[quad[0], quad[1], quad[2]], [quad[0], quad[2], quad[3]]]
    corners = np.asarray(tris).reshape(-1, 3)
    vertices, inv = np.unique(corners, axis=0, return_inverse=True)
    return vertices, inv.reshape(-1, 3).astype(np.int64)


def quad_sphere(n: int = 6) -> tuple[np.ndarray, list[list[int]]]:
    """A closed sphere of ``6 n^2`` quads (cube grid projected), welded: ``(V, quads)``."""
    verts: list[np.ndarray] = []
    quads: list[list[int]] = []
    t = np.linspace(-1, 1, n + 1)
    for axis in range(3):
        for sign in (-1.0, 1.0):
            u, v = np.meshgrid(t, t, indexing="ij")
            p = np.zeros((n + 1, n + 1, 3))
            p[..., axis] = sign
            p[..., (axis + 1) % 3] = u
            p[..., (axis + 2) % 3] = v
            base = sum(len(x) for x in verts)
            verts.append(p.reshape(-1, 3))
            for i in range(n):
                for j in range(n):
                    a, b = base + i * (n + 1) + j, base + (i + 1) * (n + 1) + j
                    q = [a, b, b + 1, a + 1]
                    quads.append(q if sign > 0 else q[::-1])
    allv = np.concatenate(verts)
    uniq, inv = np.unique(np.round(allv, 9), axis=0, return_inverse=True)
    uniq = uniq / np.linalg.norm(uniq, axis=1, keepdims=True)
    return uniq, [[int(inv[i]) for i in q] for q in quads]


def quad_obj(n: int = 6) -> bytes:
    v, quads = quad_sphere(n)
    out = io.StringIO()
    for p in v:
        out.write(f"v {p[0]:.9f} {p[1]:.9f} {p[2]:.9f}\n")
    for q in quads:
        out.write("f " + " ".join(str(i + 1) for i in q) + "\n")
    return out.getvalue().encode()


def mesh_bytes(fmt: str, mesh: str = "sphere", subdivisions: int = 3) -> bytes:
    """An icosphere (``20 * 4**subdivisions`` faces) or torus exported as ``fmt`` bytes."""
    if mesh == "torus":
        m = trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=40,
                                   minor_sections=20)
    else:
        m = trimesh.creation.icosphere(subdivisions=subdivisions)
        if mesh == "ellipsoid":
            m.apply_scale([1.0, 0.6, 0.4])
    if fmt == "off":
        lines = ["OFF", f"{len(m.vertices)} {len(m.faces)} 0"]
        lines += [f"{x:.9f} {y:.9f} {z:.9f}" for x, y, z in m.vertices]
        lines += [f"3 {a} {b} {c}" for a, b, c in m.faces]
        return ("\n".join(lines) + "\n").encode()
    out = m.export(file_type=fmt)
    return out.encode() if isinstance(out, str) else bytes(out)


def calibrated_embedder(src: Path, root: Path) -> Path:
    """``root/tiny_embed``: ``src``'s tiny embedder with its ``features [B, 13]`` output and a
    calibration as ``subdivnet evaluate --calibrate`` writes one: the match calibration
    ``sigmoid(8 s - 5)`` and out-of-distribution statistics centred on a torus's features
    (threshold 1e-6: a torus is in distribution, a sphere or ellipsoid is not). Returns
    ``root`` (a models folder)."""
    import dataclasses
    import shutil

    from remesh.manifest import Manifest, TensorSpec, sha256_file
    from remesh.metrics import save_stats
    from service.jobs import make_job, run_job
    from service.registry import ModelRegistry

    d = root / "tiny_embed"
    shutil.copytree(src / "tiny_embed", d)
    build_model("embed", d / "model.onnx", EMBED_DIM, features=True)
    m = Manifest.load(d / "manifest.json")
    m = dataclasses.replace(m, outputs=[*m.outputs, TensorSpec("features", "float32", ["B", 13])],
                            sha256=sha256_file(d / "model.onnx"))
    m.save(d / "manifest.json")
    entry = ModelRegistry.load(root).entries["tiny_embed"]
    torus = run_job(make_job(entry, "embed", mesh_bytes("obj", "torus"), "obj", raw=True))
    save_stats(d / "ood.npz", torus.answer.features.mean(axis=0), np.eye(13))
    cal = {"ood_score": "mahalanobis", "ood_stats": "ood.npz",
           "ood_stats_sha256": sha256_file(d / "ood.npz"), "ood_threshold": 1e-6,
           "match": {"slope": 8.0, "intercept": -5.0}}
    dataclasses.replace(m, calibration=cal).save(d / "manifest.json")
    return root


def routed_segmenters(src: Path, root: Path, tight: bool = False) -> Path:
    """``root/{tiny_seg_sphere, tiny_seg_torus}``: ``src``'s tiny segmenter twice (different
    weights) with the ``features`` output and a mahalanobis calibration centred on a sphere's
    (resp. a torus's) mean face features, its threshold the geometric mean of that kind's own
    score and the other kind's, so that a sphere is routed to the first and a torus to the
    second; ``tight``: statistics moved off every real upload's features and thresholds of
    1e-6, so that no upload fits either. Returns ``root``."""
    import dataclasses
    import shutil

    from remesh.manifest import Manifest, TensorSpec, sha256_file
    from remesh.metrics import mahalanobis, save_stats
    from service.jobs import make_job, run_job
    from service.registry import ModelRegistry

    kinds = {"tiny_seg_sphere": "sphere", "tiny_seg_torus": "torus"}
    for seed, name in enumerate(kinds):
        d = root / name
        shutil.copytree(src / "tiny_segment", d)
        build_model("segment", d / "model.onnx", len(PARTS), seed=seed + 1, features=True)
        m = Manifest.load(d / "manifest.json")
        m = dataclasses.replace(
            m, name=name, sha256=sha256_file(d / "model.onnx"),
            outputs=[*m.outputs, TensorSpec("features", "float32", ["B", "F_2", 13])])
        m.save(d / "manifest.json")
    reg = ModelRegistry.load(root)
    feats = {}
    for name in kinds:
        for kind in kinds.values():
            job = make_job(reg.entries[name], "segment", mesh_bytes("obj", kind), "obj", raw=True)
            feats[name, kind] = run_job(job).answer.features.mean(axis=0)
    for name, own in kinds.items():
        other = next(k for k in kinds.values() if k != own)
        d = root / name
        save_stats(d / "ood.npz", feats[name, own] + (1.0 if tight else 0.0), np.eye(13))
        stats = (feats[name, own], np.eye(13))
        d_own = float(mahalanobis(feats[name, own][None], *stats)[0])
        d_other = float(mahalanobis(feats[name, other][None], *stats)[0])
        assert d_own < d_other, (name, d_own, d_other)
        cal = {"ood_score": "mahalanobis", "ood_stats": "ood.npz",
               "ood_stats_sha256": sha256_file(d / "ood.npz"),
               "ood_threshold": 1e-6 if tight else float(np.sqrt(max(d_own, 1e-9) * d_other))}
        m = Manifest.load(d / "manifest.json")
        dataclasses.replace(m, calibration=cal).save(d / "manifest.json")
    return root


def sleep_then_pid(seconds: float) -> int:
    """A worker job: sleep, then say which process ran it."""
    import os
    import time

    time.sleep(seconds)
    return os.getpid()


def wait_ready(client, timeout: float = 180.0) -> None:
    """Until ``/readyz`` of a ``TestClient`` answers 200 (workers warm)."""
    import time

    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if client.get("/readyz").status_code == 200:
            return
        time.sleep(0.2)
    raise AssertionError("service did not become ready")
