"""Independent audit of a petal state: surface self-intersections, inverted cells, curl.

This is the oracle the tests and benchmarks judge the solver by, so it shares no code with
the solver (nothing from collision.py, contact.py or relaxation.py) and makes no
topology exclusions of its own beyond what geometry forces:

- :func:`self_intersections` counts every (surface edge, surface triangle) pair that share
  no node and where the edge passes through the triangle, over the whole mesh. The
  segment-triangle test uses only the signs of 3x3 determinants (:func:`orient3d`), which
  are exact: a floating-point filter with Shewchuk's error bound, and exact expansion
  arithmetic when the filter cannot decide.
- :func:`inverted_cells` and :func:`negative_volume_cells` split each hexahedral cell
  into six tetrahedra (:data:`CELL_TETS`) and compare their orientation to a reference
  state (the bloom).
- :func:`pillar_curls_deg` measures a rib's roll as a sum of small rotations between
  consecutive cross-sections, so it cannot jump by 360 deg the way an unwrapped tip angle
  can.
- :func:`weld_points` turns a published TRIANGLE_LIST back into an indexed mesh, so the
  Marker itself can be audited.

Positions ``x`` are [node_count, 3] float64 in metres throughout.
"""
import numpy as np
from numba import njit

from .topology import PILLAR, PILLAR_CORNERS

# ----- exact orientation --------------------------------------------------------------
# Shewchuk, "Adaptive precision floating-point arithmetic and fast robust geometric
# predicates" (1997): unit roundoff, Dekker's splitter and the static error bound of the
# floating-point orient3d (errboundA). Below the bound the sign is decided exactly.
_EPS = 2.0 ** -53
_SPLITTER = 2.0 ** 27 + 1.0
_O3D_BOUND = (7.0 + 56.0 * _EPS) * _EPS
# 24 monomials of three coordinates, 4 exact components each (see _orient3d_exact).
_EXPANSION_CAPACITY = 100
_UNSURE = 2  # the filter's answer when only the exact sign can tell


@njit(cache=True)
def _two_sum(a, b):
    # Knuth: s + e == a + b exactly (round-to-nearest, no overflow).
    s = a + b
    bv = s - a
    av = s - bv
    return s, (a - av) + (b - bv)


@njit(cache=True)
def _split(a):
    # Dekker: a == hi + lo with each half fitting in 26 bits, so their products are exact.
    c = _SPLITTER * a
    big = c - a
    hi = c - big
    return hi, a - hi


@njit(cache=True)
def _two_product(a, b):
    # Dekker: p + e == a * b exactly (no overflow, no underflow of e).
    p = a * b
    ahi, alo = _split(a)
    bhi, blo = _split(b)
    err = p - ahi * bhi
    err -= alo * bhi
    err -= ahi * blo
    return p, alo * blo - err


@njit(cache=True)
def _grow(e, n, b):
    # Shewchuk's Grow-Expansion with zero elimination: e[:n] (non-overlapping, increasing
    # magnitude) plus the double b, in place; returns the new length.
    q = b
    m = 0
    for i in range(n):
        q, h = _two_sum(q, e[i])
        if h != 0.0:
            e[m] = h
            m += 1
    if q != 0.0:
        e[m] = q
        m += 1
    return m


# det3 of rows (r0, r1, r2) = sum over the six permutations of sign * r0[i] r1[j] r2[k].
_PERMS = np.array([[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]])
_PERM_SIGNS = np.array([1.0, -1.0, -1.0, 1.0, 1.0, -1.0])


@njit(cache=True)
def _grow_det3(e, n, sign, m, r0, r1, r2):
    # sign * det[m[r0]; m[r1]; m[r2]] grown exactly into e[:n]: each monomial p q r is
    # four exact doubles (p q = h + l, h r = h1 + l1, l r = h2 + l2). A loop rather than
    # unrolled code keeps the compile short; this runs only below the filter.
    for k in range(6):
        s = sign * _PERM_SIGNS[k]
        p = m[r0, _PERMS[k, 0]]
        q = m[r1, _PERMS[k, 1]]
        r = m[r2, _PERMS[k, 2]]
        if p == 0.0 or q == 0.0 or r == 0.0:
            continue
        h, l = _two_product(p, q)
        h1, l1 = _two_product(h, r)
        h2, l2 = _two_product(l, r)
        n = _grow(e, n, s * h1)
        n = _grow(e, n, s * l1)
        n = _grow(e, n, s * h2)
        n = _grow(e, n, s * l2)
    return n


