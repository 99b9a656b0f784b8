"""Training on tiny generated remeshed datasets: 2-step smoke run per task through the CLI,
checkpoint contents, resume, export round trip, label transfer and augmentation."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from model_export.data import (
    Augment,
    augmented_features,
    balanced_batches,
    jitter_parts,
    parse_remeshed_name,
    remeshed_face_labels,
    resolve_label_names,
)
from model_export.synthetic import sphere_levels
from remesh.batching import pad_face_ids
from remesh.features import hierarchy_features
from remesh.hierarchy import MeshHierarchy, build_hierarchy
from remesh.io import save_obj
from remesh.manifest import Manifest, sha256_file
from subdivnet.cli import main

CLASSES = ["round", "flat"]  # deliberately not alphabetical: the given order must be kept


def _make_dataset(root: Path, depth: int) -> dict[str, Path]:
    """4 shapes (2 per class) x 2 remeshings, raw meshes (OBJ) and face labels (1 = z<0, 2)."""
    data, raw, lab = root / "data", root / "raw", root / "labels"
    for d in (data, raw, lab):
        d.mkdir(parents=True, exist_ok=True)
    rows = []
    for i in range(4):
        cls = CLASSES[i % 2]
        stem = f"shape{i}"
        v, levels = sphere_levels(12, depth)
        v = v / np.linalg.norm(v, axis=1, keepdims=True)
        v = v * (np.array([1.0, 1.0, 0.4]) if cls == "flat" else 1.0)
        raw_v, raw_levels = sphere_levels(20, 1)
        raw_v = raw_v / np.linalg.norm(raw_v, axis=1, keepdims=True) * v.max(0)
        raw_f = raw_levels[1]
        save_obj(raw / f"{stem}.obj", raw_v, raw_f)
        labels = np.where(raw_v[raw_f].mean(1)[:, 2] < 0, 1, 2)
        np.savetxt(lab / f"{stem}.txt", labels, fmt="%d")
        for seed in range(2):
            jitter = np.random.default_rng(seed + 10 * i).normal(0, 0.01, v.shape)
            h = build_hierarchy(v + jitter, levels, raw_v, raw_f)
            h.save(data / f"{stem}_s{seed}.npz")
        rows.append((stem, cls))
    with open(root / "classes.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["id", "class"])
        w.writerows(rows)
    (root / "split.json").write_text(
        json.dumps({"train": ["shape0", "shape1", "shape2"], "val": ["shape3", "shape0"]})
    )
    return {"data": data, "raw": raw, "labels": lab, "csv": root / "classes.csv"}


@pytest.fixture(scope="module")
def ds2(tmp_path_factory):
    return _make_dataset(tmp_path_factory.mktemp("d2"), depth=2)


@pytest.fixture(scope="module")
def ds3(tmp_path_factory):
    return _make_dataset(tmp_path_factory.mktemp("d3"), depth=3)


def _run(ds, task, out, *extra):
    labels = ds["labels"] if task == "segment" else ds["csv"]
    argv = ["train", "--task", task, "--data", str(ds["data"]), "--labels", str(labels)]
    argv += ["--raw", str(ds["raw"]), "--out", str(out), "--epochs", "1", "--max-steps", "2"]
    argv += ["--batch-size", "4", *extra]
    assert main(argv) == 0
    return torch.load(out / "best.pt", weights_only=False)


def _check_outputs(out: Path) -> list[dict]:
    for f in ("best.pt", "last.pt", "log.csv", "curves.png"):
        assert (out / f).stat().st_size > 0, f
    with open(out / "log.csv") as fh:
        return list(csv.DictReader(fh))


def test_smoke_classify_then_export(ds2, tmp_path) -> None:
    out = tmp_path / "cls"
    ck = _run(ds2, "classify", out, "--label-names", ",".join(CLASSES))
    rows = _check_outputs(out)
    assert len(rows) == 1 and rows[0]["step"] == "2" and "val_vote_acc" in rows[0]
    assert ck["labels"] == CLASSES and ck["architecture"] == "vgg"
    assert ck["config"]["task"] == "classify" and ck["config"]["max_steps"] == 2
    assert ck["remesh"] == {"base_faces": 12, "depth": 2}  # no remesh_config.json in the folder
    assert main(["export", str(out / "best.pt"), str(tmp_path / "onnx")]) == 0
    m = Manifest.load(tmp_path / "onnx" / "manifest.json")
    assert m.task == "classify" and m.labels == CLASSES and m.depth == 2
    assert m.metrics["parity"]["max_abs_diff"] <= 1e-4
    assert m.metrics["val_vote_acc"] == ck["metrics"]["val_vote_acc"]
    assert m.sha256 == sha256_file(tmp_path / "onnx" / "model.onnx")
    assert [t.name for t in m.inputs] == ["feats", "mask", "nbr0", "nbr1", "nbr2"]
    assert m.base_faces == 12 and m.outputs[0].shape == ["B", 2]
    # remeshes that do not record the fold retry were made before it: served without it
    assert m.remesh["fold_retry"] is False and m.base_faces_max == 30
    # the exported model reproduces the checkpoint's torch model on a remeshed file
    from model_export.data import collate
    from model_export.export import load_checkpoint_model, make_session, run_onnx

    net, _ = load_checkpoint_model(out / "best.pt")
    h = MeshHierarchy.load(ds2["data"] / "shape1_s0.npz")
    item = {"h": h, "feats": hierarchy_features(h), "target": 0, "shape": "shape1", "seed": 0}
    args, _, _ = collate([item], net.input_names, "classify")
    with torch.no_grad():
        ref = net(*args).numpy()
    got = run_onnx(
        make_session(tmp_path / "onnx" / "model.onnx"),
        {n: a.numpy() for n, a in zip(net.input_names, args, strict=True)},
    )
    np.testing.assert_allclose(got, ref, atol=1e-4)


def test_smoke_segment(ds3, tmp_path) -> None:
    out = tmp_path / "seg"
    settings = {"base_faces": 12, "work_faces": 500, "max_base_growth": 2.0}
    (ds3["data"] / "remesh_config.json").write_text(json.dumps(settings))
    ck = _run(ds3, "segment", out, "--split", str(ds3["data"].parent / "split.json"))
    assert ck["remesh"] == {**settings, "depth": 3}  # the remesher's settings, kept for serving
    rows = _check_outputs(out)
    assert ck["label_ids"] == [1, 2] and ck["labels"] == ["1", "2"]
    assert ck["architecture"] == "deeplabv3plus"
    assert 0.0 <= float(rows[0]["val_acc"]) <= 1.0
    assert 0.0 <= float(rows[0]["val_raw_vote_acc"]) <= 1.0


@pytest.mark.parametrize("loss", ["supcon", "triplet"])
def test_smoke_embed(ds2, tmp_path, loss) -> None:
    out = tmp_path / loss
    ck = _run(ds2, "embed", out, "--loss", loss, "--embedding-dim", "16")
    rows = _check_outputs(out)
    assert ck["labels"] == sorted(CLASSES)  # default order: sorted class names
    assert "val_map" in rows[0] and ck["model_kwargs"]["embedding_dim"] == 16


def test_resume_continues_history(ds2, tmp_path) -> None:
    out = tmp_path / "res"
    _run(ds2, "classify", out)
    argv = ["train", "--task", "classify", "--data", str(ds2["data"]), "--labels", str(ds2["csv"])]
    argv += ["--out", str(out), "--epochs", "2", "--max-steps", "4", "--batch-size", "4"]
    argv += ["--resume"]
    assert main([*argv, str(out / "last.pt")]) == 0
    last = torch.load(out / "last.pt", weights_only=False)
    assert [r["epoch"] for r in last["history"]] == [1, 2]
    assert last["step"] == 4
    assert len(_check_outputs(out)) == 2


def test_remeshed_face_labels_on_itself() -> None:
    """Raw mesh == finest level: every remeshed face gets its own label."""
    v, levels = sphere_levels(20, 1)
    h = build_hierarchy(v, levels)
    lab = np.arange(len(levels[1])) % 5
    np.testing.assert_array_equal(remeshed_face_labels(h, v, levels[1], lab), lab)
    with pytest.raises(ValueError):
        remeshed_face_labels(h, v, levels[1], lab[:-1])


def test_augmentation(ds2) -> None:
    h = MeshHierarchy.load(next(Path(ds2["data"]).glob("*.npz")))
    np.testing.assert_allclose(augmented_features(h, None, None), hierarchy_features(h), atol=1e-6)
    rng = np.random.default_rng(0)
    a = augmented_features(h, rng, Augment(0.1, rotate=True))
    assert a.shape == (13, len(h.faces[-1])) and np.isfinite(a).all()
    # the interior angles (rows 1..3) survive rotations; scaling changes the face areas
    b = augmented_features(h, np.random.default_rng(1), Augment(0.0, rotate=True))
    np.testing.assert_allclose(
        np.sort(b[1:4], 0), np.sort(hierarchy_features(h)[1:4], 0), atol=1e-5
    )
    assert not np.allclose(a[0], hierarchy_features(h)[0])


def _two_spheres(depth: int = 2) -> MeshHierarchy:
    """Two disjoint spheres, the second 3 to the right and half the size, as a remesh of a
    two-part upload: each level's faces in block child order over both bases."""
    v, levels = sphere_levels(20, depth)
    n0 = len(levels[0])
    both = [
        np.concatenate(
            [f.reshape(4**d, n0, 3), f.reshape(4**d, n0, 3) + len(v)], axis=1
        ).reshape(-1, 3)
        for d, f in enumerate(levels)
    ]
    return build_hierarchy(np.concatenate([v, 0.5 * v + [3.0, 0.0, 0.0]]), both)


