"""The configuration of a scene, in the five parts a value belongs to, and
:class:`SimConfig`, all of them in one flat record. No ROS here; the parameter table
(:mod:`..parameters`) maps ROS parameters onto these fields and holds every range
(:func:`..parameters.check_config` is the one check).

Who sets a value and who reads it:

* :class:`SceneConfig`: fixed when the scene is built (start-up and ``~/reset``): the
  structure, geometry, masses, springs, bloom, the wilt schedule's shape and the paper's
  integrator constants; the static Model bakes them in.
* :class:`Control`: what a user steers while the flower fades: the contraction limits.
* :class:`NewtonOptions` and :class:`DynamicsOptions`: each solver's own settings, read
  by that solver only (:data:`..simulation.SOLVER_STEPS` picks the solver).
* :class:`PlayerOptions`: how plant time is stepped: the solver, the long steps and the
  iteration cap of one.
"""
import dataclasses
from dataclasses import dataclass

import numpy as np

from . import topology as topo

SCENES = ('pillar', 'flower')
# How a long step reaches rest: Newton on springs, gravity, contact barrier and cell
# volumes (the default, :mod:`asagao_ros.core.newton`: the rest state to a force
# residual, no self-intersection, no inverted cell), or the paper's short steps with its
# node-face collision until the delta_x rule (``dynamics``, params/paper.yaml and the
# fast / live presets: faster, but the curled petal passes through itself).
SOLVERS = ('dynamics', 'newton')
# The solvers that fade by the paper's short steps: only their tau has the fade's
# stability bound (:func:`.model.check_run`).
SHORT_STEP_SOLVERS = ('dynamics',)
# Which nodes the paper's node-face collision tests, as the codes its kernels read.
SCOPE_NONE, SCOPE_TIPS_FIRST, SCOPE_ALL = 0, 1, 2
COLLISION_SCOPES = {'none': SCOPE_NONE, 'tips_first': SCOPE_TIPS_FIRST, 'all': SCOPE_ALL}


@dataclass(frozen=True)
class SceneConfig:
    """What the static Model and the wilt schedule are built from, SI units. Defaults are
    the paper's (Tables 2-3) except where noted."""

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
    fade_duration_h: float = 5.0        # t in f(t) is hours / fade_duration_h
    decay_rate_a: float = -5.0
    between_weight: float = 0.5         # layer-crossing springs: w f_i + (1 - w) f_o
    gravity_mps2: float = 9.8
    alpha: float = 20.0                 # c = alpha sqrt(k_max m)
    tau_s: float = 4e-4                 # paper 1e-3 s is unstable in SI units (see README)
    fix_lower_half: bool = True          # the paper's cut (2.5): the tube is not stepped
    start: str = 'bloom'                 # 'bud': plant time starts at the closed bud
    bloom_duration_h: float = 2.0        # the bud opens over this before full bloom [h]


@dataclass(frozen=True)
class Control:
    """The contraction limits a user steers while running: rest lengths tend to
    1 - gamma per layer (changed continuously, ``Simulation.apply``)."""

    gamma_inner: float = 0.7
    gamma_outer: float = 0.05


@dataclass(frozen=True)
class NewtonOptions:
    """The Newton solver's settings (:mod:`..newton`), read at every solve."""

    # [N] the stopping rule. 1e-7: 0.2 % of a node's weight, so a long step ends at rest
    # by any measure; the flower's distributions at 1e-4 .. 1e-8 N are not told apart
    # from the 1e-9 N reference's and cost the same (msg_docs/tradeoff.md).
    residual_tolerance_n: float = 1e-7
    barrier_distance_m: float = 1e-4     # d_hat: contact acts between pairs closer than this
    barrier_stiffness: float = 100.0     # kappa [N/m] of the contact barrier
    cell_volume_activation: float = 0.1  # a tet below this fraction of its bloom volume resists
    cell_volume_stiffness_pa: float = 1e6  # [Pa] of that resistance


@dataclass(frozen=True)
class DynamicsOptions:
    """The paper's short steps' settings (:mod:`..dynamics`): the stability rule and its
    node-face collision."""

    delta_x_m: float = 1e-6
    collision_scope: str = 'all'         # 'tips_first' is the paper's cut (2.5)
    axis_window: bool = False            # True: the paper's axis window; False: a grid
    contact_margin_m: float = 1.2e-3     # skin of the candidate (node, face) lists
    contact_offset_m: float = 1e-5       # a node put back on a face sits this far off it
    contact_thickness_m: float = 5e-4    # resting contacts push apart closer than this
    contact_stiffness: float = 300.0     # [N/m] of that push
    audit_crossings: bool = False


@dataclass(frozen=True)
class PlayerOptions:
    """How plant time is stepped: which solver brings a long step to rest, how long the
    long steps are and how many iterations (or short steps) one may take."""

    solver: str = 'newton'               # 'dynamics': the paper's short steps
    long_step_h: float = 0.5
    opening_long_step_h: float = 0.125   # long step while it opens [h]
    max_short_steps: int = 200000


#: Part name -> its dataclass, in SimConfig's field order.
CONFIG_PARTS = {'scene_config': SceneConfig, 'control': Control, 'newton': NewtonOptions,
                'dynamics': DynamicsOptions, 'player': PlayerOptions}
#: SimConfig field -> the name of the part it belongs to.
PART_OF = {f.name: part for part, cls in CONFIG_PARTS.items()
           for f in dataclasses.fields(cls)}


def _part(name, cls):
    fields = tuple(f.name for f in dataclasses.fields(cls))

    def get(self):
        return cls(**{field: getattr(self, field) for field in fields})
    return property(get, doc=f'The :class:`{cls.__name__}` part of this configuration.')


def _replace(self, **changes):
    """A copy with ``changes`` applied."""
    return dataclasses.replace(self, **changes)


# Every field of the five parts in one flat record, the form the parameter table, the
# params files, the tests and the benches build (``SimConfig(gamma_inner=0.5)``,
# ``cfg.replace(...)``); ``cfg.control``, ``cfg.newton``, ... read one part.
SimConfig = dataclasses.make_dataclass(
    'SimConfig',
    [(f.name, f.type, dataclasses.field(default=f.default))
     for cls in CONFIG_PARTS.values() for f in dataclasses.fields(cls)],
    namespace={'replace': _replace,
               **{part: _part(part, cls) for part, cls in CONFIG_PARTS.items()},
               '__doc__': 'Every parameter of a scene, SI units: the fields of '
                          + ', '.join(cls.__name__ for cls in CONFIG_PARTS.values())
                          + ' in one record.'})
SimConfig.__module__ = __name__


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


