"""The static model of a scene: what no long step changes (newton's Model).

:func:`build_model` makes it from a :class:`~.config.SimConfig`: the topology (Table 1),
the springs and their constants (Table 2), masses and gravity, the collision faces, the
bloom built as the paper does (2.3: an upright pillar bent open by its shortened outer
springs, the flower assembled from five of them and settled under gravity), the bud it
opens from (:mod:`.opening`), and what each phase solves (:class:`Moves`). What changes is
in a :class:`~.state.State`; several States may share one Model (a garden's flowers).

Pure functions of (model, config) answer what a configuration would do to the paper's
integrator (:func:`tau_bound_s`, :func:`check_run`) without touching a State.
No ROS here.
"""
import hashlib
import math
import os
import types
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from . import audit
from .newton import solver as newton
from .scene import topology as topo
from .scene.bloom import (assemble_flower, bloom_rest_factors, place_radially,
                    upright_pillar_positions)
from .dynamics.collision import interior_cross_sections
from .geometry.tets import CELL_TETS
from .scene.config import SCOPE_NONE, SHORT_STEP_SOLVERS, spring_constants
from .parameters import check_config
from .dynamics.integrator import integrator_coefficients
from .dynamics.relaxation import Collision, Nodes, Springs, Workspace, relax
from .dynamics.stability import largest_stiffness_eigenvalue, stable_tau
from .scene.variation import rest_length_factors

# The bent pillar of the bloom is relaxed far tighter than a fade's delta_x: the
# integrator creeps along the pillar's slow bending mode, and stopping at 1e-6 m per step
# leaves the lower half leaning inward, tens of mm short of the rest shape. 1e-9 m per
# step is within 0.3 mm of it.
BLOOM_DELTA_X_M = 1e-9
BLOOM_MAX_STEPS = 3_000_000
# What the bent pillar depends on: the key of its on-disk cache.
_BLOOM_FIELDS = ('sections', 'pillar_height_m', 'width_base_m', 'width_tip_m', 'thickness_base_m',
                 'thickness_tip_m', 'node_mass_kg', 'k_pillar_along', 'k_pillar_across',
                 'k_pillar_diagonal', 'k_membrane_along', 'k_membrane_across',
                 'k_membrane_diagonal', 'bloom_outer_contraction', 'bloom_profile_exponent',
                 'gravity_mps2', 'alpha', 'tau_s')


@dataclass(frozen=True, eq=False)
class Moves:
    """What a long step solves: the fixed nodes (``fixed_mask`` [node_count] bool), the
    free ones (``free_nodes`` int32), the springs that act (``active`` indices) and the
    Newton problem over them (``rest_problem``, :class:`.newton.RestProblem`). The fade's
    (:attr:`Model.fading`) and the opening's (:attr:`Model.opening`) differ."""

    fixed_mask: np.ndarray
    free_nodes: np.ndarray
    active: np.ndarray
    rest_problem: object


