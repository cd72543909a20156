"""Surface self-intersections: every (surface edge, surface triangle) pair sharing no
node where the edge passes through the triangle, decided by exact signs; and the
welding of a published TRIANGLE_LIST back into an indexed mesh.
"""
import numpy as np
from numba import njit
from ..geometry.grid import element_boxes, overlapping_boxes
from .predicates import UNSURE, orient3d_exact, orient3d_filter, row_tuple


@njit(cache=True, inline='always')
def _sure(sign, a, b, c, d):
    # A filtered orient3d sign, or the exact one where the filter was UNSURE.
    return orient3d_exact(a, b, c, d) if sign == UNSURE else sign


@njit(cache=True)
def _segment_crosses_triangle(p, q, a, b, c):
    # Segment p-q against triangle a, b, c (coordinate tuples): strictly opposite sides of
    # the plane, and the line strictly inside all three edges. A zero anywhere (an
    # endpoint on the plane, the line through an edge or a corner, a degenerate triangle
    # or segment) is a touch, not a crossing. Filtered signs first: most pairs are
    # rejected by a certain sign, and the exact evaluation is paid only by a pair that
    # still could cross.
    sp = orient3d_filter(a, b, c, p)
    sq = orient3d_filter(a, b, c, q)
    if sp != UNSURE and sp == sq:
        return False
    s1 = orient3d_filter(p, q, a, b)
    s2 = orient3d_filter(p, q, b, c)
    if s1 != UNSURE and s2 != UNSURE and s1 != s2:
        return False
    s3 = orient3d_filter(p, q, c, a)
    if s3 != UNSURE and ((s1 != UNSURE and s1 != s3) or (s2 != UNSURE and s2 != s3)):
        return False
    sp = _sure(sp, a, b, c, p)
    if sp == 0:
        return False
    sq = _sure(sq, a, b, c, q)
    if sq == 0 or sq == sp:
        return False
    s1 = _sure(s1, p, q, a, b)
    if s1 == 0:
        return False
    if _sure(s2, p, q, b, c) != s1:
        return False
    return _sure(s3, p, q, c, a) == s1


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
def _record(e, f, edge_hit, tri_hit, pairs, count):
    # A crossing: flags, and the pair itself while there is room.
    edge_hit[e] = 1
    tri_hit[f] = 1
    if count < pairs.shape[0]:
        pairs[count, 0] = e
        pairs[count, 1] = f
    return count + 1


@njit(cache=True)
def _grid_crossings(x, edges, triangles, edge_hit, tri_hit, pairs):
    """Uniform-grid broad phase over edge and triangle boxes, exact narrow phase.

    Every (edge, triangle) pair whose axis-aligned boxes overlap or touch
    (:func:`..geometry.grid.overlapping_boxes`, which misses none: only pairs with
    disjoint boxes are skipped) and that shares no node gets the exact test. Returns the
    crossing count.
    """
    ne = edges.shape[0]
    nt = triangles.shape[0]
    if ne == 0 or nt == 0:
        return 0
    elo, ehi = element_boxes(x, edges, 0.0, None)
    tlo, thi = element_boxes(x, triangles, 0.0, None)
    found = overlapping_boxes(elo, ehi, tlo, thi)
    count = 0
    for r in range(found.shape[0]):
        e = found[r, 0]
        f = found[r, 1]
        p = edges[e, 0]
        q = edges[e, 1]
        a = triangles[f, 0]
        b = triangles[f, 1]
        c = triangles[f, 2]
        if p == a or p == b or p == c or q == a or q == b or q == c:
            continue  # sharing a node: never a crossing
        if _segment_crosses_triangle(row_tuple(x, p), row_tuple(x, q), row_tuple(x, a),
                                     row_tuple(x, b), row_tuple(x, c)):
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
            if _segment_crosses_triangle(row_tuple(x, p), row_tuple(x, q), row_tuple(x, a),
                                         row_tuple(x, b), row_tuple(x, c)):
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
