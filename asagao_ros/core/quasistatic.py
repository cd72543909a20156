"""Quasi-static long steps: solve each long step's rest state to a stated force residual.

The paper's short steps (2.4 (3)-(6)) are, with its damping, gradient descent with step
tau / c on the network's energy: every node creeps along the force, the slow bending
modes of a rib take millions of steps to settle, and the stopping rule ``every node moved
less than delta_x`` ends a long step wherever the creep has got to (delta_x = 1e-6 m is a
force residual of about delta_x c / tau = 2.5e-3 N, tens of mm from rest). The rest state
itself is what a long step means: here it is solved for directly.

The equations are the integrator's own. Energy
    E(x) = sum_springs 1/2 k (|x_i - x_j| - L0)^2  -  sum_nodes m g . x
           + sum_active_contact_pairs 1/2 k_c (thickness - |d|)^2
whose negative gradient is exactly the force the short step uses
(:func:`kernels.spring_forces` plus :func:`collision.contact_forces`: for a node whose
foot lies on the face, the derivative of the point-to-face distance by the face's corners
is the barycentric share of the normal, which is what ``contact_forces`` gives them).
The residual reported is the largest net force on a free node from those same kernels, so
"1e-8 N" means the same thing for both solvers.

Method: L-BFGS (limited-memory BFGS, ``history`` pairs) with a backtracking Armijo line
search. Why this and not Newton: the energy is only C1 (the contact penalty switches on
and off; rest lengths make the Hessian indefinite wherever a spring is compressed and the
petal can buckle), Numba's dense/sparse linear algebra would need SciPy, and a Newton
step through a buckling region jumps to whatever minimum the quadratic model points at.
L-BFGS needs only the force (one pass over the springs per iteration, like one short
step), converges orders of magnitude faster than gradient descent on this stiff network,
and with a monotone line search every accepted iterate lowers the energy: starting from
the previous long step's rest state (warm start) it descends in the same basin as the
flower's own damped dynamics (an energy-decreasing gradient flow), which is what keeps it
on the dynamics' branch. Three safeguards make that hold in practice:

* the contraction can be applied gradually (``substeps``): the rest lengths go from the
  previous long step's to the new ones in equal parts, each solved to a looser residual;
* no node moves more than ``max_move_m`` in one iteration (default a quarter of
  ``contact_margin_m - contact_thickness_m``): large rotations are taken in small pieces
  and the candidate (node, face) lists stay valid (they are rebuilt, as in
  :func:`relaxation.relax`, once a node has moved that far since the last build);
* a trial step that would carry any candidate node across a face (the paper's crossing
  test, :func:`collision.resolve_contacts`, run on a scratch copy) is refused and the step
  halved, so no iterate ever has a node through the petal. The base plane z = 0 (the
  receptacle) is kept as a bound, as the integrator's clamp does.

Energy differences are accumulated per spring as 1/2 k (l' - l)(l' + l - 2 L0) with
l' - l from the step itself, so the line search still sees the decrease near a 1e-8 N
residual, where E itself (about 1e-3 J) has no digits left for it.
"""
import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from .collision import (barycentric, build_candidate_pairs, contact_forces, count_crossings,
                        plane_foot, resolve_contacts)
from .config import COLLISION_SCOPES
from .kernels import spring_forces
from .model import relax_short_steps
from .penetration import KUHN_TETS
from .relaxation import SCOPE_NONE, SCOPE_TIPS_FIRST, STAT_STEPS
from .state import update_rest_lengths

# Orientation of the Kuhn tetrahedra of penetration.KUHN_TETS in a right-handed cell: the
# cell's volume is the sum of their volumes times these signs.
_KUHN_PARITY = np.array([1.0, -1.0, -1.0, 1.0, 1.0, -1.0])

# Indices into the statistics array of the kernel.
(_ST_ITERATIONS, _ST_EVALUATIONS, _ST_RESIDUAL, _ST_CONVERGED, _ST_CONTACTS, _ST_REJECTED,
 _ST_REBUILDS, _ST_BASE, _ST_STALLED, _ST_LAST_MOVE, _ST_ENERGY_CHANGE,
 _ST_CROSSINGS, _ST_SWITCHES, _ST_INVERSIONS) = range(14)
_ST_SIZE = 14

_ARMIJO_C1 = 1e-4
_MAX_BACKTRACKS = 40


@dataclass
class QuasiStaticReport:
    """What one equilibrium solve did.

    ``iterations`` accepted L-BFGS steps (summed over substeps), ``residual_n`` [N] the
    largest net force on a free node at the end (springs, gravity, resting contacts; the
    base plane's reaction excluded), ``converged`` whether it is below the requested
    residual, ``wall_s`` [s]. ``evaluations`` force evaluations (line-search trials
    included), ``contacts`` active contact pairs at the end, ``rejected_crossings`` trial
    steps refused because a node would have crossed a face, ``rebuilds`` candidate list
    builds, ``base_contacts`` nodes on the base plane, ``stalled`` the line search found
    no decrease (the residual is then at the floor of float64 for this state),
    ``last_move_m`` [m] the largest node displacement of the last step,
    ``energy_change_j`` [J] the total energy change (negative).
    """

    iterations: int
    residual_n: float
    converged: bool
    wall_s: float
    evaluations: int = 0
    contacts: int = 0
    rejected_crossings: int = 0
    rebuilds: int = 0
    base_contacts: int = 0
    substeps: int = 1
    stalled: bool = False
    last_move_m: float = 0.0
    energy_change_j: float = 0.0
    crossings: int = 0
    switches: int = 0
    inversions: int = 0
    short_steps: int = 0