@dataclass(frozen=True, eq=False)
class Model:
    """A scene's structure, springs, masses and bloom, read-only (see the module docstring).

    Arrays: ``spring_i``, ``spring_j`` [spring_count] node indices, ``spring_k`` [N/m],
    ``node_mass`` [node_count] kg, ``gravity_force`` [node_count, 3] N, ``damping_c``
    [N s/m] (c = alpha sqrt(k_max m)), ``coeffs`` the exponential integrator's coefficients
    at ``config.tau_s``, ``collision_triangles`` the surface and the cross-sections between
    cells, ``tip_nodes`` / ``pillar_tip_nodes`` the nodes of the last section (of the
    pillars), ``bud_assembly`` and ``bloom_positions`` [node_count, 3] m, the bud's and the
    bloom's rest lengths [spring_count] m, ``cell_tet_signs`` the bloom's tetrahedron
    orientations (what "not inverted" means), ``tau_max_s`` [s] the largest stable short
    step over the configured fade, ``pillar_bloom_tau_max`` [s] the bent pillar's,
    ``settle_tau_max_s`` [s] the assembled bloom's as it settles under gravity.
    ``config`` is the configuration it was built from; only its gammas may differ from a
    State's (they change while running).
    """

    config: object
    topology: topo.Topology
    nbr_ptr: np.ndarray
    nbr_idx: np.ndarray
    spring_i: np.ndarray
    spring_j: np.ndarray
    spring_k: np.ndarray
    node_mass: np.ndarray
    gravity_force: np.ndarray
    damping_c: float
    coeffs: tuple
    pillar_tip_nodes: np.ndarray
    tip_nodes: np.ndarray
    collision_triangles: np.ndarray
    bud_assembly: np.ndarray
    spring_bud_rest: np.ndarray
    spring_bloom_rest: np.ndarray
    bloom_positions: np.ndarray
    cell_tet_signs: np.ndarray
    fading: Moves
    tau_max_s: float
    pillar_bloom_tau_max: float
    settle_tau_max_s: float
    # The one cache of the tau verdict: the fade's bound [s] per contraction limit
    # (gamma_i, gamma_o, w). It depends on the model and the limit only, so a slider going
    # back and forth costs one power iteration per value (~25 ms for the flower).
    tau_bounds: dict = field(default_factory=dict, repr=False)
    _bud_rest: dict = field(default_factory=dict, repr=False)

    @cached_property
    def opening(self):
        """What moves while the bud opens (:class:`Moves`): all but the base, every spring
        (the lower half flares as it opens); cell volumes measured at the bud. Built on
        first use: a fade from the bloom never needs it."""
        t = self.topology
        fixed = t.node_section == 0
        problem = newton.build_problem(
            free_mask=~fixed, spring_i=self.spring_i, spring_j=self.spring_j,
            triangles=t.triangles, cells=t.cells, cell_tets=CELL_TETS,
            reference_positions=self.bud_assembly)
        return Moves(fixed, np.flatnonzero(~fixed).astype(np.int32),
                     np.arange(t.spring_count), problem)

    def bud_at_rest(self, cfg):
        """The bud settled under gravity at its own rest lengths [node_count, 3] m (Newton
        with ``cfg``'s residual, iteration cap and barriers, like a long step), computed
        once per model and those settings. Read-only: copy before stepping it."""
        options = newton_options(cfg)
        key = (cfg.residual_tolerance_n, cfg.max_short_steps, tuple(sorted(options.items())))
        x = self._bud_rest.get(key)
        if x is None:
            x = self.bud_assembly.copy()
            newton.solve_rest_state(
                x, self.opening.rest_problem, self.spring_i, self.spring_j, self.spring_k,
                self.spring_bud_rest, self.gravity_force,
                residual_tolerance_n=cfg.residual_tolerance_n,
                max_iterations=cfg.max_short_steps, **options)
            x.flags.writeable = False
            self._bud_rest[key] = x
        return x


# No node moves farther in one Newton iteration [m]: a tenth of the flower's smallest
# cell dimension at the tip, so a step through soft bending modes cannot fling a node.
NEWTON_MAX_MOVE_M = 2e-3


def newton_options(cfg):
    """The contact and cell-volume settings of every Newton solve under ``cfg``."""
    return dict(d_hat_m=cfg.barrier_distance_m, barrier_stiffness=cfg.barrier_stiffness,
                volume_activation=cfg.cell_volume_activation,
                volume_stiffness_pa=cfg.cell_volume_stiffness_pa,
                max_move_m=NEWTON_MAX_MOVE_M)


