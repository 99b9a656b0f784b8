"""The SubdivNet HTTP service (FastAPI + onnxruntime; never torch).

``app.create_app(settings)`` builds the app; ``config.Settings`` holds every knob
(``SUBDIVNET_*``); ``pipeline`` (plain functions, run in worker processes by ``pool``) turns
upload bytes into answers; ``models`` validates ``models/*/manifest.json``; ``gallery`` stores
embeddings (SQLite WAL, or Qdrant); ``errors`` maps every failure to problem+json;
``cli`` adds ``subdivnet serve`` and ``subdivnet gallery add DIR``.

Importing this package imports nothing heavy.
"""

__all__: list[str] = []
