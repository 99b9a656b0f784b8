"""The SubdivNet HTTP service (FastAPI + onnxruntime; never torch, never ``model_export``).

A request, stage by stage (a file each; ``docs/architecture.md`` walks one upload through them):
``routers/`` read the upload -> ``runtime`` -> ``jobs.make_job`` (``upload`` limits checked)
-> ``pool`` (a worker process, set up by ``worker``) -> ``jobs.run_job``: ``upload`` (parse)
-> ``remeshing`` -> ``inference`` (sessions, batching, padding) -> ``answers`` (voting).

Around it: ``app.create_app(settings)`` with ``middleware`` (body limit, access log);
``config.Settings`` holds every knob (``SUBDIVNET_*``); ``registry`` validates
``models/*/manifest.json``; ``gallery`` stores embeddings (SQLite WAL, or Qdrant); ``errors``
maps every failure to problem+json through one status table; ``cli`` adds ``subdivnet serve``
and ``subdivnet gallery add DIR``.

Importing this package imports nothing heavy.
"""

__all__: list[str] = []