@njit(cache=True)
def _two_diff_tail(a, b):
    # The rounding error of a - b (0 when the difference is exact, as for nearby points).
    x = a - b
    bv = a - x
    av = x + bv
    return (a - av) + (bv - b)


@njit(cache=True)
def _orient3d_exact(a, b, c, d):
    # Exact sign of det[b - a; c - a; d - a] = -det[a - d; b - d; c - d].
    for k in range(3):
        # All four on one coordinate plane (a cap at z = 0): a zero column, det 0.
        if a[k] == d[k] and b[k] == d[k] and c[k] == d[k]:
            return 0
    m = np.empty((4, 3))
    exact = True
    for k in range(3):
        m[0, k] = a[k]
        m[1, k] = b[k]
        m[2, k] = c[k]
        m[3, k] = d[k]
        for r in range(3):
            if _two_diff_tail(m[r, k], d[k]) != 0.0:
                exact = False
    e = np.empty(_EXPANSION_CAPACITY)
    if exact:
        # Common case below the filter (nearby points, Sterbenz): the differences are
        # exact, so the determinant of differences is evaluated exactly, six monomials.
        for r in range(3):
            for k in range(3):
                m[r, k] -= m[3, k]
        n = _grow_det3(e, 0, -1.0, m, 0, 1, 2)
    else:
        # det3(b, c, d) - det3(a, c, d) + det3(a, b, d) - det3(a, b, c) (cofactors of the
        # 4x4 determinant with a column of ones): in the original coordinates nothing is
        # rounded; 24 monomials.
        n = _grow_det3(e, 0, 1.0, m, 1, 2, 3)
        n = _grow_det3(e, n, -1.0, m, 0, 2, 3)
        n = _grow_det3(e, n, 1.0, m, 0, 1, 3)
        n = _grow_det3(e, n, -1.0, m, 0, 1, 2)
    # The sum is a non-overlapping expansion: its largest component carries the sign.
    if n == 0:
        return 0
    return 1 if e[n - 1] > 0.0 else -1


@njit(cache=True)
def _o3d_filter(a, b, c, d):
    # Sign of det[b - a; c - a; d - a] when the floating-point value is farther from 0
    # than its error bound, else _UNSURE. Coordinate tuples: no array views, so no
    # reference counting in the inner loops.
    adx = a[0] - d[0]
    ady = a[1] - d[1]
    adz = a[2] - d[2]
    bdx = b[0] - d[0]
    bdy = b[1] - d[1]
    bdz = b[2] - d[2]
    cdx = c[0] - d[0]
    cdy = c[1] - d[1]
    cdz = c[2] - d[2]
    bdxcdy = bdx * cdy
    cdxbdy = cdx * bdy
    cdxady = cdx * ady
    adxcdy = adx * cdy
    adxbdy = adx * bdy
    bdxady = bdx * ady
    # Shewchuk's orient3d: det[a - d; b - d; c - d], the negative of ours.
    det = adz * (bdxcdy - cdxbdy) + bdz * (cdxady - adxcdy) + cdz * (adxbdy - bdxady)
    permanent = ((abs(bdxcdy) + abs(cdxbdy)) * abs(adz) + (abs(cdxady) + abs(adxcdy)) * abs(bdz)
                 + (abs(adxbdy) + abs(bdxady)) * abs(cdz))
    bound = _O3D_BOUND * permanent
    if det > bound:
        return -1
    if -det > bound:
        return 1
    return _UNSURE


@njit(cache=True)
def _o3d(a, b, c, d):
    # Exact sign of det[b - a; c - a; d - a] on coordinate tuples.
    s = _o3d_filter(a, b, c, d)
    if s != _UNSURE:
        return s
    return _orient3d_exact(a, b, c, d)


