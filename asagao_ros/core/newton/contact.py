"""Intersection-free contact: Incremental Potential Contact's barrier and CCD, in Numba.

The paper's node-face collision (2.4 (5)) guards nodes against faces only; an edge can
still pass through a face. Here every pair that can touch is a contact: a surface vertex
against a surface triangle (PT) and a surface edge against a surface edge (EE), pairs
sharing a node excluded. Following Li et al., "Incremental Potential Contact"
(SIGGRAPH 2020):

- the unsigned distance d of a pair gets the C2 log-barrier
  b(d) = -(d - d_hat)^2 ln(d / d_hat) for 0 < d < d_hat (0 beyond, +inf at contact),
  scaled by the barrier stiffness kappa [N/m] (b is in m^2, so kappa b is in J);
- every step of the solver is cut by continuous collision detection (additive CCD,
  Li et al., "Codimensional Incremental Potential Contact", 2021, Algorithm 1), so no
  iterate ever passes through contact: the barrier is finite all along the way.

A pair is a stencil of four nodes and four weights c with r = sum_k c_k x_k the vector
between the two closest points (PT: c = (1, -w_a, -w_b, -w_c); EE: (1 - s, s, -(1 - t), -t)).
By the envelope theorem the gradient of d = |r| is c_k r / d on node k, exact although the
closest points move. The Hessian is kappa (b''(d) grad d grad d^T + b'(d) grad^2 d), grad^2 d by central
differences of that exact gradient (:func:`barrier_hessian`).

Arrays: positions ``x`` [node_count, 3] m; ``pt`` int32 [k, 2] (vertex, triangle) and
``ee`` int32 [k, 2] (edge, edge) index rows of ``vertices``, ``triangles``, ``edges``.
"""
import math

import numpy as np
from numba import njit

from ..geometry.grid import element_boxes, overlapping_boxes
from ..geometry.segment import segment_segment_params
from ..geometry.triangle import point_triangle_weights

# How close to its start distance a pair may come in one CCD-limited step: the step
# stops once the distance has fallen to this fraction of the start (C-IPC uses 0.1).
CCD_MIN_FRACTION = 0.1
CCD_MAX_ITERATIONS = 200


# ----- the barrier -----------------------------------------------------------------------
@njit(cache=True)
def barrier(d, d_hat):
    """b(d) [m^2]: IPC's log-barrier, 0 for d >= d_hat, +inf for d <= 0."""
    if d >= d_hat:
        return 0.0
    if d <= 0.0:
        return np.inf
    return -(d - d_hat) * (d - d_hat) * math.log(d / d_hat)


@njit(cache=True)
def barrier_d1(d, d_hat):
    """db/dd [m] (<= 0)."""
    if d >= d_hat or d <= 0.0:
        return 0.0
    return -2.0 * (d - d_hat) * math.log(d / d_hat) - (d - d_hat) * (d - d_hat) / d


@njit(cache=True)
def barrier_d2(d, d_hat):
    """d^2b/dd^2 [-] (>= 0)."""
    if d >= d_hat or d <= 0.0:
        return 0.0
    q = (d - d_hat) / d
    return -2.0 * math.log(d / d_hat) - 4.0 * q + q * q


# ----- pair stencils -----------------------------------------------------------------------
@njit(cache=True)
def pair_stencil(x, kind, first, second, vertices, edges, triangles, nodes, weights):
    """Fill the pair's four ``nodes`` and ``weights`` (see the module docstring) and
    return its distance [m]. ``kind`` 0: PT (vertex row, triangle row), 1: EE."""
    if kind == 0:
        nodes[0] = vertices[first]
        nodes[1] = triangles[second, 0]
        nodes[2] = triangles[second, 1]
        nodes[3] = triangles[second, 2]
        wa, wb, wc = point_triangle_weights(x[nodes[0]], x[nodes[1]], x[nodes[2]],
                                            x[nodes[3]])
        weights[0] = 1.0
        weights[1] = -wa
        weights[2] = -wb
        weights[3] = -wc
    else:
        nodes[0] = edges[first, 0]
        nodes[1] = edges[first, 1]
        nodes[2] = edges[second, 0]
        nodes[3] = edges[second, 1]
        s, t = segment_segment_params(x[nodes[0]], x[nodes[1]], x[nodes[2]], x[nodes[3]])
        weights[0] = 1.0 - s
        weights[1] = s
        weights[2] = -(1.0 - t)
        weights[3] = -t
    rx = ry = rz = 0.0
    for k in range(4):
        rx += weights[k] * x[nodes[k], 0]
        ry += weights[k] * x[nodes[k], 1]
        rz += weights[k] * x[nodes[k], 2]
    return math.sqrt(rx * rx + ry * ry + rz * rz)


