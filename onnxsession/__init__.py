"""The one way this project opens an onnxruntime session: below both the service
(``service.inference`` keeps one per model and process) and the export (its parity check runs
the model exactly as served), so neither imports the other. onnxruntime is imported when a
session is made, never at module import; nothing else of this project is imported here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["session_options", "open_session"]


def session_options(threads: int = 1) -> Any:
    """The onnxruntime options of every session (serving and the export parity check):
    ``threads`` intra-op threads, one inter-op thread, no spinning, sequential (DESIGN.md: on 2
    cores, one thread per worker and ``allow_spinning=0`` beat every other setting)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.add_session_config_entry("session.inter_op.allow_spinning", "0")
    opts.log_severity_level = 3
    return opts


def open_session(path: str | Path, threads: int = 1) -> Any:
    """A new CPU ``InferenceSession`` on :func:`session_options`."""
    import onnxruntime as ort

    return ort.InferenceSession(str(path), sess_options=session_options(threads),
                                providers=["CPUExecutionProvider"])
