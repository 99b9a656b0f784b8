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


def _by_hand(models_dir, name, folder, stems, votes, what):
    """Per shape, per seed: the service's own answer (``run_job``), as ``what(answer)``."""
    from service.jobs import make_job, run_job
    from service.registry import ModelRegistry

    e = ModelRegistry.load(models_dir).resolve(
        {"tiny_classify": "classify", "tiny_segment": "segment", "tiny_embed": "embed"}[name],
        name)
    out = {}
    for stem in stems:
        path = next((folder / "meshes").glob(f"{stem}.*"))
        out[stem] = np.stack([what(e, run_job(make_job(
            e, e.task, path.read_bytes(), path.suffix[1:], seeds=(seed,),
            top_k=len(e.manifest.labels), probabilities=True)).answer)
            for seed in range(votes)])
    return e, out


def test_classification_figures_and_failures(service_models_dir, psb_folder):
    """Accuracy with and without voting and the confusion matrix equal the figures worked out
    here from the service's per-seed answers (voting: argmax of the mean probability)."""
    res = evaluate(service_models_dir / "tiny_classify", psb_folder, votes=2, workers=1,
                   progress=False)
    assert res["task"] == "classify" and res["evaluated"] == 6
    truth = {"0": "Sphere", "1": "Sphere", "2": "Sphere", "10": "Torus", "11": "Torus",
             "12": "Torus"}

    def probs(e, a):
        scores = {s["label"]: s["score"] for s in a.scores}
        return np.array([scores[n] for n in e.manifest.labels])

    e, per = _by_hand(service_models_dir, "tiny_classify", psb_folder, truth, 2, probs)
    labels = list(e.manifest.labels)
    single = {s: labels[int(p[0].argmax())] for s, p in per.items()}
    voted = {s: labels[int(p.mean(0).argmax())] for s, p in per.items()}
    assert res["accuracy"] == np.mean([single[s] == truth[s] for s in truth])
    assert res["accuracy_voted"] == np.mean([voted[s] == truth[s] for s in truth])
    cm = np.zeros((len(labels), len(labels)), dtype=int)
    for s in truth:
        cm[labels.index(truth[s]), labels.index(voted[s])] += 1
    assert res["confusion_matrix"] == cm.tolist() and res["labels"] == labels
    assert list(res["failed"]) == ["99"] and "MeshParseError" in res["failed"]["99"]


def test_segmentation_accuracy_on_raw_faces(service_models_dir, seg_folder):
    res = evaluate(service_models_dir / "tiny_segment", seg_folder, votes=2, workers=1,
                   progress=False)
    assert res["evaluated"] == 2 and res["faces"] == 2 * 1280
    # worked out here: label ids of the argmax of seed 0 / of the mean over both seeds,
    # compared with the files' labels (exact id matches only)
    e, per = _by_hand(service_models_dir, "tiny_segment", seg_folder, ["body0", "body1"], 2,
                      lambda e, a: np.asarray(a.probabilities))
    ids = np.asarray(e.manifest.label_ids)
    hits = hits_voted = 0
    for stem, p in per.items():  # p [2, F_in, K]
        truth = np.loadtxt(seg_folder / "face_labels" / f"{stem}.txt", dtype=np.int64)
        hits += int((ids[p[0].argmax(1)] == truth).sum())
        hits_voted += int((ids[p.mean(0).argmax(1)] == truth).sum())
        assert res["per_mesh_accuracy_voted"][stem] == pytest.approx(
            (ids[p.mean(0).argmax(1)] == truth).mean())
    assert res["face_accuracy"] == pytest.approx(hits / 2560)
    assert res["face_accuracy_voted"] == pytest.approx(hits_voted / 2560)


@pytest.fixture(scope="module")
def coseg_folder(tmp_path_factory):
    """Two spheres laid out as COSEG (soft edge labels) with a psb-style ``labels.csv`` beside:
    part 1 above z = 0, part 2 below; each edge's soft labels are its two faces' labels."""
    from evaluation.meshcnn import meshcnn_edges

    root = tmp_path_factory.mktemp("coseg_like")
    for d in ("meshes", "face_labels", "edge_labels"):
        (root / d).mkdir()
    for i in range(2):
        m = trimesh.creation.icosphere(3)
        m.export(root / "meshes" / f"{i}.obj")
        lab = np.where(m.triangles_center[:, 2] > 0, 1, 2)
        np.savetxt(root / "face_labels" / f"{i}.txt", lab, fmt="%d")
        _, ef = meshcnn_edges(m.faces)
        soft = np.zeros((len(ef), 4))
        soft[np.arange(len(ef)), lab[ef[:, 0]] - 1] = 1
        soft[np.arange(len(ef)), lab[ef[:, 1]] - 1] = 1
        np.savetxt(root / "edge_labels" / f"{i}.seseg", soft, fmt="%.6f")
    (root / "labels.csv").write_text("id,class\n0,Ball\n1,Orb\n")
    return root


