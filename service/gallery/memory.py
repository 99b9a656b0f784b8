"""The in-memory side of the embedded gallery store (:mod:`service.gallery.sqlite`): one
gallery's unit vectors as a ``[N, E] float32`` matrix with ids and metadata alongside, and exact
top-k search by one matrix-vector product and a partial sort."""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import Hit

__all__ = ["MemoryIndex"]


def _scores(matrix: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``matrix [N, E] @ q [E] -> [N]`` without BLAS threads: a multi-threaded sgemv on a busy
    2-core machine measured 16-20 ms for 100k x 16 against 0.9 ms here (SIMD, one thread)."""
    return np.einsum("ij,j->i", matrix, q)


def _code_key(v: Any) -> tuple[str, Any] | None:
    """Hashable, type-tagged key of a filterable scalar (bool and int kept apart), else None."""
    if isinstance(v, bool | int | str) and not isinstance(v, float):
        return (type(v).__name__, v)
    return None


class MemoryIndex:
    """One gallery in memory: rows ``[0, n)`` of ``matrix [cap, dim]`` are live.

    Metadata filters are vectorised: per metadata key, ``codes[key] [cap] int32`` holds a code
    of each row's scalar value (``-1``: key absent or not a filterable scalar), so a filter is a
    few ``np.isin`` over ``[N]`` instead of a Python loop over rows.
    """

    def __init__(self, dim: int) -> None:
        self.dim = dim
        self.matrix = np.zeros((16, dim), dtype=np.float32)
        self.ids: list[str] = []
        self.meta: list[dict[str, Any]] = []
        self.pos: dict[str, int] = {}
        self.codes: dict[str, np.ndarray] = {}
        self.vocab: dict[str, dict[tuple[str, Any], int]] = {}

    @property
    def n(self) -> int:
        return len(self.ids)

    def _grow(self) -> None:
        cap = 2 * len(self.matrix)
        grown = np.zeros((cap, self.dim), dtype=np.float32)
        grown[: self.n] = self.matrix[: self.n]
        self.matrix = grown
        for key, arr in self.codes.items():
            wide = np.full(cap, -1, dtype=np.int32)
            wide[: len(arr)] = arr
            self.codes[key] = wide

    def _set_codes(self, row: int, metadata: dict[str, Any]) -> None:
        for arr in self.codes.values():
            arr[row] = -1
        for key, v in metadata.items():
            ck = _code_key(v)
            if ck is None:
                continue
            if key not in self.codes:
                self.codes[key] = np.full(len(self.matrix), -1, dtype=np.int32)
                self.vocab[key] = {}
            vocab = self.vocab[key]
            self.codes[key][row] = vocab.setdefault(ck, len(vocab))

    def put(self, shape_id: str, vec: np.ndarray, metadata: dict[str, Any]) -> None:
        row = self.pos.get(shape_id)
        if row is None:
            row = self.n
            if row == len(self.matrix):
                self._grow()
            self.ids.append(shape_id)
            self.meta.append(metadata)
            self.pos[shape_id] = row
        else:
            self.meta[row] = metadata
        self.matrix[row] = vec
        self._set_codes(row, metadata)

    def remove(self, shape_id: str) -> None:
        row = self.pos.pop(shape_id)
        last = self.n - 1
        if row != last:  # move the last row into the hole
            self.matrix[row] = self.matrix[last]
            self.ids[row] = self.ids[last]
            self.meta[row] = self.meta[last]
            self.pos[self.ids[row]] = row
            for arr in self.codes.values():
                arr[row] = arr[last]
        for arr in self.codes.values():
            arr[last] = -1
        self.ids.pop()
        self.meta.pop()

    def _rows(self, flt: dict[str, list[Any]]) -> np.ndarray:
        """Row ids ``[M]`` whose metadata pass the filter."""
        mask = np.ones(self.n, dtype=bool)
        for key, allowed in flt.items():
            arr, vocab = self.codes.get(key), self.vocab.get(key, {})
            wanted = [vocab[ck] for a in allowed if (ck := _code_key(a)) in vocab]
            if arr is None or not wanted:
                return np.zeros(0, dtype=np.int64)
            mask &= np.isin(arr[: self.n], wanted)
        return np.flatnonzero(mask)

    def search(self, q: np.ndarray, k: int, flt: dict[str, list[Any]] | None) -> list[Hit]:
        n = self.n
        if n == 0 or k <= 0:
            return []
        if flt is not None:
            rows = self._rows(flt)
            if rows.size == 0:
                return []
            sub = _scores(self.matrix[rows], q)  # [M]
        else:
            rows, sub = None, _scores(self.matrix[:n], q)  # [N]
        k = min(k, sub.shape[0])
        top = np.argpartition(-sub, k - 1)[:k] if k < sub.shape[0] else np.arange(sub.shape[0])
        top = top[np.argsort(-sub[top], kind="stable")]
        idx = rows[top] if rows is not None else top
        return [Hit(self.ids[i], float(sub[j]), dict(self.meta[i]))
                for i, j in zip(idx.tolist(), top.tolist(), strict=True)]
