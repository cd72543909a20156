"""A scene's state and its long steps: the paper's wilting procedure (2.4, Fig. 5).

``Simulation(SimConfig(...))`` builds the scene at full bloom; ``long_step()`` advances
plant time by one long step (0.5 h by default), contracts the rest lengths to f(t) and
runs short steps until the model is stable. With ``start='bud'`` plant time starts at the
closed bud, ``-bloom_duration_h``, and the long steps before full bloom open it
(:mod:`.opening`). Arrays in, arrays out; no ROS here.
"""
import dataclasses
import hashlib
import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from . import audit, newton, quasistatic
from . import topology as topo
from .bloom import (assemble_flower, bloom_rest_factors, place_radially,
                    upright_pillar_positions)
from .collision import interior_cross_sections
from .kernels import integrator_coefficients, spring_energy, spring_forces
from .opening import (START_STATES, opening_colour_level, opening_progress,
                      opening_rest_lengths)
from .penetration import count_embedded_nodes
from .relaxation import (SCOPE_ALL, SCOPE_NONE, SCOPE_TIPS_FIRST, STAT_BASE_CONTACTS,
                         STAT_CONTACTS, STAT_CROSSINGS, STAT_LAST_MOVE, STAT_REBUILDS,
                         STAT_SETTLED, STAT_STEPS, relax)
from .stability import largest_stiffness_eigenvalue, stable_tau
from .wilt import WiltSchedule

SCENES = ('pillar', 'flower')
# How a long step reaches rest: Newton on springs, gravity, contact barrier and cell
# volumes (the default, :mod:`asagao_ros.core.newton`: the rest state to a force
# residual, no self-intersection, no inverted cell), the paper's short steps with its
# node-face collision until the delta_x rule (``dynamics``, params/paper.yaml and the
# fast / live presets: faster, but the curled petal passes through itself), or L-BFGS
# on the paper's forces (:mod:`.quasistatic`).
SOLVERS = ('dynamics', 'newton', 'quasistatic')
# No node moves farther in one Newton iteration [m]: a tenth of the flower's smallest
# cell dimension at the tip, so a step through soft bending modes cannot fling a node.
NEWTON_MAX_MOVE_M = 2e-3
# Plant times this close to full bloom are full bloom [h] (sums of long steps are not exact).
OPENING_EPS_H = 1e-9
COLLISION_SCOPES = {'none': SCOPE_NONE, 'tips_first': SCOPE_TIPS_FIRST, 'all': SCOPE_ALL}


@dataclass
class SimConfig:
    """Every parameter of a scene, SI units. Defaults are the paper's (Tables 2-3) except
    where noted; the ROS parameter table (:mod:`asagao_ros.core.parameters`) mirrors it."""

    scene: str = 'flower'
    sections: int = 20                  # D
    membrane_columns: int = 3           # own node columns per membrane
    pillar_count: int = 5
    pillar_height_m: float = 0.06       # L
    base_radius_m: float = 0.005        # R
    width_base_m: float = 0.004         # W_b
    width_tip_m: float = 0.002          # W_t
    thickness_base_m: float = 0.003     # T_b
    thickness_tip_m: float = 0.002      # T_t
    node_mass_kg: float = 5e-6          # m = 0.005 g
    k_pillar_along: float = 500.0       # k_pv [N/m]
    k_pillar_across: float = 300.0      # k_ph
    k_pillar_diagonal: float = 200.0    # k_pd
    k_membrane_along: float = 3.0
    k_membrane_across: float = 3.0
    k_membrane_diagonal: float = 3.0
    bloom_outer_contraction: float = 0.12   # not in the paper: sets the funnel's opening
    bloom_profile_exponent: float = 1.0
    gamma_inner: float = 0.7
    gamma_outer: float = 0.05
    fade_duration_h: float = 5.0        # t in f(t) is hours / fade_duration_h
    decay_rate_a: float = -5.0
    between_weight: float = 0.5         # layer-crossing springs: w f_i + (1 - w) f_o
    gravity_mps2: float = 9.8
    alpha: float = 20.0                 # c = alpha sqrt(k_max m)
    tau_s: float = 4e-4                 # paper 1e-3 s is unstable in SI units (see README)
    delta_x_m: float = 1e-6
    long_step_h: float = 0.5
    max_short_steps: int = 200000
    collision_scope: str = 'all'         # 'tips_first' is the paper's cut (2.5)
    axis_window: bool = False            # True: the paper's axis window; False: a grid
    contact_margin_m: float = 1.2e-3     # skin of the candidate (node, face) lists
    contact_offset_m: float = 1e-5       # a node put back on a face sits this far off it
    contact_thickness_m: float = 5e-4    # resting contacts push apart closer than this
    contact_stiffness: float = 300.0     # [N/m] of that push
    fix_lower_half: bool = True          # the paper's cut (2.5): the tube is not stepped
    audit_crossings: bool = False
    solver: str = 'newton'               # 'dynamics': the paper's short steps; 'quasistatic': L-BFGS
    # [N] the newton / quasistatic stopping rule. 1e-7: chosen where the flower's 5 h fade
    # followed the 1e-9 N reference (7e-7 mm, 2026-12-16); the flower is multistable and
    # a tolerance can end on a neighbouring rest state (msg_docs/tradeoff.md, today's).
    residual_tolerance_n: float = 1e-7
    barrier_distance_m: float = 1e-4     # d_hat: contact acts between pairs closer than this
    barrier_stiffness: float = 100.0     # kappa [N/m] of the contact barrier
    cell_volume_activation: float = 0.1  # a tet below this fraction of its bloom volume resists
    cell_volume_stiffness_pa: float = 1e6  # [Pa] of that resistance
    start: str = 'bloom'                 # 'bud': plant time starts at the closed bud
    bloom_duration_h: float = 2.0        # the bud opens over this before full bloom [h]
    opening_long_step_h: float = 0.125   # long step while it opens [h]

    def replace(self, **changes):
        """A copy with ``changes`` applied."""
        return dataclasses.replace(self, **changes)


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
    residual_n: float = math.nan  # [N] largest net force at the end (quasi-static only)
    stalled: bool = False         # the quasi-static line search found no further decrease


