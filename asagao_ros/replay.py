"""Frames between long steps: a smooth replay of the fade that never shows a crossing.

The fade's states are the rest states of its long steps (0.5 h of plant time apart); a
live node shows ten frames a second of ROS time. Between two rest states A (plant time
t_a) and B (t_b) a frame at plant time t is a point of a path from A to B at the fraction
s = (t - t_a) / (t_b - t_a) of its length (L2 arc length over every node), so a frame at
a long step is the rest state itself, bit for bit. The path, in this order of preference:

* ``straight``: the segment A -> B, where the project's CCD (:func:`contact.ccd_step`, over
  every pair :func:`contact.candidate_pairs` finds along it) proves that no pair comes
  into contact anywhere on it;
* ``solver_path``: otherwise (Newton's rest-state solve, contact on) the polyline through
  the solver's accepted iterates A = x_0, x_1, ..., x_n = B. Every x_k -> x_k+1 is a step
  of its line search, which CCD cut before it was taken (:mod:`asagao_ros.core.newton`),
  so no point of it is in contact; stretches of it are replaced by straight segments
  where CCD proves those free (:func:`simplify`, within a budget of checks), which
  straightens the path without leaving what is proven;
* ``held``: no such path is known (the iterates were not all seen): A is shown until t_b;
* ``unchecked``: the paper's dynamics and
  Newton without contact (barrier stiffness 0) do not keep their states apart, and their
  own rest states may cross: frames are the straight interpolation, nothing is checked.

An edge can only start to pass through a triangle it shares no node with by touching it
first (its end a point of the triangle, or the edge one of the triangle's edges), so a
path on which no vertex-triangle or edge-edge pair touches keeps the exact edge-triangle
count of :func:`asagao_ros.core.audit.self_intersections` at the rest state's 0.

The iterates are seen through Newton's iteration-boundary callback
(``Player(on_iteration=...)``, :func:`asagao_ros.core.newton.solver.solve_rest_state`): an
:class:`IterateRecorder` copies the positions after every accepted iteration and never
asks the solve to stop, so the solve is bit for bit the same; a long step whose copies do
not number its iterations plus one, or do not end at its rest state, is not trusted
(``held``).
"""
import math

import numpy as np

from asagao_ros.core.newton import contact

__all__ = ['STRAIGHT', 'SOLVER_PATH', 'HELD', 'UNCHECKED', 'REST', 'SegmentChecker',
           'IterateRecorder', 'Path', 'simplify', 'frame_times', 'long_step_path']

# What a frame between rest states is (the key 'replay_frame' of its diagnostics).
REST = 'rest_state'
STRAIGHT = 'straight'
SOLVER_PATH = 'solver_path'
HELD = 'held'
UNCHECKED = 'unchecked'

# CCD of a straight segment between two states: as the solver runs it (a pair stops the
# segment once it comes within CCD_MIN_FRACTION of its start distance). Run to the
# segment's end instead (fraction 0), it was measured to step through a contact: the
# flower's 2 h long step, a vertex through a triangle, once the computed distance had
# shrunk to ~1e-13 m, where its round-off lets an advance overshoot.
SEGMENT_MIN_FRACTION = contact.CCD_MIN_FRACTION
SEGMENT_MAX_ITERATIONS = contact.CCD_MAX_ITERATIONS
# CCD checks per long step spent straightening a solver path (:func:`simplify`).
SIMPLIFY_BUDGET = 16

# Plant times closer than this are the same [h] (as the player's TIME_EPS_H).
TIME_EPS_H = 1e-9


class SegmentChecker:
    """Proves straight segments between two states free of contact with the project's CCD.

    ``triangles`` int [t, 3]: the surface; ``d_hat_m`` [m]: the broad phase's reach (the
    pairs that come within it along the segment are the ones checked; any that touches
    does). ``checks`` and ``wall_s`` count what it did.
    """

    def __init__(self, triangles, d_hat_m):
        self.mesh = contact.surface_mesh(triangles)
        self.d_hat = float(d_hat_m)
        self.checks = 0

    def free(self, a, b):
        """True if no vertex-triangle or edge-edge pair of the surface (sharing no node)
        touches anywhere on a -> b ([node_count, 3] m each); False if CCD cannot prove it
        (conservative: a free segment may be refused, a touching one never passes)."""
        self.checks += 1
        dx = np.ascontiguousarray(b - a)
        a = np.ascontiguousarray(a)
        # Pairs of nodes that do not move keep their distance (> 0 at a rest state).
        moving = np.any(dx != 0.0, axis=1)
        if not moving.any():
            return True
        vertices, edges, triangles = self.mesh
        pt, ee = contact.candidate_pairs(a, dx, self.mesh, moving, self.d_hat)
        pt, ee = contact.reachable_pairs(a, dx, pt, ee, self.mesh, self.d_hat)
        alpha = contact.ccd_step(a, dx, pt, ee, vertices, edges, triangles,
                                 SEGMENT_MIN_FRACTION, SEGMENT_MAX_ITERATIONS)
        return alpha >= 1.0


