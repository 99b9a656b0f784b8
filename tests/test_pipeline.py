"""End-to-end remeshing invariants on generated meshes (no data needed)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from remesh.config import RemeshConfig
from remesh.errors import MeshError, RemeshTimeoutError, TooManyFacesError
from remesh.pipeline import STAGES, remesh_bytes, remesh_mesh
from remesh.quality import remesh_quality
from remesh.topology import euler_characteristic, is_closed_manifold


def _bumpy_sphere(subdivisions: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """A smooth, lumpy, anisotropic sphere (no per-vertex noise: that no remeshing can keep)."""
    m = trimesh.creation.icosphere(subdivisions)
    x, y, z = m.vertices.T
    r = 1 + 0.15 * np.sin(3 * x) * np.cos(2 * y) + 0.1 * np.sin(4 * z)
    v = m.vertices * r[:, None] * np.array([1.4, 1.0, 0.8])
    return v, np.asarray(m.faces, dtype=np.int64)


def _torus() -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.torus(1.0, 0.35, major_sections=48, minor_sections=24)
    return np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)


def _check(v, f, result, cfg: RemeshConfig, max_hausdorff_pct: float = 2.0) -> None:
    h = result.hierarchy
    rep = result.report
    f0 = h.base_faces
    assert cfg.base_faces <= f0 <= cfg.base_faces * cfg.max_base_growth
    assert rep.base_faces == f0
    assert h.depth == cfg.depth
    for d, fd in enumerate(h.faces):
        assert fd.shape == (f0 * 4**d, 3)
        assert is_closed_manifold(fd)
        assert euler_characteristic(fd) == euler_characteristic(f)
    h.validate()
    assert h.input_to_remeshed.shape == (len(f),)
    assert h.input_to_remeshed.min() >= 0 and h.input_to_remeshed.max() < len(h.faces[-1])
    q = remesh_quality(v, f, h.vertices, h.faces[-1])
    assert q.hausdorff_pct < max_hausdorff_pct, q
    assert q.flipped_share < 0.01, q
    assert set(STAGES) - {"load"} <= set(rep.timings)


def test_sphere_base_96_depth_3():
    v, f = _bumpy_sphere()
    cfg = RemeshConfig(base_faces=96, depth=3)
    _check(v, f, remesh_mesh(v, f, cfg), cfg)


def test_torus_keeps_genus():
    v, f = _torus()
    cfg = RemeshConfig(base_faces=96, depth=2)
    _check(v, f, remesh_mesh(v, f, cfg), cfg, max_hausdorff_pct=3.0)


def test_seeds_give_different_remeshings():
    v, f = _bumpy_sphere()
    a = remesh_mesh(v, f, RemeshConfig(base_faces=48, depth=1, seed=0)).hierarchy
    b = remesh_mesh(v, f, RemeshConfig(base_faces=48, depth=1, seed=1)).hierarchy
    a2 = remesh_mesh(v, f, RemeshConfig(base_faces=48, depth=1, seed=0)).hierarchy
    assert np.array_equal(a.vertices, a2.vertices)  # deterministic per seed
    assert a.vertices.shape != b.vertices.shape or not np.allclose(a.vertices, b.vertices)


def test_remesh_bytes_times_load_and_maps_uploaded_faces():
    v, f = _bumpy_sphere(3)
    data = trimesh.Trimesh(v, f, process=False).export(file_type="obj").encode()
    r = remesh_bytes(data, "obj", RemeshConfig(base_faces=64, depth=2))
    assert r.report.timings["load"] >= 0
    assert r.hierarchy.input_to_remeshed.shape == (len(f),)


def test_too_many_faces_rejected_before_work():
    v, f = _bumpy_sphere(3)
    with pytest.raises(TooManyFacesError):
        remesh_mesh(v, f, RemeshConfig(max_input_faces=100))


def test_timeout_is_typed():
    v, f = _bumpy_sphere(5)
    with pytest.raises(RemeshTimeoutError):
        remesh_mesh(v, f, RemeshConfig(base_faces=96, depth=3, timeout_s=1e-4))
    assert issubclass(RemeshTimeoutError, MeshError)


# ----------------------------------------------------------------------------- fold retry
def _folds(result) -> float:
    return result.report.flipped_faces / result.report.faces


def test_fold_retry_remeshes_at_twice_the_base_and_keeps_the_less_folded(monkeypatch):
    from remesh import fold_retry

    v, f = _bumpy_sphere(3)
    cfg = RemeshConfig(base_faces=48, depth=2)
    first = remesh_mesh(v, f, dataclasses.replace(cfg, fold_retry=False))
    assert first.report.fold_retry is None
    monkeypatch.setattr(fold_retry, "FOLD_RETRY_SHARE", -1.0)  # every remesh retries
    r = remesh_mesh(v, f, cfg)
    retry = r.report.fold_retry
    assert retry["first_base_faces"] == first.report.base_faces
    assert retry["first_folded"] == pytest.approx(_folds(first), abs=1e-6)
    assert retry["retry_base_faces"] >= 2 * cfg.base_faces
    assert len(retry["attempts"]) == 1  # the own check asks for one retry (no input folds here)
    kept = retry["retry_base_faces"] if retry["kept"] == "retry" else retry["first_base_faces"]
    assert r.report.base_faces == r.hierarchy.base_faces == kept
    assert (retry["kept"] == "retry") == (retry["retry_folded"] < retry["first_folded"])
    assert _folds(r) == pytest.approx(min(retry["first_folded"], retry["retry_folded"]), abs=1e-6)
    assert any("folded at base" in s for s in r.report.steps)
    r.hierarchy.validate()
    if retry["kept"] == "first":  # the first remesh, exactly
        assert np.array_equal(r.hierarchy.vertices, first.hierarchy.vertices)


def test_fold_retry_not_triggered_changes_nothing():
    v, f = _bumpy_sphere(3)
    cfg = RemeshConfig(base_faces=48, depth=2)
    on = remesh_mesh(v, f, cfg)
    off = remesh_mesh(v, f, dataclasses.replace(cfg, fold_retry=False))
    assert _folds(on) <= 0.005 and on.report.fold_retry is None
    assert np.array_equal(on.hierarchy.vertices, off.hierarchy.vertices)
    pairs = zip(on.hierarchy.faces, off.hierarchy.faces, strict=True)
    assert all(np.array_equal(a, b) for a, b in pairs)


def test_fold_retry_that_fails_keeps_the_first(monkeypatch):
    from remesh import fold_retry, pipeline
    from remesh.errors import BaseSizeUnreachableError

    real = pipeline._decimate_parts

    def stalls_when_retried(rep, config, clock, check_folds=False):
        if check_folds:
            raise BaseSizeUnreachableError("stalled")
        return real(rep, config, clock, check_folds)

    monkeypatch.setattr(fold_retry, "FOLD_RETRY_SHARE", -1.0)
    monkeypatch.setattr(pipeline, "_decimate_parts", stalls_when_retried)
    v, f = _bumpy_sphere(3)
    r = remesh_mesh(v, f, RemeshConfig(base_faces=48, depth=2))
    assert r.report.fold_retry["kept"] == "first"
    assert r.report.fold_retry["retry_base_faces"] is None
    assert any("the retry at base 96 failed" in s for s in r.report.steps)


# ------------------------------------------------------------------ input fold retry
def test_input_fold_share_matches_the_quality_check():
    """The retry's count of folds against the input (closed parts, nearest input face at each
    finest face's centre) is the flipped share of ``remesh.quality`` on a one-part input."""
    from remesh import fold_retry, pipeline
    from remesh.repair import repair

    v, f = _bumpy_sphere(3)
    cfg = RemeshConfig(base_faces=48, depth=2, fold_retry=False)
    rep = repair(v, f, cfg)
    att = pipeline._attempt(rep, cfg, pipeline._Clock(60.0))
    share = fold_retry.input_fold_share(rep, att)
    q = remesh_quality(v, f, att.vertices, att.level_faces[-1])
    assert share == pytest.approx(q.flipped_share, abs=2.0 / len(att.level_faces[-1]))


