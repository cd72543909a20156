"""Static penetration check: a node lying inside the material of another part of the petal.

Every hexahedral cell of the two-layer petal is solid material. A node inside a cell that
does not contain it has passed into the petal (or folded its own rib through itself).
Each cell is split into the six Kuhn tetrahedra around its 0-7 diagonal (corner index
a*4 + b*2 + l) and tested with barycentric signs. Independent of the collision response,
so the benchmark and tests use it as a check.
"""
import numpy as np
from numba import njit

# The six Kuhn tetrahedra of a hexahedral cell (local corners 0-7, all around the 0-7
# diagonal): a node inside the cell is inside one of them.
KUHN_TETS = np.array([[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7],
                      [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]], dtype=np.int64)


@njit(cache=True)
def _det3(ax, ay, az, bx, by, bz, cx, cy, cz):
    return ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)


@njit(cache=True)
def _in_tet(p, a, b, c, d):
    # Signed volumes: p is inside when all four sub-volumes share the sign of the whole.
    v = _det3(b[0] - a[0], b[1] - a[1], b[2] - a[2], c[0] - a[0], c[1] - a[1], c[2] - a[2],
              d[0] - a[0], d[1] - a[1], d[2] - a[2])
    if v == 0.0:
        return False
    s1 = _det3(b[0] - p[0], b[1] - p[1], b[2] - p[2], c[0] - p[0], c[1] - p[1], c[2] - p[2],
               d[0] - p[0], d[1] - p[1], d[2] - p[2])
    s2 = _det3(p[0] - a[0], p[1] - a[1], p[2] - a[2], c[0] - a[0], c[1] - a[1], c[2] - a[2],
               d[0] - a[0], d[1] - a[1], d[2] - a[2])
    s3 = _det3(b[0] - a[0], b[1] - a[1], b[2] - a[2], p[0] - a[0], p[1] - a[1], p[2] - a[2],
               d[0] - a[0], d[1] - a[1], d[2] - a[2])
    s4 = _det3(b[0] - a[0], b[1] - a[1], b[2] - a[2], c[0] - a[0], c[1] - a[1], c[2] - a[2],
               p[0] - a[0], p[1] - a[1], p[2] - a[2])
    if v > 0:
        return s1 > 0 and s2 > 0 and s3 > 0 and s4 > 0
    return s1 < 0 and s2 < 0 and s3 < 0 and s4 < 0


@njit(cache=True)
def count_embedded_nodes(x, nodes, cells, nbr_ptr, nbr_idx):
    """How many of ``nodes`` lie strictly inside a cell they are not attached to."""
    count = 0
    kuhn = KUHN_TETS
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
                if _in_tet(p, x[cells[c, kuhn[t, 0]]], x[cells[c, kuhn[t, 1]]],
                           x[cells[c, kuhn[t, 2]]], x[cells[c, kuhn[t, 3]]]):
                    inside = True
                    break
            if inside:
                break
        if inside:
            count += 1
    return count