@njit(cache=True)
def orient3d(a, b, c, d):
    """Exact sign of det[b - a; c - a; d - a] (six times the signed volume of the
    tetrahedron a, b, c, d): +1 when d lies on the side of the plane a, b, c that
    (b - a) x (c - a) points to, -1 on the other side, 0 exactly on the plane.

    ``a``..``d`` are 3-vectors [m]. The floating-point determinant decides when it is
    farther from zero than its rounding-error bound; otherwise the determinant is
    evaluated exactly. Exact for any coordinates whose triple products neither overflow
    nor underflow (|coordinate| within about 1e-90 .. 1e90).
    """
    return _o3d((a[0], a[1], a[2]), (b[0], b[1], b[2]), (c[0], c[1], c[2]),
                (d[0], d[1], d[2]))


@njit(cache=True, inline='always')
def _row(x, i):
    return (x[i, 0], x[i, 1], x[i, 2])


@njit(cache=True)
def _segment_crosses_triangle(p, q, a, b, c):
    # Segment p-q against triangle a, b, c (coordinate tuples): strictly opposite sides of
    # the plane, and the line strictly inside all three edges. A zero anywhere (an
    # endpoint on the plane, the line through an edge or a corner, a degenerate triangle
    # or segment) is a touch, not a crossing. Filtered signs first: most pairs are
    # rejected by a certain sign, and the exact evaluation is paid only by a pair that
    # still could cross.
    sp = _o3d_filter(a, b, c, p)
    sq = _o3d_filter(a, b, c, q)
    if sp != _UNSURE and sp == sq:
        return False
    s1 = _o3d_filter(p, q, a, b)
    s2 = _o3d_filter(p, q, b, c)
    if s1 != _UNSURE and s2 != _UNSURE and s1 != s2:
        return False
    s3 = _o3d_filter(p, q, c, a)
    if s3 != _UNSURE and ((s1 != _UNSURE and s1 != s3) or (s2 != _UNSURE and s2 != s3)):
        return False
    if sp == _UNSURE:
        sp = _orient3d_exact(a, b, c, p)
    if sp == 0:
        return False
    if sq == _UNSURE:
        sq = _orient3d_exact(a, b, c, q)
    if sq == 0 or sq == sp:
        return False
    if s1 == _UNSURE:
        s1 = _orient3d_exact(p, q, a, b)
    if s1 == 0:
        return False
    if s2 == _UNSURE:
        s2 = _orient3d_exact(p, q, b, c)
    if s2 != s1:
        return False
    if s3 == _UNSURE:
        s3 = _orient3d_exact(p, q, c, a)
    return s3 == s1


# ----- surface self-intersections -------------------------------------------------------
@njit(cache=True)
def _unique_edges(tris):
    # Sorted unique (min, max) node pairs of the triangle sides, via one int64 key each.
    n = tris.shape[0]
    base = 1
    for f in range(n):
        for k in range(3):
            base = max(base, tris[f, k] + 1)
    key = np.empty(3 * n, dtype=np.int64)
    for f in range(n):
        for k in range(3):
            i = tris[f, k]
            j = tris[f, (k + 1) % 3]
            key[3 * f + k] = min(i, j) * base + max(i, j)
    key.sort()
    out = np.empty((3 * n, 2), dtype=np.int32)
    m = 0
    for k in range(3 * n):
        if k == 0 or key[k] != key[k - 1]:
            out[m, 0] = key[k] // base
            out[m, 1] = key[k] % base
            m += 1
    return out[:m].copy()


def surface_edges(triangles):
    """Unique undirected edges of a triangle list.

    ``triangles`` int [triangle_count, 3]. Returns int32 [edge_count, 2], each row sorted
    (smaller node first), rows in lexicographic order.
    """
    return _unique_edges(np.ascontiguousarray(triangles, dtype=np.int64).reshape(-1, 3))


def _triangle_edge_index(triangles, edges):
    """[triangle_count, 3] index into ``edges`` of each triangle side, -1 if absent."""
    tris = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    base = int(max(tris.max(initial=-1), edges.max(initial=-1))) + 1
    ekey = np.minimum(edges[:, 0], edges[:, 1]) * base + np.maximum(edges[:, 0], edges[:, 1])
    order = np.argsort(ekey, kind='stable')
    sorted_key = ekey[order]
    side = np.stack([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]], axis=1)  # [T, 3, 2]
    tkey = side.min(axis=2) * base + side.max(axis=2)
    pos = np.searchsorted(sorted_key, tkey)
    pos = np.minimum(pos, max(sorted_key.shape[0] - 1, 0))
    if sorted_key.shape[0] == 0:
        return np.full(tkey.shape, -1, dtype=np.int64)
    found = sorted_key[pos] == tkey
    return np.where(found, order[pos], -1)


