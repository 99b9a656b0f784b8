"""Model inputs for a batch of hierarchies: the named ONNX inputs of ``remesh/manifest.py``.

Used by training (``model_export``) and serving alike, so both pad, index and mask the same way.

Padding happens at the base level. A batch of meshes with base sizes ``n_b`` is padded to
``N >= max n_b`` base faces. In block layout a face ``f`` of level ``d`` is
``f = p * n + i``: its base ancestor is ``i = f % n`` and ``p = f // n in [0, 4**d)`` names the
path of child choices from that ancestor (child ``k`` of ``g`` is ``k * F_{d-1} + g``, so one
subdivision maps ``p -> k * 4**(d-1) + p``, independent of ``n``). Keeping the path and the
ancestor but widening the base gives the padded id::

    f' = (f // n) * N + (f % n)          # pad_face_ids(f, n, N)

which is again block layout for base size ``N`` (the children of ``f'`` are the padded ids of the
children of ``f``). Padded faces are those with ``f' % N >= n``: a padded base face ``i`` and all
its descendants ``p * N + i``. They point to themselves in every index input, have zero features
and ``mask[b, i] = 0``.

Training can also *pack* a batch (``model_inputs(..., packed=True)``): the meshes are laid side
by side in one batch row of ``N = sum n_b`` base faces, mesh ``b`` at base offset ``o_b``::

    f' = (f // n) * N + o_b + (f % n)    # pad_face_ids(f, n, N, o_b)

again block layout (the disjoint union is a mesh of base size ``N``), with no padded face, so a
batch costs its real faces only. ``mask`` is then ``[B, N]`` with row ``b`` marking mesh ``b``'s
base faces: masked BatchNorm takes its statistics over the same faces as in the padded layout and
global pooling gives one row per mesh, so a network's outputs are those of the padded batch.
This layout is not an ONNX input (its ``mask`` has more rows than ``feats``); serving pads.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from .errors import IndexRangeError, ModelInputError
from .hierarchy import MeshHierarchy
from .manifest import IndexSpec, TensorSpec, parse_index_name

__all__ = ["pad_face_ids", "batch_layout", "model_inputs", "validate_inputs", "unpad_faces"]

N_FEATS = 13


def pad_face_ids(f: np.ndarray, base: int, padded_base: int, offset: int = 0) -> np.ndarray:
    """Face ids of a mesh with ``base`` base faces in the layout padded to ``padded_base``
    (any level; see the module docstring): ``(f // base) * padded_base + offset + f % base``;
    ``offset`` places the mesh in a packed row."""
    f = np.asarray(f, dtype=np.int64)
    return (f // base) * padded_base + offset + f % base


def _index_array(h: MeshHierarchy, spec: IndexSpec) -> np.ndarray:
    if spec.kind == "nbr":
        return h.neighbours[spec.level]
    if spec.kind == "ring":
        return h.rings[spec.level]
    return h.dilated(spec.level, spec.dilation)


def model_inputs(
    hierarchies: Sequence[MeshHierarchy],
    feats: Sequence[np.ndarray],
    input_names: Sequence[str],
    *,
    pad_to: int | None = None,
    packed: bool = False,
) -> dict[str, np.ndarray]:
    """Batch ``hierarchies`` (all of one depth ``D``) into the inputs named ``input_names``.

    ``feats[b]: [13, F_D(b)]`` (:func:`remesh.features.hierarchy_features`). Returns
    ``feats [B, 13, N * 4**D] float32``, ``mask [B, N] float32`` and for each index input
    ``nbr{d} [B, N * 4**d, 3]``, ``ring{d} [B, N * 4**d, 9]``, ``dil{r}_{d} [B, N * 4**d, 3]``
    int64 local face ids, with ``N = pad_to`` or the largest base size in the batch.
    ``packed``: one row (``feats [1, 13, N * 4**D]``, index inputs ``[1, ...]``) holding every
    mesh at the offsets of :func:`batch_layout`, ``N`` the sum of the base sizes; ``mask``
    keeps one row per mesh (module docstring). Training only.
    Raises ``ValueError`` on inconsistent arguments (depths, feature shapes, unknown names).
    """
    if len(hierarchies) == 0 or len(hierarchies) != len(feats):
        raise ValueError(f"need one feats per hierarchy, got {len(hierarchies)} and {len(feats)}")
    depth = hierarchies[0].depth
    if any(h.depth != depth for h in hierarchies):
        raise ValueError(
            f"all hierarchies must have depth {depth}: {[h.depth for h in hierarchies]}"
        )
    bases = [h.base_faces for h in hierarchies]
    n_b = len(hierarchies)
    rows_of, offsets, n_pad = batch_layout(bases, pad_to=pad_to, packed=packed)
    n_rows = 1 if packed else n_b
    out: dict[str, np.ndarray] = {}
    for name in input_names:
        if name == "feats":
            x = np.zeros((n_rows, N_FEATS, n_pad * 4**depth), dtype=np.float32)
            for b, (h, fb) in enumerate(zip(hierarchies, feats, strict=True)):
                fb = np.asarray(fb)
                if fb.shape != (N_FEATS, len(h.faces[depth])):
                    raise ValueError(
                        f"feats[{b}] must be [13, {len(h.faces[depth])}], got {fb.shape}"
                    )
                f = pad_face_ids(np.arange(fb.shape[1]), h.base_faces, n_pad, offsets[b])
                x[rows_of[b]][:, f] = fb
            out[name] = x
        elif name == "mask":
            m = np.zeros((n_b, n_pad), dtype=np.float32)
            for b, (n, o) in enumerate(zip(bases, offsets, strict=True)):
                m[b, o : o + n] = 1.0
            out[name] = m
        else:
            spec = parse_index_name(name)
            if spec is None:
                raise ValueError(f"unknown model input {name!r}")
            if spec.level > depth:
                raise ValueError(f"input {name!r} needs level {spec.level} > depth {depth}")
            n_f = n_pad * 4**spec.level
            idx = np.broadcast_to(
                np.arange(n_f, dtype=np.int64)[None, :, None], (n_rows, n_f, spec.width)
            )
            idx = np.ascontiguousarray(idx)  # padded faces point to themselves
            for b, h in enumerate(hierarchies):
                a = _index_array(h, spec)  # [F_d, width] local ids
                rows = pad_face_ids(np.arange(len(a)), h.base_faces, n_pad, offsets[b])
                idx[rows_of[b], rows] = pad_face_ids(a, h.base_faces, n_pad, offsets[b])
            out[name] = idx
    return out


def batch_layout(
    bases: Sequence[int], *, pad_to: int | None = None, packed: bool = False
) -> tuple[list[int], list[int], int]:
    """Where each mesh of a batch sits (module docstring): ``(rows, offsets, n)``, mesh ``b``'s
    faces at ``pad_face_ids(f, bases[b], n, offsets[b])`` of batch row ``rows[b]``. Padded:
    row ``b``, offset 0, ``n = pad_to`` or the largest base; packed: row 0, the running sum of
    the bases before it, ``n = sum(bases)``. Raises ``ValueError`` on a ``pad_to`` below the
    largest base or given with ``packed``."""
    n_b = len(bases)
    if packed:
        if pad_to is not None:
            raise ValueError("pad_to does not apply to a packed batch")
        offsets = np.concatenate([[0], np.cumsum(bases)[:-1]]).astype(int).tolist()
        return [0] * n_b, offsets, int(sum(bases))
    n_pad = max(bases) if pad_to is None else int(pad_to)
    if n_pad < max(bases):
        raise ValueError(f"pad_to={n_pad} is smaller than the largest base size {max(bases)}")
    return list(range(n_b)), [0] * n_b, n_pad


def _expected(name: str) -> tuple[str, int | None, int | None]:
    """(dtype, level, width) implied by an input name; level None for ``feats`` (finest)."""
    if name == "feats":
        return "float32", None, N_FEATS
    if name == "mask":
        return "float32", 0, None
    spec = parse_index_name(name)
    if spec is None:
        raise ModelInputError(f"unknown model input {name!r}")
    return "int64", spec.level, spec.width


def validate_inputs(
    inputs: Mapping[str, np.ndarray], input_specs: Sequence[TensorSpec] | None = None
) -> None:
    """Check dtypes, shapes and index ranges before inference; raise :class:`ModelInputError`
    (missing input, wrong dtype or shape) or its subclass :class:`IndexRangeError` (an index
    out of range).

    ``input_specs`` (a manifest's ``inputs``) adds: every spec is present with its dtype, and
    its symbolic shape (``"B"``, ``"F_d"``, ints) resolves consistently. Without it the rules
    come from the names. Every index ``nbr{d}/ring{d}/dil{r}_{d}`` must lie in ``[0, F_d)`` with
    ``F_d = F_0 * 4**d`` (ONNX Gather silently wraps negative indices).
    """
    if input_specs is not None:
        _check_specs(inputs, input_specs)
    batch, f0, depth_of_feats = None, None, None
    for name, a in inputs.items():
        dtype, level, width = _expected(name)
        if str(a.dtype) != dtype:
            raise ModelInputError(f"input {name!r} must be {dtype}, got {a.dtype}")
        want_ndim = 2 if name == "mask" else 3
        channels = a.shape[1] if name == "feats" and a.ndim == 3 else a.shape[-1]
        if a.ndim != want_ndim or (width is not None and channels != width):
            raise ModelInputError(f"input {name!r} has shape {a.shape}, expected width {width}")
        if batch is None:
            batch = a.shape[0]
        if a.shape[0] != batch:
            raise ModelInputError(f"input {name!r} has batch {a.shape[0]}, others {batch}")
        n_f = a.shape[1] if name != "feats" else a.shape[2]
        if level is None:
            depth_of_feats = n_f
            continue
        if n_f % 4**level:
            raise ModelInputError(f"input {name!r}: {n_f} faces is not F_0 * 4**{level}")
        if f0 is None:
            f0 = n_f // 4**level
        if n_f != f0 * 4**level:
            raise ModelInputError(f"input {name!r}: {n_f} faces, expected {f0} * 4**{level}")
        if dtype == "int64" and a.size and (a.min() < 0 or a.max() >= n_f):
            raise IndexRangeError(
                f"input {name!r} holds indices in [{a.min()}, {a.max()}], allowed [0, {n_f})"
            )
    if depth_of_feats is not None and f0 is not None:
        ratio = depth_of_feats // f0
        if depth_of_feats % f0 or ratio & (ratio - 1) or (ratio.bit_length() - 1) % 2:
            raise ModelInputError(f"feats has {depth_of_feats} faces, not F_0 * 4**D, F_0 = {f0}")


def _check_specs(inputs: Mapping[str, np.ndarray], specs: Sequence[TensorSpec]) -> None:
    symbols: dict[str, int] = {}
    for spec in specs:
        if spec.name not in inputs:
            raise ModelInputError(f"missing model input {spec.name!r}")
        a = inputs[spec.name]
        if str(a.dtype) != spec.dtype:
            raise ModelInputError(f"input {spec.name!r} must be {spec.dtype}, got {a.dtype}")
        if a.ndim != len(spec.shape):
            raise ModelInputError(
                f"input {spec.name!r} must have shape {spec.shape}, got {a.shape}"
            )
        for dim, want in zip(a.shape, spec.shape, strict=True):
            if isinstance(want, int):
                if dim != want:
                    raise ModelInputError(f"input {spec.name!r}: shape {a.shape} != {spec.shape}")
            elif symbols.setdefault(want, dim) != dim:
                raise ModelInputError(
                    f"input {spec.name!r}: {want} = {dim}, other inputs say {symbols[want]}"
                )


def unpad_faces(
    per_face: np.ndarray, base_sizes: Sequence[int], padded_base: int | None = None
) -> list[np.ndarray]:
    """Take per-face outputs ``[B, ..., N * 4**d]`` back to each mesh: a list of
    ``[..., n_b * 4**d]`` in the mesh's own face order. ``N = padded_base`` or ``max(base_sizes)``
    (what :func:`model_inputs` used); works for any level ``d``."""
    x = np.asarray(per_face)
    if x.shape[0] != len(base_sizes):
        raise ValueError(f"batch {x.shape[0]} != {len(base_sizes)} base sizes")
    n_pad = max(base_sizes) if padded_base is None else int(padded_base)
    f_pad = x.shape[-1]
    per_base = f_pad // n_pad
    if f_pad % n_pad or per_base & (per_base - 1) or (per_base.bit_length() - 1) % 2:
        raise ValueError(f"{f_pad} faces is not {n_pad} * 4**d")
    out = []
    for b, n in enumerate(base_sizes):
        ids = pad_face_ids(np.arange(n * per_base), n, n_pad)
        out.append(x[b][..., ids])
    return out
