"""HTTP routers, one per endpoint group: tasks (classify, segment, embed), galleries, meta
(models, health, metrics)."""

from . import galleries, meta, tasks

__all__ = ["tasks", "galleries", "meta"]