def test_part_jitter_moves_each_part_rigidly_on_its_own() -> None:
    one = build_hierarchy(*sphere_levels(20, 2))
    np.testing.assert_array_equal(jitter_parts(one, np.random.default_rng(0), 0.2, 0.1),
                                  one.vertices)
    h = _two_spheres()
    half = len(h.vertices) // 2
    parts = [slice(0, half), slice(half, None)]
    diag = np.linalg.norm(h.vertices.max(0) - h.vertices.min(0))
    # shift only: every vertex of a part moves by the same vector, the parts by different ones
    moved = jitter_parts(h, np.random.default_rng(1), 0.0, 0.05) - h.vertices
    shifts = [moved[p].mean(0) for p in parts]
    for p, t in zip(parts, shifts, strict=True):
        np.testing.assert_allclose(moved[p], np.broadcast_to(t, moved[p].shape), atol=1e-12)
    assert np.linalg.norm(shifts[0] - shifts[1]) > 1e-3 * diag
    assert max(np.abs(t).max() for t in shifts) < 0.05 * 5 * diag
    # scale only: per part and axis an affine map x -> a x + b, with a different a per part
    v = jitter_parts(h, np.random.default_rng(2), 0.2, 0.0)
    gains = []
    for p in parts:
        for k in range(3):
            a, b = np.polyfit(h.vertices[p, k], v[p, k], 1)
            np.testing.assert_allclose(a * h.vertices[p, k] + b, v[p, k], atol=1e-9)
            gains.append(a)
    assert np.ptp(gains[:3]) > 1e-3 and not np.allclose(gains[:3], gains[3:])


