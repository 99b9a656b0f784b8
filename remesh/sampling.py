"""Uniform random points on a triangle surface: the one sampler of the shape descriptors
(:mod:`remesh.descriptors`), the remesh-quality probes (:mod:`remesh.quality`) and the virtual
depth camera (:mod:`remesh.scans`)."""

from __future__ import annotations

import numpy as np

from .features import triangle_areas

__all__ = ["sample_surface"]


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator
                   ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """``(points [n, 3], face of each [n])``: ``n`` points uniform by area (a face drawn with
    probability its share of the area, then a uniform point in it: ``sqrt`` of the first of two
    uniform draws, as in Osada et al.'s shape distributions). A surface of no area gives its
    first vertex ``n`` times."""
    t = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    area = triangle_areas(t)
    if not area.sum() > 0:
        return np.repeat(t[:1, 0], n, axis=0), np.zeros(n, dtype=np.int64)
    f = rng.choice(len(t), size=n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    pts = (t[f, 0] * (1 - r1)[:, None] + t[f, 1] * (r1 * (1 - r2))[:, None]
           + t[f, 2] * (r1 * r2)[:, None])
    return pts, f.astype(np.int64)