@dataclass
class _Arrays:
    spring_i: np.ndarray
    spring_j: np.ndarray
    spring_k: np.ndarray
    spring_bloom_rest: np.ndarray
    spring_layer: np.ndarray
    active: np.ndarray = field(default=None)


def _spring_constants(topology, cfg):
    table = {
        (topo.PILLAR, topo.ALONG): cfg.k_pillar_along,
        (topo.PILLAR, topo.ACROSS): cfg.k_pillar_across,
        (topo.PILLAR, topo.DIAGONAL): cfg.k_pillar_diagonal,
        (topo.MEMBRANE, topo.ALONG): cfg.k_membrane_along,
        (topo.MEMBRANE, topo.ACROSS): cfg.k_membrane_across,
        (topo.MEMBRANE, topo.DIAGONAL): cfg.k_membrane_diagonal,
    }
    k = np.empty(topology.spring_count)
    for (part, kind), value in table.items():
        k[(topology.spring_part == part) & (topology.spring_kind == kind)] = value
    return k


def validate_config(cfg):
    """Raise ValueError naming the first parameter outside its domain."""
    if cfg.scene not in SCENES:
        raise ValueError(f"scene must be one of {SCENES}, got {cfg.scene!r}")
    if cfg.solver not in SOLVERS:
        raise ValueError(f'solver must be one of {SOLVERS}, got {cfg.solver!r}')
    if cfg.start not in START_STATES:
        raise ValueError(f'start must be one of {START_STATES}, got {cfg.start!r}')
    if cfg.collision_scope not in COLLISION_SCOPES:
        raise ValueError(f'collision_scope must be one of {tuple(COLLISION_SCOPES)}, '
                         f'got {cfg.collision_scope!r}')
    positive = ('pillar_height_m', 'base_radius_m', 'width_base_m', 'width_tip_m',
                'thickness_base_m', 'thickness_tip_m', 'node_mass_kg', 'k_pillar_along',
                'k_pillar_across', 'k_pillar_diagonal', 'k_membrane_along',
                'k_membrane_across', 'k_membrane_diagonal', 'fade_duration_h', 'alpha',
                'tau_s', 'delta_x_m', 'long_step_h', 'contact_margin_m',
                'residual_tolerance_n', 'barrier_distance_m', 'bloom_duration_h',
                'opening_long_step_h')
    for name in positive:
        value = getattr(cfg, name)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f'{name} must be finite and > 0, got {value!r}')
    for name in ('gamma_inner', 'gamma_outer', 'between_weight'):
        value = getattr(cfg, name)
        if not 0.0 <= value <= (0.95 if name != 'between_weight' else 1.0):
            raise ValueError(f'{name} must be in [0, {0.95 if name != "between_weight" else 1.0}], got {value!r}')
    if not 0.0 <= cfg.bloom_outer_contraction < 0.5:
        raise ValueError(f'bloom_outer_contraction must be in [0, 0.5), got {cfg.bloom_outer_contraction!r}')
    if cfg.decay_rate_a >= 0:
        raise ValueError(f'decay_rate_a must be < 0, got {cfg.decay_rate_a!r}')
    if cfg.gravity_mps2 < 0:
        raise ValueError(f'gravity_mps2 must be >= 0, got {cfg.gravity_mps2!r}')
    if cfg.sections < 2 or cfg.max_short_steps < 1 or cfg.pillar_count < 1:
        raise ValueError('sections must be >= 2, pillar_count >= 1, max_short_steps >= 1')
    if cfg.membrane_columns < 0:
        raise ValueError('membrane_columns must be >= 0')
    if cfg.contact_offset_m < 0 or cfg.contact_offset_m >= cfg.contact_margin_m:
        raise ValueError('contact_offset_m must be >= 0 and below contact_margin_m')
    if not 0 <= cfg.contact_thickness_m <= 0.5 * cfg.contact_margin_m:
        raise ValueError('contact_thickness_m must be in [0, contact_margin_m / 2] so that '
                         'every contact is in the candidate lists')
    if cfg.contact_stiffness < 0:
        raise ValueError(f'contact_stiffness must be >= 0 N/m, got {cfg.contact_stiffness!r}')
    if not (math.isfinite(cfg.barrier_stiffness) and cfg.barrier_stiffness > 0):
        raise ValueError(f'barrier_stiffness must be finite and > 0 N/m, got {cfg.barrier_stiffness!r}')
    if not 0.0 < cfg.cell_volume_activation < 1.0:
        raise ValueError(f'cell_volume_activation must be in (0, 1), got {cfg.cell_volume_activation!r}')
    if not (math.isfinite(cfg.cell_volume_stiffness_pa) and cfg.cell_volume_stiffness_pa > 0):
        raise ValueError(f'cell_volume_stiffness_pa must be finite and > 0 Pa, got {cfg.cell_volume_stiffness_pa!r}')


