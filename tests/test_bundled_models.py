"""The models shipped in ``models/`` (what ``subdivnet serve`` loads with no options): each loads
and validates against its ONNX file, answers through the service pipeline, gets known shapes of
``../shared/data`` right (skipped, with the reason, where that folder is absent), and has a model
card with the figures of its ``evaluation.json``.

The known answers are validation shapes (``splits/``) that the model got right with margin when
these tests were written (one remeshing, seed 0, the API's default), through the same path as
``POST /v1/classify | segment | embed``."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from service_fixtures import mesh_bytes

from remesh.metrics import Calibration
from service.jobs import make_job, run_job
from service.registry import ModelRegistry

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
COSEG = ("coseg-aliens", "coseg-chairs", "coseg-vases")
SHIPPED = {"psb-classifier": "classify", "human-seg": "segment", "psb-embedder": "embed",
           "shapedb-classifier": "classify", "shapedb-embedder": "embed",
           "shapedb-posterior": "embed", "psb-parts": "segment",
           **{n: "segment" for n in COSEG}}
#: what a request without ``?model=`` gets (``service.registry.PREFERRED_DEFAULTS``; segment:
#: routed by the upload between the part models)
DEFAULTS = {"classify": "shapedb-classifier", "segment": "route", "embed": "shapedb-posterior"}
N_CLASSES = {"psb-classifier": 18, "shapedb-classifier": 69}
#: part models served by ``?model=`` only, out of the routing until they meet their bar
NOT_ROUTED = {"psb-parts"}
DATA = ROOT.parent / "shared" / "data"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"{DATA} (shared data) is absent")


@pytest.fixture(scope="module")
def registry() -> ModelRegistry:
    return ModelRegistry.load(MODELS)  # validates sha256, I/O names and the feature version


def test_the_everyday_object_models_are_served_by_default(registry) -> None:
    for task, name in DEFAULTS.items():
        if name == "route":
            assert [e.name for e in registry.segment_candidates()] == sorted(
                n for n, t in SHIPPED.items() if t == task and n not in NOT_ROUTED)
            continue
        entry = registry.resolve(task)
        assert entry.name == name and entry.task == task
    assert registry.defaults() == DEFAULTS  # what GET /v1/models says under `defaults`
    for name, task in SHIPPED.items():  # every other one by ?model=
        assert registry.resolve(task, name).name == name


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_answers_through_the_service_pipeline(registry, name) -> None:
    task = SHIPPED[name]
    e = registry.resolve(task, name)
    m = e.manifest
    data = mesh_bytes("obj", "sphere")
    out = run_job(make_job(e, task, data, "obj", seeds=(0,), top_k=3)).answer
    if task == "classify":
        assert out.label in m.labels and len(m.labels) == N_CLASSES[name]
        top3 = [s["score"] for s in out.scores]
        assert len(top3) == 3 and top3 == sorted(top3, reverse=True)
        assert out.scores[0]["label"] == out.label and out.votes == {out.label: 1}
        assert 0.0 < sum(top3) <= 1.0 + 1e-6  # the three largest of a softmax
    elif task == "segment":
        from remesh.io import load

        assert len(out.labels) == len(load(data, "obj")[1])
        assert set(out.labels) <= set(m.label_ids) == set(range(1, len(m.labels) + 1))
    else:
        emb = np.asarray(out.embedding)
        assert emb.shape == (m.embedding_dim,) and abs(np.linalg.norm(emb) - 1.0) < 1e-5


#: the later remesher features (``remesh.config.LATER_FEATURES``) each shipped model is served
#: with: those of the remesher its weights last trained on
SERVED_WITH = {
    "shapedb-classifier": {"fold_retry"},
    "psb-classifier": {"fold_retry"},
    "human-seg": {"fold_retry"},
    "psb-embedder": {"fold_retry", "tiny_edge_chart", "input_fold_retry"},
    "shapedb-embedder": {"fold_retry", "tiny_edge_chart", "input_fold_retry"},
    "shapedb-posterior": {"fold_retry", "tiny_edge_chart", "input_fold_retry"},
    **{n: {"fold_retry", "tiny_edge_chart", "input_fold_retry"} for n in ("psb-parts", *COSEG)},
}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_served_with_the_remesher_it_was_trained_on(registry, name) -> None:
    from remesh.config import LATER_FEATURES
    from service.remeshing import remesh_config

    m = registry.resolve(SHIPPED[name], name).manifest
    served = remesh_config(m)
    assert {f for f in LATER_FEATURES if getattr(served, f)} == SERVED_WITH[name]
    if "fold_retry" not in SERVED_WITH[name]:
        card = (MODELS / name / "README.md").read_text()
        assert "without the fold retry" in card


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_card_remeshes_as_the_model_is_served(registry, name) -> None:
    """The last ``subdivnet remesh`` of the card's Reproduce section (the remeshes the shipped
    weights last trained on) turns off exactly the later remesher features the model is served
    without (``remesh.config.LATER_FEATURES``), so following the card rebuilds its data."""
    from remesh.config import LATER_FEATURES
    from service.remeshing import remesh_config

    card = (MODELS / name / "README.md").read_text()
    reproduce = card.split("## Reproduce", 1)[1].split("\n## ", 1)[0]
    commands = re.findall(r"subdivnet remesh (?:[^\n]*\\\n)*[^\n]*", reproduce)
    assert commands, name
    served = remesh_config(registry.resolve(SHIPPED[name], name).manifest)
    for feature in LATER_FEATURES:
        flag = "--no-" + feature.replace("_", "-")
        assert (flag in commands[-1].split()) is (not getattr(served, feature)), (name, flag)


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_model_card_and_figures(name) -> None:
    d = MODELS / name
    card = (d / "README.md").read_text()
    for needed in ("## Reproduce", "## Known weaknesses", "research", "splits/"):
        assert needed in card, (name, needed)
    ev = json.loads((d / "evaluation.json").read_text())
    assert ev["model"] == name
    for failed, why in ev["failed"].items():  # only typed remesh errors the card names
        assert failed in card and why.split(":")[0].endswith("Error"), (name, failed, why)
    if SHIPPED[name] == "classify":
        assert f"{100 * ev['accuracy_voted']:.1f}%" in card
    elif SHIPPED[name] == "segment":
        assert f"{100 * ev['face_accuracy_voted']:.1f}%" in card
    else:
        assert f"{ev['single']['map']:.3f}" in card and f"{ev['voted']['nn']:.3f}" in card
    assert (d / "training_log.csv").stat().st_size > 0 and (d / "curves.png").stat().st_size > 0


def _answer(registry, name: str, path: Path):
    e = registry.resolve(SHIPPED[name], name)
    return run_job(make_job(e, e.task, path.read_bytes(), path.suffix[1:])).answer


#: psb validation shapes -> their class (each classified right with p >= 0.93)
PSB_KNOWN = {"52": "Glasses", "346": "Bearing", "211": "Plier", "232": "Fish", "187": "Hand",
             "100": "Ant", "118": "Chair", "389": "FourLeg", "175": "Teddy"}


@needs_data
def test_classifier_known_answers(registry) -> None:
    got = {i: _answer(registry, "psb-classifier", DATA / "psb" / "meshes" / f"{i}.off")
           for i in PSB_KNOWN}
    assert {i: a.label for i, a in got.items()} == PSB_KNOWN
    assert min(a.scores[0]["score"] for a in got.values()) > 0.5


#: shapedb validation shapes (their class is the id's prefix), each classified right with
#: confidence >= 0.7 as uploaded and under three seeded SO(3) turns when written
SHAPEDB_KNOWN = ["Chess__m1614", "Drum__D00308", "Fish__D00251", "HumanHead__D00106",
                 "Humanoid__m259", "RoundTable__D00344", "Bookset__D01009", "Hand__D01041"]


def _turned(path: Path, seed: int) -> tuple[bytes, str]:
    """The mesh at ``path`` turned by a uniform random rotation seeded by ``seed`` (PLY)."""
    from remesh.features import random_rotation
    from remesh.io import export_bytes, load_path

    v, f = load_path(path)
    r = random_rotation(np.random.default_rng(seed), "so3")
    return export_bytes(v @ r.T, f, "ply"), "ply"


@needs_data
def test_shapedb_classifier_known_answers_in_any_orientation(registry) -> None:
    e = registry.resolve("classify", "shapedb-classifier")
    assert e.manifest.frame == "pca"
    for sid in SHAPEDB_KNOWN:
        path = DATA / "shapedb" / "meshes" / f"{sid}.ply"
        for seed in (None, 7):
            data, kind = (path.read_bytes(), "ply") if seed is None else _turned(path, seed)
            ans = run_job(make_job(e, "classify", data, kind)).answer
            assert ans.label == sid.split("__")[0], (sid, seed, ans.label)
            assert ans.confidence > 0.5 and ans.in_distribution, (sid, seed)


#: pairs of validation shapes of one class: each is the other's nearest neighbour among all
#: twelve, as uploaded and when the queries are turned. psb: cosine 0.84-0.98 within a pair, at
#: most 0.43 to any other, as uploaded; shapedb: 0.90-0.96 within a pair, at most 0.69 to any
#: other (Chess and HumanHead), as uploaded and turned, when written
KNOWN_PAIRS = {
    "psb-embedder": [("52", "47"), ("239", "232"), ("211", "204"), ("100", "95"), ("389", "397"),
                     ("187", "190")],
    "shapedb-embedder": [("Glasses__D00050", "Glasses__D00507"), ("Chess__D01138", "Chess__m1614"),
                         ("HumanHead__D00106", "HumanHead__m370"),
                         ("Humanoid__m242", "Humanoid__m244"), ("Drum__D00308", "Drum__D00596"),
                         ("Fish__D00251", "Fish__D00535")],
    # class posteriors: 0.68-1.00 within a pair, at most 0.33 to any other, when written
    "shapedb-posterior": [("Glasses__D00050", "Glasses__D00507"),
                          ("Chess__D01138", "Chess__D01145"),
                          ("HumanHead__D00106", "HumanHead__D00313"),
                          ("Drum__D00308", "Drum__D00383"), ("Fish__D00251", "Fish__D00535"),
                          ("Hand__D01020", "Hand__D01022")],
}
MESH_PATH = {"psb-embedder": "psb/meshes/{}.off", "shapedb-embedder": "shapedb/meshes/{}.ply",
             "shapedb-posterior": "shapedb/meshes/{}.ply"}


@needs_data
@pytest.mark.parametrize("name", sorted(KNOWN_PAIRS))
@pytest.mark.parametrize("seed", [None, 7])
def test_embedder_known_neighbours(registry, name, seed) -> None:
    """Each of six same-class pairs finds its partner first among the twelve, also when every
    query is turned by a random SO(3) rotation (the gallery as uploaded)."""
    e = registry.resolve("embed", name)
    assert e.manifest.frame == "pca" and e.manifest.rotations == 4  # the sign flips of the frame
    pairs = KNOWN_PAIRS[name]
    ids = [i for pair in pairs for i in pair]
    paths = [DATA / MESH_PATH[name].format(i) for i in ids]
    stored = [_answer(registry, name, p) for p in paths]
    gallery = np.stack([a.embedding for a in stored])  # [12, E]
    assert sum(a.in_distribution is False for a in stored) <= 1  # real shapes: few false alarms
    if seed is None:
        queries = gallery
    else:
        queries = np.stack([run_job(make_job(e, "embed", *_turned(p, seed + k))).answer.embedding
                            for k, p in enumerate(paths)])
    sims = queries @ gallery.T
    np.fill_diagonal(sims, -np.inf)  # a shape is not its own neighbour
    nearest = {ids[k]: ids[int(sims[k].argmax())] for k in range(len(ids))}
    partner = {a: b for a, b in pairs} | {b: a for a, b in pairs}
    assert nearest == partner
    # the hits as a search answers them: the partner first, with the highest match probability
    cal = Calibration.from_manifest(e.manifest.calibration, e.path.parent)
    for k in range(len(ids)):
        probs = cal.match_probabilities(np.sort(sims[k][np.isfinite(sims[k])])[::-1])
        assert probs[0] == max(probs) and probs[0] > probs[1], (name, ids[k], probs[:2])


#: cross-fitted reliability error of each embedder's match probabilities over the top 10 hits
#: (the first hits alone are a few hundred answers: they are held to their noise floor);
#: psb-embedder's near-certain hits leave its logistic tails off (its card: 0.051 when fitted),
#: and so do shapedb-posterior's, whose cosines crowd near 0 and 1 (its card: 0.056)
MATCH_BAR = {"shapedb-embedder": 0.05, "psb-embedder": 0.06, "shapedb-posterior": 0.06}
#: the embedders that got their features output after they had filled galleries
FEATURES_ADDED_LATER = {"shapedb-embedder", "psb-embedder"}


@pytest.mark.parametrize("name", sorted(MATCH_BAR))
def test_embedders_flag_degenerate_inputs_and_calibrate_their_hits(registry, name) -> None:
    """An embedder's answers say when an upload is unlike its training shapes (its hidden
    features: the embedding itself cannot tell), and its hits carry a match probability as
    reliable as the noise allows, fitted on the hits a search shows."""
    from remesh.io import export_bytes

    e = registry.resolve("embed", name)
    cal = e.manifest.calibration
    assert cal["ood_score"] == "mahalanobis" and cal["false_alarm_rate"] <= 0.05
    assert cal["fitted_on"].startswith("single answers") and cal["turns"] == ["none", "so3"]
    assert "features" in [o.name for o in e.manifest.outputs]
    if name in FEATURES_ADDED_LATER:  # its galleries, filled before the features, stay valid
        assert e.manifest.output_sha256
    assert cal["match_ece_top10_cross_fitted"] <= MATCH_BAR[name], cal
    assert cal["match_ece_top1_p_value_by_shape"] >= 0.05, cal  # not beyond its noise floor
    assert abs(cal["match_top1_mean_probability"] - cal["match_top1_right"]) <= 0.05
    for what, (v, f) in _degenerate().items():
        data = export_bytes(v.astype(np.float64), f, "ply")
        assert run_job(make_job(e, "embed", data, "ply")).answer.in_distribution is False, what


#: human_seg validation meshes of the held-out source (FAUST, ``splits/human_seg_by_source.json``)
#: and the least share of their faces labelled right, as uploaded and turned (0.936 / 0.909 when
#: written, one remeshing)
HUMAN_KNOWN = {"faust__tr_reg_043": 0.92, "faust__tr_reg_017": 0.89}


@needs_data
@pytest.mark.parametrize("name", sorted(HUMAN_KNOWN))
@pytest.mark.parametrize("seed", [None, 7])
def test_segmenter_known_answers_in_any_orientation(registry, name, seed) -> None:
    path = DATA / "human_seg" / "meshes" / f"{name}.obj"
    data, kind = (path.read_bytes(), "obj") if seed is None else _turned(path, seed)
    e = registry.resolve("segment", "human-seg")
    assert e.manifest.frame == "pca"
    ans = run_job(make_job(e, "segment", data, kind)).answer
    truth = np.loadtxt(DATA / "human_seg" / "face_labels" / f"{name}.txt", dtype=np.int64)
    labels = np.asarray(ans.labels)
    assert labels.shape == truth.shape
    assert (labels == truth).mean() >= HUMAN_KNOWN[name]
    assert set(labels.tolist()) == set(truth.tolist()) == set(range(1, 9))  # every part found


#: COSEG validation meshes (``splits/coseg_<set>.json``) and the least share of their faces
#: labelled right by one remeshing, as uploaded and turned (when written: vases 0153 0.982 /
#: 0.982, 0044 0.990 / 0.990; aliens 66 0.985 / 0.937, 147 0.987 / 0.861; chairs 0154 0.998 /
#: 0.996, 0209 0.988 / 0.988)
COSEG_KNOWN = {("coseg-vases", "0153"): 0.95, ("coseg-vases", "0044"): 0.95,
               ("coseg-aliens", "66"): 0.90, ("coseg-aliens", "147"): 0.82,
               ("coseg-chairs", "0154"): 0.96, ("coseg-chairs", "0209"): 0.95}


@needs_data
@pytest.mark.parametrize(("name", "stem"), sorted(COSEG_KNOWN))
@pytest.mark.parametrize("seed", [None, 7])
def test_coseg_known_answers_in_any_orientation(registry, name, stem, seed) -> None:
    folder = DATA / "coseg" / name.removeprefix("coseg-")
    path = folder / "meshes" / f"{stem}.obj"
    data, kind = (path.read_bytes(), "obj") if seed is None else _turned(path, seed)
    e = registry.resolve("segment", name)
    ans = run_job(make_job(e, "segment", data, kind)).answer
    truth = np.loadtxt(folder / "face_labels" / f"{stem}.txt", dtype=np.int64)
    assert (np.asarray(ans.labels) == truth).mean() >= COSEG_KNOWN[name, stem]
    assert ans.label_names == {str(i): n for i, n in zip(e.manifest.label_ids,
                                                        e.manifest.labels, strict=True)}


def _degenerate() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Inputs that mean nothing to a model trained on real shapes."""
    import trimesh

    sphere = trimesh.creation.icosphere(3)
    box = trimesh.creation.box()
    rng = np.random.default_rng(0)
    blob = sphere.vertices * (1 + 0.5 * rng.random((len(sphere.vertices), 1)))
    return {
        "one triangle": (np.eye(3), np.array([[0, 1, 2]])),
        "sphere": (np.asarray(sphere.vertices), np.asarray(sphere.faces)),
        "box": (np.asarray(box.vertices), np.asarray(box.faces)),
        "noise blob": (blob, np.asarray(sphere.faces)),
    }


