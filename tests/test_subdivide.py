r"""Tests of ``remesh.subdivide``: block-order 1-to-4 split and the remeshed surface.

One triangle ``(0, 1, 2)``; edges sorted ``(0,1)=e0 (0,2)=e1 (1,2)=e2`` so the midpoints are
``m(0,1) = 3``, ``m(0,2) = 4``, ``m(1,2) = 5``::

                 2
                 /\
                /  \
               / c2 \           c0 = (0, 3, 4)   corner child at v0 (fine face 0)
            4 /______\ 5        c1 = (1, 5, 3)   corner child at v1 (fine face 1)
             /\      /\         c2 = (2, 4, 5)   corner child at v2 (fine face 2)
            /  \ c3 /  \        c3 = (3, 5, 4)   central child     (fine face 3)
           / c0 \  / c1 \
          /______\/______\
         0       3        1
"""

from __future__ import annotations

import glob
from pathlib import Path

import numpy as np
import pytest
import trimesh
from meshes import (
    closed_human_seg_meshes,
    icosahedron,
    split_by_definition,
    subdivide_levels,
    tetrahedron,
)

from remesh.maps import SelfParameterization, decimate, warmup
from remesh.subdivide import remesh_surface, subdivide
from remesh.topology import euler_characteristic, is_closed_manifold

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def test_one_triangle_golden() -> None:
    fine, edges = subdivide(np.array([[0, 1, 2]]), 3)
    assert edges.tolist() == [[0, 1], [0, 2], [1, 2]]
    assert fine.tolist() == [[0, 3, 4], [1, 5, 3], [2, 4, 5], [3, 5, 4]]


def test_tetrahedron_golden() -> None:
    """Tetrahedron faces ``0:(0,2,1) 1:(0,1,3) 2:(0,3,2) 3:(1,2,3)``; edges
    ``(0,1)=4 (0,2)=5 (0,3)=6 (1,2)=7 (1,3)=8 (2,3)=9``. Face 0 has ``m0 = m(0,2) = 5``,
    ``m1 = m(2,1) = 7``, ``m2 = m(1,0) = 4``; face 3 has ``m0 = 7, m1 = 9, m2 = 8``."""
    _, f = tetrahedron()
    fine, edges = subdivide(f, 4)
    assert edges.tolist() == [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
    assert fine.shape == (16, 3)
    assert fine[0].tolist() == [0, 5, 4]  # child 0 of face 0
    assert fine[4].tolist() == [2, 7, 5]  # child 1 of face 0 = fine face 1 * 4 + 0
    assert fine[8].tolist() == [1, 4, 7]  # child 2 of face 0
    assert fine[12].tolist() == [5, 7, 4]  # central child of face 0
    assert fine[3].tolist() == [1, 7, 8]  # child 0 of face 3
    assert fine[15].tolist() == [7, 9, 8]  # central child of face 3
    assert is_closed_manifold(fine) and euler_characteristic(fine) == 2


def test_matches_reference_split() -> None:
    """Against the face-by-face reference written from the definition (tests/meshes.py)."""
    _, f = icosahedron()
    for _ in range(3):
        ref_fine, ref_edges = split_by_definition(f, int(f.max()) + 1)
        fine, edges = subdivide(f, int(f.max()) + 1)
        assert np.array_equal(fine, ref_fine) and np.array_equal(edges, ref_edges)
        f = fine


def test_block_order_invariants() -> None:
    """Children of coarse face ``i`` are ``k * F + i``; they use only the parent's corners and
    the midpoints of its edges; corner child ``k`` starts at parent corner ``k``."""
    _, f = icosahedron()
    n_v = int(f.max()) + 1
    fine, edges = subdivide(f, n_v)
    n_f = len(f)
    mid = {tuple(e): n_v + i for i, e in enumerate(edges.tolist())}
    for i, face in enumerate(f.tolist()):
        m = [mid[tuple(sorted((face[k], face[(k + 1) % 3])))] for k in range(3)]
        allowed = set(face) | set(m)
        for k in range(4):
            assert set(fine[k * n_f + i].tolist()) <= allowed
        for k in range(3):
            assert fine[k * n_f + i].tolist() == [face[k], m[k], m[(k - 1) % 3]]
        assert fine[3 * n_f + i].tolist() == m
    assert is_closed_manifold(fine)
    assert np.array_equal(np.unique(fine), np.arange(n_v + len(edges)))


def test_subdivide_rejects_bad_ids() -> None:
    with pytest.raises(ValueError):
        subdivide(np.array([[0, 1, 5]]), 3)


@pytest.fixture(scope="module")
def param() -> SelfParameterization:
    warmup()
    m = trimesh.creation.torus(1.0, 0.4, major_sections=48, minor_sections=24)
    return decimate(np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64), 96, seed=2)


