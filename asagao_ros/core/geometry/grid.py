"""The uniform-grid broad phase: which axis-aligned boxes of one set overlap which of
another.

One query serves the three users: the node-face collision (node points against face
boxes grown by the skin), the contact barrier's candidates (swept vertex, edge and
triangle boxes) and the audit's crossings (edge boxes against triangle boxes). Every box
of the second set is binned in each grid cell it touches; every box of the first looks in
its own cells, and a pair whose boxes overlap (or touch) is kept in the one cell holding
the low corner of their intersection, so it is found exactly once. The cell index is a
monotone function of the coordinate, so two overlapping boxes always share a cell: the
grid decides only how fast the pairs are found, never which ones.

Boxes are ``lo``, ``hi`` [n, 3] float64 (m). Pairs come out as rows (p, q) of int64
[k, 2], p a row of the first set and q of the second, grouped by p ascending and q
ascending within each p: a function of the boxes alone, so the users' sums and their
order do not depend on the grid.
"""
from typing import NamedTuple

import numpy as np
from numba import njit


@njit(cache=True)
def element_boxes(x, elements, pad, dx):
    """Boxes ``(lo, hi)`` [n, 3] m of ``elements`` [n, k] (node rows of ``x`` [node_count,
    3] m), swept from x to x + ``dx`` [node_count, 3] m (None: not swept) and grown by
    ``pad`` [m] on every side."""
    n = elements.shape[0]
    lo = np.empty((n, 3))
    hi = np.empty((n, 3))
    for e in range(n):
        for a in range(3):
            lo[e, a] = np.inf
            hi[e, a] = -np.inf
        for k in range(elements.shape[1]):
            i = elements[e, k]
            for a in range(3):
                p0 = x[i, a]
                if dx is None:
                    lo[e, a] = min(lo[e, a], p0)
                    hi[e, a] = max(hi[e, a], p0)
                else:
                    p1 = p0 + dx[i, a]
                    lo[e, a] = min(lo[e, a], p0, p1)
                    hi[e, a] = max(hi[e, a], p0, p1)
        if pad != 0.0:
            for a in range(3):
                lo[e, a] -= pad
                hi[e, a] += pad
    return lo, hi


@njit(cache=True, inline='always')
def cell_index(value, origin, inv_h, dim):
    """The grid cell [0, dim) of a coordinate [m] (clamped): monotone in ``value``, so
    intervals that overlap get index ranges that overlap."""
    c = int((value - origin) * inv_h)
    return min(max(c, 0), dim - 1)


class Grid(NamedTuple):
    """A uniform grid: its low corner ``o0``, ``o1``, ``o2`` [m], the inverse of its cell
    size ``inv_h`` [1/m] and its cell counts ``d0``, ``d1``, ``d2`` along x, y, z."""
    o0: float
    o1: float
    o2: float
    inv_h: float
    d0: int
    d1: int
    d2: int


@njit(cache=True)
def _bin_boxes(lo, hi, grid, start, items, fill):
    """Count every box into the cells of ``grid`` it touches (``start``, while ``fill`` is
    empty) or place its index there (``items`` at ``fill``)."""
    o0, o1, o2, inv_h, d0, d1, d2 = grid
    for q in range(lo.shape[0]):
        x0 = cell_index(lo[q, 0], o0, inv_h, d0)
        x1 = cell_index(hi[q, 0], o0, inv_h, d0)
        y0 = cell_index(lo[q, 1], o1, inv_h, d1)
        y1 = cell_index(hi[q, 1], o1, inv_h, d1)
        z0 = cell_index(lo[q, 2], o2, inv_h, d2)
        z1 = cell_index(hi[q, 2], o2, inv_h, d2)
        for cx in range(x0, x1 + 1):
            for cy in range(y0, y1 + 1):
                for cz in range(z0, z1 + 1):
                    c = (cx * d1 + cy) * d2 + cz
                    if fill.shape[0] == 0:
                        start[c + 1] += 1
                    else:
                        items[fill[c]] = q
                        fill[c] += 1


@njit(cache=True)
def _mean_extent(lo, hi):
    # The mean of the boxes' largest side [m].
    total = 0.0
    for q in range(lo.shape[0]):
        total += max(hi[q, 0] - lo[q, 0], hi[q, 1] - lo[q, 1], hi[q, 2] - lo[q, 2])
    return total / lo.shape[0]


@njit(cache=True)
def _grown(out):
    # Twice the rows, the old ones kept.
    bigger = np.empty((2 * out.shape[0], 2), np.int64)
    bigger[:out.shape[0]] = out
    return bigger


