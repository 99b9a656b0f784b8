"""Coarse checks of a body-part answer on bodies no dataset labels: cartoons, statues, low-poly.

No labels exist for a cartoon figure, yet a sensible answer is easy to state: the top of the
figure is its head, the bottom its feet, the ends of the arms its hands. :func:`coarse_checks`
measures those shares (by area) on the upload's own faces; :func:`low_poly_person` builds a
blocky figure (boxes and a ball, overlapping as a modeller leaves them) whose every primitive
has a known part. ``python -m evaluation.stylised [MODELS_DIR] [--model human-seg]`` prints the
table for the bundled stylised meshes of ``../shared/data/test_meshes`` and the low-poly figure.
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path
from typing import Any

import numpy as np

from remesh.features import triangle_areas

__all__ = ["STYLISED", "coarse_checks", "low_poly_person", "obj_bytes", "primitive_checks",
           "answer_labels"]

#: stylised bodies of ``../shared/data/test_meshes``: file stem -> (up axis, left-right axis)
STYLISED = {"homer": (1, 0), "ogre": (1, 0)}
#: a check passes when at least this share of its faces' area has one of its parts
PASS_SHARE = 0.5

# the low-poly person: (part, centre, size) of axis-aligned boxes, y up, 1.8 units tall,
# arms hanging beside the torso; the head is a ball (centre, radius)
_BOXES = (
    ("torso", (0.0, 1.2, 0.0), (0.40, 0.60, 0.22)),
    *(("upper arm", (s * 0.27, 1.33, 0.0), (0.11, 0.32, 0.11)) for s in (-1, 1)),
    *(("forearm", (s * 0.27, 1.02, 0.0), (0.09, 0.32, 0.09)) for s in (-1, 1)),
    *(("hand", (s * 0.27, 0.79, 0.0), (0.07, 0.16, 0.05)) for s in (-1, 1)),
    *(("thigh", (s * 0.1, 0.69, 0.0), (0.16, 0.42, 0.16)) for s in (-1, 1)),
    *(("calf", (s * 0.1, 0.29, 0.0), (0.12, 0.40, 0.12)) for s in (-1, 1)),
    *(("foot", (s * 0.1, 0.04, 0.06), (0.12, 0.08, 0.26)) for s in (-1, 1)),
)
_HEAD = ((0.0, 1.64, 0.0), 0.13)


def low_poly_person() -> tuple[np.ndarray, np.ndarray, list[str]]:
    """``(vertices [V, 3], faces [F, 3], part of each face)``: boxes and a ball, not joined (as
    a modeller's primitives often are), y up. Each box is split into 2 x 2 quads a side so the
    remesher's nearest-face map has more than one face per side to land on."""
    import trimesh

    parts: list[tuple[str, Any]] = []
    for name, centre, size in _BOXES:
        box = trimesh.creation.box(extents=size).subdivide()
        box.apply_translation(centre)
        parts.append((name, box))
    ball = trimesh.creation.icosphere(2, radius=_HEAD[1])
    ball.apply_translation(_HEAD[0])
    parts.append(("head", ball))
    verts, faces, names, offset = [], [], [], 0
    for name, m in parts:
        verts.append(np.asarray(m.vertices))
        faces.append(np.asarray(m.faces) + offset)
        names += [name] * len(m.faces)
        offset += len(m.vertices)
    return np.concatenate(verts), np.concatenate(faces), names


def obj_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """The figure as an OBJ upload (trimesh's writer, faces in order)."""
    import trimesh

    buf = io.BytesIO()
    trimesh.Trimesh(vertices, faces, process=False).export(buf, file_type="obj")
    return buf.getvalue()


def _share(area: np.ndarray, names: np.ndarray, where: np.ndarray, want: set[str]) -> float:
    total = float(area[where].sum())
    ok = where & np.isin(names, sorted(want))
    return float(area[ok].sum()) / total if total > 0 else float("nan")


def coarse_checks(vertices: np.ndarray, faces: np.ndarray, part_names: list[str],
                  up: int = 1, side: int = 0) -> dict[str, float]:
    """Area shares of a figure's answer (``part_names``: one body-part name per face) that a
    sensible answer puts high: ``head`` (the top 10 % of the height named head), ``feet`` (the
    bottom 5 % named foot or calf) and ``hands`` (the outer 10 % of the arm span, above the
    bottom third of the height, named hand or forearm)."""
    v = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    c = v[faces].mean(axis=1)
    h = (c[:, up] - v[:, up].min()) / max(float(np.ptp(v[:, up])), 1e-12)
    mid = 0.5 * (v[:, side].min() + v[:, side].max())
    reach = np.abs(c[:, side] - mid) / max(0.5 * float(np.ptp(v[:, side])), 1e-12)
    names, area = np.asarray(part_names), triangle_areas(v[faces])
    return {
        "head": _share(area, names, h > 0.9, {"head"}),
        "feet": _share(area, names, h < 0.05, {"foot", "calf"}),
        "hands": _share(area, names, (reach > 0.9) & (h > 1 / 3), {"hand", "forearm"}),
    }


def primitive_checks(vertices: np.ndarray, faces: np.ndarray, truth: list[str],
                     part_names: list[str]) -> dict[str, float]:
    """Per part of the low-poly person: the share of that primitive's area named as it."""
    names, truth_a = np.asarray(part_names), np.asarray(truth)
    area = triangle_areas(np.asarray(vertices, dtype=np.float64)[np.asarray(faces)])
    return {p: _share(area, names, truth_a == p, {p}) for p in sorted(set(truth))}


def answer_labels(entry, data: bytes, file_type: str, votes: int = 1) -> tuple[list[str], bool]:
    """The service's answer (``service.jobs.run_job``) for an upload: one part name per uploaded
    face, and whether it was in distribution."""
    from service.jobs import make_job, run_job

    a = run_job(make_job(entry, "segment", data, file_type, seeds=tuple(range(votes)))).answer
    names = dict(zip(entry.manifest.label_ids, entry.manifest.labels, strict=True))
    return [names[int(x)] for x in a.labels], bool(a.in_distribution)


def _main() -> None:

    from remesh.io import load_path
    from service.registry import ModelRegistry

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="?", type=Path, default=Path("models"))
    ap.add_argument("--model", default="human-seg")
    ap.add_argument("--votes", type=int, default=4)
    ap.add_argument("--data", type=Path, default=Path("../shared/data/test_meshes"))
    args = ap.parse_args()
    entry = ModelRegistry.load(args.models).resolve("segment", args.model)
    print(f"| {args.model}, votes {args.votes} | head at the top | feet at the bottom | "  # noqa: T201
          "hands at the arms' ends | in distribution |\n|---|---|---|---|---|")
    for stem, (up, side) in STYLISED.items():
        path = args.data / f"{stem}.obj"
        if not path.is_file():
            continue
        v, f = load_path(path)
        names, ind = answer_labels(entry, path.read_bytes(), "obj", args.votes)
        c = coarse_checks(v, f, names, up, side)
        print(f"| {stem} | {c['head']:.0%} | {c['feet']:.0%} | {c['hands']:.0%} | {ind} |")  # noqa: T201
    v, f, truth = low_poly_person()
    names, ind = answer_labels(entry, obj_bytes(v, f), "obj", args.votes)
    c = coarse_checks(v, f, names)
    p = primitive_checks(v, f, truth, names)
    print(f"| low-poly person | {c['head']:.0%} | {c['feet']:.0%} | {c['hands']:.0%} | {ind} |")  # noqa: T201
    print("\nlow-poly person, share of each primitive named as it: "  # noqa: T201
          + ", ".join(f"{k} {x:.0%}" for k, x in p.items()))


if __name__ == "__main__":
    _main()
