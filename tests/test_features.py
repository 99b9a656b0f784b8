"""Face features: hand-computed tetrahedron, invariances, degenerate faces, unit cube."""

from __future__ import annotations

import numpy as np
import pytest
from meshes import subdivided_icosahedron, tetrahedron

from remesh.features import (
    CUBE_ROTATIONS,
    FEATURE_VERSION,
    N_FEATURES,
    face_features,
    hierarchy_features,
    normalize_unit_cube,
    triangle_areas,
)
from remesh.hierarchy import build_hierarchy

S3 = 1 / np.sqrt(3)
Q, H = np.pi / 4, np.pi / 2
T = 1 / 3

# Corner tetrahedron, vertices 0 = (0,0,0), 1 = (1,0,0), 2 = (0,1,0), 3 = (0,0,1):
#
#            3 (0,0,1)
#            |\
#            | \          face 0 = (0,2,1)  z = 0 plane, normal -z
#            |  \         face 1 = (0,1,3)  y = 0 plane, normal -y
#            0---\--- 2   face 2 = (0,3,2)  x = 0 plane, normal -x
#           /     \ /     face 3 = (1,2,3)  x+y+z = 1, normal (1,1,1)/sqrt3, area sqrt3/2
#          1 ------
#
# Vertex normals (area-weighted): at 0: 0.5*(-z) + 0.5*(-y) + 0.5*(-x) -> -(1,1,1)/sqrt3;
# at 1: 0.5*(-z) + 0.5*(-y) + (sqrt3/2)(1,1,1)/sqrt3 = (0.5, 0, 0) -> +x; likewise 2 -> +y, 3 -> +z.
# So a plane face has normal . vn = 1/sqrt3 at the origin corner and 0 at the two others;
# the slanted face has 1/sqrt3 at all three corners.
GOLDEN = np.array(
    [
        # area   ang0 ang1 ang2   dot0 dot1 dot2   centre      normal
        [0.5, H, Q, Q, S3, 0, 0, T, T, 0, 0, 0, -1],
        [0.5, H, Q, Q, S3, 0, 0, T, 0, T, 0, -1, 0],
        [0.5, H, Q, Q, S3, 0, 0, 0, T, T, -1, 0, 0],
        [np.sqrt(3) / 2, np.pi / 3, np.pi / 3, np.pi / 3, S3, S3, S3, T, T, T, S3, S3, S3],
    ]
).T


def test_tetrahedron_golden() -> None:
    v, f = tetrahedron()
    x = face_features(v, f)
    assert x.shape == (N_FEATURES, 4) and x.dtype == np.float32
    np.testing.assert_allclose(x, GOLDEN, atol=1e-6)
    assert FEATURE_VERSION == 1


def test_angles_sum_to_pi_and_normals_unit() -> None:
    v, lv = subdivided_icosahedron(2)
    x = face_features(v, lv[2])
    np.testing.assert_allclose(x[1:4].sum(axis=0), np.pi, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(x[10:13], axis=0), 1, atol=1e-6)
    assert np.all(x[4:7] > 0.95)  # a fine sphere is nearly flat: normal . vertex normal ~ 1
    # outward normals: normal . centre > 0 on the sphere
    assert np.all((x[7:10] * x[10:13]).sum(axis=0) > 0)


def test_rigid_motion_changes_only_pose() -> None:
    v, lv = subdivided_icosahedron(1)
    f = lv[1]
    rng = np.random.default_rng(0)
    rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rot *= np.sign(np.linalg.det(rot))
    a = face_features(v, f)
    b = face_features(v @ rot.T + np.array([1.0, -2.0, 0.5]), f)
    np.testing.assert_allclose(a[:7], b[:7], atol=1e-5)
    np.testing.assert_allclose(a[10:13].T @ rot.T, b[10:13].T, atol=1e-5)


def test_degenerate_faces_give_no_nan() -> None:
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [5, 5, 5]], dtype=np.float64)
    f = np.array([[0, 1, 2], [0, 0, 3], [4, 4, 4], [0, 1, 3]], dtype=np.int64)
    x = face_features(v, f)
    assert np.all(np.isfinite(x))
    assert np.all(x[0, :3] == 0) and np.all(x[10:13, :3] == 0) and np.all(x[4:7, :3] == 0)
    np.testing.assert_allclose(x[1:4, 0], [0, np.pi, 0], atol=1e-6)  # collinear: 0, 180, 0
    np.testing.assert_allclose(x[0, 3], 0.5, atol=1e-7)


