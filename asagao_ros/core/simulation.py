"""A scene's long steps: the paper's wilting procedure (2.4, Fig. 5), newton-style.

A static :class:`~.model.Model` (:func:`~.model.build_model`), a changing
:class:`~.state.State` (:func:`~.state.initial_state`) and solver functions over the two:
:func:`step` advances plant time by one long step (0.5 h by default), contracts the rest
lengths to f(t) and brings the scene to rest with the configured solver
(:func:`newton_solve`, :func:`dynamics_relax`). With
``start='bud'`` plant time starts at the closed bud, ``-bloom_duration_h``, and the long
steps before full bloom open it (:mod:`.opening`).

:class:`Simulation` holds one Model and one State and is what the node, the renderer, the
garden and the benches use: ``Simulation(SimConfig(...))`` builds the scene at its start,
``long_step()`` steps it, the measures (energy, residual, the audit's counts, curl) read
it. Arrays in, arrays out; no ROS here.
"""
import math
import time
from dataclasses import dataclass

import numpy as np

from . import audit
from .newton import solver as newton
from .parameters import LIVE, PARAMETERS_BY_NAME
from .scene.config import COLLISION_SCOPES, PART_OF, SOLVERS, SimConfig  # noqa: F401 (warmup)
from .dynamics.collision import build_candidate_pairs, contact_forces
from .scene.springs import spring_energy, spring_forces
from .model import build_model, check_run, newton_options, relax_short_steps, tau_bound_s
from .scene.opening import opening_colour_level, opening_progress
from .audit.penetration import count_embedded_nodes
from .dynamics.relaxation import (STAT_BASE_CONTACTS, STAT_CONTACTS, STAT_CROSSINGS,
                                  STAT_LAST_MOVE, STAT_REBUILDS, STAT_SETTLED, STAT_STEPS)
from .scene.state import (OPENING_EPS_H, contraction, initial_state, update_rest_lengths,
                          use_moves)


@dataclass
class LongStepReport:
    """What one long step did. Times in hours [h] and seconds [s]."""

    hours: float
    short_steps: int
    settled: bool
    hit_cap: bool
    contacts: int
    crossings: int
    base_contacts: int
    last_move_m: float
    wall_s: float
    rebuilds: int = 0
    residual_n: float = math.nan  # [N] largest net force at the end (newton)
    stalled: bool = False         # the solver could lower the energy no further (round-off)
    expansions: int = 0           # newton: full steps it doubled on (newton.solver._expanded_step)


# ----- solver functions: (model, state) -----------------------------------------------------
def default_long_step_h(state):
    """Plant time [h] of ``state``'s next long step: ``long_step_h``, or while the bud
    opens ``opening_long_step_h``, ending at full bloom at the latest. The opening changes
    rest lengths faster than the fade, and Newton needs the smaller steps there: the
    flower's middle 0.5 h of it took 107 iterations in one long step, 24 in four."""
    cfg = state.config
    if state.plant_time_h < -OPENING_EPS_H:
        return min(float(cfg.opening_long_step_h), -state.plant_time_h)
    return float(cfg.long_step_h)


def step(model, state, hours=None, *, max_short_steps=None, on_iteration=None):
    """Advance ``state``'s plant time by ``hours`` [h] (default :func:`default_long_step_h`),
    contract, and bring the scene to rest with the configured ``solver``: Newton until the
    largest net force is below ``residual_tolerance_n``, the paper's short steps until
    every node moves less than ``delta_x_m``.
    ``max_short_steps`` (default the config's) caps the short steps or solver iterations.
    ``on_iteration``: Newton's iteration-boundary callback (:func:`newton_solve`); the
    other solvers run their iterations in one call and do not call it.

    Returns a :class:`LongStepReport`. A non-finite state raises FloatingPointError.
    """
    cfg = state.config
    dt = default_long_step_h(state) if hours is None else float(hours)
    if dt < 0:
        raise ValueError(f'a long step cannot go back in time (hours = {dt})')
    state.plant_time_h += dt
    # A long step that ends at full bloom still opens (the lower half comes to the
    # bloom's rest); the fade holds the lower half where the opening left it.
    opening = cfg.start == 'bud' and state.plant_time_h <= OPENING_EPS_H
    use_moves(state, model.opening if opening else model.fading)
    update_rest_lengths(model, state)
    return SOLVER_STEPS[cfg.solver](model, state, max_short_steps=max_short_steps,
                                    continuing=dt == 0.0, on_iteration=on_iteration)