# ----- kernels ---------------------------------------------------------------------------
@njit(cache=True)
def _spring_delta(x, xt, spring_i, spring_j, spring_k, spring_rest, length, length_t):
    """Elastic energy change [J] from ``x`` to ``xt``; writes the lengths at ``xt``."""
    de = 0.0
    for s in range(spring_i.shape[0]):
        i = spring_i[s]
        j = spring_j[s]
        ax = xt[i, 0] - xt[j, 0]
        ay = xt[i, 1] - xt[j, 1]
        az = xt[i, 2] - xt[j, 2]
        lt = math.sqrt(ax * ax + ay * ay + az * az)
        length_t[s] = lt
        l0 = length[s]
        # d' - d from the displacements, so l' - l keeps its digits for tiny steps.
        bx = (xt[i, 0] - x[i, 0]) - (xt[j, 0] - x[j, 0])
        by = (xt[i, 1] - x[i, 1]) - (xt[j, 1] - x[j, 1])
        bz = (xt[i, 2] - x[i, 2]) - (xt[j, 2] - x[j, 2])
        denom = lt + l0
        if denom <= 0.0:
            continue
        dl = (bx * (2.0 * ax - bx) + by * (2.0 * ay - by) + bz * (2.0 * az - bz)) / denom
        de += 0.5 * spring_k[s] * dl * (lt + l0 - 2.0 * spring_rest[s])
    return de


@njit(cache=True)
def _spring_lengths(x, spring_i, spring_j, out):
    for s in range(spring_i.shape[0]):
        i = spring_i[s]
        j = spring_j[s]
        dx = x[i, 0] - x[j, 0]
        dy = x[i, 1] - x[j, 1]
        dz = x[i, 2] - x[j, 2]
        out[s] = math.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True)
def _contact_overlaps(x, pair_node, pair_tri, triangles, thickness, overlap, inside):
    """Per candidate pair: ``overlap`` [m] = max(0, thickness - |d|) against the face's
    plane, and ``inside`` = 1 when the node's foot lies on the face (the conditions of
    :func:`collision.contact_forces`: the penalty acts only on pairs with both).
    Returns the count of acting pairs."""
    active = 0
    for p in range(pair_node.shape[0]):
        overlap[p] = 0.0
        inside[p] = 0
        i = pair_node[p]
        a = triangles[pair_tri[p], 0]
        b = triangles[pair_tri[p], 1]
        c = triangles[pair_tri[p], 2]
        ok, d, nx, ny, nz, e1x, e1y, e1z, e2x, e2y, e2z, fx, fy, fz = plane_foot(x, i, a, b, c)
        if not ok:
            continue
        overlap[p] = max(0.0, thickness - abs(d))
        ok, u, w = barycentric(e1x, e1y, e1z, e2x, e2y, e2z, fx, fy, fz)
        if not ok or u < 0.0 or w < 0.0 or u + w > 1.0:
            continue
        inside[p] = 1
        if overlap[p] > 0.0:
            active += 1
    return active