def test_segmentation_per_part_soft_edges_and_classes(service_models_dir, coseg_folder):
    """Per part, the confusion matrix, MeshCNN's soft per-edge accuracy and the per-class mean
    equal the figures worked out here from the service's per-seed answers."""
    from evaluation.meshcnn import meshcnn_edges

    res = evaluate(service_models_dir / "tiny_segment", coseg_folder, votes=2, workers=1,
                   progress=False)
    assert res["evaluated"] == 2
    e, per = _by_hand(service_models_dir, "tiny_segment", coseg_folder, ["0", "1"], 2,
                      lambda e, a: np.asarray(a.probabilities))
    ids = np.asarray(e.manifest.label_ids)
    cm = np.zeros((len(ids), len(ids)), dtype=int)
    edge_right, per_mesh = [], {}
    for stem, p in per.items():
        truth = np.loadtxt(coseg_folder / "face_labels" / f"{stem}.txt", dtype=np.int64)
        voted = p.mean(0).argmax(1)
        for t, v in zip(truth, voted, strict=True):
            if t in ids:
                cm[list(ids).index(t), v] += 1
        per_mesh[stem] = (ids[voted] == truth).mean()
        faces = trimesh.load(coseg_folder / "meshes" / f"{stem}.obj", process=False).faces
        _, ef = meshcnn_edges(faces)
        pm = p.mean(0)
        pred = ids[(pm[ef[:, 0]] + pm[ef[:, 1]]).argmax(1)]  # an edge: its two faces' mean
        edge_right.append(np.mean([pred[k] in (truth[ef[k, 0]], truth[ef[k, 1]])
                                   for k in range(len(ef))]))
    assert res["confusion_matrix"] == cm.tolist()
    for k, name in enumerate(e.manifest.labels):
        if cm[k].sum():
            assert res["per_part_accuracy_voted"][name] == pytest.approx(cm[k, k] / cm[k].sum())
    assert res["soft_edge_accuracy_voted"] == pytest.approx(np.mean(edge_right))
    assert res["per_class_accuracy_voted"] == pytest.approx(
        {"Ball": per_mesh["0"], "Orb": per_mesh["1"]})
    assert res["mean_class_accuracy_voted"] == pytest.approx(np.mean(list(per_mesh.values())))


def test_segmentation_over_part_sets_scores_a_face_in_its_class_set(service_models_dir,
                                                                   coseg_folder, tmp_path):
    """A model over part sets (``label_groups``): a face is right when the answer's set is the
    shape's class and its label id within the set is the file's (worked out here from the
    service's answers over every channel)."""
    import dataclasses
    import shutil

    from remesh.manifest import Manifest
    from remesh.metrics import choose_group

    groups = [{"name": "Ball", "channels": [0, 1], "label_ids": [1, 2]},
              {"name": "Orb", "channels": [2], "label_ids": [1]}]
    root = tmp_path / "models"
    shutil.copytree(service_models_dir / "tiny_segment", root / "tiny_parts")
    m = Manifest.load(root / "tiny_parts" / "manifest.json")
    dataclasses.replace(m, name="tiny_parts", label_groups=groups).save(
        root / "tiny_parts" / "manifest.json")
    res = evaluate(root / "tiny_parts", coseg_folder, votes=1, workers=1, progress=False)
    _, per = _by_hand(service_models_dir, "tiny_segment", coseg_folder, ["0", "1"], 1,
                      lambda e, a: np.asarray(a.probabilities))  # the same weights, ungrouped
    right = {}
    for stem, cls in (("0", "Ball"), ("1", "Orb")):
        truth = np.loadtxt(coseg_folder / "face_labels" / f"{stem}.txt", dtype=np.int64)
        g, _, within = choose_group(per[stem][0], groups)
        chan = np.asarray(groups[g]["channels"])[within.argmax(1)]
        own = next(x for x in groups if x["name"] == cls)
        col = dict(zip(own["label_ids"], own["channels"], strict=True))
        want = np.array([col.get(t, -1) for t in truth])
        right[cls] = (chan == want).mean()
    assert res["per_class_accuracy_voted"] == pytest.approx(right, abs=1e-3)
    assert "Ball/head" in res["labels"] and "soft_edge_accuracy" not in res