def newton_solve(model, state, *, max_iterations=None, residual_tolerance_n=None,
                 record_energy=False, continuing=False, on_iteration=None):
    """Solve the rest state at ``state``'s rest lengths by Newton
    (:func:`newton.solve_rest_state`), warm-started from its positions; a capped solve
    continues where it stopped on the next call. ``short_steps`` of the report counts
    Newton iterations. ``record_energy`` keeps E after each iteration in
    ``state.last_energies_j`` [J]. The candidate lists carry over between calls (while
    d_hat stays); the shift too when ``continuing`` the same long step.
    ``on_iteration`` is called after every iteration; a true return ends the solve there
    (:func:`newton.solve_rest_state`), a capped solve that the next call continues."""
    cfg = state.config
    lists, mu = state.newton_carry
    if lists is not None and lists.d_hat != cfg.barrier_distance_m:
        lists = None
    if not continuing:
        mu = 0.0
    cap = cfg.max_short_steps if max_iterations is None else int(max_iterations)
    tol = cfg.residual_tolerance_n if residual_tolerance_n is None else residual_tolerance_n
    active = state.moves.active
    report = newton.solve_rest_state(
        state.positions, state.moves.rest_problem, model.spring_i[active],
        model.spring_j[active], model.spring_k[active], state.spring_rest[active],
        model.gravity_force, residual_tolerance_n=tol, max_iterations=cap,
        record_energy=record_energy, lists=lists, mu=mu, on_iteration=on_iteration,
        **newton_options(cfg))
    state.newton_carry = (report.lists, report.mu)
    state.velocities[:] = 0.0
    state.contact_flags = np.zeros(model.topology.node_count, dtype=np.int8)
    state.contact_flags[report.contact_nodes] = 1
    state.last_energies_j = report.energies_j
    return LongStepReport(
        hours=state.plant_time_h, short_steps=report.iterations, settled=report.converged,
        hit_cap=not report.converged and report.iterations >= cap,
        contacts=report.contacts, crossings=0, base_contacts=0,
        last_move_m=report.last_move_m, wall_s=report.wall_s,
        residual_n=report.residual_n, stalled=report.stalled, expansions=report.expansions)


def _newton_step(model, state, *, max_short_steps, continuing, on_iteration):
    return newton_solve(model, state, max_iterations=max_short_steps, continuing=continuing,
                        on_iteration=on_iteration)


def _dynamics_step(model, state, *, max_short_steps, continuing, on_iteration):
    # The short steps run in one kernel call: no iteration boundary to call back at, and
    # nothing carried that a continued long step would treat differently.
    return dynamics_relax(model, state, max_short_steps=max_short_steps)


#: How a long step reaches rest, by ``solver`` (its keys are the parameter's choices,
#: :data:`.scene.config.SOLVERS`): ``f(model, state, *, max_short_steps, continuing,
#: on_iteration)`` -> :class:`LongStepReport`.
SOLVER_STEPS = {'newton': _newton_step, 'dynamics': _dynamics_step}


def equilibrium_residual(model, state, *, contacts=True):
    """Largest net force [N] on a free node at ``state.positions``, with the forces the
    paper's short steps integrate: springs, gravity and (with ``contacts`` and collision
    on) the resting-contact push of every face within the contact margin
    (:func:`.collision.contact_forces`); a node on the base plane pushed into it feels
    no net force down. The one residual measure of the benches, for either solver."""
    cfg = state.config
    x, free = state.positions, state.moves.free_nodes
    force = np.empty_like(x)
    spring_forces(x, model.spring_i, model.spring_j, model.spring_k, state.spring_rest,
                  model.gravity_force, force)
    if contacts and cfg.collision_scope != 'none' and cfg.contact_stiffness > 0.0:
        pn, pt = build_candidate_pairs(x, free, model.collision_triangles, model.nbr_ptr,
                                       model.nbr_idx, cfg.contact_margin_m,
                                       bool(cfg.axis_window))
        if pn.shape[0]:
            contact_forces(x, force, pn, pt, model.collision_triangles,
                           cfg.contact_thickness_m, cfg.contact_stiffness)
    f = force[free]
    # The base plane's reaction: what pushes a node on it downward is held by the plane.
    on_plane = (x[free, 2] <= cfg.contact_offset_m) & (f[:, 2] < 0.0)
    f[on_plane, 2] = 0.0
    if f.shape[0] == 0:
        return 0.0
    return float(np.sqrt(np.max(f[:, 0] * f[:, 0] + f[:, 1] * f[:, 1] + f[:, 2] * f[:, 2])))


