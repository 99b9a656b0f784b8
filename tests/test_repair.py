"""remesh.repair: closed valid meshes untouched, each defect fixed by the step named for it,
genus kept, every part of a multi-part mesh kept, open parts doubled, reconstruction only when
needed; real data (SCAPE pinches, test_meshes, shapedb)."""

from __future__ import annotations

from pathlib import Path

import meshgen  # tests/ is on sys.path (pytest's rootdir-relative import of test files)
import numpy as np
import pytest

from remesh.config import RemeshConfig
from remesh.errors import EmptyMeshError, MeshError, MeshParseError, NonManifoldError
from remesh.io import load_path
from remesh.parts import double_sheet
from remesh.repair import RepairResult, repair
from remesh.topology import (
    euler_characteristic,
    face_components,
    face_neighbours,
    genus,
    is_closed_manifold,
)

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
NO_RECON = RemeshConfig(allow_reconstruction=False)


def _assert_closed(r: RepairResult, parts: int | None = 1) -> None:
    """Closed manifold parts, no unreferenced vertex; parts with an inside face outward; the
    part labels are the components."""
    assert r.vertices.dtype == np.float64 and r.faces.dtype == np.int64
    assert is_closed_manifold(r.faces)
    comp = face_components(r.faces)
    assert len(np.unique(comp)) == len(r.kept_parts)
    if parts is not None:
        assert len(r.kept_parts) == parts
    assert np.array_equal(np.unique(r.faces), np.arange(len(r.vertices)))  # no unreferenced
    for k, info in enumerate(r.kept_parts):
        own = r.face_part == k
        assert len(np.unique(comp[own])) == 1  # a part is one component
        if info.strategy != "doubled":
            assert meshgen.signed_volume(r.vertices, r.faces[own]) > 0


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


def test_surface_share_tells_a_triangle_soup_from_any_mesh() -> None:
    """#30: a random triangle soup shares almost no edges; closed, open, unwelded and
    multi-part meshes all share nearly every one; repair reports it and says soup in words."""
    from remesh.cleaning import MIN_SURFACE_SHARE, surface_share

    v, f = meshgen.icosphere(2)
    assert surface_share(v, f) == 1.0
    ov, of = meshgen.open_mesh(3, 10)
    assert surface_share(ov, of) > 0.95  # the faces along the holes still share two edges
    cv, cf = meshgen.components()
    assert surface_share(cv, cf) == 1.0
    sv, sf = meshgen.duplicated_vertices(2)  # unwelded: repair welds before it measures
    assert surface_share(sv, sf) == 0.0 and repair(sv, sf, NO_RECON).surface_share == 1.0
    assert repair(v, f).surface_share == 1.0 and not any("soup" in s for s in repair(sv, sf).steps)
    for seed in range(3):
        rng = np.random.default_rng(seed)
        rv, rf = rng.normal(size=(300, 3)), rng.integers(0, 300, size=(500, 3))
        rf = rf[(rf[:, 0] != rf[:, 1]) & (rf[:, 1] != rf[:, 2]) & (rf[:, 0] != rf[:, 2])]
        r = repair(rv, rf)
        assert r.surface_share < MIN_SURFACE_SHARE / 5
        assert any(s.startswith("a triangle soup, not a surface") for s in r.steps)


def test_weld_within_tolerance_only() -> None:
    v, f = meshgen.icosphere(1)
    jitter = np.random.default_rng(0).normal(size=(3 * len(f), 3))
    near = v[f].reshape(-1, 3) + 1e-11 * jitter  # far below tol.merge * diagonal
    assert is_closed_manifold(repair(near, np.arange(near.shape[0]).reshape(-1, 3)).faces)
    far = v[f].reshape(-1, 3) + 1e-3 * jitter  # far above: nothing is welded
    r = repair(far, np.arange(far.shape[0]).reshape(-1, 3), NO_RECON)
    # 80 lone triangles of 1.25% of the area each: every one is kept, doubled into a closed
    # 6-face bipyramid lying exactly on its triangle
    assert len(r.kept_parts) == 80 and {p.strategy for p in r.kept_parts} == {"doubled"}
    _assert_closed(r, parts=80)
    assert len(r.faces) == 80 * 6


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
    _assert_closed(r, parts=2)  # two spheres touching at a vertex: both kept
    assert len(r.faces) == len(f) and r.area_kept == 1.0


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