@njit(cache=True, inline='always')
def _point_triangle_distance2(x, i, a, b, c):
    """Squared distance [m^2] from node i to the triangle (a, b, c): the closest point by
    regions (Ericson, Real-Time Collision Detection, 5.1.5)."""
    px, py, pz = x[i, 0], x[i, 1], x[i, 2]
    ax, ay, az = x[a, 0], x[a, 1], x[a, 2]
    abx, aby, abz = x[b, 0] - ax, x[b, 1] - ay, x[b, 2] - az
    acx, acy, acz = x[c, 0] - ax, x[c, 1] - ay, x[c, 2] - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        qx, qy, qz = ax, ay, az
    else:
        bpx, bpy, bpz = px - x[b, 0], py - x[b, 1], pz - x[b, 2]
        d3 = abx * bpx + aby * bpy + abz * bpz
        d4 = acx * bpx + acy * bpy + acz * bpz
        cpx, cpy, cpz = px - x[c, 0], py - x[c, 1], pz - x[c, 2]
        d5 = abx * cpx + aby * cpy + abz * cpz
        d6 = acx * cpx + acy * cpy + acz * cpz
        vc = d1 * d4 - d3 * d2
        vb = d5 * d2 - d1 * d6
        va = d3 * d6 - d5 * d4
        if d3 >= 0.0 and d4 <= d3:
            qx, qy, qz = x[b, 0], x[b, 1], x[b, 2]
        elif d6 >= 0.0 and d5 <= d6:
            qx, qy, qz = x[c, 0], x[c, 1], x[c, 2]
        elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
            v = d1 / (d1 - d3)
            qx, qy, qz = ax + v * abx, ay + v * aby, az + v * abz
        elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
            w = d2 / (d2 - d6)
            qx, qy, qz = ax + w * acx, ay + w * acy, az + w * acz
        elif va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
            w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            qx = x[b, 0] + w * (x[c, 0] - x[b, 0])
            qy = x[b, 1] + w * (x[c, 1] - x[b, 1])
            qz = x[b, 2] + w * (x[c, 2] - x[b, 2])
        else:
            total = va + vb + vc
            if total == 0.0:
                return 0.0  # degenerate face: keep the pair
            v = vb / total
            w = vc / total
            qx = ax + abx * v + acx * w
            qy = ay + aby * v + acy * w
            qz = az + abz * v + acz * w
    return (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2


@njit(cache=True)
def _filter_pairs(x, pair_node, pair_tri, triangles, radius):
    """The candidate pairs whose node is within ``radius`` [m] of the triangle itself
    (not only of its bounding box): the box test of the broad phase keeps about ten
    times more. The distance is 1-Lipschitz in the node and in every corner, so a pair
    left out cannot come within ``radius - 2 (node move + corner move)``."""
    keep = np.empty(pair_node.shape[0], dtype=np.bool_)
    r2 = radius * radius
    count = 0
    for p in range(pair_node.shape[0]):
        t = pair_tri[p]
        keep[p] = _point_triangle_distance2(x, pair_node[p], triangles[t, 0],
                                            triangles[t, 1], triangles[t, 2]) <= r2
        if keep[p]:
            count += 1
    pn = np.empty(count, dtype=np.int32)
    pt = np.empty(count, dtype=np.int32)
    k = 0
    for p in range(pair_node.shape[0]):
        if keep[p]:
            pn[k] = pair_node[p]
            pt[k] = pair_tri[p]
            k += 1
    return pn, pt


@njit(cache=True)
def _penalty_energy(overlap, inside, stiffness):
    e = 0.0
    for p in range(overlap.shape[0]):
        if inside[p] and overlap[p] > 0.0:
            e += 0.5 * stiffness * overlap[p] * overlap[p]
    return e


@njit(cache=True)
def _forces(x, spring_i, spring_j, spring_k, spring_rest, gravity_force, pair_node, pair_tri,
            triangles, thickness, stiffness, use_contacts, force):
    """The integrator's force [N] at ``x``: springs, gravity and resting contacts."""
    spring_forces(x, spring_i, spring_j, spring_k, spring_rest, gravity_force, force)
    if use_contacts and pair_node.shape[0] > 0 and stiffness > 0.0:
        return contact_forces(x, force, pair_node, pair_tri, triangles, thickness, stiffness)
    return 0


@njit(cache=True)
def _gather_gradient(force, x, free_nodes, floor_z, g):
    """g = -force on the free nodes, the base plane's reaction removed (a node on the
    plane pushed into it feels no net force down); returns (largest |force| [N], count
    of nodes on the plane)."""
    largest = 0.0
    on_plane = 0
    for n in range(free_nodes.shape[0]):
        i = free_nodes[n]
        fx = force[i, 0]
        fy = force[i, 1]
        fz = force[i, 2]
        if x[i, 2] <= floor_z and fz < 0.0:
            fz = 0.0
            on_plane += 1
        g[3 * n] = -fx
        g[3 * n + 1] = -fy
        g[3 * n + 2] = -fz
        r = fx * fx + fy * fy + fz * fz
        if r > largest:
            largest = r
    return math.sqrt(largest), on_plane


@njit(cache=True)
def _dot(a, b):
    s = 0.0
    for k in range(a.shape[0]):
        s += a[k] * b[k]
    return s


@njit(cache=True, inline='always')
def _tet_volume6(x, a, b, c, d):
    ax, ay, az = x[b, 0] - x[a, 0], x[b, 1] - x[a, 1], x[b, 2] - x[a, 2]
    bx, by, bz = x[c, 0] - x[a, 0], x[c, 1] - x[a, 1], x[c, 2] - x[a, 2]
    cx, cy, cz = x[d, 0] - x[a, 0], x[d, 1] - x[a, 1], x[d, 2] - x[a, 2]
    return ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)


