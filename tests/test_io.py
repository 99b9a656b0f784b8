"""remesh.io: every format round-trips, face order is kept, polygons fan-triangulated in place,
and untrusted bytes only ever raise MeshError subclasses."""

from __future__ import annotations

import io
import json
import struct
from pathlib import Path

import meshgen  # tests/ is on sys.path (pytest's rootdir-relative import of test files)
import numpy as np
import pytest
import trimesh

from remesh.errors import (
    EmptyMeshError,
    MeshError,
    MeshParseError,
    UnsupportedFormatError,
)
from remesh.io import SUPPORTED_FORMATS, export_bytes, fan_triangulate, load, load_path, save_obj

TEST_MESHES = Path(__file__).resolve().parents[2] / "shared" / "data" / "test_meshes"


def _encode(vertices: np.ndarray, faces: np.ndarray, ft: str) -> bytes:
    mesh = trimesh.Trimesh(vertices, faces, process=False, maintain_order=True)
    if ft == "gltf":
        files = trimesh.exchange.gltf.export_gltf(trimesh.Scene(mesh), embed_buffers=True)
        return files["model.gltf"]
    data = mesh.export(file_type=ft)
    return data.encode() if isinstance(data, str) else data


# ----------------------------------------------------------------------------- golden polygons
# Two triangles, a quad and a pentagon, in that order:
#
#    3 ----- 2          quad (0,1,2,3)      -> (0,1,2), (0,2,3)
#    |       |          pentagon (0,1,2,3,4) -> (0,1,2), (0,2,3), (0,3,4)
#    0 ----- 1   4 (apex, z = 1)
_V = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\n"
_POLY_FACES = [[0, 1, 4], [0, 1, 2, 3], [1, 2, 4], [0, 1, 2, 3, 4], [1, 3, 2, 0]]
_GOLDEN = [
    [0, 1, 4],
    [0, 1, 2],
    [0, 2, 3],
    [1, 2, 4],
    [0, 1, 2],
    [0, 2, 3],
    [0, 3, 4],
    [1, 3, 2],
    [1, 2, 0],
]


def test_fan_triangulate_golden() -> None:
    flat = np.concatenate([np.array(p) for p in _POLY_FACES])
    counts = np.array([len(p) for p in _POLY_FACES])
    assert fan_triangulate(flat, counts).tolist() == _GOLDEN
    # degenerate polygons (< 3 corners) yield nothing, neighbours keep their order
    assert fan_triangulate(np.array([0, 1, 0, 1, 2]), np.array([2, 3])).tolist() == [[0, 1, 2]]


def test_obj_polygons_in_place() -> None:
    text = _V + "".join("f " + " ".join(str(i + 1) for i in p) + "\n" for p in _POLY_FACES)
    v, f = load(text.encode(), "obj")
    assert v.shape == (5, 3) and f.dtype == np.int64
    assert f.tolist() == _GOLDEN


def test_obj_corner_syntax_negative_indices_and_groups() -> None:
    text = (
        "# comment\nmtllib x.mtl\no a\n" + _V + "vt 0 0\nvn 0 0 1\nusemtl m1\n"
        "f 1/1/1 2/1/1 5/1/1\ng b\nusemtl m2\nf -4//1 -3//1 -1//1\nusemtl m1\nf 1/1 2/1 3/1 4/1\n"
    )
    v, f = load(text.encode(), "obj")
    assert f.tolist() == [[0, 1, 4], [1, 2, 4], [0, 1, 2], [0, 2, 3]]


def test_off_and_ply_polygons_in_place() -> None:
    polys = _POLY_FACES
    off = f"OFF\n5 {len(polys)} 0\n" + _V.replace("v ", "")
    off += "".join(f"{len(p)} " + " ".join(map(str, p)) + "\n" for p in polys)
    assert load(off.encode(), "off")[1].tolist() == _GOLDEN
    ply = (
        "ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\n"
        f"property float z\nelement face {len(polys)}\nproperty list uchar int vertex_indices\n"
        "end_header\n"
        + _V.replace("v ", "")
        + "".join(f"{len(p)} " + " ".join(map(str, p)) + "\n" for p in polys)
    )
    assert load(ply.encode(), "ply")[1].tolist() == _GOLDEN
    quads = ply.replace("element face 5", "element face 2").split("end_header\n")[0]
    quads += "end_header\n" + _V.replace("v ", "") + "4 0 1 2 3\n4 1 2 3 4\n"
    assert load(quads.encode(), "ply")[1].tolist() == [[0, 1, 2], [0, 2, 3], [1, 2, 3], [1, 3, 4]]


def test_obj_fast_path_matches_line_parser() -> None:
    v, f = meshgen.torus(10, 5)
    body = "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in v.tolist())
    body += "vt 0.5 0.5\nvn 0 0 1\ns off\n"
    body += "".join(f"f {a + 1}/1/1 {b + 1}/1/1 {c + 1}/1/1\r\n" for a, b, c in f.tolist())
    fast = load(("o torus\n" + body).encode(), "obj")
    slow = load(("l 1 2\n" + body).encode(), "obj")  # a polyline: line-by-line parser
    assert np.array_equal(fast[0], slow[0]) and np.array_equal(fast[1], slow[1])
    assert np.array_equal(fast[0], v) and np.array_equal(fast[1], f)