@njit(cache=True)
def pair_distance(x, kind, first, second, vertices, edges, triangles):
    """Unsigned distance [m] of one PT (``kind`` 0) or EE (1) pair."""
    nodes = np.empty(4, np.int64)
    weights = np.empty(4)
    return pair_stencil(x, kind, first, second, vertices, edges, triangles, nodes, weights)


# ----- broad phase -------------------------------------------------------------------------
@njit(cache=True)
def _unshared_pairs(found, ids_a, elem_a, skip_a, ids_b, elem_b, skip_b):
    """The overlapping boxes ``found`` [k, 2] (rows of ids_a, ids_b) as element pairs
    (ids_a[p], ids_b[q]) int32 that share no node, in their order. A pair whose a element
    is in ``skip_a`` and whose b element is in ``skip_b`` with an id <= a's is left out
    (it is found the other way round where both sides hold it)."""
    out = np.empty((found.shape[0], 2), np.int32)
    ka = elem_a.shape[1]
    kb = elem_b.shape[1]
    count = 0
    for r in range(found.shape[0]):
        a = ids_a[found[r, 0]]
        b = ids_b[found[r, 1]]
        if skip_a[a] and skip_b[b] and b <= a:
            continue
        shared = False
        for u in range(ka):
            for v in range(kb):
                shared = shared or elem_a[a, u] == elem_b[b, v]
        if shared:
            continue
        out[count, 0] = a
        out[count, 1] = b
        count += 1
    return out[:count]


def _pairs(x, dx, pad, elem_a, ids_a, elem_b, ids_b, skip_a=None, skip_b=None):
    """Pairs (a, b) [k, 2] int32 of the elements ``ids_a`` of elem_a and ``ids_b`` of
    elem_b (both ascending) whose boxes, swept from x along dx and grown by pad [m],
    overlap and that share no node (:func:`.geometry.grid.overlapping_boxes`), by a
    ascending, then b; no pair skipped unless both masks are given (see
    :func:`_unshared_pairs`)."""
    if skip_a is None:
        skip_a = np.zeros(elem_a.shape[0], np.bool_)
        skip_b = np.zeros(elem_b.shape[0], np.bool_)
    lo_a, hi_a = element_boxes(x, elem_a[ids_a], pad, dx)
    lo_b, hi_b = element_boxes(x, elem_b[ids_b], pad, dx)
    found = overlapping_boxes(lo_a, hi_a, lo_b, hi_b)
    return _unshared_pairs(found, ids_a, elem_a, skip_a, ids_b, elem_b, skip_b)


def candidate_pairs(x, dx, mesh, free_mask, d_hat):
    """PT and EE pairs [k, 2] int32 whose boxes, swept along the step ``dx`` [node_count,
    3] m and grown by d_hat / 2, overlap: every pair that can come within d_hat [m] of
    contact anywhere on the segment x -> x + dx. Pairs of fixed nodes only are left out
    before the sweep (the fixed tube is most of the mesh and never moves)."""
    vertices, edges, triangles = mesh
    pad = 0.5 * d_hat
    points = vertices.reshape(-1, 1)
    moving_v = free_mask[vertices]
    moving_e = free_mask[edges].any(axis=1)
    moving_t = free_mask[triangles].any(axis=1)
    ids = {name: np.flatnonzero(mask).astype(np.int64)
           for name, mask in (('v', moving_v), ('fixed_v', ~moving_v), ('e', moving_e),
                              ('t', moving_t))}
    every_t = np.arange(triangles.shape[0], dtype=np.int64)
    every_e = np.arange(edges.shape[0], dtype=np.int64)
    pt = np.concatenate([
        _pairs(x, dx, pad, points, ids['v'], triangles, every_t),
        _pairs(x, dx, pad, points, ids['fixed_v'], triangles, ids['t'])])
    ee = _pairs(x, dx, pad, edges, ids['e'], edges, every_e, moving_e, moving_e)
    # Each list in its canonical order (:func:`pair_keys`); the EE list already is.
    return _sorted(pt, triangles.shape[0]), np.ascontiguousarray(ee)