def test_baseline_beside_the_model(service_models_dir, psb_folder, tmp_path):
    """``--baseline``: the classic descriptors tell spheres from tori at once (the forest trained
    on one of each, retrieval with no training), in the same run as the model's figures."""
    split = tmp_path / "split.json"
    split.write_text(json.dumps({"train": ["0", "10"], "val": ["1", "2", "11", "12"]}))
    rc = main(["evaluate", str(service_models_dir / "tiny_classify"), str(psb_folder),
               "--votes", "1", "--workers", "1", "--split", str(split), "--out", str(tmp_path),
               "--baseline"])
    assert rc == 0
    res = json.loads((tmp_path / "tiny_classify_eval.json").read_text())
    assert "accuracy_voted" in res
    base = res["baseline"]
    assert base["classification"]["trained_on"] == 2 and base["classification"]["evaluated"] == 4
    assert base["classification"]["accuracy"] == 1.0 and base["classification"]["top5"] == 1.0
    assert base["retrieval"]["queries"] == 4
    assert base["retrieval"]["database"] == 6  # 99.off is unreadable: no descriptors
    assert base["retrieval"]["nn"] == 1.0 and base["retrieval"]["map"] == 1.0


def test_descriptors_are_invariant_to_pose_and_scale():
    import trimesh
    from scipy.spatial.transform import Rotation

    from remesh.descriptors import DESCRIPTOR_NAMES, shape_descriptors

    pts = np.random.default_rng(0).normal(size=(60, 3)) * [3.0, 1.5, 0.5]  # no symmetry
    m = trimesh.Trimesh(pts).convex_hull
    d = shape_descriptors(m.vertices, m.faces)
    assert d.shape == (len(DESCRIPTOR_NAMES()),) == (106,)
    turned = m.vertices @ Rotation.random(random_state=3).as_matrix().T * 7.0 + 2.0
    assert np.allclose(shape_descriptors(turned, m.faces), d, atol=1e-6)
    box = trimesh.creation.box(extents=(1.0, 2.0, 4.0))  # distinct moments: axes are the box's
    b = shape_descriptors(box.vertices, box.faces)
    assert b[3] == pytest.approx(1.0) and b[4] == pytest.approx(1.0)  # a box fills its box, hull
    assert np.allclose(b[6:].reshape(5, 20).sum(axis=1), 1.0)  # histograms sum to 1


def test_retrieval_cli_writes_json(service_models_dir, psb_folder, tmp_path):
    split = tmp_path / "split.json"
    split.write_text(json.dumps({"train": ["0", "10"], "val": ["1", "2", "11", "12"]}))
    rc = main(["evaluate", str(service_models_dir / "tiny_embed"), str(psb_folder),
               "--votes", "1", "--workers", "1", "--split", str(split), "--out", str(tmp_path)])
    assert rc == 1  # one mesh of the folder failed, and the exit code says so
    res = json.loads((tmp_path / "tiny_embed_eval.json").read_text())
    assert res["queries"] == 4 and res["database"] == 6
    # worked out here: nearest neighbour of each query among the other five shapes
    stems = ["0", "1", "2", "10", "11", "12"]
    _, per = _by_hand(service_models_dir, "tiny_embed", psb_folder, stems, 1,
                      lambda e, a: np.asarray(a.embedding))
    emb = np.stack([per[s][0] for s in stems])
    sims = emb @ emb.T
    np.fill_diagonal(sims, -np.inf)
    nn = [int(stems[int(sims[stems.index(q)].argmax())]) // 10 == int(q) // 10
          for q in ("1", "2", "11", "12")]
    assert res["voted"]["nn"] == pytest.approx(np.mean(nn))
    for key in ("first_tier", "second_tier", "dcg", "map"):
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


def test_calibrate_pools_the_uploads_and_their_turns(service_models_dir, psb_folder, tmp_path):
    """``--calibrate`` fits on every remeshing of every query as uploaded and under SO(3) turns
    (the run's own answers reused), and writes the fit into a manifest the registry loads."""
    import shutil

    from remesh.manifest import Manifest
    from service.registry import ModelRegistry

    models = tmp_path / "models"
    shutil.copytree(service_models_dir / "tiny_classify", models / "tiny_classify")
    res = evaluate(models / "tiny_classify", psb_folder, votes=2, workers=1, progress=False,
                   subset_ids={"1", "2", "11", "12"}, calibrate=True, train_ids={"0", "10"})
    cal = res["calibration"]
    assert cal["turns"] == ["none", "so3"] and cal["shapes"] == 4
    assert cal["answers"] == 4 * 2 * 2  # shapes x turns x remeshings
    assert sorted(cal["temperature_by_votes"]) == ["2"]
    assert Manifest.load(models / "tiny_classify" / "manifest.json").calibration == cal
    entry = ModelRegistry.load(models).resolve("classify", "tiny_classify")
    assert entry.manifest.calibration["temperature"] == cal["temperature"]


