"""HTTP routers, one per endpoint group: inference, galleries, meta (models, health, metrics)."""

from . import galleries, inference, meta

__all__ = ["inference", "galleries", "meta"]
