"""Remeshing to Loop subdivision sequence connectivity, the index hierarchy and input features.

numpy / scipy / numba / trimesh only: no torch, no web framework. The data flow is
``io.load -> repair -> simplify -> maps.decimate -> subdivide.remesh_surface ->
hierarchy.build_hierarchy -> features.hierarchy_features``; :func:`remesh_mesh` runs it.
"""

from .config import RemeshConfig
from .errors import MeshError
from .features import FEATURE_VERSION, hierarchy_features
from .hierarchy import MeshHierarchy, build_hierarchy
from .io import SUPPORTED_FORMATS, load, load_path
from .pipeline import RemeshResult, remesh_bytes, remesh_mesh, warmup

__all__ = [
    "FEATURE_VERSION",
    "SUPPORTED_FORMATS",
    "MeshError",
    "MeshHierarchy",
    "RemeshConfig",
    "RemeshResult",
    "build_hierarchy",
    "hierarchy_features",
    "load",
    "load_path",
    "remesh_bytes",
    "remesh_mesh",
    "warmup",
]