def test_part_jitter_in_the_augmentation_is_drawn_last() -> None:
    """With part jitter on, a one-part remesh gets exactly the augmentation it got without;
    a two-part one gets other features, finite, of the same shape."""
    jit = Augment(0.1, rotate=True, part_scale_std=0.1, part_shift_std=0.02)
    plain = Augment(0.1, rotate=True)
    one = build_hierarchy(*sphere_levels(20, 2))
    np.testing.assert_array_equal(
        augmented_features(one, np.random.default_rng(3), jit),
        augmented_features(one, np.random.default_rng(3), plain),
    )
    two = _two_spheres()
    a = augmented_features(two, np.random.default_rng(3), jit)
    b = augmented_features(two, np.random.default_rng(3), plain)
    assert a.shape == b.shape == (13, len(two.faces[-1])) and np.isfinite(a).all()
    assert not np.allclose(a, b)


def test_label_order_and_names() -> None:
    assert resolve_label_names(["b", "a", "b"]) == ["a", "b"]
    assert resolve_label_names(["b", "a"], ["b", "a"]) == ["b", "a"]
    with pytest.raises(ValueError):
        resolve_label_names(["c"], ["a", "b"])
    assert parse_remeshed_name("x/foo_bar_s12.npz") == ("foo_bar", 12)
    with pytest.raises(ValueError):
        parse_remeshed_name("foo.npz")


def test_balanced_batches_have_positives() -> None:
    classes = [0] * 5 + [1] * 5 + [2] * 5
    for batch in balanced_batches(classes, 6, np.random.default_rng(0)):
        got = [classes[i] for i in batch]
        assert len(batch) == 6 and all(got.count(c) >= 2 for c in set(got))