def test_remesh_surface_levels(param: SelfParameterization) -> None:
    report: dict = {}
    verts, levels = remesh_surface(param, 3, report=report)
    f0 = param.n_base_faces
    assert len(levels) == 4
    assert np.array_equal(levels[0], param.base_faces)
    n_prev = len(param.base_vertices)
    for d, faces in enumerate(levels):
        assert faces.shape == (f0 * 4**d, 3)
        assert is_closed_manifold(faces)
        assert euler_characteristic(faces) == 0
        n_used = int(faces.max()) + 1
        assert np.array_equal(np.unique(faces), np.arange(n_used))  # a prefix of the vertices
        assert n_used >= n_prev
        n_prev = n_used
        if d:
            fine, _ = subdivide(levels[d - 1], int(levels[d - 1].max()) + 1)
            assert np.array_equal(fine, faces)  # block order, vertex numbering of subdivide
    assert len(verts) == n_prev
    assert report["flipped"] == len(report["flipped_faces"])
    assert report["flipped"] <= 0.01 * len(levels[-1])


def test_remesh_surface_on_fine_surface_and_close(param: SelfParameterization) -> None:
    verts, levels = remesh_surface(param, 2)
    fine = trimesh.Trimesh(param.vertices, param.faces, process=False)
    out = trimesh.Trimesh(verts, levels[-1], process=False)
    diag = float(np.linalg.norm(fine.extents))
    d_out = trimesh.proximity.closest_point(fine, verts)[1]
    assert d_out.max() < 1e-9 * diag  # every vertex lies on the fine surface
    pts = fine.sample(3000, seed=0)
    d_in = trimesh.proximity.closest_point(out, pts)[1]
    assert d_in.max() < 0.02 * diag  # two-sided Hausdorff (sampled) under 2% of the diagonal
    # base vertices come first and are the mapped base corners
    eye = np.eye(3)
    corner = param.points(np.repeat(np.arange(param.n_base_faces), 3), np.tile(eye, (96, 1)))
    assert np.allclose(verts[param.base_faces.reshape(-1)], corner, atol=1e-9 * diag)


def test_identity_map_gives_plain_midpoints_children_inside_parent() -> None:
    """With no collapse the map is the identity: the remeshed surface is plain midpoint
    subdivision (matches the reference), and every child lies inside its parent triangle."""
    v, f = icosahedron()
    p = decimate(v, f, len(f))
    verts, levels = remesh_surface(p, 2)
    ref_v, ref_levels = subdivide_levels(v, f, 2)
    assert all(np.array_equal(a, b) for a, b in zip(levels, ref_levels, strict=True))
    assert np.allclose(verts, ref_v, atol=1e-12)
    for d in (1, 2):
        coarse, fine = levels[d - 1], levels[d]
        parent = verts[coarse[np.arange(len(fine)) % len(coarse)]]  # [F_d, 3, 3]
        base = verts[levels[0][np.arange(len(fine)) % len(levels[0])]]
        for tri in (parent, base):  # inside the parent, and inside the base ancestor f % F_0
            e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
            gram = np.stack(
                [
                    np.stack([(e1 * e1).sum(1), (e1 * e2).sum(1)], 1),
                    np.stack([(e1 * e2).sum(1), (e2 * e2).sum(1)], 1),
                ],
                1,
            )
            for k in range(3):
                r = verts[fine[:, k]] - tri[:, 0]
                rhs = np.stack([(r * e1).sum(1), (r * e2).sum(1)], 1)
                l12 = np.linalg.solve(gram, rhs[..., None])[..., 0]
                lam = np.concatenate([1 - l12.sum(1, keepdims=True), l12], 1)
                assert lam.min() > -1e-12