@njit(cache=True)
def _turns_a_cell_inside_out(x, xt, cells, cell_sign):
    """Would the step x -> xt turn a cell inside out: its volume (the oriented sum of its
    six Kuhn tetrahedra) change sign from the bloom's ``cell_sign`` [cell_count]? A sheared cell
    may flip single tetrahedra; a cell whose volume goes through zero passes its own
    faces through its own nodes (never tested, by construction) and swallows neighbouring
    nodes without any face crossing, which is what the static penetration check counts.
    A cell already inside out at x (left so by the dynamics) may stay so."""
    for c in range(cells.shape[0]):
        sign = cell_sign[c]
        after = 0.0
        for t in range(6):
            tet = KUHN_TETS[t]
            after += _KUHN_PARITY[t] * _tet_volume6(xt, cells[c, tet[0]], cells[c, tet[1]],
                                                   cells[c, tet[2]], cells[c, tet[3]])
        if after * sign > 0.0:
            continue
        before = 0.0
        for t in range(6):
            tet = KUHN_TETS[t]
            before += _KUHN_PARITY[t] * _tet_volume6(x, cells[c, tet[0]], cells[c, tet[1]],
                                                   cells[c, tet[2]], cells[c, tet[3]])
        if before * sign <= 0.0:
            continue
        return True
    return False


