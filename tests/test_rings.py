"""Kernel-5 and zig-zag dilated rings: slow reference walk, invariants, hand-written goldens."""

from __future__ import annotations

import numpy as np
import pytest
from meshes import icosahedron, octahedron, subdivided_icosahedron, tetrahedron, torus
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import shortest_path

from remesh.rings import entry_index, kernel5_rings, zigzag_dilated
from remesh.topology import face_neighbours

# ---------------------------------------------------------------- slow, obvious reference walk


class _Walker:
    """Plain-Python face walker over a dict of directed edges (independent of remesh.topology)."""

    def __init__(self, faces: np.ndarray) -> None:
        self.faces = [tuple(int(x) for x in f) for f in faces]
        self.owner = {}
        for fi, (a, b, c) in enumerate(self.faces):
            for e in ((a, b), (b, c), (c, a)):
                self.owner[e] = fi

    def across(self, f: int, k: int) -> tuple[int, int]:
        """Cross edge ``k`` of face ``f``: (the face on the other side, its edge index there)."""
        a, b = self.faces[f][k], self.faces[f][(k + 1) % 3]
        g = self.owner[(b, a)]
        ga = self.faces[g]
        j = next(i for i in range(3) if ga[i] == b and ga[(i + 1) % 3] == a)
        return g, j

    def ring(self, f: int) -> list[int]:
        out = []
        for k in range(3):
            g, j = self.across(f, k)
            after, _ = self.across(g, (j + 1) % 3)
            before, _ = self.across(g, (j + 2) % 3)
            out += [after, g, before]
        return out

    def dilated(self, f: int, r: int) -> list[int]:
        out = []
        for k in range(3):
            cur, j = self.across(f, k)
            for step in range(1, r):
                turn = 1 if step % 2 == 1 else 2  # zig: counter-clockwise, zag: clockwise
                cur, j = self.across(cur, (j + turn) % 3)
            out.append(cur)
        return out


def _cases():
    v, lv = subdivided_icosahedron(2)
    return {
        "tetrahedron": tetrahedron()[1],
        "octahedron": octahedron()[1],
        "icosahedron": icosahedron()[1],
        "icosahedron_d2": lv[2],
        "torus": torus(10, 7)[1],
    }


@pytest.mark.parametrize("name", list(_cases()))
def test_fast_rings_match_reference_walk(name: str) -> None:
    faces = _cases()[name]
    nbr = face_neighbours(faces)
    walker = _Walker(faces)
    ring = kernel5_rings(faces, nbr)
    assert ring.shape == (len(faces), 9) and ring.dtype == np.int64
    assert ring.tolist() == [walker.ring(f) for f in range(len(faces))]
    for r in (1, 2, 3, 4, 5, 6, 12):
        dil = zigzag_dilated(faces, nbr, r)
        assert dil.shape == (len(faces), 3) and dil.dtype == np.int64
        assert dil.tolist() == [walker.dilated(f, r) for f in range(len(faces))], r
    assert np.array_equal(zigzag_dilated(faces, nbr, 1), nbr)


def test_entry_index_points_back() -> None:
    faces = subdivided_icosahedron(1)[1][1]
    nbr = face_neighbours(faces)
    entry = entry_index(faces, nbr)
    assert np.array_equal(nbr[nbr, entry], np.repeat(np.arange(len(faces))[:, None], 3, axis=1))


def test_dilation_must_be_positive() -> None:
    faces = octahedron()[1]
    with pytest.raises(ValueError, match="dilation"):
        zigzag_dilated(faces, face_neighbours(faces), 0)


# ---------------------------------------------------------------- invariants


