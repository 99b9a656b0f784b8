"""Batching: padded block layout, index remapping, masks, validation of ONNX inputs, unpadding."""

from __future__ import annotations

import numpy as np
import pytest
from meshes import subdivide_levels, subdivided_icosahedron, subdivided_octahedron, torus

from remesh.batching import (
    batch_layout,
    model_inputs,
    pad_face_ids,
    unpad_faces,
    validate_inputs,
)
from remesh.errors import IndexRangeError, MeshError, ModelInputError
from remesh.features import hierarchy_features
from remesh.hierarchy import MeshHierarchy, build_hierarchy
from remesh.manifest import TensorSpec, parse_index_name

DEPTH = 2
NAMES = ["feats", "mask", "nbr0", "nbr1", "nbr2", "ring0", "ring2", "dil2_0", "dil3_2", "dil6_2"]


@pytest.fixture(scope="module")
def batch() -> list[MeshHierarchy]:
    """Base sizes 20 (icosahedron), 8 (octahedron), 32 (torus 4x4)."""
    hs = [
        build_hierarchy(*subdivided_icosahedron(DEPTH)),
        build_hierarchy(*subdivided_octahedron(DEPTH)),
    ]
    v, f = torus(4, 4)
    hs.append(build_hierarchy(*subdivide_levels(v, f, DEPTH)))
    return hs


def _array(h: MeshHierarchy, name: str) -> np.ndarray:
    spec = parse_index_name(name)
    assert spec is not None
    if spec.kind == "nbr":
        return h.neighbours[spec.level]
    if spec.kind == "ring":
        return h.rings[spec.level]
    return h.dilated(spec.level, spec.dilation)


def test_padded_ids_are_block_layout() -> None:
    """Children of a padded face are the padded ids of its children, at every level."""
    n, big = 8, 20
    for d in range(1, 4):
        f = np.arange(n * 4 ** (d - 1))
        for k in range(4):
            child = k * n * 4 ** (d - 1) + f  # child k in the mesh's own layout
            padded_child = k * big * 4 ** (d - 1) + pad_face_ids(f, n, big)
            assert np.array_equal(pad_face_ids(child, n, big), padded_child)
    ids = pad_face_ids(np.arange(n * 16), n, big)
    assert len(np.unique(ids)) == len(ids) and np.all(ids % big < n) and ids.max() < big * 16
    assert np.array_equal(pad_face_ids(np.arange(50), 50, 50), np.arange(50))


def test_single_mesh_is_unchanged(batch: list[MeshHierarchy]) -> None:
    h = batch[0]
    x = hierarchy_features(h)
    out = model_inputs([h], [x], NAMES)
    assert np.array_equal(out["feats"][0], x) and out["feats"].dtype == np.float32
    assert np.array_equal(out["mask"], np.ones((1, 20), np.float32))
    for name in NAMES[2:]:
        assert out[name].dtype == np.int64
        assert np.array_equal(out[name][0], _array(h, name)), name


def test_mixed_batch_layout(batch: list[MeshHierarchy]) -> None:
    feats = [hierarchy_features(h) for h in batch]
    out = model_inputs(batch, feats, NAMES)
    n_pad = 32
    assert out["feats"].shape == (3, 13, n_pad * 16)
    assert out["mask"].tolist() == [[1.0] * 20 + [0.0] * 12, [1.0] * 8 + [0.0] * 24, [1.0] * 32]
    for b, h in enumerate(batch):
        n = h.base_faces
        real = pad_face_ids(np.arange(n * 16), n, n_pad)
        pad = np.setdiff1d(np.arange(n_pad * 16), real)
        assert np.array_equal(out["feats"][b][:, real], feats[b])
        assert np.all(out["feats"][b][:, pad] == 0)
        for name in NAMES[2:]:
            spec = parse_index_name(name)
            n_f = n_pad * 4**spec.level
            idx = out[name][b]
            assert idx.shape == (n_f, spec.width)
            rows = pad_face_ids(np.arange(n * 4**spec.level), n, n_pad)
            assert np.array_equal(idx[rows], pad_face_ids(_array(h, name), n, n_pad))
            rest = np.setdiff1d(np.arange(n_f), rows)
            assert np.all(idx[rest] == rest[:, None])  # padded faces point to themselves
            assert np.all(idx[rows] % n_pad < n)  # real faces never see padding
    validate_inputs(out)


