"""Multi-part meshes through the whole remesher: every part kept, each remeshed on its own,
uploaded faces mapped onto their own part, the joined map equal to the parts' own maps, and
the shipped networks running on a disconnected base."""

from __future__ import annotations

import json
from pathlib import Path

import meshgen  # tests/ is on sys.path (pytest's rootdir-relative import of test files)
import numpy as np
import pytest

from remesh.config import RemeshConfig
from remesh.features import hierarchy_features
from remesh.maps import decimate
from remesh.parts import minimum_faces, part_budget, select_components, union
from remesh.pipeline import remesh_mesh
from remesh.topology import face_components, is_closed_manifold

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"


def _body_and_wheel(gap: float = -0.05) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A unit sphere (the body) and a small torus (the wheel) whose inner rim is ``gap`` from
    the body (negative: the wheel sinks into the body, as real parts interpenetrate). Returns
    ``(v, f, is_wheel [F])``."""
    bv, bf = meshgen.icosphere(3)
    tv, tf = meshgen.torus(32, 12, major=0.3, minor=0.1)
    tv = tv[:, [2, 0, 1]] + np.array([1.0 + gap + 0.1, 0.0, 0.0])  # wheel axis along y
    v = np.concatenate([bv, tv])
    f = np.concatenate([bf, tf + len(bv)])
    return v, f, np.r_[np.zeros(len(bf), bool), np.ones(len(tf), bool)]


def test_select_components_keeps_every_percent_part() -> None:
    area = np.array([50.0, 30.0, 1.5, 0.5, 0.5, 0.01])  # shares 0.6, 0.36, 0.018, 0.006, ...
    keep, drop = select_components(area, limit=2)  # a limit never drops a >= 1% part
    assert sorted(keep.tolist()) == [0, 1, 2] and sorted(drop.tolist()) == [3, 4, 5]
    keep, drop = select_components(area, limit=10)  # room: small parts too, but no sliver
    assert sorted(keep.tolist()) == [0, 1, 2, 3, 4] and drop.tolist() == [5]


def test_part_budget_shares_by_area_with_a_floor() -> None:
    t = part_budget(np.array([0.7, 0.2, 0.1]), np.array([0, 0, 0]), 96)
    assert t.tolist() == [68, 20, 10] and np.all(t % 2 == 0)
    t = part_budget(np.array([0.98, 0.01, 0.01]), np.array([0, 3, 0]), 96)
    assert t[1] >= minimum_faces(3) and t[2] == 4
    assert part_budget(np.array([1.0]), np.array([2]), 96).tolist() == [96]
    assert [minimum_faces(g) for g in (0, 1, 2)] == [4, 14, 22]  # Heawood: 4, 7, 9 vertices


def test_union_locates_like_each_part() -> None:
    """A point of part k walks back over part k's collapses only: the joined map gives the same
    fine face (shifted by the part's offset) and the same barycentric coordinates."""
    sv, sf = meshgen.icosphere(3)
    tv, tf = meshgen.torus(32, 16)
    p0 = decimate(sv, sf, 40, seed=1)
    p1 = decimate(tv + 5.0, tf, 60, seed=2)
    joined, base_part = union([p0, p1])
    assert joined.n_base_faces == p0.n_base_faces + p1.n_base_faces
    assert base_part.tolist() == [0] * p0.n_base_faces + [1] * p1.n_base_faces
    assert is_closed_manifold(joined.base_faces)
    rng = np.random.default_rng(0)
    for k, p in enumerate((p0, p1)):
        n = 500
        bf = rng.integers(0, p.n_base_faces, n)
        bary = rng.dirichlet(np.ones(3), n)
        f_own, b_own = p.locate(bf, bary)
        f_j, b_j = joined.locate(bf + (0 if k == 0 else p0.n_base_faces), bary)
        np.testing.assert_array_equal(f_j, f_own + (0 if k == 0 else len(p0.faces)))
        np.testing.assert_allclose(b_j, b_own, atol=1e-12)
        np.testing.assert_allclose(
            joined.points(bf + (0 if k == 0 else p0.n_base_faces), bary), p.points(bf, bary)
        )


def test_two_parts_remeshed_and_faces_map_to_their_own_part() -> None:
    v, f, wheel = _body_and_wheel()
    r = remesh_mesh(v, f, RemeshConfig(base_faces=96, depth=3))
    h = r.hierarchy
    h.validate()
    rep = r.report
    assert rep.n_parts == 2 and rep.area_kept == pytest.approx(1.0)
    rows = rep.parts
    assert [p["strategy"] for p in rows] == ["closed", "closed"] and all(p["kept"] for p in rows)
    assert rows[0]["base_faces"] + rows[1]["base_faces"] == h.base_faces
    assert rows[1]["genus"] == 1 and rows[1]["base_faces"] >= minimum_faces(1)
    comp = face_components(h.faces[-1])
    assert len(np.unique(comp)) == 2  # the remesh is two closed surfaces, as the input
    # every wheel face lands on the remeshed wheel, every body face on the remeshed body
    mapped = comp[h.input_to_remeshed]
    assert len(np.unique(mapped[wheel])) == 1 and len(np.unique(mapped[~wheel])) == 1
    assert mapped[wheel][0] != mapped[~wheel][0]
    # while the plain closest face would send some wheel faces onto the body (the test bites)
    from remesh.hierarchy import map_faces_to_surface

    naive = comp[map_faces_to_surface(v, f, h.vertices, h.faces[-1])]
    assert np.any(naive[wheel] != mapped[wheel][0])


def test_single_part_path_unchanged_by_seed_stride() -> None:
    """One part: the pipeline decimates it with the seed itself and the whole budget, so a
    one-part upload remeshes exactly as a direct decimation of its simplified mesh."""
    v, f = meshgen.torus(48, 24)
    cfg = RemeshConfig(base_faces=96, depth=2, seed=3)
    r = remesh_mesh(v, f, cfg)
    p = decimate(v, f, 96, seed=3, max_faces=int(96 * cfg.max_base_growth))
    assert r.hierarchy.base_faces == p.n_base_faces
    np.testing.assert_array_equal(r.hierarchy.faces[0], p.base_faces)


def test_open_sheet_doubled_lies_on_the_input() -> None:
    """A hemisphere (one large opening) is doubled, not reconstructed: every remeshed vertex
    lies on the input surface."""
    v, f = meshgen.icosphere(3)
    keep = v[f].mean(axis=1)[:, 2] > 0.0
    r = remesh_mesh(v, f[keep], RemeshConfig(base_faces=64, depth=2, allow_reconstruction=False))
    r.hierarchy.validate()
    assert r.report.parts[0]["strategy"] == "doubled" and not r.report.reconstructed
    hv = r.hierarchy.vertices
    assert np.all(np.abs(np.linalg.norm(hv, axis=1) - 1.0) < 0.02)  # on the sphere's chords
    assert hv[:, 2].min() > -1e-9  # and never below the hemisphere's rim


def test_small_parts_dropped_when_the_budget_is_spent_are_reported() -> None:
    sizes = tuple([1.0] + [0.07] * 40)  # 40 small spheres, each 0.5% of the big one's area
    v, f = meshgen.components(sizes)
    cfg = RemeshConfig(base_faces=48, depth=1, part_budget_growth=1.5)  # room for a few only
    r = remesh_mesh(v, f, cfg)
    rep = r.report
    dropped = [p for p in rep.parts if not p["kept"]]
    assert dropped and all(p["area_fraction"] < 0.01 and p["reason"] for p in dropped)
    assert rep.area_kept == pytest.approx(1.0 - sum(p["area_fraction"] for p in dropped))
    assert any("dropped" in s for s in rep.steps)
    r.hierarchy.validate()
    assert rep.n_parts == len(np.unique(face_components(r.hierarchy.faces[0])))


def _shipped_session(name: str):
    import onnxruntime as ort

    path = ROOT / "models" / name / "model.onnx"
    if not path.is_file():
        pytest.skip(f"{path} not present")
    manifest = json.loads((path.parent / "manifest.json").read_text())
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]), manifest