@njit(cache=True)
def _solve(x, free_nodes, spring_i, spring_j, spring_k, spring_rest, gravity_force,
           triangles, nbr_ptr, nbr_idx, tip_nodes, collision_state, scope, use_axis_window,
           margin, thickness, stiffness, offset, base_z, residual_tol, max_iterations,
           history, max_move, reach_min_fraction, stall_window, cells, tet_sign, audit,
           stats):
    """L-BFGS on the free nodes of ``x`` (in place) to a residual of ``residual_tol`` [N].

    Writes statistics into ``stats`` (see the _ST_* indices)."""
    node_count = x.shape[0]
    nf = free_nodes.shape[0]
    dof = 3 * nf
    m = max(1, history)
    S = np.zeros((m, dof))
    Y = np.zeros((m, dof))
    rho = np.zeros(m)
    alpha_h = np.zeros(m)
    g = np.empty(dof)
    g_new = np.empty(dof)
    q = np.empty(dof)
    force = np.empty_like(x)
    xt = x.copy()
    scratch = x.copy()
    v_scratch = np.zeros_like(x)
    flags = np.zeros(node_count, dtype=np.int8)
    inv_mass = np.zeros(node_count)
    for n in range(nf):
        inv_mass[free_nodes[n]] = 1.0
    x_build = np.empty((nf, 3))
    length = np.empty(spring_i.shape[0])
    length_t = np.empty(spring_i.shape[0])
    floor_z = base_z + offset
    use_contacts = scope != SCOPE_NONE
    # The candidate lists reach ``reach`` [m]: built with a skin of thickness + 4 reach,
    # rebuilt once a node has moved ``reach`` since the build, and no trial moves a node
    # more than ``reach``, so no node and face outside the lists come within the contact
    # thickness (the rule of relaxation.relax). Far from rest the reach is the largest
    # (max_move); near rest the steps are tiny and so is the reach: short lists, rare
    # rebuilds.
    reach_max = max_move
    reach_min = reach_min_fraction * max_move
    reach = reach_max
    moved_since_build = 0.0

    pair_node = np.empty(0, dtype=np.int32)
    pair_tri = np.empty(0, dtype=np.int32)
    overlap = np.empty(0)
    overlap_t = np.empty(0)
    inside = np.empty(0, dtype=np.int8)
    inside_t = np.empty(0, dtype=np.int8)
    need_build = use_contacts
    # Jacobi scale for the first direction: 1 / (largest summed spring constant at a node).
    ksum = np.zeros(node_count)
    for s in range(spring_i.shape[0]):
        ksum[spring_i[s]] += spring_k[s]
        ksum[spring_j[s]] += spring_k[s]
    h0 = 1.0 / max(1e-12, ksum.max() + stiffness)

    _spring_lengths(x, spring_i, spring_j, length)
    stored = 0
    newest = -1
    iterations = 0
    evaluations = 0
    rejected = 0
    inversions = 0
    stalled = False
    last_move = 0.0
    energy_change = 0.0
    residual = math.inf
    on_plane = 0
    fresh = True  # force/gradient must be (re)computed at x
    best_residual = math.inf
    best_at = 0
    while True:
        if need_build:
            candidates = tip_nodes if (scope == SCOPE_TIPS_FIRST and collision_state[0] == 0) \
                else free_nodes
            if stats[_ST_REBUILDS] > 0:
                reach = min(reach_max, max(reach_min, 16.0 * moved_since_build))
            moved_since_build = 0.0
            skin = min(margin, thickness + 4.0 * reach)
            pair_node, pair_tri = build_candidate_pairs(
                x, candidates, triangles, nbr_ptr, nbr_idx, skin, use_axis_window)
            pair_node, pair_tri = _filter_pairs(x, pair_node, pair_tri, triangles, skin)
            overlap = np.zeros(pair_node.shape[0])
            overlap_t = np.zeros(pair_node.shape[0])
            inside = np.zeros(pair_node.shape[0], dtype=np.int8)
            inside_t = np.zeros(pair_node.shape[0], dtype=np.int8)
            for n in range(nf):
                i = free_nodes[n]
                x_build[n, 0] = x[i, 0]
                x_build[n, 1] = x[i, 1]
                x_build[n, 2] = x[i, 2]
            stats[_ST_REBUILDS] += 1
            need_build = False
            fresh = True
        if fresh:
            active = _forces(x, spring_i, spring_j, spring_k, spring_rest, gravity_force,
                             pair_node, pair_tri, triangles, thickness, stiffness,
                             use_contacts, force)
            evaluations += 1
            residual, on_plane = _gather_gradient(force, x, free_nodes, floor_z, g)
            if use_contacts:
                _contact_overlaps(x, pair_node, pair_tri, triangles, thickness, overlap,
                                  inside)
            if active > 0 and collision_state[0] == 0:
                collision_state[0] = 1
                if scope == SCOPE_TIPS_FIRST:
                    need_build = True
                    continue
            fresh = False
        if residual < residual_tol or iterations >= max_iterations:
            break
        # Stagnation: no tenfold drop of the residual in ``stall_window`` iterations that
        # were not limited by the displacement cap (a node chattering across a face edge,
        # where the force field has no zero).
        if residual < 0.1 * best_residual:
            best_residual = residual
            best_at = iterations
        elif stall_window > 0 and iterations - best_at >= stall_window:
            stalled = True
            break
        # Two-loop recursion: q = -H g.
        for k in range(dof):
            q[k] = g[k]
        for c in range(stored):
            idx = (newest - c) % m
            alpha_h[idx] = rho[idx] * _dot(S[idx], q)
            for k in range(dof):
                q[k] -= alpha_h[idx] * Y[idx, k]
        if stored > 0:
            yy = _dot(Y[newest], Y[newest])
            scale = (1.0 / (rho[newest] * yy)) if yy > 0.0 else h0
        else:
            scale = h0
        for k in range(dof):
            q[k] *= scale
        for c in range(stored - 1, -1, -1):
            idx = (newest - c) % m
            beta = rho[idx] * _dot(Y[idx], q)
            for k in range(dof):
                q[k] += S[idx, k] * (alpha_h[idx] - beta)
        # Direction p = -q; nodes on the base plane may not be pushed further into it.
        for n in range(nf):
            i = free_nodes[n]
            if x[i, 2] <= floor_z and q[3 * n + 2] > 0.0:
                q[3 * n + 2] = 0.0
        gp = -_dot(g, q)
        if not gp < 0.0:
            # Not a descent direction (stale curvature): restart from steepest descent.
            stored = 0
            for k in range(dof):
                q[k] = h0 * g[k]
            gp = -_dot(g, q)
            if not gp < 0.0:
                break
        biggest = 0.0
        for n in range(nf):
            r = q[3 * n] ** 2 + q[3 * n + 1] ** 2 + q[3 * n + 2] ** 2
            if r > biggest:
                biggest = r
        biggest = math.sqrt(biggest)
        cap = min(max_move, reach) if use_contacts else max_move
        a = 1.0 if biggest <= cap else cap / biggest
        accepted = False
        switched = False
        restarted = False
        backtracks = 0
        de = 0.0
        while True:
            for n in range(nf):
                i = free_nodes[n]
                xt[i, 0] = x[i, 0] - a * q[3 * n]
                xt[i, 1] = x[i, 1] - a * q[3 * n + 1]
                z = x[i, 2] - a * q[3 * n + 2]
                xt[i, 2] = z if z > floor_z else floor_z
            ok = True
            if use_contacts and pair_node.shape[0] > 0:
                for n in range(nf):
                    i = free_nodes[n]
                    scratch[i, 0] = xt[i, 0]
                    scratch[i, 1] = xt[i, 1]
                    scratch[i, 2] = xt[i, 2]
                if resolve_contacts(x, scratch, v_scratch, pair_node, pair_tri, triangles,
                                    offset, flags, inv_mass) > 0:
                    ok = False
                    rejected += 1
                    if collision_state[0] == 0:
                        collision_state[0] = 1
                        if scope == SCOPE_TIPS_FIRST:
                            need_build = True
            if ok and cells.shape[0] > 0 and _turns_a_cell_inside_out(x, xt, cells,
                                                                       tet_sign):
                ok = False
                inversions += 1
            if ok:
                de = _spring_delta(x, xt, spring_i, spring_j, spring_k, spring_rest, length,
                                   length_t)
                for n in range(nf):
                    i = free_nodes[n]
                    de -= (gravity_force[i, 0] * (xt[i, 0] - x[i, 0])
                           + gravity_force[i, 1] * (xt[i, 1] - x[i, 1])
                           + gravity_force[i, 2] * (xt[i, 2] - x[i, 2]))
                if use_contacts and pair_node.shape[0] > 0:
                    _contact_overlaps(xt, pair_node, pair_tri, triangles, thickness,
                                      overlap_t, inside_t)
                    # A pair whose foot moves onto or off its face switches its penalty on
                    # or off with a jump in energy (the integrator's force field is
                    # discontinuous at face edges). A pair acting at x is counted against
                    # its face's plane at both ends, so the merit agrees with the force at
                    # x to first order; a pair that only starts acting at the trial point
                    # switches on for free, as the damped dynamics let it. Without that
                    # the line search stalls wherever a node rests on a face edge.
                    switched = False
                    for p in range(overlap_t.shape[0]):
                        if inside[p]:
                            de += 0.5 * stiffness * (overlap_t[p] - overlap[p]) * (
                                overlap_t[p] + overlap[p])
                        if inside_t[p] != inside[p] and (overlap_t[p] > 0.0
                                                         or overlap[p] > 0.0):
                            switched = True
                if de <= _ARMIJO_C1 * a * gp:
                    accepted = True
                    break
            if need_build:
                break
            backtracks += 1
            if backtracks > _MAX_BACKTRACKS:
                if restarted or stored == 0:
                    break
                # The quasi-Newton direction found nothing: one try along the gradient.
                restarted = True
                stored = 0
                backtracks = 0
                for k in range(dof):
                    q[k] = h0 * g[k]
                gp = -_dot(g, q)
                biggest = 0.0
                for n in range(nf):
                    r = q[3 * n] ** 2 + q[3 * n + 1] ** 2 + q[3 * n + 2] ** 2
                    if r > biggest:
                        biggest = r
                biggest = math.sqrt(biggest)
                a = 1.0 if biggest <= cap else cap / biggest
                continue
            a *= 0.5
        if need_build and not accepted:
            continue  # the tips-only phase ended: rebuild the lists and try again
        if not accepted:
            stalled = True
            break
        # Accept: new force, curvature pair, history.
        if audit:
            stats[_ST_CROSSINGS] += count_crossings(x, xt, free_nodes, triangles, nbr_ptr,
                                                    nbr_idx)
        active = _forces(xt, spring_i, spring_j, spring_k, spring_rest, gravity_force,
                         pair_node, pair_tri, triangles, thickness, stiffness, use_contacts,
                         force)
        evaluations += 1 + backtracks
        residual, on_plane = _gather_gradient(force, xt, free_nodes, floor_z, g_new)
        nxt = (newest + 1) % m
        sy = 0.0
        yy = 0.0
        move2 = 0.0
        for n in range(nf):
            i = free_nodes[n]
            for d in range(3):
                sk_ = xt[i, d] - x[i, d]
                yk = g_new[3 * n + d] - g[3 * n + d]
                S[nxt, 3 * n + d] = sk_
                Y[nxt, 3 * n + d] = yk
                sy += sk_ * yk
                yy += yk * yk
            mv = ((xt[i, 0] - x[i, 0]) ** 2 + (xt[i, 1] - x[i, 1]) ** 2
                  + (xt[i, 2] - x[i, 2]) ** 2)
            if mv > move2:
                move2 = mv
        # A force jump (a contact switched at a face edge) says nothing about the
        # curvature: that pair is not kept, or it would spoil the quasi-Newton model.
        if switched:
            stats[_ST_SWITCHES] += 1
        if sy > 1e-12 * yy and sy > 0.0 and not switched:
            rho[nxt] = 1.0 / sy
            newest = nxt
            stored = min(stored + 1, m)
        for n in range(nf):
            i = free_nodes[n]
            x[i, 0] = xt[i, 0]
            x[i, 1] = xt[i, 1]
            x[i, 2] = xt[i, 2]
        for s in range(length.shape[0]):
            length[s] = length_t[s]
        for k in range(dof):
            g[k] = g_new[k]
        if use_contacts:
            for p in range(overlap.shape[0]):
                overlap[p] = overlap_t[p]
                inside[p] = inside_t[p]
        energy_change += de
        last_move = math.sqrt(move2)
        iterations += 1
        if last_move >= 0.99 * cap:
            best_at = iterations  # still travelling at the displacement cap: progress
        if active > 0 and collision_state[0] == 0:
            collision_state[0] = 1
            if scope == SCOPE_TIPS_FIRST:
                need_build = True
        if use_contacts and not need_build:
            moved_since_build = max(moved_since_build, last_move)
            if last_move >= 0.99 * cap and reach < reach_max:
                need_build = True  # steps want more room than the lists give
            limit2 = reach * reach
            for n in range(nf):
                if need_build:
                    break
                i = free_nodes[n]
                d2 = ((x[i, 0] - x_build[n, 0]) ** 2 + (x[i, 1] - x_build[n, 1]) ** 2
                      + (x[i, 2] - x_build[n, 2]) ** 2)
                if d2 > limit2:
                    need_build = True
    active_pairs = 0
    if use_contacts and pair_node.shape[0] > 0:
        active_pairs = _contact_overlaps(x, pair_node, pair_tri, triangles, thickness, overlap,
                                         inside)
    stats[_ST_ITERATIONS] += iterations
    stats[_ST_EVALUATIONS] += evaluations
    stats[_ST_RESIDUAL] = residual
    stats[_ST_CONVERGED] = 1.0 if residual < residual_tol else 0.0
    stats[_ST_CONTACTS] = active_pairs
    stats[_ST_REJECTED] += rejected
    stats[_ST_INVERSIONS] += inversions
    stats[_ST_BASE] = on_plane
    stats[_ST_STALLED] = 1.0 if stalled else 0.0
    stats[_ST_LAST_MOVE] = last_move
    stats[_ST_ENERGY_CHANGE] += energy_change
    return stats