@njit(cache=True)
def _boxes(x, items, width):
    # Axis-aligned boxes [count, 6] (lo xyz, hi xyz) of node tuples of ``width`` nodes.
    n = items.shape[0]
    box = np.empty((n, 6))
    for f in range(n):
        for d in range(3):
            lo = x[items[f, 0], d]
            hi = lo
            for k in range(1, width):
                v = x[items[f, k], d]
                lo = min(lo, v)
                hi = max(hi, v)
            box[f, d] = lo
            box[f, 3 + d] = hi
    return box


@njit(cache=True)
def _record(e, f, edge_hit, tri_hit, pairs, count):
    # A crossing: flags, and the pair itself while there is room.
    edge_hit[e] = 1
    tri_hit[f] = 1
    if count < pairs.shape[0]:
        pairs[count, 0] = e
        pairs[count, 1] = f
    return count + 1


@njit(cache=True, inline='always')
def _cell_of(v, origin, inv_h, dim):
    # Grid index of coordinate v: fl((v - origin) * inv_h) is monotone in v, so two
    # intervals that overlap get index ranges that overlap.
    k = int((v - origin) * inv_h)
    if k < 0:
        return 0
    if k >= dim:
        return dim - 1
    return k


@njit(cache=True)
def _grid_crossings(x, edges, triangles, edge_hit, tri_hit, pairs):
    """Uniform-grid broad phase over edge and triangle boxes, exact narrow phase.

    Every triangle is binned in all grid cells its axis-aligned box touches; an edge is
    tested against the triangles binned in the cells its own box touches, once each, and
    only where the two boxes overlap or touch. Two boxes that overlap share a grid cell
    (the cell index is a monotone function of the coordinate), so only pairs with disjoint
    boxes are skipped. Returns the crossing count.
    """
    ne = edges.shape[0]
    nt = triangles.shape[0]
    if ne == 0 or nt == 0:
        return 0
    ebox = _boxes(x, edges, 2)
    tbox = _boxes(x, triangles, 3)
    lo = np.empty(3)
    hi = np.empty(3)
    size = 0.0
    for d in range(3):
        lo[d] = min(tbox[:, d].min(), ebox[:, d].min())
        hi[d] = max(tbox[:, 3 + d].max(), ebox[:, 3 + d].max())
    for f in range(nt):
        size += max(tbox[f, 3] - tbox[f, 0], max(tbox[f, 4] - tbox[f, 1], tbox[f, 5] - tbox[f, 2]))
    # Cells half a triangle across (measured fastest on the flower: fewer triangles per
    # cell, each binned in a few more cells). At most 128 cells per axis, so a huge
    # outlier cannot make the grid huge.
    h = 0.5 * size / nt
    dim = np.ones(3, dtype=np.int64)
    inv_h = np.zeros(3)
    for d in range(3):
        extent = hi[d] - lo[d]
        if h > 0.0 and extent > 0.0:
            dim[d] = min(128, max(1, int(extent / h) + 1))
            inv_h[d] = dim[d] / extent
    nx, ny, nz = dim[0], dim[1], dim[2]
    start = np.zeros(nx * ny * nz + 1, dtype=np.int64)
    trange = np.empty((nt, 6), dtype=np.int64)
    for f in range(nt):
        for d in range(3):
            trange[f, d] = _cell_of(tbox[f, d], lo[d], inv_h[d], dim[d])
            trange[f, 3 + d] = _cell_of(tbox[f, 3 + d], lo[d], inv_h[d], dim[d])
        for i in range(trange[f, 0], trange[f, 3] + 1):
            for j in range(trange[f, 1], trange[f, 4] + 1):
                for k in range(trange[f, 2], trange[f, 5] + 1):
                    start[(i * ny + j) * nz + k + 1] += 1
    for cell in range(nx * ny * nz):
        start[cell + 1] += start[cell]
    fill = start[:-1].copy()
    binned = np.empty(start[-1], dtype=np.int64)
    for f in range(nt):
        for i in range(trange[f, 0], trange[f, 3] + 1):
            for j in range(trange[f, 1], trange[f, 4] + 1):
                for k in range(trange[f, 2], trange[f, 5] + 1):
                    cell = (i * ny + j) * nz + k
                    binned[fill[cell]] = f
                    fill[cell] += 1
    seen = np.full(nt, -1, dtype=np.int64)  # the last edge each triangle was tested with
    count = 0
    for e in range(ne):
        p = edges[e, 0]
        q = edges[e, 1]
        pp = _row(x, p)
        qq = _row(x, q)
        # The edge's box in locals: the stores to seen[] below would otherwise force
        # reloads (no aliasing information between the arrays).
        ex0 = ebox[e, 0]
        ey0 = ebox[e, 1]
        ez0 = ebox[e, 2]
        ex1 = ebox[e, 3]
        ey1 = ebox[e, 4]
        ez1 = ebox[e, 5]
        i0 = _cell_of(ebox[e, 0], lo[0], inv_h[0], nx)
        i1 = _cell_of(ebox[e, 3], lo[0], inv_h[0], nx)
        j0 = _cell_of(ebox[e, 1], lo[1], inv_h[1], ny)
        j1 = _cell_of(ebox[e, 4], lo[1], inv_h[1], ny)
        k0 = _cell_of(ebox[e, 2], lo[2], inv_h[2], nz)
        k1 = _cell_of(ebox[e, 5], lo[2], inv_h[2], nz)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                for k in range(k0, k1 + 1):
                    cell = (i * ny + j) * nz + k
                    for m in range(start[cell], start[cell + 1]):
                        f = binned[m]
                        if seen[f] == e:
                            continue
                        seen[f] = e
                        # One branch for the six comparisons (& does not short-circuit).
                        if ((ex0 > tbox[f, 3]) | (tbox[f, 0] > ex1) | (ey0 > tbox[f, 4])
                                | (tbox[f, 1] > ey1) | (ez0 > tbox[f, 5]) | (tbox[f, 2] > ez1)):
                            continue
                        a = triangles[f, 0]
                        b = triangles[f, 1]
                        c = triangles[f, 2]
                        if p == a or p == b or p == c or q == a or q == b or q == c:
                            continue  # sharing a node: never a crossing
                        if _segment_crosses_triangle(pp, qq, _row(x, a), _row(x, b),
                                                     _row(x, c)):
                            count = _record(e, f, edge_hit, tri_hit, pairs, count)
    return count


