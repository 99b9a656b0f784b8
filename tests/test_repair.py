"""remesh.repair: closed valid meshes untouched, each defect fixed by the step named for it,
genus kept, reconstruction only when needed; real data (SCAPE pinches, test_meshes)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from remesh.config import RemeshConfig
from remesh.errors import EmptyMeshError, MeshError, MeshParseError, NonManifoldError
from remesh.io import load_path
from remesh.repair import RepairResult, repair
from remesh.topology import euler_characteristic, face_components, genus, is_closed_manifold

try:
    from tests import meshgen
except ImportError:  # tests/ is not a package: pytest put it on sys.path
    import meshgen

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
NO_RECON = RemeshConfig(allow_reconstruction=False)


def _assert_closed(r: RepairResult) -> None:
    assert r.vertices.dtype == np.float64 and r.faces.dtype == np.int64
    assert is_closed_manifold(r.faces)
    assert len(np.unique(face_components(r.faces))) == 1
    assert np.array_equal(np.unique(r.faces), np.arange(len(r.vertices)))  # no unreferenced
    assert meshgen.signed_volume(r.vertices, r.faces) > 0


@pytest.mark.parametrize("name", ["tetrahedron", "cube", "icosphere", "torus"])
def test_closed_valid_input_unchanged(name: str) -> None:
    v, f = getattr(meshgen, name)()
    r = repair(v, f, RemeshConfig())
    assert r.vertices is v and r.faces is f  # the same arrays, not copies
    assert r.steps == () and r.reconstructed is False


def test_weld_triangle_soup_keeps_genus() -> None:
    v, f = meshgen.icosphere(2)  # 162 vertices, 320 faces
    soup_v, soup_f = meshgen.duplicated_vertices(2)  # 960 vertices
    r = repair(soup_v, soup_f, NO_RECON)
    assert r.steps == ("merged 798 duplicate vertices", "removed 798 unreferenced vertices")
    _assert_closed(r)
    assert len(r.vertices) == 162 and len(r.faces) == 320
    np.testing.assert_allclose(r.vertices[r.faces], soup_v[soup_f])  # face order kept
    tv, tf = meshgen.torus()
    r = repair(tv[tf].reshape(-1, 3), np.arange(tf.size).reshape(-1, 3), NO_RECON)
    assert genus(r.faces) == 1 and euler_characteristic(r.faces) == 0


def test_weld_within_tolerance_only() -> None:
    v, f = meshgen.icosphere(1)
    jitter = np.random.default_rng(0).normal(size=(3 * len(f), 3))
    near = v[f].reshape(-1, 3) + 1e-11 * jitter  # far below tol.merge * diagonal
    assert is_closed_manifold(repair(near, np.arange(near.shape[0]).reshape(-1, 3)).faces)
    far = v[f].reshape(-1, 3) + 1e-3 * jitter  # far above: nothing is welded
    with pytest.raises(NonManifoldError):
        repair(far, np.arange(far.shape[0]).reshape(-1, 3), NO_RECON)


@pytest.mark.parametrize("name", ["icosphere", "torus"])
def test_reorient_random_flips(name: str) -> None:
    v, f = getattr(meshgen, name)()
    rng = np.random.default_rng(3)
    flip = rng.random(len(f)) < 0.3
    g = np.where(flip[:, None], f[:, ::-1], f)
    r = repair(v, g, NO_RECON)
    assert r.steps == (f"reoriented {int(flip.sum())} faces consistently",)
    assert np.array_equal(r.faces, f)  # exactly the original faces, in order
    r = repair(v, f[:, ::-1].copy(), NO_RECON)  # all inward
    assert r.steps == ("flipped all faces to face outward (signed volume was negative)",)
    assert np.array_equal(r.faces, f)


def test_pinch_vertex_split_not_reconstructed() -> None:
    v, f = meshgen.pinched()
    assert not is_closed_manifold(f)
    r = repair(v, f, NO_RECON)
    assert r.steps[0] == "split 1 non-manifold vertex into 2"
    assert not r.reconstructed
    _assert_closed(r)
    assert len(r.faces) == len(f) // 2  # two spheres of equal area: the first is kept


def test_pinch_inside_one_surface_keeps_all_faces() -> None:
    """A pinch between two sheets of *one* surface (as in SCAPE): every face is kept, in order."""
    v, f = meshgen.icosphere(2)
    # pinch: weld two far-apart vertices of one sphere (north and south pole)
    north, south = int(np.argmax(v[:, 2])), int(np.argmin(v[:, 2]))
    g = np.where(f == south, north, f)
    r = repair(v, g, NO_RECON)
    assert r.steps == (
        "split 1 non-manifold vertex into 2",
        "removed 1 unreferenced vertex",
    )
    assert len(r.faces) == len(f) and is_closed_manifold(r.faces)
    assert genus(r.faces) == 0


def test_largest_component_by_area() -> None:
    v, f = meshgen.components((0.5, 1.0, 0.25))  # the middle one is largest by area
    r = repair(v, f, NO_RECON)
    assert r.steps[0].startswith("kept the largest of 3 components by area (320 faces")
    centre = r.vertices.mean(axis=0)
    np.testing.assert_allclose(centre, [3.0, 0.0, 0.0], atol=1e-9)


def test_degenerate_and_duplicate_faces_dropped() -> None:
    v, f = meshgen.icosphere(2)
    extra = np.array([[0, 0, 1], [5, 7, 5]]), f[[3, 10]][:, [1, 2, 0]]  # repeated, duplicates
    g = np.concatenate([f[:50], extra[0], f[50:], extra[1]])
    r = repair(v, g, NO_RECON)
    assert r.steps == ("dropped 2 degenerate faces (repeated vertex)", "dropped 2 duplicate faces")
    assert np.array_equal(r.faces, f)


def test_zero_area_cap_collapsed_keeps_closed() -> None:
    """Split edge (a, b) of one face at its midpoint m, close the crack with the zero-area
    face (m, a, b):

        c            c
       / \\          /|\\
      a---b   ->   a-m-b   + (m, a, b), area 0
    """
    v, f = meshgen.icosphere(2)
    a, b, c = f[0]
    m = len(v)
    v2 = np.concatenate([v, 0.5 * (v[a] + v[b])[None]])
    g = np.concatenate([[[a, m, c], [m, b, c], [m, a, b]], f[1:]])
    assert is_closed_manifold(g)
    r = repair(v2, g, NO_RECON)
    assert r.steps[0] == "collapsed the shortest edge of 1 zero-area face"
    _assert_closed(r)
    assert len(r.faces) == len(f) and genus(r.faces) == 0


def test_non_manifold_edges_cut() -> None:
    """Two tetrahedra sharing one edge (4 faces on it): cutting the edge leaves two closed
    tetrahedra, the larger one is kept; a fin face on a sphere edge is cut off. No
    reconstruction in either case."""
    v, f = meshgen.tetrahedron()
    v2 = np.concatenate([v, [[1.0, 1.0, -1.0], [1.5, 1.5, 0.5]]])
    t = np.array([[0, 1, 4], [0, 4, 5], [1, 5, 4], [0, 5, 1]])  # on edge (0, 1)
    if meshgen.signed_volume(v2, t) < 0:
        t = t[:, ::-1]
    r = repair(v2, np.concatenate([f, t]), NO_RECON)
    assert r.steps[:2] == (
        "cut 1 non-manifold edge (more than two faces)",
        "split 2 non-manifold vertices into 4",
    )
    _assert_closed(r)
    assert len(r.faces) == 4 and meshgen.signed_volume(r.vertices, r.faces) > 1 / 6
    s, sf = meshgen.icosphere(2)
    a, b = sf[0, :2]
    fin_v = np.concatenate([s, [[2.0, 2.0, 2.0]]])
    r = repair(fin_v, np.concatenate([sf, [[a, b, len(s)]]]), NO_RECON)
    assert r.steps[0] == "cut 1 non-manifold edge (more than two faces)"
    assert np.array_equal(r.faces, sf) and not r.reconstructed


def test_small_hole_filled_not_reconstructed() -> None:
    """One face removed from a sphere: its 3-edge hole gets a centroid fan (3 faces, 1 vertex)."""
    v, f = meshgen.icosphere(2)
    r = repair(v, f[1:], NO_RECON)
    assert r.steps == (
        "filled 1 hole (3 boundary edges; the largest a 0.5%-of-area disc) with fans around "
        "the hole centroids",
    )
    _assert_closed(r)
    assert len(r.faces) == 319 + 3 and len(r.vertices) == 163 and genus(r.faces) == 0
    assert np.array_equal(r.faces[:319], f[1:])  # the input faces first, in order
    np.testing.assert_allclose(r.vertices[162], v[f[0]].mean(axis=0))
    # several holes, one torus: genus kept
    tv, tf = meshgen.torus(48, 24)
    r = repair(tv, np.delete(tf, [0, 500, 1000], axis=0), NO_RECON)
    assert r.steps[0].startswith("filled 3 holes") and genus(r.faces) == 1


def test_large_opening_reconstructed() -> None:
    v, f = meshgen.icosphere(3)
    cap = v[f].mean(axis=1)[:, 2] > 0.6  # a big cap removed: not a small hole
    with pytest.raises(NonManifoldError, match="open surface"):
        repair(v, f[~cap], NO_RECON)
    r = repair(v, f[~cap], RemeshConfig(reconstruction_resolution=2000))
    assert r.reconstructed
    assert any(s.startswith("watertight reconstruction (open surface") for s in r.steps)
    _assert_closed(r)
    # the reconstruction (a thin shell around the open surface) stays near the unit sphere
    assert np.all(np.abs(np.linalg.norm(r.vertices, axis=1) - 1.0) < 0.1)


def test_random_damage_gives_closed_manifold_or_mesh_error() -> None:
    rng = np.random.default_rng(7)
    bases = [meshgen.icosphere(2), meshgen.torus(16, 8), meshgen.cube()]
    refused = 0
    for trial in range(40):
        v, f = bases[trial % len(bases)]
        f = f.copy()
        flip = rng.random(len(f)) < rng.uniform(0, 0.5)
        f[flip] = f[flip][:, ::-1]
        if rng.random() < 0.5:  # unweld into a soup
            v, f = v[f].reshape(-1, 3), np.arange(f.size).reshape(-1, 3)
        if rng.random() < 0.5:  # remove a few faces
            f = np.delete(f, rng.choice(len(f), int(rng.integers(1, 4)), replace=False), axis=0)
        if rng.random() < 0.5:  # duplicate some faces
            f = np.concatenate([f, f[rng.choice(len(f), 3)]])
        if rng.random() < 0.3:  # weld two random vertices (pinch or fold)
            a, b = rng.choice(np.unique(f), 2, replace=False)
            f = np.where(f == b, a, f)
        try:
            r = repair(v, f, NO_RECON)
        except MeshError:
            refused += 1
            continue
        _assert_closed(r)
    assert refused <= 12, f"{refused} of 40 damaged meshes refused"  # 10 when written


def test_typed_errors() -> None:
    v, f = meshgen.tetrahedron()
    with pytest.raises(EmptyMeshError):
        repair(v, np.zeros((0, 3), dtype=np.int64))
    with pytest.raises(EmptyMeshError):
        repair(np.zeros((4, 3)), f)  # all vertices coincide
    with pytest.raises(EmptyMeshError):
        repair(v, np.array([[0, 0, 1], [2, 2, 2]]))  # only degenerate faces
    with pytest.raises(MeshParseError):
        repair(v, f + 1)  # index out of range
    with pytest.raises(MeshParseError):
        repair(np.full((4, 3), np.nan), f)


# ----------------------------------------------------------------------------- real data
def _human_seg(pattern: str) -> list[Path]:
    root = DATA / "human_seg" / "meshes"
    if not root.is_dir():
        pytest.skip(f"{root} not present")
    return sorted(root.glob(pattern))


def _check_scape(paths: list[Path]) -> int:
    n_split = 0
    for p in paths:
        v, f = load_path(p)
        r = repair(v, f, NO_RECON)  # must not need reconstruction
        if r.steps:
            assert r.steps[0] == "split 1 non-manifold vertex into 2", (p.name, r.steps)
            n_split += 1
        assert len(r.faces) == len(f) and is_closed_manifold(r.faces)
        np.testing.assert_allclose(r.vertices[r.faces], v[f])  # face order kept (labels)
    return n_split


@pytest.mark.data
def test_scape_pinch_split_subset() -> None:
    assert _check_scape(_human_seg("scape__mesh00[0-4].obj")) >= 1


@pytest.mark.data
@pytest.mark.slow
def test_scape_pinch_split_all() -> None:
    assert _check_scape(_human_seg("*.obj")) == 71


def _check_test_mesh(p: Path) -> str:
    v, f = load_path(p)
    try:
        r = repair(v, f, RemeshConfig())
    except MeshError as e:
        return f"{type(e).__name__}: {e}"
    _assert_closed(r)
    return "reconstructed" if r.reconstructed else "repaired"


@pytest.mark.data
@pytest.mark.timeout(120)
def test_test_meshes_subset() -> None:
    root = DATA / "test_meshes"
    if not root.is_dir():
        pytest.skip(f"{root} not present")
    assert _check_test_mesh(root / "cow.obj") == "repaired"  # one pinch vertex
    assert _check_test_mesh(root / "woody.obj") == "reconstructed"  # open


@pytest.mark.data
@pytest.mark.slow
@pytest.mark.timeout(600)  # bounded time: 16 meshes, each repairs in seconds
def test_test_meshes_all() -> None:
    root = DATA / "test_meshes"
    if not root.is_dir():
        pytest.skip(f"{root} not present")
    outcomes = {p.stem: _check_test_mesh(p) for p in sorted(root.glob("*.obj"))}
    assert len(outcomes) == 16
    failed = {k: v for k, v in outcomes.items() if v not in ("repaired", "reconstructed")}
    assert failed == {}  # every one repairs (each returns an error text otherwise)
    assert outcomes["cow"] == "repaired" and outcomes["woody"] == "reconstructed"