@pytest.mark.data
def test_human_seg_remesh_depth3() -> None:
    files = sorted(glob.glob(str(DATA / "human_seg" / "meshes" / "*.obj")))
    files = [fn for fn in files if "scape" not in Path(fn).name][::60][:3]
    if not files:
        pytest.skip(f"no human_seg meshes under {DATA} (shared data folder absent)")
    warmup()
    for fn in files:
        m = trimesh.load(fn, process=False, force="mesh")
        v, f = np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
        p = decimate(v, f, 256, seed=0)
        report: dict = {}
        verts, levels = remesh_surface(p, 3, report=report)
        assert levels[-1].shape == (256 * 64, 3)
        assert is_closed_manifold(levels[-1])
        assert euler_characteristic(levels[-1]) == euler_characteristic(f)
        assert report["flipped"] <= 0.02 * len(levels[-1]), fn


def test_fold_repair_untangles_a_pushed_vertex() -> None:
    """A flat 6x6 grid; one interior vertex pushed past its neighbour folds some faces. The
    repair moves it back between its neighbours, on the plane."""
    from remesh._fold_repair import fold_faces, repair_folds

    n = 6
    ii, jj = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    verts = np.stack([ii.ravel(), jj.ravel(), np.zeros(ii.size)], 1).astype(np.float64)
    vid = np.arange(ii.size).reshape(ii.shape)
    quads = [(vid[i, j], vid[i + 1, j], vid[i + 1, j + 1], vid[i, j + 1])
             for i in range(n) for j in range(n)]  # fmt: skip
    faces = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    flat = trimesh.Trimesh(verts, faces, process=False)
    fine_v, fine_f = np.asarray(flat.vertices), np.asarray(flat.faces)
    out = verts.copy()
    u = vid[3, 3]
    out[u, :2] = [4.6, 3.2]  # past its neighbour (4, 3)
    where = np.asarray(trimesh.proximity.closest_point(flat, out)[2], dtype=np.int64)
    normals = np.tile([0.0, 0.0, 1.0], (len(faces), 3, 1))
    assert len(fold_faces(out, faces, normals)) > 0
    nbr = np.zeros((len(fine_f), 3), dtype=np.int64)  # open grid: the ring's faces suffice
    fixed, fixed_where, folds, before = repair_folds(out, faces, where, fine_v, fine_f, nbr, 0)
    assert before > 0 and len(folds) == 0
    assert np.allclose(fixed[:, 2], 0.0)
    assert np.linalg.norm(fixed[u, :2] - [3.0, 3.0]) < 0.6


@pytest.mark.data
@pytest.mark.slow
def test_every_manifold_human_seg_mesh_remeshes_depth3() -> None:
    """Dataset-wide: base 256, depth 3, closed manifold, folds under 1% after the repair."""
    warmup()
    folds = []
    for fn, v, f in closed_human_seg_meshes(DATA):
        report: dict = {}
        _, levels = remesh_surface(decimate(v, f, 256, seed=0), 3, report=report)
        assert levels[-1].shape == (256 * 64, 3) and is_closed_manifold(levels[-1]), fn
        folds.append(report["flipped"] / len(levels[-1]))
    assert np.median(folds) < 0.005 and max(folds) < 0.01