def dynamics_relax(model, state, *, max_short_steps=None, delta_x_m=None):
    """The paper's short steps at ``state``'s rest lengths until every node moves less
    than ``delta_x_m`` [m] (default the config's) in one step, or the cap."""
    cfg = state.config
    cap = cfg.max_short_steps if max_short_steps is None else int(max_short_steps)
    start = time.perf_counter()
    stats, flags = relax_short_steps(
        model, cfg, state.positions, state.velocities, state.spring_rest,
        state.moves.free_nodes, delta_x=cfg.delta_x_m if delta_x_m is None else delta_x_m,
        max_steps=cap, scope=COLLISION_SCOPES[cfg.collision_scope],
        active=state.moves.active, collision_state=state.collision_state,
        audit=cfg.audit_crossings)
    wall = time.perf_counter() - start
    state.contact_flags = flags
    if not np.all(np.isfinite(state.positions)):
        raise FloatingPointError('the simulation diverged (non-finite positions); '
                                 f'tau_s = {cfg.tau_s} s, bound {model.tau_max_s:.4g} s')
    steps = int(stats[STAT_STEPS])
    settled = bool(stats[STAT_SETTLED])
    return LongStepReport(
        hours=state.plant_time_h, short_steps=steps, settled=settled,
        hit_cap=not settled and steps >= cap, contacts=int(stats[STAT_CONTACTS]),
        crossings=int(stats[STAT_CROSSINGS]), base_contacts=int(stats[STAT_BASE_CONTACTS]),
        last_move_m=float(stats[STAT_LAST_MOVE]), wall_s=wall,
        rebuilds=int(stats[STAT_REBUILDS]))


# ----- one Model and one State ------------------------------------------------------------
def _forward(path, name, doc, writable=False):
    """A property reading (and with ``writable`` setting) ``self.<path>.<name>``."""
    def owner(self):
        obj = self
        for part in path.split('.'):
            obj = getattr(obj, part)
        return obj

    def get(self):
        return getattr(owner(self), name)

    def put(self, value):
        setattr(owner(self), name, value)
    return property(get, put if writable else None, doc=doc)