def test_input_fold_share_skips_doubled_open_sheets():
    """A doubled open sheet has no outside: its folds against the input are not counted."""
    from remesh import fold_retry, pipeline
    from remesh.repair import repair

    m = trimesh.creation.icosphere(3)
    keep = m.vertices[m.faces].mean(axis=1)[:, 2] > -0.3  # a cap: open
    v, f = np.asarray(m.vertices), np.asarray(m.faces[keep], dtype=np.int64)
    cfg = RemeshConfig(base_faces=48, depth=1, fold_retry=False)
    rep = repair(v, f, cfg)
    assert [p.strategy for p in rep.kept_parts] == ["doubled"]
    att = pipeline._attempt(rep, cfg, pipeline._Clock(60.0))
    assert fold_retry.input_fold_share(rep, att) == 0.0


def _scripted_input_folds(monkeypatch, shares: dict[int, float]) -> None:
    """``input_fold_share`` answers ``shares[requested base]`` (the first attempt: 48)."""
    from remesh import fold_retry, pipeline

    real = pipeline._attempt

    def attempt(rep, config, clock, check_folds=False):
        a = real(rep, config, clock, check_folds)
        object.__setattr__(a, "rows", [{**r, "_req": config.base_faces} for r in a.rows])
        return a

    monkeypatch.setattr(pipeline, "_attempt", attempt)
    monkeypatch.setattr(fold_retry, "input_fold_share",
                        lambda rep, a: shares[a.rows[0]["_req"]])  # fmt: skip