@njit(cache=True)
def overlapping_boxes(lo_a, hi_a, lo_b, hi_b):
    """Every pair (p, q) of a box p of (lo_a, hi_a) and a box q of (lo_b, hi_b) that
    overlap or touch, once each, int64 [k, 2] by p, then q (see the module docstring).

    Cells twice the larger set's mean box extent: a long box spans several cells, most
    span one or two (a few point boxes against many triangles keep the triangles' scale);
    measured on the flower's contact candidates and the fast preset's node-face and
    crossing pairs against cells 0.5x, 1x and 4x as wide. They grow until the grid has at
    most 8 per box, so a far-flung box cannot make it huge. Scalars, not small arrays,
    hold the grid and the first set's box: measured 7x faster on the flower's edge-edge
    candidates (15 against 107 ms), the same pairs."""
    na, nb = lo_a.shape[0], lo_b.shape[0]
    out = np.empty((4 * (na + nb) + 64, 2), np.int64)
    if na == 0 or nb == 0:
        return out[:0]
    o0 = min(lo_a[:, 0].min(), lo_b[:, 0].min())
    o1 = min(lo_a[:, 1].min(), lo_b[:, 1].min())
    o2 = min(lo_a[:, 2].min(), lo_b[:, 2].min())
    t0 = max(hi_a[:, 0].max(), hi_b[:, 0].max())
    t1 = max(hi_a[:, 1].max(), hi_b[:, 1].max())
    t2 = max(hi_a[:, 2].max(), hi_b[:, 2].max())
    h = max(2.0 * max(_mean_extent(lo_a, hi_a), _mean_extent(lo_b, hi_b)), 1e-12)
    while True:
        d0 = int((t0 - o0) / h) + 1
        d1 = int((t1 - o1) / h) + 1
        d2 = int((t2 - o2) / h) + 1
        if d0 * d1 * d2 <= 8 * (na + nb) + 64:
            break
        h *= 2.0
    inv_h = 1.0 / h
    grid = Grid(o0, o1, o2, inv_h, d0, d1, d2)
    cells = d0 * d1 * d2
    start = np.zeros(cells + 1, np.int64)
    none = np.zeros(0, np.int64)
    _bin_boxes(lo_b, hi_b, grid, start, none, none)
    for c in range(cells):
        start[c + 1] += start[c]
    items = np.empty(start[cells], np.int64)
    _bin_boxes(lo_b, hi_b, grid, start, items, start[:-1].copy())
    # Each cell's boxes copied out in cell order, so the hot loop reads memory in sequence
    # rather than gathering rows of lo_b and hi_b.
    packed = np.empty((items.shape[0], 6))
    for k in range(items.shape[0]):
        q = items[k]
        for m in range(3):
            packed[k, m] = lo_b[q, m]
            packed[k, 3 + m] = hi_b[q, m]
    count = 0
    for p in range(na):
        la0, la1, la2 = lo_a[p, 0], lo_a[p, 1], lo_a[p, 2]
        ha0, ha1, ha2 = hi_a[p, 0], hi_a[p, 1], hi_a[p, 2]
        x0 = cell_index(la0, o0, inv_h, d0)
        x1 = cell_index(ha0, o0, inv_h, d0)
        y0 = cell_index(la1, o1, inv_h, d1)
        y1 = cell_index(ha1, o1, inv_h, d1)
        z0 = cell_index(la2, o2, inv_h, d2)
        z1 = cell_index(ha2, o2, inv_h, d2)
        # A box in one cell (a point, most short edges) finds each pair once, there, and
        # in q order (a cell holds its boxes by q): no ownership test, no sort.
        single = x0 == x1 and y0 == y1 and z0 == z1
        first = count
        for cx in range(x0, x1 + 1):
            for cy in range(y0, y1 + 1):
                for cz in range(z0, z1 + 1):
                    c = (cx * d1 + cy) * d2 + cz
                    for k in range(start[c], start[c + 1]):
                        lb0, lb1, lb2 = packed[k, 0], packed[k, 1], packed[k, 2]
                        # One branch, not six: most boxes in a cell miss a's on some axis.
                        if not ((la0 <= packed[k, 3]) & (lb0 <= ha0) & (la1 <= packed[k, 4])
                                & (lb1 <= ha1) & (la2 <= packed[k, 5]) & (lb2 <= ha2)):
                            continue
                        if not single and (
                                cell_index(max(la0, lb0), o0, inv_h, d0) != cx
                                or cell_index(max(la1, lb1), o1, inv_h, d1) != cy
                                or cell_index(max(la2, lb2), o2, inv_h, d2) != cz):
                            continue
                        if count == out.shape[0]:
                            out = _grown(out)
                        out[count, 0] = p
                        out[count, 1] = items[k]
                        count += 1
        if single:
            continue
        # p's pairs by q (insertion sort: a few dozen at most): the order is then a
        # function of the boxes alone.
        for k in range(first + 1, count):
            q = out[k, 1]
            m = k - 1
            while m >= first and out[m, 1] > q:
                out[m + 1, 1] = out[m, 1]
                m -= 1
            out[m + 1, 1] = q
    return out[:count]