# ----- the public API --------------------------------------------------------------------
def default_max_move_m(config):
    """Largest node displacement [m] of one iteration: a quarter of the candidate lists'
    free skin (margin - thickness), so a list stays valid for every trial of a step."""
    return 0.25 * (config.contact_margin_m - config.contact_thickness_m)


def solve_equilibrium(model, state, *, residual_n=1e-8, max_iterations=200000, history=8,
                      start_rest=None, substeps=1, substep_residual_n=None, max_move_m=None,
                      audit=None, reach_min_fraction=1e-3, stall_window=1000,
                      fallback_short_steps=0, keep_cells_oriented=False):
    """Move ``state.positions`` (free nodes, in place) to rest at ``state.spring_rest``.

    ``model`` a :class:`~.model.Model` (read: springs, gravity, collision faces,
    neighbours and tip nodes), ``state`` its :class:`~.state.State` (read: config, rest
    lengths and the moves solved now; written: ``positions``, ``velocities`` (zeroed: the
    rest state is at rest), ``contact_flags`` and the collision state).

    ``residual_n`` [N]: stop once the largest net force on a free node is below it.
    ``max_iterations``: cap on accepted steps over all substeps. ``history``: L-BFGS
    memory. ``start_rest`` [spring_count] m: the rest lengths the current positions rest
    at (the previous long step's); with ``substeps`` > 1 the change to ``state.spring_rest``
    is applied in that many equal parts, each but the last solved to
    ``substep_residual_n`` [N] (default ``max(residual_n, 1e-6)``). ``max_move_m`` [m]
    per-iteration displacement cap (default :func:`default_max_move_m`).

    Returns a :class:`QuasiStaticReport`. Raises FloatingPointError on a non-finite state.
    """
    cfg = state.config
    audit = cfg.audit_crossings if audit is None else audit
    if residual_n <= 0 or not math.isfinite(residual_n):
        raise ValueError(f'residual_n must be finite and > 0 N, got {residual_n!r}')
    if history < 1 or substeps < 1 or max_iterations < 0:
        raise ValueError('history and substeps must be >= 1, max_iterations >= 0')
    start = time.perf_counter()
    active = state.moves.active
    si = np.ascontiguousarray(model.spring_i[active])
    sj = np.ascontiguousarray(model.spring_j[active])
    sk = np.ascontiguousarray(model.spring_k[active])
    target = np.ascontiguousarray(state.spring_rest[active])
    scope = COLLISION_SCOPES[cfg.collision_scope]
    move = default_max_move_m(cfg) if max_move_m is None else float(max_move_m)
    if substeps > 1 and start_rest is None:
        raise ValueError('substeps > 1 needs start_rest (the rest lengths the current '
                         'positions rest at)')
    loose = max(residual_n, 1e-6) if substep_residual_n is None else float(substep_residual_n)
    stats = np.zeros(_ST_SIZE)
    x = state.positions
    if keep_cells_oriented:
        cells, tet_sign = _free_cells(model, state)
    else:
        cells, tet_sign = np.zeros((0, 8), np.int32), np.zeros(0)
    for k in range(1, substeps + 1):
        if k < substeps:
            s0 = np.asarray(start_rest)[active]
            rest = s0 + (target - s0) * (k / substeps)
            tol = loose
        else:
            rest = target
            tol = residual_n
        left = max(0, int(max_iterations - stats[_ST_ITERATIONS]))
        _solve(x, state.moves.free_nodes, si, sj, sk, rest, model.gravity_force,
               model.collision_triangles, model.nbr_ptr, model.nbr_idx, model.tip_nodes,
               state.collision_state, scope, bool(cfg.axis_window), cfg.contact_margin_m,
               cfg.contact_thickness_m, cfg.contact_stiffness, cfg.contact_offset_m, 0.0,
               tol, left, int(history), move, float(reach_min_fraction), int(stall_window),
               cells, tet_sign, bool(audit), stats)
    if not np.all(np.isfinite(x)):
        raise FloatingPointError('the equilibrium solve produced non-finite positions')
    state.velocities[:] = 0.0
    residual = float(stats[_ST_RESIDUAL])
    converged = bool(stats[_ST_CONVERGED])
    short_steps = 0
    if not converged and fallback_short_steps > 0:
        # Where the contact force field has no zero (a node chattering across a face
        # edge) L-BFGS stalls; the paper's dynamics then finish the long step from where
        # it stopped, with their own contact response, to the delta_x that matches the
        # residual (a node moves F tau / c per short step when overdamped).
        delta_x = residual_n * cfg.tau_s / model.damping_c
        relax_stats, _ = relax_short_steps(
            model, cfg, x, state.velocities, state.spring_rest, state.moves.free_nodes,
            delta_x=delta_x, max_steps=int(fallback_short_steps), scope=scope,
            active=active, collision_state=state.collision_state, audit=cfg.audit_crossings)
        if not np.all(np.isfinite(x)):
            raise FloatingPointError('the fallback short steps produced non-finite positions')
        short_steps = int(relax_stats[STAT_STEPS])
        state.velocities[:] = 0.0
        residual = equilibrium_residual(model, state)
        converged = residual < residual_n
    state.contact_flags = contact_flags(model, state)
    return QuasiStaticReport(
        iterations=int(stats[_ST_ITERATIONS]), residual_n=residual,
        converged=converged, wall_s=time.perf_counter() - start, short_steps=short_steps,
        evaluations=int(stats[_ST_EVALUATIONS]), contacts=int(stats[_ST_CONTACTS]),
        rejected_crossings=int(stats[_ST_REJECTED]), rebuilds=int(stats[_ST_REBUILDS]),
        base_contacts=int(stats[_ST_BASE]), substeps=int(substeps),
        stalled=bool(stats[_ST_STALLED]), last_move_m=float(stats[_ST_LAST_MOVE]),
        energy_change_j=float(stats[_ST_ENERGY_CHANGE]), crossings=int(stats[_ST_CROSSINGS]),
        switches=int(stats[_ST_SWITCHES]), inversions=int(stats[_ST_INVERSIONS]))


