r"""Base-mesh decimation with a recorded bijective map (edge-collapse successive
self-parameterization, Liu et al. 2020 "Neural Subdivision", Sec. 4; see DESIGN.md's appendix).

Edges are collapsed in QEM order (cost: the cheapest of the optimal point, either end point and
the midpoint, plus a small edge-length term; a seeded random factor perturbs the order, so
different seeds give different base meshes). Each collapse of edge ``(vi, vj)`` flattens the
union of both 1-rings with LSCM (``vi -> (0, 0)``, ``vj -> (L, 0)``) and is rejected on a link
condition failure, a UV fold-over (angle sum at vi or vj above 2 pi), a flipped UV triangle, bad
3D or UV triangle quality (floor ``min(tol.quality, tol.quality_rel * worst in patch)``) or a
normal change below ``tol.normal_dot``. The merged vertex gets its UV from a one-vertex LSCM
solve with the ring fixed. Before- and after-charts are recorded per collapse::

    before (slot s: a b vj)        after (slot s: a b vi')      deleted slots: (vi vj x), (vj vi y)
         a-----b                         a-----b
        / \   / \                       / \   / \
       x--vi-vj--y    -- collapse -->  x---vi'---y      surviving faces keep their slot
        \ /   \ /                       \ /   \ /
         c-----d                         c-----d

A point ``(face slot, barycentric)`` of the base mesh walks back over the collapses that touched
its face: UV in the after-chart -> barycentric in the before-chart -> an older face, until it
lands in a face of the fine (input) mesh.

Beyond the paper: a collapse is also rejected when a new face's UV -> 3D map is too anisotropic
(``_STRETCH``; this bounds the distortion that later shows as folded output faces). When the
strict checks stall above ``max_faces`` the decimation would fail, so the checks are relaxed
step by step (``_RELAX``: a Tutte-embedding fallback chart, then lower quality / normal floors)
only until the base is under ``max_faces``, then the strict checks resume. The link condition
and UV validity are never relaxed, so every step stays bijective and topology-preserving.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from .decimation import collapse as _mc
from .decimation import kernels as _mk
from .decimation import query as _mq
from .errors import (
    BaseSizeUnreachableError,
    NonManifoldError,
    RemeshFailedError,
    RemeshTimeoutError,
)
from .features import triangle_areas
from .tolerances import tol
from .topology import is_closed_manifold

__all__ = ["TINY_EDGE", "SelfParameterization", "decimate", "warmup"]

log = logging.getLogger(__name__)

#: weight of the squared edge length added to the QEM cost (regularises flat regions)
_LENGTH_WEIGHT = 1e-2
#: the QEM cost of every queued edge is multiplied by ``1 + _ORDER_NOISE * U[0, 1)``
_ORDER_NOISE = 1.0
#: a collapse may not create a vertex of higher valence
_VALENCE_CAP = 20
#: when the queue runs dry before the target, re-queue every edge at most this many times
_MAX_ROUNDS = 8
#: largest anisotropy of a new face's UV -> 3D map, or this factor of the patch's worst
_STRETCH = 2.0
_STRETCH_REL = 1.1
#: Tutte-embedding fallback chart when LSCM folds (valid by construction, more distortion)
_FALLBACK = False
#: ... but always for an edge shorter than this share of the typical edge of the current mesh
#: (the edge of an equilateral face of mean area; ``decimate(tiny_edge=)``): the LSCM charts of
#: near-degenerate faces fold, so without it they could never be collapsed and stay in the base
#: mesh. Measured on psb 351 (base 96): 0.05 -> reaches 96 faces, none under 1% of the median
#: area; 0 -> stalls at 208 faces, 53 of them under 1%
TINY_EDGE = 0.05
#: when the strict checks stall between the target and ``max_faces``: one more pass with
#: these settings (same layout as a ``_RELAX`` step), or None to accept the stall. Measured on
#: psb (QEM to 4k, base 96): (2.0, 1.0, 0.9, 0.2, True) reaches the target on 3 of 4 stalled
#: meshes but doubles the worst Hausdorff distance and quadruples the worst fold rate.
_SOFT_STEP: tuple | None = None
#: when the collapses run out above ``max_faces`` (the base would be rejected), the checks are
#: relaxed step by step until the base is under ``max_faces``; each step: (stretch floor,
#: quality floor factor, relative quality factor, normal dot floor, fallback chart). Link
#: condition and UV validity (flip, fold-over) are never relaxed: they make the map bijective
#: and keep the topology.
_RELAX = (
    (np.inf, 1.0, tol.quality_rel, tol.normal_dot, True),
    (np.inf, 0.5, tol.quality_rel, 0.0, True),
    (np.inf, 0.1, 0.5, -0.5, True),
    (np.inf, 0.0, 0.0, -1.0, True),
)
#: merged-vertex positions tried per collapse (QEM choice, midpoint, end points) before rejecting;
#: 2 measured best on psb (QEM to 4k, base 96): fewer grown bases, lower worst Hausdorff
_POSITIONS = 2
#: heap pops per kernel call between two deadline checks
_CHUNK = 256


@dataclass(frozen=True, eq=False)
class SelfParameterization:
    """A fine mesh, its decimated base mesh and the recorded map between them.

    ``vertices [V, 3] f64``, ``faces [F, 3] i64``: the fine mesh (the decimation input).
    ``base_vertices [V0, 3]``, ``base_faces [F0, 3]``: the base mesh, compacted, CCW, closed.
    ``base_slot [F0]``: base face ``i`` is fine face slot ``base_slot[i]`` after decimation.
    ``base_vertex_id [V0]``: fine vertex id that base vertex ``i`` kept.
    Chart arrays (empty when ``recorded`` is False): collapse ``c`` owns before-records
    ``before_ptr[c]:before_ptr[c+1]`` and after-records ``after_ptr[c]:after_ptr[c+1]``; record
    ``r`` names a face slot (``*_face[r]``) and its corner UVs ``*_uv[r] = [u0 v0 u1 v1 u2 v2]``.
    ``face_ptr [F+1]``, ``face_rec``: after-records of each slot, ascending; ``after_coll[r]``
    the collapse of after-record ``r``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    base_vertices: np.ndarray
    base_faces: np.ndarray
    base_slot: np.ndarray
    base_vertex_id: np.ndarray
    n_collapses: int
    recorded: bool
    seed: int
    target_faces: int
    before_ptr: np.ndarray
    before_face: np.ndarray
    before_uv: np.ndarray
    after_ptr: np.ndarray
    after_face: np.ndarray
    after_uv: np.ndarray
    after_coll: np.ndarray
    face_ptr: np.ndarray
    face_rec: np.ndarray

    @property
    def n_base_faces(self) -> int:
        """``F0``."""
        return int(len(self.base_faces))

    def locate(self, base_face: np.ndarray, bary: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map points of the base mesh to the fine mesh.

        ``base_face [N] i64`` (ids into ``base_faces``), ``bary [N, 3] f64`` (in the corner order
        of ``base_faces``) -> ``(fine_face [N] i64, bary [N, 3] f64)``, non-negative, sum 1.
        """
        if not self.recorded:
            raise RemeshFailedError("locate() needs charts: decimate() ran with record=False")
        bf = np.ascontiguousarray(base_face, dtype=np.int64).reshape(-1)
        b = np.ascontiguousarray(bary, dtype=np.float64).reshape(-1, 3)
        if len(bf) != len(b):
            raise ValueError(f"base_face [{len(bf)}] and bary [{len(b)}, 3] differ in length")
        if len(bf) and (bf.min() < 0 or bf.max() >= self.n_base_faces):
            raise ValueError(f"base_face ids must lie in [0, {self.n_base_faces})")
        face, out, worst = _mq.locate(
            self.base_slot[bf], b, self.face_ptr, self.face_rec, self.after_coll,
            self.after_uv, self.before_ptr, self.before_face, self.before_uv, self.n_collapses,
        )  # fmt: skip
        if worst < -tol.bary:
            log.warning("locate: a point fell outside its chart by %.2e (snapped)", -worst)
        return face, out

    def points(self, base_face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """``[N, 3]`` fine-surface positions of base points ``(base_face [N], bary [N, 3])``."""
        f, b = self.locate(base_face, bary)
        return np.einsum("nk,nkc->nc", b, self.vertices[self.faces[f]])


def _validate(vertices: np.ndarray, faces: np.ndarray, target_faces: int) -> None:
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"expected [V,3] and [F,3], got {vertices.shape} and {faces.shape}")
    if target_faces < 4:
        raise ValueError(f"target_faces must be >= 4, got {target_faces}")
    if not np.all(np.isfinite(vertices)):
        raise RemeshFailedError("vertex coordinates must be finite (found NaN or inf)")
    if len(faces) == 0 or faces.min() < 0 or faces.max() >= len(vertices):
        raise NonManifoldError(f"faces must index [0, {len(vertices)}) and be non-empty")
    if not is_closed_manifold(faces):
        raise NonManifoldError("decimate needs a closed, consistently oriented 2-manifold")


def _grow(a: np.ndarray) -> np.ndarray:
    out = np.empty((2 * len(a),) + a.shape[1:], dtype=a.dtype)
    out[: len(a)] = a
    return out


def _init_state(V: np.ndarray, F: np.ndarray, target_faces: int, seed: int, record: bool,
                tiny_edge: float = TINY_EDGE) -> dict:  # fmt: skip
    """Kernel state (layout: ``remesh.decimation.kernels``): mesh, heap, control, charts."""
    n_v, n_f = len(V), len(F)
    P = V.copy()
    Fc = F.copy()
    falive = np.ones(n_f, dtype=np.bool_)
    valive = np.zeros(n_v, dtype=np.bool_)
    valive[F.reshape(-1)] = True
    vfn = np.bincount(F.reshape(-1), minlength=n_v).astype(np.int64)
    width = int(max(_VALENCE_CAP, vfn.max())) + 2
    order = np.argsort(F.reshape(-1), kind="stable")
    vf = np.full((n_v, width), -1, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(vfn)[:-1]])
    corner_v = F.reshape(-1)[order]
    vf[corner_v, np.arange(3 * n_f) - starts[corner_v]] = order // 3
    Q = _mk.init_quadrics(P, Fc)
    vstamp = np.zeros(n_v, dtype=np.int64)
    hc = np.empty(3 * n_f + 256)
    hv = np.empty((len(hc), 4), dtype=np.int64)
    st = np.zeros(20, dtype=np.int64)
    st[1], st[3] = n_f, 1
    tri = V[F]
    area = float(triangle_areas(tri).sum())
    fp = np.array([_LENGTH_WEIGHT, _ORDER_NOISE, tol.quality, tol.quality_rel, tol.normal_dot,
                   tol.zero, _STRETCH, _STRETCH_REL, tiny_edge, area])  # fmt: skip
    ip = np.array([target_faces, _VALENCE_CAP, int(record), _MAX_ROUNDS, int(_FALLBACK),
                   _POSITIONS], dtype=np.int64)  # fmt: skip
    rng = np.array([(int(seed) * 0x9E3779B97F4A7C15 + 0x632BE59BD9B4E019) % 2**64 or 1],
                   dtype=np.uint64)  # fmt: skip
    max_coll = max(n_f - target_faces, 0) // 2 + 2
    cap = 12 * max_coll + 64 if record else 1
    k = {
        "mesh": [P, Fc, falive, valive, vf, vfn, Q, vstamp],
        "heap": [hc, hv],
        "ctl": [st, fp, ip, rng],
        "charts": [np.zeros(max_coll + 1, dtype=np.int64), np.empty(cap, dtype=np.int64),
                   np.empty((cap, 6)), np.zeros(max_coll + 1, dtype=np.int64),
                   np.empty(cap, dtype=np.int64), np.empty((cap, 6))],
    }  # fmt: skip
    return k


def decimate(
    vertices: np.ndarray,
    faces: np.ndarray,
    target_faces: int,
    *,
    seed: int = 0,
    max_faces: int | None = None,
    deadline: float | None = None,
    record: bool = True,
    tiny_edge: float = TINY_EDGE,
) -> SelfParameterization:
    """Decimate a closed 2-manifold to ``target_faces`` faces, recording a bijective map.

    ``vertices [V, 3] f64``, ``faces [F, 3] i64`` (closed, consistently oriented). When the
    collapses run out early, the base reached is accepted if it has ``<= max_faces`` faces
    (default ``2.5 * target_faces``), else :class:`BaseSizeUnreachableError`. Past ``deadline``
    (a ``time.monotonic()`` value) :class:`RemeshTimeoutError`. ``record=False`` skips the
    charts (only ``base_vertices`` / ``base_faces`` are meaningful; ``locate`` raises).
    ``tiny_edge``: share of the typical edge under which a collapse may use the fallback chart
    (:data:`TINY_EDGE`; 0: never, the remesher before it).
    The genus (Euler characteristic) never changes.
    """
    t0 = time.monotonic()
    V = np.ascontiguousarray(vertices, dtype=np.float64)
    F = np.ascontiguousarray(faces, dtype=np.int64)
    _validate(V, F, target_faces)
    max_faces = int(2.5 * target_faces) if max_faces is None else int(max_faces)
    k = _init_state(V, F, target_faces, seed, record, tiny_edge)
    relax = _collapse_loop(k, target_faces, max_faces, deadline)
    st = k["ctl"][0]
    reached = int(st[1])
    rejected = dict(zip(_mc.REJECT_REASONS, st[8:18].tolist(), strict=True))
    log.debug("decimate: rejections %s", rejected)
    if reached > max(target_faces, max_faces):
        raise BaseSizeUnreachableError(
            f"decimation stalled at {reached} faces: requested {target_faces}, "
            f"at most {max_faces} accepted"
        )
    param = _assemble(V, F, k, seed, target_faces, record)
    log.info(
        "decimate: %d -> %d faces (target %d, seed %d), %d collapses, relax %d, %.3f s",
        len(F), reached, target_faces, seed, int(st[2]), relax, time.monotonic() - t0,
    )  # fmt: skip
    return param


def _run(k: dict) -> int:
    return _mc.run(*k["mesh"], *k["heap"], *k["ctl"], *k["charts"], _CHUNK)


def _collapse_loop(k: dict, target: int, max_faces: int, deadline: float | None) -> int:
    """Run the kernel in chunks until the target or a stall; returns the relaxation steps used.

    On a stall above ``max_faces`` the checks are relaxed one step (``_RELAX``) only until the
    base is under ``max_faces``; then the strict checks resume toward the target.
    """
    st, fp, ip, _ = k["ctl"]
    strict_fp, strict_ip = fp.copy(), ip.copy()
    relax, relaxed, soft = 0, False, False
    while True:
        if deadline is not None and time.monotonic() > deadline:
            raise RemeshTimeoutError(
                f"decimation passed its deadline at {int(st[1])} faces (target {target})"
            )
        status = _run(k)
        if status == _mk.HEAP_FULL:
            k["heap"] = [_grow(a) for a in k["heap"]]
            continue
        if status == _mk.RECORDS_FULL:
            c = k["charts"]
            k["charts"] = [c[0], _grow(c[1]), _grow(c[2]), c[3], _grow(c[4]), _grow(c[5])]
            continue
        if status == _mk.BUDGET:
            continue
        if relaxed and st[1] <= max_faces:  # unblocked: back to the strict checks
            fp[:], ip[:] = strict_fp, strict_ip
            relaxed, soft = False, False
            st[3], st[4] = 1, 0
            continue
        if st[1] <= target:
            return relax
        if st[1] <= max_faces:
            if _SOFT_STEP is None or soft:
                return relax
            # stalled above the target but acceptable: try the fallback chart, strict otherwise
            stretch, q_factor, fp[3], fp[4], fallback = _SOFT_STEP
            fp[6], fp[2], ip[4] = stretch, tol.quality * q_factor, int(fallback)
            soft = True
            st[3], st[4] = 1, 0
            continue
        if relax == len(_RELAX):
            return relax
        stretch, q_factor, fp[3], fp[4], fallback = _RELAX[relax]
        fp[6], fp[2], ip[4], ip[0] = stretch, tol.quality * q_factor, int(fallback), max_faces
        relax, relaxed = relax + 1, True
        st[3], st[4] = 1, 0
        log.debug("decimate: stalled at %d faces, relaxing checks (step %d)", st[1], relax)


def _assemble(V, F, k: dict, seed, target_faces, record) -> SelfParameterization:
    """Compact the base mesh and freeze the charts."""
    P, Fc, falive = k["mesh"][:3]
    st = k["ctl"][0]
    b_ptr, b_face, b_uv, a_ptr, a_face, a_uv = k["charts"]
    n_coll = int(st[2])
    slots = np.flatnonzero(falive).astype(np.int64)
    used = np.unique(Fc[slots].reshape(-1))
    remap = np.full(len(P), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    if record:
        b_ptr, a_ptr = b_ptr[: n_coll + 1].copy(), a_ptr[: n_coll + 1].copy()
        b_face, b_uv = b_face[: b_ptr[-1]].copy(), b_uv[: b_ptr[-1]].copy()
        a_face, a_uv = a_face[: a_ptr[-1]].copy(), a_uv[: a_ptr[-1]].copy()
        f_ptr, f_rec, a_coll = _mq.face_records(a_ptr, a_face, n_coll, len(F))
    else:
        empty_i, empty_f = np.zeros(0, dtype=np.int64), np.zeros((0, 6))
        b_ptr = a_ptr = b_face = a_face = f_rec = a_coll = empty_i
        b_uv = a_uv = empty_f
        f_ptr = np.zeros(len(F) + 1, dtype=np.int64)
    return SelfParameterization(
        vertices=V, faces=F, base_vertices=P[used].copy(), base_faces=remap[Fc[slots]],
        base_slot=slots, base_vertex_id=used.astype(np.int64), n_collapses=n_coll,
        recorded=bool(record), seed=int(seed), target_faces=int(target_faces),
        before_ptr=b_ptr, before_face=b_face, before_uv=b_uv, after_ptr=a_ptr,
        after_face=a_face, after_uv=a_uv, after_coll=a_coll, face_ptr=f_ptr, face_rec=f_rec,
    )  # fmt: skip


def warmup() -> None:
    """Compile (or load from the numba cache) every kernel on a tiny mesh."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=2)
    param = decimate(np.asarray(sphere.vertices), np.asarray(sphere.faces), 40)
    param.points(np.arange(param.n_base_faces), np.full((param.n_base_faces, 3), 1.0 / 3.0))
    decimate(np.asarray(sphere.vertices), np.asarray(sphere.faces), 40, record=False)
