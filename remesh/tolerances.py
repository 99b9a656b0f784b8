"""One frozen set of tolerances for all geometry code (no epsilons scattered around)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Tolerances", "tol"]


@dataclass(frozen=True)
class Tolerances:
    #: relative (to the bounding-box diagonal) distance under which vertices are welded
    merge: float = 1e-8
    #: face area (relative to diagonal**2) under which a face is degenerate
    area: float = 1e-14
    #: barycentric coordinates down to -bary are snapped to 0 and renormalised
    bary: float = 1e-6
    #: generic zero for lengths/areas/determinants in normalised units
    zero: float = 1e-12
    #: dot product of face normals under which a collapse is rejected (large normal change)
    normal_dot: float = 0.2
    #: triangle quality floor; the effective floor is min(quality, quality_rel * worst in patch)
    quality: float = 0.2
    quality_rel: float = 0.9


tol = Tolerances()