#: cross-fitted ECE of each calibrated model's default answers (issue bar 0.05)
ECE_BAR = {"psb-classifier": 0.05, "human-seg": 0.05, "shapedb-classifier": 0.05,
           "psb-parts": 0.05, **{n: 0.05 for n in COSEG}}


@pytest.mark.parametrize("name", ["psb-classifier", "human-seg", "shapedb-classifier",
                                  "psb-parts", *COSEG])
def test_degenerate_inputs_are_flagged_and_real_shapes_are_not(registry, name) -> None:
    """Calibrated models say when an upload is unlike what they know: a lone triangle, a plain
    sphere or box and a noise blob come back ``in_distribution: false``."""
    from remesh.io import export_bytes

    e = registry.resolve(SHIPPED[name], name)
    cal = e.manifest.calibration
    assert cal["ood_score"] == "mahalanobis" and cal["false_alarm_rate"] <= 0.05
    # fitted on the service's default answers (one remeshing), as uploaded and turned; the
    # honest figure is the cross-fitted one, and it is read against its noise floor
    assert cal["fitted_on"].startswith("single answers") and cal["turns"] == ["none", "so3"]
    assert sorted(cal["temperature_by_votes"]) == ["2", "3", "4"]  # votes=2.. get their own T
    assert 0.0 < cal["ece_noise_floor"] < cal["ece_voted_noise_floor"]
    assert cal["ece_after_cross_fitted"] <= ECE_BAR[name]
    for what, (v, f) in _degenerate().items():
        data = export_bytes(v.astype(np.float64), f, "ply")
        ans = run_job(make_job(e, e.task, data, "ply", seeds=(0, 1))).answer
        assert ans.in_distribution is False, (name, what)
        assert 0.0 < ans.confidence <= 1.0


