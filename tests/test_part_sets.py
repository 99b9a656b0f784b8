"""Segmentation over a union of part sets (``Manifest.label_groups``, psb-parts: each class its
own parts): the answer is given in the one set with the most probability, with that set's own
label ids, names and legend; the training side reads a part-set file into channels."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from service_fixtures import mesh_bytes

from remesh.manifest import Manifest, ManifestError
from remesh.metrics import choose_group

GROUPS = [{"name": "A", "channels": [0, 1], "label_ids": [1, 2]},
          {"name": "B", "channels": [2], "label_ids": [1]}]


def test_choose_group_golden():
    p = np.array([[0.5, 0.1, 0.4], [0.1, 0.1, 0.8]])  # A: 0.6 + 0.2, B: 0.4 + 0.8
    g, share, within = choose_group(p, GROUPS)
    assert g == 1 and share == pytest.approx(0.6) and within.tolist() == [[1.0], [1.0]]
    g, share, within = choose_group(p[:1], GROUPS)
    assert g == 0 and share == pytest.approx(0.6)
    assert within == pytest.approx(np.array([[5 / 6, 1 / 6]]))


def test_manifest_refuses_part_sets_that_do_not_split_the_channels(service_models_dir):
    m = Manifest.load(service_models_dir / "tiny_segment" / "manifest.json")
    dataclasses.replace(m, label_groups=GROUPS)  # fine
    for bad in ([GROUPS[0]],  # channel 2 in no set
                [GROUPS[0], {**GROUPS[1], "channels": [1]}],  # channel 1 twice
                [GROUPS[0], {**GROUPS[1], "label_ids": []}],
                [GROUPS[0], {**GROUPS[1], "name": ""}]):
        with pytest.raises(ManifestError, match="label_groups"):
            dataclasses.replace(m, label_groups=bad)


@pytest.fixture(scope="module")
def grouped(service_models_dir, tmp_path_factory):
    import shutil

    from service.registry import ModelRegistry

    root = tmp_path_factory.mktemp("grouped")
    shutil.copytree(service_models_dir / "tiny_segment", root / "tiny_parts")
    m = Manifest.load(root / "tiny_parts" / "manifest.json")
    dataclasses.replace(m, name="tiny_parts", label_groups=GROUPS).save(
        root / "tiny_parts" / "manifest.json")
    return ModelRegistry.load(root).entries["tiny_parts"]


@pytest.mark.parametrize("kind", ["sphere", "torus"])
def test_an_answer_is_given_in_the_most_probable_part_set(grouped, kind):
    from service.jobs import make_job, run_job
    from service.legend import legend

    ans = run_job(make_job(grouped, "segment", mesh_bytes("obj", kind), "obj", raw=True,
                           probabilities=True)).answer
    every = np.asarray(ans.channel_probabilities)  # [F_in, 3]: every channel, voted
    mass = [every[:, g["channels"]].sum() / len(every) for g in GROUPS]
    best = int(np.argmax(mass))
    group = GROUPS[best]
    assert ans.part_set == {"name": group["name"], "probability": pytest.approx(mass[best],
                                                                                 abs=1e-5)}
    names = [grouped.manifest.labels[c] for c in group["channels"]]
    assert ans.label_names == {str(i): n for i, n in zip(group["label_ids"], names, strict=True)}
    within = every[:, group["channels"]]
    within /= within.sum(axis=1, keepdims=True)
    assert ans.labels == np.asarray(group["label_ids"])[within.argmax(axis=1)].tolist()
    assert np.asarray(ans.probabilities) == pytest.approx(within, abs=1e-4)
    assert [e["name"] for e in legend(grouped.manifest, group["name"])] == names


def test_read_label_groups(tmp_path):
    from model_export.train import read_label_groups

    f = tmp_path / "groups.json"
    f.write_text(json.dumps({"groups": [
        {"name": "Cup", "file_ids": [1, 2], "label_ids": [1, 2], "names": ["body", "handle"]},
        {"name": "Vase", "file_ids": [3, 4], "label_ids": [1, 2], "names": ["base", "body"]}]}))
    names, groups = read_label_groups(str(f), [1, 2, 3, 4])
    assert names == ["body", "handle", "base", "body"]
    assert groups == [{"name": "Cup", "channels": [0, 1], "label_ids": [1, 2]},
                      {"name": "Vase", "channels": [2, 3], "label_ids": [1, 2]}]
    with pytest.raises(ValueError, match="in no part set"):
        read_label_groups(str(f), [1, 2, 3, 4, 5])
