"""The shared geometry (asagao_ros.core.geometry): the tetrahedron volume and the grid
broad phase, against computations by hand."""
from fractions import Fraction

import numpy as np
import pytest

from asagao_ros.core.geometry.grid import element_boxes, overlapping_boxes
from asagao_ros.core.geometry.tets import CELL_TETS, tet_volume_gradient, tet_volumes


def _det_by_hand(p):
    # (b - a) . ((c - a) x (d - a)) in exact rationals.
    a, b, c, d = ([Fraction(int(v)) for v in row] for row in p)
    u = [b[k] - a[k] for k in range(3)]
    v = [c[k] - a[k] for k in range(3)]
    w = [d[k] - a[k] for k in range(3)]
    return (u[0] * (v[1] * w[2] - v[2] * w[1]) - u[1] * (v[0] * w[2] - v[2] * w[0])
            + u[2] * (v[0] * w[1] - v[1] * w[0]))


def test_the_tet_volume_is_a_sixth_of_the_edge_determinant_by_hand():
    """On integer corners (every product exact in float64) six times the shared volume is
    the determinant of the edges exactly, sign included, and the gradient's volume
    agrees with it to rounding."""
    rng = np.random.default_rng(5)
    p = rng.integers(-60, 61, size=(200, 4, 3)).astype(float)
    x = p.reshape(-1, 3)
    tets = np.arange(x.shape[0], dtype=np.int32).reshape(-1, 4)
    volume = tet_volumes(x, tets)
    exact = np.array([float(_det_by_hand(q)) for q in p])
    assert np.array_equal(6.0 * volume, exact)
    assert np.any(exact < 0) and np.any(exact > 0)
    for q, v in zip(p, volume):
        u, s, w = q[1] - q[0], q[2] - q[0], q[3] - q[0]
        assert tet_volume_gradient(*u, *s, *w)[0] == pytest.approx(v, abs=1e-9)


def test_the_cell_split_fills_the_cube_with_six_positive_tets():
    x = np.array([[l, b, a] for a in (0, 1) for b in (0, 1) for l in (0, 1)], float)
    volume = tet_volumes(x, CELL_TETS.astype(np.int32))
    assert np.array_equal(volume, np.full(6, 1 / 6))
    assert len({frozenset(t) for t in CELL_TETS.tolist()}) == 6


def _brute_pairs(lo_a, hi_a, lo_b, hi_b):
    hit = np.all((lo_a[:, None] <= hi_b[None]) & (lo_b[None] <= hi_a[:, None]), axis=2)
    return np.argwhere(hit)


@pytest.mark.parametrize('seed', range(6))
def test_the_grid_finds_every_overlapping_pair_once_in_order(seed):
    """Against all pairs: the same pairs of overlapping or touching boxes, none twice,
    ordered by the first box and then the second, whatever the cells' size (boxes of all
    sizes, points, touching faces and a far-flung outlier)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, 1.0, (300, 3))
    x[7] = (40.0, -30.0, 25.0)                       # a node flung far off
    x[11] = x[12]                                    # two coincident points
    tris = rng.integers(0, 300, (250, 3)).astype(np.int32)
    tris[:40] = np.sort(rng.integers(0, 300, (40, 3)), axis=1)
    edges = rng.integers(0, 300, (200, 2)).astype(np.int32)
    points = np.arange(300, dtype=np.int32).reshape(-1, 1)
    lo_t, hi_t = element_boxes(x, tris, 0.05 * (seed % 2), None)
    for elements in (edges, points):
        lo_a, hi_a = element_boxes(x, elements, 0.0, None)
        lo_a[3] = hi_t[5]                            # boxes that only touch
        hi_a[3] = np.maximum(hi_a[3], lo_a[3])
        want = _brute_pairs(lo_a, hi_a, lo_t, hi_t)
        got = overlapping_boxes(lo_a, hi_a, lo_t, hi_t)
        assert np.array_equal(got, want)         # argwhere's order: by row, then column
        # The cells' size (here set by a long box) changes nothing but the speed.
        hi_a[0] = lo_a[0] + 2.0
        assert np.array_equal(overlapping_boxes(lo_a, hi_a, lo_t, hi_t),
                              _brute_pairs(lo_a, hi_a, lo_t, hi_t))


def test_swept_boxes_hold_both_ends_of_the_step():
    x = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, -1.0]])
    dx = np.array([[-1.0, 0.5, 0.0], [0.0, 0.0, 3.0]])
    lo, hi = element_boxes(x, np.array([[0, 1]], np.int32), 0.25, dx)
    assert np.array_equal(lo, [[-1.25, -0.25, -1.25]])
    assert np.array_equal(hi, [[1.25, 2.25, 2.25]])
