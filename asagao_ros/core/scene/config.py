"""The configuration of a scene: every parameter of the model, the solvers and the node's
core, with its domain (:func:`validate_config`). No ROS here; the parameter table
(:mod:`.parameters`) maps ROS parameters onto these fields.
"""
import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from . import topology as topo
from .opening import START_STATES
from ..dynamics.relaxation import SCOPE_ALL, SCOPE_NONE, SCOPE_TIPS_FIRST
from .variation import MAX_VARIATION

SCENES = ('pillar', 'flower')
# How a long step reaches rest: Newton on springs, gravity, contact barrier and cell
# volumes (the default, :mod:`asagao_ros.core.newton`: the rest state to a force
# residual, no self-intersection, no inverted cell), or the paper's short steps with its
# node-face collision until the delta_x rule (``dynamics``, params/paper.yaml and the
# fast / live presets: faster, but the curled petal passes through itself).
SOLVERS = ('dynamics', 'newton')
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
    # Natural variation (:mod:`.variation`): bloom rest lengths times 1 + variation u,
    # u uniform in [-1, 1] per spring, drawn from ``seed``. Not in the paper.
    variation: float = 0.02
    seed: int = 0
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
    solver: str = 'newton'               # 'dynamics': the paper's short steps
    # [N] the newton stopping rule. 1e-7: chosen where the flower's 5 h fade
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


def spring_constants(topology, cfg):
    """Stiffness [N/m] of every spring of ``topology`` from the six constants of ``cfg``
    (by part and kind, paper Table 2)."""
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
    if not 0.0 <= cfg.variation <= MAX_VARIATION:
        raise ValueError(f'variation must be in [0, {MAX_VARIATION}], got {cfg.variation!r}')
    if not 0 <= cfg.seed < 2**31:
        raise ValueError(f'seed must be in [0, 2^31), got {cfg.seed!r}')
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