def _adjacent(nbr: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (nbr[a] == b[:, None]).any(axis=1)


@pytest.mark.parametrize("name", ["icosahedron_d2", "torus", "octahedron"])
def test_ring_is_closed_ccw_cycle(name: str) -> None:
    """Inside each triple consecutive faces are edge-adjacent; triple k ends and triple k+1 starts
    at faces through corner v_{k+1} of f (edge-adjacent at valence 5, equal at valence 4)."""
    faces = _cases()[name]
    nbr = face_neighbours(faces)
    ring = kernel5_rings(faces, nbr)
    for k in range(3):
        for m in (3 * k, 3 * k + 1):
            assert np.all(_adjacent(nbr, ring[:, m], ring[:, m + 1]))
        corner_start = faces[:, k]  # ring[3k] touches v_k, ring[3k+2] touches v_{k+1}
        corner_end = faces[:, (k + 1) % 3]
        assert np.all((faces[ring[:, 3 * k]] == corner_start[:, None]).any(axis=1))
        assert np.all((faces[ring[:, 3 * k + 2]] == corner_end[:, None]).any(axis=1))
        nxt = ring[:, (3 * k + 3) % 9]
        assert np.all((faces[nxt] == corner_end[:, None]).any(axis=1))


def test_ring_winds_once_counter_clockwise_on_sphere() -> None:
    """On the subdivided sphere the 9 ring centres, seen from outside, turn CCW exactly once."""
    v, lv = subdivided_icosahedron(3)
    faces = lv[3]
    ring = kernel5_rings(faces, face_neighbours(faces))
    centre = v[faces].mean(axis=1)
    n = centre / np.linalg.norm(centre, axis=1, keepdims=True)
    e1 = v[faces[:, 0]] - centre
    e1 -= n * np.einsum("ij,ij->i", e1, n)[:, None]
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(n, e1)
    rel = centre[ring] - centre[:, None, :]  # [F, 9, 3]
    ang = np.arctan2(np.einsum("fkc,fc->fk", rel, e2), np.einsum("fkc,fc->fk", rel, e1))
    step = (np.diff(np.concatenate([ang, ang[:, :1]], axis=1), axis=1) + np.pi) % (2 * np.pi)
    step -= np.pi  # signed turn between consecutive entries, in (-pi, pi]
    valence6 = (ring[:, :, None] != ring[:, None, :]).sum(axis=(1, 2)) == 72  # 9 distinct
    assert valence6.mean() > 0.9
    assert np.all(step[valence6] > 0)
    assert np.allclose(step[valence6].sum(axis=1), 2 * np.pi)


@pytest.mark.parametrize("r", [1, 2, 3, 4, 6, 9])
def test_dilated_entries_at_face_distance_r(r: int) -> None:
    """Away from the 12 valence-5 vertices every dilated entry is at BFS face distance r."""
    _, lv = subdivided_icosahedron(4)
    faces = lv[4]
    nbr = face_neighbours(faces)
    n_f = len(faces)
    adj = coo_matrix(
        (np.ones(3 * n_f), (np.repeat(np.arange(n_f), 3), nbr.ravel())), shape=(n_f, n_f)
    ).tocsr()
    singular = np.flatnonzero(np.isin(faces, np.arange(12)).any(axis=1))
    dist_to_singular = shortest_path(adj, unweighted=True, indices=singular).min(axis=0)
    far = np.flatnonzero(dist_to_singular > r + 1)
    src = np.random.default_rng(r).choice(far, 60, replace=False)
    dist = shortest_path(adj, unweighted=True, indices=src)  # [60, F]
    dil = zigzag_dilated(faces, nbr, r)
    assert np.all(dist[np.arange(len(src))[:, None], dil[src]] == r)
    if r > 1:  # the three entries are distinct: the pattern does not fold back
        assert np.all(np.sort(dil[src], axis=1)[:, 1:] != np.sort(dil[src], axis=1)[:, :-1])


def test_dilated_at_distance_r_on_torus() -> None:
    """A torus grid is valence 6 everywhere: every entry of every face is at distance r."""
    faces = torus(24, 16)[1]
    nbr = face_neighbours(faces)
    n_f = len(faces)
    adj = coo_matrix(
        (np.ones(3 * n_f), (np.repeat(np.arange(n_f), 3), nbr.ravel())), shape=(n_f, n_f)
    ).tocsr()
    dist = shortest_path(adj, unweighted=True)
    for r in (2, 3, 5, 7):
        dil = zigzag_dilated(faces, nbr, r)
        assert np.all(dist[np.arange(n_f)[:, None], dil] == r), r


# ---------------------------------------------------------------- golden values by hand
#
#  Octahedron (tests/meshes.py), seen from +z; vertices 0:+x 1:-x 2:+y 3:-y 4:+z 5:-z.
#  Upper faces 0..3 around +z; lower face 4+i lies under upper face i:
#
#              +y(2)
#            /   |   \
#          /  1  |  0  \          0 = (0,2,4)   4 = (2,0,5)   under 0
#    -x(1) ---- +z(4) ---- +x(0)  1 = (2,1,4)   5 = (1,2,5)   under 1
#          \  2  |  3  /          2 = (1,3,4)   6 = (3,1,5)   under 2
#            \   |   /            3 = (3,0,4)   7 = (0,3,5)   under 3
#              -y(3)
#
#  Face 0 = (+x, +y, +z): edge (+x,+y) -> 4, edge (+y,+z) -> 1, edge (+z,+x) -> 3.
#  Ring, per neighbour [after entry, neighbour, before entry]:
#    n0 = 4 = (2,0,5) entered by edge (2,0): after (0,5) -> 7, before (5,2) -> 5   -> [7, 4, 5]
#    n1 = 1 = (2,1,4) entered by edge (4,2): after (2,1) -> 5, before (1,4) -> 2   -> [5, 1, 2]
#    n2 = 3 = (3,0,4) entered by edge (0,4): after (4,3) -> 2, before (3,0) -> 7   -> [2, 3, 7]
#  (all octahedron vertices have valence 4, so the triple ends repeat: 5, 2, 7.)
#  Dilation 2 = one zig from each neighbour = the "after" faces: [7, 5, 2].
#  Dilation 3 = then one zag: 7 entered by (5,0), leave by (3,5) -> 6; 5 by (1,2), leave (5,1) -> 6;
#  2 by (3,4), leave (1,3) -> 6: all three walks reach the antipode 6 = (-y,-x,-z).


def test_octahedron_golden() -> None:
    faces = octahedron()[1]
    nbr = face_neighbours(faces)
    assert nbr[0].tolist() == [4, 1, 3]
    assert kernel5_rings(faces, nbr)[0].tolist() == [7, 4, 5, 5, 1, 2, 2, 3, 7]
    assert zigzag_dilated(faces, nbr, 2)[0].tolist() == [7, 5, 2]
    assert zigzag_dilated(faces, nbr, 3)[0].tolist() == [6, 6, 6]


def test_tetrahedron_golden() -> None:
    """Valence 3: the ring of a face visits the other three faces three times each, and the
    'after' face of neighbour k is the neighbour before it around f."""
    faces = tetrahedron()[1]  # 0 = (0,2,1), 1 = (0,1,3), 2 = (0,3,2), 3 = (1,2,3)
    nbr = face_neighbours(faces)
    # face 0: edge (0,2) -> 2, edge (2,1) -> 3, edge (1,0) -> 1
    assert nbr[0].tolist() == [2, 3, 1]
    assert kernel5_rings(faces, nbr)[0].tolist() == [1, 2, 3, 2, 3, 1, 3, 1, 2]