def test_normalize_unit_cube() -> None:
    v = np.array([[1.0, 2.0, 3.0], [5.0, 3.0, 4.0], [2.0, 2.5, 3.5]])
    n = normalize_unit_cube(v)
    np.testing.assert_allclose(n.min(axis=0) + n.max(axis=0), 0, atol=1e-15)
    np.testing.assert_allclose((n.max(axis=0) - n.min(axis=0)).max(), 1.0)
    np.testing.assert_allclose(n, (v - [3.0, 2.5, 3.5]) / 4.0)
    assert np.all(np.isfinite(normalize_unit_cube(np.ones((4, 3)))))


@pytest.mark.parametrize("scale", [None, [1.1, 0.9, 1.0]])
def test_hierarchy_features(scale: list[float] | None) -> None:
    v, lv = subdivided_icosahedron(2)
    h = build_hierarchy(v * 7.0 + 3.0, lv)
    x = hierarchy_features(h, scale=None if scale is None else np.array(scale))
    assert x.shape == (13, 320) and x.dtype == np.float32
    want_v = normalize_unit_cube(v) * (1.0 if scale is None else np.array(scale))
    np.testing.assert_allclose(x, face_features(want_v, lv[2]), atol=1e-6)
    centre_extent = x[7:10].max(axis=1) - x[7:10].min(axis=1)
    assert centre_extent.max() <= (1.0 if scale is None else 1.1) + 1e-6


def test_cube_rotations_form_the_rotation_group_of_the_cube() -> None:
    r = CUBE_ROTATIONS
    assert r.shape == (24, 3, 3)
    np.testing.assert_array_equal(r[0], np.eye(3))
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", r, r), np.broadcast_to(np.eye(3), r.shape))
    np.testing.assert_allclose(np.linalg.det(r), 1.0)
    assert set(np.unique(r)) <= {-1.0, 0.0, 1.0}
    keys = {m.tobytes() for m in r}
    assert len(keys) == 24
    assert all((a @ b).tobytes() in keys for a in r for b in r)  # closed under composition


def test_rotated_hierarchy_features_rotate_only_the_pose_channels() -> None:
    """A cube rotation maps the bounding box onto a bounding box, so unit-cube normalisation
    commutes with it: shape channels 0-6 stay, centres and normals rotate."""
    v, lv = subdivided_icosahedron(2)
    v = v * [1.0, 0.6, 0.3] + [0.2, -1.0, 4.0]  # no symmetry of the cube
    h = build_hierarchy(v, lv)
    x = hierarchy_features(h)
    for rot in CUBE_ROTATIONS[1:]:
        y = hierarchy_features(h, rotation=rot)
        np.testing.assert_allclose(y[:7], x[:7], atol=1e-5)
        np.testing.assert_allclose(y[7:10], rot @ x[7:10], atol=1e-6)
        np.testing.assert_allclose(y[10:13], rot @ x[10:13], atol=1e-6)
        assert not np.allclose(y[7:13], x[7:13])
    np.testing.assert_array_equal(hierarchy_features(h, rotation=np.eye(3)), x)


def test_random_rotations_are_rotations_and_so3_is_uniform() -> None:
    from remesh.features import random_rotation

    rng = np.random.default_rng(0)
    for mode in ("axis", "so3"):
        for _ in range(20):
            r = random_rotation(rng, mode)
            np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
            assert np.linalg.det(r) == pytest.approx(1.0)
    axis = {tuple(random_rotation(rng, "axis").round().astype(int).ravel()) for _ in range(400)}
    assert len(axis) == 24  # every turn of the cube is drawn
    # uniform on SO(3): the image of a fixed axis is uniform on the sphere (mean ~ 0, and the
    # z-component uniform on [-1, 1]: its variance is 1/3)
    z = np.array([random_rotation(rng, "so3")[:, 2] for _ in range(4000)])
    assert np.all(np.abs(z.mean(axis=0)) < 0.05)
    assert np.var(z[:, 2]) == pytest.approx(1 / 3, abs=0.03)
    np.testing.assert_array_equal(random_rotation(rng, "none"), np.eye(3))
    with pytest.raises(ValueError):
        random_rotation(rng, "tilt")