@pytest.mark.parametrize("name", ["psb-classifier", "human-seg"])
def test_shipped_networks_run_on_a_disconnected_base(name: str) -> None:
    """Convolution, pooling and upsampling are defined face by face: a two-part base runs
    through the exported networks (onnxruntime, the serving path) with finite outputs of the
    declared shape."""
    from remesh.batching import model_inputs

    session, manifest = _shipped_session(name)
    depth = int(manifest["depth"])
    v, f, _ = _body_and_wheel(gap=0.5)  # apart
    h = remesh_mesh(v, f, RemeshConfig(base_faces=96, depth=depth)).hierarchy
    names = [i.name for i in session.get_inputs()]
    out = session.run(None, model_inputs([h], [hierarchy_features(h)], names))[0]
    assert np.all(np.isfinite(out)) and out.shape[0] == 1
    if manifest["task"] == "segment":  # per-face logits over every finest face of both parts
        assert h.faces[-1].shape[0] in out.shape


def test_features_normalise_the_whole_shape() -> None:
    """The unit-cube normalisation spans every part: the face centres of the two parts
    together fill the cube along the longest side, each part only its own share of it."""
    v, f, wheel = _body_and_wheel(gap=0.5)
    h = remesh_mesh(v, f, RemeshConfig(base_faces=96, depth=2)).hierarchy
    centre_x = hierarchy_features(h)[7]  # face centre x (features 7..9)
    assert centre_x.min() == pytest.approx(-0.5, abs=0.02)
    assert centre_x.max() == pytest.approx(0.5, abs=0.02)
    comp = face_components(h.faces[-1])
    per_part = sorted(float(np.ptp(centre_x[comp == c])) for c in np.unique(comp))
    assert len(per_part) == 2 and per_part[1] < 0.8  # neither part alone fills the cube