@njit(cache=True)
def _brute_crossings(x, edges, triangles, edge_hit, tri_hit, pairs):
    # Every (edge, triangle) pair, no broad phase: the reference for the grid.
    count = 0
    for e in range(edges.shape[0]):
        p = edges[e, 0]
        q = edges[e, 1]
        for f in range(triangles.shape[0]):
            a = triangles[f, 0]
            b = triangles[f, 1]
            c = triangles[f, 2]
            if p == a or p == b or p == c or q == a or q == b or q == c:
                continue
            if _segment_crosses_triangle(_row(x, p), _row(x, q), _row(x, a), _row(x, b),
                                         _row(x, c)):
                count = _record(e, f, edge_hit, tri_hit, pairs, count)
    return count


def _run_crossings(kernel, x, triangles, edges, max_pairs):
    x = np.ascontiguousarray(x, dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(x)):
        raise ValueError('positions must be finite to be audited')
    tris = np.ascontiguousarray(triangles, dtype=np.int64).reshape(-1, 3)
    if edges is None:
        edges = surface_edges(tris)
    edges = np.ascontiguousarray(edges, dtype=np.int64).reshape(-1, 2)
    edge_hit = np.zeros(edges.shape[0], dtype=np.int8)
    tri_hit = np.zeros(tris.shape[0], dtype=np.int8)
    pairs = np.empty((max_pairs, 2), dtype=np.int64)
    count = kernel(x, edges, tris, edge_hit, tri_hit, pairs)
    if count > max_pairs:  # more crossings than room: the rare case pays a second pass
        edge_hit[:] = 0
        tri_hit[:] = 0
        pairs = np.empty((count, 2), dtype=np.int64)
        kernel(x, edges, tris, edge_hit, tri_hit, pairs)
    involved = tri_hit.astype(bool)
    if edge_hit.any():
        side = _triangle_edge_index(tris, edges)
        owns = np.zeros(side.shape, dtype=bool)
        valid = side >= 0
        owns[valid] = edge_hit[side[valid]].astype(bool)
        involved |= owns.any(axis=1)
    return int(count), int(involved.sum()), pairs[:count].copy()


