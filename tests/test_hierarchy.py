"""MeshHierarchy: build, validate (each broken invariant), npz round trip, closest-face map."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from meshes import subdivide_levels, subdivided_icosahedron, subdivided_octahedron, torus

from remesh.errors import MeshError, RemeshFailedError
from remesh.hierarchy import (
    HIERARCHY_VERSION,
    MeshHierarchy,
    build_hierarchy,
    closest_faces,
    map_faces_to_surface,
    propagation_inputs,
)
from remesh.rings import zigzag_dilated


@pytest.fixture(scope="module")
def ico3() -> MeshHierarchy:
    v, lv = subdivided_icosahedron(3)
    return build_hierarchy(v, lv)


def test_build_shapes_and_validate(ico3: MeshHierarchy) -> None:
    h = ico3
    assert h.depth == 3 and h.base_faces == 20
    for d in range(4):
        n_f = 20 * 4**d
        assert h.faces[d].shape == (n_f, 3) and h.neighbours[d].shape == (n_f, 3)
        assert h.rings[d].shape == (n_f, 9) and h.rings[d].dtype == np.int64
        assert h.dilated(d, 2).shape == (n_f, 3)
    assert h.input_to_remeshed is None
    h.validate()


def test_dilated_is_the_pure_function(ico3: MeshHierarchy) -> None:
    for r in (1, 3, 6):
        got = ico3.dilated(2, r)
        assert np.array_equal(got, zigzag_dilated(ico3.faces[2], ico3.neighbours[2], r))
        assert np.array_equal(got, ico3.dilated(2, r))


def test_torus_hierarchy_validates() -> None:
    v, f = torus(6, 4)
    vv, lv = subdivide_levels(v, f, 2)
    h = build_hierarchy(vv, lv)
    h.validate()
    assert h.base_faces == 48


def test_save_load_round_trip(tmp_path: Path, ico3: MeshHierarchy) -> None:
    v, lv = subdivided_icosahedron(2)
    vi, li = subdivided_octahedron(2)
    h = build_hierarchy(v, lv, vi, li[-1])
    assert h.input_to_remeshed is not None and h.input_to_remeshed.shape == (len(li[-1]),)
    for hh in (h, ico3):
        path = tmp_path / "h.npz"
        hh.save(path)
        g = MeshHierarchy.load(path)
        assert g.depth == hh.depth
        assert np.array_equal(g.vertices, hh.vertices) and g.vertices.dtype == np.float64
        for d in range(hh.depth + 1):
            for a, b in ((g.faces, hh.faces), (g.neighbours, hh.neighbours), (g.rings, hh.rings)):
                assert np.array_equal(a[d], b[d]) and a[d].dtype == np.int64
        if hh.input_to_remeshed is None:
            assert g.input_to_remeshed is None
        else:
            assert np.array_equal(g.input_to_remeshed, hh.input_to_remeshed)
        assert g.input_vertices is None and g.input_faces is None  # not stored
        g.validate()
    with np.load(path) as z:
        assert int(z["version"]) == HIERARCHY_VERSION


def test_load_rejects_other_version_and_garbage(tmp_path: Path, ico3: MeshHierarchy) -> None:
    path = tmp_path / "h.npz"
    ico3.save(path)
    with np.load(path) as z:
        arrays = dict(z)
    arrays["version"] = np.array(HIERARCHY_VERSION + 1)
    np.savez(tmp_path / "v.npz", **arrays)
    with pytest.raises(RemeshFailedError, match="version"):
        MeshHierarchy.load(tmp_path / "v.npz")
    del arrays["rings_1"]
    arrays["version"] = np.array(HIERARCHY_VERSION)
    np.savez(tmp_path / "k.npz", **arrays)
    with pytest.raises(RemeshFailedError):
        MeshHierarchy.load(tmp_path / "k.npz")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(RemeshFailedError):
        MeshHierarchy.load(tmp_path / "bad.npz")


# ---------------------------------------------------------------- validate catches each break


def _swap(a: np.ndarray, i: int, j: int) -> np.ndarray:
    a = a.copy()
    a[[i, j]] = a[[j, i]]
    return a


def _broken(h: MeshHierarchy) -> dict[str, MeshHierarchy]:
    f1 = h.faces[1]
    nb = list(h.neighbours)
    nb[2] = nb[2].copy()
    nb[2][5] = nb[2][5, [1, 0, 2]]
    rg = list(h.rings)
    rg[1] = rg[1].copy()
    rg[1][3, 4] = rg[1][3, 5]
    neg = list(h.rings)
    neg[0] = neg[0].copy()
    neg[0][0, 0] = -1
    # children 0 and 1 swapped: still a valid mesh, no longer block order
    n0 = h.base_faces
    blocks = f1.reshape(4, n0, 3)[[1, 0, 2, 3]].reshape(-1, 3)
    swapped = build_hierarchy(h.vertices, [h.faces[0], blocks, *h.faces[2:]])
    # a face rotated (v1, v2, v0): same triangle, corner order broken
    rot = f1.copy()
    rot[0] = rot[0, [1, 2, 0]]
    rotated = build_hierarchy(h.vertices, [h.faces[0], rot, *h.faces[2:]])
    return {
        "neighbours": replace(h, neighbours=tuple(nb)),
        "rings": replace(h, rings=tuple(rg)),
        "range": replace(h, rings=tuple(neg)),
        "levels": replace(h, rings=h.rings[:-1]),
        "dtype": replace(h, faces=(h.faces[0].astype(np.int32), *h.faces[1:])),
        "count": replace(h, faces=(h.faces[0][:-1], *h.faces[1:])),
        "block order": swapped,
        "corner": rotated,
        "map": replace(h, input_to_remeshed=np.array([0, 20 * 4**3], dtype=np.int64)),
        "vertices": replace(h, vertices=np.full_like(h.vertices, np.nan)),
        "swapped rows": replace(h, neighbours=(_swap(h.neighbours[0], 0, 1), *h.neighbours[1:])),
    }


_EXPECT = {
    "neighbours": "neighbours do not match",
    "rings": "rings do not match",
    "range": "outside",
    "levels": "levels",
    "dtype": "int64",
    "count": r"\[19, 3\]",
    "block order": "child 0",
    "corner": "corner 0",
    "map": "input_to_remeshed",
    "vertices": "finite",
    "swapped rows": "distinct neighbours",
}


@pytest.mark.parametrize("what", list(_EXPECT))
def test_validate_catches(what: str, ico3: MeshHierarchy) -> None:
    bad = _broken(ico3)[what]
    with pytest.raises(RemeshFailedError, match=_EXPECT[what]):
        bad.validate()


def test_validate_catches_non_manifold_level() -> None:
    v, lv = subdivided_icosahedron(1)
    f0 = lv[0].copy()
    f0[1] = f0[0]  # duplicated face: not a manifold
    h = build_hierarchy(v, lv)
    with pytest.raises(RemeshFailedError):
        replace(h, faces=(f0, h.faces[1])).validate()


def test_build_rejects_bad_levels() -> None:
    v, lv = subdivided_icosahedron(2)
    with pytest.raises(RemeshFailedError, match="level 2"):
        build_hierarchy(v, [lv[0], lv[1], lv[2][:-4]])
    with pytest.raises(RemeshFailedError, match="vertex ids"):
        build_hierarchy(v[:50], lv)
    flipped = lv[1].copy()
    flipped[0] = flipped[0, ::-1]
    with pytest.raises(RemeshFailedError, match="level 1") as err:
        build_hierarchy(v, [lv[0], flipped])
    assert isinstance(err.value, MeshError)


# ---------------------------------------------------------------- closest faces


def _slow_distances(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Distance from every point to every triangle ``[N, F]`` the obvious way: the projection
    onto the plane if its barycentric coordinates are all >= 0, else the best of the 3 edges."""
    out = np.empty((len(p), len(tri)))
    for j, (a, b, c) in enumerate(tri):
        n = np.cross(b - a, c - a)
        nn = float(n @ n)
        best = np.full(len(p), np.inf)
        if nn > 1e-300:
            q = p - ((p - a) @ n / nn)[:, None] * n
            bary = np.stack(
                [
                    np.cross(c - b, q - b) @ n,
                    np.cross(a - c, q - c) @ n,
                    np.cross(b - a, q - a) @ n,
                ],
                axis=1,
            )
            inside = (bary >= 0).all(axis=1)
            best[inside] = np.linalg.norm(p[inside] - q[inside], axis=1)
        for s, e in ((a, b), (b, c), (c, a)):
            d = e - s
            t = np.clip((p - s) @ d / max(float(d @ d), 1e-300), 0.0, 1.0)
            best = np.minimum(best, np.linalg.norm(p - (s + t[:, None] * d), axis=1))
        out[:, j] = best
    return out


