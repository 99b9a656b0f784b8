"""Vectorised SubdivNet layers == slow references (forward and backward), invariants, goldens."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model_export import reference as ref
from model_export.layers import (
    BilinearUpsample,
    FeaturePropagation,
    MaskedBatchNorm,
    MeshConv,
    MeshPool,
    MeshUnpool,
    gather_faces,
    level_mask,
    masked_global_pool,
)
from model_export.synthetic import sphere_levels, synthetic_inputs
from remesh.rings import kernel5_rings, zigzag_dilated
from remesh.topology import face_neighbours


@pytest.fixture(autouse=True)
def _float64():
    """Exact comparisons in double precision; restored so other test modules see float32."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)


@pytest.fixture(scope="module")
def mesh():
    """Two copies (batch 2) of a 20-face base sphere subdivided twice: indices per level."""
    _, levels = sphere_levels(20, 2)
    nbr = [face_neighbours(f) for f in levels]
    pairs = list(zip(levels, nbr, strict=True))
    out = {
        "nbr": [torch.from_numpy(np.stack([n, n])) for n in nbr],
        "ring": [torch.from_numpy(np.stack([kernel5_rings(f, n)] * 2)) for f, n in pairs],
        "dil": [torch.from_numpy(np.stack([zigzag_dilated(f, n, 3)] * 2)) for f, n in pairs],
    }
    return out


def _x(b: int, f: int, c: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, f, c, generator=g).requires_grad_(True)