class Simulation:
    """One scene at some plant time: positions, velocities, rest lengths and the schedule.

    Public state: ``positions`` [node_count, 3] m (z is the flower axis),
    ``velocities`` [node_count, 3] m/s, ``plant_time_h`` [h], ``topology``.
    """

    def __init__(self, config=None):
        cfg = config or SimConfig()
        validate_config(cfg)
        self.config = cfg
        if cfg.scene == 'pillar':
            self.topology = topo.pillar_topology(cfg.sections)
        else:
            self.topology = topo.flower_topology(cfg.sections, cfg.membrane_columns,
                                                 cfg.pillar_count)
        t = self.topology
        self.nbr_ptr, self.nbr_idx = topo.node_neighbours(t)
        k = _spring_constants(t, cfg)
        self.damping_c = cfg.alpha * math.sqrt(float(k.max()) * cfg.node_mass_kg)
        self.node_mass = np.full(t.node_count, cfg.node_mass_kg)
        self.gravity_force = np.zeros((t.node_count, 3))
        self.gravity_force[:, 2] = -cfg.gravity_mps2 * self.node_mass
        self._coeffs = integrator_coefficients(self.node_mass, self.damping_c, cfg.tau_s)
        self.spring_i = np.ascontiguousarray(t.spring_indices[:, 0])
        self.spring_j = np.ascontiguousarray(t.spring_indices[:, 1])
        self.spring_k = k
        self.pillar_tip_nodes = np.flatnonzero(
            (t.node_section == t.sections) & (t.node_part == topo.PILLAR)).astype(np.int32)
        self.tip_nodes = np.flatnonzero(t.node_section == t.sections).astype(np.int32)
        # Collision faces: the surface plus the cross-sections between cells.
        cell_section = t.node_section[t.cells].min(axis=1)
        self.collision_triangles = np.ascontiguousarray(np.concatenate(
            [t.triangles, interior_cross_sections(t.cells, cell_section)]))
        self._stable_limits = set()  # (gamma_i, gamma_o, w) whose tau bound was checked
        self._build_bloom()
        # _build_bloom checked the configured limit already (tau_max_s).
        self._stable_limits.add((cfg.gamma_inner, cfg.gamma_outer, cfg.between_weight))
        self.cell_tet_signs = audit.cell_tet_signs(self.bloom_positions, t.cells)
        rest_problem = newton.build_problem(
            free_mask=~self.fixed_mask, spring_i=self.spring_i[self._active],
            spring_j=self.spring_j[self._active], triangles=t.triangles, cells=t.cells,
            cell_tets=audit.CELL_TETS, reference_positions=self.bloom_positions)
        self._fading_moves = _Moves(self.fixed_mask, self.free_nodes, self._active,
                                    rest_problem)
        self.reset()

    # ----- construction -------------------------------------------------------------
    def _tau_bound(self, x, rest, free_mask):
        """(largest stable short step [s], stiffness eigenvalue [N/m]) at x, rest."""
        lam = largest_stiffness_eigenvalue(x, self.spring_i, self.spring_j, self.spring_k,
                                           rest, free_mask)
        return stable_tau(lam, float(self.node_mass.min()), self.damping_c), lam

    def _check_tau(self, x, rest, free_mask, what, tau_s=None):
        tau_s = self.config.tau_s if tau_s is None else tau_s
        tau_max, lam = self._tau_bound(x, rest, free_mask)
        if tau_s > tau_max:
            raise ValueError(
                f'tau_s = {tau_s:.4g} s is unstable for {what}: the largest '
                f'stable short step is {tau_max:.4g} s (stiffness eigenvalue {lam:.4g} N/m, '
                f'damping c = {self.damping_c:.4g} N s/m)')
        return tau_max

    def _build_bloom(self):
        cfg, t = self.config, self.topology
        D = t.sections
        pillar_topology = topo.pillar_topology(D)
        upright = upright_pillar_positions(
            pillar_topology, height_m=cfg.pillar_height_m, width_base_m=cfg.width_base_m,
            width_tip_m=cfg.width_tip_m, thickness_base_m=cfg.thickness_base_m,
            thickness_tip_m=cfg.thickness_tip_m)
        # Bend one upright pillar open (Fig. 3) in its own frame.
        pillar_sim = _PillarBloom(self, pillar_topology, upright)
        bent = pillar_sim.relax()
        self.pillar_bloom_tau_max = pillar_sim.tau_max
        idx = t.spring_indices
        if cfg.scene == 'pillar':
            x = place_radially(bent, 0.0, cfg.base_radius_m)
            bud = place_radially(upright, 0.0, cfg.base_radius_m)
            rest = pillar_sim.rest.copy()
        else:
            def assemble(pillar_local):
                return assemble_flower(pillar_local, node_count=t.node_count, sections=D,
                                       pillar_count=cfg.pillar_count,
                                       membrane_columns=cfg.membrane_columns,
                                       base_radius_m=cfg.base_radius_m)
            x = assemble(bent)
            bud = assemble(upright)
            # Membranes are stress-free as spanned; pillars keep their bent rest lengths.
            pillar_springs = t.spring_part == topo.PILLAR
            rest = np.linalg.norm(x[idx[:, 0]] - x[idx[:, 1]], axis=1)
            up_len = np.linalg.norm(bud[idx[:, 0]] - bud[idx[:, 1]], axis=1)
            factors = bloom_rest_factors(t, pillar_springs,
                                         outer_contraction=cfg.bloom_outer_contraction,
                                         profile_exponent=cfg.bloom_profile_exponent)
            rest[pillar_springs] = up_len[pillar_springs] * factors
        # The bud (:mod:`.opening`): the upright assembly, every spring at its own length.
        self.bud_assembly = bud
        self.spring_bud_rest = np.linalg.norm(bud[idx[:, 0]] - bud[idx[:, 1]], axis=1)
        self.spring_bloom_rest = rest
        # The assembled flower settles under gravity with the bloom rest lengths: that
        # resting state is the bloom, t = 0 of the fade.
        self.fixed_mask = t.node_section == 0
        if cfg.fix_lower_half:
            self.fixed_mask = t.node_section <= D // 2
        self.free_nodes = np.flatnonzero(~self.fixed_mask).astype(np.int32)
        active = ~(self.fixed_mask[self.spring_i] & self.fixed_mask[self.spring_j])
        self._active = np.flatnonzero(active)
        self._bloom_free = np.flatnonzero(t.node_section != 0).astype(np.int32)
        self._opening_moves = None     # what moves while the bud opens (built when needed)
        self._bud_positions = None     # the bud at rest (computed when needed)
        self.tau_max_s = self._check_tau(x, rest * self._limit_factors(rest.shape[0]),
                                         ~self.fixed_mask, 'this scene over the whole fade')
        v = np.zeros_like(x)
        self._relax_into(x, v, rest, self._bloom_free, delta_x=cfg.delta_x_m * 0.1,
                         max_steps=max(cfg.max_short_steps, 200000), scope=SCOPE_NONE,
                         active=np.arange(t.spring_count), state=np.zeros(1, np.int64))
        self.bloom_positions = x

    def _limit_factors(self, count, cfg=None):
        """Rest-length factors at the limit contraction 1 - gamma of ``cfg`` (default the
        configured one; for the tau bound)."""
        cfg = self.config if cfg is None else cfg
        f = np.empty(count)
        layer = self.topology.spring_layer
        fi, fo = 1 - cfg.gamma_inner, 1 - cfg.gamma_outer
        f[layer == topo.INNER] = fi
        f[layer == topo.OUTER] = fo
        f[layer == topo.BETWEEN] = cfg.between_weight * fi + (1 - cfg.between_weight) * fo
        return f

    # ----- state ------------------------------------------------------------------
    def reset(self):
        """Back to the start with the configured gammas: the bloom at plant time 0, or
        with ``start='bud'`` the closed bud at plant time -``bloom_duration_h``."""
        cfg = self.config
        self.velocities = np.zeros_like(self.bloom_positions)
        self.schedule = WiltSchedule(cfg.gamma_inner, cfg.gamma_outer,
                                     fade_duration_h=cfg.fade_duration_h,
                                     decay_rate_a=cfg.decay_rate_a,
                                     between_weight=cfg.between_weight)
        self._collision_state = np.zeros(1, dtype=np.int64)
        self.contact_flags = np.zeros(self.topology.node_count, dtype=np.int8)
        self._newton_carry = (None, 0.0)   # Newton's candidate lists and shift
        if cfg.start == 'bud':
            self._move(self._opening())
            self.positions = self._bud_at_rest().copy()
            self.plant_time_h = -float(cfg.bloom_duration_h)
            self.spring_rest = self.spring_bud_rest.copy()
        else:
            self._move(self._fading_moves)
            self.positions = self.bloom_positions.copy()
            self.plant_time_h = 0.0
            self.spring_rest = self.spring_bloom_rest.copy()

    # ----- the opening (start='bud') ----------------------------------------------
    @property
    def phase(self):
        """'opening' before full bloom (plant time < 0), 'fading' from it on."""
        return 'opening' if self.plant_time_h < -OPENING_EPS_H else 'fading'

    def opening_progress(self):
        """How far the flower has opened, g [0, 1] (:func:`opening.opening_progress`)."""
        return opening_progress(self.plant_time_h, self.config.bloom_duration_h)

    def default_long_step_h(self):
        """Plant time [h] of the next long step: ``long_step_h``, or while the bud opens
        ``opening_long_step_h``, ending at full bloom at the latest. The opening changes
        rest lengths faster than the fade, and Newton needs the smaller steps there: the
        flower's middle 0.5 h of it took 107 iterations in one long step, 24 in four."""
        cfg = self.config
        if self.plant_time_h < -OPENING_EPS_H:
            return min(float(cfg.opening_long_step_h), -self.plant_time_h)
        return float(cfg.long_step_h)

    def _opening(self):
        """What moves while the bud opens: all but the base, every spring (the lower half
        flares as it opens); cell volumes measured at the bud."""
        if self._opening_moves is None:
            t = self.topology
            fixed = t.node_section == 0
            every = np.arange(t.spring_count)
            problem = newton.build_problem(
                free_mask=~fixed, spring_i=self.spring_i, spring_j=self.spring_j,
                triangles=t.triangles, cells=t.cells, cell_tets=audit.CELL_TETS,
                reference_positions=self.bud_assembly)
            self._opening_moves = _Moves(fixed, self._bloom_free, every, problem)
        return self._opening_moves

    def _bud_at_rest(self):
        """The bud settled under gravity at its own rest lengths (Newton, the configured
        residual and iteration cap, like a long step), computed once per scene."""
        if self._bud_positions is None:
            moves = self._opening()
            x = self.bud_assembly.copy()
            newton.solve_rest_state(
                x, moves.rest_problem, self.spring_i, self.spring_j, self.spring_k,
                self.spring_bud_rest, self.gravity_force,
                residual_tolerance_n=self.config.residual_tolerance_n,
                max_iterations=self.config.max_short_steps, **self._newton_options())
            self._bud_positions = x
        return self._bud_positions

    def _move(self, moves):
        """Make ``moves`` (the opening's or the fade's) the nodes and springs solved."""
        if getattr(self, '_moves', None) is not moves:
            self._moves = moves
            self.fixed_mask = moves.fixed_mask
            self.free_nodes = moves.free_nodes
            self._active = moves.active
            self.rest_problem = moves.rest_problem
            self._newton_carry = (None, 0.0)   # its candidate lists were for other nodes
            self._collision_state = np.zeros(1, dtype=np.int64)

    def contraction(self):
        """Current (f_inner, f_outer, f_between) rest-length factors [-] of the fade
        (1 until full bloom)."""
        return self.schedule.factors(max(self.plant_time_h, 0.0))

    def _with_gammas(self, gamma_inner, gamma_outer):
        cfg = self.config
        return cfg.replace(
            gamma_inner=cfg.gamma_inner if gamma_inner is None else float(gamma_inner),
            gamma_outer=cfg.gamma_outer if gamma_outer is None else float(gamma_outer))

    def tau_bound_s(self, *, gamma_inner=None, gamma_outer=None):
        """The largest stable short step [s] of the paper's integrator for the scene at
        these contraction limits (default: the configured ones), at the bloom and the limit
        contraction (where the springs are stiffest). Changes nothing."""
        cfg = self._with_gammas(gamma_inner, gamma_outer)
        rest = self.spring_bloom_rest * self._limit_factors(self.spring_bloom_rest.shape[0], cfg)
        return self._tau_bound(self.bloom_positions, rest, ~self.fixed_mask)[0]

    def check_gammas(self, *, gamma_inner=None, gamma_outer=None):
        """Raise ValueError with the reason unless these contraction limits are valid
        and keep the configured tau stable (:meth:`tau_bound_s`). Changes nothing of the
        state: what :meth:`set_gammas` would refuse, checked beforehand (the parameter
        service validates a request with it)."""
        new = self._with_gammas(gamma_inner, gamma_outer)
        validate_config(new)
        # The bound depends on the limit contraction only: a pair checked once is not
        # checked again (a slider going back and forth costs one power iteration a value).
        limit = (new.gamma_inner, new.gamma_outer, new.between_weight)
        if limit not in self._stable_limits:
            rest = self.spring_bloom_rest * self._limit_factors(
                self.spring_bloom_rest.shape[0], new)
            self._check_tau(self.bloom_positions, rest, ~self.fixed_mask, 'the new gammas',
                            tau_s=new.tau_s)
            self._stable_limits.add(limit)

    def set_gammas(self, *, gamma_inner=None, gamma_outer=None):
        """Change the contraction limits now; rest lengths continue without a jump.

        Raises ValueError (and changes nothing) if the new limit would make tau unstable
        (:meth:`check_gammas`).
        """
        self.check_gammas(gamma_inner=gamma_inner, gamma_outer=gamma_outer)
        self.config = self._with_gammas(gamma_inner, gamma_outer)
        # Before full bloom the fade has not begun: its curve starts at 0 either way.
        self.schedule.set_gammas(max(self.plant_time_h, 0.0), gamma_inner=gamma_inner,
                                 gamma_outer=gamma_outer)

    def _update_rest_lengths(self):
        if self.plant_time_h < 0.0:
            opening_rest_lengths(self.spring_bud_rest, self.spring_bloom_rest,
                                 self.opening_progress(), out=self.spring_rest)
            return
        fi, fo, fb = self.contraction()
        factor = np.where(self.topology.spring_layer == topo.INNER, fi,
                          np.where(self.topology.spring_layer == topo.OUTER, fo, fb))
        np.multiply(self.spring_bloom_rest, factor, out=self.spring_rest)

    def _relax_into(self, x, v, rest, free_nodes, *, delta_x, max_steps, scope, active, state,
                    audit=False):
        cfg = self.config
        decay, drift, gain, vgain = self._coeffs
        # Step-start positions: the kernel refreshes only the free nodes, so the fixed
        # ones (corners of faces too) must start right, not as uninitialised memory.
        scratch = x.copy()
        build = x.copy()
        force = np.empty_like(x)
        flags = np.zeros(x.shape[0], dtype=np.int8)
        return relax(x, v, scratch, build, force, flags, free_nodes,
                     self.spring_i[active], self.spring_j[active], self.spring_k[active],
                     rest[active], self.gravity_force, self._inv_mass(free_nodes), decay,
                     drift, gain, vgain,
                     delta_x, max_steps, scope, cfg.axis_window, self.collision_triangles,
                     self.nbr_ptr, self.nbr_idx, self.tip_nodes, state,
                     cfg.contact_margin_m, cfg.contact_offset_m, 0.0, audit,
                     cfg.contact_thickness_m, cfg.contact_stiffness), flags

    def _inv_mass(self, free_nodes):
        inv = np.zeros(self.topology.node_count)
        inv[free_nodes] = 1.0 / self.node_mass[free_nodes]
        return inv

    def long_step(self, hours=None, *, max_short_steps=None):
        """Advance plant time by ``hours`` [h] (default ``long_step_h``), contract, and
        bring the scene to rest with the configured ``solver``: the paper's short steps
        until every node moves less than ``delta_x_m``, or the quasi-static solve until
        the largest net force is below ``residual_tolerance_n``. ``max_short_steps``
        (default the config's) caps the short steps or solver iterations.

        Returns a :class:`LongStepReport`. A non-finite state raises FloatingPointError.
        """
        cfg = self.config
        dt = self.default_long_step_h() if hours is None else float(hours)
        if dt < 0:
            raise ValueError(f'a long step cannot go back in time (hours = {dt})')
        self.plant_time_h += dt
        # A long step that ends at full bloom still opens (the lower half comes to the
        # bloom's rest); the fade holds the lower half where the opening left it.
        opening = cfg.start == 'bud' and self.plant_time_h <= OPENING_EPS_H
        self._move(self._opening() if opening else self._fading_moves)
        self._update_rest_lengths()
        if cfg.solver == 'newton':
            return self.solve_rest_newton(max_iterations=max_short_steps,
                                          continuing=dt == 0.0)
        if cfg.solver == 'quasistatic':
            return self.solve_rest(max_iterations=max_short_steps)
        return self.relax(max_short_steps=max_short_steps)

    def _newton_options(self):
        """The contact and cell-volume settings of every Newton solve."""
        cfg = self.config
        return dict(d_hat_m=cfg.barrier_distance_m, barrier_stiffness=cfg.barrier_stiffness,
                    volume_activation=cfg.cell_volume_activation,
                    volume_stiffness_pa=cfg.cell_volume_stiffness_pa,
                    max_move_m=NEWTON_MAX_MOVE_M)

    def solve_rest_newton(self, *, max_iterations=None, residual_tolerance_n=None,
                          record_energy=False, continuing=False):
        """Solve the rest state at the current rest lengths by Newton
        (:func:`newton.solve_rest_state`), warm-started from the current positions; a
        capped solve continues where it stopped on the next call. ``short_steps`` of the
        report counts Newton iterations. ``record_energy`` keeps E after each iteration
        in ``self.last_energies_j`` [J]. The candidate lists carry over between calls
        (while d_hat stays); the shift too when ``continuing`` the same long step."""
        cfg = self.config
        lists, mu = self._newton_carry
        if lists is not None and lists.d_hat != cfg.barrier_distance_m:
            lists = None
        if not continuing:
            mu = 0.0
        cap = cfg.max_short_steps if max_iterations is None else int(max_iterations)
        tol = cfg.residual_tolerance_n if residual_tolerance_n is None else residual_tolerance_n
        active = self._active
        report = newton.solve_rest_state(
            self.positions, self.rest_problem, self.spring_i[active], self.spring_j[active],
            self.spring_k[active], self.spring_rest[active], self.gravity_force,
            residual_tolerance_n=tol, max_iterations=cap, record_energy=record_energy,
            lists=lists, mu=mu, **self._newton_options())
        self._newton_carry = (report.lists, report.mu)
        self.velocities[:] = 0.0
        self.contact_flags = np.zeros(self.topology.node_count, dtype=np.int8)
        self.contact_flags[report.contact_nodes] = 1
        self.last_energies_j = report.energies_j
        return LongStepReport(
            hours=self.plant_time_h, short_steps=report.iterations, settled=report.converged,
            hit_cap=not report.converged and report.iterations >= cap,
            contacts=report.contacts, crossings=0, base_contacts=0,
            last_move_m=report.last_move_m, wall_s=report.wall_s,
            residual_n=report.residual_n, stalled=report.stalled)

    def solve_rest(self, *, max_iterations=None):
        """Solve the rest state at the current rest lengths (quasi-static long step),
        warm-started from the current positions, in one step (the contraction is not
        split into substeps, so the previous rest lengths are not needed)."""
        cfg = self.config
        cap = cfg.max_short_steps if max_iterations is None else int(max_iterations)
        report = quasistatic.solve_equilibrium(
            self, residual_n=cfg.residual_tolerance_n, max_iterations=cap)
        return LongStepReport(
            hours=self.plant_time_h, short_steps=report.iterations, settled=report.converged,
            hit_cap=not report.converged and report.iterations >= cap,
            contacts=report.contacts, crossings=report.crossings,
            base_contacts=report.base_contacts, last_move_m=report.last_move_m,
            wall_s=report.wall_s, rebuilds=report.rebuilds, residual_n=report.residual_n,
            stalled=report.stalled)

    def relax(self, *, max_short_steps=None, delta_x_m=None):
        """Run short steps at the current rest lengths until stable or the cap."""
        cfg = self.config
        cap = cfg.max_short_steps if max_short_steps is None else int(max_short_steps)
        start = time.perf_counter()
        stats, flags = self._relax_into(
            self.positions, self.velocities, self.spring_rest, self.free_nodes,
            delta_x=cfg.delta_x_m if delta_x_m is None else delta_x_m, max_steps=cap,
            scope=COLLISION_SCOPES[cfg.collision_scope], active=self._active,
            state=self._collision_state, audit=cfg.audit_crossings)
        wall = time.perf_counter() - start
        self.contact_flags = flags
        if not np.all(np.isfinite(self.positions)):
            raise FloatingPointError('the simulation diverged (non-finite positions); '
                                     f'tau_s = {cfg.tau_s} s, bound {self.tau_max_s:.4g} s')
        steps = int(stats[STAT_STEPS])
        settled = bool(stats[STAT_SETTLED])
        return LongStepReport(
            hours=self.plant_time_h, short_steps=steps, settled=settled,
            hit_cap=not settled and steps >= cap, contacts=int(stats[STAT_CONTACTS]),
            crossings=int(stats[STAT_CROSSINGS]), base_contacts=int(stats[STAT_BASE_CONTACTS]),
            last_move_m=float(stats[STAT_LAST_MOVE]), wall_s=wall,
            rebuilds=int(stats[STAT_REBUILDS]))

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


