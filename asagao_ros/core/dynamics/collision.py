"""Node-face collision (paper 2.4 (5), Fig. 7) and its cost cuts (paper 2.5).

A node moving from x_p to x crosses the plane of a face with point P and normal n when
(x_p - P).n and (x - P).n differ in sign; if the crossing point lies on the face, the node
is put back on the face, a small ``offset`` [m] on the side it came from, with the normal
part of its velocity removed (a curled tip rests on the inner surface, Fig. 7). The sign of
the start point is taken against the face where it was at the start of the step, so a
face that moves past a resting node is caught as well as a node that moves through a face.

A face is never tested against a node that is one of its corners. The faces are the
surface triangles plus the cross-sections between consecutive cells, so that a node can
enter no cell, not even one next to its own, without crossing a tested face.

Cost cuts: a candidate (node, face) list is built with a skin ``margin`` [m] and reused
until some node has moved margin/2 since the build (then no pair outside the list can
meet). The build itself uses the paper's axis window: nodes and faces are projected on the
flower axis (z) and only faces whose z-range overlaps the node's are looked at (or, off
the paper, a uniform grid). Between builds a short step tests only the near pairs: those
whose distance, bounded below at the build (:func:`pair_distance_bounds`), can still have
closed to the contact thickness (:func:`near_pairs`).
"""
import math

import numpy as np
from numba import njit

from ..geometry.grid import element_boxes, overlapping_boxes
from ..geometry.triangle import barycentric, face_edges, face_frame, plane_foot
from ..geometry.vector import add_row, subtract_row


@njit(cache=True, inline='always')
def _is_excluded(i, tri, nbr_ptr, nbr_idx):
    # Only a node's own faces touch it by construction. Its neighbours' faces stay tested,
    # and so do the cross-sections between cells (see interior_cross_sections): without
    # them a node could fold into the next cell of its own rib and on through the petal.
    return tri[0] == i or tri[1] == i or tri[2] == i


def interior_cross_sections(cells, cell_section):
    """Two triangles per cell for its lower cross-section, for every cell above the base.

    ``cells`` [cell_count, 8] with corner (a, b, l) at a*4 + b*2 + l; ``cell_section``
    [cell_count] the lower section of each cell. Returns int32 [k, 3].
    """
    inner = cells[cell_section > 0]
    quad = inner[:, [0, 2, 3, 1]]
    return np.concatenate([quad[:, [0, 1, 2]], quad[:, [0, 2, 3]]]).astype(np.int32)


@njit(cache=True)
def triangle_z_ranges(x, triangles):
    """Lowest and highest z [m] of every triangle, shape [triangle_count] each."""
    t = triangles.shape[0]
    zlo = np.empty(t)
    zhi = np.empty(t)
    for f in range(t):
        a = x[triangles[f, 0], 2]
        b = x[triangles[f, 1], 2]
        c = x[triangles[f, 2], 2]
        zlo[f] = min(a, min(b, c))
        zhi[f] = max(a, max(b, c))
    return zlo, zhi


@njit(cache=True, inline='always')
def _box_distance2(x, i, lo, hi, f):
    # Without branches: which side of a face's box a node lies on is a coin toss for the
    # branch predictor, and the broad phase runs this for every face of a node's cell.
    d2 = 0.0
    for d in range(3):
        p = x[i, d]
        g = max(lo[f, d] - p, p - hi[f, d], 0.0)
        d2 += g * g
    return d2


# A pair is skipped before its exact test only where a box test proves the exact test
# fails, by this much to spare [m]: far above the rounding of coordinates (~1e-17 m) and
# of the tests' tolerances (1e-9 of a face), far below any contact thickness, so a skip
# changes no bit of the result.
SKIP_SLACK_M = 1e-7


@njit(cache=True, inline='always')
def _misses_triangle_box(p, q, i, x, tri, slack):
    """Does the box of p[i] and q[i] (a node's step; p is q for a point) stay farther than
    ``slack`` [m] from the box of triangle ``tri`` at ``x``, along some axis?"""
    for d in range(3):
        a = x[tri[0], d]
        b = x[tri[1], d]
        c = x[tri[2], d]
        if max(p[i, d], q[i, d]) < min(a, min(b, c)) - slack:
            return True
        if min(p[i, d], q[i, d]) > max(a, max(b, c)) + slack:
            return True
    return False