def _mixed_items(task: str, depth: int = 3) -> list[dict]:
    """Six items of bases 12, 160 and 40, two of each, classes 0/1, face labels by z."""
    items = []
    for k, n in enumerate([12, 160, 40, 12, 160, 40]):
        v, levels = sphere_levels(n, depth)
        v = v / np.linalg.norm(v, axis=1, keepdims=True) * (1.0 + 0.1 * k)
        h = build_hierarchy(v, levels, v, levels[-1])
        target = (v[h.faces[-1]].mean(1)[:, 2] > 0).astype(np.int64) if task == "segment" else k % 2
        items.append({"h": h, "feats": hierarchy_features(h), "target": target,
                      "shape": f"s{k}", "seed": 0})
    return items


def _per_item(out: torch.Tensor, meta: list[dict], task: str) -> list[torch.Tensor]:
    """Each item's output: its row (classify / embed) or its own faces (segment)."""
    if task != "segment":
        return list(out)
    return [out[m["row"]][:, torch.from_numpy(pad_face_ids(
        np.arange(len(m["h"].faces[-1])), m["h"].base_faces, m["n"], m["offset"]))]
        for m in meta]


@pytest.mark.parametrize("arch", ["vgg", "vgg-embed", "unet", "deeplabv3plus"])
@pytest.mark.parametrize("mode", ["eval", "train"])
def test_packed_batch_gives_the_padded_outputs_and_gradients(arch, mode) -> None:
    from model_export.data import collate
    from model_export.networks import build_network

    task = {"vgg": "classify", "vgg-embed": "embed"}.get(arch, "segment")
    kw = {"embedding_dim": 16} if task == "embed" else {"n_classes": 2}
    items = _mixed_items(task)
    res = {}
    for packed in (False, True):
        torch.manual_seed(0)
        net = build_network(arch, depth=3, **kw).double()  # float64: exact up to sum order
        net.train(mode == "train")  # train: masked BN statistics over the batch's real faces
        if hasattr(net, "drop"):
            net.drop.p = 0.0  # dropout draws differ between layouts
        args, _, meta = collate(items, net.input_names, task, packed=packed)
        args[0] = args[0].double()
        out = net(*args)
        # the same loss in both layouts: fixed random weights on each item's outputs
        per = _per_item(out, meta, task)
        gen = torch.Generator().manual_seed(1)
        loss = sum((o * torch.randn(o.shape, generator=gen, dtype=o.dtype)).sum() for o in per)
        loss.backward()
        grads = {k: p.grad.clone() for k, p in net.named_parameters() if p.grad is not None}
        res[packed] = ([o.detach().numpy() for o in per], grads, args)
    (want, g_want, a_pad), (got, g_got, a_pack) = res[False], res[True]
    assert a_pack[0].shape[0] == 1 and a_pack[1].shape == (6, 12 + 160 + 40 + 12 + 160 + 40)
    assert a_pad[1].shape == (6, 160)  # padded to the largest base
    for w, g in zip(want, got, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-9, atol=1e-10)
    assert g_want.keys() == g_got.keys() and g_want
    for k in g_want:
        torch.testing.assert_close(g_got[k], g_want[k], rtol=1e-7, atol=1e-9)


HUMAN_SEG = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "human_seg"


