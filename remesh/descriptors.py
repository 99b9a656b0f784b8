"""Classic global shape descriptors: the baseline a learned model has to beat.

The descriptors of the Utrecht multimedia-retrieval course (after Osada et al., "Shape
Distributions", 2002): the mesh is centred on its area-weighted centroid, turned into its
principal axes (signed by the third moment along each axis), and scaled to a unit bounding-box
diagonal; then

* six global figures: surface area, compactness ``A^3 / (36 pi V^2)``, bounding-box volume,
  rectangularity ``V / V_box``, convexity ``V / V_hull`` and eccentricity ``lambda_1 / lambda_3``
  (largest over smallest principal moment); compactness and eccentricity as ``log(1 + x)``
  (both are unbounded: a flat sheet's volume is near 0);
* five shape distributions of ``samples`` random surface points (area-weighted), ``bins`` bins
  each, normalised to sum 1: A3 (the angle at the middle one of three points), D1 (distance to
  the centroid), D2 (distance between two points), D3 (square root of the area of three
  points' triangle), D4 (cube root of the volume of four points' tetrahedron).

``V`` is the absolute signed volume (divergence theorem); for an open or multi-part upload it
is only an estimate, as it is in the course. Everything is numpy, deterministic given ``seed``.
"""

from __future__ import annotations

import numpy as np

from .sampling import sample_surface

__all__ = ["DESCRIPTOR_NAMES", "HISTOGRAMS", "shape_descriptors", "descriptor_blocks"]

GLOBALS = ("area", "compactness", "box_volume", "rectangularity", "convexity", "eccentricity")
HISTOGRAMS = ("A3", "D1", "D2", "D3", "D4")
#: upper end of each histogram's range on a unit-diagonal shape (A3 in radians)
_RANGES = {"A3": np.pi, "D1": 1.0, "D2": 1.0, "D3": (np.sqrt(3.0) / 4.0) ** 0.5,
           "D4": (1.0 / (6.0 * np.sqrt(2.0))) ** (1.0 / 3.0)}


def DESCRIPTOR_NAMES(bins: int = 20) -> list[str]:  # noqa: N802 - a table of names
    """The name of each entry of :func:`shape_descriptors`' vector."""
    return [*GLOBALS, *(f"{h}_{i}" for h in HISTOGRAMS for i in range(bins))]


def descriptor_blocks(bins: int = 20) -> list[slice]:
    """The globals, then each histogram, as slices of the vector (for per-block weighting)."""
    n = len(GLOBALS)
    return [slice(0, n)] + [slice(n + i * bins, n + (i + 1) * bins) for i in range(len(HISTOGRAMS))]


def _normalised(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centred, in principal axes (third-moment signs), unit bounding-box diagonal;
    ``(vertices, principal moments descending)``."""
    v = np.asarray(vertices, dtype=np.float64)
    tri = v[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    w = area / max(area.sum(), 1e-300)
    centres = tri.mean(axis=1)
    c = (w[:, None] * centres).sum(axis=0)
    x = centres - c
    cov = (w[:, None, None] * np.einsum("ni,nj->nij", x, x)).sum(axis=0)
    moments, axes = np.linalg.eigh(cov)
    order = np.argsort(moments)[::-1]
    moments, axes = moments[order], axes[:, order]
    p = (v - c) @ axes
    third = (w[:, None] * ((x @ axes) ** 3)).sum(axis=0)
    p *= np.where(third < 0, -1.0, 1.0)
    diag = np.linalg.norm(p.max(axis=0) - p.min(axis=0))
    return p / max(diag, 1e-300), np.maximum(moments, 0.0)


def _volume(v: np.ndarray, faces: np.ndarray) -> float:
    t = v[faces]
    return float(abs(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum()) / 6.0)


def _samples(v: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    return sample_surface(v, faces, n, rng)[0]


def _hist(values: np.ndarray, top: float, bins: int) -> np.ndarray:
    h, _ = np.histogram(np.clip(values, 0.0, top), bins=bins, range=(0.0, top))
    return h / max(h.sum(), 1)


def shape_descriptors(vertices: np.ndarray, faces: np.ndarray, samples: int = 20_000,
                      bins: int = 20, seed: int = 0) -> np.ndarray:
    """``[6 + 5 * bins]`` float64: the globals, then A3, D1, D2, D3, D4 (module docstring)."""
    import trimesh

    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    v, moments = _normalised(vertices, f)
    rng = np.random.default_rng(seed)
    t = v[f]
    area = float(0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]),
                                      axis=1).sum())
    vol = _volume(v, f)
    box = float(np.prod(v.max(axis=0) - v.min(axis=0)))
    try:
        hull = float(trimesh.Trimesh(v, f, process=False).convex_hull.volume)
    except Exception:  # noqa: BLE001 - a flat or degenerate point set has no hull volume
        hull = 0.0
    eps = 1e-12
    glob = [area, area ** 3 / (36.0 * np.pi * max(vol, eps) ** 2), box, vol / max(box, eps),
            vol / max(hull, eps), moments[0] / max(moments[2], eps)]
    glob = [float(np.log1p(g)) if k in (1, 5) else float(g) for k, g in enumerate(glob)]
    p = [_samples(v, f, samples, rng) for _ in range(4)]
    a, b, c = p[0] - p[1], p[2] - p[1], p[2] - p[0]
    cos = np.einsum("ij,ij->i", a, b) / np.maximum(
        np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), eps)
    a3 = np.arccos(np.clip(cos, -1.0, 1.0))
    centroid = np.zeros(3)
    d1 = np.linalg.norm(p[0] - centroid, axis=1)
    d2 = np.linalg.norm(p[0] - p[1], axis=1)
    d3 = np.sqrt(0.5 * np.linalg.norm(np.cross(-a, c), axis=1))
    d4 = np.cbrt(np.abs(np.einsum("ij,ij->i", p[1] - p[0], np.cross(p[2] - p[0], p[3] - p[0])))
                 / 6.0)
    hists = [_hist(x, _RANGES[name], bins)
             for name, x in zip(HISTOGRAMS, (a3, d1, d2, d3, d4), strict=True)]
    return np.concatenate([np.asarray(glob), *hists])
