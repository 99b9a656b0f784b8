"""Real meshes from ../shared/data: a representative subset by default, everything with -m slow.

    python -m pytest tests/test_datasets.py            # subset (skips where the data is absent)
    python -m pytest -m slow tests/test_datasets.py    # every psb and human_seg mesh
"""

from __future__ import annotations

import dataclasses
import statistics
from pathlib import Path

import numpy as np
import pytest

from remesh.cli import remesh_dataset
from remesh.config import RemeshConfig
from remesh.io import load_path
from remesh.pipeline import remesh_mesh
from remesh.quality import remesh_quality
from remesh.topology import is_closed_manifold

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"dataset folder {DATA} is absent")
pytestmark = [pytest.mark.data, needs_data]

PSB = RemeshConfig(base_faces=96, depth=3)
HUMAN = RemeshConfig(base_faces=256, depth=3)


def _files(sub: str, pattern: str) -> list[Path]:
    return sorted((DATA / sub).glob(pattern))


def _check_ok(path: Path, cfg: RemeshConfig) -> None:
    v, f = load_path(path)
    r = remesh_mesh(v, f, cfg)
    h = r.hierarchy
    h.validate()
    assert len(h.faces[-1]) == h.base_faces * 4**cfg.depth
    assert is_closed_manifold(h.faces[-1])
    q = remesh_quality(v, f, h.vertices, h.faces[-1], samples=5000)
    assert q.hausdorff_pct < 10.0 and q.mean_pct < 1.0 and q.flipped_share < 0.02, (path.name, q)


@pytest.mark.parametrize("name", ["21", "102", "390"])
def test_psb_subset(name):
    _check_ok(DATA / "psb" / "meshes" / f"{name}.off", PSB)


def _tiny_base_faces(param) -> int:
    tri = param.base_vertices[param.base_faces]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return int((area < 0.01 * np.median(area)).sum())


@pytest.mark.parametrize("tiny_edge", [0.0, None], ids=["before", "tiny-edge-chart"])
def test_psb_351_tiny_edges_leave_the_base(tiny_edge):
    """psb 351 (Bearing) simplified to 4000 faces holds near-degenerate faces whose LSCM charts
    fold: without the tiny-edge fallback chart the decimation stalls at 208 faces (target 96),
    53 of them under 1% of the median area, and their children came out flipped (15% of the
    output faces); with it the target is reached with none."""
    from remesh.maps import TINY_EDGE, decimate
    from remesh.repair import repair
    from remesh.simplify import simplify

    v, f = load_path(DATA / "psb" / "meshes" / "351.off")
    rep = repair(v, f, PSB)
    simp = simplify(rep.vertices, rep.faces, PSB.work_faces, seed=0)
    param = decimate(simp.vertices, simp.faces, 96, seed=0, max_faces=240,
                     tiny_edge=TINY_EDGE if tiny_edge is None else tiny_edge)  # fmt: skip
    if tiny_edge == 0.0:
        assert param.n_base_faces > 150 and _tiny_base_faces(param) > 20
    else:
        assert param.n_base_faces <= 96 and _tiny_base_faces(param) == 0


def test_human_seg_subset_including_pinched_scape():
    files = _files("human_seg/meshes", "*.obj")
    scape = [p for p in files if "scape" in p.name.lower()][:2]
    for path in files[:2] + scape:
        _check_ok(path, HUMAN)


@pytest.mark.parametrize("path", _files("test_meshes", "*.obj"), ids=lambda p: p.stem)
def test_test_meshes_remesh(path):
    """Every mesh of test_meshes/ remeshes (each did, in 0.1-2 s, when this was written: a
    typed error here is a regression), to a base within the allowed growth: one part within
    ``max_base_growth``; several parts within the parts' budget (the parts of at least 1% of
    the area are always kept, so twice ``part_budget_growth`` bounds a runaway); that times
    the retry's growth (up to 16x) where the fold retry's remesh was kept."""
    cfg = RemeshConfig(base_faces=96, depth=3, timeout_s=60.0)
    v, f = load_path(path)
    r = remesh_mesh(v, f, cfg)
    r.hierarchy.validate()
    base, rep = r.hierarchy.base_faces, r.report
    assert base == sum(p["base_faces"] for p in rep.parts if p["kept"])
    growth = cfg.max_base_growth if rep.n_parts == 1 else 2 * cfg.part_budget_growth
    if (rep.fold_retry or {}).get("kept") == "retry":  # remeshed at a larger base
        tried = rep.fold_retry["attempts"]
        growth *= max(a["requested_base_faces"] for a in tried) / cfg.base_faces
    assert cfg.base_faces <= base <= cfg.base_faces * growth, (base, rep.n_parts)
    assert len(r.hierarchy.input_to_remeshed) == len(f)


