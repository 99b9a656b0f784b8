"""remesh.simplify: QEM output is verified, broken topology falls back to edge collapse, and
every result is a closed manifold of the input's Euler characteristic."""

from __future__ import annotations

from pathlib import Path

import meshgen  # tests/ is on sys.path (pytest's rootdir-relative import of test files)
import numpy as np
import pytest

from remesh import simplify as simplify_mod
from remesh.io import load_path
from remesh.quality import face_normals
from remesh.repair import repair
from remesh.simplify import SimplifyResult, fold_count, simplify, verify_simplified
from remesh.topology import euler_characteristic, is_closed_manifold

PSB = Path(__file__).resolve().parents[2] / "shared" / "data" / "psb" / "meshes"


def _assert_valid(r: SimplifyResult, euler: int) -> None:
    assert r.vertices.dtype == np.float64 and r.faces.dtype == np.int64
    assert verify_simplified(r.vertices, r.faces, euler, 1.0) is None
    assert np.array_equal(np.unique(r.faces), np.arange(len(r.vertices)))


def test_small_enough_is_unchanged() -> None:
    v, f = meshgen.icosphere(2)
    r = simplify(v, f, target_faces=320)
    assert r.method == "none" and r.vertices is v and r.faces is f


@pytest.mark.parametrize(("name", "target"), [("icosphere", 1000), ("torus", 300)])
def test_qem_result_verified(name: str, target: int) -> None:
    v, f = meshgen.icosphere(4) if name == "icosphere" else meshgen.torus(48, 24)
    r = simplify(v, f, target_faces=target)
    assert r.method in ("qem", "collapse")
    _assert_valid(r, euler_characteristic(f))
    assert abs(len(r.faces) - target) <= 0.1 * target


def test_verify_detects_each_defect() -> None:
    v, f = meshgen.icosphere(2)
    chi = euler_characteristic(f)
    assert verify_simplified(v, f, chi, 1.0) is None
    assert verify_simplified(v, f, chi, -1.0).startswith("orientation flipped")
    assert verify_simplified(v, f, chi + 2, 1.0).startswith("Euler characteristic changed")
    g = f.copy()
    g[0] = g[0, ::-1]
    assert verify_simplified(v, g, chi, 1.0).startswith("not a closed")
    assert verify_simplified(v, f[1:], chi, 1.0).startswith("not a closed")
    g = f.copy()
    g[0, 1] = g[0, 0]
    assert verify_simplified(v, g, chi, 1.0) == "a face repeats a vertex"
    w = v.copy()
    a, b, c = f[0]
    w[c] = 0.5 * (w[a] + w[b])  # face 0 flattened to a segment
    assert verify_simplified(w, f, chi, 1.0).endswith("zero-area faces")
    # QEM's typical failure: a pinch (two vertices welded) changes the Euler characteristic
    north, south = int(np.argmax(v[:, 2])), int(np.argmin(v[:, 2]))
    assert verify_simplified(v, np.where(f == south, north, f), chi, 1.0) is not None


@pytest.mark.parametrize("failure", ["broken", "raises"])
def test_fallback_to_collapse(monkeypatch: pytest.MonkeyPatch, failure: str) -> None:
    v, f = meshgen.torus(40, 20)  # 1600 faces, genus 1

    def broken_qem(vv: np.ndarray, ff: np.ndarray, target: int):
        if failure == "raises":
            raise RuntimeError("boom")
        g = ff[: target + 2].copy()  # open: not a closed manifold
        return vv, g

    monkeypatch.setattr(simplify_mod, "_qem", broken_qem)
    r = simplify(v, f, target_faces=400, seed=1)
    assert r.method == "collapse"
    _assert_valid(r, 0)
    assert len(r.faces) <= 2.5 * 400


def test_fallback_seed_changes_result(monkeypatch: pytest.MonkeyPatch) -> None:
    v, f = meshgen.icosphere(3)
    monkeypatch.setattr(simplify_mod, "_qem", lambda vv, ff, t: (vv, ff[:10]))
    a = simplify(v, f, 200, seed=0)
    b = simplify(v, f, 200, seed=1)
    c = simplify(v, f, 200, seed=0)
    assert np.array_equal(a.vertices, c.vertices) and np.array_equal(a.faces, c.faces)
    assert not (a.vertices.shape == b.vertices.shape and np.allclose(a.vertices, b.vertices))


