"""Simplify a closed 2-manifold to a working size, never changing its topology.

fast-simplification (QEM, Garland & Heckbert 1997) is fast but does not check the link
condition, so it can pinch, tear or fold the surface. Its output is verified (closed 2-manifold,
consistent orientation with the same sign of volume, same Euler characteristic, no degenerate
faces; with ``check_folds``, also no face folded against the input: see :func:`fold_count`).
If any check fails, QEM runs again in halving stages (``..., 4t, 2t`` faces), each
verified, and the topology-preserving edge-collapse decimator
``remesh.maps.decimate(..., record=False)`` takes the last verified stage (or the input) down to
the target: that often starts it from 2-8x the target instead of up to 14x (1.0-1.5 s of
collapses on a 50k-face psb mesh).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .tolerances import tol
from .topology import compact, euler_characteristic, is_closed_manifold

__all__ = ["SimplifyResult", "simplify", "verify_simplified", "fold_count"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimplifyResult:
    """``vertices: [V, 3] f64``, ``faces: [F, 3] i64``; ``method``: "none" (already small
    enough, or kept whole by ``fold_free``: the input arrays), "qem" (fast-simplification,
    verified), "collapse" (fallback) or "qem-staged" (``fold_free``: the fallback's verified
    QEM stage, where its collapse folded)."""

    vertices: np.ndarray
    faces: np.ndarray
    method: str


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    c = v[f].mean(axis=(0, 1)) if len(f) else np.zeros(3)
    a, b, d = (v[f[:, k]] - c for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, d)).sum() / 6.0)


def verify_simplified(
    vertices: np.ndarray, faces: np.ndarray, euler: int, volume_sign: float
) -> str | None:
    """None if ``faces: [F, 3]`` on ``vertices: [V, 3]`` is a closed consistently oriented
    2-manifold with Euler characteristic ``euler``, volume of sign ``volume_sign`` and no
    degenerate face; else the first failed check, in words."""
    f = faces
    if len(f) == 0:
        return "no faces"
    if np.any((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])):
        return "a face repeats a vertex"
    v = vertices
    diag = float(np.linalg.norm(np.ptp(v[np.unique(f)], axis=0)))
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    if np.any(area < tol.area * diag * diag):
        return f"{int((area < tol.area * diag * diag).sum())} zero-area faces"
    if not is_closed_manifold(f):
        return "not a closed, consistently oriented 2-manifold"
    chi = euler_characteristic(f)
    if chi != euler:
        return f"Euler characteristic changed from {euler} to {chi}"
    if _signed_volume(v, f) * volume_sign <= 0:
        return "orientation flipped (signed volume changed sign)"
    return None


def fold_count(vertices: np.ndarray, faces: np.ndarray, ref_vertices: np.ndarray,
               ref_faces: np.ndarray) -> int:
    """Faces of ``(vertices, faces)`` folded against the surface ``(ref_vertices, ref_faces)``:
    their normal has a negative dot product with that of the reference face closest to their
    centre. QEM can leave such folds where it moves a vertex across a thin or flat region
    (psb 351: 101 of 4,000 faces, all in flat faces of the input, none caught by the checks
    of :func:`verify_simplified`); the bijective map then carries them into the remesh."""
    from .closest import closest_faces
    from .quality import face_normals

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    nearest, _ = closest_faces(v[f].mean(axis=1), ref_vertices, ref_faces)
    n_ref = face_normals(np.asarray(ref_vertices, dtype=np.float64), ref_faces)[nearest]
    return int(np.count_nonzero(np.einsum("ij,ij->i", face_normals(v, f), n_ref) < 0.0))


#: fast-simplification's ``agg`` (how many collapses per sweep it accepts; its default is 7).
#: Measured on all psb meshes -> 4000 faces: agg 7 broke the topology of 75/246 (30%), agg 3
#: of 14/246 (5.7%) at about the same speed; agg <= 2 often stalls far above the target.
QEM_AGGRESSIVENESS = 3
#: a QEM result above ``QEM_SLACK * target_faces`` faces counts as failed (it stalled)
QEM_SLACK = 1.5
#: ``fold_free``: when the collapse fallback folds against the input, the last verified
#: mesh (fold-free) is kept instead if it has at most this many times the target faces
FOLD_FREE_SLACK = 5


def _qem(v: np.ndarray, f: np.ndarray, target_faces: int) -> tuple[np.ndarray, np.ndarray]:
    import fast_simplification

    reduction = 1.0 - target_faces / len(f)
    vs, fs = fast_simplification.simplify(
        np.ascontiguousarray(v, dtype=np.float64),
        np.ascontiguousarray(f, dtype=np.int64),
        target_reduction=reduction,
        agg=QEM_AGGRESSIVENESS,
    )
    return compact(np.asarray(vs, dtype=np.float64), np.asarray(fs, dtype=np.int64))


def _check_qem(
    vs: np.ndarray, fs: np.ndarray, target_faces: int, euler: int, sign: float,
    reference: tuple[np.ndarray, np.ndarray] | None = None,
) -> str | None:
    """Why the QEM result ``(vs, fs)`` is refused, or None; ``reference``: the input, when
    folds against it count too."""
    if len(fs) > QEM_SLACK * target_faces:
        return f"stalled at {len(fs)} faces (target {target_faces})"
    why = verify_simplified(vs, fs, euler, sign)
    if why is None and reference is not None and (n := fold_count(vs, fs, *reference)):
        why = f"{n} faces folded against the input"
    return why


def simplify(
    vertices: np.ndarray, faces: np.ndarray, target_faces: int, seed: int = 0,
    check_folds: bool = False, fold_free: bool = False,
) -> SimplifyResult:
    """Simplify ``vertices: [V, 3] f64``, ``faces: [F, 3] i64`` (closed, oriented, one
    component) to about ``target_faces`` faces (QEM may land a few faces off the target).

    ``F <= target_faces``: returned unchanged (method "none"). ``seed`` only changes the
    collapse order of the fallback. ``check_folds`` also refuses a QEM result (or stage) with a
    face folded against the input (:func:`fold_count`; one closest-face query, 15-60 ms on
    psb); with ``fold_free`` too, where the fallback's collapse folds against the input, the
    last verified mesh is kept instead (method "qem-staged", or "none": the input) when it has
    at most ``FOLD_FREE_SLACK`` times the target faces (``RemeshConfig.input_fold_retry``).
    Errors of the fallback (``BaseSizeUnreachableError``,
    ``RemeshTimeoutError``) propagate.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if target_faces < 4:
        raise ValueError(f"target_faces must be >= 4, got {target_faces}")
    if len(f) <= target_faces:
        return SimplifyResult(vertices, faces, "none")
    euler = euler_characteristic(f)
    sign = np.sign(_signed_volume(v, f)) or 1.0
    reference = (v, f) if check_folds else None
    why: str | None
    try:
        vs, fs = _qem(v, f, target_faces)
        why = _check_qem(vs, fs, target_faces, euler, sign, reference)
    except Exception as e:  # the C++ extension may raise anything; the fallback decides
        why = f"fast-simplification raised {type(e).__name__}: {e}"
    if why is None:
        return SimplifyResult(vs, fs, "qem")
    log.info("simplify: QEM to %d faces rejected (%s); staged QEM + collapse", target_faces, why)
    vq, fq = _staged_qem(v, f, target_faces, euler, sign, reference)
    from .maps import decimate

    base = decimate(vq, fq, target_faces, seed=seed, record=False)
    vc = np.asarray(base.base_vertices, dtype=np.float64)
    fc = np.asarray(base.base_faces, dtype=np.int64)
    if (fold_free and reference is not None and len(fq) <= FOLD_FREE_SLACK * target_faces
            and fold_count(vc, fc, *reference) > 0):  # fmt: skip
        # the collapse folded against the input (psb 114: 26 of 4,000 faces, which then hold
        # 98% of the remesh's folded faces); the last verified mesh has none: keep it
        log.info("simplify: the collapse to %d faces folds; kept the verified %d faces",
                 target_faces, len(fq))  # fmt: skip
        return SimplifyResult(vq, fq, "qem-staged" if fq is not f else "none")
    return SimplifyResult(vc, fc, "collapse")


def _staged_qem(
    v: np.ndarray, f: np.ndarray, target_faces: int, euler: int, sign: float,
    reference: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """QEM in halving stages ``..., 8t, 4t, 2t`` (``t = target_faces``), each verified; stops at
    the first rejected stage and returns the last verified mesh (the input if none), so the
    edge-collapse fallback starts from at most a few times ``t`` faces instead of ``F``."""
    stages = []
    t = 2 * target_faces
    while t < len(f) // 2:
        stages.append(t)
        t *= 2
    for t in reversed(stages):
        try:
            vs, fs = _qem(v, f, t)
            why = _check_qem(vs, fs, t, euler, sign, reference)
        except Exception as e:  # noqa: BLE001 - see simplify
            why = f"raised {type(e).__name__}"
        if why is not None:
            log.debug("simplify: QEM stage %d faces rejected (%s)", t, why)
            break
        v, f = vs, fs
    return v, f