class Simulation:
    """One scene at some plant time: a :class:`~.model.Model` (``model``) and its
    :class:`~.state.State` (``state``).

    ``Simulation(config)`` builds the model of ``config`` (default :class:`SimConfig`) and
    its start; ``Simulation(model=m)`` starts a new day on an existing model (the garden's
    flowers share one), under ``config`` if given (its read-only keys must be the
    model's, else ValueError names them). The model's arrays (``topology``, ``spring_i``, ``bloom_positions``, ...) and
    the state's (``positions`` [node_count, 3] m, ``velocities`` [node_count, 3] m/s,
    ``plant_time_h`` [h], ``spring_rest``, ``config``, ...) read as attributes.
    """

    def __init__(self, config=None, *, model=None):
        if model is None:
            model = build_model(config or SimConfig())
        elif config is not None:
            check_run(model, config)    # e.g. the paper's short steps on a newton model
        self.model = model
        self.state = initial_state(model, config)

    def reset(self):
        """Back to the start with the configured gammas: the bloom at plant time 0, or
        with ``start='bud'`` the closed bud at plant time -``bloom_duration_h``."""
        self.state = initial_state(self.model, self.config)

    # ----- the opening (start='bud') ----------------------------------------------
    @property
    def phase(self):
        """'opening' before full bloom (plant time < 0), 'fading' from it on."""
        return 'opening' if self.plant_time_h < -OPENING_EPS_H else 'fading'

    def opening_progress(self):
        """How far the flower has opened, g [0, 1] (:func:`opening.opening_progress`)."""
        return opening_progress(self.plant_time_h, self.config.bloom_duration_h)

    def default_long_step_h(self):
        """Plant time [h] of the next long step (:func:`default_long_step_h`)."""
        return default_long_step_h(self.state)

    # ----- the fade's gammas ------------------------------------------------------
    def contraction(self):
        """Current (f_inner, f_outer, f_between) rest-length factors [-] of the fade
        (1 until full bloom)."""
        return contraction(self.state)

    @staticmethod
    def _gammas(gamma_inner, gamma_outer):
        return {name: float(value) for name, value in
                (('gamma_inner', gamma_inner), ('gamma_outer', gamma_outer))
                if value is not None}

    def tau_bound_s(self, *, gamma_inner=None, gamma_outer=None):
        """The largest stable short step [s] of the paper's integrator for the scene at
        these contraction limits (default: the configured ones); :func:`.model.tau_bound_s`.
        Changes nothing."""
        return tau_bound_s(self.model,
                           self.config.replace(**self._gammas(gamma_inner, gamma_outer)))

    # ----- a live change: one check, one apply --------------------------------------
    def check(self, config=None, **changes):
        """The configuration with ``changes`` (on ``config``, default the one in force),
        checked for this scene: ValueError with the reason (:func:`.model.check_run`: the
        table's ranges, the rules between fields, the short step's bound where the paper's
        dynamics run). Changes nothing of the state; returns the checked configuration."""
        cfg = (self.config if config is None else config).replace(**changes)
        check_run(self.model, cfg)
        return cfg

    def apply(self, **changes):
        """Run on with ``changes`` of live fields (checked beforehand, :meth:`check`): a
        contraction limit continuously (the rest lengths go on without a jump), a solver's
        or the player's option from the next call that reads it. ValueError for a field
        that is not live (those take a rebuild: a new Simulation)."""
        unknown = [name for name in changes if name not in PART_OF]
        if unknown:
            raise ValueError(f'no configuration field {", ".join(unknown)}')
        fixed = [name for name in changes if PARAMETERS_BY_NAME[name].apply != LIVE]
        if fixed:
            raise ValueError(f'{", ".join(fixed)} cannot change while running; build a '
                             'new Simulation')
        old = self.config
        self.state.config = old.replace(**changes)
        # The control part lives on in the wilt schedule too; the options are read from
        # the configuration by the next call.
        gammas = {name: value for name, value in changes.items()
                  if PART_OF[name] == 'control' and value != getattr(old, name)}
        if gammas:
            # Before full bloom the fade has not begun: its curve starts at 0 either way.
            self.schedule.set_gammas(max(self.plant_time_h, 0.0), **gammas)

    def check_gammas(self, *, gamma_inner=None, gamma_outer=None):
        """Raise ValueError with the reason unless these contraction limits are valid and,
        under the paper's dynamics, keep the configured tau stable (:meth:`check`).
        Changes nothing."""
        self.check(**self._gammas(gamma_inner, gamma_outer))

    def set_gammas(self, *, gamma_inner=None, gamma_outer=None):
        """Change the contraction limits now (:meth:`check`, then :meth:`apply`); rest
        lengths continue without a jump. Raises ValueError and changes nothing if the
        check refuses them."""
        gammas = self._gammas(gamma_inner, gamma_outer)
        self.check(**gammas)
        self.apply(**gammas)

    # ----- stepping ---------------------------------------------------------------
    def update_rest_lengths(self):
        """Set the rest lengths for the current plant time (:func:`.state.update_rest_lengths`)."""
        update_rest_lengths(self.model, self.state)

    def long_step(self, hours=None, *, max_short_steps=None, on_iteration=None):
        """Advance plant time by ``hours`` [h] and bring the scene to rest (:func:`step`)."""
        return step(self.model, self.state, hours, max_short_steps=max_short_steps,
                    on_iteration=on_iteration)

    def solve_rest_newton(self, *, max_iterations=None, residual_tolerance_n=None,
                          record_energy=False, continuing=False):
        """Newton to the rest state at the current rest lengths (:func:`newton_solve`)."""
        return newton_solve(self.model, self.state, max_iterations=max_iterations,
                            residual_tolerance_n=residual_tolerance_n,
                            record_energy=record_energy, continuing=continuing)

    def relax(self, *, max_short_steps=None, delta_x_m=None):
        """Short steps at the current rest lengths until stable or the cap
        (:func:`dynamics_relax`)."""
        return dynamics_relax(self.model, self.state, max_short_steps=max_short_steps,
                              delta_x_m=delta_x_m)

    # ----- measures ---------------------------------------------------------------
    def energy(self):
        """Elastic energy [J] at the current rest lengths plus gravitational energy [J]."""
        e = spring_energy(self.positions, self.spring_i, self.spring_j, self.spring_k,
                          self.spring_rest)
        return e - float(np.sum(self.gravity_force[:, 2] * self.positions[:, 2]))

    def residual_force(self):
        """Largest net force [N] on a free node (0 at exact equilibrium)."""
        force = np.empty_like(self.positions)
        spring_forces(self.positions, self.spring_i, self.spring_j, self.spring_k,
                      self.spring_rest, self.gravity_force, force)
        return float(np.max(np.linalg.norm(force[self.free_nodes], axis=1)))

    def equilibrium_residual(self, *, contacts=True):
        """Largest net force [N] on a free node as the paper's integrator feels it
        (:func:`equilibrium_residual`)."""
        return equilibrium_residual(self.model, self.state, contacts=contacts)

    def self_intersections(self):
        """(edge, triangle) pairs of the surface, sharing no node, where the edge passes
        through the triangle: the exact test of :func:`audit.self_intersections`."""
        return int(audit.self_intersections(self.positions, self.topology.triangles)[0])

    def inverted_cells(self):
        """Hexahedral cells with a tetrahedron turned against its bloom orientation."""
        return int(audit.inverted_cells(self.positions, self.topology.cells,
                                        self.cell_tet_signs))

    def penetrations(self):
        """Nodes lying inside the petal material of a part they are not attached to."""
        return int(count_embedded_nodes(self.positions, self.free_nodes, self.topology.cells,
                                        self.nbr_ptr, self.nbr_idx))

    def node_wilt(self):
        """Per-node fading [0, 1]: mean shortening of the node's springs since the bloom,
        relative to the mean limit contraction (gamma_inner + gamma_outer) / 2. Before
        full bloom, every node's level is the bud's colour (:func:`opening_colour_level`)."""
        if self.plant_time_h < 0.0:
            return np.full(self.topology.node_count,
                           opening_colour_level(self.opening_progress()))
        idx = self.topology.spring_indices
        x = self.positions
        now = np.linalg.norm(x[idx[:, 0]] - x[idx[:, 1]], axis=1)
        b = self.bloom_positions
        then = np.linalg.norm(b[idx[:, 0]] - b[idx[:, 1]], axis=1)
        shrink = 1.0 - now / then
        n = self.topology.node_count
        total = np.bincount(idx[:, 0], shrink, n) + np.bincount(idx[:, 1], shrink, n)
        count = np.bincount(idx[:, 0], None, n) + np.bincount(idx[:, 1], None, n)
        ref = max(0.5 * (self.config.gamma_inner + self.config.gamma_outer), 1e-6)
        return np.clip(total / np.maximum(count, 1) / ref, 0.0, 1.0)

    def tip_metrics(self):
        """Tip radius [m] and height [m] (means over pillar tips), tip curl [deg] and the
        flower's overall radius [m].

        Tip curl: :meth:`pillar_curls_deg` averaged over the pillars.
        """
        x = self.positions
        tips = x[self.pillar_tip_nodes]
        radius = float(np.mean(np.hypot(tips[:, 0], tips[:, 1])))
        height = float(np.mean(tips[:, 2]))
        flower_radius = float(np.max(np.hypot(x[:, 0], x[:, 1])))
        return {'tip_radius_m': radius, 'tip_height_m': height,
                'tip_curl_deg': self._tip_curl_deg(), 'flower_radius_m': flower_radius}

    def _tip_curl_deg(self):
        return float(np.mean(self.pillar_curls_deg()))

    def pillar_curls_deg(self):
        """Per pillar: how far it has rolled since the bloom [deg], positive toward the
        flower axis: the rotation of its cross-section frames summed from base to tip
        (:func:`audit.pillar_curls_deg`), so it cannot jump where a cell folds."""
        pillars = self.config.pillar_count if self.config.scene == 'flower' else 1
        return audit.pillar_curls_deg(self.positions, self.bloom_positions, self.topology,
                                      pillars)


# What a Simulation reads through to its model (read-only), its state (settable: a test or
# a bench may place nodes or set plant time) and the moves solved now.
for _name in ('topology', 'nbr_ptr', 'nbr_idx', 'spring_i', 'spring_j', 'spring_k',
              'node_mass', 'gravity_force', 'damping_c', 'pillar_tip_nodes', 'tip_nodes',
              'collision_triangles', 'bud_assembly', 'spring_bud_rest', 'spring_bloom_rest',
              'bloom_positions', 'cell_tet_signs', 'tau_max_s', 'pillar_bloom_tau_max',
              'settle_tau_max_s'):
    setattr(Simulation, _name, _forward('model', _name, f'``model.{_name}`` (read-only).'))
for _name in ('positions', 'velocities', 'spring_rest', 'plant_time_h', 'schedule', 'config',
              'contact_flags', 'last_energies_j'):
    setattr(Simulation, _name, _forward('state', _name, f'``state.{_name}``.', writable=True))
for _name in ('fixed_mask', 'free_nodes', 'rest_problem'):
    setattr(Simulation, _name, _forward('state.moves', _name,
                                        f'``state.moves.{_name}``: of the phase solved now.'))
del _name