def _soup(seed: int) -> bytes:
    """500 random triangles on 300 Gaussian points (a triangle soup), as PLY."""
    from remesh.io import export_bytes

    rng = np.random.default_rng(seed)
    v, f = rng.normal(size=(300, 3)), rng.integers(0, 300, size=(500, 3))
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    return export_bytes(v, f, "ply")


@pytest.mark.parametrize(("seed", "name"), list(enumerate(sorted(SHIPPED))))
def test_every_model_flags_triangle_soups(registry, seed, name) -> None:
    """#30: the README's promise (a noise blob is out of distribution) for every shipped model:
    a triangle soup (the three seeds in turn over the models) is flagged, and the report says
    why (its surface share; test_repair checks the share of all three soups)."""
    e = registry.resolve(SHIPPED[name], name)
    out = run_job(make_job(e, e.task, _soup(seed % 3), "ply"))
    assert out.answer.in_distribution is False, (name, seed)
    assert out.report.surface_share < 0.05


def test_no_part_model_for_what_none_of_them_knows(registry) -> None:
    """The default segmentation gives no parts to a lone triangle, a sphere, a box, a noise
    blob or a triangle soup: 422 no-part-model, every candidate's score beyond its threshold."""
    from remesh.errors import NoPartModelError
    from remesh.io import export_bytes
    from service.jobs import RouteCandidate

    cands = tuple(RouteCandidate(e.name, str(e.path), e.manifest)
                  for e in registry.segment_candidates())
    inputs = {k: export_bytes(v.astype(np.float64), f, "ply") for k, (v, f) in
              _degenerate().items()} | {"soup": _soup(0)}
    for what, data in inputs.items():
        job = make_job(registry.entries[cands[0].model], "segment", data, "ply",
                       candidates=cands)
        with pytest.raises(NoPartModelError) as err:
            run_job(job)
        ratios = [c["ood_ratio"] for c in err.value.routing["candidates"]]
        if None in ratios or what == "soup":  # no surface (a soup, a lone triangle): none scored
            assert ratios == [None] * len(cands) and "triangle soup" in str(err.value), what
            continue
        assert min(ratios) > 1.0 and ratios == sorted(ratios), what


