"""The stability loop of one long step (paper 2.4 (3)-(6), Fig. 5), fused in one kernel.

Short steps of length tau run until every free node moved less than ``delta_x`` [m] in one
step (the paper's stability rule), or until ``max_steps`` (a hard cap, reported, so nothing
hangs). Each step: forces, exact exponential update, collision response, base plane.
The displacement that decides stability is measured after the contact response, so a
node resting on a face (pushed in, put back) counts only its sliding, and settles.
"""
import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .collision import (any_crossing, build_candidate_pairs, clamp_to_base_plane,
                        contact_forces, count_crossings, near_pairs, pair_distance_bounds,
                        resolve_contacts)
from .integrator import integrate
from ..scene.config import SCOPE_NONE, SCOPE_TIPS_FIRST
from ..scene.springs import spring_forces

# How much farther [m] than a node has moved since the list build its near pairs reach:
# each refresh is a pass over the candidates, a larger reach keeps more of them.
NEAR_SKIN_M = 5e-5

# Indices into the persistent int64 collision state array.
STATE_CONTACT_SEEN = 0  # 1 once any node touched a face: the tip-only phase is over

# Indices into the float64 statistics array returned by relax().
STAT_STEPS, STAT_SETTLED, STAT_CONTACTS, STAT_CROSSINGS, STAT_REBUILDS, STAT_LAST_MOVE, \
    STAT_BASE_CONTACTS = range(7)
STAT_SIZE = 7



class Springs(NamedTuple):
    """The springs a relaxation steps: endpoints ``i``, ``j`` int32 [s], stiffness ``k``
    [N/m] and rest length ``rest`` [m], float64 [s]."""
    i: np.ndarray
    j: np.ndarray
    k: np.ndarray
    rest: np.ndarray


class Nodes(NamedTuple):
    """The nodes a relaxation moves and how one short step moves them: ``free`` int32
    [f] (the others stay put), ``gravity_force`` [node_count, 3] N (m g), ``inv_mass``
    [node_count] 1/kg (0 for fixed nodes; the contact response's weights) and the exact
    integrator's coefficients ``decay``, ``drift``, ``gain``, ``vgain`` [node_count]
    (:func:`.integrator.integrator_coefficients`)."""
    free: np.ndarray
    gravity_force: np.ndarray
    inv_mass: np.ndarray
    decay: np.ndarray
    drift: np.ndarray
    gain: np.ndarray
    vgain: np.ndarray


class Collision(NamedTuple):
    """The node-face collision of a relaxation: ``scope`` (SCOPE_*), ``use_axis_window``
    (the paper's broad phase, else a grid), the faces ``triangles`` int32 [t, 3], the node
    neighbour lists ``nbr_ptr``/``nbr_idx``, ``tip_nodes`` int32 (the candidates of the
    tips-first phase), the candidate skin ``margin`` [m], the resting ``offset`` [m], the
    base plane ``base_z`` [m], and the resting contacts' ``thickness`` [m] and
    ``stiffness`` [N/m] (0: none)."""
    scope: int
    use_axis_window: bool
    triangles: np.ndarray
    nbr_ptr: np.ndarray
    nbr_idx: np.ndarray
    tip_nodes: np.ndarray
    margin: float
    offset: float
    base_z: float
    thickness: float
    stiffness: float


class Workspace(NamedTuple):
    """What a relaxation writes besides x and v, each [node_count, 3] m unless said:
    ``x_start`` (each step's start), ``x_build`` (where the candidates were built),
    ``force`` [N], ``contact_flags`` int8 [node_count] (1 for nodes in contact) and
    ``collision_state`` int64 [1] (STATE_*, kept across calls). The fixed nodes' rows
    of x_start and x_build must hold their positions: only the free ones are refreshed."""
    x_start: np.ndarray
    x_build: np.ndarray
    force: np.ndarray
    contact_flags: np.ndarray
    collision_state: np.ndarray