@njit(cache=True)
def _append(pn, pt, count, i, f):
    if count == pn.shape[0]:
        grown_n = np.empty(2 * pn.shape[0], dtype=np.int32)
        grown_t = np.empty(2 * pt.shape[0], dtype=np.int32)
        grown_n[:count] = pn[:count]
        grown_t[:count] = pt[:count]
        pn, pt = grown_n, grown_t
    pn[count] = i
    pt[count] = f
    return pn, pt


@njit(cache=True)
def build_candidate_pairs(x, nodes, triangles, nbr_ptr, nbr_idx, margin, use_axis_window):
    """Candidate (node, triangle) pairs closer than ``margin`` [m] (box distance).

    ``nodes`` int32 [k] are the nodes to test. Two broad phases:
    - ``use_axis_window`` (the paper's cut, 2.5): triangles sorted by lowest z; a node
      looks at those whose z-range overlaps [z - margin, z + margin].
    - otherwise the uniform grid of :func:`..geometry.grid.overlapping_boxes`: the
      nodes' points against the faces' boxes grown by the margin, so the cost no longer
      grows with how many faces share the node's height.
    Returns ``(pair_node, pair_tri)`` int32 arrays, grouped by node.
    """
    lo, hi = element_boxes(x, triangles, 0.0, None)
    t_count = triangles.shape[0]
    pn = np.empty(4 * nodes.shape[0] + 64, dtype=np.int32)
    pt = np.empty(4 * nodes.shape[0] + 64, dtype=np.int32)
    count = 0
    margin2 = margin * margin
    if t_count == 0 or nodes.shape[0] == 0:
        return pn[:0].copy(), pt[:0].copy()
    if use_axis_window:
        # Not the shared grid: the paper's own cut (2.5), whose pairs come in z order
        # within a node, and that order is the paper preset's round-off.
        order = np.argsort(lo[:, 2])
        zlo_sorted = lo[order, 2]
        tallest = np.max(hi[:, 2] - lo[:, 2])
        for n in range(nodes.shape[0]):
            i = nodes[n]
            z = x[i, 2]
            first = np.searchsorted(zlo_sorted, z - margin - tallest, side='left')
            stop = np.searchsorted(zlo_sorted, z + margin, side='right')
            for r in range(first, stop):
                f = order[r]
                if hi[f, 2] < z - margin or _box_distance2(x, i, lo, hi, f) > margin2:
                    continue
                if _is_excluded(i, triangles[f], nbr_ptr, nbr_idx):
                    continue
                pn, pt = _append(pn, pt, count, i, f)
                count += 1
        return pn[:count].copy(), pt[:count].copy()
    # The faces' boxes grown by the margin hold every node within the margin of them
    # (faces ascending within a node, as found).
    points = np.empty((nodes.shape[0], 3))
    for n in range(nodes.shape[0]):
        for d in range(3):
            points[n, d] = x[nodes[n], d]
    found = overlapping_boxes(points, points, lo - margin, hi + margin)
    pair_node = np.empty(found.shape[0], dtype=np.int32)
    pair_tri = np.empty(found.shape[0], dtype=np.int32)
    for p in range(found.shape[0]):
        i = nodes[found[p, 0]]
        f = found[p, 1]
        # Written always, kept by the count: whether a face near a node's cell is within
        # the margin is a coin toss, and a branch on it costs more than the test.
        pair_node[count] = i
        pair_tri[count] = f
        # (Its own faces only: see _is_excluded.)
        count += ((_box_distance2(x, i, lo, hi, f) <= margin2)
                  & (i != triangles[f, 0]) & (i != triangles[f, 1]) & (i != triangles[f, 2]))
    return pair_node[:count].copy(), pair_tri[:count].copy()