def _same_fwd_bwd(fast, slow, inputs) -> None:
    out_f = fast(*inputs)
    out_s = slow(*inputs)
    torch.testing.assert_close(out_f, out_s, rtol=1e-10, atol=1e-10)
    g = torch.randn_like(out_f)
    grads_f = torch.autograd.grad(out_f, [t for t in inputs if t.requires_grad], g)
    grads_s = torch.autograd.grad(out_s, [t for t in inputs if t.requires_grad], g)
    for a, b in zip(grads_f, grads_s, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize(
    ("kind", "kernel", "stride"),
    [("nbr", 3, 1), ("ring", 5, 1), ("dil", 3, 1), ("nbr", 3, 2), ("ring", 5, 2)],
)
def test_mesh_conv_matches_reference(mesh, kind, kernel, stride) -> None:
    torch.manual_seed(0)
    conv = MeshConv(4, 5, kernel_size=kernel, dilation=3 if kind == "dil" else 1, stride=stride)
    idx = mesh[kind][1]  # level 1: 80 faces
    x = _x(2, idx.shape[1], 4)
    out = conv(x, idx)
    assert out.shape == (2, 80 // (4 if stride == 2 else 1), 5)
    _same_fwd_bwd(lambda a: conv(a, idx), lambda a: ref.mesh_conv_ref(conv, a, idx), [x])
    # weights get the same gradient too
    g = torch.randn_like(out)
    gw_fast = torch.autograd.grad(conv(x, idx), conv.linear.weight, g)[0]
    gw_slow = torch.autograd.grad(ref.mesh_conv_ref(conv, x, idx), conv.linear.weight, g)[0]
    torch.testing.assert_close(gw_fast, gw_slow)


def test_mesh_conv_gradcheck(mesh) -> None:
    conv = MeshConv(2, 3, kernel_size=5)
    idx = mesh["ring"][0]
    x = _x(2, 20, 2, seed=1)
    assert torch.autograd.gradcheck(lambda a: conv(a, idx), (x,))


@pytest.mark.parametrize("kind", ["nbr", "ring", "dil"])
@pytest.mark.parametrize("shift", [1, 2])
def test_mesh_conv_ring_start_invariance(mesh, kind, shift) -> None:
    """Where each ring starts (and its direction) does not change the output."""
    conv = MeshConv(3, 4, kernel_size=5 if kind == "ring" else 3)
    idx = mesh[kind][2]
    x = _x(2, idx.shape[1], 3).detach()
    base = conv(x, idx)
    # a different start for every face: roll each row by (f * shift) % n
    n = idx.shape[2]
    f = torch.arange(idx.shape[1])
    cols = (torch.arange(n)[None, :] + (f[:, None] * shift)) % n
    rolled = torch.gather(idx, 2, cols[None].expand_as(idx))
    torch.testing.assert_close(conv(x, rolled), base)
    torch.testing.assert_close(conv(x, idx.flip(2)), base)


def test_mesh_conv_golden_tetrahedron() -> None:
    """Tetrahedron: every face neighbours the other three. With weights (1, 10, 100, 1000) on
    [e_i ; sum e_j ; sum |e_{j+1}-e_j| ; sum |e_i - e_j|], values by hand:

    face 0: e=0, ring (1, 2, 4): 0 + 10*7 + 100*(1+2+3) + 1000*(1+2+4) = 7670
    face 1: e=1, ring (0, 4, 2): 1 + 10*6 + 100*(4+2+2) + 1000*(1+3+1) = 5861
    face 3: e=4, ring (0, 2, 1): 4 + 10*3 + 100*(2+1+1) + 1000*(4+2+3) = 9434
    """
    nbr = torch.tensor([[[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]]])
    x = torch.tensor([[[0.0], [1.0], [2.0], [4.0]]])
    conv = MeshConv(1, 1, bias=False)
    with torch.no_grad():
        conv.linear.weight.copy_(torch.tensor([[1.0, 10.0, 100.0, 1000.0]]))
    out = conv(x, nbr)[0, :, 0]
    assert out[0].item() == 7670.0
    assert out[1].item() == 5861.0
    assert out[3].item() == 9434.0


@pytest.mark.parametrize("mode", ["max", "mean"])
def test_pool_matches_reference(mode) -> None:
    x = _x(2, 80, 3)
    pool = MeshPool(mode)
    _same_fwd_bwd(pool, lambda a: ref.pool_ref(a, mode), [x])


def test_pool_golden() -> None:
    """Base of 1 face (F_0=1 only for this golden): children 0..3 hold 1, 5, 2, 0."""
    x = torch.tensor([[[1.0], [5.0], [2.0], [0.0]]])
    assert MeshPool("max")(x).item() == 5.0
    assert MeshPool("mean")(x).item() == 2.0


def test_unpool_matches_reference_and_inverts_pool() -> None:
    x = _x(2, 20, 3)
    _same_fwd_bwd(MeshUnpool(), ref.unpool_ref, [x])
    torch.testing.assert_close(MeshPool("mean")(MeshUnpool()(x)), x)


def test_bilinear_matches_reference(mesh) -> None:
    nbr = mesh["nbr"][1]
    x = _x(2, 80, 3)
    up = BilinearUpsample()
    out = up(x, nbr)
    assert out.shape == (2, 320, 3)
    _same_fwd_bwd(lambda a: up(a, nbr), lambda a: ref.bilinear_ref(a, nbr), [x])
    torch.testing.assert_close(out[:, 240:], x)  # central child = parent
    const = torch.full((2, 80, 3), 2.5)
    torch.testing.assert_close(up(const, nbr), torch.full((2, 320, 3), 2.5))


def test_bilinear_corner_faces_are_fine_neighbours() -> None:
    """The two coarse faces blended into corner child k are exactly the coarse parents of its
    fine neighbours other than the central child (checked on the subdivided mesh)."""
    _, levels = sphere_levels(12, 1)
    nc, nf = face_neighbours(levels[0]), face_neighbours(levels[1])
    f = len(nc)
    for k in range(3):
        for i in range(f):
            parents = {int(g) % f for g in nf[k * f + i]}
            assert parents == {i, int(nc[i, (k - 1) % 3]), int(nc[i, k])}
            assert 3 * f + i in nf[k * f + i]


def test_feature_propagation_matches_reference() -> None:
    g = torch.Generator().manual_seed(3)
    x = _x(2, 80, 4)
    idx = torch.randint(0, 80, (2, 30, 4), generator=g)
    w = torch.rand(2, 30, 4, generator=g) + 0.1
    prop = FeaturePropagation()
    _same_fwd_bwd(lambda a: prop(a, idx, w), lambda a: ref.propagate_ref(a, idx, w), [x])
    # all weight on entry 0 -> copy of that face
    w0 = torch.zeros(2, 30, 4)
    w0[..., 0] = 1.0
    torch.testing.assert_close(prop(x, idx, w0), gather_faces(x, idx)[:, :, 0])


def test_masked_batchnorm_matches_reference_and_ignores_padding() -> None:
    bn = MaskedBatchNorm(3).train()
    x = _x(2, 40, 3)
    mask = torch.ones(2, 40)
    mask[1, 25:] = 0
    _same_fwd_bwd(lambda a: bn(a, mask), lambda a: ref.batchnorm_ref(bn, a, mask), [x])
    # padded values do not change the real outputs
    y = x.detach().clone()
    y[1, 25:] = 1e3
    real = mask.bool()
    torch.testing.assert_close(bn(y, mask)[real], bn(x.detach(), mask)[real])
    # running stats move toward the real statistics only
    bn2 = MaskedBatchNorm(3, momentum=1.0).train()
    bn2(y, mask)
    rows = x.detach()[real]
    torch.testing.assert_close(bn2.running_mean, rows.mean(0))
    torch.testing.assert_close(bn2.running_var, rows.var(0))
    bn2.eval()
    torch.testing.assert_close(
        bn2(rows[None])[0], (rows - rows.mean(0)) / torch.sqrt(rows.var(0) + 1e-5)
    )


@pytest.mark.parametrize("mode", ["max", "mean"])
def test_masked_global_pool(mode) -> None:
    x = _x(2, 80, 3)
    mask = torch.ones(2, 80)
    mask[0, 50:] = 0
    _same_fwd_bwd(
        lambda a: masked_global_pool(a, mask, mode),
        lambda a: ref.global_pool_ref(a, mask, mode),
        [x],
    )


def test_level_mask_tiles_base_mask() -> None:
    mask = torch.tensor([[1.0, 1.0, 0.0]])
    m2 = level_mask(mask, 2)
    assert m2.shape == (1, 48)
    assert torch.equal(m2[0], mask[0, torch.arange(48) % 3])


def test_padded_batch_equals_unpadded() -> None:
    """A conv + BN(eval) + pool stack gives the same real-face outputs whether a mesh is alone
    or padded next to a bigger one (block-layout padding)."""
    names = ["mask", "nbr2", "ring2"]
    alone = synthetic_inputs([12], 2, names, channels=3, seed=5)
    both = synthetic_inputs([12, 20], 2, names, channels=3, seed=5)
    conv5, conv3 = MeshConv(3, 4, kernel_size=5), MeshConv(4, 4)

    def run(inp):
        x = torch.from_numpy(inp["feats"]).double().transpose(1, 2)
        x = conv5(x, torch.from_numpy(inp["ring2"])).relu()
        x = conv3(x, torch.from_numpy(inp["nbr2"]))
        x = MeshPool("max")(x)
        return masked_global_pool(x, level_mask(torch.from_numpy(inp["mask"]).double(), 1))

    torch.testing.assert_close(run(both)[0], run(alone)[0])


def test_bad_arguments() -> None:
    with pytest.raises(ValueError):
        MeshConv(1, 1, kernel_size=7)
    with pytest.raises(ValueError):
        MeshConv(1, 1, stride=3)
    with pytest.raises(ValueError):
        MeshPool("sum")