@needs_data
def test_real_shapes_are_in_distribution(registry) -> None:
    flags = [_answer(registry, "psb-classifier", DATA / "psb" / "meshes" / f"{i}.off")
             .in_distribution for i in PSB_KNOWN]
    assert sum(flags) >= len(flags) - 1  # at most one false alarm among nine known shapes


def test_a_model_whose_calibration_statistics_are_gone_is_refused(tmp_path) -> None:
    """The registry checks ``ood.npz`` against the manifest's sha256 at load: a missing or
    replaced file stops the model at start, not as a failed answer later."""
    import shutil

    from remesh.manifest import ManifestError
    from service.registry import _validate

    d = tmp_path / "psb-classifier"
    shutil.copytree(MODELS / "psb-classifier", d)
    m = ModelRegistry.load(MODELS).entries["psb-classifier"].manifest
    _validate("psb-classifier", m, d / "model.onnx", m.feature_version)  # as shipped: fine
    np.savez(d / "ood.npz", mean=np.zeros(3), precision=np.eye(3))
    with pytest.raises(ManifestError, match="ood.npz"):
        _validate("psb-classifier", m, d / "model.onnx", m.feature_version)
    (d / "ood.npz").unlink()
    with pytest.raises(ManifestError, match="ood.npz"):
        _validate("psb-classifier", m, d / "model.onnx", m.feature_version)