def _check_against_slow(p: np.ndarray, v: np.ndarray, f: np.ndarray) -> None:
    face, dist = closest_faces(p, v, f)
    ref = _slow_distances(p, v[f])
    best = ref.min(axis=1)
    assert np.allclose(dist, best, rtol=0, atol=1e-12)
    assert np.allclose(ref[np.arange(len(p)), face], best, rtol=0, atol=1e-12)
    second = np.sort(ref, axis=1)[:, 1]
    clear = second - best > 1e-9
    assert np.array_equal(face[clear], ref.argmin(axis=1)[clear])


def test_closest_faces_matches_brute_force_on_sphere() -> None:
    v, lv = subdivided_icosahedron(3)
    rng = np.random.default_rng(0)
    p = rng.normal(size=(300, 3))
    p *= (rng.uniform(0.7, 1.3, size=300) / np.linalg.norm(p, axis=1))[:, None]
    _check_against_slow(p, v, lv[3])


def test_closest_faces_exact_with_slivers_and_degenerate_triangles() -> None:
    """Long thin triangles of a random soup (far-reaching boxes, nearest centre far from the
    closest face) and zero-area triangles: still exact, finite distances; points far outside the
    grid too."""
    rng = np.random.default_rng(1)
    n_t = 400
    a = rng.uniform(-1, 1, size=(n_t, 3))
    b = a + rng.normal(size=(n_t, 3)) * 0.8
    c = a + 0.01 * rng.normal(size=(n_t, 3))
    c[:20] = a[:20]  # segments
    b[20:30] = a[20:30]
    c[20:30] = a[20:30]  # points
    v = np.concatenate([a, b, c])
    f = np.stack([np.arange(n_t), n_t + np.arange(n_t), 2 * n_t + np.arange(n_t)], axis=1)
    p = np.concatenate([rng.uniform(-1.2, 1.2, size=(250, 3)), [[30.0, -40.0, 5.0]]])
    _check_against_slow(p, v, f)


