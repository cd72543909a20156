"""The changing state of a scene (newton's State): what a long step reads and writes.

A :class:`State` belongs to one :class:`~.model.Model` (several States may share one). It
holds the positions and velocities, the rest lengths now, plant time, the wilt schedule
and the configuration in force (its gammas and solver settings change while running),
which nodes and springs are solved now (the fade's or the opening's :class:`~.model.Moves`)
and what the solvers carry from one long step to the next (collision state, Newton's
candidate lists). :func:`initial_state` makes the start of a day; :mod:`.simulation`'s
solver functions step it. No ROS here.
"""
from dataclasses import dataclass, field

import numpy as np

from . import topology as topo
from .config import SimConfig
from .opening import opening_progress, opening_rest_lengths
from ..parameters import PARAMETERS
from .wilt import WiltSchedule

# Plant times this close to full bloom are full bloom [h] (sums of long steps are not exact).
OPENING_EPS_H = 1e-9
# The configuration a Model is built from and no State of it may differ in: the keys
# read only at start-up (scene, resolution, geometry, mass, springs, bloom shape).
READ_ONLY_KEYS = tuple(spec.name for spec in PARAMETERS
                       if spec.read_only and hasattr(SimConfig, spec.name))


@dataclass(eq=False)
class State:
    """``positions`` [node_count, 3] m (z is the flower axis), ``velocities``
    [node_count, 3] m/s, ``spring_rest`` [spring_count] m (the rest lengths now),
    ``plant_time_h`` [h] (0 at full bloom, negative while the bud opens), ``schedule`` the
    fade's :class:`~.wilt.WiltSchedule`, ``config`` the :class:`~.config.SimConfig` in
    force, ``moves`` what is solved now, ``contact_flags`` [node_count] int8 (1: in contact
    after the last long step), ``collision_state`` (the paper's collision phase, int64 [1])
    and ``newton_carry`` (Newton's candidate lists and shift [N/m], kept between solves)."""

    positions: np.ndarray
    velocities: np.ndarray
    spring_rest: np.ndarray
    plant_time_h: float
    schedule: WiltSchedule
    config: object
    moves: object
    contact_flags: np.ndarray
    collision_state: np.ndarray = field(default_factory=lambda: np.zeros(1, dtype=np.int64))
    newton_carry: tuple = (None, 0.0)
    last_energies_j: object = None   # E [J] after each iteration of the last recorded solve


def initial_state(model, cfg=None):
    """The start of ``model``'s day under ``cfg`` (default the model's configuration):
    the bloom at plant time 0, or with ``start='bud'`` the closed bud at rest at plant
    time -``bloom_duration_h``. Every array is the State's own. Raises ValueError, naming
    the keys, if ``cfg`` differs from the model's in a read-only key (:data:`READ_ONLY_KEYS`):
    the model was built for its own."""
    cfg = model.config if cfg is None else cfg
    differ = [key for key in READ_ONLY_KEYS if getattr(cfg, key) != getattr(model.config, key)]
    if differ:
        raise ValueError('a State must keep its Model\'s read-only keys; ' + ', '.join(
            f'{key} is {getattr(cfg, key)!r}, the model\'s {getattr(model.config, key)!r}'
            for key in differ))
    schedule = WiltSchedule(cfg.gamma_inner, cfg.gamma_outer,
                            fade_duration_h=cfg.fade_duration_h,
                            decay_rate_a=cfg.decay_rate_a, between_weight=cfg.between_weight)
    if cfg.start == 'bud':
        moves, positions = model.opening, model.bud_at_rest(cfg).copy()
        plant_time_h, rest = -float(cfg.bloom_duration_h), model.spring_bud_rest.copy()
    else:
        moves, positions = model.fading, model.bloom_positions.copy()
        plant_time_h, rest = 0.0, model.spring_bloom_rest.copy()
    return State(positions=positions, velocities=np.zeros_like(model.bloom_positions),
                 spring_rest=rest, plant_time_h=plant_time_h, schedule=schedule, config=cfg,
                 moves=moves,
                 contact_flags=np.zeros(model.topology.node_count, dtype=np.int8))


def use_moves(state, moves):
    """Make ``moves`` (the opening's or the fade's) what ``state``'s long steps solve; the
    solvers' carried candidates and collision phase were for the other nodes."""
    if state.moves is not moves:
        state.moves = moves
        state.newton_carry = (None, 0.0)
        state.collision_state = np.zeros(1, dtype=np.int64)


def contraction(state):
    """Current (f_inner, f_outer, f_between) rest-length factors [-] of the fade (1 until
    full bloom)."""
    return state.schedule.factors(max(state.plant_time_h, 0.0))


def update_rest_lengths(model, state):
    """Set ``state.spring_rest`` [m] for its plant time: the opening's lengths before full
    bloom (:func:`.opening.opening_rest_lengths`), the bloom's contracted by f(t) from it
    on (per layer, :mod:`.wilt`)."""
    cfg = state.config
    if state.plant_time_h < 0.0:
        opening_rest_lengths(model.spring_bud_rest, model.spring_bloom_rest,
                             opening_progress(state.plant_time_h, cfg.bloom_duration_h),
                             out=state.spring_rest)
        return
    fi, fo, fb = contraction(state)
    layer = model.topology.spring_layer
    factor = np.where(layer == topo.INNER, fi, np.where(layer == topo.OUTER, fo, fb))
    np.multiply(model.spring_bloom_rest, factor, out=state.spring_rest)