def test_a_calibration_that_needs_features_the_model_lacks_is_refused(tmp_path) -> None:
    """An embedder's flag is scored on its ``features`` output: a manifest whose calibration
    asks for it on a file without it stops at load, not as a failed answer later."""
    import dataclasses
    import shutil

    from remesh.manifest import ManifestError
    from service.registry import _validate

    d = tmp_path / "shapedb-embedder"
    shutil.copytree(MODELS / "shapedb-embedder", d)
    m = ModelRegistry.load(MODELS).entries["shapedb-embedder"].manifest
    bare = dataclasses.replace(m, outputs=[o for o in m.outputs if o.name != "features"])
    with pytest.raises(ManifestError, match="features"):
        _validate("shapedb-embedder", bare, d / "model.onnx", m.feature_version)


@pytest.mark.export
def test_shapedb_posterior_reexports_bit_for_bit_from_its_checkpoints(tmp_path) -> None:
    """The card's Reproduce: its four committed member checkpoints export to the shipped file."""
    from model_export.export import export_ensemble
    from remesh.manifest import Manifest, sha256_file

    shipped = Manifest.load(MODELS / "shapedb-posterior" / "manifest.json")
    members = [r["checkpoint"] for r in shipped.metrics["members"]]
    assert all((ROOT / p).is_file() for p in members), members
    m = export_ensemble([ROOT / p for p in members], tmp_path / "p", name="shapedb-posterior",
                        rotations=shipped.rotations, task="embed")
    assert m.sha256 == shipped.sha256 == sha256_file(MODELS / "shapedb-posterior" / "model.onnx")
    assert m.remesh == shipped.remesh and m.labels == shipped.labels


