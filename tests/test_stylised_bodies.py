"""#31: body parts on bodies no dataset labels (a cartoon, a game character, a low-poly figure),
checked coarsely: the head at the top, the feet at the bottom, the hands at the arms' ends."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from evaluation.stylised import (
    PASS_SHARE,
    STYLISED,
    answer_labels,
    coarse_checks,
    low_poly_person,
    obj_bytes,
    primitive_checks,
)

ROOT = Path(__file__).resolve().parents[1]
TEST_MESHES = ROOT.parent / "shared" / "data" / "test_meshes"


def test_the_checks_score_a_right_and_a_wrong_answer() -> None:
    v, f, truth = low_poly_person()
    assert set(truth) == {"head", "hand", "forearm", "upper arm", "torso", "thigh", "calf",
                          "foot"}
    assert all(x == 1.0 for x in primitive_checks(v, f, truth, truth).values())
    right = coarse_checks(v, f, truth)
    assert right["head"] == 1.0 and right["feet"] == 1.0
    wrong = ["torso"] * len(f)
    assert all(x == 0.0 for x in coarse_checks(v, f, wrong).values())
    flipped = {"head": "foot", "foot": "head"}  # upside down: head and feet swapped
    upside = coarse_checks(v, f, [flipped.get(t, t) for t in truth])
    assert upside["head"] == 0.0 and upside["feet"] < 0.5


def test_a_figure_with_arms_out_scores_its_hands() -> None:
    """The hands check: the outer tenth of the arm span above the bottom third."""
    v, f, truth = low_poly_person()
    arms = np.isin(truth, ["upper arm", "forearm", "hand"])
    # raise the arms to the side: each arm's vertices turned about its shoulder into a T-pose
    v = v.copy()
    used = np.zeros(len(v), dtype=bool)
    used[f[arms].reshape(-1)] = True
    for s in (-1, 1):
        side = used & (np.sign(v[:, 0]) == s)
        shoulder = np.array([s * 0.27, 1.49, 0.0])
        d = v[side] - shoulder
        v[side] = shoulder + np.stack([s * -d[:, 1], s * d[:, 0], d[:, 2]], axis=1)
    c = coarse_checks(v, f, truth)
    assert c["hands"] == 1.0 and c["head"] == 1.0


@pytest.fixture(scope="module")
def human_seg():
    from service.registry import ModelRegistry

    if not (ROOT / "models" / "human-seg" / "manifest.json").is_file():
        pytest.skip("needs the bundled human-seg")
    return ModelRegistry.load(ROOT / "models").resolve("segment", "human-seg")


@pytest.mark.data
@pytest.mark.parametrize("stem", [  # the ogre: 124k faces, 11 s at 4 votes: with -m slow
    pytest.param(s, marks=pytest.mark.slow) if s == "ogre" else s for s in sorted(STYLISED)])
def test_a_stylised_body_has_its_head_on_top_and_is_flagged(human_seg, stem) -> None:
    """Homer (a cartoon) and the ogre (a game character): their answers are flagged out of
    distribution (no body dataset has such proportions), and every check is expected to pass
    but those listed in GAPS, which must still fail (one that starts to pass fails this test,
    so the list stays true)."""
    from remesh.io import load_path

    path = TEST_MESHES / f"{stem}.obj"
    if not path.is_file():
        pytest.skip(f"needs {path}")
    v, f = load_path(path)
    names, in_distribution = answer_labels(human_seg, path.read_bytes(), "obj", votes=4)
    assert len(names) == len(f)
    assert not in_distribution
    up, side = STYLISED[stem]
    shares = coarse_checks(v, f, names, up, side)
    assert {k for k, x in shares.items() if x < PASS_SHARE} == GAPS[stem], shares


@pytest.mark.data
def test_a_low_poly_person(human_seg) -> None:
    v, f, truth = low_poly_person()
    names, in_distribution = answer_labels(human_seg, obj_bytes(v, f), "obj", votes=4)
    assert not in_distribution
    shares = primitive_checks(v, f, truth, names)
    assert {k for k, x in shares.items() if x < PASS_SHARE} == GAPS["low-poly person"], shares


#: the checks the shipped human-seg (4 votes) still fails, as measured (python -m
#: evaluation.stylised; model card): the coarse checks of the stylised meshes, the primitives
#: of the low-poly person not named as they are
GAPS = {
    "homer": {"hands"},
    "ogre": {"head", "feet", "hands"},
    "low-poly person": {"hand", "forearm", "upper arm", "thigh", "calf", "foot"},
}