def pair_keys(pairs, second_count):
    """int64 sort keys of pairs [k, 2]: first * second_count + second. A candidate list
    is kept in ascending key order, with an EE pair as (moving edge, fixed edge) or, both
    moving, (lower row, higher row): the order is then a function of the pair set alone,
    not of the grid, the skin or x, so the barrier's sums (and with them the solver's
    round-off and path) do not depend on how or when the broad phase ran."""
    return pairs[:, 0].astype(np.int64) * second_count + pairs[:, 1]


@njit(cache=True)
def _box_gap(x, n0, n1, n2, n3, split):
    """Distance [m] between the bounding boxes of the pair's two sides (n0 | n1 n2 n3 for
    ``split`` 1, n0 n1 | n2 n3 for 2): a lower bound of the pair's distance, for a few
    flops."""
    gap2 = 0.0
    for a in range(3):
        x0, x1, x2, x3 = x[n0, a], x[n1, a], x[n2, a], x[n3, a]
        if split == 1:
            lo_a = hi_a = x0
            lo_b, hi_b = min(x1, x2, x3), max(x1, x2, x3)
        else:
            lo_a, hi_a = min(x0, x1), max(x0, x1)
            lo_b, hi_b = min(x2, x3), max(x2, x3)
        g = max(0.0, lo_b - hi_a, lo_a - hi_b)
        gap2 += g * g
    return math.sqrt(gap2)


# How far [m] a remembered lower bound of a pair's distance must clear the reach before
# the exact distance is skipped: far above the round-off of millimetre distances
# (~1e-19 m), so a pair skipped on its bound is one the exact test would drop too.
BOUND_MARGIN_M = 1e-12


@njit(cache=True)
def _reachable(x, dx, pairs, kind, vertices, edges, triangles, reach, travel, step, bound):
    """Rows of ``pairs`` that can come within ``reach`` [m] somewhere on x -> x + dx by
    three conservative tests at once: the distance d at x minus the ACCD motion bound,
    minus the sides' largest node steps |dx| (``step`` [node_count] m), and the gap of the
    sides' swept boxes, each below reach. The criterion depends on the pair, x and dx
    alone, and every valid candidate list holds every pair that meets it (its swept boxes
    come within reach), so the pairs kept do not depend on the list they are drawn from.
    Most candidates of a skinned list are far, and settled before their exact distance by
    a lower bound of it: ``bound`` [k] m, each pair's bound at an earlier x lowered by the
    ``travel`` [node_count] m of its nodes since (no point of a side moves farther than
    its farthest node), or the box gap. The cheapest test, that bound lowered by the
    sides' largest steps, settles most pairs before the ACCD bound is formed. ``bound``
    is updated in place to a lower bound at this x (-inf: none known)."""
    keep = np.zeros(pairs.shape[0], np.bool_)
    nodes = np.empty(4, np.int64)
    weights = np.empty(4)
    split = 1 if kind == 0 else 2
    for q in range(pairs.shape[0]):
        first, second = pairs[q, 0], pairs[q, 1]
        # The four nodes in scalars, not an array: measured 1.3x faster over the
        # flower's candidates (the same arithmetic).
        if kind == 0:
            n0, n1 = vertices[first], triangles[second, 0]
            n2, n3 = triangles[second, 1], triangles[second, 2]
        else:
            n0, n1, n2, n3 = edges[first, 0], edges[first, 1], edges[second, 0], edges[second, 1]
        if split == 1:
            moved = travel[n0] + max(travel[n1], travel[n2], travel[n3])
            stepped = step[n0] + max(step[n1], step[n2], step[n3])
        else:
            moved = max(travel[n0], travel[n1]) + max(travel[n2], travel[n3])
            stepped = max(step[n0], step[n1]) + max(step[n2], step[n3])
        lower = bound[q] - moved
        if lower - stepped >= reach + BOUND_MARGIN_M:
            bound[q] = lower
            continue
        motion = _pair_motion_bound(dx, n0, n1, n2, n3, split)
        if lower - motion >= reach + BOUND_MARGIN_M:
            bound[q] = lower
            continue
        gap = _box_gap(x, n0, n1, n2, n3, split)
        if gap - motion >= reach:
            bound[q] = max(lower, gap)
            continue
        d = pair_stencil(x, kind, first, second, vertices, edges, triangles, nodes, weights)
        bound[q] = d
        keep[q] = (d - motion < reach and d - stepped < reach
                   and _swept_gap(x, dx, n0, n1, n2, n3, split) < reach)
    return keep


