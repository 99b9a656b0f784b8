"""Polygon file formats parsed here (OBJ, OFF, PLY), keeping the file's face order.

trimesh reorders the triangles of quads and mixed polygon files (see :mod:`remesh.io`), so these
three formats are read by our own parsers: OBJ (``v``/``f`` statements, ``i/j/k`` corners, negative
relative indices, ``\\`` line continuation; every object/group/material concatenated in file
order), OFF (text, with the optional colour/normal/texture header variants), PLY (trimesh's
element parser; binary files whose face lists vary in length with a small reader here). Each
parser returns ``(vertices [V,3] f64, faces [F,3] i64)`` with polygons fan-triangulated in place
(:func:`fan_triangulate`).
"""

from __future__ import annotations

import io
import re
import struct

import numpy as np
from trimesh.exchange import ply as _ply

from .errors import EmptyMeshError, MeshParseError

__all__ = ["fan_triangulate", "PARSERS"]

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


PARSERS = {"obj": _parse_obj, "off": _parse_off, "ply": _parse_ply}
