"""Mesh input/output: untrusted upload bytes in, ``(vertices [V,3] f64, faces [F_in,3] i64)`` out.

Face order is the contract with per-face labels (segmentation ground truth, per-face answers of
the service), so every loader keeps the uploaded face order. Polygons are **fan-triangulated in
place**: a polygon ``(p0, p1, ..., p{n-1})`` at position ``i`` of the file becomes the ``n - 2``
triangles ``(p0, p1, p2), (p0, p2, p3), ..., (p0, p{n-2}, p{n-1})`` at that position, e.g. the quad
``(a, b, c, d)`` becomes ``(a, b, c), (a, c, d)``. Polygons with fewer than 3 corners (OBJ/OFF
lines, points) yield no triangle. So face ``j`` of the output comes from polygon
``searchsorted(cumsum(n_i - 2), j, side="right")`` of the file.

trimesh 5.2.4 does *not* keep that order for polygons (checked): for OFF, PLY and quad-only OBJ
its ``triangulate_quads`` emits all first halves of the quads, then all second halves
(``(a,b,c)`` ... then ``(c,d,a)`` ...), and for mixed OFF/PLY all triangles before all quads;
only mixed OBJ keeps the order (quads as ``(a,b,c), (c,d,a)``). Therefore:

- OBJ and OFF (text) are parsed directly, in :mod:`remesh.polygon_formats` (OBJ: ``v``/``f``
  statements, ``i/j/k`` corners, negative relative indices, ``\\`` line continuation; all
  objects/groups/materials concatenated in file order);
- PLY is read with trimesh's PLY element parser (binary files whose face lists vary in length,
  which trimesh cannot read, with a small reader of ours) and triangulated there too;
- STL (only triangles), GLB and GLTF go through ``trimesh.load(..., process=False)``. Scenes with
  several meshes are concatenated in the order of the file's ``nodes`` array (a mesh instanced by
  several nodes counts each time; a mesh's primitives in their order), each with its node's
  world transform applied.

Nothing ever resolves an external resource: GLTF must be self-contained (embedded buffers,
``data:`` URIs); any other URI raises :class:`MeshParseError`.
"""

from __future__ import annotations

import io
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from .errors import EmptyMeshError, MeshError, MeshParseError, UnsupportedFormatError
from .polygon_formats import PARSERS, fan_triangulate

__all__ = ["SUPPORTED_FORMATS", "load", "load_path", "save_obj", "export_bytes", "fan_triangulate"]

log = logging.getLogger(__name__)

SUPPORTED_FORMATS = ("obj", "off", "ply", "stl", "glb", "gltf")
_EXPORT_FORMATS = ("ply", "glb", "obj")


class _NoResolver(trimesh.resolvers.Resolver):
    """Refuses every external asset: upload bytes are untrusted."""

    def __init__(self) -> None:
        pass

    def get(self, name: str) -> bytes:  # noqa: D401
        raise MeshParseError(f"external resource {name!r} referenced; only self-contained files")

    def keys(self):  # type: ignore[override]
        return iter(())

    def write(self, name: str, data: bytes) -> None:
        raise MeshParseError("writing resources is not allowed")

    def namespaced(self, namespace: str) -> _NoResolver:
        return self


def _load_trimesh(data: bytes, file_type: str) -> tuple[np.ndarray, np.ndarray]:
    """STL / GLB / GLTF through trimesh; scenes concatenated in node order with transforms."""
    loaded = trimesh.load(
        io.BytesIO(data), file_type=file_type, force="scene", process=False, resolver=_NoResolver()
    )
    vs, fs, offset = [], [], 0
    for node in _scene_order(loaded, data, file_type):
        transform, geom_name = loaded.graph[node]
        geom = loaded.geometry[geom_name]
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        v = trimesh.transform_points(np.asarray(geom.vertices, dtype=np.float64), transform)
        vs.append(v)
        fs.append(np.asarray(geom.faces, dtype=np.int64) + offset)
        offset += len(v)
    if not vs:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(vs), np.concatenate(fs)