@njit(cache=True)
def _swept_gap(x, dx, n0, n1, n2, n3, split):
    """Largest per-axis gap [m] between the boxes of the pair's two sides (as in
    :func:`_box_gap`) swept from x to x + dx: a pair that comes within d of contact on
    the way has this gap below d."""
    worst = 0.0
    for a in range(3):
        lo_a = hi_a = x[n0, a]
        lo_b = hi_b = x[n3, a]
        for k in range(4):
            i = n0 if k == 0 else (n1 if k == 1 else (n2 if k == 2 else n3))
            for end in range(2):
                v = x[i, a] + dx[i, a] if end else x[i, a]
                if k < split:
                    lo_a, hi_a = min(lo_a, v), max(hi_a, v)
                else:
                    lo_b, hi_b = min(lo_b, v), max(hi_b, v)
        worst = max(worst, lo_b - hi_a, lo_a - hi_b)
    return worst


@njit(cache=True)
def _node_travel(x, before):
    """Distance [m] of each node of x [node_count, 3] from its position ``before``."""
    out = np.empty(x.shape[0])
    for i in range(x.shape[0]):
        ex, ey, ez = x[i, 0] - before[i, 0], x[i, 1] - before[i, 1], x[i, 2] - before[i, 2]
        out[i] = math.sqrt(ex * ex + ey * ey + ez * ez)
    return out


# Skin of the candidate lists [m]: a node's candidates are rebuilt once a step would take
# it farther than (skin - d_hat) / 2 from where they were built.
CANDIDATE_SKIN_M = 1e-3
# Above this fraction of the free nodes out of reach, the lists are rebuilt whole rather
# than node by node (the grid over every element costs the same either way).
PARTIAL_UPDATE_MAX_FRACTION = 0.25


