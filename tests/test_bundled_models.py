"""The models shipped in ``models/`` (what ``subdivnet serve`` loads with no options): each loads
and validates against its ONNX file, answers through the service pipeline, and has a model card
with the figures of its ``evaluation.json``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from service_fixtures import mesh_bytes

from service.jobs import make_job, run_job
from service.registry import ModelRegistry

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
SHIPPED = {"psb-classifier": "classify", "human-seg": "segment", "psb-embedder": "embed"}


@pytest.fixture(scope="module")
def registry() -> ModelRegistry:
    return ModelRegistry.load(MODELS)  # validates sha256, I/O names and the feature version


def test_all_three_are_served_by_default(registry) -> None:
    for name, task in SHIPPED.items():
        entry = registry.resolve(task)
        assert entry.name == name and entry.task == task


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_answers_through_the_service_pipeline(registry, name) -> None:
    task = SHIPPED[name]
    e = registry.resolve(task, name)
    m = e.manifest
    data = mesh_bytes("obj", "sphere")
    out = run_job(make_job(e, task, data, "obj", seeds=(0,), top_k=3)).answer
    if task == "classify":
        assert out.label in m.labels and len(m.labels) == 18
        top3 = [s["score"] for s in out.scores]
        assert len(top3) == 3 and top3 == sorted(top3, reverse=True)
        assert 0.0 < sum(top3) <= 1.0 + 1e-6  # the three largest of a softmax
    elif task == "segment":
        from remesh.io import load

        assert len(out.labels) == len(load(data, "obj")[1])
        assert set(out.labels) <= set(m.label_ids) == set(range(1, 9))
    else:
        emb = np.asarray(out.embedding)
        assert emb.shape == (m.embedding_dim,) and abs(np.linalg.norm(emb) - 1.0) < 1e-5


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_model_card_and_figures(name) -> None:
    d = MODELS / name
    card = (d / "README.md").read_text()
    for needed in ("## Reproduce", "## Known weaknesses", "research", "splits/"):
        assert needed in card, (name, needed)
    ev = json.loads((d / "evaluation.json").read_text())
    assert ev["model"] == name and not ev["failed"]
    if SHIPPED[name] == "classify":
        assert f"{100 * ev['accuracy_voted']:.1f}%" in card
    elif SHIPPED[name] == "segment":
        assert f"{100 * ev['face_accuracy_voted']:.1f}%" in card
    else:
        assert f"{ev['single']['map']:.3f}" in card and f"{ev['voted']['nn']:.3f}" in card
    assert (d / "training_log.csv").stat().st_size > 0 and (d / "curves.png").stat().st_size > 0