def build_model(cfg):
    """The :class:`Model` of configuration ``cfg`` (checked first: ValueError names the
    first bad parameter, or says which tau is unstable for the bloom or, where the paper's
    short steps run the fade, for the fade: :func:`check_run`)."""
    check_config(cfg)
    if cfg.scene == 'pillar':
        t = topo.pillar_topology(cfg.sections)
    else:
        t = topo.flower_topology(cfg.sections, cfg.membrane_columns, cfg.pillar_count)
    nbr_ptr, nbr_idx = topo.node_neighbours(t)
    k = spring_constants(t, cfg)
    damping_c = cfg.alpha * math.sqrt(float(k.max()) * cfg.node_mass_kg)
    node_mass = np.full(t.node_count, cfg.node_mass_kg)
    gravity_force = np.zeros((t.node_count, 3))
    gravity_force[:, 2] = -cfg.gravity_mps2 * node_mass
    # Collision faces: the surface plus the cross-sections between cells.
    cell_section = t.node_section[t.cells].min(axis=1)
    parts = types.SimpleNamespace(
        config=cfg, topology=t, nbr_ptr=nbr_ptr, nbr_idx=nbr_idx,
        spring_i=np.ascontiguousarray(t.spring_indices[:, 0]),
        spring_j=np.ascontiguousarray(t.spring_indices[:, 1]), spring_k=k,
        node_mass=node_mass, gravity_force=gravity_force, damping_c=damping_c,
        coeffs=integrator_coefficients(node_mass, damping_c, cfg.tau_s),
        pillar_tip_nodes=np.flatnonzero(
            (t.node_section == t.sections) & (t.node_part == topo.PILLAR)).astype(np.int32),
        tip_nodes=np.flatnonzero(t.node_section == t.sections).astype(np.int32),
        collision_triangles=np.ascontiguousarray(np.concatenate(
            [t.triangles, interior_cross_sections(t.cells, cell_section)])))
    bloom = _build_bloom(parts, cfg)
    _check_whole(bloom['bloom_positions'], t.triangles)
    fixed = t.node_section <= t.sections // 2 if cfg.fix_lower_half else t.node_section == 0
    active = np.flatnonzero(~(fixed[parts.spring_i] & fixed[parts.spring_j]))
    rest_problem = newton.build_problem(
        free_mask=~fixed, spring_i=parts.spring_i[active], spring_j=parts.spring_j[active],
        triangles=t.triangles, cells=t.cells, cell_tets=CELL_TETS,
        reference_positions=bloom['bloom_positions'])
    fading = Moves(fixed, np.flatnonzero(~fixed).astype(np.int32), active, rest_problem)
    model = Model(**vars(parts), **bloom, fading=fading,
                  cell_tet_signs=audit.cell_tet_signs(bloom['bloom_positions'], t.cells))
    # _build_bloom computed the configured limit's bound (tau_max_s, at the assembled
    # flower before it settles): the verdict for that limit, checked against it.
    model.tau_bounds[_limit(cfg)] = model.tau_max_s
    _check_short_step(model, cfg)
    return model


