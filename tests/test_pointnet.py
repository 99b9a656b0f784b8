"""The scan encoder (#33): order- and padding-free, unit length, ONNX parity with dynamic N;
its input the same for any turn of the scan."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from model_export.pointnet import PointNetEncoder
from remesh.features import random_rotation
from remesh.scans import ScanConfig, cloud_frame, scan_inputs, virtual_scan


def _scan(seed: int = 0) -> np.ndarray:
    m = trimesh.creation.capsule(height=1.0, radius=0.3)
    return virtual_scan(m.vertices, m.faces, np.random.default_rng(seed),
                        ScanConfig(points=(300, 600)))


def test_the_encoder_ignores_order_and_padding() -> None:
    torch.manual_seed(0)
    net = PointNetEncoder(embedding_dim=16, widths=(8, 16), hidden=16).eval()
    x = torch.from_numpy(scan_inputs(_scan(), rotations=1))  # [1, N, 3]
    n = x.shape[1]
    ones = torch.ones(1, n)
    z = net(x, ones)
    assert z.shape == (1, 16) and torch.allclose(z.norm(dim=1), torch.ones(1))
    perm = torch.randperm(n)
    assert torch.allclose(net(x[:, perm], ones), z, atol=1e-6)
    padded = torch.cat([x, torch.full((1, 50, 3), 7.0)], dim=1)
    mask = torch.cat([ones, torch.zeros(1, 50)], dim=1)
    assert torch.allclose(net(padded, mask), z, atol=1e-6)
    # a batch of two scans of different sizes, padded together: each as alone
    y = torch.from_numpy(scan_inputs(_scan(1), rotations=1))
    m = y.shape[1]
    width = max(n, m)
    both = torch.zeros(2, width, 3)
    both[0, :n], both[1, :m] = x[0], y[0]
    bmask = torch.zeros(2, width)
    bmask[0, :n], bmask[1, :m] = 1.0, 1.0
    out = net(both, bmask)
    assert torch.allclose(out[0], z[0], atol=1e-6)
    assert torch.allclose(out[1], net(y, torch.ones(1, m))[0], atol=1e-6)


def test_scan_inputs_do_not_depend_on_the_turn() -> None:
    cloud = _scan(2)
    a = scan_inputs(cloud)
    for seed in range(3):
        q = random_rotation(np.random.default_rng(seed), "so3")
        np.testing.assert_allclose(scan_inputs(cloud @ q.T + [3.0, -1.0, 2.0]), a, atol=1e-5)
    assert a.shape == (4, len(cloud), 3)
    centre, scale, r = cloud_frame(cloud)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_allclose(np.sqrt((a[0] ** 2).sum(axis=1).mean()), 1.0, atol=1e-5)
    big = scan_inputs(np.random.default_rng(0).normal(size=(10_000, 3)), max_points=512)
    assert big.shape == (4, 512, 3)


@pytest.mark.export
def test_onnx_export_keeps_the_point_count_dynamic(tmp_path) -> None:
    import onnxruntime as ort

    torch.manual_seed(0)
    net = PointNetEncoder(embedding_dim=8, widths=(8, 16), hidden=16).eval()
    x = torch.from_numpy(scan_inputs(_scan(), rotations=2))
    path = tmp_path / "scan.onnx"
    torch.onnx.export(net, (x, torch.ones(x.shape[:2])), path, input_names=["points", "mask"],
                      output_names=["embedding"], dynamic_axes={
                          "points": {0: "B", 1: "N"}, "mask": {0: "B", 1: "N"},
                          "embedding": {0: "B"}}, opset_version=17, dynamo=False)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    for cloud in (_scan(3), _scan(4)):
        y = scan_inputs(cloud, rotations=2)
        got = sess.run(["embedding"], {"points": y, "mask": np.ones(y.shape[:2], np.float32)})[0]
        want = net(torch.from_numpy(y), torch.ones(y.shape[:2])).detach().numpy()
        np.testing.assert_allclose(got, want, atol=1e-5)
