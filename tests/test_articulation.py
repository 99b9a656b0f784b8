"""The pose augmentation: labelled parts turn rigidly about their joints, the root stays."""

from __future__ import annotations

import numpy as np
import pytest

from model_export.articulation import articulate, axis_angle_matrix, label_regions
from model_export.data import Augment, augmented_features
from model_export.synthetic import sphere_levels
from remesh.features import hierarchy_features
from remesh.hierarchy import build_hierarchy


def _capsule(bands: tuple[float, ...] = (-1.2, 1.2)):
    """A sphere stretched to 4 units along z, its faces labelled by z band (1 below the first
    cut, 2 up to the next, ...): the middle band is the largest part."""
    v, levels = sphere_levels(20, 3)
    v = v * [1.0, 1.0, 2.0]
    h = build_hierarchy(v, levels)
    z = h.vertices[h.faces[-1]].mean(1)[:, 2]
    return h, 1 + np.searchsorted(np.asarray(bands), z)


def _pairwise(x: np.ndarray) -> np.ndarray:
    return np.linalg.norm(x[:, None] - x[None], axis=-1)


def test_axis_angle_matrix_is_a_rotation() -> None:
    r = axis_angle_matrix(np.array([0.0, 0.0, 2.0]), np.pi / 2)
    np.testing.assert_allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    q = axis_angle_matrix(np.array([1.0, -2.0, 0.5]), 0.7)
    np.testing.assert_allclose(q @ q.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(q) == pytest.approx(1.0)


def test_label_regions_split_one_label_in_two_places() -> None:
    h, lab = _capsule()
    ends = np.where(lab == 2, 2, 1)  # both ends one label, apart
    region = label_regions(h.neighbours[-1], ends)
    assert len(np.unique(region)) == 3
    assert len(np.unique(region[ends == 1])) == 2


def test_parts_turn_rigidly_about_their_joints_and_the_root_stays() -> None:
    h, lab = _capsule()
    v = articulate(h.vertices, h.faces[-1], h.neighbours[-1], lab, np.random.default_rng(0), 0.6)
    faces = h.faces[-1]
    root_v = np.unique(faces[lab == 2])  # the middle band and its two joints' vertices
    np.testing.assert_allclose(v[root_v], h.vertices[root_v], atol=1e-12)
    for part in (1, 3):
        own = np.setdiff1d(np.unique(faces[lab == part]), root_v)
        moved = np.linalg.norm(v[own] - h.vertices[own], axis=1)
        assert moved.max() > 1e-3, f"part {part} did not move"
        # rigid: every distance inside the part is kept, and to its pivot (the mean of the
        # joint's vertices, which stay with the root: the faces across the joint stretch)
        np.testing.assert_allclose(_pairwise(v[own]), _pairwise(h.vertices[own]), atol=1e-9)
        pivot = h.vertices[np.intersect1d(np.unique(faces[lab == part]), root_v)].mean(0)
        np.testing.assert_allclose(np.linalg.norm(v[own] - pivot, axis=1),
                                   np.linalg.norm(h.vertices[own] - pivot, axis=1), atol=1e-9)
    again = articulate(h.vertices, faces, h.neighbours[-1], lab, np.random.default_rng(0), 0.6)
    np.testing.assert_array_equal(v, again)


def test_a_chain_carries_its_far_end_with_it() -> None:
    """Four bands, the second the root: band 3 hangs off it and band 4 off band 3; turning band
    3 carries band 4, whose own turn is about the joint that moved with band 3."""
    h, lab = _capsule((-1.6, 0.8, 1.4))
    assert np.argmax(np.bincount(lab)) == 2
    rng = np.random.default_rng(4)
    v = articulate(h.vertices, h.faces[-1], h.neighbours[-1], lab, rng, 0.5)
    faces = h.faces[-1]
    v3, v4 = np.unique(faces[lab == 3]), np.unique(faces[lab == 4])
    joint34 = np.intersect1d(v3, v4)
    body3 = np.setdiff1d(v3, np.unique(faces[lab == 2]))  # band 3's own and its joint with 4
    np.testing.assert_allclose(_pairwise(v[body3]), _pairwise(h.vertices[body3]), atol=1e-9)
    only4 = np.setdiff1d(v4, joint34)
    np.testing.assert_allclose(_pairwise(v[only4]), _pairwise(h.vertices[only4]), atol=1e-9)
    # band 4 turned about its joint where band 3's turn put it
    np.testing.assert_allclose(np.linalg.norm(v[only4] - v[joint34].mean(0), axis=1),
                               np.linalg.norm(h.vertices[only4] - h.vertices[joint34].mean(0),
                                              axis=1), atol=1e-9)
    # and band 4 is not where band 3's turn alone would have put it: it turned too
    assert not np.allclose(_pairwise(v[np.concatenate([body3, only4])]),
                           _pairwise(h.vertices[np.concatenate([body3, only4])]), atol=1e-6)


def test_slivers_and_zero_angle_do_not_move() -> None:
    h, lab = _capsule()
    np.testing.assert_array_equal(
        articulate(h.vertices, h.faces[-1], h.neighbours[-1], lab, np.random.default_rng(0), 0.0),
        h.vertices)
    one = np.full(len(lab), 5)
    np.testing.assert_array_equal(
        articulate(h.vertices, h.faces[-1], h.neighbours[-1], one, np.random.default_rng(0), 1.0),
        h.vertices)
    # a part under min_share moves only with its parent: here with nothing (the root)
    v = articulate(h.vertices, h.faces[-1], h.neighbours[-1], lab, np.random.default_rng(0), 1.0,
                   min_share=0.9)
    np.testing.assert_array_equal(v, h.vertices)


def test_the_pose_augmentation_in_the_features() -> None:
    h, lab = _capsule()
    aug = Augment(0.0, pose_std=0.6)
    a = augmented_features(h, np.random.default_rng(1), aug, face_labels=lab)
    assert a.shape == (13, len(h.faces[-1])) and np.isfinite(a).all()
    assert not np.allclose(a, hierarchy_features(h), atol=1e-4)
    # off: the same draws as before the pose existed
    np.testing.assert_array_equal(
        augmented_features(h, np.random.default_rng(1), Augment(0.1, rotate=True)),
        augmented_features(h, np.random.default_rng(1), Augment(0.1, rotate=True), face_labels=lab))
    with pytest.raises(ValueError, match="face labels"):
        augmented_features(h, np.random.default_rng(1), aug)