def test_map_faces_to_surface_and_identity() -> None:
    v, lv = subdivided_icosahedron(2)
    f = lv[2]
    assert np.array_equal(map_faces_to_surface(v, f, v, f), np.arange(len(f)))
    vi, li = subdivided_octahedron(2)
    vi = vi * 1.05
    got = map_faces_to_surface(vi, li[2], v, f)
    ref = _slow_distances(vi[li[2]].mean(axis=1), v[f])
    assert np.allclose(ref[np.arange(len(got)), got], ref.min(axis=1), atol=1e-12)


def test_propagation_inputs() -> None:
    v, lv = subdivided_icosahedron(2)
    h = build_hierarchy(v, lv)
    f = lv[2]
    idx, w = propagation_inputs(h, v, f)  # input = the remeshed surface itself
    assert idx.shape == (len(f), 4) and idx.dtype == np.int64
    assert w.shape == (len(f), 4) and w.dtype == np.float32
    assert np.array_equal(idx[:, 0], np.arange(len(f)))
    assert np.array_equal(idx[:, 1:], h.neighbours[2])
    assert np.all(np.isfinite(w)) and np.allclose(w.sum(axis=1), 1)
    assert np.all(w[:, 0] > 0.999)  # zero distance to its own centre: guarded, takes the weight
    vi, li = subdivided_octahedron(1)
    idx, w = propagation_inputs(h, vi * 1.1, li[1])
    c_in = (vi * 1.1)[li[1]].mean(axis=1)
    centre = v[f].mean(axis=1)
    lam = 1 / ((centre[idx] - c_in[:, None]) ** 2).sum(axis=2)
    assert np.allclose(w, lam / lam.sum(axis=1, keepdims=True), rtol=1e-5)
    assert np.array_equal(idx[:, 0], map_faces_to_surface(vi * 1.1, li[1], v, f))
    idx2, _ = propagation_inputs(h, vi * 1.1, li[1], face_map=idx[:, 0])
    assert np.array_equal(idx2, idx)


def test_closest_faces_near_surface_many_points() -> None:
    """Points within a few face sizes of a sphere (the usual case: the remesh lies on the input
    surface), including exact vertices, where all incident faces tie at 0: smallest id wins."""
    v, lv = subdivided_icosahedron(3)
    f = lv[3]
    rng = np.random.default_rng(3)
    p = rng.normal(size=(1500, 3))
    p *= (rng.uniform(0.97, 1.03, size=len(p)) / np.linalg.norm(p, axis=1))[:, None]
    p = np.concatenate([p, v[:12]])
    _check_against_slow(p, v, f)
    face, dist = closest_faces(v[:12], v, f)
    assert np.allclose(dist, 0, atol=1e-15)
    first_incident = [int(np.flatnonzero((f == i).any(axis=1)).min()) for i in range(12)]
    assert face.tolist() == first_incident