def _lopsided_hierarchy(rotation: np.ndarray | None = None):
    """An ellipsoid (three distinct moments) bulged on the positive side of every axis (third
    moments of one sign), optionally turned and moved."""
    v, lv = subdivided_icosahedron(2)
    v = v * [2.0, 1.2, 0.6]
    v = v + 0.3 * np.maximum(v, 0.0) ** 2 * [1.0, 0.5, 0.8]
    if rotation is not None:
        v = v @ rotation.T + [3.0, -2.0, 0.5]
    return build_hierarchy(v, lv)


def test_canonical_rotation_golden_and_invariant() -> None:
    from remesh.features import canonical_rotation, random_rotation

    h = _lopsided_hierarchy()
    r = canonical_rotation(h.vertices, h.faces[-1])
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    # the shape was built in its principal frame, longest axis x, bulges on +x, +y, +z
    np.testing.assert_allclose(np.abs(np.diag(r)), 1.0, atol=0.02)
    assert np.all(np.diag(r) > 0)
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = random_rotation(rng, "so3")
        t = _lopsided_hierarchy(q)
        np.testing.assert_allclose(canonical_rotation(t.vertices, t.faces[-1]) @ q, r, atol=1e-9)
    # a triangle's second moment is exact: a single right triangle's moments by hand
    tri = np.array([[0.0, 0, 0], [3, 0, 0], [0, 1, 0]])
    ax = canonical_rotation(tri, np.array([[0, 1, 2]]))
    assert abs(ax[2] @ [0, 0, 1]) == pytest.approx(1.0)  # no extent along z: the last axis
    flat = canonical_rotation(np.zeros((3, 3)), np.array([[0, 1, 2]]))  # no area: identity
    assert flat.tolist() == np.eye(3).tolist()


def test_pca_frame_features_do_not_depend_on_the_upload_turn() -> None:
    from remesh.features import random_rotation

    x = hierarchy_features(_lopsided_hierarchy(), frame="pca")
    rng = np.random.default_rng(5)
    for _ in range(5):
        q = random_rotation(rng, "so3")
        y = hierarchy_features(_lopsided_hierarchy(q), frame="pca")
        np.testing.assert_allclose(y, x, atol=1e-5)
        z = hierarchy_features(_lopsided_hierarchy(q))  # the input frame does depend on it
        assert not np.allclose(z[7:13], x[7:13], atol=1e-2)
    # then a turn (augmentation, test-time votes) acts on the canonical frame
    rot = CUBE_ROTATIONS[5]
    y = hierarchy_features(_lopsided_hierarchy(), rotation=rot, frame="pca")
    np.testing.assert_allclose(y[10:13], rot @ x[10:13], atol=1e-6)
    with pytest.raises(ValueError, match="frame"):
        hierarchy_features(_lopsided_hierarchy(), frame="up")


def test_the_first_four_cube_rotations_are_the_sign_flips_of_a_frame() -> None:
    """``rotations: 4`` on a pca-frame model runs exactly the frame's sign ambiguities: the
    identity and the half turns about the three axes, a group (closed under products)."""
    flips = CUBE_ROTATIONS[:4]
    np.testing.assert_array_equal(flips[0], np.eye(3))
    for m in flips:
        assert np.allclose(m, np.diag(np.diag(m))) and np.linalg.det(m) == pytest.approx(1.0)
    keys = {tuple(np.diag(m)) for m in flips}
    assert keys == {(1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)}
    assert {tuple(np.diag(a @ b)) for a in flips for b in flips} == keys
    assert len({m.tobytes() for m in CUBE_ROTATIONS}) == 24


def test_triangle_areas_golden() -> None:
    """A unit right triangle, the same scaled by 3 in one axis, and a degenerate one."""
    tri = np.array([
        [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
        [[0, 0, 0], [3, 0, 0], [0, 0, 1]],
        [[0, 0, 0], [1, 1, 1], [2, 2, 2]],
    ], dtype=np.float64)
    np.testing.assert_allclose(triangle_areas(tri), [0.5, 1.5, 0.0], atol=1e-15)