def test_packed_batch_layout(batch: list[MeshHierarchy]) -> None:
    """The meshes side by side in one row of 20 + 8 + 32 base faces, none padded; each sees
    only its own faces; gathering and pooling there equal each mesh alone."""
    rng = np.random.default_rng(0)
    feats = [rng.normal(size=(13, len(h.faces[DEPTH]))).astype(np.float32) for h in batch]
    out = model_inputs(batch, feats, NAMES, packed=True)
    assert batch_layout([20, 8, 32], packed=True) == ([0, 0, 0], [0, 20, 28], 60)
    assert batch_layout([20, 8, 32]) == ([0, 1, 2], [0, 0, 0], 32)
    n = 60
    assert out["feats"].shape == (1, 13, n * 16)
    assert out["mask"].tolist() == [[1.0] * 20 + [0.0] * 40, [0.0] * 20 + [1.0] * 8 + [0.0] * 32,
                                    [0.0] * 28 + [1.0] * 32]
    x = out["feats"][0]
    pooled = x.reshape(13, 4, -1).max(axis=1)  # [13, F_1]
    seen = []
    for b, (h, o) in enumerate(zip(batch, [0, 20, 28], strict=True)):
        nb = h.base_faces
        real = pad_face_ids(np.arange(nb * 16), nb, n, o)
        seen.append(real)
        assert np.array_equal(x[:, real], feats[b])
        assert np.array_equal(x[:, out["ring2"][0][real]], feats[b][:, h.rings[DEPTH]])
        f1 = pad_face_ids(np.arange(nb * 4), nb, n, o)
        own_pool = feats[b].reshape(13, 4, -1).max(axis=1)
        assert np.array_equal(pooled[:, f1], own_pool)
        for name in NAMES[2:]:
            spec = parse_index_name(name)
            rows = pad_face_ids(np.arange(nb * 4**spec.level), nb, n, o)
            assert np.array_equal(out[name][0][rows], pad_face_ids(_array(h, name), nb, n, o))
            assert np.all(np.isin(out[name][0][rows] % n, np.arange(o, o + nb)))  # its own
    assert np.array_equal(np.sort(np.concatenate(seen)), np.arange(n * 16))  # no padding
    with pytest.raises(ValueError, match="packed"):
        model_inputs(batch, feats, NAMES, packed=True, pad_to=64)


def test_gather_and_pool_commute_with_padding(batch: list[MeshHierarchy]) -> None:
    """What a network does (gather neighbours, pool 4 children) on the padded batch equals doing
    it on each mesh alone: the padded layout is a faithful block layout."""
    rng = np.random.default_rng(0)
    feats = [rng.normal(size=(13, len(h.faces[DEPTH]))).astype(np.float32) for h in batch]
    out = model_inputs(batch, feats, ["feats", "ring2", "dil3_2", "nbr1"])
    x = out["feats"]  # [B, 13, F_2]
    gathered = np.stack([x[b][:, out["ring2"][b]] for b in range(3)])  # [B, 13, F_2, 9]
    pooled = x.reshape(3, 13, 4, -1).max(axis=2)  # [B, 13, F_1] max over the 4 children
    bases = [h.base_faces for h in batch]
    for b, h in enumerate(batch):
        own = feats[b]
        got = unpad_faces(gathered.transpose(0, 1, 3, 2), bases)[b]  # [13, 9, F_2]
        assert np.array_equal(got, own[:, h.rings[DEPTH]].transpose(0, 2, 1))
        own_pool = own.reshape(13, 4, -1).max(axis=1)
        assert np.array_equal(unpad_faces(pooled, bases)[b], own_pool)
        nb = np.stack([pooled[c][:, out["nbr1"][c]] for c in range(3)])  # [B, 13, F_1, 3]
        got = unpad_faces(nb.transpose(0, 1, 3, 2), bases)[b]
        assert np.array_equal(got, own_pool[:, h.neighbours[1]].transpose(0, 2, 1))


