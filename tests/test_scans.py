"""The virtual depth camera (#33): one side of the surface, sensor noise, holes, seeded."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from remesh.scans import ScanConfig, camera_frame, virtual_scan

SPHERE = trimesh.creation.icosphere(4)
QUIET = ScanConfig(noise=0.0, holes=0, dropout=0.0, points=(10**6, 10**6))


def test_a_scan_lies_on_the_side_facing_the_camera() -> None:
    cloud = virtual_scan(SPHERE.vertices, SPHERE.faces, np.random.default_rng(0), QUIET)
    r = np.linalg.norm(cloud, axis=1)
    assert np.abs(r - 1.0).max() < 0.02  # on the surface (pixel centres, no noise)
    u = cloud.mean(axis=0) / np.linalg.norm(cloud.mean(axis=0))
    # a camera 2.8-4 radii away sees less than a hemisphere: its cap faces the camera
    assert (cloud @ u > 0.0).all()
    assert len(cloud) > 2000  # every pixel the sphere covers, one point each


def test_noise_holes_and_dropout_make_a_sensor_like_cloud() -> None:
    rng = np.random.default_rng
    quiet = virtual_scan(SPHERE.vertices, SPHERE.faces, rng(1), QUIET)
    noisy = virtual_scan(SPHERE.vertices, SPHERE.faces, rng(1),
                         dataclasses.replace(QUIET, noise=0.01))
    dev = np.abs(np.linalg.norm(noisy, axis=1) - 1.0)
    assert 0.005 < np.median(dev) < 0.2 and len(noisy) == len(quiet)
    holed = virtual_scan(SPHERE.vertices, SPHERE.faces, rng(1),
                         dataclasses.replace(QUIET, holes=3, hole_radius=0.3, dropout=0.2))
    assert len(holed) < 0.85 * len(quiet)


def test_seeded_and_sized() -> None:
    cfg = ScanConfig(points=(500, 800))
    a = virtual_scan(SPHERE.vertices, SPHERE.faces, np.random.default_rng(7), cfg)
    b = virtual_scan(SPHERE.vertices, SPHERE.faces, np.random.default_rng(7), cfg)
    c = virtual_scan(SPHERE.vertices, SPHERE.faces, np.random.default_rng(8), cfg)
    np.testing.assert_array_equal(a, b)
    assert 500 <= len(a) <= 800 and 500 <= len(c) <= 800 and not np.array_equal(a[:10], c[:10])


def test_what_is_behind_is_hidden() -> None:
    """Two unit cubes one behind the other, seen from the front: none of the back cube."""
    front = trimesh.creation.box()
    back = trimesh.creation.box()
    back.apply_translation([0.0, 0.0, -3.0])
    both = trimesh.util.concatenate([front, back])
    for seed in range(3):
        cloud = virtual_scan(both.vertices, both.faces, np.random.default_rng(seed), QUIET,
                             direction=np.array([0.0, 0.0, 1.0]))
        assert cloud[:, 2].min() > -0.6 and np.abs(cloud[:, 2] - 0.5).min() < 0.01
        side = virtual_scan(both.vertices, both.faces, np.random.default_rng(seed), QUIET,
                            direction=np.array([1.0, 0.0, 0.0]))
        assert cloud[:, 2].max() > 0.4 and side[:, 2].min() < -3.4  # from the side: both


def test_camera_frame_is_orthonormal_and_looks_at_the_centre() -> None:
    axes = camera_frame(np.array([0.0, 0.0, 2.0]), 0.3)
    np.testing.assert_allclose(axes @ axes.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(axes[2], [0.0, 0.0, -1.0])
    assert np.linalg.det(axes) == pytest.approx(1.0)


def test_bad_settings_are_refused() -> None:
    for bad in ({"resolution": 4}, {"distance": (0.5, 2.0)}, {"points": (10, 5)}):
        with pytest.raises(ValueError):
            ScanConfig(**bad)
    with pytest.raises(ValueError, match="extent"):
        virtual_scan(np.zeros((3, 3)), np.array([[0, 1, 2]]), np.random.default_rng(0))