#: psb validation shapes (``splits/psb.json``) -> their class and the least share of their
#: faces ``psb-parts`` labels right, in the class's own part set, as uploaded and turned
PSB_PARTS_KNOWN = {"21": ("Cup", 0.95), "95": ("Ant", 0.75), "47": ("Glasses", 0.9)}


@needs_data
@pytest.mark.parametrize("stem", sorted(PSB_PARTS_KNOWN))
def test_psb_parts_answers_in_the_class_set_and_stays_out_of_the_routing(registry, stem):
    """``psb-parts`` answers by ``?model=`` in one class's set (``part_set``, that class's own
    label ids and the names of ``part_names.json``), in any orientation; below its bar it is
    not a routing candidate (``routed: false``), so the default segmentation never picks it."""
    from remesh.features import random_rotation
    from remesh.io import export_bytes, load_path

    assert "psb-parts" not in [e.name for e in registry.segment_candidates()]
    names = json.loads((DATA / "psb" / "part_names.json").read_text())
    cls, least = PSB_PARTS_KNOWN[stem]
    e = registry.resolve("segment", "psb-parts")
    v, f = load_path(DATA / "psb" / "meshes" / f"{stem}.off")
    truth = np.loadtxt(DATA / "psb" / "face_labels" / f"{stem}.txt", dtype=np.int64)
    for turn in (None, 7):
        vv = v if turn is None else v @ random_rotation(np.random.default_rng(turn), "so3").T
        ans = run_job(make_job(e, "segment", export_bytes(vv, f, "ply"), "ply")).answer
        assert ans.part_set["name"] == cls, turn
        assert (np.asarray(ans.labels) == truth).mean() >= least, turn
        want = names[cls] if isinstance(names[cls], dict) else dict(enumerate(names[cls], 1))
        assert {int(k): n for k, n in ans.label_names.items()} == {int(k): n
                                                                   for k, n in want.items()}


