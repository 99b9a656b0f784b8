"""Remeshing to Loop subdivision sequence connectivity, the index hierarchy and input features.

numpy / scipy / numba / trimesh only: no torch, no web framework. The data flow is
``io.load -> repair -> simplify -> maps.decimate -> subdivide.remesh_surface ->
hierarchy.build_hierarchy -> features.hierarchy_features``; :func:`remesh_mesh` runs it.
"""

from importlib import import_module
from typing import Any

# Each name from the submodule that defines it, imported on first use (PEP 562): a command
# that needs only ``remesh.config`` (``subdivnet --help``) does not load numba and trimesh.
_HOME = {
    "RemeshConfig": "config", "MeshError": "errors", "FEATURE_VERSION": "features",
    "hierarchy_features": "features", "MeshHierarchy": "hierarchy",
    "build_hierarchy": "hierarchy", "SUPPORTED_FORMATS": "io", "load": "io",
    "load_path": "io", "RemeshResult": "pipeline", "remesh_bytes": "pipeline",
    "remesh_mesh": "pipeline", "warmup": "pipeline",
}


def __getattr__(name: str) -> Any:
    if name not in _HOME:
        raise AttributeError(f"module 'remesh' has no attribute {name!r}")
    return getattr(import_module(f".{_HOME[name]}", __name__), name)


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