def test_off_fast_path_matches_line_parser() -> None:
    v, f = meshgen.torus(10, 5)
    text = _encode(v, f, "off").decode()
    fast = load(text.encode(), "off")
    slow = load(("# a comment forces the line-by-line parser\n" + text).encode(), "off")
    assert np.array_equal(fast[0], slow[0]) and np.array_equal(fast[1], slow[1])
    np.testing.assert_allclose(fast[0][fast[1]], v[f], atol=1e-9)


@pytest.mark.parametrize("order", ["<", ">"])
def test_binary_ply_with_varying_polygons(order: str) -> None:
    """trimesh reads only fixed-length binary face lists; ours reads any, in place."""
    verts = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1)]
    endian = "little" if order == "<" else "big"
    head = (
        f"ply\nformat binary_{endian}_endian 1.0\nelement vertex 5\nproperty float x\n"
        "property float y\nproperty float z\nproperty uchar red\n"
        f"element face {len(_POLY_FACES)}\nproperty list uchar int vertex_indices\n"
        "property float quality\nend_header\n"
    ).encode()
    body = b"".join(struct.pack(order + "3fB", *p, 7) for p in verts)
    for p in _POLY_FACES:
        body += struct.pack(f"{order}B{len(p)}if", len(p), *p, 0.5)
    v, f = load(head + body, "ply")
    assert f.tolist() == _GOLDEN
    np.testing.assert_array_equal(v, np.array(verts, dtype=np.float64))
    with pytest.raises(MeshParseError):
        load(head + body[:-7], "ply")


@pytest.mark.parametrize("ft", SUPPORTED_FORMATS)
def test_roundtrip_every_format_keeps_face_order(ft: str) -> None:
    v, f = meshgen.torus(12, 6)
    rng = np.random.default_rng(1)
    f = f[rng.permutation(len(f))]  # an order no loader could produce by accident
    v2, f2 = load(_encode(v, f, ft), ft)
    assert v2.dtype == np.float64 and f2.dtype == np.int64 and f2.shape == f.shape
    # same triangles, same order, same corner order (STL unshares vertices)
    np.testing.assert_allclose(v2[f2], v[f], atol=1e-6)


def test_glb_scene_concatenated_with_transforms() -> None:
    scene = trimesh.Scene()
    va, fa = meshgen.tetrahedron()
    vb, fb = meshgen.cube()
    scene.add_geometry(trimesh.Trimesh(va, fa, process=False), node_name="a", geom_name="a")
    shift = trimesh.transformations.translation_matrix([10.0, 0.0, 0.0])
    scene.add_geometry(
        trimesh.Trimesh(vb, fb, process=False), node_name="b", geom_name="b", transform=shift
    )
    v, f = load(scene.export(file_type="glb"), "glb")
    assert f.shape == (len(fa) + len(fb), 3)
    np.testing.assert_allclose(v[f[: len(fa)]], va[fa], atol=1e-6)
    np.testing.assert_allclose(v[f[len(fa) :]], vb[fb] + [10.0, 0.0, 0.0], atol=1e-6)


def test_gltf_node_order_and_multi_primitive_mesh() -> None:
    """Nodes in file order (not trimesh's graph order); a node whose mesh has two primitives
    contributes them in primitive order."""
    va, fa = meshgen.tetrahedron()
    vb, fb = meshgen.cube()
    scene = trimesh.Scene()
    for name, (v, f) in {"z": (vb + 5, fb), "a": (va, fa), "b": (vb + 9, fb)}.items():
        scene.add_geometry(trimesh.Trimesh(v, f, process=False), node_name=name, geom_name=name)
    doc = json.loads(trimesh.exchange.gltf.export_gltf(scene, embed_buffers=True)["model.gltf"])
    mesh_of = {n["name"]: n["mesh"] for n in doc["nodes"]}
    doc["meshes"][mesh_of["a"]]["primitives"] += doc["meshes"][mesh_of["b"]]["primitives"]
    doc["nodes"] = [n for n in doc["nodes"] if n["name"] != "b"]
    doc["scenes"][0]["nodes"] = list(range(len(doc["nodes"])))
    v, f = load(json.dumps(doc).encode(), "gltf")
    expected = np.concatenate([(vb + 5)[fb], va[fa], (vb + 9)[fb]])
    np.testing.assert_allclose(v[f], expected, atol=1e-6)
    for node in doc["nodes"]:  # unnamed nodes, listed in reverse mesh order
        node.pop("name")
    doc["nodes"] = doc["nodes"][::-1]
    v, f = load(json.dumps(doc).encode(), "gltf")
    expected = np.concatenate([va[fa], (vb + 9)[fb], (vb + 5)[fb]])
    np.testing.assert_allclose(v[f], expected, atol=1e-6)