class CandidateLists:
    """Verlet lists of PT and EE candidates for one solve, kept node by node. Each node has
    a build segment [b, b + d] (where it was and the step it was about to take when its
    candidates were last found); an element's box spans its nodes' segments, grown by
    skin / 2, and the lists hold every pair whose boxes overlap. They are valid for any
    configuration whose every node lies within (skin - d_hat) / 2 of its own segment (a
    pair closer than d_hat there has box gaps below the skin). A node that leaves its
    reach gets a new segment, and only the pairs of elements holding it are found again:
    most broad phases of a solve follow a few tip nodes. The lists stay in the canonical
    order of :func:`pair_keys`, so what they return does not depend on when they were
    built."""

    def __init__(self, mesh, free_mask, d_hat, skin=None):
        self.mesh, self.free_mask, self.d_hat = mesh, free_mask, d_hat
        self.skin = max(CANDIDATE_SKIN_M if skin is None else skin, 2.0 * d_hat)
        self.segment_x = self.segment_dx = self.pairs = None
        self.builds = self.updates = 0   # whole and node-by-node
        # Lower bounds [m] of the pairs' distances at bound_x (None: not since the build).
        self.bound_x = self.bound_pt = self.bound_ee = None
        vertices, edges, triangles = mesh
        self._moving_e = free_mask[edges].any(axis=1)
        self._every_t = np.arange(triangles.shape[0], dtype=np.int64)
        self._every_e = np.arange(edges.shape[0], dtype=np.int64)
        self._free_count = int(np.count_nonzero(free_mask))

    def near(self, x):
        """Candidates of every pair closer than d_hat at x."""
        return self.along(x, np.zeros_like(x))

    def along(self, x, dx):
        """Candidates of every pair that comes within d_hat on x -> x + dx."""
        if self.pairs is None:
            self._build(x, dx)
            return self.pairs
        reach = 0.5 * (self.skin - self.d_hat)
        moved = _outside_segments(x, dx, self.segment_x, self.segment_dx, reach)
        count = int(np.count_nonzero(moved))
        if count > PARTIAL_UPDATE_MAX_FRACTION * self._free_count:
            self._build(x, dx)
        elif count:
            self._update(x, dx, moved)
        return self.pairs

    def _build(self, x, dx):
        self.segment_x, self.segment_dx = x.copy(), dx.copy()
        self.pairs = candidate_pairs(x, dx, self.mesh, self.free_mask, self.skin)
        self.builds += 1
        self.bound_x = None

    def _update(self, x, dx, moved):
        """New segments for the ``moved`` nodes, and the pairs of every element holding
        one found again; the other pairs and their distance bounds are kept."""
        self.segment_x[moved] = x[moved]
        self.segment_dx[moved] = dx[moved]
        vertices, edges, triangles = self.mesh
        touched_v = moved[vertices]
        touched_t = moved[triangles].any(axis=1)
        touched_e = moved[edges].any(axis=1)
        seg_x, seg_dx, pad = self.segment_x, self.segment_dx, 0.5 * self.skin
        # A touched vertex against every triangle, the others against touched triangles
        # (which hold a moving node, so fixed vertices count): each pair once. The grid
        # holds the few touched elements and every other one looks in it.
        points = vertices.reshape(-1, 1)
        new_pt = np.concatenate([
            _pairs(seg_x, seg_dx, pad, triangles, self._every_t, points,
                   np.flatnonzero(touched_v))[:, ::-1],
            _pairs(seg_x, seg_dx, pad, points, np.flatnonzero(~touched_v), triangles,
                   np.flatnonzero(touched_t))])
        # Every edge against the touched ones, two touched ones once; then the canonical
        # orientation (moving first; both moving: lower row first).
        new_ee = _pairs(seg_x, seg_dx, pad, edges, self._every_e, edges,
                        np.flatnonzero(touched_e), touched_e, touched_e)
        swap = ~self._moving_e[new_ee[:, 0]] | (new_ee[:, 1] < new_ee[:, 0])
        new_ee[swap] = new_ee[swap][:, ::-1]
        pt, ee = self.pairs
        carry = self.bound_x is not None
        empty = np.zeros(0)
        t_count, e_count = triangles.shape[0], edges.shape[0]
        pt, bound_pt = _merge_lists(pt, touched_v, touched_t, _sorted(new_pt, t_count),
                                    t_count, self.bound_pt if carry else empty)
        ee, bound_ee = _merge_lists(ee, touched_e, touched_e, _sorted(new_ee, e_count),
                                    e_count, self.bound_ee if carry else empty)
        self.pairs = pt, ee
        if carry:
            self.bound_pt, self.bound_ee = bound_pt, bound_ee
        self.updates += 1

    def reachable(self, x, dx):
        """:func:`reachable_pairs` of the candidates :meth:`along` x -> x + dx: the same
        pairs in the same order. Each pair's distance bound is kept from call to call, so
        a pair found far once skips its exact distance until its nodes have moved."""
        pt, ee = self.along(x, dx)
        if self.bound_x is None:
            self.bound_x = x.copy()
            self.bound_pt = np.full(pt.shape[0], -np.inf)
            self.bound_ee = np.full(ee.shape[0], -np.inf)
        travel = _node_travel(x, self.bound_x)
        self.bound_x[:] = x
        return _reachable_pairs(x, dx, pt, ee, self.mesh, self.d_hat, travel,
                                self.bound_pt, self.bound_ee)


def _sorted(pairs, second_count):
    """``pairs`` in the ascending order of their :func:`pair_keys`."""
    order = np.argsort(pair_keys(pairs, second_count), kind='stable')
    return np.ascontiguousarray(pairs[order])


@njit(cache=True)
def _merge_lists(old, touched_first, touched_second, new, second_count, old_bound):
    """The pairs of ``old`` [k, 2] (in key order) whose elements are both untouched,
    merged in key order with the sorted ``new`` ones (which all hold a touched element,
    so none is in both); each kept pair with its ``old_bound`` (if given), a new one with
    -inf."""
    keep = np.empty(old.shape[0], np.bool_)
    kept = 0
    for q in range(old.shape[0]):
        keep[q] = not (touched_first[old[q, 0]] or touched_second[old[q, 1]])
        kept += keep[q]
    merged = np.empty((kept + new.shape[0], 2), np.int32)
    carry = old_bound.shape[0] == old.shape[0]
    bound = np.full(merged.shape[0] if carry else 0, -np.inf)
    q = j = out = 0
    while out < merged.shape[0]:
        while q < old.shape[0] and not keep[q]:
            q += 1
        take_old = q < old.shape[0] and (
            j == new.shape[0] or (np.int64(old[q, 0]) * second_count + old[q, 1]
                                  < np.int64(new[j, 0]) * second_count + new[j, 1]))
        if take_old:
            merged[out, 0], merged[out, 1] = old[q, 0], old[q, 1]
            if carry:
                bound[out] = old_bound[q]
            q += 1
        else:
            merged[out, 0], merged[out, 1] = new[j, 0], new[j, 1]
            j += 1
        out += 1
    return merged, bound