def test_fixture_subdivision_matches_remesh_subdivide() -> None:
    """The fixtures' vectorised split and remesh.subdivide both equal the face-by-face
    reference written from the definition (ids and edges), so the fixtures' hierarchies have
    the layout the remesher makes."""
    from meshes import split_by_definition, subdivide_block

    from remesh.subdivide import subdivide

    _, lv = subdivided_icosahedron(2)
    for d in range(2):
        n_v = int(lv[d].max()) + 1
        want_fine, want_edges = split_by_definition(lv[d], n_v)
        for fine, edges in (subdivide(lv[d], n_v), subdivide_block(lv[d], n_v)):
            assert np.array_equal(fine, want_fine) and np.array_equal(edges, want_edges)


# ---------------------------------------------------------------- real meshes (../shared/data)

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.mark.data
@pytest.mark.parametrize("which", ["human_seg", "psb"])
def test_real_remesh_hierarchy_validates_and_maps_exactly(which: str) -> None:
    """A real remesh (pipeline output) passes validate(), and its input_to_remeshed is the exact
    closest face: checked against the slow reference on a sample of input faces."""
    if not DATA.is_dir():
        pytest.skip(f"no data folder at {DATA}")
    from remesh.config import RemeshConfig
    from remesh.io import load
    from remesh.pipeline import remesh_mesh

    if which == "human_seg":
        path = sorted((DATA / "human_seg" / "meshes").glob("*.obj"))[0]
        cfg = RemeshConfig(base_faces=256, depth=3)
    else:
        path = min((DATA / "psb" / "meshes").glob("*.off"), key=lambda p: p.stat().st_size)
        cfg = RemeshConfig(base_faces=96, depth=3)
    v, f = load(path.read_bytes(), path.suffix[1:])
    h = remesh_mesh(v, f, cfg).hierarchy
    h.validate()
    assert h.input_to_remeshed is not None and len(h.input_to_remeshed) == len(f)
    sample = np.random.default_rng(0).choice(len(f), size=min(len(f), 150), replace=False)
    top = h.faces[-1]
    ref = _slow_distances(v[f[sample]].mean(axis=1), h.vertices[top])
    got = ref[np.arange(len(sample)), h.input_to_remeshed[sample]]
    assert np.allclose(got, ref.min(axis=1), rtol=0, atol=1e-12)


def test_closest_faces_odd_points_do_not_hang() -> None:
    """NaN points get face 0 at inf; points far outside the grid are still exact."""
    v, lv = subdivided_icosahedron(2)
    f = lv[2]
    p = np.array([[np.nan, 0, 0], [0, np.inf, 0], [1e12, -3e12, 2e11], [0, 0, 1e300], [5, 5, 5]])
    face, dist = closest_faces(p, v, f)
    assert face[:2].tolist() == [0, 0] and np.all(np.isinf(dist[:2]))
    assert 0 <= face[3] < len(f)
    ref = _slow_distances(p[[2, 4]], v[f])
    assert np.allclose(dist[[2, 4]], ref.min(axis=1), rtol=1e-12)


@pytest.mark.data
@pytest.mark.slow
def test_all_human_seg_hierarchies_validate() -> None:
    """Dataset-wide (``pytest -m slow``): every human_seg remesh (base 256, depth 3) validates,
    maps every input face, and has finite features."""
    if not DATA.is_dir():
        pytest.skip(f"no data folder at {DATA}")
    from remesh.config import RemeshConfig
    from remesh.features import hierarchy_features
    from remesh.io import load
    from remesh.pipeline import remesh_mesh

    paths = sorted((DATA / "human_seg" / "meshes").glob("*.obj"))
    failures = []
    for path in paths:
        v, f = load(path.read_bytes(), "obj")
        try:
            h = remesh_mesh(v, f, RemeshConfig(base_faces=256, depth=3)).hierarchy
            h.validate()
        except RemeshFailedError as e:
            failures.append(f"{path.name}: {e}")
            continue
        assert h.input_to_remeshed is not None and len(h.input_to_remeshed) == len(f)
        assert np.all(np.isfinite(hierarchy_features(h))), path.name
    assert not failures, failures