@njit(cache=True)
def _crossing(x_start, x, i, tri, hit):
    """Does node i's step x_start[i] -> x[i] cross triangle ``tri``?

    On a hit, writes (s, nx, ny, nz, d_end, side) into ``hit``: s in [0, 1] along the
    step, the unit normal, the end point's signed distance and the start side (+1/-1).
    """
    a, b, c = tri[0], tri[1], tri[2]
    # Normal and plane at the start and at the end of the step.
    e1x, e1y, e1z, e2x, e2y, e2z, nx, ny, nz, ok = face_frame(x, a, b, c)
    if not ok:
        return False
    # The start plane's normal unnormalised: only the start side's sign is needed.
    _, _, _, _, _, _, mx, my, mz = face_edges(x_start, a, b, c)
    d_start = ((x_start[i, 0] - x_start[a, 0]) * mx + (x_start[i, 1] - x_start[a, 1]) * my
               + (x_start[i, 2] - x_start[a, 2]) * mz)
    d_end = (x[i, 0] - x[a, 0]) * nx + (x[i, 1] - x[a, 1]) * ny + (x[i, 2] - x[a, 2]) * nz
    if d_start == 0.0 or (d_start > 0.0) == (d_end > 0.0):
        return False
    # Crossing point against the end plane, from the start point's end-plane distance.
    d_start_end = ((x_start[i, 0] - x[a, 0]) * nx + (x_start[i, 1] - x[a, 1]) * ny
                   + (x_start[i, 2] - x[a, 2]) * nz)
    # The crossing must also show against the end plane: a face that turned during the
    # step can flip the start-plane sign without the node passing it, and answering that
    # with a projection would throw the node across the face's whole span.
    if (d_start_end > 0.0) == (d_end > 0.0) or (d_start_end > 0.0) != (d_start > 0.0):
        return False
    denom = d_start_end - d_end
    s = 0.0 if denom == 0.0 else min(1.0, max(0.0, d_start_end / denom))
    px = x_start[i, 0] + s * (x[i, 0] - x_start[i, 0]) - x[a, 0]
    py = x_start[i, 1] + s * (x[i, 1] - x_start[i, 1]) - x[a, 1]
    pz = x_start[i, 2] + s * (x[i, 2] - x_start[i, 2]) - x[a, 2]
    # Barycentric test of the crossing point on the face.
    ok, u, w = barycentric(e1x, e1y, e1z, e2x, e2y, e2z, px, py, pz)
    if not ok:
        return False
    tol = -1e-9
    if u < tol or w < tol or u + w > 1.0 - tol:
        return False
    hit[0] = s
    hit[1] = nx
    hit[2] = ny
    hit[3] = nz
    hit[4] = d_end
    hit[5] = 1.0 if d_start > 0.0 else -1.0
    hit[6] = u
    hit[7] = w
    return True


@njit(cache=True)
def resolve_contacts(x_start, x, v, pair_node, pair_tri, triangles, offset, contact_flags,
                     inv_mass):
    """Put every node that crossed a candidate face back on it (paper Fig. 7).

    Pairs are grouped by node (as built); for each node the earliest crossing wins. The
    correction is shared between the node and the face's corners by inverse mass
    ``inv_mass`` [node_count] (0 for fixed nodes) and barycentric weight: the paper moves
    only the node, but then a face pressed against a node keeps moving and carries the
    node with it, and the long step never settles. ``contact_flags`` [node_count] int8 is
    set to 1 for nodes in contact this step. Returns the number of nodes moved back.
    """
    hit = np.empty(8)
    best = np.empty(8)
    moved = 0
    p = 0
    n_pairs = pair_node.shape[0]
    # A crossing point lies on the node's step and on the face (at its end position), so
    # a step whose box misses the face's box crosses nothing: most pairs end there.
    while p < n_pairs:
        i = pair_node[p]
        found = False
        best_f = -1
        while p < n_pairs and pair_node[p] == i:
            tri = triangles[pair_tri[p]]
            if _misses_triangle_box(x_start, x, i, x, tri, SKIP_SLACK_M):
                p += 1
                continue
            if _crossing(x_start, x, i, tri, hit):
                if not found or hit[0] < best[0]:
                    best[:] = hit
                    best_f = pair_tri[p]
                    found = True
            p += 1
        if found:
            nx, ny, nz = best[1], best[2], best[3]
            tri = triangles[best_f]
            # Relative move needed along n, node against the face point.
            shift = best[4] - best[5] * offset
            bu, bw = best[6], best[7]
            ba = 1.0 - bu - bw
            denom = (inv_mass[i] + ba * ba * inv_mass[tri[0]] + bu * bu * inv_mass[tri[1]]
                     + bw * bw * inv_mass[tri[2]])
            if denom <= 0.0:
                continue
            lam = shift / denom
            g = inv_mass[i] * lam
            x[i, 0] -= g * nx
            x[i, 1] -= g * ny
            x[i, 2] -= g * nz
            for c in range(3):
                corner = tri[c]
                weight = ba if c == 0 else (bu if c == 1 else bw)
                h = weight * inv_mass[corner] * lam
                x[corner, 0] += h * nx
                x[corner, 1] += h * ny
                x[corner, 2] += h * nz
            vn = v[i, 0] * nx + v[i, 1] * ny + v[i, 2] * nz
            v[i, 0] -= vn * nx
            v[i, 1] -= vn * ny
            v[i, 2] -= vn * nz
            contact_flags[i] = 1
            moved += 1
    return moved


