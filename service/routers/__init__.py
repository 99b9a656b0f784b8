"""HTTP routers, one per endpoint group: tasks (classify, segment, embed), galleries, meta
(models, health, metrics), web (the viewer page, offline API docs)."""

from . import galleries, meta, tasks, web

__all__ = ["tasks", "galleries", "meta", "web"]
