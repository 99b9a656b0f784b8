"""The part legend of a segmentation model: label id, part name and the colour every coloured
answer uses (:func:`part_colors`), in one place for ``/v1/models``, the segment answers of
stage 4 (``answers.segment``: the ``legend`` field, the ``X-Legend`` header, a GLB's
``asset.extras``) and the viewer page."""

from __future__ import annotations

import colorsys
from typing import Any

import numpy as np

from remesh.manifest import Manifest

__all__ = ["part_colors", "legend", "legends", "face_shares"]


_TAB10 = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
)


def part_colors(n: int) -> np.ndarray:
    """``[n, 4] uint8`` RGBA colours, one crisp colour per part (tab10, then golden-angle hues)."""
    out = np.zeros((n, 4), dtype=np.uint8)
    out[:, 3] = 255
    for i in range(n):
        if i < len(_TAB10):
            out[i, :3] = _TAB10[i]
        else:
            r, g, b = colorsys.hsv_to_rgb((i * 0.618034) % 1.0, 0.65, 0.9)
            out[i, :3] = (int(r * 255), int(g * 255), int(b * 255))
    return out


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