@njit(cache=True)
def any_crossing(x_start, x, pair_node, pair_tri, triangles):
    """Does some node's step x_start -> x cross a face of its pairs? Read only: the same
    tests as :func:`resolve_contacts`, which then has nothing to do when this says no."""
    hit = np.empty(8)
    for p in range(pair_node.shape[0]):
        i = pair_node[p]
        tri = triangles[pair_tri[p]]
        if _misses_triangle_box(x_start, x, i, x, tri, SKIP_SLACK_M):
            continue
        if _crossing(x_start, x, i, tri, hit):
            return True
    return False


@njit(cache=True)
def pair_distance_bounds(x, pair_node, pair_tri, triangles):
    """Per pair, a lower bound [m] on the distance from its node to its face at ``x``: the
    larger of the node's distance to the face's box (along the axis where it is largest)
    and, for a face that is not a sliver, its distance to the face's plane."""
    bound = np.empty(pair_node.shape[0])
    for p in range(pair_node.shape[0]):
        i = pair_node[p]
        a, b, c = triangles[pair_tri[p], 0], triangles[pair_tri[p], 1], triangles[pair_tri[p], 2]
        g = -math.inf
        for d in range(3):
            g = max(g, min(x[a, d], min(x[b, d], x[c, d])) - x[i, d],
                    x[i, d] - max(x[a, d], max(x[b, d], x[c, d])))
        ok, dist, _, _, _, e1x, e1y, e1z, e2x, e2y, e2z, _, _, _ = plane_foot(x, i, a, b, c)
        # The plane's normal is good to rounding only where the corner angle is not tiny
        # (sin^2 = 1 - cos^2 above 1e-6); a sliver keeps the box bound alone.
        d00 = e1x * e1x + e1y * e1y + e1z * e1z
        d11 = e2x * e2x + e2y * e2y + e2z * e2z
        d01 = e1x * e2x + e1y * e2y + e1z * e2z
        if ok and d00 * d11 - d01 * d01 >= 1e-6 * d00 * d11:
            g = max(g, abs(dist))
        bound[p] = g
    return bound


@njit(cache=True)
def near_pairs(pair_node, pair_tri, pair_bound, node_reach, triangles, thickness):
    """The pairs (in their order) that can still act while every node j stays within
    ``node_reach[j]`` [m] of where ``pair_bound`` (:func:`pair_distance_bounds`) was
    measured (0 for a node that does not move).

    The distance between a node and a face shrinks by at most the node's reach plus the
    largest of its corners'. A resting contact needs it below ``thickness`` [m]; a crossing
    needs it to reach 0 on the way. A pair whose bound stays above thickness (plus twice
    the skip slack, for rounding) can do neither, so leaving it out changes no bit of the
    forces or the crossings.
    """
    keep = np.empty(pair_node.shape[0], dtype=np.bool_)
    for p in range(pair_node.shape[0]):
        tri = triangles[pair_tri[p]]
        corner = max(node_reach[tri[0]], max(node_reach[tri[1]], node_reach[tri[2]]))
        keep[p] = pair_bound[p] <= (thickness + 2.0 * SKIP_SLACK_M
                                    + node_reach[pair_node[p]] + corner)
    return pair_node[keep], pair_tri[keep]