class IterateRecorder:
    """Newton's iteration-boundary callback for a :class:`~asagao_ros.core.player.Player`:
    copies ``positions`` (the array the solve moves in place) after every accepted
    iteration of the long step begun by :meth:`start`. It never ends a solve."""

    def __init__(self, positions):
        self.positions = positions
        self.iterates = None

    def start(self):
        """A long step begins here: its first point is the current state."""
        self.iterates = [self.positions.copy()]

    def __call__(self):
        if self.iterates is not None:
            self.iterates.append(self.positions.copy())
        return False

    def take(self, iterations, end):
        """The long step's iterates [x_0, ..., x_n] if there are ``iterations`` + 1 of them
        ending at ``end`` (its rest state), else None; the recorder then waits for the
        next :meth:`start`."""
        points, self.iterates = self.iterates, None
        if points is None or len(points) != iterations + 1 or \
                not np.array_equal(points[-1], end):
            return None
        return points


class Path:
    """A polyline of states ``points`` ([node_count, 3] m each), walked by L2 arc length."""

    def __init__(self, points):
        if not points:
            raise ValueError('a path needs at least one state')
        self.points = points
        lengths = [float(np.linalg.norm(b - a)) for a, b in zip(points, points[1:])]
        self.cumulative = np.concatenate([[0.0], np.cumsum(lengths)])

    @property
    def length(self):
        """Arc length [m] (L2 over every node's coordinates)."""
        return float(self.cumulative[-1])

    def at(self, fraction):
        """(positions, segment index): the state ``fraction`` [0, 1] of the way along.
        The ends are the first and last points themselves (not copies of sums)."""
        if fraction <= 0.0 or len(self.points) == 1:
            return self.points[0], 0
        if fraction >= 1.0:
            return self.points[-1], len(self.points) - 2
        total = self.length
        if total <= 0.0:
            return self.points[0], 0
        where = fraction * total
        k = int(np.searchsorted(self.cumulative, where, side='right')) - 1
        k = min(max(k, 0), len(self.points) - 2)
        span = self.cumulative[k + 1] - self.cumulative[k]
        u = 0.0 if span <= 0.0 else (where - self.cumulative[k]) / span
        a, b = self.points[k], self.points[k + 1]
        return a + u * (b - a), k


def simplify(points, checker, budget=SIMPLIFY_BUDGET):
    """Indices into ``points`` (trusted consecutive links) of a coarser polyline whose every
    link is a trusted one or a straight segment ``checker`` proves free. Bisects: a link
    i -> j that fails is split at its middle index; once ``budget`` checks are spent, the
    rest keeps every point. Returns (indices, checks spent)."""
    n = len(points) - 1
    if n <= 1:
        return list(range(n + 1)), 0
    keep = {0, n}
    spent = 0
    stack = [(0, n)]
    while stack:
        i, j = stack.pop()
        if j - i <= 1:
            continue
        if spent < budget:
            spent += 1
            if checker.free(points[i], points[j]):
                continue
            m = (i + j) // 2
            keep.add(m)
            stack.append((m, j))
            stack.append((i, m))
        else:
            keep.update(range(i + 1, j))
    return sorted(keep), spent


def frame_times(t_a, t_b, origin_h, frame_h):
    """Plant times [h] of the live frames strictly between ``t_a`` and ``t_b``: the grid
    ``origin_h + k frame_h`` (k whole), those within TIME_EPS_H of either end left out
    (the rest state's own frame stands there)."""
    if not (frame_h > 0 and math.isfinite(frame_h)):
        raise ValueError(f'frame spacing must be finite and > 0 h, got {frame_h!r}')
    first = math.floor((t_a - origin_h) / frame_h) + 1
    out = []
    k = first
    while True:
        t = origin_h + k * frame_h
        if t >= t_b - TIME_EPS_H:
            break
        if t > t_a + TIME_EPS_H:
            out.append(t)
        k += 1
    return out


def long_step_path(a, b, iterates, checker, *, checked, budget=SIMPLIFY_BUDGET):
    """(kind, Path, iterate index of each path point or None) from rest state ``a`` to
    ``b`` ([node_count, 3] m): see the module docstring. ``iterates``: the long step's
    accepted Newton iterates from ``a`` to ``b`` (:meth:`IterateRecorder.take`; None:
    not seen whole, or not a Newton solve); ``checked``: False where nothing keeps
    states apart (``unchecked``)."""
    if not checked:
        return UNCHECKED, Path([a, b]), None
    if checker.free(a, b):
        return STRAIGHT, Path([a, b]), None
    if iterates is None or not np.array_equal(iterates[0], a) or \
            not np.array_equal(iterates[-1], b):
        return HELD, Path([a]), None
    keep, _ = simplify(iterates, checker, budget)
    return SOLVER_PATH, Path([iterates[i] for i in keep]), keep