@dataclass
class _Moves:
    """What a long step solves: the fixed nodes (``fixed_mask`` [node_count] bool), the
    free ones (``free_nodes`` int32), the springs that act (``active`` indices) and the
    Newton problem over them. The fade's and the opening's differ (:meth:`Simulation._move`)."""

    fixed_mask: np.ndarray
    free_nodes: np.ndarray
    active: np.ndarray
    rest_problem: object


class _PillarBloom:
    """One upright pillar bent open by its contracted outer springs (Fig. 3)."""

    def __init__(self, sim, topology, upright):
        cfg = sim.config
        self.sim = sim
        self.topology = topology
        self.x = upright.copy()
        idx = topology.spring_indices
        lengths = np.linalg.norm(upright[idx[:, 0]] - upright[idx[:, 1]], axis=1)
        self.rest = lengths * bloom_rest_factors(
            topology, np.ones(topology.spring_count, bool),
            outer_contraction=cfg.bloom_outer_contraction,
            profile_exponent=cfg.bloom_profile_exponent)
        self.k = _spring_constants(topology, cfg)
        self.free = np.flatnonzero(topology.node_section != 0).astype(np.int32)
        mass = np.full(topology.node_count, cfg.node_mass_kg)
        self.gravity = np.zeros((topology.node_count, 3))
        self.gravity[:, 2] = -cfg.gravity_mps2 * mass
        self.coeffs = integrator_coefficients(mass, sim.damping_c, cfg.tau_s)
        free_mask = topology.node_section != 0
        lam = largest_stiffness_eigenvalue(self.x, idx[:, 0].copy(), idx[:, 1].copy(), self.k,
                                           self.rest, free_mask)
        self.tau_max = stable_tau(lam, cfg.node_mass_kg, sim.damping_c)
        if cfg.tau_s > self.tau_max:
            raise ValueError(f'tau_s = {cfg.tau_s:.4g} s is unstable for the bloom of a pillar: '
                             f'the largest stable short step is {self.tau_max:.4g} s')

    def relax(self):
        """Relax to rest; returns the bent positions [m].

        Far tighter than the wilting's delta_x: the integrator creeps along the pillar's
        slow bending mode, and stopping at 1e-6 m per step leaves the lower half leaning
        inward, tens of mm short of the rest shape. 1e-9 m per step is within 0.3 mm of it.
        The result depends only on the configuration and is cached on disk.
        """
        cfg, t = self.sim.config, self.topology
        key = _bloom_cache_key(cfg)
        cached = _bloom_cache_load(key, self.x.shape)
        if cached is not None:
            return cached
        x = self.x
        v = np.zeros_like(x)
        decay, drift, gain, vgain = self.coeffs
        idx = t.spring_indices
        nbr_ptr, nbr_idx = topo.node_neighbours(t)
        relax(x, v, x.copy(), x.copy(), np.empty_like(x),
              np.zeros(t.node_count, np.int8), self.free, idx[:, 0].copy(), idx[:, 1].copy(),
              self.k, self.rest, self.gravity, np.zeros(t.node_count), decay, drift, gain, vgain,
              BLOOM_DELTA_X_M, BLOOM_MAX_STEPS, SCOPE_NONE, True,
              t.triangles, nbr_ptr, nbr_idx, self.free[:0], np.zeros(1, np.int64),
              cfg.contact_margin_m, cfg.contact_offset_m, -1.0, False, 0.0, 0.0)
        _bloom_cache_store(key, x)
        return x


