"""Batch runs, on this machine or past it: one executor (:mod:`batch.executor`: a local
process pool or a Ray actor pool, :mod:`batch.ray_runner`, behind one ``imap``) and
fsspec-style input / output locations (:mod:`batch.uris`).

This package is a bottom layer, like ``remesh/``: it imports none of ``remesh``, ``service``,
``model_export``, ``evaluation``, torch, fastapi or onnxruntime. The per-mesh job and the
worker set-up are handed to it as importable functions, so a Ray worker runs exactly the code
the local process pool runs. ``ray`` and ``fsspec`` are imported only when used (the ``ray``
extra).
"""

from __future__ import annotations

__all__ = ["base", "executor", "ray_runner", "uris"]