def self_intersections(x, triangles, edges=None):
    """Count the surface's self-intersections.

    ``x`` [node_count, 3] m; ``triangles`` int [triangle_count, 3]; ``edges`` int
    [edge_count, 2] (default :func:`surface_edges` of ``triangles``).

    Returns ``(pair_count, triangles_involved)``: the number of (edge, triangle) pairs that
    share no node and where the edge segment passes through the triangle, over every such
    pair of the mesh; and the number of distinct triangles in such a pair, as the pierced
    triangle or as a triangle owning the crossing edge. Two triangles that pass through
    each other generically give two pairs (the two ends of their intersection segment).

    The test is exact (signs of :func:`orient3d`): the endpoints strictly on opposite sides
    of the triangle's plane and the segment's line strictly inside the triangle's three
    edges. Degenerate contact counts as no crossing: an endpoint exactly on the plane, the
    segment exactly through an edge or a corner of the triangle, coplanar overlap, a
    zero-area triangle. Any displacement that makes such a contact a transversal crossing
    makes it counted. Skipping the pairs that share a node loses nothing geometric (such
    an edge meets the triangle at the shared node, a touch) and keeps neighbours out of
    the exact arithmetic. The broad phase (a uniform grid of axis-aligned boxes) skips only
    pairs whose boxes are disjoint, so the result equals the all-pairs test's.

    Raises ValueError on non-finite positions.
    """
    count, involved, _ = _run_crossings(_grid_crossings, x, triangles, edges, 256)
    return count, involved


def self_intersection_pairs(x, triangles, edges=None):
    """The crossing (edge index, triangle index) pairs of :func:`self_intersections`,
    int64 [pair_count, 2] in no particular order; edge indices refer to ``edges`` (default
    :func:`surface_edges` of ``triangles``). For finding where a mesh goes wrong."""
    return _run_crossings(_grid_crossings, x, triangles, edges, 256)[2]


def _self_intersections_brute(x, triangles, edges=None):
    """:func:`self_intersections` by testing all pairs; returns
    ``(pair_count, triangles_involved, pairs)``. Quadratic: for tests only."""
    return _run_crossings(_brute_crossings, x, triangles, edges, 256)


# ----- cell inversion --------------------------------------------------------------------
# Six tetrahedra of a hexahedral cell with corner (a, b, l) at a*4 + b*2 + l (a lower /
# upper cross-section, b column, l layer): the Kuhn split, one tetrahedron per monotone
# path 0 -> 7 along the cube's edges (the comment names the order of the steps), so every
# tetrahedron holds the main diagonal 0-7. Vertex order is chosen so that all six have the
# same orientation: positive volume when the l, b, a directions form a right-handed frame,
# as in every cell of the flower (layer radially out, column counter-clockwise, section
# up). The same split as penetration.py's, reordered.
CELL_TETS = np.array([[0, 1, 3, 7],    # l, b, a
                      [0, 5, 1, 7],    # l, a, b (reordered)
                      [0, 3, 2, 7],    # b, l, a (reordered)
                      [0, 2, 6, 7],    # b, a, l
                      [0, 4, 5, 7],    # a, l, b
                      [0, 6, 4, 7]],   # a, b, l (reordered)
                     dtype=np.int64)


@njit(cache=True)
def _tet_volumes(x, cells, tets):
    n = cells.shape[0]
    vol = np.empty((n, tets.shape[0]))
    for c in range(n):
        for t in range(tets.shape[0]):
            a = x[cells[c, tets[t, 0]]]
            b = x[cells[c, tets[t, 1]]]
            p = x[cells[c, tets[t, 2]]]
            d = x[cells[c, tets[t, 3]]]
            ux, uy, uz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
            vx, vy, vz = p[0] - a[0], p[1] - a[1], p[2] - a[2]
            wx, wy, wz = d[0] - a[0], d[1] - a[1], d[2] - a[2]
            vol[c, t] = (ux * (vy * wz - vz * wy) - uy * (vx * wz - vz * wx)
                         + uz * (vx * wy - vy * wx)) / 6.0
    return vol