def test_gltf_external_buffer_is_refused(tmp_path: Path) -> None:
    v, f = meshgen.tetrahedron()
    files = trimesh.exchange.gltf.export_gltf(trimesh.Scene(trimesh.Trimesh(v, f)))
    for name, data in files.items():  # a side-car buffer next to the gltf ...
        (tmp_path / name).write_bytes(data)
    gltf = next(d for n, d in files.items() if n.endswith(".gltf"))
    with pytest.raises(MeshParseError):  # ... is never read, even from the same folder
        load(gltf, "gltf")


def test_typed_errors() -> None:
    with pytest.raises(UnsupportedFormatError):
        load(b"v 0 0 0", "dae")
    with pytest.raises(MeshParseError):
        load(b"", "obj")
    with pytest.raises(EmptyMeshError):
        load(_V.encode(), "obj")  # vertices, no faces
    with pytest.raises(MeshParseError, match="NaN"):
        load(b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "obj")
    with pytest.raises(MeshParseError, match="NaN"):
        load(b"OFF\n3 1 0\ninf 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", "off")
    with pytest.raises(MeshParseError, match="range"):
        load(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "obj")
    with pytest.raises(MeshParseError, match="range"):
        load(b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 -1\n", "off")
    with pytest.raises(MeshParseError):
        load(b"hello world\nthis is not a mesh\n", "obj")
    with pytest.raises(MeshParseError):
        load(b"\x01" * 83, "stl")  # neither ASCII nor a valid binary size


@pytest.mark.parametrize("ft", SUPPORTED_FORMATS)
def test_fuzz_only_mesh_errors(ft: str) -> None:
    """Random bytes, truncations and byte flips of a valid file: a result or a MeshError."""
    v, f = meshgen.icosphere(1)
    good = _encode(v, f, ft)
    rng = np.random.default_rng(abs(hash(ft)) % 2**32)
    cases = [rng.bytes(int(n)) for n in rng.integers(0, 3000, 40)]
    cases += [good[: int(n)] for n in rng.integers(0, len(good), 40)]
    for _ in range(40):
        b = bytearray(good)
        for pos in rng.integers(0, len(b), 4):
            b[int(pos)] = int(rng.integers(0, 256))
        cases.append(bytes(b))
    for data in cases:
        try:
            vv, ff = load(data, ft)
        except MeshError:
            continue
        assert ff.ndim == 2 and ff.shape[1] == 3 and len(ff) > 0
        assert ff.min() >= 0 and ff.max() < len(vv) and np.isfinite(vv).all()


@pytest.mark.parametrize(("ft", "data", "said"), [
    ("obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "numbered 1..3, and a face uses vertex 9"),
    ("off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 8\n",
     "numbered 0..2, and a face uses vertex 8"),
])
def test_a_bad_face_index_is_said_in_the_files_own_numbering(ft: str, data: bytes,
                                                             said: str) -> None:
    """OBJ counts vertices from 1 (``f 1 2 9`` names vertex 9, not 8), OFF from 0."""
    with pytest.raises(MeshParseError, match="face index out of range") as e:
        load(data, ft)
    assert said in str(e.value)


def test_save_obj_exact(tmp_path: Path) -> None:
    v, f = meshgen.duplicated_vertices(1)  # duplicated positions must not be merged
    v = v + np.random.default_rng(0).normal(scale=1e-3, size=v.shape)
    f = f[::-1].copy()
    save_obj(tmp_path / "m.obj", v, f)
    v2, f2 = load_path(tmp_path / "m.obj")
    assert np.array_equal(v2, v) and np.array_equal(f2, f)


@pytest.mark.parametrize("ft", ["ply", "glb"])
def test_export_bytes_face_colours(ft: str) -> None:
    v, f = meshgen.icosphere(1)
    colours = np.random.default_rng(0).integers(0, 256, (len(f), 3)).astype(np.uint8)
    data = export_bytes(v, f, ft, face_colors=colours)
    v2, f2 = load(data, ft)
    np.testing.assert_allclose(v2[f2], v[f], atol=1e-6)
    mesh = trimesh.load(io.BytesIO(data), file_type=ft, force="mesh", process=False)
    if ft == "ply":
        assert np.array_equal(mesh.visual.face_colors[:, :3], colours)
    else:  # unshared vertices: each face's three corners carry exactly its colour
        assert len(mesh.vertices) == 3 * len(f)
        vc = np.asarray(mesh.visual.vertex_colors)[:, :3].reshape(-1, 3, 3)
        assert np.array_equal(vc, np.repeat(colours[:, None, :], 3, axis=1))


@pytest.mark.data
def test_real_obj_files_load() -> None:
    if not TEST_MESHES.is_dir():
        pytest.skip(f"{TEST_MESHES} not present")
    for p in sorted(TEST_MESHES.glob("*.obj")):
        v, f = load_path(p)
        tm = trimesh.load(p, process=False, force="mesh")
        assert len(f) == len(tm.faces), p.name  # same triangle count as trimesh
