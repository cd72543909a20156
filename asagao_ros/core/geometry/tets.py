"""Tetrahedra: the signed volume, its gradient, and the split of a hexahedral cell.

Positions ``x`` [node_count, 3] m; a tetrahedron (a, b, c, d) is positive when
(b - a, c - a, d - a) is a right-handed frame.
"""
import numpy as np
from numba import njit

# Six tetrahedra of a hexahedral cell with corner (a, b, l) at a*4 + b*2 + l (a lower /
# upper cross-section, b column, l layer): the Kuhn split, one tetrahedron per monotone
# path 0 -> 7 along the cube's edges (the comment names the order of the steps), so every
# tetrahedron holds the main diagonal 0-7 and a point inside the cell is inside one of
# them. Vertex order is chosen so that all six have the same orientation: positive
# volume when the l, b, a directions form a right-handed frame, as in every cell of the
# flower (layer radially out, column counter-clockwise, section up).
CELL_TETS = np.array([[0, 1, 3, 7],    # l, b, a
                      [0, 5, 1, 7],    # l, a, b (reordered)
                      [0, 3, 2, 7],    # b, l, a (reordered)
                      [0, 2, 6, 7],    # b, a, l
                      [0, 4, 5, 7],    # a, l, b
                      [0, 6, 4, 7]],   # a, b, l (reordered)
                     dtype=np.int64)


@njit(cache=True, inline='always')
def triple_product(ux, uy, uz, vx, vy, vz, wx, wy, wz):
    """u . (v x w) [m^3 for edges in m]: six times the signed volume of the tetrahedron
    with edges u, v, w from one corner."""
    return ux * (vy * wz - vz * wy) + uy * (vz * wx - vx * wz) + uz * (vx * wy - vy * wx)


@njit(cache=True, inline='always')
def tet_volume(x, a, b, c, d):
    """Signed volume [m^3] of the tetrahedron of nodes a, b, c, d:
    (b - a) . ((c - a) x (d - a)) / 6."""
    return triple_product(x[b, 0] - x[a, 0], x[b, 1] - x[a, 1], x[b, 2] - x[a, 2],
                          x[c, 0] - x[a, 0], x[c, 1] - x[a, 1], x[c, 2] - x[a, 2],
                          x[d, 0] - x[a, 0], x[d, 1] - x[a, 1], x[d, 2] - x[a, 2]) / 6.0


@njit(cache=True)
def tet_volumes(x, tets):
    """Signed volumes [m^3] of tets [k, 4] (node rows): :func:`tet_volume` of each."""
    out = np.empty(tets.shape[0])
    for t in range(tets.shape[0]):
        out[t] = tet_volume(x, tets[t, 0], tets[t, 1], tets[t, 2], tets[t, 3])
    return out


@njit(cache=True, inline='always')
def tet_volume_gradient(ux, uy, uz, vx, vy, vz, wx, wy, wz):
    """The signed volume V [m^3] of the tetrahedron with edges u = b - a, v = c - a,
    w = d - a [m] and its gradient [m^2] with respect to corners b, c and d (a's is minus
    their sum): (V, gbx, gby, gbz, gcx, gcy, gcz, gdx, gdy, gdz). V is u . gb, rounded
    differently from :func:`tet_volume` (each cofactor divided by 6 first)."""
    gbx, gby, gbz = (vy * wz - vz * wy) / 6.0, (vz * wx - vx * wz) / 6.0, (vx * wy - vy * wx) / 6.0
    gcx, gcy, gcz = (wy * uz - wz * uy) / 6.0, (wz * ux - wx * uz) / 6.0, (wx * uy - wy * ux) / 6.0
    gdx, gdy, gdz = (uy * vz - uz * vy) / 6.0, (uz * vx - ux * vz) / 6.0, (ux * vy - uy * vx) / 6.0
    return ux * gbx + uy * gby + uz * gbz, gbx, gby, gbz, gcx, gcy, gcz, gdx, gdy, gdz