def _grid(n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """An ``n x n`` grid of unit squares in the plane z = 0, two faces each, normals +z."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    v = np.stack([i.ravel(), j.ravel(), np.zeros(i.size)], axis=1).astype(np.float64)
    idx = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None]).ravel()
    a, b, c, d = idx, idx + n + 1, idx + n + 2, idx + 1
    return v, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int64)


def test_fold_count_counts_faces_turned_over_in_the_plane() -> None:
    v, f = _grid()
    assert fold_count(v, f, v, f) == 0
    w = v.copy()
    centre = 4 * 9 + 4  # the grid vertex (4, 4)
    w[centre, :2] += (2.5, 0.3)  # pushed across its neighbours: the faces it drags turn over
    turned = int(np.count_nonzero(face_normals(w, f)[:, 2] < 0))
    assert turned > 0
    assert fold_count(w, f, v, f) == turned


def _folded_sphere() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(v, f, w)``: an icosphere and a copy whose vertex 0 slid along the surface past its
    neighbours, so a few faces face inward: a closed manifold that passes every check of
    :func:`verify_simplified`, folded against the sphere."""
    v, f = meshgen.icosphere(3)
    ring = np.unique(f[np.any(f == 0, axis=1)])
    step = v[ring[ring != 0][0]] - v[0]
    w = v.copy()
    w[0] = v[0] + 1.8 * step
    w[0] *= np.linalg.norm(v[0]) / np.linalg.norm(w[0])
    return v, f, w


def test_check_folds_refuses_a_folded_qem_result(monkeypatch: pytest.MonkeyPatch) -> None:
    v, f, w = _folded_sphere()
    chi = euler_characteristic(f)
    assert verify_simplified(w, f, chi, 1.0) is None
    assert fold_count(w, f, v, f) > 0
    monkeypatch.setattr(simplify_mod, "_qem", lambda vv, ff, t: (w, f))
    assert simplify(v, f, target_faces=1000).method == "qem"  # without the check it passes
    r = simplify(v, f, target_faces=1000, check_folds=True)
    assert r.method == "collapse"
    _assert_valid(r, chi)
    assert fold_count(r.vertices, r.faces, v, f) == 0


def _psb(ids: list[str] | None) -> list[Path]:
    if not PSB.is_dir():
        pytest.skip(f"{PSB} not present")
    return [PSB / f"{i}.off" for i in ids] if ids else sorted(PSB.glob("*.off"))


def _run_psb(paths: list[Path]) -> dict[str, int]:
    methods: dict[str, int] = {}
    for p in paths:
        v, f = load_path(p)
        rep = repair(v, f)
        r = simplify(rep.vertices, rep.faces, 4000)
        methods[r.method] = methods.get(r.method, 0) + 1
        _assert_valid(r, euler_characteristic(rep.faces))
        assert is_closed_manifold(r.faces)
    return methods


@pytest.mark.data
def test_psb_subset_qem_breaks_and_fallback_holds() -> None:
    # 100.off: QEM pinches a vertex (Euler 2 -> 3); 114.off (genus 1): 19 non-manifold edges
    methods = _run_psb(_psb(["100", "114", "102"]))
    assert methods.get("collapse", 0) >= 2


@pytest.mark.data
@pytest.mark.slow
def test_psb_all_simplify_to_valid() -> None:
    methods = _run_psb(_psb(None))
    print("psb simplify methods:", methods)


def test_check_folds_keeps_the_verified_mesh_where_the_collapse_folds(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """psb 114: the fallback's collapse folded against the input where QEM was refused; with
    ``fold_free`` the last verified (fold-free) mesh is kept instead, if it is at most
    ``FOLD_FREE_SLACK`` times the target; otherwise, and without it, the collapse."""
    v, f = meshgen.torus(40, 20)  # 1600 faces
    monkeypatch.setattr(simplify_mod, "_qem", lambda vv, ff, t: (vv, ff[: t + 2].copy()))
    monkeypatch.setattr(simplify_mod, "fold_count", lambda *a: 1)  # every collapse folds
    assert simplify_mod.FOLD_FREE_SLACK * 400 >= len(f)
    kept = simplify(v, f, target_faces=400, check_folds=True, fold_free=True)
    assert kept.method == "none" and kept.faces is f  # no QEM stage verified: the input
    assert simplify(v, f, target_faces=400).method == "collapse"
    assert simplify(v, f, target_faces=400, check_folds=True).method == "collapse"  # as before
    small = simplify(v, f, target_faces=300 // simplify_mod.FOLD_FREE_SLACK, check_folds=True,
                     fold_free=True)
    assert small.method == "collapse" and len(small.faces) < len(f)


def test_check_folds_keeps_a_verified_qem_stage(monkeypatch: pytest.MonkeyPatch) -> None:
    """A QEM stage of the staged fallback that passed its checks is what is kept."""
    v, f = meshgen.icosphere(4)  # 5120 faces
    real = simplify_mod._qem
    target = 600
    monkeypatch.setattr(simplify_mod, "_qem", lambda vv, ff, t: (
        real(vv, ff, t) if t > target else (vv, ff[: t + 2].copy())))  # fmt: skip
    folds = simplify_mod.fold_count
    monkeypatch.setattr(simplify_mod, "fold_count",
                        lambda vv, ff, *ref: 1 if len(ff) <= target else folds(vv, ff, *ref))
    r = simplify(v, f, target_faces=target, check_folds=True, fold_free=True)
    assert r.method == "qem-staged" and 2 * target <= len(r.faces) <= 5 * target
    _assert_valid(r, 2)
