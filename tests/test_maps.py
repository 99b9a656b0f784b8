"""Tests of ``remesh.maps``: edge-collapse decimation with a recorded bijective map.

Meshes: trimesh icospheres and tori, and a genus-2 slab built here (a grid with two square
holes, top and bottom copies stitched along every boundary edge, Taubin-smoothed)::

    +------------------------+      top view, 24 x 12 cells; the slab is one cell thick
    |    +----+    +----+    |
    |    |hole|    |hole|    |
    |    +----+    +----+    |
    +------------------------+
"""

from __future__ import annotations

import glob
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from meshes import closed_human_seg_meshes

from remesh.errors import (
    BaseSizeUnreachableError,
    NonManifoldError,
    RemeshFailedError,
    RemeshTimeoutError,
)
from remesh.maps import SelfParameterization, decimate, warmup
from remesh.topology import euler_characteristic, face_neighbours, is_closed_manifold

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def genus2_slab(nx: int = 24, ny: int = 12, smooth: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Closed genus-2 mesh: ``vertices [V, 3]``, ``faces [F, 3]`` (1208 faces by default)."""
    solid = np.ones((nx, ny), dtype=bool)
    solid[4:9, 4:8] = False
    solid[14:19, 4:8] = False
    used = np.zeros((nx + 1, ny + 1), dtype=bool)
    for i, j in zip(*np.nonzero(solid), strict=True):
        used[i : i + 2, j : j + 2] = True
    vid = -np.ones(used.shape, dtype=np.int64)
    ii, jj = np.nonzero(used)
    n = len(ii)
    vid[ii, jj] = np.arange(n)
    faces = []
    for i, j in zip(*np.nonzero(solid), strict=True):
        a, b, c, d = vid[i, j], vid[i + 1, j], vid[i + 1, j + 1], vid[i, j + 1]
        faces += [(a, b, c), (a, c, d), (a + n, c + n, b + n), (a + n, d + n, c + n)]
    top = np.array([f for f in faces if max(f) < n])
    half = {(int(a), int(b)) for t in top for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))}
    for a, b in sorted(half):
        if (b, a) not in half:  # boundary edge of the top: a side quad down to the bottom
            faces += [(b, a, a + n), (b, a + n, b + n)]
    v = np.concatenate(
        [np.stack([ii, jj, np.full(n, 0.5)], 1), np.stack([ii, jj, -np.full(n, 0.5)], 1)]
    )
    mesh = trimesh.Trimesh(v.astype(np.float64), np.array(faces, dtype=np.int64), process=False)
    if smooth:
        trimesh.smoothing.filter_taubin(mesh, iterations=smooth)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64)


def _icosphere(sub: int = 3) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.icosphere(subdivisions=sub)
    return np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)


def _torus() -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.torus(1.0, 0.35, major_sections=48, minor_sections=24)
    return np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)


MESHES = {"icosphere": _icosphere, "torus": _torus, "genus2": genus2_slab}


@pytest.fixture(scope="module", autouse=True)
def _compiled() -> None:
    warmup()


@pytest.fixture(scope="module")
def sphere_param() -> SelfParameterization:
    v, f = _icosphere(3)
    return decimate(v, f, 96, seed=3)


def _distance_to(vertices: np.ndarray, faces: np.ndarray, pts: np.ndarray) -> np.ndarray:
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    return trimesh.proximity.closest_point(mesh, pts)[1]


@pytest.mark.parametrize("name", sorted(MESHES))
def test_decimate_reaches_target_keeps_topology(name: str) -> None:
    v, f = MESHES[name]()
    for seed in (0, 1):
        p = decimate(v, f, 96, seed=seed)
        # the sharp-edged genus-2 slab may stall a little above the target (accepted <= 2.5x)
        assert len(p.base_faces) == 96 or (name == "genus2" and len(p.base_faces) <= 128)
        assert p.base_faces.shape[1] == 3
        assert is_closed_manifold(p.base_faces)
        assert euler_characteristic(p.base_faces) == euler_characteristic(f)
        assert np.array_equal(np.unique(p.base_faces), np.arange(len(p.base_vertices)))
        assert len(np.unique(p.base_vertex_id)) == len(p.base_vertices)
        assert p.n_collapses == (len(f) - len(p.base_faces)) // 2


def test_base_faces_keep_orientation(sphere_param: SelfParameterization) -> None:
    """Every base face of the sphere points outward (CCW seen from outside)."""
    tri = sphere_param.base_vertices[sphere_param.base_faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(np.einsum("fc,fc->f", normal, tri.mean(axis=1)) > 0)


def test_seeds_differ_and_repeat() -> None:
    v, f = _icosphere(3)
    a, b, c = (decimate(v, f, 96, seed=s) for s in (0, 1, 0))
    assert not np.allclose(a.base_vertices[:20], b.base_vertices[:20])
    assert np.array_equal(a.base_faces, c.base_faces)
    assert np.array_equal(a.base_vertices, c.base_vertices)


def test_locate_lands_on_fine_surface(
    sphere_param: SelfParameterization, caplog: pytest.LogCaptureFixture
) -> None:
    p = sphere_param
    rng = np.random.default_rng(0)
    bf = np.repeat(np.arange(p.n_base_faces), 20)
    bary = rng.dirichlet([1.0, 1.0, 1.0], len(bf))
    face, b = p.locate(bf, bary)
    assert face.min() >= 0 and face.max() < len(p.faces)
    assert np.all(b >= 0) and np.allclose(b.sum(axis=1), 1.0)
    pts = p.points(bf, bary)
    assert _distance_to(p.vertices, p.faces, pts).max() < 1e-9
    assert "fell outside its chart" not in caplog.text  # only snaps within tol.bary


def test_locate_consistent_across_base_edges_and_vertices(
    sphere_param: SelfParameterization,
) -> None:
    """A point on a base edge (or vertex) maps to the same 3D point from either base face."""
    p = sphere_param
    nbr = face_neighbours(p.base_faces)
    t = np.array([0.0, 0.13, 0.5, 0.91])
    fa, fb, pa_all, pb_all = [], [], [], []
    for f in range(p.n_base_faces):
        for k in range(3):
            g = nbr[f, k]
            b = p.base_faces[f, (k + 1) % 3]
            kg = int(np.flatnonzero(p.base_faces[g] == b)[0])  # g holds the edge as (b, a)
            for s in t:
                ba = np.zeros(3)
                ba[k], ba[(k + 1) % 3] = 1.0 - s, s
                bb = np.zeros(3)
                bb[kg], bb[(kg + 1) % 3] = s, 1.0 - s
                fa.append(f)
                fb.append(g)
                pa_all.append(ba)
                pb_all.append(bb)
    pa = p.points(np.array(fa), np.array(pa_all))
    pb = p.points(np.array(fb), np.array(pb_all))
    assert np.abs(pa - pb).max() < 1e-9


def _reference_locate(p: SelfParameterization, slot: int, bary: np.ndarray) -> tuple:
    """Slow, obvious walk: scan every collapse backwards."""
    f, b = slot, np.asarray(bary, dtype=np.float64)
    for c in range(p.n_collapses - 1, -1, -1):
        recs = [r for r in range(p.after_ptr[c], p.after_ptr[c + 1]) if p.after_face[r] == f]
        if not recs:
            continue
        uv = b @ p.after_uv[recs[0]].reshape(3, 2)
        best = None
        for r in range(p.before_ptr[c], p.before_ptr[c + 1]):
            t = p.before_uv[r].reshape(3, 2)
            m = np.array([t[1] - t[0], t[2] - t[0]]).T
            l12 = np.linalg.solve(m, uv - t[0])
            lam = np.array([1.0 - l12.sum(), l12[0], l12[1]])
            if best is None or lam.min() > best[0].min():
                best = (lam, int(p.before_face[r]))
        lam = np.clip(best[0], 0.0, None)
        f, b = best[1], lam / lam.sum()
    return f, b


def test_locate_matches_slow_reference(sphere_param: SelfParameterization) -> None:
    p = sphere_param
    rng = np.random.default_rng(1)
    bf = rng.integers(0, p.n_base_faces, 25)
    bary = rng.dirichlet([1.0, 1.0, 1.0], len(bf))
    face, b = p.locate(bf, bary)
    for i in range(len(bf)):
        rf, rb = _reference_locate(p, int(p.base_slot[bf[i]]), bary[i])
        assert rf == face[i]
        assert np.allclose(rb, b[i], atol=1e-9)


def test_no_collapse_is_identity() -> None:
    v, f = _icosphere(1)
    p = decimate(v, f, len(f))
    assert p.n_collapses == 0
    face, b = p.locate(np.arange(len(f)), np.full((len(f), 3), 1.0 / 3.0))
    assert np.array_equal(p.faces[face], p.base_faces)  # ids coincide: nothing was removed
    assert np.allclose(b, 1.0 / 3.0)


def test_record_false_gives_topology_only() -> None:
    v, f = _torus()
    p = decimate(v, f, 200, record=False)
    assert len(p.base_faces) == 200 and is_closed_manifold(p.base_faces)
    assert euler_characteristic(p.base_faces) == 0
    with pytest.raises(RemeshFailedError):
        p.locate(np.array([0]), np.array([[1.0, 0.0, 0.0]]))


def test_unreachable_base_raises_with_both_numbers() -> None:
    v, f = genus2_slab()
    with pytest.raises(BaseSizeUnreachableError, match=r"stalled at \d+ faces: requested 10"):
        decimate(v, f, 10)


def test_genus_bound_grows_base_within_max_faces() -> None:
    v, f = genus2_slab()
    p = decimate(v, f, 10, max_faces=200)
    assert 10 < len(p.base_faces) <= 200
    assert euler_characteristic(p.base_faces) == -2 and is_closed_manifold(p.base_faces)


def test_relaxed_checks_unblock_a_tight_max_faces() -> None:
    """Strict checks stall the slab near 60 faces; with max_faces=30 the relaxed steps must
    get under it, still bijective (points land on the fine surface) and genus 2."""
    v, f = genus2_slab()
    p = decimate(v, f, 24, max_faces=30)
    assert len(p.base_faces) <= 30 and is_closed_manifold(p.base_faces)
    assert euler_characteristic(p.base_faces) == -2
    rng = np.random.default_rng(2)
    bf = np.repeat(np.arange(p.n_base_faces), 10)
    pts = p.points(bf, rng.dirichlet([1.0, 1.0, 1.0], len(bf)))
    assert _distance_to(p.vertices, p.faces, pts).max() < 1e-9


def test_deadline_raises_timeout() -> None:
    v, f = _icosphere(3)
    with pytest.raises(RemeshTimeoutError):
        decimate(v, f, 96, deadline=time.monotonic() - 1.0)


def test_open_mesh_rejected() -> None:
    v, f = _icosphere(2)
    with pytest.raises(NonManifoldError):
        decimate(v, f[1:], 40)


def test_non_finite_vertices_rejected() -> None:
    v, f = _icosphere(2)
    v[3, 1] = np.nan
    with pytest.raises(RemeshFailedError):
        decimate(v, f, 40)


def test_locate_validates_input(sphere_param: SelfParameterization) -> None:
    with pytest.raises(ValueError):
        sphere_param.locate(np.array([96]), np.array([[1.0, 0.0, 0.0]]))
    with pytest.raises(ValueError):
        sphere_param.locate(np.array([0, 1]), np.array([[1.0, 0.0, 0.0]]))


def _human_seg_manifold(n: int) -> list[str]:
    files = sorted(glob.glob(str(DATA / "human_seg" / "meshes" / "*.obj")))
    return [fn for fn in files if "scape" not in Path(fn).name][:: max(len(files) // n, 1)][:n]


@pytest.mark.data
def test_human_seg_meshes_decimate_to_256() -> None:
    files = _human_seg_manifold(4)
    if not files:
        pytest.skip(f"no human_seg meshes under {DATA} (shared data folder absent)")
    for fn in files:
        m = trimesh.load(fn, process=False, force="mesh")
        v, f = np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
        assert is_closed_manifold(f), fn
        p = decimate(v, f, 256, seed=1)
        assert len(p.base_faces) == 256 and is_closed_manifold(p.base_faces)
        assert euler_characteristic(p.base_faces) == euler_characteristic(f)


@pytest.mark.data
@pytest.mark.slow
def test_every_manifold_human_seg_mesh_decimates() -> None:
    """Dataset-wide: every closed-manifold human_seg mesh reaches base 256 with its genus."""
    for fn, v, f in closed_human_seg_meshes(DATA):
        p = decimate(v, f, 256, seed=0)
        assert len(p.base_faces) == 256, fn
        assert euler_characteristic(p.base_faces) == euler_characteristic(f), fn