@njit(cache=True)
def _outside_segments(x, dx, segment_x, segment_dx, reach):
    """Nodes [node_count] bool whose x or x + dx lies farther than ``reach`` [m] from its
    own segment [b, b + d]."""
    out = np.zeros(x.shape[0], np.bool_)
    for i in range(x.shape[0]):
        for end in range(2):
            dd = segment_dx[i, 0] ** 2 + segment_dx[i, 1] ** 2 + segment_dx[i, 2] ** 2
            r0 = x[i, 0] + end * dx[i, 0] - segment_x[i, 0]
            r1 = x[i, 1] + end * dx[i, 1] - segment_x[i, 1]
            r2 = x[i, 2] + end * dx[i, 2] - segment_x[i, 2]
            t = 0.0
            if dd > 0.0:
                t = min(max((r0 * segment_dx[i, 0] + r1 * segment_dx[i, 1]
                             + r2 * segment_dx[i, 2]) / dd, 0.0), 1.0)
            e0 = r0 - t * segment_dx[i, 0]
            e1 = r1 - t * segment_dx[i, 1]
            e2 = r2 - t * segment_dx[i, 2]
            if math.sqrt(e0 * e0 + e1 * e1 + e2 * e2) > reach:
                out[i] = True
    return out


def reachable_pairs(x, dx, pt, ee, mesh, d_hat):
    """The PT and EE candidates that can come within d_hat [m] on x -> x + dx: the only
    ones the barrier, its line search and the next iterate need."""
    return _reachable_pairs(x, dx, pt, ee, mesh, d_hat, np.zeros(x.shape[0]),
                            np.full(pt.shape[0], -np.inf), np.full(ee.shape[0], -np.inf))


def _reachable_pairs(x, dx, pt, ee, mesh, d_hat, travel, bound_pt, bound_ee):
    vertices, edges, triangles = mesh
    step = np.sqrt(np.einsum('ij,ij->i', dx, dx))
    keep_pt = _reachable(x, dx, pt, 0, vertices, edges, triangles, d_hat, travel, step,
                         bound_pt)
    keep_ee = _reachable(x, dx, ee, 1, vertices, edges, triangles, d_hat, travel, step,
                         bound_ee)
    return np.ascontiguousarray(pt[keep_pt]), np.ascontiguousarray(ee[keep_ee])


# ----- energy, gradient, Hessian --------------------------------------------------------------
@njit(cache=True)
def barrier_energy(x, pt, ee, vertices, edges, triangles, d_hat, kappa):
    """kappa sum b(d) [J] over the pairs; +inf if any pair touches."""
    total = 0.0
    nodes = np.empty(4, np.int64)
    weights = np.empty(4)
    for kind in range(2):
        pairs = pt if kind == 0 else ee
        for q in range(pairs.shape[0]):
            d = pair_stencil(x, kind, pairs[q, 0], pairs[q, 1], vertices, edges, triangles,
                             nodes, weights)
            if d < d_hat:
                if d <= 0.0:
                    return np.inf
                total += kappa * barrier(d, d_hat)
    return total


@njit(cache=True)
def _local_gradient(pts, kind, grad):
    """Distance [m] of a pair given by its four points ``pts`` [4, 3] (PT: vertex, then
    the triangle; EE: one edge, then the other) and its gradient [-] into ``grad`` [12]."""
    if kind == 0:
        wa, wb, wc = point_triangle_weights(pts[0], pts[1], pts[2], pts[3])
        w0, w1, w2, w3 = 1.0, -wa, -wb, -wc
    else:
        s, t = segment_segment_params(pts[0], pts[1], pts[2], pts[3])
        w0, w1, w2, w3 = 1.0 - s, s, -(1.0 - t), -t
    rx = w0 * pts[0, 0] + w1 * pts[1, 0] + w2 * pts[2, 0] + w3 * pts[3, 0]
    ry = w0 * pts[0, 1] + w1 * pts[1, 1] + w2 * pts[2, 1] + w3 * pts[3, 1]
    rz = w0 * pts[0, 2] + w1 * pts[1, 2] + w2 * pts[2, 2] + w3 * pts[3, 2]
    d = math.sqrt(rx * rx + ry * ry + rz * rz)
    if d <= 0.0:
        grad[:] = 0.0
        return 0.0
    k = 0
    for w in (w0, w1, w2, w3):
        grad[3 * k] = w * rx / d
        grad[3 * k + 1] = w * ry / d
        grad[3 * k + 2] = w * rz / d
        k += 1
    return d


