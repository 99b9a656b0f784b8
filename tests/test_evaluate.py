"""``subdivnet evaluate`` on generated folders laid out like ../shared/data, with tiny models."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from evaluation.evaluate import evaluate, read_dataset
from subdivnet.cli import main


@pytest.fixture(scope="module")
def psb_folder(tmp_path_factory):
    """Six shapes of two classes (``Sphere``, ``Torus``) and one unreadable file."""
    root = tmp_path_factory.mktemp("psb_like")
    (root / "meshes").mkdir()
    rows = ["id,class"]
    for i in range(3):
        trimesh.creation.icosphere(3, radius=1 + 0.1 * i).export(root / "meshes" / f"{i}.off")
        rows.append(f"{i},Sphere")
        t = trimesh.creation.torus(1.0, 0.3 + 0.05 * i, major_sections=32, minor_sections=16)
        t.export(root / "meshes" / f"{10 + i}.off")
        rows.append(f"{10 + i},Torus")
    (root / "meshes" / "99.off").write_bytes(b"OFF\n3 1 0\n0 0 0\n")
    rows.append("99,Sphere")
    (root / "labels.csv").write_text("\n".join(rows) + "\n")
    return root


@pytest.fixture(scope="module")
def seg_folder(tmp_path_factory):
    """Two spheres with per-face labels: part 1 above z = 0, part 2 below."""
    root = tmp_path_factory.mktemp("hs_like")
    (root / "meshes").mkdir()
    (root / "face_labels").mkdir()
    for i in range(2):
        m = trimesh.creation.icosphere(3)
        m.export(root / "meshes" / f"body{i}.obj")
        lab = np.where(m.triangles_center[:, 2] > 0, 1, 2)
        np.savetxt(root / "face_labels" / f"body{i}.txt", lab, fmt="%d")
    return root


def test_read_dataset_layouts(psb_folder, seg_folder):
    kind, samples = read_dataset(psb_folder)
    assert kind == "classes" and {s.label for s in samples} == {"Sphere", "Torus"}
    kind, samples = read_dataset(seg_folder)
    assert kind == "faces" and all(s.face_labels.is_file() for s in samples)


def test_classification_figures_and_failures(service_models_dir, psb_folder):
    res = evaluate(service_models_dir / "tiny_classify", psb_folder, votes=2, workers=1,
                   progress=False)
    assert res["task"] == "classify" and res["evaluated"] == 6
    assert 0.0 <= res["accuracy"] <= 1.0 and 0.0 <= res["accuracy_voted"] <= 1.0
    cm = np.asarray(res["confusion_matrix"])
    assert cm.shape == (4, 4) and cm.sum() == 6  # rows: the model's four labels
    assert list(res["failed"]) == ["99"] and "MeshParseError" in res["failed"]["99"]


def test_segmentation_accuracy_on_raw_faces(service_models_dir, seg_folder):
    res = evaluate(service_models_dir / "tiny_segment", seg_folder, votes=2, workers=1,
                   progress=False)
    assert res["evaluated"] == 2 and res["faces"] == 2 * 1280
    assert 0.0 <= res["face_accuracy_voted"] <= 1.0
    # the tiny model predicts ids {1, 2, 5}: accuracy counts exact id matches only
    assert set(res["per_mesh_accuracy_voted"]) == {"body0", "body1"}


def test_retrieval_cli_writes_json(service_models_dir, psb_folder, tmp_path):
    split = tmp_path / "split.json"
    split.write_text(json.dumps({"train": ["0", "10"], "val": ["1", "2", "11", "12"]}))
    rc = main(["evaluate", str(service_models_dir / "tiny_embed"), str(psb_folder),
               "--votes", "1", "--workers", "1", "--split", str(split), "--out", str(tmp_path)])
    assert rc == 1  # one mesh of the folder failed, and the exit code says so
    res = json.loads((tmp_path / "tiny_embed_eval.json").read_text())
    assert res["queries"] == 4 and res["database"] == 6
    for key in ("nn", "first_tier", "second_tier", "dcg", "map"):
        assert 0.0 <= res["voted"][key] <= 1.0


def test_rotations_override(service_models_dir, psb_folder):
    """``rotations`` runs the service path with that many test-time rotations (the manifest's
    by default) and is reported; an impossible count is refused before any work."""
    res = evaluate(service_models_dir / "tiny_classify", psb_folder, votes=1, workers=1,
                   progress=False, limit=2, rotations=3)
    assert res["rotations"] == 3 and res["evaluated"] == 2
    plain = evaluate(service_models_dir / "tiny_classify", psb_folder, votes=1, workers=1,
                     progress=False, limit=2)
    assert plain["rotations"] == 1
    from remesh.manifest import ManifestError

    with pytest.raises(ManifestError, match="rotations"):
        evaluate(service_models_dir / "tiny_classify", psb_folder, rotations=0, progress=False)