@njit(cache=True)
def _tet_orientations(x, cells, tets):
    n = cells.shape[0]
    sign = np.empty((n, tets.shape[0]), dtype=np.int8)
    for c in range(n):
        for t in range(tets.shape[0]):
            sign[c, t] = _o3d(_row(x, cells[c, tets[t, 0]]), _row(x, cells[c, tets[t, 1]]),
                              _row(x, cells[c, tets[t, 2]]), _row(x, cells[c, tets[t, 3]]))
    return sign


def _cells_array(cells):
    return np.ascontiguousarray(cells, dtype=np.int64).reshape(-1, 8)


def cell_tet_volumes(x, cells):
    """Signed volumes [m^3] of the :data:`CELL_TETS` tetrahedra of every cell.

    ``x`` [node_count, 3] m; ``cells`` int [cell_count, 8]. Returns float64
    [cell_count, 6] (floating point; the signs used by the counts below are exact).
    """
    return _tet_volumes(np.ascontiguousarray(x, dtype=np.float64), _cells_array(cells),
                        CELL_TETS)


def cell_tet_signs(reference_x, cells):
    """Exact orientation (+1, -1, or 0 if degenerate) of every :data:`CELL_TETS`
    tetrahedron at a reference state, int8 [cell_count, 6].

    The reference (the bloom) defines what "not inverted" means, since a part's corner
    ordering may make all its tetrahedra negative (a mirrored part). A tetrahedron already
    flat at the reference gets 0 and makes its cell count as inverted in every state.
    """
    return _tet_orientations(np.ascontiguousarray(reference_x, dtype=np.float64),
                             _cells_array(cells), CELL_TETS)


def inverted_cells(x, cells, signs):
    """Number of cells with at least one tetrahedron flat or turned inside out relative to
    ``signs`` (:func:`cell_tet_signs` of the reference): exact orientation times reference
    sign <= 0. A corner pushed through the cell's opposite face inverts the tetrahedra
    that hold it."""
    now = _tet_orientations(np.ascontiguousarray(x, dtype=np.float64), _cells_array(cells),
                            CELL_TETS)
    bad = (now.astype(np.int16) * np.asarray(signs, dtype=np.int16)) <= 0
    return int(np.count_nonzero(bad.any(axis=1)))


def negative_volume_cells(x, cells, signs):
    """Number of cells whose total signed volume, sum over the six tetrahedra of volume
    times reference sign [m^3], is <= 0: the whole cell turned inside out, a coarser
    measure than :func:`inverted_cells` (a single pushed-in corner usually leaves it
    positive)."""
    vol = cell_tet_volumes(x, cells)
    total = (vol * np.asarray(signs, dtype=np.float64)).sum(axis=1)
    return int(np.count_nonzero(total <= 0.0))


# ----- curl -------------------------------------------------------------------------------
def _pillar_corner_nodes(topology, pillar_count):
    """[pillar_count, 4, D+1] node indices of the pillar corners (PILLAR_CORNERS order),
    checked against the topology's own node tables."""
    D = topology.sections
    n_pillar = 4 * (D + 1)
    if pillar_count < 1 or pillar_count * n_pillar > topology.node_count:
        raise ValueError(f'pillar_count {pillar_count} does not fit {topology.node_count} nodes')
    idx = (np.arange(pillar_count)[:, None, None] * n_pillar
           + np.arange(4)[None, :, None] * (D + 1) + np.arange(D + 1)[None, None, :])
    layers = np.array([layer for _, layer in PILLAR_CORNERS])
    ok = (np.all(topology.node_part[idx] == PILLAR)
          and np.all(topology.node_part_index[idx] == np.arange(pillar_count)[:, None, None])
          and np.all(topology.node_section[idx] == np.arange(D + 1)[None, None, :])
          and np.all(topology.node_layer[idx] == layers[None, :, None]))
    cols = topology.node_column[idx]
    ok = ok and np.all(cols == cols[:, :, :1])
    ok = ok and all(len(set(cols[p, :, 0].tolist())) == 4 for p in range(pillar_count))
    if not ok:
        raise ValueError('the topology does not start with pillars laid out as '
                         'p*4*(D+1) + corner*(D+1) + section (PILLAR_CORNERS order)')
    return idx


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _pillar_total_rotation(x, idx):
    """[pillar_count] total rotation [rad] of the thickness axis about the width axis,
    summed over consecutive cross-sections from base to tip."""
    columns = np.array([c for c, _ in PILLAR_CORNERS])
    layers = np.array([l for _, l in PILLAR_CORNERS])
    p = x[idx]                                          # [P, 4, D+1, 3]
    right = p[:, columns == 1].mean(axis=1)             # [P, D+1, 3]
    left = p[:, columns == 0].mean(axis=1)
    inner = p[:, layers == 0].mean(axis=1)
    outer = p[:, layers == 1].mean(axis=1)
    w = _unit(right - left)
    t = inner - outer
    t = t - np.sum(t * w, axis=-1, keepdims=True) * w
    axis = _unit(w[:, :-1] + w[:, 1:])                  # [P, D, 3]
    t0 = t[:, :-1]
    t1 = t[:, 1:]
    t0 = t0 - np.sum(t0 * axis, axis=-1, keepdims=True) * axis
    t1 = t1 - np.sum(t1 * axis, axis=-1, keepdims=True) * axis
    sin = np.sum(np.cross(t0, t1) * axis, axis=-1)
    cos = np.sum(t0 * t1, axis=-1)
    return np.arctan2(sin, cos).sum(axis=1)