@njit(cache=True)
def barrier_hessian(pts, kind, d_hat, kappa, out):
    """The pair's barrier Hessian [N/m], 12 x 12: kappa (b'' g g^T + b' grad^2 d), with
    grad^2 d the central difference of the exact gradient g (step 1e-3 d: the distance's
    curvature scale is d, so the truncation error is about 1e-6 relative).

    Not projected per pair (IPC projects each one to PSD): measured on the curling
    pillar, the projection drops the negative curvature that the springs outweigh and
    leaves Newton converging linearly (rate 0.8 per iteration with 50 pairs); the
    solver shifts the whole matrix instead where it is not positive definite."""
    g = np.empty(12)
    d = _local_gradient(pts, kind, g)
    h = 1e-3 * d
    gp = np.empty(12)
    gm = np.empty(12)
    work = pts.copy()
    hess = np.empty((12, 12))
    for m in range(12):
        node, axis = m // 3, m % 3
        work[node, axis] = pts[node, axis] + h
        _local_gradient(work, kind, gp)
        work[node, axis] = pts[node, axis] - h
        _local_gradient(work, kind, gm)
        work[node, axis] = pts[node, axis]
        for r in range(12):
            hess[r, m] = (gp[r] - gm[r]) / (2.0 * h)
    b1 = barrier_d1(d, d_hat)
    b2 = barrier_d2(d, d_hat)
    full = np.empty((12, 12))
    for r in range(12):
        for c in range(12):
            full[r, c] = kappa * (b2 * g[r] * g[c] + 0.5 * b1 * (hess[r, c] + hess[c, r]))
    out[:, :] = full


@njit(cache=True)
def barrier_terms(x, pt, ee, vertices, edges, triangles, d_hat, kappa, grad,
                  term_nodes, term_blocks):
    """Add the barrier's gradient [N] to ``grad`` [node_count, 3] and write each active
    pair's four nodes to ``term_nodes`` [k, 4] and its Hessian [N/m] to
    ``term_blocks`` [k, 12, 12]. Returns (energy [J], active pair count, smallest
    distance [m]); the arrays must hold every pair."""
    total = 0.0
    active = 0
    closest = np.inf
    nodes = np.empty(4, np.int64)
    weights = np.empty(4)
    pts = np.empty((4, 3))
    for kind in range(2):
        pairs = pt if kind == 0 else ee
        for q in range(pairs.shape[0]):
            d = pair_stencil(x, kind, pairs[q, 0], pairs[q, 1], vertices, edges, triangles,
                             nodes, weights)
            closest = min(closest, d)
            if d >= d_hat or d <= 0.0:
                continue
            rx = ry = rz = 0.0
            for k in range(4):
                rx += weights[k] * x[nodes[k], 0]
                ry += weights[k] * x[nodes[k], 1]
                rz += weights[k] * x[nodes[k], 2]
            nx, ny, nz = rx / d, ry / d, rz / d
            total += kappa * barrier(d, d_hat)
            g1 = kappa * barrier_d1(d, d_hat)
            for k in range(4):
                i = nodes[k]
                grad[i, 0] += g1 * weights[k] * nx
                grad[i, 1] += g1 * weights[k] * ny
                grad[i, 2] += g1 * weights[k] * nz
                term_nodes[active, k] = i
                for a in range(3):
                    pts[k, a] = x[i, a]
            barrier_hessian(pts, kind, d_hat, kappa, term_blocks[active])
            active += 1
    return total, active, closest


