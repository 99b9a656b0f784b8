"""Parameters of the remeshing pipeline."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["LATER_FEATURES", "RemeshConfig", "recorded_features"]


@dataclass(frozen=True)
class RemeshConfig:
    #: requested number of base-mesh faces F_0 (even: a closed triangle mesh has an even count)
    base_faces: int = 96
    #: subdivision depth D; the finest level has F_0 * 4**D faces
    depth: int = 3
    #: seed of the decimation order; N seeds give N different remeshings of one shape
    seed: int = 0
    #: QEM simplification target before the bijective decimation (a few thousand faces)
    work_faces: int = 4000
    #: the base may grow up to this factor of ``base_faces`` when genus or geometry forbid it
    max_base_growth: float = 2.5
    #: a multi-part mesh: parts under 1% of the area are dropped once the base faces of the
    #: larger parts reach this factor of ``base_faces`` (measured on a 150-mesh shapedb sample,
    #: base 96: 2.5 -> Hausdorff p90 10.7%, base p90 304; 5.0 -> see benchmarks/results)
    part_budget_growth: float = 5.0
    #: hard wall-clock budget of one remesh, seconds
    timeout_s: float = 60.0
    #: refuse inputs with more faces than this (before any heavy work)
    max_input_faces: int = 2_000_000
    #: run the watertight reconstruction when repair leaves an open / non-manifold mesh
    allow_reconstruction: bool = True
    #: resolution of the watertight reconstruction (Huang et al. 2018): octree leaf count. The
    #: output size moves in octree-depth steps. Measured on open meshes (psb with 30% cut off,
    #: open test_meshes): 3000 -> 8k-40k faces in 0.2-1 s; 5000 -> up to 70k faces, 2.5 s;
    #: 20000 -> ~155k faces, 2-3 s (then simplified to work_faces anyway)
    reconstruction_resolution: int = 3_000
    #: what becomes of an open part whose holes are not small: "double" (glued to a reversed
    #: copy of itself along its boundary: a closed zero-thickness shell exactly on the input) or
    #: "reconstruct" (watertight reconstruction of those parts together)
    open_parts: str = "double"
    #: when more than ``FOLD_RETRY_SHARE`` (``remesh.pipeline``) of the output faces come out
    #: folded, remesh once more at twice the base size, refusing simplifications that fold
    #: against the input, and keep whichever has fewer folds (``docs/remeshing.md``). Recorded
    #: settings that do not name it predate it: :func:`recorded_features`
    fold_retry: bool = True
    #: the decimation may flatten the patch of a tiny edge (under ``remesh.maps.TINY_EDGE`` of
    #: the typical edge) with the Tutte fallback chart when its LSCM chart is degenerate, so
    #: near-degenerate faces leave the base mesh (``docs/remeshing.md``). Recorded settings that
    #: do not name it predate it: :func:`recorded_features`
    tiny_edge_chart: bool = True
    #: for a mesh of one kept part, closed, the fold retry also counts folds against the
    #: repaired input (the own check compares with the simplified working surface, which may
    #: itself fold), keeps growing the base (``remesh.pipeline.FOLD_RETRY_GROWTHS``) while they
    #: exceed ``remesh.pipeline.INPUT_FOLD_SHARE``, simplifies its retries without folds
    #: (``simplify(fold_free=True)``) and keeps the least folded attempt
    #: (``docs/remeshing.md``). Needs ``fold_retry``. Recorded settings that do not name it
    #: predate it: :func:`recorded_features`
    input_fold_retry: bool = True

    def __post_init__(self) -> None:
        if self.base_faces < 4 or self.base_faces % 2:
            raise ValueError(f"base_faces must be an even integer >= 4, got {self.base_faces}")
        if not 0 <= self.depth <= 6:
            raise ValueError(f"depth must be in [0, 6], got {self.depth}")
        if self.open_parts not in ("double", "reconstruct"):
            raise ValueError(
                f"open_parts must be 'double' or 'reconstruct', got {self.open_parts!r}"
            )
        if self.work_faces < self.base_faces:
            raise ValueError(
                f"work_faces ({self.work_faces}) must be >= base_faces ({self.base_faces})"
            )


#: remesher features added after the first models were trained, on by default since
LATER_FEATURES = ("fold_retry", "tiny_edge_chart", "input_fold_retry")


def recorded_features(settings: Mapping[str, Any]) -> dict[str, bool]:
    """Each of :data:`LATER_FEATURES` in recorded remesh settings (a manifest's ``remesh``, a
    checkpoint's, ``remesh_config.json``): settings that do not name one were made before it
    existed, so without it, and a model trained on them is served without it."""
    return {k: bool(settings.get(k, False)) for k in LATER_FEATURES}