@njit(cache=True)
def relax(x, v, springs, nodes, collision, work, delta_x, max_steps, audit):
    """Run short steps until stable or ``max_steps``; positions/velocities change in place.

    ``springs`` :class:`Springs`, ``nodes`` :class:`Nodes`, ``collision``
    :class:`Collision`, ``work`` :class:`Workspace`; ``delta_x`` [m] the stability rule;
    ``audit``: count the crossings left unresolved (a full pass over every face, slow).
    Returns a float64 array of STAT_SIZE: steps taken, settled (1/0), node contacts
    resolved, audited crossings left unresolved (only counted when ``audit``), candidate
    list rebuilds, the last step's largest displacement [m], base-plane contacts.
    """
    # The bundles' fields under the names the loop reads (tuple fields, no copies).
    spring_i, spring_j, spring_k, spring_rest = springs
    free_nodes, gravity_force, inv_mass, decay, drift, gain, vgain = nodes
    (scope, use_axis_window, triangles, nbr_ptr, nbr_idx, tip_nodes, margin, offset,
     base_z, contact_thickness, contact_stiffness) = collision
    x_start, x_build, force, contact_flags, collision_state = work
    stats = np.zeros(STAT_SIZE)
    pair_node = np.empty(0, dtype=np.int32)
    pair_tri = np.empty(0, dtype=np.int32)
    pair_bound = np.empty(0)
    # The near pairs: the candidates that can act while every node j stays within
    # node_reach[j] [m] of x_build. Each step runs the contact forces and the crossing
    # test on them alone, and the full crossing response only if they show a crossing.
    near_node = pair_node
    near_tri = pair_tri
    need_near = True
    node_reach = np.zeros(x.shape[0])   # 0 for the fixed nodes: they never move
    # Per node, its squared move [m^2] from x_build at the step's start and end.
    move_start2 = np.zeros(x.shape[0])
    move_end2 = np.zeros(x.shape[0])
    step_move2 = np.zeros(x.shape[0])   # per node, its squared move in the step
    moved2 = 0.0    # the largest squared move [m^2] of a free node since the list build
    need_build = scope != SCOPE_NONE
    # Rebuild once a node has moved (margin - thickness) / 2: until then no node and face
    # outside the lists can have come within the contact thickness of each other.
    half_margin2 = 0.25 * (margin - contact_thickness) ** 2
    largest = math.inf
    steps = 0
    while steps < max_steps:
        if need_build:
            candidates = tip_nodes if (scope == SCOPE_TIPS_FIRST and collision_state[0] == 0) \
                else free_nodes
            pair_node, pair_tri = build_candidate_pairs(
                x, candidates, triangles, nbr_ptr, nbr_idx, margin, use_axis_window)
            for n in range(free_nodes.shape[0]):
                i = free_nodes[n]
                x_build[i, 0] = x[i, 0]
                x_build[i, 1] = x[i, 1]
                x_build[i, 2] = x[i, 2]
            stats[STAT_REBUILDS] += 1
            need_build = False
            pair_bound = pair_distance_bounds(x, pair_node, pair_tri, triangles)
            moved2 = 0.0
            move_start2[:] = 0.0
            need_near = True
        for n in range(free_nodes.shape[0]):
            i = free_nodes[n]
            x_start[i, 0] = x[i, 0]
            x_start[i, 1] = x[i, 1]
            x_start[i, 2] = x[i, 2]
        spring_forces(x, spring_i, spring_j, spring_k, spring_rest, gravity_force, force)
        colliding = scope != SCOPE_NONE and pair_node.shape[0] > 0
        if colliding and (need_near or _beyond(move_start2, node_reach, free_nodes)):
            _set_reach(node_reach, move_start2, move_start2, free_nodes)
            near_node, near_tri = near_pairs(pair_node, pair_tri, pair_bound, node_reach,
                                             triangles, contact_thickness)
            need_near = False
        if colliding and contact_stiffness > 0.0:
            resting = contact_forces(x, force, near_node, near_tri, triangles,
                                     contact_thickness, contact_stiffness)
            if resting > 0 and collision_state[0] == 0:
                collision_state[0] = 1
                if scope == SCOPE_TIPS_FIRST:
                    need_build = True
        largest = integrate(x, v, force, free_nodes, decay, drift, gain, vgain)
        # The base plane first, so that the face response has the last word.
        base = clamp_to_base_plane(x, v, free_nodes, base_z, offset)
        stats[STAT_BASE_CONTACTS] += base
        touched = 0
        if colliding:
            moved2 = _moves2(x, x_build, free_nodes, move_end2)
            if _beyond(move_end2, node_reach, free_nodes):
                _set_reach(node_reach, move_start2, move_end2, free_nodes)
                near_node, near_tri = near_pairs(pair_node, pair_tri, pair_bound, node_reach,
                                                 triangles, contact_thickness)
        # No near pair crossed: then no candidate did, and the response would move nothing.
        if colliding and any_crossing(x_start, x, near_node, near_tri, triangles):
            # A node put back on one face can still be across a neighbouring one (a fold,
            # a shared edge): a few passes settle that.
            for _ in range(3):
                moved = resolve_contacts(x_start, x, v, pair_node, pair_tri, triangles,
                                         offset, contact_flags, inv_mass)
                touched += moved
                if moved == 0:
                    break
            if touched > 0:
                stats[STAT_CONTACTS] += touched
                if collision_state[0] == 0:
                    collision_state[0] = 1
                    if scope == SCOPE_TIPS_FIRST:
                        need_build = True  # from now on every free node is a candidate
        if audit:
            stats[STAT_CROSSINGS] += count_crossings(x_start, x, free_nodes, triangles,
                                                     nbr_ptr, nbr_idx)
        if touched > 0 or base > 0:
            largest = math.sqrt(_moves2(x, x_start, free_nodes, step_move2))
        steps += 1
        if not math.isfinite(largest):
            break
        if largest < delta_x:
            stats[STAT_SETTLED] = 1.0
            break
        if scope != SCOPE_NONE and not need_build:
            if touched > 0 or not colliding:
                moved2 = _moves2(x, x_build, free_nodes, move_end2)
            if moved2 > half_margin2:
                need_build = True
        # This step's end is the next one's start.
        move_start2, move_end2 = move_end2, move_start2
    stats[STAT_STEPS] = steps
    stats[STAT_LAST_MOVE] = largest
    return stats


@njit(cache=True)
def _moves2(x, x_ref, nodes, move2):
    """Each node's squared distance [m^2] from ``x_ref`` into ``move2``; the largest."""
    largest2 = 0.0
    for n in range(nodes.shape[0]):
        i = nodes[n]
        d2 = ((x[i, 0] - x_ref[i, 0]) ** 2 + (x[i, 1] - x_ref[i, 1]) ** 2
              + (x[i, 2] - x_ref[i, 2]) ** 2)
        move2[i] = d2
        largest2 = max(largest2, d2)
    return largest2


@njit(cache=True)
def _beyond(move2, node_reach, nodes):
    """Has some node moved farther than its reach?"""
    for n in range(nodes.shape[0]):
        i = nodes[n]
        if move2[i] > node_reach[i] * node_reach[i]:
            return True
    return False


@njit(cache=True)
def _set_reach(node_reach, move_a2, move_b2, nodes):
    """Each node's reach: the larger of two squared moves' root, plus NEAR_SKIN_M."""
    for n in range(nodes.shape[0]):
        i = nodes[n]
        node_reach[i] = math.sqrt(max(move_a2[i], move_b2[i])) + NEAR_SKIN_M