@njit(cache=True)
def contact_forces(x, force, pair_node, pair_tri, triangles, thickness, stiffness):
    """Add penalty forces [N] of the resting contacts to ``force``; return how many.

    A node closer than ``thickness`` [m] to a candidate face, with its foot point on the
    face, is pushed away along the normal with ``stiffness`` [N/m] x the overlap, and the
    face's corners take the reaction by barycentric weight (momentum is conserved). This is
    what lets a curled tip come to rest on the petal: the paper's projection alone (Fig. 7)
    moves the node but never the face, so the two would keep pushing at each other.
    """
    active = 0
    # An active pair's foot point lies on the face, within thickness of the node: a node
    # farther than that from the face's box along an axis is not in contact (most pairs
    # end there).
    for p in range(pair_node.shape[0]):
        i = pair_node[p]
        tri = triangles[pair_tri[p]]
        if _misses_triangle_box(x, x, i, x, tri, thickness + SKIP_SLACK_M):
            continue
        a, b, c = tri[0], tri[1], tri[2]
        ok, d, nx, ny, nz, e1x, e1y, e1z, e2x, e2y, e2z, fx, fy, fz = plane_foot(x, i, a, b, c)
        if not ok:
            continue
        overlap = thickness - abs(d)
        if overlap <= 0.0:
            continue
        ok, u, w = barycentric(e1x, e1y, e1z, e2x, e2y, e2z, fx, fy, fz)
        if not ok or u < 0.0 or w < 0.0 or u + w > 1.0:
            continue
        side = 1.0 if d >= 0.0 else -1.0
        mag = stiffness * overlap * side
        active += 1
        gx = mag * nx
        gy = mag * ny
        gz = mag * nz
        add_row(force, i, gx, gy, gz)
        wa = 1.0 - u - w
        subtract_row(force, a, wa * gx, wa * gy, wa * gz)
        subtract_row(force, b, u * gx, u * gy, u * gz)
        subtract_row(force, c, w * gx, w * gy, w * gz)
    return active


@njit(cache=True)
def count_crossings(x_start, x, nodes, triangles, nbr_ptr, nbr_idx):
    """Audit: how many of ``nodes`` crossed any face in the step x_start -> x.

    Independent of the candidate lists (only the exact z-overlap filter is applied), so
    it checks that the cost cuts missed nothing. Used by tests and the benchmark.
    """
    zlo, zhi = triangle_z_ranges(x_start, triangles)
    zlo2, zhi2 = triangle_z_ranges(x, triangles)
    hit = np.empty(8)
    crossings = 0
    for n in range(nodes.shape[0]):
        i = nodes[n]
        z0 = min(x_start[i, 2], x[i, 2])
        z1 = max(x_start[i, 2], x[i, 2])
        for f in range(triangles.shape[0]):
            if min(zlo[f], zlo2[f]) > z1 or max(zhi[f], zhi2[f]) < z0:
                continue
            tri = triangles[f]
            if _is_excluded(i, tri, nbr_ptr, nbr_idx):
                continue
            if _crossing(x_start, x, i, tri, hit):
                crossings += 1
                break
    return crossings


@njit(cache=True)
def clamp_to_base_plane(x, v, nodes, base_z, offset):
    """Keep nodes above the receptacle plane z = ``base_z`` [m]; returns how many moved."""
    moved = 0
    for n in range(nodes.shape[0]):
        i = nodes[n]
        if x[i, 2] < base_z + offset:
            x[i, 2] = base_z + offset
            if v[i, 2] < 0.0:
                v[i, 2] = 0.0
            moved += 1
    return moved