@pytest.mark.data
@pytest.mark.skipif(not HUMAN_SEG.is_dir(), reason=f"{HUMAN_SEG} not present")
def test_human_seg_labels_and_two_steps(tmp_path) -> None:
    """Two real human_seg meshes: remesh (base 64, depth 2), transfer the face labels to the
    remeshed faces and back (>= 85% agree), and train a U-Net for 2 steps on them."""
    from remesh.config import RemeshConfig
    from remesh.io import load_path
    from remesh.pipeline import remesh_mesh

    names = sorted(p.stem for p in (HUMAN_SEG / "meshes").glob("*.obj"))[:2]
    data = tmp_path / "data"
    data.mkdir()
    for n in names:
        v, f = load_path(HUMAN_SEG / "meshes" / f"{n}.obj")
        lab = np.loadtxt(HUMAN_SEG / "face_labels" / f"{n}.txt", dtype=np.int64)
        h = remesh_mesh(v, f, RemeshConfig(base_faces=64, depth=2, seed=0)).hierarchy
        back = remeshed_face_labels(h, v, f, lab)[h.input_to_remeshed]
        assert (back == lab).mean() >= 0.85
        h.save(data / f"{n}_s0.npz")
    out = tmp_path / "run"
    argv = ["train", "--task", "segment", "--arch", "unet", "--data", str(data)]
    argv += ["--labels", str(HUMAN_SEG / "face_labels"), "--raw", str(HUMAN_SEG / "meshes")]
    argv += ["--out", str(out), "--epochs", "1", "--max-steps", "2", "--batch-size", "1"]
    assert main(argv) == 0
    ck = torch.load(out / "best.pt", weights_only=False)
    seen = set()
    for n in names:
        seen |= set(np.loadtxt(HUMAN_SEG / "face_labels" / f"{n}.txt", dtype=np.int64).tolist())
    assert len(seen) >= 2 and ck["label_ids"] == sorted(seen)  # the ids the files hold, sorted
    assert 0.0 <= ck["history"][-1]["val_raw_vote_acc"] <= 1.0


def test_overfits_four_shapes(ds2, tmp_path) -> None:
    """Training learns: a VGG classifier on the four tiny shapes (two round, two flat, two
    remeshings each), validated on those same shapes, ends at 100 % with and without voting,
    its loss down to a tenth of the first epoch's."""
    from model_export.config import TrainConfig
    from model_export.train import train

    split = tmp_path / "all.json"
    stems = [f"shape{i}" for i in range(4)]
    split.write_text(json.dumps({"train": stems, "val": stems}))
    cfg = TrainConfig(task="classify", data=str(ds2["data"]), labels=str(ds2["csv"]),
                      split=str(split), out=str(tmp_path / "run"), epochs=12, batch_size=4,
                      lr=3e-3, scale_std=0.0, seed=0)
    train(cfg)
    hist = torch.load(tmp_path / "run" / "last.pt", weights_only=False)["history"]
    assert len(hist) == 12
    assert hist[-1]["val_acc"] == 1.0 and hist[-1]["val_vote_acc"] == 1.0, hist[-1]
    assert hist[-1]["train_loss"] < 0.1 * hist[0]["train_loss"], hist


def test_learning_rate_schedule_golden_values() -> None:
    from model_export.config import TrainConfig
    from model_export.train import learning_rate

    cos = TrainConfig(lr=1e-3, epochs=4, schedule="cosine", warmup_epochs=1)
    got = [learning_rate(cos, s, 10) for s in (0, 4, 9, 10, 25, 39, 40)]
    # warm-up 1e-4 .. 1e-3 over epoch 1, then half a cosine over the 30 remaining steps
    want = [1e-4, 5e-4, 1e-3, 1e-3, 0.5e-3 * (1 + np.cos(np.pi * 0.5)), 0.0, 0.0]
    want[5] = 0.5e-3 * (1 + np.cos(np.pi * 29 / 30))
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    const = TrainConfig(lr=2e-3, epochs=3)
    assert {learning_rate(const, s, 7) for s in range(21)} == {2e-3}
    with pytest.raises(ValueError, match="schedule"):
        TrainConfig(schedule="linear")


def test_cosine_run_logs_decaying_lr(ds2, tmp_path) -> None:
    out = tmp_path / "cos"
    argv = ["train", "--task", "classify", "--data", str(ds2["data"]), "--labels", str(ds2["csv"])]
    argv += ["--out", str(out), "--epochs", "2", "--batch-size", "4", "--schedule", "cosine"]
    argv += ["--label-smoothing", "0.1", "--weight-decay", "0.01"]
    assert main(argv) == 0
    rows = _check_outputs(out)
    lrs = [float(r["lr"]) for r in rows]
    assert lrs[0] > lrs[1] > 0.0  # the last step of epoch 2 sits just before the end of the cosine