def _free_cells(model, state):
    """Cells with a free corner and the sign of their volume at the bloom, [k, 8] int32
    and [k] float64."""
    cells = model.topology.cells
    free = ~state.moves.fixed_mask
    cells = np.ascontiguousarray(cells[free[cells].any(axis=1)], dtype=np.int32)
    b = model.bloom_positions
    corners = b[cells[:, KUHN_TETS]]  # [k, 6, 4, 3]
    edges = corners[:, :, 1:, :] - corners[:, :, :1, :]
    cell_sign = np.sign((np.linalg.det(edges) * _KUHN_PARITY).sum(axis=1))
    return cells, np.ascontiguousarray(cell_sign)


def _all_pairs(model, state):
    cfg = state.config
    return build_candidate_pairs(state.positions, state.moves.free_nodes,
                                 model.collision_triangles, model.nbr_ptr, model.nbr_idx,
                                 cfg.contact_margin_m, bool(cfg.axis_window))


def contact_flags(model, state):
    """int8 [node_count]: 1 for nodes in a resting contact (closer than the contact
    thickness to a face), for the published mesh; all 0 when collision is off."""
    cfg = state.config
    flags = np.zeros(model.topology.node_count, dtype=np.int8)
    if cfg.collision_scope == 'none' or cfg.contact_thickness_m <= 0:
        return flags
    pn, pt = _all_pairs(model, state)
    overlap = np.zeros(pn.shape[0])
    inside = np.zeros(pn.shape[0], dtype=np.int8)
    _contact_overlaps(state.positions, pn, pt, model.collision_triangles,
                      cfg.contact_thickness_m, overlap, inside)
    flags[pn[(overlap > 0) & (inside == 1)]] = 1
    return flags