def test_saved_answers_replay_the_calibration(service_models_dir, psb_folder, tmp_path):
    """``--save-answers`` keeps what ``--calibrate`` fitted on; ``replay-calibration`` fits the
    same calibration from it without the model, another score on request, and ``--write``
    puts a replayed fit into the manifest."""
    import shutil

    from evaluation.evaluate import replay_calibration
    from remesh.manifest import Manifest

    models = tmp_path / "models"
    shutil.copytree(service_models_dir / "tiny_classify", models / "tiny_classify")
    answers = tmp_path / "answers.npz"
    res = evaluate(models / "tiny_classify", psb_folder, votes=2, workers=1, progress=False,
                   subset_ids={"1", "2", "11", "12"}, calibrate=True, train_ids={"0", "10"},
                   save_answers=answers)
    cal = res["calibration"]
    again = replay_calibration(answers, "nll")
    assert again["answers"] == cal["answers"] and again["turns"] == cal["turns"]
    assert again["temperature"] == pytest.approx(cal["temperature"], rel=1e-6)
    assert again["ood_threshold"] == pytest.approx(cal["ood_threshold"], rel=1e-5)
    rc = main(["replay-calibration", str(answers), "--temperature-score", "brier",
               "--write", str(models / "tiny_classify")])
    written = Manifest.load(models / "tiny_classify" / "manifest.json").calibration
    assert rc == 0 and written["temperature_score"] == "brier"
    assert written["answers"] == cal["answers"]
    assert main(["replay-calibration", str(tmp_path / "missing.npz")]) == 2
    with pytest.raises(ValueError, match="classify"):  # a model of another task is refused
        replay_calibration(answers, "nll", service_models_dir / "tiny_segment")
    assert main(["evaluate", str(models / "tiny_classify"), str(psb_folder),
                 "--save-answers", str(answers)]) == 2  # without --calibrate


def test_an_embedder_is_calibrated_on_the_folder_and_replayed(service_models_dir, tmp_path):
    """``--calibrate`` on an embedder: the out-of-distribution statistics of its hidden
    features and the match calibration of its hits go into the manifest; ``--save-answers``
    keeps what they were fitted on and ``replay-calibration`` fits the same again. An embedder
    without the features output is refused before any shape is run."""
    import dataclasses
    import shutil

    from service_fixtures import EMBED_DIM, build_model

    from evaluation.evaluate import replay_calibration
    from remesh.manifest import Manifest, TensorSpec, sha256_file
    from remesh.metrics import Calibration

    folder = tmp_path / "spheres_and_boxes"  # two classes the tiny embedder tells apart
    (folder / "meshes").mkdir(parents=True)
    rows = ["id,class"]
    for i in range(3):
        trimesh.creation.icosphere(3, radius=1 + 0.1 * i).export(folder / "meshes" / f"{i}.off")
        trimesh.creation.box((1 + 0.2 * i, 1, 0.8)).export(folder / "meshes" / f"{10 + i}.off")
        rows += [f"{i},Sphere", f"{10 + i},Box"]
    (folder / "labels.csv").write_text("\n".join(rows) + "\n")
    split = tmp_path / "split.json"
    split.write_text(json.dumps({"train": ["0", "10"], "val": ["1", "2", "11", "12"]}))
    d = tmp_path / "models" / "tiny_embed"
    shutil.copytree(service_models_dir / "tiny_embed", d)
    assert main(["evaluate", str(d), str(folder), "--calibrate", "--votes", "1",
                 "--split", str(split), "--subset", "val"]) == 2  # no features output
    build_model("embed", d / "model.onnx", EMBED_DIM, features=True)
    m = Manifest.load(d / "manifest.json")
    dataclasses.replace(m, outputs=[*m.outputs, TensorSpec("features", "float32", ["B", 13])],
                        sha256=sha256_file(d / "model.onnx"),
                        frame="pca").save(d / "manifest.json")  # turned inputs embed alike
    answers = tmp_path / "answers.npz"
    res = evaluate(d, folder, votes=1, workers=1, progress=False,
                   subset_ids={"1", "2", "11", "12"}, calibrate=True, train_ids={"0", "10"},
                   save_answers=answers)
    cal = res["calibration"]
    assert cal["answers"] == 8 and cal["turns"] == ["none", "so3"]  # 4 shapes, 2 turns
    assert cal["train_shapes"] == 2 and cal["match_hits"] == 8 * 5  # the 5 other shapes
    assert cal["match"]["slope"] > 0 and cal["ood_score"] == "mahalanobis"
    assert cal["match_top1_right"] == 1.0 and cal["match_top1_mean_probability"] > 0.5
    served = Calibration.from_manifest(Manifest.load(d / "manifest.json").calibration, d)
    assert served.match is not None and served.ood_threshold == cal["ood_threshold"]
    again = replay_calibration(answers)
    assert again["match"] == cal["match"] and again["ood_threshold"] == cal["ood_threshold"]