def test_input_fold_retry_grows_the_base_until_the_input_folds_are_under_the_bar(monkeypatch):
    """Too many folds against the input retry though the own check is clean; the base grows
    (2x, 4x, ...) until they are under ``INPUT_FOLD_SHARE``, and the least folded is kept."""
    v, f = _bumpy_sphere(3)
    cfg = RemeshConfig(base_faces=48, depth=2)
    _scripted_input_folds(monkeypatch, {48: 0.05, 96: 0.08, 192: 0.004, 384: 0.0, 768: 0.0})
    r = remesh_mesh(v, f, cfg)
    retry = r.report.fold_retry
    assert [a["requested_base_faces"] for a in retry["attempts"]] == [96, 192]  # stopped
    assert [a["input_folded"] for a in retry["attempts"]] == [0.08, 0.004]
    assert retry["kept"] == "retry" and retry["first_input_folded"] == 0.05
    assert retry["retry_base_faces"] == r.hierarchy.base_faces == retry["attempts"][1]["base_faces"]
    assert 192 <= r.hierarchy.base_faces <= 192 * cfg.max_base_growth
    assert "against the input" in r.report.steps[-2] and "kept base" in r.report.steps[-2]
    r.hierarchy.validate()
    # without the feature the input folds are not looked at: the own check is clean, no retry
    off = remesh_mesh(v, f, dataclasses.replace(cfg, input_fold_retry=False))
    assert off.report.fold_retry is None and off.hierarchy.base_faces < 96


def test_input_fold_retry_keeps_the_first_when_no_retry_is_better(monkeypatch):
    from remesh import fold_retry

    v, f = _bumpy_sphere(3)
    cfg = RemeshConfig(base_faces=48, depth=2)
    _scripted_input_folds(monkeypatch, {48: 0.02, 96: 0.03, 192: 0.05, 384: 0.04, 768: 0.045})
    first = remesh_mesh(v, f, dataclasses.replace(cfg, fold_retry=False))
    r = remesh_mesh(v, f, cfg)
    retry = r.report.fold_retry
    assert len(retry["attempts"]) == len(fold_retry.FOLD_RETRY_GROWTHS)  # never under the bar
    assert retry["kept"] == "first" and retry["retry_input_folded"] == 0.03  # the best retry
    assert np.array_equal(r.hierarchy.vertices, first.hierarchy.vertices)
    assert r.report.steps[-1].endswith("kept the first")


def test_input_fold_retry_skips_a_base_an_attempt_already_passed(monkeypatch):
    """An attempt whose decimation stalled above the next requested base (psb 258: asked for
    192, got 440) makes the retry at that base pointless: it is skipped."""
    from remesh import pipeline

    v, f = _bumpy_sphere(3)
    cfg = RemeshConfig(base_faces=48, depth=1, max_base_growth=8.0)
    real = pipeline._decimate_part
    monkeypatch.setattr(pipeline, "_decimate_part", lambda simp, target, *a: real(
        simp, 3 * target if target == 96 else target, *a))  # fmt: skip (96 comes out >= 192)
    _scripted_input_folds(monkeypatch, {48: 0.05, 96: 0.05, 192: 0.05, 384: 0.0, 768: 0.0})
    retry = remesh_mesh(v, f, cfg).report.fold_retry
    assert [a["requested_base_faces"] for a in retry["attempts"]] == [96, 384]
    assert 192 <= retry["attempts"][0]["base_faces"] < 384


