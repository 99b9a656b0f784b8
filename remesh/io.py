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

- OBJ and OFF (text) are parsed here directly (OBJ: ``v``/``f`` statements, ``i/j/k`` corners,
  negative relative indices, ``\\`` line continuation; all objects/groups/materials concatenated
  in file order);
- PLY is read with trimesh's PLY element parser (binary files whose face lists vary in length,
  which trimesh cannot read, with a small reader here) and triangulated here;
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
import re
import struct
from pathlib import Path

import numpy as np
import trimesh
from trimesh.exchange import ply as _ply

from .errors import EmptyMeshError, MeshError, MeshParseError, UnsupportedFormatError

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


def fan_triangulate(flat: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Fan-triangulate polygons in place.

    ``flat: [sum(counts)] int64`` corner indices of all polygons back to back, ``counts: [P]``
    corners per polygon. Returns ``[sum(max(counts - 2, 0)), 3] int64``: polygon ``i`` becomes
    ``(p0, p_k, p_{k+1})`` for ``k = 1 .. n-2``, at its position.
    """
    flat = np.asarray(flat, dtype=np.int64)
    counts = np.asarray(counts, dtype=np.int64)
    if len(counts) and np.all(counts == 3):
        return flat.reshape(-1, 3)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    n_tri = np.maximum(counts - 2, 0)
    owner = np.repeat(np.arange(len(counts)), n_tri)
    # k = 1 .. n-2 within each polygon
    first_tri = np.concatenate([[0], np.cumsum(n_tri)[:-1]]).astype(np.int64)
    k = np.arange(int(n_tri.sum()), dtype=np.int64) - first_tri[owner] + 1
    s = starts[owner]
    return np.stack([flat[s], flat[s + k], flat[s + k + 1]], axis=1)


# ----------------------------------------------------------------------------- text formats
def _decode(data: bytes) -> str:
    if b"\x00" in data[:4096]:
        raise MeshParseError("binary data where a text format was expected")
    return data.decode("utf-8", errors="replace")


def _floats(rows: list[list[str]], what: str) -> np.ndarray:
    try:
        return np.array(rows, dtype=np.float64).reshape(-1, 3)
    except (ValueError, TypeError) as e:
        raise MeshParseError(f"malformed {what} coordinates: {e}") from e


#: a line the fast OBJ path does not handle (anything but v/vt/vn/f/o/g/s/usemtl/mtllib/#/blank)
_OBJ_OTHER = re.compile(
    r"^(?![ \t]*(?:v|vt|vn|f|o|g|s|usemtl|mtllib)[ \t]|[ \t]*#|[ \t]*\r?$)", re.M
)
_OBJ_V = re.compile(r"^[ \t]*v[ \t]+([^\n]*)", re.M)
_OBJ_F = re.compile(r"^[ \t]*f[ \t]+([^\n]*)", re.M)


def _parse_obj_triangles(text: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Fast path: only common statements, ``v x y z`` and triangles with positive indices."""
    if _OBJ_OTHER.search(text):
        return None
    v_rows, f_rows = _OBJ_V.findall(text), _OBJ_F.findall(text)
    if not v_rows or not f_rows:
        return None
    v_tok, f_text = " ".join(v_rows).split(), " ".join(f_rows)
    if len(v_tok) != 3 * len(v_rows) or "-" in f_text:
        return None
    f_tok = re.sub(r"/\S*", "", f_text).split()
    if len(f_tok) != 3 * len(f_rows) or any(len(r.split()) != 3 for r in f_rows):
        return None
    try:
        vertices = np.array(v_tok, dtype=np.float64).reshape(-1, 3)
        faces = np.array(f_tok, dtype=np.int64).reshape(-1, 3) - 1
    except ValueError:
        return None
    return vertices, faces


def _parse_obj(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    text = _decode(data).replace("\\\r\n", " ").replace("\\\n", " ")
    fast = _parse_obj_triangles(text)
    if fast is not None:
        return fast
    verts: list[list[str]] = []
    corners: list[str] = []
    counts: list[int] = []
    nv_at: list[int] = []
    n_known = n_unknown = 0
    for line in text.splitlines():
        tok = line.split()
        if not tok:
            continue
        key = tok[0]
        if key == "v":
            if len(tok) < 4:
                raise MeshParseError(f"OBJ vertex needs 3 coordinates, got {line[:60]!r}")
            verts.append(tok[1:4])
        elif key == "f":
            corners.extend(tok[1:])
            counts.append(len(tok) - 1)
            nv_at.append(len(verts))
        elif key[0] == "#" or key in _OBJ_KEYS:
            n_known += 1
        else:
            n_unknown += 1
    if n_unknown > len(verts) + len(counts) + n_known or not (verts or counts or n_known):
        raise MeshParseError(f"not an OBJ file: {n_unknown} lines are not OBJ statements")
    vertices = _floats(verts, "OBJ vertex")
    try:
        idx = np.array(
            [int(c.split("/", 1)[0]) if "/" in c else int(c) for c in corners], dtype=np.int64
        )
    except ValueError as e:
        raise MeshParseError(f"malformed OBJ face index: {e}") from e
    cnt = np.array(counts, dtype=np.int64)
    if np.any(idx == 0):
        raise MeshParseError("OBJ face index 0 (indices are 1-based)")
    # positive: 1-based; negative: relative to the vertices defined so far
    base = np.repeat(np.array(nv_at, dtype=np.int64), cnt)
    idx = np.where(idx > 0, idx - 1, base + idx)
    return vertices, fan_triangulate(idx, cnt)


_OBJ_KEYS = frozenset(
    "vt vn vp l p o g s mtllib usemtl usemap maplib lod bevel c_interp d_interp shadow_obj "
    "trace_obj cstype deg bmat step curv curv2 surf parm trim hole scrv sp end con mg ctech "
    "stech".split()
)
_OFF_HEADER = re.compile(r"^(ST)?(C)?(N)?(4)?(n)?OFF$")


def _parse_off_triangles(text: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Fast path: no comments, ``OFF nv nf ne``, 3 coordinates per vertex, only triangles."""
    if "#" in text:
        return None
    tok = text.split()
    if len(tok) < 4 or tok[0] not in ("OFF", "COFF", "NOFF", "CNOFF"):
        return None
    try:
        n_v, n_f = int(tok[1]), int(tok[2])
        if n_v < 0 or n_f <= 0 or len(tok) != 4 + 3 * n_v + 4 * n_f:
            return None
        vertices = np.array(tok[4 : 4 + 3 * n_v], dtype=np.float64).reshape(-1, 3)
        faces = np.array(tok[4 + 3 * n_v :], dtype=np.int64).reshape(-1, 4)
    except ValueError:
        return None
    if not np.all(faces[:, 0] == 3):
        return None
    return vertices, np.ascontiguousarray(faces[:, 1:])


def _parse_off(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    text = _decode(data)
    fast = _parse_off_triangles(text)
    if fast is not None:
        return fast
    lines = []
    for raw in text.splitlines():
        s = raw.split("#", 1)[0].split()
        if s:
            lines.append(s)
    if not lines or not _OFF_HEADER.match(lines[0][0]):
        raise MeshParseError(f"OFF header expected, got {(lines[0][0] if lines else '')[:20]!r}")
    if "4" in lines[0][0] or "n" in lines[0][0]:
        raise MeshParseError(f"only 3D OFF files are supported, got {lines[0][0]!r}")
    rest = lines[0][1:] if len(lines[0]) > 1 else None
    pos = 1
    if rest is None:
        if len(lines) < 2:
            raise MeshParseError("OFF file is missing the vertex/face count line")
        rest, pos = lines[1], 2
    try:
        n_v, n_f = int(rest[0]), int(rest[1])
    except (ValueError, IndexError) as e:
        raise MeshParseError(f"malformed OFF count line {rest!r}") from e
    if n_v < 0 or n_f < 0 or pos + n_v + n_f > len(lines):
        raise MeshParseError(f"OFF file declares {n_v} vertices and {n_f} faces but is shorter")
    vertices = _floats([s[:3] for s in lines[pos : pos + n_v]], "OFF vertex")
    face_lines = lines[pos + n_v : pos + n_v + n_f]
    try:
        cnt = np.array([int(s[0]) for s in face_lines], dtype=np.int64)
        if np.any(cnt < 0) or any(len(s) < c + 1 for s, c in zip(face_lines, cnt, strict=True)):
            raise MeshParseError("OFF face line shorter than its corner count")
        flat = np.array(
            [x for s, c in zip(face_lines, cnt, strict=True) for x in s[1 : c + 1]], dtype=np.int64
        )
    except ValueError as e:
        raise MeshParseError(f"malformed OFF face line: {e}") from e
    return vertices, fan_triangulate(flat, cnt)


# ----------------------------------------------------------------------------- binary / scenes
_PLY_TYPES = {
    "char": "b", "int8": "b", "uchar": "B", "uint8": "B", "short": "h", "int16": "h",
    "ushort": "H", "uint16": "H", "int": "i", "int32": "i", "uint": "I", "uint32": "I",
    "float": "f", "float32": "f", "double": "d", "float64": "d",
}  # fmt: skip
_PLY_INDEX_NAMES = ("vertex_indices", "vertex_index")


def _ply_binary_ragged(data: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Binary PLY whose face lists vary in length (trimesh reads fixed-length lists only).
    Returns ``vertices [V, 3]``, flat corner indices and corners per face."""
    end = data.find(b"end_header")
    if end < 0:
        raise MeshParseError("PLY header has no end_header")
    body = data.index(b"\n", end) + 1
    elements: list[tuple[str, int, list[list[str]]]] = []
    order = "<"
    for line in data[:end].decode("ascii", errors="replace").splitlines():
        tok = line.split()
        if tok[:1] == ["format"]:
            order = ">" if "big" in tok[1] else "<"
        elif tok[:1] == ["element"]:
            elements.append((tok[1], int(tok[2]), []))
        elif tok[:1] == ["property"] and elements:
            elements[-1][2].append(tok[1:])
    pos, vertices, flat, counts = body, None, [], []
    for name, count, props in elements:
        if all(p[0] != "list" for p in props):
            dtype = np.dtype([(p[1], order + _PLY_TYPES[p[0]]) for p in props])
            if pos + count * dtype.itemsize > len(data):
                raise MeshParseError(f"PLY element {name!r} runs past the end of the file")
            arr = np.frombuffer(data, dtype, count, pos)
            pos += count * dtype.itemsize
            if name == "vertex":
                vertices = np.stack([arr[k].astype(np.float64) for k in "xyz"], axis=1)
            continue
        if count > len(data) - pos:  # every record takes at least one byte
            raise MeshParseError(f"PLY element {name!r} declares {count} records, file too short")
        for _ in range(count):
            for p in props:
                if p[0] != "list":
                    pos += struct.calcsize(_PLY_TYPES[p[0]])
                    continue
                ct, it = order + _PLY_TYPES[p[1]], order + _PLY_TYPES[p[2]]
                (c,) = struct.unpack_from(ct, data, pos)
                pos += struct.calcsize(ct)
                vals = struct.unpack_from(f"{order}{c}{_PLY_TYPES[p[2]]}", data, pos)
                pos += c * struct.calcsize(it)
                if name == "face" and p[-1] in _PLY_INDEX_NAMES:
                    flat.extend(vals)
                    counts.append(c)
    if vertices is None:
        raise EmptyMeshError("PLY file has no vertices")
    return vertices, np.array(flat, dtype=np.int64), np.array(counts, dtype=np.int64)


def _parse_ply(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    f = io.BytesIO(data)
    elements, is_ascii, _ = _ply._parse_header(f)
    try:
        (_ply._ply_ascii if is_ascii else _ply._ply_binary)(elements, f)
    except ValueError:
        if is_ascii:
            raise
        vertices, flat, counts = _ply_binary_ragged(data)
        return vertices, fan_triangulate(flat, counts)
    vd = elements["vertex"]["data"] if "vertex" in elements else None
    if vd is None or len(vd["x"]) == 0:
        raise EmptyMeshError("PLY file has no vertices")
    vertices = np.stack([np.asarray(vd[k], dtype=np.float64) for k in "xyz"], axis=1)
    if "face" not in elements or not len(elements["face"].get("data", ())):
        raise EmptyMeshError("PLY file has no faces")
    fd = elements["face"]["data"]
    names = ("vertex_indices", "vertex_index")
    if isinstance(fd, dict):
        key = next((n for n in names if n in fd), next(iter(fd)))
        polys = fd[key]
    else:
        fields = fd.dtype.names
        key = next((n for n in names if n in fields), fields[0])
        polys = fd[key]["f1"] if fd[key].dtype.names else fd[key]
    if isinstance(polys, np.ndarray) and polys.dtype != object and polys.ndim == 2:
        cnt = np.full(len(polys), polys.shape[1], dtype=np.int64)
        flat = polys.reshape(-1)
    else:
        seq = [np.asarray(p, dtype=np.int64).reshape(-1) for p in polys]
        cnt = np.array([len(p) for p in seq], dtype=np.int64)
        flat = np.concatenate(seq) if seq else np.zeros(0, np.int64)
    return vertices, fan_triangulate(flat, cnt)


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


def _looks_like(data: bytes, file_type: str) -> bool:
    """Cheap magic check, so garbage that trimesh would load as an empty mesh is a parse error."""
    head = data[:256].lstrip()
    if file_type == "stl":
        if head[:5].lower() == b"solid":
            return True
        n = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
        return n >= 0 and len(data) == 84 + 50 * n
    if file_type == "glb":
        return data[:4] == b"glTF"
    if file_type == "gltf":
        return head[:1] == b"{"
    if file_type == "ply":
        return data[:3] == b"ply"
    return True


_PARSERS = {"obj": _parse_obj, "off": _parse_off, "ply": _parse_ply}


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
        parse = _PARSERS.get(ft)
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
        raise MeshParseError(
            f"face index out of range: expected [0, {len(vertices)}), got [{lo}, {hi}]"
        )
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
) -> bytes:
    """Serialise a mesh (e.g. a coloured segmentation) for download.

    ``vertices: [V, 3]``, ``faces: [F, 3]``, ``face_colors: [F, 3|4]`` uint8 (or float in [0, 1]).
    ``file_type``: ``"ply"`` (binary, per-face colours, vertices shared), ``"glb"`` (vertices
    unshared, 3 per face, coloured per vertex with the face colour so colours stay crisp) or
    ``"obj"`` (geometry only). Face order is kept.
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
        return bytes(mesh.export(file_type="glb"))
    mesh = trimesh.Trimesh(v, f, face_colors=rgba, process=False, maintain_order=True)
    if ft == "ply":
        return bytes(mesh.export(file_type="ply", encoding="binary"))
    buf = io.StringIO()
    np.savetxt(buf, v, fmt="v %.17g %.17g %.17g")
    np.savetxt(buf, f + 1, fmt="f %d %d %d")
    return buf.getvalue().encode()