def test_init_embedder_from_classifier_trunk(ds2, tmp_path) -> None:
    from model_export.networks import build_network
    from model_export.train import load_matching_weights

    ck = _run(ds2, "classify", tmp_path / "cls")
    emb = build_network("vgg-embed", embedding_dim=16, depth=ck["model_kwargs"]["depth"])
    copied = load_matching_weights(emb, str(tmp_path / "cls" / "best.pt"))
    assert copied and all(k.startswith(("trunk.", "fc.")) for k in copied)
    assert not any(k.startswith("head.") for k in copied)  # 2-class head vs 16-d head
    for k in copied:
        torch.testing.assert_close(emb.state_dict()[k], ck["state_dict"][k])
    seg = build_network("unet", n_classes=3, depth=2)  # no name with the same shape
    with pytest.raises(ValueError, match="no weights match"):
        load_matching_weights(seg, str(tmp_path / "cls" / "best.pt"))
    # through the CLI: the embedder run starts from the classifier's trunk
    run = _run(ds2, "embed", tmp_path / "emb", "--init", str(tmp_path / "cls" / "best.pt"))
    assert run["config"]["init"].endswith("best.pt")


def test_export_rotations_needs_rotation_training(ds2, tmp_path) -> None:
    plain = tmp_path / "plain"
    _run(ds2, "classify", plain)
    with pytest.raises(ValueError, match="--rotate"):
        main(["export", str(plain / "best.pt"), str(tmp_path / "x"), "--rotations", "4"])
    rot = tmp_path / "rot"
    _run(ds2, "classify", rot, "--rotate")
    assert main(["export", str(rot / "best.pt"), str(tmp_path / "y"), "--rotations", "4"]) == 0
    assert Manifest.load(tmp_path / "y" / "manifest.json").rotations == 4
    # without --rotations: 1 (test_export_of_last_checkpoint_states_its_own_epoch's export)


def test_export_of_last_checkpoint_states_its_own_epoch(ds2, tmp_path) -> None:
    """A last.pt carries the best epoch's ``metrics``; its manifest must give its own epoch's."""
    from model_export.export import checkpoint_metrics

    out = tmp_path / "two"
    argv = ["train", "--task", "classify", "--data", str(ds2["data"]), "--labels", str(ds2["csv"])]
    argv += ["--out", str(out), "--epochs", "2", "--batch-size", "4"]
    assert main(argv) == 0
    last = torch.load(out / "last.pt", weights_only=False)
    own = checkpoint_metrics(last)
    assert own["epoch"] == 2 and own["step"] == last["step"] and "seconds" not in own
    best = torch.load(out / "best.pt", weights_only=False)
    assert checkpoint_metrics(best)["epoch"] == best["epoch"] + 1
    assert checkpoint_metrics(best)["val_vote_acc"] == best["metrics"]["val_vote_acc"]
    assert main(["export", str(out / "last.pt"), str(tmp_path / "onnx")]) == 0
    m = Manifest.load(tmp_path / "onnx" / "manifest.json")
    assert m.metrics["epoch"] == 2 and m.metrics["step"] == last["step"]
    assert m.rotations == 1 and m.frame == "input"  # the defaults, without --rotate / --frame
    # names given at export (parts named after training) replace the checkpoint's, as many
    names = [f"kind {i}" for i in range(len(m.labels))]
    assert main(["export", str(out / "last.pt"), str(tmp_path / "named"),
                 "--label-names", ",".join(names)]) == 0
    assert Manifest.load(tmp_path / "named" / "manifest.json").labels == names
    with pytest.raises(ValueError, match="label names"):
        main(["export", str(out / "last.pt"), str(tmp_path / "bad"), "--label-names", "one"])


def test_pca_frame_is_trained_in_and_exported_into_the_manifest(ds2, tmp_path) -> None:
    from model_export.config import TrainConfig
    from model_export.data import MeshDataset, Sample

    out = tmp_path / "pca"
    ck = _run(ds2, "classify", out, "--frame", "pca", "--rotate")
    assert ck["config"]["frame"] == "pca"
    assert main(["export", str(out / "best.pt"), str(tmp_path / "onnx")]) == 0
    assert Manifest.load(tmp_path / "onnx" / "manifest.json").frame == "pca"
    # without --frame: "input" (test_export_of_last_checkpoint_states_its_own_epoch's export)
    # the dataset's features are those of the frame (no augmentation on validation items)
    path = ds2["data"] / "shape1_s0.npz"
    h = MeshHierarchy.load(path)
    item = MeshDataset([Sample("shape1", 0, path, 0)], "classify", frame="pca")[0]
    np.testing.assert_array_equal(item["feats"], hierarchy_features(h, frame="pca"))
    with pytest.raises(ValueError, match="frame"):
        TrainConfig(frame="up")