@needs_data
@pytest.mark.parametrize(("name", "stem"), [("shapedb-classifier", None), ("coseg-chairs", "0154")])
def test_evaluate_scores_the_served_answers_of_a_calibrated_model(registry, name, stem) -> None:
    """``evaluate``'s per-shape job on a shipped, calibrated model (temperatures per vote
    count, the mahalanobis flag): its one-remeshing answer is the service's ``votes=1``
    answer and its voted one the service's ``votes=2`` answer."""
    from evaluation.predict import predict_sample, read_dataset

    e = registry.resolve(SHIPPED[name], name)
    folder = DATA / "shapedb" if stem is None else DATA / "coseg" / "chairs"
    samples = read_dataset(folder)[1]
    s = samples[0] if stem is None else next(x for x in samples if x.id == stem)
    row = predict_sample(e, s, votes=2)
    assert "error" not in row, row.get("error")

    def served(seeds):
        a = run_job(make_job(e, e.task, s.path.read_bytes(), s.path.suffix[1:], seeds=seeds,
                             top_k=len(e.manifest.labels), raw=True,
                             probabilities=True)).answer
        if e.task == "classify":
            return np.array([{x["label"]: x["score"] for x in a.scores}[n]
                             for n in e.manifest.labels])
        return np.asarray(a.channel_probabilities)

    np.testing.assert_allclose(row["outputs"][0], served((0,)), atol=1e-5)
    np.testing.assert_allclose(row["voted"], served((0, 1)), atol=1e-5)