BLOOM_DELTA_X_M = 1e-9
BLOOM_MAX_STEPS = 3_000_000
_BLOOM_FIELDS = ('sections', 'pillar_height_m', 'width_base_m', 'width_tip_m', 'thickness_base_m',
                 'thickness_tip_m', 'node_mass_kg', 'k_pillar_along', 'k_pillar_across',
                 'k_pillar_diagonal', 'k_membrane_along', 'k_membrane_across',
                 'k_membrane_diagonal', 'bloom_outer_contraction', 'bloom_profile_exponent',
                 'gravity_mps2', 'alpha', 'tau_s')


def bloom_cache_dir():
    """Where bent pillars are cached: $ASAGAO_CACHE_DIR or ~/.cache/asagao_ros."""
    return os.environ.get('ASAGAO_CACHE_DIR') or os.path.join(
        os.path.expanduser('~'), '.cache', 'asagao_ros')


def _bloom_cache_key(cfg):
    text = repr([(f, getattr(cfg, f)) for f in _BLOOM_FIELDS] + [BLOOM_DELTA_X_M, 1])
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def _bloom_cache_load(key, shape):
    path = os.path.join(bloom_cache_dir(), f'pillar-bloom-{key}.npy')
    try:
        x = np.load(path)
    except (OSError, ValueError):
        return None
    return x if x.shape == shape and np.all(np.isfinite(x)) else None


def _bloom_cache_store(key, x):
    directory = bloom_cache_dir()
    try:
        os.makedirs(directory, exist_ok=True)
        tmp = os.path.join(directory, f'.pillar-bloom-{key}-{os.getpid()}.npy')
        np.save(tmp, x)
        os.replace(tmp, os.path.join(directory, f'pillar-bloom-{key}.npy'))
    except OSError:
        pass  # a read-only home only costs the next start the relaxation again