def equilibrium_residual(model, state, *, contacts=True):
    """Largest net force [N] on a free node at ``state.positions``: springs, gravity and
    (with ``contacts`` and collision on) the resting-contact penalty against every face
    within the contact margin, as the integrator would feel it; the base plane's reaction
    excluded. The one residual measure of the benchmark, for either solver."""
    cfg = state.config
    use = contacts and cfg.collision_scope != 'none'
    if use:
        pn, pt = _all_pairs(model, state)
    else:
        pn = pt = np.empty(0, dtype=np.int32)
    x, free = state.positions, state.moves.free_nodes
    force = np.empty_like(x)
    _forces(x, model.spring_i, model.spring_j, model.spring_k, state.spring_rest,
            model.gravity_force, pn, pt, model.collision_triangles, cfg.contact_thickness_m,
            cfg.contact_stiffness, use, force)
    g = np.empty(3 * free.shape[0])
    residual, _ = _gather_gradient(force, x, free,
                                   cfg.contact_offset_m, g)
    return float(residual)


def long_step(model, state, hours=None, *, residual_n=1e-8, substeps=1, **options):
    """One quasi-static long step: advance plant time by ``hours`` [h] (default the
    config's ``long_step_h``), contract the rest lengths to f(t) and solve the new rest
    state, warm-started from the current one, with the contraction in ``substeps`` parts.
    The same as :func:`.simulation.step` with the solver set to quasi-static; other
    keyword ``options`` go to :func:`solve_equilibrium`."""
    dt = state.config.long_step_h if hours is None else float(hours)
    if dt < 0:
        raise ValueError(f'a long step cannot go back in time (hours = {dt})')
    previous = state.spring_rest.copy()
    state.plant_time_h += dt
    update_rest_lengths(model, state)
    return solve_equilibrium(model, state, residual_n=residual_n, start_rest=previous,
                             substeps=substeps, **options)