def _run_all(files: list[Path], cfg: RemeshConfig, tmp_path: Path) -> list[dict]:
    return remesh_dataset(files, tmp_path, cfg, seeds=1, workers=2, progress=False)


@pytest.mark.slow
def test_all_psb(tmp_path):
    rows = _run_all(_files("psb/meshes", "*.off"), PSB, tmp_path)
    ok = [r for r in rows if r["status"] == "ok"]
    failed = [(r["input"], r["error"]) for r in rows if r["status"] != "ok"]
    assert len(ok) >= 0.99 * len(rows), failed
    assert all(r["error"]["type"] != "WorkerCrashed" for r in rows if r["status"] != "ok")
    print("psb median seconds", statistics.median(r["seconds"] for r in ok))


@pytest.mark.slow
def test_all_human_seg(tmp_path):
    rows = _run_all(_files("human_seg/meshes", "*.obj"), HUMAN, tmp_path)
    failed = [(r["input"], r["error"]) for r in rows if r["status"] != "ok"]
    assert not failed, failed


_PSB_QUALITY: dict[str, list] = {}


def _psb_quality() -> list:
    """Remesh quality of every 6th psb mesh (42 of 252), computed once per session."""
    if not _PSB_QUALITY:
        for path in _files("psb/meshes", "*.off")[::6]:
            _PSB_QUALITY[path.stem] = _remesh_quality(path, PSB)
    return list(_PSB_QUALITY.items())


def _remesh_quality(path: Path, cfg: RemeshConfig):
    """Remesh ``path`` with ``cfg`` and measure it against its input (10,000 samples)."""
    v, f = load_path(path)
    h = remesh_mesh(v, f, cfg).hierarchy
    return remesh_quality(v, f, h.vertices, h.faces[-1], samples=10000)


@pytest.mark.slow
def test_psb_quality_medians():
    qs = [q for _, q in _psb_quality()]
    assert np.median([q.hausdorff_pct for q in qs]) <= 2.0
    assert np.median([q.mean_pct for q in qs]) <= 0.5
    assert np.median([q.flipped_share for q in qs]) <= 0.01


@pytest.mark.slow
def test_psb_first_fold_retry_leaves_at_most_two_meshes_over_one_percent():
    """The remesher the shipped psb models are served with (one retry at twice the base, by its
    own check; no input fold retry) on the same 42 meshes: 1 over 1% (258 3.5%) when this was
    written, 6 without any retry."""
    cfg = dataclasses.replace(PSB, input_fold_retry=False)
    over = {}
    for path in _files("psb/meshes", "*.off")[::6]:
        q = _remesh_quality(path, cfg)
        if q.flipped_share > 0.01:
            over[path.stem] = round(q.flipped_share, 4)
    assert len(over) <= 2 and max(over.values(), default=0.0) <= 0.04, over


@pytest.mark.slow
def test_psb_flipped_faces_every_mesh():
    """The bar: at most 1% flipped faces against the input on every one of the 252 psb meshes
    (the input fold retry; before it 7 were over, 114 5.4% the worst, and without any retry 6
    of the 42 above). About 3 minutes."""
    worst = {}
    for path in _files("psb/meshes", "*.off"):
        q = _PSB_QUALITY.get(path.stem) or _remesh_quality(path, PSB)
        if q.flipped_share > 0.01:
            worst[path.stem] = round(q.flipped_share, 4)
    assert not worst, worst


# ----------------------------------------------------------------------------- shapedb
SHAPEDB = RemeshConfig(base_faces=96, depth=3)


def _shapedb(names: list[str] | None = None) -> list[Path]:
    root = DATA / "shapedb" / "meshes"
    if not root.is_dir():
        pytest.skip(f"{root} is absent")
    paths = sorted(root.glob("*.ply"))
    return paths if names is None else [root / f"{n}.ply" for n in names]