def _build_bloom(parts, cfg):
    """The bloom (2.3) and the bud of ``parts`` (the model's arrays so far): their
    positions and rest lengths and the tau bounds, as a dict of :class:`Model` fields."""
    t = parts.topology
    D = t.sections
    pillar_topology = topo.pillar_topology(D)
    upright = upright_pillar_positions(
        pillar_topology, height_m=cfg.pillar_height_m, width_base_m=cfg.width_base_m,
        width_tip_m=cfg.width_tip_m, thickness_base_m=cfg.thickness_base_m,
        thickness_tip_m=cfg.thickness_tip_m)
    # Bend one upright pillar open (Fig. 3) in its own frame.
    bent, bent_rest, pillar_tau_max = _bend_pillar(cfg, pillar_topology, upright,
                                                   parts.damping_c)
    idx = t.spring_indices
    if cfg.scene == 'pillar':
        x = place_radially(bent, 0.0, cfg.base_radius_m)
        bud = place_radially(upright, 0.0, cfg.base_radius_m)
        rest = bent_rest.copy()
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
    # The seeded imperfection (variation.py) goes in before the bloom settles, so the
    # perturbed flower starts at rest; for variation 0 every factor is exactly 1.0.
    rest = rest * rest_length_factors(t.spring_count, cfg.variation, cfg.seed)
    fixed = t.node_section <= D // 2 if cfg.fix_lower_half else t.node_section == 0
    # The fade's bound; only the paper's short steps need it (build_model checks it then).
    tau_max_s = _tau_bound(parts, x, rest * limit_factors(t, cfg), ~fixed)[0]
    # The assembled flower settles under gravity with the bloom rest lengths: that resting
    # state is the bloom, t = 0 of the fade. Its short steps need their own bound: stiff
    # membranes (k_membrane_* 1e4 N/m at the default tau) made it diverge unchecked.
    settling = t.node_section != 0
    settle_tau_max = _tau_bound(parts, x, rest, settling)[0]
    _check_tau(cfg.tau_s, settle_tau_max, SETTLE_BOUND)
    v = np.zeros_like(x)
    relax_short_steps(parts, cfg, x, v, rest, np.flatnonzero(settling).astype(np.int32),
                      delta_x=cfg.delta_x_m * 0.1, max_steps=max(cfg.max_short_steps, 200000),
                      scope=SCOPE_NONE, active=np.arange(t.spring_count),
                      collision_state=np.zeros(1, np.int64))
    return dict(bud_assembly=bud,
                spring_bud_rest=np.linalg.norm(bud[idx[:, 0]] - bud[idx[:, 1]], axis=1),
                spring_bloom_rest=rest, bloom_positions=x, tau_max_s=tau_max_s,
                pillar_bloom_tau_max=pillar_tau_max, settle_tau_max_s=settle_tau_max)


def _check_whole(bloom_positions, triangles):
    """Refuse a bloom that passes through itself (ValueError with the parameters that shape
    it): neither solver can take a crossing back, and the newton solver's contact barrier
    cannot see one. Found at the ranges' ends: membrane_columns 0 (membranes spanned
    straight through the pillars' sides), 12 pillars, 5 cm wide or thick pillars, a
    0.5 mm base radius, pillars too soft or too heavy to stand."""
    crossings = audit.self_intersections(bloom_positions, triangles)[0]
    if crossings:
        raise ValueError(
            f'the bloom passes through itself: {crossings} surface edges cross its faces '
            'once it has settled under gravity. Its shape (pillar_count, base_radius_m, '
            'width_base_m, width_tip_m, thickness_base_m, thickness_tip_m, pillar_height_m, '
            'membrane_columns, variation) overlaps, or its springs (k_pillar_*, '
            'k_membrane_*) do not hold node_mass_kg up under gravity_mps2')