def test_export_of_several_checkpoints_is_one_ensemble_model(ds2, tmp_path) -> None:
    """``subdivnet export A B OUT``: one model answering the mean of A's and B's probabilities
    (checked against both checkpoints' torch models), served by the registry and the job path
    like any classifier, with both members' training figures in the manifest."""
    from scipy.special import softmax

    from model_export.data import collate
    from model_export.export import load_checkpoint_model, make_session, run_onnx
    from service.jobs import make_job, run_job
    from service.registry import ModelRegistry

    runs = [tmp_path / f"m{s}" for s in range(2)]
    for s, out in enumerate(runs):
        _run(ds2, "classify", out, "--seed", str(s), "--frame", "pca", "--rotate")
    models = tmp_path / "models"
    cks = [str(r / "best.pt") for r in runs]
    assert main(["export", *cks, str(models / "ens"), "--name", "ens", "--rotations", "2"]) == 0
    m = Manifest.load(models / "ens" / "manifest.json")
    assert m.architecture == "ensemble" and m.task == "classify" and m.frame == "pca"
    assert m.rotations == 2 and [t.name for t in m.outputs] == ["logits", "features"]
    assert m.outputs[1].shape == ["B", 2 * 256]
    assert [r["checkpoint"] for r in m.metrics["members"]] == cks
    assert m.metrics["parity"]["argmax_agreement"] == 1.0
    h = MeshHierarchy.load(ds2["data"] / "shape1_s0.npz")
    item = {"h": h, "feats": hierarchy_features(h, frame="pca"), "target": 0, "shape": "shape1",
            "seed": 0}
    probs = []
    for ck in cks:
        net, _ = load_checkpoint_model(ck)
        args, _, _ = collate([item], net.input_names, "classify")
        with torch.no_grad():
            probs.append(softmax(net(*args).numpy(), axis=1))
    got = run_onnx(make_session(models / "ens" / "model.onnx"),
                   {n: a.numpy() for n, a in zip(net.input_names, args, strict=True)})
    np.testing.assert_allclose(softmax(got, axis=1), np.mean(probs, axis=0), atol=1e-5)
    entry = ModelRegistry.load(models).entries["ens"]
    data = (ds2["raw"] / "shape1.obj").read_bytes()
    answer = run_job(make_job(entry, "classify", data, "obj", top_k=2)).answer
    assert answer.label in CLASSES and len(answer.scores) == 2
    assert abs(sum(s["score"] for s in answer.scores) - 1) < 1e-4  # both classes: all the mass


def test_export_of_an_ensemble_refuses_unlike_checkpoints(ds2, tmp_path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    _run(ds2, "classify", a, "--label-names", ",".join(CLASSES))
    _run(ds2, "classify", b, "--label-names", ",".join(reversed(CLASSES)))
    with pytest.raises(ValueError, match="labels"):
        main(["export", str(a / "best.pt"), str(b / "best.pt"), str(tmp_path / "x")])
    seg = tmp_path / "seg"
    _run(ds2, "segment", seg, "--arch", "unet")
    with pytest.raises(ValueError, match="segment"):
        main(["export", str(a / "best.pt"), str(seg / "best.pt"), str(tmp_path / "y")])


def test_export_of_a_posterior_embedding_serves_embed_jobs(ds2, tmp_path) -> None:
    """``--posterior-embedding``: an embed model whose embedding is the class probability at unit
    length, one dimension per class, served by the embed job path."""
    from service.jobs import make_job, run_job
    from service.registry import ModelRegistry

    out = tmp_path / "cls"
    _run(ds2, "classify", out, "--label-names", ",".join(CLASSES))
    models = tmp_path / "models"
    argv = ["export", str(out / "best.pt"), str(models / "post"), "--name", "post",
            "--posterior-embedding"]
    assert main(argv) == 0
    m = Manifest.load(models / "post" / "manifest.json")
    assert m.task == "embed" and m.architecture == "ensemble" and m.embedding_dim == 2
    assert m.labels == CLASSES and m.outputs[0].shape == ["B", 2]
    entry = ModelRegistry.load(models).entries["post"]
    data = (ds2["raw"] / "shape1.obj").read_bytes()
    emb = np.asarray(run_job(make_job(entry, "embed", data, "obj")).answer.embedding)
    assert emb.shape == (2,) and np.all(emb >= 0) and abs(np.linalg.norm(emb) - 1) < 1e-5
