"""Static penetration check: a node lying inside the material of another part of the petal.

Every hexahedral cell of the two-layer petal is solid material. A node inside a cell that
does not contain it has passed into the petal (or folded its own rib through itself).
Each cell is split into the six Kuhn tetrahedra around its 0-7 diagonal
(:data:`..geometry.tets.CELL_TETS`, corner index a*4 + b*2 + l) and tested with
barycentric signs. Independent of the collision response, so the benchmark and tests use
it as a check.
"""
import numpy as np
from numba import njit

from ..geometry.tets import CELL_TETS, triple_product

# The cell's six tetrahedra (:data:`CELL_TETS`) with their corners in ascending order, as
# this test was written and validated for: the inside test needs no orientation, but its
# rounding near a face depends on which corner comes first.
_TET_CORNERS = np.sort(CELL_TETS, axis=1)


@njit(cache=True)
def _in_tet(p, a, b, c, d):
    # Signed volumes (x6): p is inside when all four sub-volumes share the sign of the whole.
    bx, by, bz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    cx, cy, cz = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    dx, dy, dz = d[0] - a[0], d[1] - a[1], d[2] - a[2]
    px, py, pz = p[0] - a[0], p[1] - a[1], p[2] - a[2]
    v = triple_product(bx, by, bz, cx, cy, cz, dx, dy, dz)
    if v == 0.0:
        return False
    s1 = triple_product(b[0] - p[0], b[1] - p[1], b[2] - p[2], c[0] - p[0], c[1] - p[1],
                        c[2] - p[2], d[0] - p[0], d[1] - p[1], d[2] - p[2])
    s2 = triple_product(px, py, pz, cx, cy, cz, dx, dy, dz)
    s3 = triple_product(bx, by, bz, px, py, pz, dx, dy, dz)
    s4 = triple_product(bx, by, bz, cx, cy, cz, px, py, pz)
    if v > 0:
        return s1 > 0 and s2 > 0 and s3 > 0 and s4 > 0
    return s1 < 0 and s2 < 0 and s3 < 0 and s4 < 0


@njit(cache=True)
def count_embedded_nodes(x, nodes, cells, nbr_ptr, nbr_idx):
    """How many of ``nodes`` lie strictly inside a cell they are not attached to."""
    count = 0
    corners = _TET_CORNERS
    lo = np.empty(3)
    hi = np.empty(3)
    for n in range(nodes.shape[0]):
        i = nodes[n]
        p = x[i]
        inside = False
        for c in range(cells.shape[0]):
            for d in range(3):
                lo[d] = np.inf
                hi[d] = -np.inf
            for k in range(8):
                for d in range(3):
                    lo[d] = min(lo[d], x[cells[c, k], d])
                    hi[d] = max(hi[d], x[cells[c, k], d])
            if (p[0] < lo[0] or p[0] > hi[0] or p[1] < lo[1] or p[1] > hi[1]
                    or p[2] < lo[2] or p[2] > hi[2]):
                continue
            attached = False
            for k in range(8):
                if cells[c, k] == i:
                    attached = True
                    break
            if attached:
                continue
            for t in range(6):
                if _in_tet(p, x[cells[c, corners[t, 0]]], x[cells[c, corners[t, 1]]],
                           x[cells[c, corners[t, 2]]], x[cells[c, corners[t, 3]]]):
                    inside = True
                    break
            if inside:
                break
        if inside:
            count += 1
    return count