def _bend_pillar(cfg, topology, upright, damping_c):
    """One upright pillar (``upright`` [N, 3] m) bent open by its contracted outer
    springs (Fig. 3): (bent positions [m], its rest lengths [m], its tau bound [s]).
    Relaxed to BLOOM_DELTA_X_M; the result depends only on the configuration and is
    cached on disk (:func:`bloom_cache_dir`)."""
    idx = topology.spring_indices
    lengths = np.linalg.norm(upright[idx[:, 0]] - upright[idx[:, 1]], axis=1)
    rest = lengths * bloom_rest_factors(
        topology, np.ones(topology.spring_count, bool),
        outer_contraction=cfg.bloom_outer_contraction,
        profile_exponent=cfg.bloom_profile_exponent)
    k = spring_constants(topology, cfg)
    free = np.flatnonzero(topology.node_section != 0).astype(np.int32)
    mass = np.full(topology.node_count, cfg.node_mass_kg)
    gravity = np.zeros((topology.node_count, 3))
    gravity[:, 2] = -cfg.gravity_mps2 * mass
    lam = largest_stiffness_eigenvalue(upright, idx[:, 0].copy(), idx[:, 1].copy(), k, rest,
                                       topology.node_section != 0)
    tau_max = stable_tau(lam, cfg.node_mass_kg, damping_c)
    _check_tau(cfg.tau_s, tau_max, PILLAR_BOUND)
    key = bloom_cache_key(cfg)
    cached = _bloom_cache_load(key, upright.shape)
    if cached is not None:
        return cached, rest, tau_max
    x = upright.copy()
    v = np.zeros_like(x)
    decay, drift, gain, vgain = integrator_coefficients(mass, damping_c, cfg.tau_s)
    nbr_ptr, nbr_idx = topo.node_neighbours(topology)
    relax(x, v, Springs(idx[:, 0].copy(), idx[:, 1].copy(), k, rest),
          Nodes(free, gravity, np.zeros(topology.node_count), decay, drift, gain, vgain),
          Collision(SCOPE_NONE, True, topology.triangles, nbr_ptr, nbr_idx, free[:0],
                    cfg.contact_margin_m, cfg.contact_offset_m, -1.0, 0.0, 0.0),
          Workspace(x.copy(), x.copy(), np.empty_like(x),
                    np.zeros(topology.node_count, np.int8), np.zeros(1, np.int64)),
          BLOOM_DELTA_X_M, BLOOM_MAX_STEPS, False)
    _bloom_cache_store(key, x)
    return x, rest, tau_max


def relax_short_steps(model, cfg, x, v, rest, free_nodes, *, delta_x, max_steps, scope,
                      active, collision_state, audit=False):
    """The paper's short steps (:func:`.relaxation.relax`) on ``x``, ``v`` [node_count, 3]
    (m, m/s; in place) at rest lengths ``rest`` [spring_count] m, stepping ``free_nodes``
    with the springs ``active`` until every node moves less than ``delta_x`` [m] in one
    step or ``max_steps``. ``model``: a :class:`Model` (or the same arrays while one is
    built), ``cfg`` its contact settings, ``collision_state`` the paper's collision phase
    (int64 [1], kept across calls). Returns (the kernel's stats, contact flags int8 per
    node)."""
    decay, drift, gain, vgain = model.coeffs
    # Step-start positions: the kernel refreshes only the free nodes, so the fixed
    # ones (corners of faces too) must start right, not as uninitialised memory.
    scratch = x.copy()
    build = x.copy()
    force = np.empty_like(x)
    flags = np.zeros(x.shape[0], dtype=np.int8)
    stats = relax(x, v,
                  Springs(model.spring_i[active], model.spring_j[active],
                          model.spring_k[active], rest[active]),
                  Nodes(free_nodes, model.gravity_force, inverse_mass(model, free_nodes),
                        decay, drift, gain, vgain),
                  Collision(scope, cfg.axis_window, model.collision_triangles, model.nbr_ptr,
                            model.nbr_idx, model.tip_nodes, cfg.contact_margin_m,
                            cfg.contact_offset_m, 0.0, cfg.contact_thickness_m,
                            cfg.contact_stiffness),
                  Workspace(scratch, build, force, flags, collision_state),
                  delta_x, max_steps, audit)
    return stats, flags


def inverse_mass(model, free_nodes):
    """1 / mass [1/kg] of ``free_nodes``, 0 for every other node (the fixed ones)."""
    inv = np.zeros(model.topology.node_count)
    inv[free_nodes] = 1.0 / model.node_mass[free_nodes]
    return inv


# ----- the tau bound: pure functions of (model, configuration) ----------------------------
def limit_factors(topology, cfg):
    """Rest-length factors [-] per spring at the limit contraction 1 - gamma of ``cfg``
    (inner, outer, and between-layer springs weighted by ``between_weight``)."""
    f = np.empty(topology.spring_count)
    layer = topology.spring_layer
    fi, fo = 1 - cfg.gamma_inner, 1 - cfg.gamma_outer
    f[layer == topo.INNER] = fi
    f[layer == topo.OUTER] = fo
    f[layer == topo.BETWEEN] = cfg.between_weight * fi + (1 - cfg.between_weight) * fo
    return f


