"""Stage 1, upload: untrusted bytes -> a checked ``(vertices, faces)`` pair.

Every limit on an upload is checked here, each at one point of the request path:

* :func:`file_type_of` — the format, from the whitelist ``FORMATS`` (``remesh.io``'s list);
* :func:`check_upload` — bytes, and the face / vertex counts a header declares (PLY, OFF, binary
  STL: O(1), so it runs on the event loop; :func:`service.jobs.make_job` calls it, so such an
  oversize mesh never takes a worker);
* :func:`parse_upload` — in the worker: an OBJ's ``v`` / ``f`` lines counted (it has no header,
  and counting is O(bytes): kept off the event loop), then parse (``remesh.io.load``, face order
  kept), refuse an empty result, check the exact counts.

``UploadLimits`` carries the three numbers from ``Settings`` into the worker process.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from remesh.errors import (
    EmptyMeshError,
    TooLargeError,
    TooManyFacesError,
    TooManyVerticesError,
    UnsupportedFormatError,
)
from remesh.io import SUPPORTED_FORMATS, binary_stl_triangles

from .errors import BadParameterError, CoordinateRangeError

if TYPE_CHECKING:  # pragma: no cover
    from .config import Settings

__all__ = [
    "FORMATS",
    "MAX_COORDINATE",
    "check_coordinates",
    "mesh_geometry",
    "pack_geometry",
    "UploadLimits",
    "file_type_of",
    "header_counts",
    "obj_line_counts",
    "check_upload",
    "parse_upload",
    "parse_json_object",
]

#: whitelisted upload formats (file extension, lower case): the formats ``remesh.io`` reads
FORMATS: tuple[str, ...] = tuple(SUPPORTED_FORMATS)


@dataclass(frozen=True)
class UploadLimits:
    """Size limits of one upload (``Settings.max_upload_bytes / max_faces / max_vertices``)."""

    max_bytes: int = 64 * 1024 * 1024
    max_faces: int = 1_000_000
    max_vertices: int = 1_000_000

    @classmethod
    def from_settings(cls, settings: Settings) -> UploadLimits:
        return cls(settings.max_upload_bytes, settings.max_faces, settings.max_vertices)

    def check_bytes(self, n_bytes: int) -> None:
        """:class:`TooLargeError` above ``max_bytes``."""
        if n_bytes > self.max_bytes:
            raise TooLargeError(f"upload has {n_bytes} bytes, the limit is {self.max_bytes}")

    def check_counts(self, n_vertices: int, n_faces: int, verb: str = "has") -> None:
        """:class:`TooManyFacesError` / :class:`TooManyVerticesError` above the limits; ``verb``
        says whether the counts are exact ("has") or read from a header ("declares")."""
        if n_faces > self.max_faces:
            raise TooManyFacesError(
                f"mesh {verb} {n_faces} faces, the limit is {self.max_faces}")
        if n_vertices > self.max_vertices:
            raise TooManyVerticesError(
                f"mesh {verb} {n_vertices} vertices, the limit is {self.max_vertices}")


def file_type_of(filename: str | None, explicit: str | None = None) -> str:
    """The upload's format: the explicit field if given, else the file name's extension."""
    ft = (explicit or "").strip().lower().lstrip(".")
    if not ft and filename and "." in filename:
        ft = filename.rsplit(".", 1)[-1].lower()
    if ft not in FORMATS:
        raise UnsupportedFormatError(
            f"unknown mesh format {ft or '(none)'!r} (from file name {filename!r}); "
            f"supported: {', '.join(FORMATS)}"
        )
    return ft


_PLY_ELEMENT = re.compile(rb"^element\s+(vertex|face)\s+(\d+)\s*$", re.MULTILINE)


def header_counts(data: bytes, file_type: str) -> tuple[int, int]:
    """Lower bounds ``(vertices, faces)`` read from the header alone (0 when unknown): PLY
    ``element`` lines, the OFF counts line, the binary STL triangle count. O(1)."""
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
        if file_type == "stl" and (n := binary_stl_triangles(data)) is not None:
            return 3 * n, n
    except (ValueError, IndexError):  # malformed headers are the parser's business
        pass
    return 0, 0


def obj_line_counts(data: bytes) -> tuple[int, int]:
    """``(vertices, faces)`` an OBJ declares: its ``v`` / ``f`` lines (O(bytes))."""
    return data.count(b"\nv "), data.count(b"\nf ")


def check_upload(data: bytes, file_type: str, limits: UploadLimits) -> None:
    """The O(1) checks before any parsing: bytes, then the counts a header declares."""
    limits.check_bytes(len(data))
    limits.check_counts(*header_counts(data, file_type), verb="declares")


def parse_upload(data: bytes, file_type: str, limits: UploadLimits
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Parse a checked upload: ``(V [V,3] f64, F [F_in,3] i64)`` in the file's face order;
    an OBJ's line counts checked first, :class:`EmptyMeshError` when no triangle is left, the
    exact counts checked."""
    from remesh.io import load

    if file_type == "obj":
        limits.check_counts(*obj_line_counts(data), verb="declares")
    vertices, faces = load(data, file_type)
    if len(faces) == 0 or len(vertices) == 0:
        raise EmptyMeshError(f"the {file_type} file holds no triangles")
    limits.check_counts(len(vertices), len(faces))
    check_coordinates(vertices)
    return vertices, faces


#: the largest coordinate magnitude accepted: far beyond any real unit (1e12 m is 7 au), far
#: below where squared distances and areas overflow float64 (about 1e154)
MAX_COORDINATE = 1e12


def check_coordinates(vertices: np.ndarray) -> None:
    """:class:`~service.errors.CoordinateRangeError` (422) naming the first bad vertex when a
    coordinate is not finite or its magnitude exceeds :data:`MAX_COORDINATE`."""
    v = np.asarray(vertices, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(v).all(axis=1) | (np.abs(v) > MAX_COORDINATE).any(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise CoordinateRangeError(
            f"{int(bad.sum())} of {len(v)} vertices have coordinates that are not finite or "
            f"exceed {MAX_COORDINATE:g} in magnitude (vertex {i}: {v[i].tolist()}); "
            "rescale the mesh or remove stray vertices")


def mesh_geometry(data: bytes, file_type: str, limits: UploadLimits) -> bytes:
    """The parsed upload for a viewer, in the face order every answer uses: little-endian
    ``uint32 V, uint32 F, float32 [V, 3], uint32 [F, 3]`` (runs in a worker)."""
    return pack_geometry(*parse_upload(data, file_type, limits))


def pack_geometry(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """``vertices [V, 3], faces [F, 3]`` -> ``uint32 V, uint32 F, float32 [V, 3], uint32 [F, 3]``
    (little-endian): the viewer's mesh format (uploads and gallery previews)."""
    head = np.array([len(vertices), len(faces)], dtype="<u4")
    return (head.tobytes() + np.asarray(vertices, dtype="<f4").tobytes()
            + np.asarray(faces, dtype="<u4").tobytes())


def parse_json_object(text: str | None, what: str) -> dict[str, Any] | None:
    """``None`` for empty text, else a JSON object (422 for anything else)."""
    if text is None or not text.strip():
        return None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise BadParameterError(f"{what} is not valid JSON: {e}") from None
    if not isinstance(obj, dict):
        raise BadParameterError(f"{what} must be a JSON object, got {type(obj).__name__}")
    return obj