def pillar_curls_deg(x, reference_x, topology, pillar_count):
    """How far each pillar has rolled since ``reference_x`` [deg], positive when the rib
    tip rolls toward the flower axis (+z through the origin; pillars stand out and up from
    it), negative when it opens away from it. float64 [pillar_count].

    The first ``pillar_count`` parts of ``topology`` must be pillars, node
    ``p*4*(D+1) + corner*(D+1) + s`` (corners in PILLAR_CORNERS order, section s = 0..D);
    this is checked against the node tables. At every cross-section s a frame is built:
    width axis w_s = mean(right corners) - mean(left corners) (pointing counter-clockwise
    around the flower axis), thickness axis t_s = mean(inner) - mean(outer) made
    orthogonal to w_s. Between consecutive cross-sections, with w_hat the normalised mean
    of their unit width axes and both thickness axes projected on the plane normal to
    w_hat, the signed rotation is atan2((t_s x t_{s+1}) . w_hat, t_s . t_{s+1}); a rib's
    total rotation is the sum over s, and the curl is the change of that total against
    the reference. Rotation about +w_hat bends the rib outward, so the curl is its negative.

    Why it cannot jump: each increment lies in (-180, 180] deg and is small (about the
    rib's total bend / D) while cells stay intact; it would pass 180 deg only if two
    consecutive cross-sections turned face to face, which inverts the cell between them.
    So a rib rolled past 180 or 360 deg keeps counting continuously, where an unwrapped
    tip-segment angle can jump by 360 deg when a middle segment passes the vertical.

    This follows the cross-sections, not the centre line: where the cells shear (the
    inner layer shortened more than the outer), the two turn by different angles (on the
    wilting pillar they differ by some ten per cent).
    """
    idx = _pillar_corner_nodes(topology, int(pillar_count))
    now = _pillar_total_rotation(np.asarray(x, dtype=np.float64), idx)
    ref = _pillar_total_rotation(np.asarray(reference_x, dtype=np.float64), idx)
    return -np.degrees(now - ref)


# ----- marker welding -------------------------------------------------------------------
def weld_points(points, decimals=12):
    """An indexed mesh from a TRIANGLE_LIST (as in a visualization_msgs Marker).

    ``points`` float [3t, 3] m, three vertices per triangle. Vertices are merged when their
    coordinates are equal after rounding to ``decimals`` decimal places (``None``: exactly
    equal); -0.0 and 0.0 are one value. Returns ``(nodes [n, 3], triangles [t, 3] int32)``,
    nodes in lexicographic order of the rounded coordinates (the first vertex's exact
    coordinates are kept). Rounding can split two vertices a rounding boundary falls
    between; for a Marker filled from float64 positions the copies are bit-identical, and
    that cannot happen.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if pts.shape[0] % 3:
        raise ValueError(f'a TRIANGLE_LIST needs 3 points per triangle, got {pts.shape[0]}')
    key = pts if decimals is None else np.round(pts, decimals)
    key = key + 0.0  # -0.0 -> 0.0
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return pts[first].copy(), inverse.reshape(-1, 3).astype(np.int32)
