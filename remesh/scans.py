"""A virtual depth camera: the partial, noisy point cloud a depth sensor sees of a mesh.

A real scan (a robot's, a phone's) sees one side of an object, misses what is hidden, has holes
where the surface is dark or shiny, depth noise that grows with distance, and any number of
points. :func:`virtual_scan` makes such a cloud from a mesh, seeded, so that training and
validation scans are reproducible:

1. a camera at a random direction around the mesh's centre, ``distance`` bounding radii away,
   looking at the centre, with a random roll; a pinhole of ``fov_deg``;
2. the visible surface: dense uniform surface samples (:func:`remesh.sampling.sample_surface`)
   splatted into a ``resolution``-square depth image (a z-buffer: what is behind is hidden),
   one point per pixel, the nearest sample the pixel sees;
3. the sensor: depth noise along each pixel's ray, ``N(0, noise * (depth / radius)**2)`` radii
   (structured-light sensors' error grows with the square of the depth), a few round holes
   and random pixel dropout;
4. a point count drawn uniformly from ``points`` (pixels subsampled without replacement).

The cloud comes back in the mesh's own frame; an unoriented scan is that cloud turned.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .features import signed_principal_axes
from .sampling import sample_surface

__all__ = ["ScanConfig", "virtual_scan", "camera_frame", "cloud_frame", "scan_inputs"]


@dataclass(frozen=True)
class ScanConfig:
    #: depth image pixels per side
    resolution: int = 128
    #: field of view, degrees
    fov_deg: float = 45.0
    #: camera distance from the centre, in bounding radii (uniform in the range; from 2.61 up
    #: the whole bounding sphere fits a 45-degree view)
    distance: tuple[float, float] = (2.8, 4.0)
    #: depth noise at one bounding radius of depth, in radii (grows with depth squared)
    noise: float = 0.004
    #: round holes: up to this many, each a disc of up to ``hole_radius`` of the image width
    holes: int = 3
    hole_radius: float = 0.08
    #: share of the remaining pixels dropped at random
    dropout: float = 0.05
    #: points in the cloud (uniform in the range; fewer when fewer pixels see the surface)
    points: tuple[int, int] = (1024, 4096)
    #: surface samples splatted into the depth image
    samples: int = 120_000

    def __post_init__(self) -> None:
        if self.resolution < 8 or not 1.0 <= self.fov_deg < 170.0:
            raise ValueError(f"resolution >= 8 and fov in [1, 170) degrees, got {self}")
        if not 1.0 < self.distance[0] <= self.distance[1]:
            raise ValueError(f"distance must be an increasing range above 1 radius: {self}")
        if not 1 <= self.points[0] <= self.points[1]:
            raise ValueError(f"points must be an increasing range from 1: {self}")


def camera_frame(direction: np.ndarray, roll: float) -> np.ndarray:
    """``[3, 3]`` rotation whose rows are the camera's image x, image y and forward axes (a
    right-handed frame) for a camera looking along ``-direction`` (from ``centre +
    direction``), turned by ``roll`` about forward."""
    fwd = -np.asarray(direction, dtype=np.float64)
    fwd /= np.linalg.norm(fwd)
    helper = np.array([0.0, 0.0, 1.0]) if abs(fwd[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(fwd, helper)
    x /= np.linalg.norm(x)
    y = np.cross(fwd, x)
    c, s = np.cos(roll), np.sin(roll)
    return np.stack([c * x + s * y, -s * x + c * y, fwd])


def virtual_scan(vertices: np.ndarray, faces: np.ndarray, rng: np.random.Generator,
                 config: ScanConfig | None = None,
                 direction: np.ndarray | None = None) -> np.ndarray:
    """``[N, 3] float64``: a depth camera's points of the mesh (module docstring), in the
    mesh's frame; at least one point for any mesh with area. ``direction``: where the camera
    stands, seen from the centre (default: uniformly random)."""
    cfg = ScanConfig() if config is None else config
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    used = v[np.unique(f)]
    centre = 0.5 * (used.min(axis=0) + used.max(axis=0))
    radius = float(np.linalg.norm(used - centre, axis=1).max())
    if not radius > 0:
        raise ValueError("the mesh has no extent")
    direction = rng.normal(size=3) if direction is None else np.asarray(direction, float)
    direction = direction / np.linalg.norm(direction)
    dist = rng.uniform(*cfg.distance) * radius
    axes = camera_frame(direction, rng.uniform(0.0, 2.0 * np.pi))
    eye = centre + dist * direction
    pts, _ = sample_surface(v, f, cfg.samples, rng)
    cam = (pts - eye) @ axes.T  # x right, y up, z depth along the view
    z = cam[:, 2]
    front = z > 1e-9 * radius
    focal = 0.5 * cfg.resolution / np.tan(np.radians(cfg.fov_deg) / 2.0)
    u = np.floor(focal * cam[front, 0] / z[front] + cfg.resolution / 2.0).astype(np.int64)
    w = np.floor(focal * cam[front, 1] / z[front] + cfg.resolution / 2.0).astype(np.int64)
    res = cfg.resolution
    # the z-buffer: each sample's depth written into its pixel and the 8 around it (samples up
    # to a pixel outside the image too), so that no pixel of a front surface is left to a
    # sample behind it; a sample is visible within 2 pixel widths (at its depth) of the
    # nearest depth of its pixel
    near = (u >= -1) & (u <= res) & (w >= -1) & (w <= res)
    zbuf = np.full(res * res, np.inf)
    for du in (-1, 0, 1):
        for dw in (-1, 0, 1):
            uu, ww = u[near] + du, w[near] + dw
            ok = (uu >= 0) & (uu < res) & (ww >= 0) & (ww < res)
            np.minimum.at(zbuf, ww[ok] * res + uu[ok], z[front][near][ok])
    inside = (u >= 0) & (u < res) & (w >= 0) & (w < res)
    if not inside.any():
        raise ValueError("the camera sees nothing of the mesh")
    u, w = u[inside], w[inside]
    depth = z[front][inside]
    world = pts[front][inside]
    pix = w * res + u
    visible = depth <= zbuf[pix] + 2.0 * depth / focal
    pix, depth, world = pix[visible], depth[visible], world[visible]
    # one point per pixel: its nearest visible sample
    order = np.lexsort((depth, pix))
    first = order[np.r_[True, pix[order][1:] != pix[order][:-1]]]
    pix, depth, world = pix[first], depth[first], world[first]
    keep = np.ones(len(pix), dtype=bool)
    pu, pw = pix % res, pix // res
    for _ in range(int(rng.integers(0, cfg.holes + 1))):
        cu, cw = rng.uniform(0, res, size=2)
        r = rng.uniform(0.3, 1.0) * cfg.hole_radius * res
        keep &= (pu - cu) ** 2 + (pw - cw) ** 2 > r * r
    keep &= rng.random(len(pix)) >= cfg.dropout
    if not keep.any():  # everything fell into holes: the scan keeps its nearest pixel
        keep[np.argmin(depth)] = True
    depth, world = depth[keep], world[keep]
    # depth noise along each point's ray from the camera
    ray = (world - eye) / np.linalg.norm(world - eye, axis=1, keepdims=True)
    err = rng.normal(size=len(depth)) * cfg.noise * radius * (depth / radius) ** 2
    cloud = world + err[:, None] * ray
    n = int(rng.integers(cfg.points[0], cfg.points[1] + 1))
    if len(cloud) > n:
        cloud = cloud[np.sort(rng.choice(len(cloud), size=n, replace=False))]
    return cloud


def cloud_frame(points: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """``(centre [3], scale, rotation [3, 3])`` of a point cloud: its mean, its RMS distance to
    it, and its principal axes (rows, largest moment first), each signed so the cloud's third
    moment along it is positive, the last then signed for determinant +1: the point-cloud
    counterpart of :func:`remesh.features.canonical_rotation` (every point weighs the same)."""
    x = np.asarray(points, dtype=np.float64)
    centre = x.mean(axis=0)
    d = x - centre
    scale = float(np.sqrt((d * d).sum(axis=1).mean()))
    if not scale > 0:
        return centre, 1.0, np.eye(3)
    r = signed_principal_axes(d.T @ d / len(d), lambda r: ((d @ r.T) ** 3).mean(axis=0))
    return centre, scale, r


def scan_inputs(points: np.ndarray, rotations: int = 4, max_points: int = 4096,
                seed: int = 0) -> np.ndarray:
    """``[rotations, N, 3] float32``: a scan as a point-cloud encoder reads it, the same for
    any turn of the scan: centred, at unit RMS radius, in its principal axes
    (:func:`cloud_frame`), in the first ``rotations`` of that frame's sign flips
    (``remesh.features.CUBE_ROTATIONS[:4]``: an axis's sign is ambiguous where its third
    moment is near 0); at most ``max_points`` points (a seeded subset)."""
    from .features import CUBE_ROTATIONS

    x = np.asarray(points, dtype=np.float64)
    if len(x) > max_points:
        x = x[np.sort(np.random.default_rng(seed).choice(len(x), max_points, replace=False))]
    centre, scale, r = cloud_frame(x)
    y = (x - centre) / scale @ r.T
    return np.stack([y @ np.asarray(q).T for q in CUBE_ROTATIONS[:rotations]]).astype(np.float32)

