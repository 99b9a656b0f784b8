"""The part legend of a segmentation model: label id, part name and the colour every coloured
answer uses (``answers.part_colors``), in one place for ``/v1/models``, the coloured PLY / GLB
answers (``X-Legend`` header, the GLB's ``asset.extras``) and the viewer page."""

from __future__ import annotations

import json
import struct
from typing import Any

import numpy as np

from remesh.manifest import Manifest

from .answers import part_colors

__all__ = ["legend", "legends", "face_shares", "glb_with_extras"]


def legend(manifest: Manifest, part_set: str | None = None) -> list[dict[str, Any]]:
    """``[{"id", "name", "color": "#rrggbb"}]`` in the model's label order; for a model over
    several part sets (``label_groups``) those of ``part_set`` (default: the first)."""
    names, ids = list(manifest.labels), (list(manifest.label_ids) if manifest.label_ids
                                         else list(range(len(manifest.labels))))
    if manifest.label_groups:
        g = next((g for g in manifest.label_groups if g["name"] == part_set),
                 manifest.label_groups[0])
        names, ids = [manifest.labels[c] for c in g["channels"]], list(g["label_ids"])
    return [{"id": int(i), "name": name, "color": "#" + "".join(f"{int(c):02x}" for c in rgb)}
            for i, name, rgb in zip(ids, names, part_colors(len(names))[:, :3], strict=True)]


def legends(manifest: Manifest) -> dict[str, list[dict[str, Any]]]:
    """A model over several part sets: each set's :func:`legend`, by its name."""
    return {g["name"]: legend(manifest, g["name"]) for g in manifest.label_groups}


def face_shares(labels: list[int], entries: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``entries`` with ``faces``: the share of the uploaded faces given each part."""
    lab = np.asarray(labels, dtype=np.int64)
    n = max(1, len(lab))
    return [{**e, "faces": round(float((lab == e["id"]).sum()) / n, 6)} for e in entries]


def glb_with_extras(glb: bytes, extras: dict[str, Any]) -> bytes:
    """``glb`` with ``extras`` merged into its JSON chunk's ``asset.extras`` (glTF 2.0 binary:
    12-byte header, then a JSON chunk padded with spaces to 4 bytes, then the BIN chunk)."""
    magic, version, _ = struct.unpack_from("<4sII", glb, 0)
    n, kind = struct.unpack_from("<I4s", glb, 12)
    if magic != b"glTF" or kind != b"JSON":
        raise ValueError("not a binary glTF with a leading JSON chunk")
    doc = json.loads(glb[20:20 + n])
    asset = doc.setdefault("asset", {"version": "2.0"})
    asset["extras"] = {**asset.get("extras", {}), **extras}
    body = json.dumps(doc, separators=(",", ":")).encode()
    body += b" " * (-len(body) % 4)
    rest = glb[20 + n:]
    out = struct.pack("<I4s", len(body), b"JSON") + body + rest
    return struct.pack("<4sII", b"glTF", version, 12 + len(out)) + out