@njit(cache=True)
def active_pair_count(x, pt, ee, vertices, edges, triangles, d_hat):
    """How many pairs are closer than d_hat [m] (rows :func:`barrier_terms` will write)."""
    count = 0
    nodes = np.empty(4, np.int64)
    weights = np.empty(4)
    for kind in range(2):
        pairs = pt if kind == 0 else ee
        for q in range(pairs.shape[0]):
            if pair_stencil(x, kind, pairs[q, 0], pairs[q, 1], vertices, edges, triangles,
                            nodes, weights) < d_hat:
                count += 1
    return count


# ----- continuous collision detection ----------------------------------------------------
@njit(cache=True)
def _pair_motion_bound(dx, n0, n1, n2, n3, split):
    """ACCD's l_p [m]: the largest motion of a node of the first side (n0 for ``split`` 1,
    n0 and n1 for 2) plus that of the second side along the step, after the pair's mean
    displacement is removed (a common translation does not change the distance; removing
    it tightens the bound). PT: split 1 (the vertex | the triangle); EE: split 2."""
    mx = my = mz = 0.0
    for k in range(4):
        i = n0 if k == 0 else (n1 if k == 1 else (n2 if k == 2 else n3))
        mx += dx[i, 0]
        my += dx[i, 1]
        mz += dx[i, 2]
    mx *= 0.25
    my *= 0.25
    mz *= 0.25
    side_a = 0.0
    side_b = 0.0
    for k in range(4):
        i = n0 if k == 0 else (n1 if k == 1 else (n2 if k == 2 else n3))
        ux = dx[i, 0] - mx
        uy = dx[i, 1] - my
        uz = dx[i, 2] - mz
        m = math.sqrt(ux * ux + uy * uy + uz * uz)
        if k < split:
            side_a = max(side_a, m)
        else:
            side_b = max(side_b, m)
    return side_a + side_b


@njit(cache=True)
def ccd_step(x, dx, pt, ee, vertices, edges, triangles, min_fraction, max_iterations):
    """Largest alpha in [0, 1] such that no pair comes into contact on x -> x + alpha dx:
    additive CCD. Each advance is 0.9 d / l_p, where l_p bounds how fast the pair's
    distance can shrink (the distance is 1-Lipschitz in each node's position, and along a
    linear step every point of an edge or triangle moves at most as far as its farthest
    node), so the distance stays above 0.1 d of the last iterate at every instant;
    a pair stops once it is within ``min_fraction`` of its starting distance. Conservative:
    it can stop early, never late."""
    alpha = 1.0
    nodes = np.empty(4, np.int64)
    weights = np.empty(4)
    xt = x.copy()
    for kind in range(2):
        pairs = pt if kind == 0 else ee
        for q in range(pairs.shape[0]):
            d0 = pair_stencil(x, kind, pairs[q, 0], pairs[q, 1], vertices, edges, triangles,
                              nodes, weights)
            lp = _pair_motion_bound(dx, nodes[0], nodes[1], nodes[2], nodes[3],
                                    1 if kind == 0 else 2)
            if lp <= 0.0 or 0.9 * d0 >= lp * alpha:
                continue
            if d0 <= 0.0:
                return 0.0
            t = 0.0
            d = d0
            target = min_fraction * d0
            for _ in range(max_iterations):
                step = 0.9 * d / lp
                if t + step >= alpha:
                    t = alpha
                    break
                t += step
                for k in range(4):
                    i = nodes[k]
                    xt[i, 0] = x[i, 0] + t * dx[i, 0]
                    xt[i, 1] = x[i, 1] + t * dx[i, 1]
                    xt[i, 2] = x[i, 2] + t * dx[i, 2]
                d = pair_stencil(xt, kind, pairs[q, 0], pairs[q, 1], vertices, edges,
                                 triangles, nodes, weights)
                if d < target:
                    break
            for k in range(4):
                i = nodes[k]
                xt[i, 0] = x[i, 0]
                xt[i, 1] = x[i, 1]
                xt[i, 2] = x[i, 2]
            alpha = min(alpha, t)
    return alpha


def surface_mesh(triangles):
    """(vertices, edges, triangles) of a surface: the nodes it uses [v] int32, its unique
    edges [e, 2] int32 and its triangles [t, 3] int32."""
    triangles = np.ascontiguousarray(triangles, dtype=np.int32)
    e = np.sort(triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    edges = np.ascontiguousarray(np.unique(e, axis=0), dtype=np.int32)
    vertices = np.ascontiguousarray(np.unique(triangles), dtype=np.int32)
    return vertices, edges, triangles