def test_every_part_kept_largest_first() -> None:
    v, f = meshgen.components((0.5, 1.0, 0.25))  # the middle one is largest by area
    r = repair(v, f, NO_RECON)
    assert r.steps == () or not any("dropped" in s for s in r.steps)
    _assert_closed(r, parts=3)
    shares = [p.area_fraction for p in r.kept_parts]
    assert shares == sorted(shares, reverse=True) and abs(sum(shares) - 1) < 1e-12
    assert [p.strategy for p in r.kept_parts] == ["closed"] * 3
    # part 0 is the largest sphere, centred at x = 3; uploaded faces know their part
    np.testing.assert_allclose(r.vertices[r.faces[r.face_part == 0]].reshape(-1, 3).mean(0),
                               [3.0, 0.0, 0.0], atol=1e-9)  # fmt: skip
    centre_x = v[f].mean(axis=1)[:, 0]
    assert np.all(r.input_group[np.abs(centre_x - 3.0) < 1.5] == 0)


def test_tiny_parts_dropped_only_beyond_budget() -> None:
    """Many small closed parts: the budget keeps the largest ones (every part of at least 1%
    of the area), the report says how much area the dropped ones carried."""
    sizes = tuple([1.0] + [0.05] * 80)  # 80 spheres each 0.25% of the sphere's area
    v, f = meshgen.components(sizes)
    config = RemeshConfig(base_faces=96, part_budget_growth=2.5, allow_reconstruction=False)
    r = repair(v, f, config)
    kept = r.kept_parts
    dropped = [p for p in r.parts if not p.kept]
    assert len(kept) == 60 and len(dropped) == 21  # 96 * 2.5 // 4 parts fit
    assert all(p.area_fraction < 0.01 for p in dropped)
    assert r.area_kept == pytest.approx(1 - sum(p.area_fraction for p in dropped))
    assert any(s.startswith("dropped 21 small parts") for s in r.steps)
    _assert_closed(r, parts=60)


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
    tetrahedra, both kept; a fin face on a sphere edge is cut off and kept as its own part.
    No reconstruction in either case."""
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
    _assert_closed(r, parts=2)  # both tetrahedra kept, each closed
    assert len(r.faces) == 8 and meshgen.signed_volume(r.vertices, r.faces) > 1 / 6
    s, sf = meshgen.icosphere(2)
    a, b = sf[0, :2]
    fin_v = np.concatenate([s, [[2.0, 2.0, 2.0]]])
    r = repair(fin_v, np.concatenate([sf, [[a, b, len(s)]]]), NO_RECON)
    assert r.steps[0] == "cut 1 non-manifold edge (more than two faces)"
    # the sphere is untouched; the fin (over 1% of the area) is kept as a doubled sheet
    assert np.array_equal(r.faces[: len(sf)], sf) and not r.reconstructed
    assert [p.strategy for p in r.kept_parts] == ["closed", "doubled"]
    _assert_closed(r, parts=2)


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


def test_large_opening_doubled_exactly_on_the_surface() -> None:
    v, f = meshgen.icosphere(3)
    cap = v[f].mean(axis=1)[:, 2] > 0.6  # a big cap removed: not a small hole
    r = repair(v, f[~cap], NO_RECON)
    assert not r.reconstructed and r.kept_parts[0].strategy == "doubled"
    _assert_closed(r)
    assert genus(r.faces) == 0  # a disc glued to its copy: a sphere
    np.testing.assert_allclose(np.linalg.norm(r.vertices, axis=1), 1.0, atol=1e-12)
    n_open = int((~cap).sum())
    # the sheet (edges joining two boundary vertices split first), then its reversed copy
    half = len(r.faces) // 2
    assert len(r.faces) >= 2 * n_open
    np.testing.assert_allclose(
        np.sort(r.vertices[r.faces[:half]].sum(axis=1), axis=0),
        np.sort(r.vertices[r.faces[half:]].sum(axis=1), axis=0),
        atol=1e-12,
    )


def test_double_sheet_strip_and_lone_triangle() -> None:
    """Edges joining two boundary vertices are split before doubling, so the copies meet
    only along the boundary; a lone triangle becomes a bipyramid on its plane."""
    xs = np.arange(5.0)
    v = np.array([[x, y, 0.0] for x in xs for y in (0.0, 1.0)])
    strip = np.array([[2 * i, 2 * i + 2, 2 * i + 3] for i in range(4)]
                     + [[2 * i, 2 * i + 3, 2 * i + 1] for i in range(4)])  # fmt: skip
    for verts, faces in ((v, strip), (np.eye(3), np.array([[0, 1, 2]]))):
        dv, df = double_sheet(verts, faces)
        assert is_closed_manifold(df) and euler_characteristic(df) == 2
        nbr = face_neighbours(df)
        own = np.sort(np.concatenate([np.arange(len(df))[:, None], nbr], axis=1), axis=1)
        assert np.all(own[:, 1:] != own[:, :-1])  # three distinct neighbours: a valid base
        # every doubled vertex lies on the sheet (z = 0 plane / the triangle's plane)
        n = np.cross(
            verts[faces[0, 1]] - verts[faces[0, 0]], verts[faces[0, 2]] - verts[faces[0, 0]]
        )
        np.testing.assert_allclose((dv - verts[0]) @ n, 0.0, atol=1e-12)


def test_open_parts_reconstructed_when_asked() -> None:
    v, f = meshgen.icosphere(3)
    cap = v[f].mean(axis=1)[:, 2] > 0.6
    with pytest.raises(NonManifoldError, match="open surface"):
        repair(v, f[~cap], RemeshConfig(allow_reconstruction=False, open_parts="reconstruct"))
    r = repair(v, f[~cap], RemeshConfig(reconstruction_resolution=2000, open_parts="reconstruct"))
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
        _assert_closed(r, parts=None)
        assert r.area_kept > 0.9
    # every part kept and open parts doubled: none of them needs the reconstruction any more
    # (10 of 40 were refused when only the largest component was kept)
    assert refused == 0, f"{refused} of 40 damaged meshes refused"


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
    _assert_closed(r, parts=None)
    return (
        "reconstructed" if r.reconstructed else "+".join(sorted({p.strategy for p in r.kept_parts}))
    )


@pytest.mark.data
@pytest.mark.timeout(120)
def test_test_meshes_subset() -> None:
    root = DATA / "test_meshes"
    if not root.is_dir():
        pytest.skip(f"{root} not present")
    assert _check_test_mesh(root / "cow.obj") == "closed"  # one pinch vertex
    assert _check_test_mesh(root / "woody.obj") == "doubled"  # open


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


DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
#: the real meshes measured lowest (shapedb trees and plants whose leaves are loose quads)
_LOWEST_REAL = ("Tree__D00456", "PlantWildNonTree__m979", "Tree__D00612")


def _welded_share(path: Path) -> float:
    from remesh.cleaning import clean

    v, f = load_path(path)
    return clean(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64), [])[4]


@pytest.mark.data
def test_the_least_surface_like_real_meshes_are_not_soups() -> None:
    from remesh.cleaning import MIN_SURFACE_SHARE

    paths = [DATA / "shapedb" / "meshes" / f"{n}.ply" for n in _LOWEST_REAL]
    if not all(p.is_file() for p in paths):
        pytest.skip(f"needs {DATA / 'shapedb'}")
    assert min(_welded_share(p) for p in paths) > 3 * MIN_SURFACE_SHARE


@pytest.mark.slow
@pytest.mark.data
@pytest.mark.parametrize("folder", ["shapedb", "shapedb_extra", "psb", "human_seg", "test_meshes",
                                    "coseg/chairs", "coseg/vases", "coseg/aliens"])
def test_no_real_mesh_is_taken_for_a_soup(folder) -> None:
    from remesh.cleaning import MIN_SURFACE_SHARE

    root = DATA / folder
    files = sorted(p for p in (root / "meshes").glob("*") if p.is_file()) if (
        root / "meshes").is_dir() else sorted(p for p in root.glob("*.obj"))
    if not files:
        pytest.skip(f"needs {root}")
    low = sorted((_welded_share(p), p.name) for p in files)[:3]
    assert low[0][0] > 3 * MIN_SURFACE_SHARE, low