def _check_every_part(path: Path, bound: float | None = 0.02) -> tuple[float, float, list]:
    """Remesh one real-world mesh; every component with >= 1% of the area is represented (its
    uploaded faces map onto remeshed faces close to them) and the whole input is covered.
    Returns (Hausdorff %, mean %) against the whole input and each big part's median distance
    (uploaded face centre -> the triangle it maps to, share of the diagonal); with ``bound``
    each must be under it (a reconstructed part: 2.5 times it, its voxel offset)."""
    from remesh.repair import repair

    v, f = load_path(path)
    r = remesh_mesh(v, f, SHAPEDB)
    h = r.hierarchy
    h.validate()
    rep = r.report
    kept = [p for p in rep.parts if p["kept"]]
    assert all(p["kept"] for p in rep.parts if p["area_fraction"] >= 0.01), path.name
    assert rep.area_kept == pytest.approx(sum(p["area_fraction"] for p in kept), abs=1e-6)
    assert rep.n_parts == len(kept) and sum(p["base_faces"] for p in kept) == h.base_faces
    # uploaded faces of each big part land on the remeshed surface beside them (not on another
    # part): the distance from each face's centre to the triangle it is mapped to
    from trimesh.triangles import closest_point

    rr = repair(v, f, SHAPEDB)
    diag = float(np.linalg.norm(np.ptp(v, axis=0)))
    centre = v[f].mean(axis=1)
    tri = h.vertices[h.faces[-1][h.input_to_remeshed]]
    gap = np.linalg.norm(closest_point(tri, centre) - centre, axis=1) / diag
    part_gaps = []
    for k, p in enumerate(rr.kept_parts):
        own = rr.input_group == p.group
        if p.area_fraction >= 0.01 and own.any():
            g = float(np.median(gap[own]))
            part_gaps.append(g)
            # a reconstructed part lies on its watertight rebuild (about a voxel off the input)
            limit = None if bound is None else bound * (2.5 if p.strategy == "reconstructed" else 1)
            assert limit is None or g < limit, (path.name, k, g)
    q = remesh_quality(v, f, h.vertices, h.faces[-1], samples=5000)
    return q.hausdorff_pct, q.mean_pct, part_gaps


@pytest.mark.parametrize(
    "name",
    ["MultiSeat__D00607", "Ship__m1456", "Violin__D00506", "Quadruped__D00934", "Bed__D00307"],
)
def test_shapedb_subset_keeps_every_part(name):
    hd, mean, _ = _check_every_part(_shapedb([name])[0])
    assert hd < 10.0 and mean < 0.5, (name, hd, mean)


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_all_shapedb(tmp_path):
    """Every shapedb mesh: at least 98% remesh at base 96 / depth 3, every other one a typed
    error with a reason; distance to the whole input: median Hausdorff <= 3%, 90th percentile
    <= 10%, median mean distance <= 0.3% (issue 9's bars; benchmarks/remesh.py --shapedb)."""
    rows = _run_all(_shapedb(), SHAPEDB, tmp_path)
    ok = [r for r in rows if r["status"] == "ok"]
    bad = [r for r in rows if r["status"] != "ok"]
    assert len(ok) >= 0.98 * len(rows), [(r["input"], r["error"]) for r in bad][:20]
    assert all(r["error"]["type"] != "WorkerCrashed" and r["error"]["message"] for r in bad)
    assert all(r["area_kept"] > 0 and r["parts"] for r in ok)
    hd, mean, gaps = [], [], []
    for r in ok[::4]:  # the distances of a quarter of them (sampling takes most of the time)
        a, b, g = _check_every_part(Path(r["input"]), bound=None)
        hd.append(a)
        mean.append(b)
        gaps += g
    assert np.median(hd) <= 3.0 and np.percentile(hd, 90) <= 10.0 and np.median(mean) <= 0.3
    # each big part's uploaded faces land on the remeshed surface beside them: 90% within 2%
    # of the diagonal (the rest are parts remeshed coarsely), none as far as another part
    p50, p90, top = np.percentile(gaps, [50, 90, 100])
    print(f"part gaps p50 {p50:.4f} p90 {p90:.4f} max {top:.4f}")
    assert np.percentile(gaps, 90) < 0.02 and max(gaps) < 0.10
