"""``subdivnet remesh`` batch job: outputs, report fields, resume, failures reported."""

from __future__ import annotations

import json

import numpy as np
import trimesh

from remesh.cli import remesh_dataset
from remesh.config import RemeshConfig
from remesh.hierarchy import MeshHierarchy
from subdivnet.cli import main


def _write_inputs(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    trimesh.creation.icosphere(3).export(src / "ball.obj")
    trimesh.creation.box().export(src / "box.off")
    (src / "junk.stl").write_bytes(b"solid nothing\nthis is not an stl\n")
    return src


def test_remesh_cli_writes_npz_obj_and_report(tmp_path):
    src = _write_inputs(tmp_path)
    out = tmp_path / "out"
    rc = main(["remesh", str(src), "--base", "32", "--depth", "2", "--seeds", "2",
               "--out", str(out), "--workers", "1", "--save-mesh"])
    assert rc == 1  # junk.stl failed, and the exit code says so
    rows = json.loads((out / "report.json").read_text())
    assert len(rows) == 6
    cfg = json.loads((out / "remesh_config.json").read_text())
    assert cfg["base_faces"] == 32 and cfg["depth"] == 2 and cfg["seeds"] == 2
    assert cfg["fold_retry"] is True  # recorded, so a model trained on it is served with it
    assert cfg["tiny_edge_chart"] is True and cfg["input_fold_retry"] is True
    keys = {"input", "seed", "status", "error", "seconds", "base_faces", "faces", "steps"}
    for r in rows:
        assert keys <= set(r)
    bad = [r for r in rows if r["status"] != "ok"]
    assert {r["input"].rsplit("/", 1)[-1] for r in bad} == {"junk.stl"}
    for r in rows:
        if r["status"] == "ok":  # one closed part each, kept whole
            assert r["area_kept"] == 1.0 and len(r["parts"]) == 1
            part = r["parts"][0]
            assert part["kept"] and part["strategy"] == "closed"
            assert part["base_faces"] == r["base_faces"] and part["faces_in"] > 0
            assert "fold_retry" in r  # None, or the two tries and which was kept
    assert all(r["error"]["type"].endswith("Error") and r["error"]["message"] for r in bad)
    for stem in ("ball", "box"):
        for seed in (0, 1):
            h = MeshHierarchy.load(out / f"{stem}_s{seed}.npz")
            assert len(h.faces[-1]) == h.base_faces * 16
            mesh = trimesh.load(out / f"{stem}_s{seed}.obj", process=False)
            assert np.array_equal(np.asarray(mesh.faces), h.faces[-1])


def test_remesh_dataset_resumes(tmp_path):
    src = _write_inputs(tmp_path)
    out = tmp_path / "out"
    cfg = RemeshConfig(base_faces=32, depth=1)
    inputs = [src / "ball.obj"]
    remesh_dataset(inputs, out, cfg, seeds=1, workers=1, progress=False)
    npz = out / "ball_s0.npz"
    mtime = npz.stat().st_mtime_ns
    rows = remesh_dataset(inputs, out, cfg, seeds=2, workers=1, progress=False)
    assert npz.stat().st_mtime_ns == mtime  # done work is skipped
    assert [r["seed"] for r in rows] == [0, 1] and all(r["status"] == "ok" for r in rows)


def test_remesh_cli_without_the_later_features_records_it(tmp_path):
    """``--no-fold-retry``, ``--no-tiny-edge-chart`` and ``--no-input-fold-retry`` (the remesher
    before them) are recorded
    in the cache, so a model trained on it is served without them."""
    src = _write_inputs(tmp_path)
    out = tmp_path / "out"
    main(["remesh", str(src / "ball.obj"), "--base", "32", "--depth", "1", "--out", str(out),
          "--workers", "1", "--no-fold-retry", "--no-tiny-edge-chart", "--no-input-fold-retry"])
    cfg = json.loads((out / "remesh_config.json").read_text())
    assert cfg["fold_retry"] is False and cfg["tiny_edge_chart"] is False
    assert cfg["input_fold_retry"] is False
    rows = json.loads((out / "report.json").read_text())
    assert [r["status"] for r in rows] == ["ok"]


def test_remesh_of_a_missing_path_is_one_line_and_creates_nothing(tmp_path, caplog):
    out = tmp_path / "out"
    assert main(["remesh", str(tmp_path / "nonexistent.obj"), "--out", str(out)]) == 2
    assert not out.exists()
    (msg,) = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert "no such file or folder" in msg and "nonexistent.obj" in msg
    assert not any(r.exc_info for r in caplog.records)  # no traceback


def test_remesh_prints_each_failure_with_its_reason(tmp_path, caplog):
    src = tmp_path / "in"
    src.mkdir()
    (src / "junk.stl").write_bytes(b"solid nothing\nthis is not an stl\n")
    trimesh.creation.icosphere(2).export(src / "ball.obj")
    assert main(["remesh", str(src), "--base", "32", "--depth", "1", "--out",
                 str(tmp_path / "out"), "--workers", "1"]) == 1
    (line,) = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    row = next(r for r in json.loads((tmp_path / "out" / "report.json").read_text())
               if r["status"] != "ok")
    assert "junk.stl" in line and row["error"]["type"] in line
    assert row["error"]["message"] in line


def test_help_of_remesh_and_evaluate_shows_the_defaults(capsys):
    import pytest

    for command, flags in (("remesh", ("--base", "--depth", "--seeds", "--timeout",
                                       "--work-faces", "--workers")),
                           ("evaluate", ("--votes", "--subset", "--workers", "--turn"))):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        blocks = capsys.readouterr().out.split("\n  -")  # one per option, after the usage
        for flag in flags:
            (block,) = [b for b in blocks if b.startswith(f"{flag[1:]} ")]
            assert "(default:" in " ".join(block.split()), (command, flag)
