"""The committed splits: the leave-one-source-out folds of human_seg (#31) hold each source out
once, train on the rest, and are what ``splits/make_splits.py`` writes from the data."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
FOLDS = ROOT / "splits" / "human_seg_loso"


def _source(name: str) -> str:
    return name.split("__", 1)[0]


def test_each_source_is_held_out_once_and_trained_on_otherwise() -> None:
    folds = {p.stem: json.loads(p.read_text()) for p in sorted(FOLDS.glob("*.json"))}
    assert sorted(folds) == ["MIT_animation", "adobe", "faust", "scape"]
    everyone = set(next(iter(folds.values()))["train"]) | set(next(iter(folds.values()))["val"])
    assert len(everyone) == 381
    for name, f in folds.items():
        assert {_source(n) for n in f["val"]} == {name} == {f["held_out_source"]}
        assert name not in {_source(n) for n in f["train"]}
        assert set(f["train"]) | set(f["val"]) == everyone and not set(f["train"]) & set(f["val"])
    held = [n for f in folds.values() for n in f["val"]]
    assert sorted(held) == sorted(everyone)  # every body validated exactly once
    assert folds["faust"] == json.loads((ROOT / "splits" / "human_seg_by_source.json").read_text())


@pytest.mark.data
def test_the_folds_are_the_data_s_sources() -> None:
    import sys

    if not (DATA / "human_seg" / "meshes").is_dir():
        pytest.skip(f"needs {DATA / 'human_seg'}")
    sys.path.insert(0, str(ROOT / "splits"))
    try:
        from make_splits import HUMAN_SEG_SOURCES, human_seg_by_source
    finally:
        sys.path.pop(0)
    for source in HUMAN_SEG_SOURCES:
        want = human_seg_by_source(DATA, source)
        assert json.loads((FOLDS / f"{source}.json").read_text()) == want