def _gltf_node_names(data: bytes, file_type: str) -> list[str]:
    """Node names in the order of the file's ``nodes`` array (empty when unreadable)."""
    try:
        if file_type == "glb":
            n = int.from_bytes(data[12:16], "little")
            doc = json.loads(data[20 : 20 + n])
        else:
            doc = json.loads(data)
        # trimesh names an unnamed node by its index
        return [str(node.get("name", i)) for i, node in enumerate(doc.get("nodes", []))]
    except (ValueError, TypeError, AttributeError, UnicodeDecodeError):
        return []


def _scene_order(scene: trimesh.Scene, data: bytes, file_type: str) -> list[str]:
    """Geometry nodes sorted by their (named) node's position in the file's node list, then by
    mesh / primitive order (trimesh's own ``nodes_geometry`` order is not the file's)."""
    nodes = list(scene.graph.nodes_geometry)
    rank = {}
    if file_type in ("glb", "gltf"):
        for i, name in enumerate(_gltf_node_names(data, file_type)):
            rank.setdefault(name, i)
    mesh_rank = {name: i for i, name in enumerate(scene.geometry)}
    big = len(rank) + 1

    def node_rank(n: str) -> int:
        # trimesh puts the primitives of a multi-primitive node on child frames "<node>_<uid>"
        return rank.get(n, rank.get(str(n).rsplit("_", 1)[0], big))

    return sorted(
        nodes, key=lambda n: (node_rank(n), mesh_rank.get(scene.graph[n][1], big), str(n))
    )


def binary_stl_triangles(data: bytes) -> int | None:
    """The triangle count of a binary STL (80-byte header, count, 50 bytes a triangle), or None
    when ``data`` is not one (too short, ASCII ``solid``, or a size that does not match)."""
    if len(data) < 84 or data[:256].lstrip()[:5].lower() == b"solid":
        return None
    n = int.from_bytes(data[80:84], "little")
    return n if len(data) == 84 + 50 * n else None


def _looks_like(data: bytes, file_type: str) -> bool:
    """Cheap magic check, so garbage that trimesh would load as an empty mesh is a parse error."""
    head = data[:256].lstrip()
    if file_type == "stl":
        return head[:5].lower() == b"solid" or binary_stl_triangles(data) is not None
    if file_type == "glb":
        return data[:4] == b"glTF"
    if file_type == "gltf":
        return head[:1] == b"{"
    if file_type == "ply":
        return data[:3] == b"ply"
    return True


def load(data: bytes, file_type: str) -> tuple[np.ndarray, np.ndarray]:
    """Parse a mesh from upload bytes.

    ``file_type``: one of :data:`SUPPORTED_FORMATS` (case-insensitive, leading dot allowed).
    Returns ``vertices: [V, 3] float64`` and ``faces: [F_in, 3] int64`` in upload order
    (polygons fan-triangulated in place, see the module docstring). Vertices are not merged.

    Raises :class:`UnsupportedFormatError` (format), :class:`MeshParseError` (unparsable bytes,
    NaN/inf coordinates, face index out of range) or :class:`EmptyMeshError` (no triangles).
    """
    ft = str(file_type).lower().lstrip(".")
    if ft not in SUPPORTED_FORMATS:
        raise UnsupportedFormatError(f"format {file_type!r} is not one of {SUPPORTED_FORMATS}")
    data = data.encode() if isinstance(data, str) else bytes(data)
    if not data.strip():
        raise MeshParseError(f"empty {ft.upper()} upload")
    if not _looks_like(data, ft):
        raise MeshParseError(f"bytes do not look like a {ft.upper()} file")
    try:
        parse = PARSERS.get(ft)
        vertices, faces = parse(data) if parse else _load_trimesh(data, ft)
    except MeshError:
        raise
    except Exception as e:  # trimesh raises anything: ValueError, KeyError, IndexError, ...
        raise MeshParseError(f"could not parse {ft.upper()}: {type(e).__name__}: {e}") from e
    return _validated(vertices, faces, ft)