def test_input_fold_share_of_several_parts_matches_a_per_part_reference():
    """Three closed parts side by side (a box, a sphere, a thin plate just over the box): each
    finest face is compared with the closest repaired face of its own part (point-cloud-utils
    here, the numba grid in the pipeline)."""
    import point_cloud_utils as pcu

    from remesh import fold_retry, pipeline
    from remesh.quality import face_normals
    from remesh.repair import repair

    box = trimesh.creation.box(extents=(1, 1, 1)).subdivide().subdivide()
    ball = trimesh.creation.icosphere(3, radius=0.5)
    ball.apply_translation((1.02, 0, 0))
    plate = trimesh.creation.box(extents=(0.6, 0.6, 0.02)).subdivide().subdivide()
    plate.apply_translation((0, 0, 0.511))
    m = trimesh.util.concatenate([box, ball, plate])
    v, f = np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
    cfg = RemeshConfig(base_faces=32, depth=2, fold_retry=False)
    rep = repair(v, f, cfg)
    assert [p.strategy for p in rep.kept_parts] == ["closed"] * 3
    att = pipeline._attempt(rep, cfg, pipeline._Clock(60.0))
    fine, f0 = att.level_faces[-1], len(att.level_faces[0])
    fine_group = att.decimated.base_group[np.arange(len(fine)) % f0]
    ref_group = np.array([p.group for p in rep.kept_parts])[rep.face_part]
    n_fine, n_ref = face_normals(att.vertices, fine), face_normals(rep.vertices, rep.faces)
    folded = 0
    for g in np.unique(fine_group):
        mine, theirs = fine_group == g, np.flatnonzero(ref_group == g)
        _, fid, _ = pcu.closest_points_on_mesh(
            att.vertices[fine[mine]].mean(axis=1), rep.vertices, rep.faces[theirs])
        folded += int(np.sum(np.einsum("ij,ij->i", n_fine[mine], n_ref[theirs][fid]) < 0))
    assert len(np.unique(fine_group)) == 3 and folded > 0
    assert fold_retry.input_fold_share(rep, att) == pytest.approx(folded / len(fine), abs=1e-9)


def test_input_fold_retry_leaves_several_parts_as_without_it(monkeypatch):
    """Several parts share the base budget with per-part floors and caps: the input fold retry
    applies to one kept part only, and a mesh of several remeshes exactly as without it."""
    a, f1 = _bumpy_sphere(3)
    v = np.concatenate([a, a + (4.0, 0.0, 0.0)])
    f = np.concatenate([f1, f1 + len(a)])
    cfg = RemeshConfig(base_faces=48, depth=1)
    _scripted_input_folds(monkeypatch, {48: 0.05, 96: 0.05, 192: 0.05, 384: 0.05, 768: 0.05})
    from remesh import fold_retry, simplify

    monkeypatch.setattr(fold_retry, "FOLD_RETRY_SHARE", -1.0)  # both retry, by the own check
    monkeypatch.setattr(simplify, "FOLD_FREE_SLACK", 1e9)  # a fold-free working mesh would do
    on = remesh_mesh(v, f, cfg)
    off = remesh_mesh(v, f, dataclasses.replace(cfg, input_fold_retry=False))
    assert on.report.n_parts == 2 and on.report.fold_retry["first_input_folded"] is None
    assert on.report.fold_retry == off.report.fold_retry
    assert np.array_equal(on.hierarchy.vertices, off.hierarchy.vertices)


def test_input_fold_retry_stops_growing_before_the_deadline(monkeypatch):
    """With too little time left for a larger base (``RETRY_TIME_MARGIN`` times the last
    attempt), the attempts so far stand: the remesh does not time out."""

    v, f = _bumpy_sphere(3)
    _scripted_input_folds(monkeypatch, {48: 0.05, 96: 0.05, 192: 0.05, 384: 0.05, 768: 0.05})
    from remesh import fold_retry

    monkeypatch.setattr(fold_retry, "RETRY_TIME_MARGIN", 1e9)  # never time enough for another
    r = remesh_mesh(v, f, RemeshConfig(base_faces=48, depth=1))
    assert [a["requested_base_faces"] for a in r.report.fold_retry["attempts"]] == [96]
    r.hierarchy.validate()