def _tau_bound(model, x, rest, free_mask):
    """(largest stable short step [s], stiffness eigenvalue [N/m]) at x, rest."""
    lam = largest_stiffness_eigenvalue(x, model.spring_i, model.spring_j, model.spring_k,
                                       rest, free_mask)
    return stable_tau(lam, float(model.node_mass.min()), model.damping_c), lam


# What each bloom bound is the bound of, as a refusal says it.
PILLAR_BOUND = 'the bloom of a pillar'
SETTLE_BOUND = 'the bloom settling under gravity'


def _check_tau(tau_s, bound_s, what):
    if tau_s > bound_s:
        raise ValueError(f'tau_s = {tau_s:.4g} s is unstable for {what}: the largest stable '
                         f'short step is {bound_s:.4g} s')


def _limit(cfg):
    return (float(cfg.gamma_inner), float(cfg.gamma_outer), float(cfg.between_weight))


def tau_bound_s(model, cfg):
    """The largest stable short step [s] of the paper's integrator for ``model`` over a
    fade to the contraction limits of ``cfg``: at the bloom and the limit contraction
    (where the springs are stiffest). Computed once per limit (``model.tau_bounds``)."""
    limit = _limit(cfg)
    bound = model.tau_bounds.get(limit)
    if bound is None:
        rest = model.spring_bloom_rest * limit_factors(model.topology, cfg)
        bound = _tau_bound(model, model.bloom_positions, rest, ~model.fading.fixed_mask)[0]
        model.tau_bounds[limit] = bound
    return bound


def check_run(model, cfg):
    """Raise ValueError with the reason unless ``model`` may run under ``cfg``: its values
    pass :func:`..parameters.check_config`, and the short step (the model's, which its
    integrator coefficients hold, or ``cfg``'s, which a rebuild would take) is stable for
    the bloom, built by short steps whatever the solver, and, only where the paper's short
    steps run the fade (``solver`` in :data:`.config.SHORT_STEP_SOLVERS`), for the fade to
    ``cfg``'s contraction limits (:func:`tau_bound_s`). Newton has no short step in the
    fade: it is never refused for the fade's bound. Changes nothing but the bound's
    cache."""
    check_config(cfg)
    _check_short_step(model, cfg)


def _check_short_step(model, cfg):
    tau = max(cfg.tau_s, model.config.tau_s)
    _check_tau(tau, model.pillar_bloom_tau_max, PILLAR_BOUND)
    _check_tau(tau, model.settle_tau_max_s, SETTLE_BOUND)
    if cfg.solver in SHORT_STEP_SOLVERS:
        bound = tau_bound_s(model, cfg)
        if tau > bound:
            raise ValueError(
                f"tau_s = {tau:.4g} s is unstable for the paper's short steps (solver "
                f'dynamics) fading to gamma_inner = {cfg.gamma_inner:.6g}, gamma_outer = '
                f'{cfg.gamma_outer:.6g}: the largest stable short step is {bound:.4g} s '
                f'(damping c = {model.damping_c:.4g} N s/m); the newton solver has no '
                'short step and no such bound')


# ----- the bent pillar's on-disk cache -----------------------------------------------------
def bloom_cache_dir():
    """Where bent pillars are cached: $ASAGAO_CACHE_DIR or ~/.cache/asagao_ros."""
    return os.environ.get('ASAGAO_CACHE_DIR') or os.path.join(
        os.path.expanduser('~'), '.cache', 'asagao_ros')


def bloom_cache_key(cfg):
    """The key [16 hex digits] of ``cfg``'s bent pillar in the bloom cache: configurations
    with one key share one bloom."""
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