def _validated(vertices: np.ndarray, faces: np.ndarray, ft: str) -> tuple[np.ndarray, np.ndarray]:
    vertices = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        raise EmptyMeshError(f"{ft.upper()} file has {len(vertices)} vertices and no triangles")
    if not np.all(np.isfinite(vertices)):
        bad = int((~np.isfinite(vertices)).any(axis=1).sum())
        raise MeshParseError(f"{bad} vertices have NaN or infinite coordinates")
    lo, hi = int(faces.min()), int(faces.max())
    if lo < 0 or hi >= len(vertices):
        # in the file's own numbering: OBJ counts vertices from 1, the other formats from 0
        first = 1 if ft == "obj" else 0
        bad = lo if lo < 0 else hi
        raise MeshParseError(
            f"face index out of range: the {ft.upper()} file has {len(vertices)} vertices, "
            f"numbered {first}..{len(vertices) - 1 + first}, and a face uses vertex "
            f"{bad + first}")
    return vertices, faces


def load_path(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """:func:`load` on a local file; the format comes from the suffix (``.obj``, ``.off`` ...)."""
    p = Path(path)
    return load(p.read_bytes(), p.suffix.lstrip(".").lower())


def save_obj(path: str | Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write ``vertices: [V, 3]`` and ``faces: [F, 3]`` (0-based) as OBJ, exactly as given:
    no merging, no reordering, coordinates with 17 significant digits (round-trip exact)."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    with open(path, "w") as out:
        out.write(f"# {len(v)} vertices, {len(f)} faces\n")
        np.savetxt(out, v, fmt="v %.17g %.17g %.17g")
        np.savetxt(out, f + 1, fmt="f %d %d %d")


def _rgba(face_colors: np.ndarray | None, n_faces: int) -> np.ndarray | None:
    if face_colors is None:
        return None
    c = np.asarray(face_colors)
    if c.ndim != 2 or c.shape[0] != n_faces or c.shape[1] not in (3, 4):
        raise ValueError(f"face_colors must be [{n_faces}, 3|4], got {c.shape}")
    if np.issubdtype(c.dtype, np.floating):
        c = np.clip(np.round(c * 255.0), 0, 255)
    c = c.astype(np.uint8)
    if c.shape[1] == 3:
        c = np.concatenate([c, np.full((n_faces, 1), 255, np.uint8)], axis=1)
    return c


def export_bytes(
    vertices: np.ndarray,
    faces: np.ndarray,
    file_type: str,
    face_colors: np.ndarray | None = None,
    extras: dict[str, Any] | None = None,
) -> bytes:
    """Serialise a mesh (e.g. a coloured segmentation) for download.

    ``vertices: [V, 3]``, ``faces: [F, 3]``, ``face_colors: [F, 3|4]`` uint8 (or float in [0, 1]).
    ``file_type``: ``"ply"`` (binary, per-face colours, vertices shared), ``"glb"`` (vertices
    unshared, 3 per face, coloured per vertex with the face colour so colours stay crisp) or
    ``"obj"`` (geometry only). Face order is kept. ``extras`` (glb only): JSON-able data
    written into the file's ``asset.extras`` (a segmentation's legend).
    """
    ft = str(file_type).lower().lstrip(".")
    if ft not in _EXPORT_FORMATS:
        raise UnsupportedFormatError(f"export format {file_type!r} is not one of {_EXPORT_FORMATS}")
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    rgba = _rgba(face_colors, len(f))
    if ft == "glb":
        v = v[f].reshape(-1, 3)
        f = np.arange(3 * len(f), dtype=np.int64).reshape(-1, 3)
        vc = None if rgba is None else np.repeat(rgba, 3, axis=0)
        mesh = trimesh.Trimesh(v, f, vertex_colors=vc, process=False, maintain_order=True)
        from trimesh.exchange.gltf import export_glb

        def with_extras(tree: dict[str, Any]) -> None:
            asset = tree.setdefault("asset", {"version": "2.0"})
            asset["extras"] = {**asset.get("extras", {}), **extras}

        return bytes(export_glb(trimesh.Scene(mesh),
                                tree_postprocessor=with_extras if extras else None))
    mesh = trimesh.Trimesh(v, f, face_colors=rgba, process=False, maintain_order=True)
    if ft == "ply":
        return bytes(mesh.export(file_type="ply", encoding="binary"))
    buf = io.StringIO()
    np.savetxt(buf, v, fmt="v %.17g %.17g %.17g")
    np.savetxt(buf, f + 1, fmt="f %d %d %d")
    return buf.getvalue().encode()