@pytest.mark.parametrize("name", ["tiny_classify", "tiny_segment"])
def test_votes_n_scores_the_answer_the_service_gives_for_votes_n(service_models_dir, psb_folder,
                                                                  seg_folder, tmp_path, name):
    """``evaluate --votes 2`` scores the service's ``votes=2`` answer (one job of 2 remeshings
    under the 2-vote temperature), not the mean of two one-vote answers, and its one-remeshing
    figure is the ``votes=1`` answer; with a 2-vote temperature far from the one-vote one the
    two rules differ, so the test can fail."""
    import dataclasses
    import shutil

    from evaluation.predict import predict_sample
    from remesh.manifest import Manifest
    from service.jobs import make_job, run_job
    from service.registry import ModelRegistry

    shutil.copytree(service_models_dir / name, tmp_path / name)
    path = tmp_path / name / "manifest.json"
    m = Manifest.load(path)
    dataclasses.replace(m, calibration={"temperature": 3.0,
                                        "temperature_by_votes": {"2": 0.25}}).save(path)
    e = ModelRegistry.load(tmp_path).resolve(m.task, name)
    folder = psb_folder if m.task == "classify" else seg_folder
    sample = read_dataset(folder)[1][0]
    row = predict_sample(e, sample, votes=2)

    def answer(seeds):
        a = run_job(make_job(e, e.task, sample.path.read_bytes(), sample.path.suffix[1:],
                             seeds=seeds, top_k=len(e.manifest.labels), raw=True,
                             probabilities=True)).answer
        if e.task == "classify":
            scores = {s["label"]: s["score"] for s in a.scores}
            return np.array([scores[n] for n in e.manifest.labels])
        return np.asarray(a.channel_probabilities)

    served, one = answer((0, 1)), answer((0,))
    np.testing.assert_allclose(row["voted"], served, atol=1e-6)
    np.testing.assert_allclose(row["outputs"][0], one, atol=1e-5)
    mean_of_singles = (one + answer((1,))) / 2
    assert np.abs(served - mean_of_singles).max() > 1e-3  # the old rule answered otherwise



def test_folds_score_each_model_on_its_own_held_out_source(service_models_dir, seg_folder,
                                                           tmp_path, capsys):
    """``--folds``: each fold's model on that fold's held-out shapes; per fold, mean, worst."""
    import shutil

    folds, models = tmp_path / "folds", tmp_path / "models"
    folds.mkdir()
    for fold, val in (("a", "body0"), ("b", "body1")):
        other = "body1" if val == "body0" else "body0"
        (folds / f"{fold}.json").write_text(json.dumps({"train": [other], "val": [val]}))
        shutil.copytree(service_models_dir / "tiny_segment", models / fold)
    out = tmp_path / "out"
    args = ["evaluate", str(models), str(seg_folder), "--folds", str(folds), "--votes", "2",
            "--workers", "1", "--out", str(out)]
    assert main(args) == 0
    printed = json.loads(capsys.readouterr().out)
    res = json.loads((out / "folds_eval.json").read_text())
    alone = {v: evaluate(service_models_dir / "tiny_segment", seg_folder, votes=2, workers=1,
                         progress=False, subset_ids={v}) for v in ("body0", "body1")}
    for fold, val in (("a", "body0"), ("b", "body1")):
        assert res["folds"][fold]["evaluated"] == 1
        for key in ("face_accuracy", "face_accuracy_voted"):
            assert res["folds"][fold][key] == pytest.approx(alone[val][key])
    for key in ("face_accuracy", "face_accuracy_voted"):
        vals = [res["folds"][f][key] for f in ("a", "b")]
        assert res["mean"][key] == pytest.approx(np.mean(vals))
        assert res["worst"][key]["value"] == pytest.approx(min(vals))
    assert printed["mean"] == res["mean"] and "fold_results" not in printed
    # a fold without its model, or a split beside the folds: a clear refusal
    shutil.rmtree(models / "b")
    assert main(args) == 2
    assert main([*args, "--split", str(folds / "a.json")]) == 2
