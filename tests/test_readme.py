"""The README says what the code does: example files exist, every setting is documented with
its default (docs/settings.md, and in ``subdivnet serve --help``), the model figures are those
``/v1/models`` serves (``evaluation``, from each model's ``evaluation.json``), the quick start
is what CI runs, every top-level folder is in the layout, and it stays a front door."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from service.config import Settings
from service.registry import ModelRegistry

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
SETTINGS = (ROOT / "docs" / "settings.md").read_text()


@pytest.mark.data
def test_example_files_exist():
    data = ROOT.parent / "shared" / "data"
    if not data.is_dir():
        pytest.skip(f"needs {data}")
    m = re.search(r"^M=(\S+)$", README, re.M)
    assert m, "the examples name their folder M=..."
    named = [ROOT / m.group(1) / f for f in re.findall(r"\$M/([\w.-]+)", README)]
    named += [ROOT / p for p in re.findall(r"(\.\./shared/data/[\w./-]+\w)", README)]
    assert len(named) >= 6
    assert [p for p in named if not p.exists()] == []


def test_every_setting_is_documented_with_its_default(capsys):
    from subdivnet.cli import main

    with pytest.raises(SystemExit):
        main(["serve", "--help"])
    help_text = capsys.readouterr().out
    for name, field in Settings.model_fields.items():
        var = f"SUBDIVNET_{name.upper()}"
        row = re.search(rf"^\| `{var}` \| ([^|]+) \|", SETTINGS, re.M)
        assert row, f"{var} missing from docs/settings.md's table"
        assert var in help_text and field.description
        if field.default_factory is None and field.default not in ("", None) and \
                name != "models_dir":
            assert f"`{field.default}`" in row.group(1), (var, row.group(1))


def _pct(x: float) -> str:
    return f"{100 * x:.1f}%"


def test_model_figures_match_what_the_service_serves():
    reg = ModelRegistry.load(ROOT / "models")
    rows = {m: line for line in README.splitlines()
            if (m := (re.match(r"^\| `([\w-]+)` \|", line) or [None, None])[1])}
    for name in ("psb-classifier", "shapedb-classifier"):
        cls = reg.entries[name].evaluation()
        assert f"{_pct(cls['accuracy_voted'])} accuracy with {cls['votes']} votes" in rows[name]
        assert f"{_pct(cls['accuracy'])} with one remeshing" in rows[name]
    top5 = reg.entries["shapedb-classifier"].evaluation()["top5_voted"]
    assert f"top-5 {_pct(top5)}" in rows["shapedb-classifier"]
    for name in ("human-seg", "coseg-aliens", "coseg-chairs", "coseg-vases", "psb-parts"):
        seg = reg.entries[name].evaluation()
        assert f"{_pct(seg['face_accuracy_voted'])} per-face accuracy" in rows[name], name
        assert f"({seg['votes']} votes)" in rows[name], name
        turned = json.loads((ROOT / "models" / name / "evaluation_so3.json").read_text())
        assert f"{_pct(turned['face_accuracy_voted'])} under random SO(3) turns" in rows[name]
    loso = {tag: json.loads((ROOT / "models" / "human-seg" / "loso" / f"folds_eval{tag}.json")
                            .read_text()) for tag in ("", "_turn-so3")}  # #31: new sources
    figs = {t: (_pct(d["mean"]["face_accuracy_voted"]), d["worst"]["face_accuracy_voted"])
            for t, d in loso.items()}
    (m, w), (tm, tw) = figs[""], figs["_turn-so3"]
    assert (f"leave-one-source-out (6-epoch folds, {loso['']['votes']} votes): mean {m}, worst "
            f"{_pct(w['value'])} ({w['fold']}), under SO(3) turns mean {tm}, worst "
            f"{_pct(tw['value'])};") in rows["human-seg"]
    emb = reg.entries["psb-embedder"].evaluation()
    one, two = emb["single"], emb["voted"]
    assert f"NN {one['nn']:.2f}, mAP {one['map']:.2f} with one remeshing" in rows["psb-embedder"]
    assert f"NN {two['nn']:.2f}, mAP {two['map']:.2f} with two" in rows["psb-embedder"]
    for name in ("shapedb-embedder", "shapedb-posterior"):
        one = reg.entries[name].evaluation()["single"]
        turned = json.loads((ROOT / "models" / name / "evaluation_so3.json")
                            .read_text())["single"]
        row = rows[name]
        assert f"NN {one['nn']:.2f}, mAP {one['map']:.2f} with one remeshing" in row, name
        assert f"under random SO(3) turns NN {turned['nn']:.2f}, mAP {turned['map']:.2f}" in row


def test_calibration_figures_match_the_manifests():
    reg = ModelRegistry.load(ROOT / "models")
    rows = {m: line for line in README.splitlines()
            if (m := (re.match(r"^\| `([\w-]+)` \|", line) or [None, None])[1])}
    for name in ("psb-classifier", "human-seg", "shapedb-classifier", "coseg-aliens",
                 "coseg-chairs", "coseg-vases", "psb-parts"):
        cal = reg.entries[name].manifest.calibration
        # the honest figure: each half of the shapes scored with the T fitted on the other half
        assert f"ECE {cal['ece_after_cross_fitted']:.3f} after scaling" in rows[name], name
        assert f"{_pct(cal['false_alarm_rate'])} false" in rows[name], name
    for name in ("psb-embedder", "shapedb-embedder", "shapedb-posterior"):
        cal = reg.entries[name].manifest.calibration
        assert (f"match probability error {cal['match_ece_top1_cross_fitted']:.3f} on first hits, "
                f"{cal['match_ece_top10_cross_fitted']:.3f} over the top 10") in rows[name], name
        assert f"{_pct(cal['false_alarm_rate'])} false out-of-distribution" in rows[name], name


def test_the_quick_start_is_what_ci_runs_and_the_readme_is_a_front_door():
    ci = (ROOT / ".ci" / "run").read_text()
    serve, test = re.findall(r"```bash\n(pip install [^\n]+)\n```", README)[:2]
    assert serve.endswith("subdivnet serve") and test in ci
    assert "-m ray" in ci and "-m export" in ci and "-m slow" not in ci  # said as it is
    assert "not in CI" in README and "-m export" in README
    layout = README.split("## Layout", 1)[1]
    tracked = {p.name for p in ROOT.iterdir() if p.is_dir() and not p.name.startswith(".")
               and p.name not in ("data_cache", "runs", "work_dirs") and any(p.iterdir())
               and not p.name.endswith(".egg-info")}
    assert {d for d in tracked if f"`{d}/`" not in layout} == set()
    for doc in re.findall(r"\((docs/[\w.]+\.md)\)", README):
        assert (ROOT / doc).is_file(), doc
    assert len(README.splitlines()) <= 130