def test_unpad_inverts_padding_and_pad_to(batch: list[MeshHierarchy]) -> None:
    feats = [hierarchy_features(h) for h in batch]
    out = model_inputs(batch, feats, ["feats", "mask"], pad_to=40)
    assert out["mask"].shape == (3, 40)
    back = unpad_faces(out["feats"], [h.base_faces for h in batch], padded_base=40)
    for b in range(3):
        assert np.array_equal(back[b], feats[b])
    with pytest.raises(ValueError, match="4\\*\\*d"):
        unpad_faces(out["feats"][:, :, :-1], [20, 8, 32], padded_base=40)


def test_model_inputs_rejects_bad_arguments(batch: list[MeshHierarchy]) -> None:
    feats = [hierarchy_features(h) for h in batch]
    with pytest.raises(ValueError, match="unknown"):
        model_inputs(batch, feats, ["feats", "edges0"])
    with pytest.raises(ValueError, match="level 3"):
        model_inputs(batch, feats, ["nbr3"])
    with pytest.raises(ValueError, match="pad_to"):
        model_inputs(batch, feats, ["mask"], pad_to=10)
    with pytest.raises(ValueError, match="feats"):
        model_inputs(batch, [f[:, :-1] for f in feats], ["feats"])
    shallow = build_hierarchy(*subdivided_icosahedron(1))
    with pytest.raises(ValueError, match="depth"):
        model_inputs([batch[0], shallow], feats[:1] + [hierarchy_features(shallow)], ["mask"])


def _specs() -> list[TensorSpec]:
    shapes = {"feats": ("float32", ["B", 13, "F_2"]), "mask": ("float32", ["B", "F_0"])}
    out = []
    for name in NAMES:
        if name in shapes:
            dt, sh = shapes[name]
        else:
            spec = parse_index_name(name)
            dt, sh = "int64", ["B", f"F_{spec.level}", spec.width]
        out.append(TensorSpec(name, dt, sh))
    return out


def test_validate_inputs(batch: list[MeshHierarchy]) -> None:
    feats = [hierarchy_features(h) for h in batch]
    good = model_inputs(batch, feats, NAMES)
    validate_inputs(good, _specs())

    def broken(name: str, value: np.ndarray) -> dict[str, np.ndarray]:
        d = dict(good)
        d[name] = value
        return d

    neg = good["ring2"].copy()
    neg[1, 5, 3] = -1
    big = good["dil3_2"].copy()
    big[0, 0, 0] = big.shape[1]
    cases = {
        "negative": broken("ring2", neg),
        "too large": broken("dil3_2", big),
        "dtype": broken("nbr1", good["nbr1"].astype(np.int32)),
        "batch": broken("nbr0", good["nbr0"][:2]),
        "level size": broken("nbr1", good["nbr2"]),
        "width": broken("ring0", good["ring0"][:, :, :3]),
        "feats size": broken("feats", good["feats"][:, :, :-32]),
    }
    index_cases = {"negative", "too large"}  # the others are dtype / shape problems
    for what, inputs in cases.items():
        want = IndexRangeError if what in index_cases else ModelInputError
        for specs in (None, _specs()):
            with pytest.raises(want) as info:
                validate_inputs(inputs, specs)
            assert (type(info.value) is IndexRangeError) == (what in index_cases), what
    assert issubclass(IndexRangeError, ModelInputError) and issubclass(ModelInputError, MeshError)
    missing = dict(good)
    del missing["dil6_2"]
    validate_inputs(missing)  # fine on its own ...
    with pytest.raises(ModelInputError, match="missing"):
        validate_inputs(missing, _specs())  # ... but the model needs it
    with pytest.raises(ModelInputError, match="F_0"):
        validate_inputs(broken("mask", good["mask"][:, :-1]), _specs())
