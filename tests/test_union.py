"""splits/make_union.py: the psb + human_seg + shapedb pretraining union (issue 12)."""

from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path

import pytest

pytest.importorskip("torch")  # the script reads caches through model_export.data

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("make_union", ROOT / "splits" / "make_union.py")
mu = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mu)

CFG = {"base_faces": 96, "depth": 2, "fold_retry": True}


def _cache(path: Path, stems: list[str], cfg: dict = CFG) -> Path:
    path.mkdir(parents=True)
    for stem in stems:
        for seed in (0, 1):
            (path / f"{stem}_s{seed}.npz").write_bytes(b"x")
    (path / "remesh_config.json").write_text(json.dumps(cfg))
    return path


def _labels(path: Path, rows: dict[str, str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["id", "class"])
        w.writerows(rows.items())


@pytest.fixture
def world(tmp_path):
    data = tmp_path / "data"
    _labels(data / "shapedb" / "labels.csv", {"Cup__a": "Cup", "Cup__b": "Cup", "Car__c": "Car"})
    _labels(data / "psb" / "labels.csv", {"1": "Cup", "2": "Mech", "3": "FourLeg"})
    split = tmp_path / "shapedb.json"
    split.write_text(json.dumps({"seed": 0, "train": ["Cup__a", "Car__c"], "val": ["Cup__b"]}))
    caches = {
        "shapedb": _cache(tmp_path / "sdb", ["Cup__a", "Cup__b", "Car__c"]),
        "psb": _cache(tmp_path / "psb", ["1", "2", "3"]),
        "human_seg": _cache(tmp_path / "hs", ["faust__tr_reg_001"]),
    }
    return data, split, caches, tmp_path / "union"


def test_union_labels_split_and_links(world):
    data, split, c, out = world
    u = mu.build(c["shapedb"], c["psb"], c["human_seg"], out, data, split)
    with open(out / "labels.csv", newline="") as f:
        labels = {r["id"]: r["class"] for r in csv.DictReader(f)}
    assert labels == {
        "Cup__a": "Cup", "Cup__b": "Cup", "Car__c": "Car",
        "1": "Cup", "2": "psb:Mech", "3": "Quadruped", "faust__tr_reg_001": "Humanoid",
    }
    assert u["val"] == ["Cup__b"]  # shapedb validation only: never a psb or human_seg shape
    assert sorted(u["train"]) == sorted(["Cup__a", "Car__c", "1", "2", "3", "faust__tr_reg_001"])
    assert u["classes"] == 5
    assert json.loads((out / "split.json").read_text()) == u
    links = sorted(p.name for p in out.glob("*.npz"))
    assert len(links) == 14 and all((out / n).is_symlink() for n in links)
    assert (out / "1_s1.npz").resolve() == (c["psb"] / "1_s1.npz").resolve()
    assert json.loads((out / "remesh_config.json").read_text()) == CFG
    mu.build(c["shapedb"], c["psb"], c["human_seg"], out, data, split)  # rebuilding is fine


def test_union_refuses_mixed_remesh_settings(world, tmp_path):
    data, split, c, out = world
    other = _cache(tmp_path / "hs3", ["scape__mesh001"], {**CFG, "depth": 3})
    with pytest.raises(SystemExit, match="differ"):
        mu.build(c["shapedb"], c["psb"], other, out, data, split)


def test_human_seg_subset_spreads_over_sources_and_is_seeded():
    names = [f"faust__tr_reg_{i:03d}" for i in range(10)]
    names += [f"scape__mesh{i:03d}" for i in range(10)]
    names += ["adobe__A", "adobe__B"]
    pick = mu.human_seg_subset(names, 6)
    assert len(pick) == 6 == len(set(pick)) and set(pick) <= set(names)
    assert sum(p.startswith("adobe") for p in pick) == 2  # 2 from each of the 3 sources
    assert sum(p.startswith("faust") for p in pick) == 2
    assert pick == mu.human_seg_subset(list(reversed(names)), 6)  # input order does not matter
    assert mu.human_seg_subset(names, 6, seed=1) != pick  # the seed picks the bodies
    assert len(mu.human_seg_subset(names, 100)) == len(names)
