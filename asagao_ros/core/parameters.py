"""One declarative table of the simulator's parameters (no ROS here).

Every :class:`asagao_ros.core.SimConfig` field a user can set, plus the node's own ones,
is one :class:`ParamSpec` row: name, type, default, unit, range, when it takes effect, and
what it means. From this table the node declares its ROS parameters (descriptors with
ranges, read-only flags and a description naming the unit), validates values, builds the
``SimConfig``, the core checks a configuration (:func:`check_config`: the table is the
only home of a range) and ``msg_docs/asagao_sim.md`` lists the parameters; a test fails
when the two disagree. The idea is PickNikRobotics generate_parameter_library's, without its
build-time code generation.

Defaults of the SimConfig fields are read from ``SimConfig()`` so they never drift.

When a value takes effect (``apply``):

* ``startup``: read once at construction (from ``--params-file`` or ``-p``), read-only
  afterwards. Scene, resolution, geometry, masses, spring constants and the bloom shape:
  changing them means a different flower, so start another node.
* ``reset``: may be set while running, is validated at once, and is applied on the next
  ``~/reset`` (which rebuilds the scene). Numerics the running model has baked in: the
  short step, damping, gravity, the wilt schedule's shape and the collision set-up.
* ``live``: applied while running, checked once (``Simulation.check``) and applied once
  (``Simulation.apply``): the gammas go into the wilt schedule, so the contraction
  continues without a jump; solver options, publishing, time mapping and step budgets
  apply from the next frame.
"""
import dataclasses
import math
from dataclasses import dataclass

from .clock import DEFAULT_PLANT_HOURS_PER_SECOND
from .scene.opening import START_STATES
from .scene.config import COLLISION_SCOPES, PART_OF, SCENES, SOLVERS, SimConfig
from .scene.variation import MAX_VARIATION

DOUBLE, INTEGER, BOOL, STRING, DOUBLE_ARRAY = 'double', 'integer', 'bool', 'string', 'double[]'
STARTUP, RESET, LIVE = 'startup', 'reset', 'live'

# Largest short step a user may ask for [s]: the paper's tau = 1 ms. With the paper's
# constants in SI units that is above the fade's stability bound (about 0.54 ms for the
# default flower); the core computes the bound and, where the paper's short steps run the
# fade (solver dynamics), refuses a larger tau with its reason (.model.check_run).
TAU_LIMIT_S = 1e-3

_CFG = SimConfig()


@dataclass(frozen=True)
class ParamSpec:
    """One parameter. ``range`` is (from_value, to_value, step) for numbers (step 0 = any
    value in between), ``choices`` the allowed strings; ``config`` marks a SimConfig field."""

    name: str
    type: str
    default: object
    unit: str
    doc: str
    apply: str = LIVE
    range: tuple = None
    choices: tuple = ()
    config: bool = False

    @property
    def part(self):
        """The configuration part of a SimConfig field (``'scene_config'``, ``'control'``,
        ``'newton'``, ``'dynamics'``, ``'player'``; :data:`.scene.config.CONFIG_PARTS`), or
        None for the node's own parameters."""
        return PART_OF.get(self.name) if self.config else None

    @property
    def read_only(self):
        """Read-only once the node runs (set only at start-up)."""
        return self.apply == STARTUP

    @property
    def when(self):
        """How the value takes effect, in words."""
        return {STARTUP: 'read-only, set at start-up',
                RESET: 'applied on ~/reset',
                LIVE: 'changeable while running'}[self.apply]

    def range_text(self):
        """The allowed values in words, e.g. '[0, 0.95]' or 'one of pillar, flower'."""
        if self.choices:
            return 'one of ' + ', '.join(self.choices)
        if self.range is not None:
            low, high, step = self.range
            text = f'[{_num(low)}, {_num(high)}]'
            return text + (f' in steps of {_num(step)}' if step else '')
        if self.type == DOUBLE_ARRAY:
            return '3 finite values'
        return ''

    def description(self):
        """The ROS ParameterDescriptor description: meaning, unit, range and when applied."""
        parts = [self.doc.rstrip('.') + '.']
        if self.unit:
            parts.append(f'Unit: {self.unit}.')
        if self.range_text():
            parts.append(f'Range: {self.range_text()}.')
        parts.append(self.when[0].upper() + self.when[1:] + '.')
        return ' '.join(parts)


def _num(value):
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)


def _cfg(name, unit, doc, apply, range=None, choices=()):
    """A row for the SimConfig field ``name`` with its default taken from SimConfig().

    None if SimConfig has no such field (then the row is left out, and the table test
    names the mismatch instead of every import failing).
    """
    if not hasattr(_CFG, name):
        return None
    default = getattr(_CFG, name)
    kind = {bool: BOOL, int: INTEGER, float: DOUBLE, str: STRING}[type(default)]
    return ParamSpec(name, kind, default, unit, doc, apply, range, choices, config=True)


_MM = (0.0005, 0.05, 0.0)   # widths and thicknesses [m]
_K = (0.01, 10000.0, 0.0)   # spring constants [N/m]
_GAMMA = (0.0, 0.95, 0.0)   # contraction limits: rest lengths stay at least 5 % long

PARAMETERS = (
    # --- scene and resolution (startup) -----------------------------------------------
    _cfg('scene', '', 'What is simulated: one pillar (rib) or the whole flower',
         STARTUP, choices=SCENES),
    _cfg('sections', '', 'Sections D from base to tip of every pillar and membrane',
         STARTUP, (2, 200, 1)),
    _cfg('membrane_columns', '', 'Own node columns of each membrane between two pillars',
         STARTUP, (0, 20, 1)),
    _cfg('pillar_count', '', 'Pillars (ribs) around the flower; membranes span neighbours',
         STARTUP, (2, 12, 1)),
    # --- geometry and masses (startup) ------------------------------------------------
    _cfg('pillar_height_m', 'm', 'Upright pillar height L before the bloom bends it',
         STARTUP, (0.005, 0.5, 0.0)),
    _cfg('base_radius_m', 'm', 'Radius R of the base circle the pillars stand on',
         STARTUP, (0.0005, 0.1, 0.0)),
    _cfg('width_base_m', 'm', 'Pillar width W_b at the base', STARTUP, _MM),
    _cfg('width_tip_m', 'm', 'Pillar width W_t at the tip', STARTUP, _MM),
    _cfg('thickness_base_m', 'm', 'Pillar thickness T_b (inner to outer) at the base',
         STARTUP, _MM),
    _cfg('thickness_tip_m', 'm', 'Pillar thickness T_t at the tip', STARTUP, _MM),
    _cfg('node_mass_kg', 'kg', 'Mass m of every node', STARTUP, (1e-8, 1e-2, 0.0)),
    _cfg('k_pillar_along', 'N/m', 'Pillar spring constant k_pv along the rib', STARTUP, _K),
    _cfg('k_pillar_across', 'N/m', 'Pillar spring constant k_ph across the rib',
         STARTUP, _K),
    _cfg('k_pillar_diagonal', 'N/m', 'Pillar spring constant k_pd of the diagonals',
         STARTUP, _K),
    _cfg('k_membrane_along', 'N/m', 'Membrane spring constant along', STARTUP, _K),
    _cfg('k_membrane_across', 'N/m', 'Membrane spring constant across', STARTUP, _K),
    _cfg('k_membrane_diagonal', 'N/m', 'Membrane spring constant of the diagonals',
         STARTUP, _K),
    _cfg('bloom_outer_contraction', '',
         'Contraction of the outer springs that bends an upright pillar open at the tip '
         '(not in the paper; sets the funnel opening)', STARTUP, (0.0, 0.49, 0.0)),
    _cfg('bloom_profile_exponent', '',
         'Exponent p of the bloom contraction profile (section / D) ** p along the pillar',
         STARTUP, (0.1, 10.0, 0.0)),
    _cfg('variation', '',
         'Natural variation: every bloom rest length times 1 + variation u, u uniform in '
         '[-1, 1] per spring from seed, so the seed (not round-off) picks how the symmetric '
         'bloom buckles; 0 = the exact five-fold symmetric flower', STARTUP,
         (0.0, MAX_VARIATION, 0.0)),
    _cfg('seed', '', 'Seed of the natural variation: one seed, one flower (bit-identical '
         'runs); a garden gives flower k the seed + k', STARTUP, (0, 2**31 - 1, 1)),
    # --- wilting (live gammas, reset schedule) ---------------------------------------
    _cfg('gamma_inner', '',
         'Limit contraction gamma_i of the inner layer: rest lengths tend to 1 - gamma_i',
         LIVE, _GAMMA),
    _cfg('gamma_outer', '',
         'Limit contraction gamma_o of the outer layer (gamma_i > gamma_o rolls the rim '
         'inward)', LIVE, _GAMMA),
    _cfg('fade_duration_h', 'h', 'Plant time that normalises t in f(t) = gamma e^(a t) + '
         '1 - gamma', RESET, (0.01, 1000.0, 0.0)),
    _cfg('decay_rate_a', '', 'Decay rate a of the contraction f(t)', RESET,
         (-100.0, -0.01, 0.0)),
    _cfg('between_weight', '', 'Weight w of the inner layer for springs between the '
         'layers: f = w f_i + (1 - w) f_o', RESET, (0.0, 1.0, 0.0)),
    # --- the opening (reset) -----------------------------------------------------------
    _cfg('start', '', 'Where plant time starts: the bloom (plant time 0, the paper) or the '
         'closed bud of upright pillars (plant time -bloom_duration_h), which opens to the '
         'bloom through the same solver and contact before the fade', RESET,
         choices=START_STATES),
    _cfg('bloom_duration_h', 'h', 'Plant time the bud takes to open to full bloom (with '
         'start: bud)', RESET, (0.01, 100.0, 0.0)),
    _cfg('opening_long_step_h', 'h', 'Plant time of one long step while the bud opens (the '
         'rest lengths change faster than in the fade, and a solve from the last rest state '
         'converges in fewer iterations over smaller steps)', LIVE, (0.001, 10.0, 0.0)),
    # --- dynamics and numerics --------------------------------------------------------
    _cfg('gravity_mps2', 'm/s^2', 'Gravity g along -z', RESET, (0.0, 100.0, 0.0)),
    _cfg('alpha', '', 'Viscosity factor: node damping c = alpha sqrt(k_max m)', RESET,
         (0.1, 1000.0, 0.0)),
    _cfg('tau_s', 's', 'Short step tau of node motion; up to the paper\'s 1 ms, but the '
         'core refuses a tau above the bloom\'s stability bound (the bloom is built by '
         'short steps) and, with solver dynamics, above the fade\'s (about 0.54 ms for '
         'the default flower; newton takes no short steps in the fade) with its reason',
         RESET, (1e-6, TAU_LIMIT_S, 0.0)),
    _cfg('delta_x_m', 'm', 'Stability threshold: a long step is done when every node moved '
         'less than this in one short step', LIVE, (1e-9, 1e-3, 0.0)),
    _cfg('long_step_h', 'h', 'Plant time of one long step, as advanced by ~/step', LIVE,
         (0.001, 10.0, 0.0)),
    _cfg('max_short_steps', '', 'Most short steps (or newton iterations) of '
         'one long step: once plant time stops, the flower counts as settled after this '
         'many', LIVE, (1, 100000000, 1)),
    _cfg('solver', '', 'How a long step reaches rest: Newton on springs, gravity, the '
         'contact barrier and cell volumes until residual_tolerance_n (newton: no self-'
         'intersection, no inverted cell), the paper\'s short steps with its node-face '
         'collision until delta_x_m (dynamics)', LIVE, choices=SOLVERS),
    _cfg('residual_tolerance_n', 'N', 'Newton solver: a long step is done when the '
         'largest net force on a free node is below this', LIVE, (1e-12, 1.0, 0.0)),
    _cfg('barrier_distance_m', 'm', 'Newton solver: contact distance d_hat; surface vertex-'
         'triangle and edge-edge pairs closer than this push apart (log-barrier, IPC); '
         'below the bloom\'s closest gap of 0.18 mm', LIVE, (1e-6, 1.5e-4, 0.0)),
    _cfg('barrier_stiffness', 'N/m', 'Newton solver: stiffness kappa of the contact barrier',
         LIVE, (1e-3, 1e6, 0.0)),
    _cfg('cell_volume_activation', '', 'Newton solver: a cell tetrahedron resists further '
         'compression below this fraction of its bloom volume (it never inverts)', LIVE,
         (0.001, 0.5, 0.0)),
    _cfg('cell_volume_stiffness_pa', 'Pa', 'Newton solver: stiffness of that resistance', LIVE,
         (1.0, 1e9, 0.0)),
    _cfg('collision_scope', '', 'Nodes tested against faces: none, the tips until the '
         'first contact then all (tips_first), or all', RESET,
         choices=tuple(COLLISION_SCOPES)),
    _cfg('axis_window', '', 'Test only faces whose sections overlap the node along the '
         'flower axis (paper 2.5)', RESET),
    _cfg('contact_margin_m', 'm', 'Skin of the candidate (node, face) lists: faces closer than '
         'this to a node are tested against it',
         RESET, (1e-6, 0.01, 0.0)),
    _cfg('contact_offset_m', 'm', 'Gap a resolved node keeps from the face (below '
         'contact_margin_m)', RESET, (0.0, 0.005, 0.0)),
    _cfg('contact_thickness_m', 'm', 'Resting contacts push apart closer than this (at most '
         'contact_margin_m / 2)', RESET, (0.0, 0.005, 0.0)),
    _cfg('contact_stiffness', 'N/m', 'Stiffness of that resting-contact push; 0 = none',
         RESET, (0.0, 100000.0, 0.0)),
    _cfg('fix_lower_half', '', 'Hold the lower half (the tube) still and skip its motion '
         '(paper 2.5)', RESET),
    _cfg('audit_crossings', '', 'Count face crossings in every short step (slow; for '
         'checking the collision handling)', RESET),
    # --- the node ---------------------------------------------------------------------
    ParamSpec('frame_id', STRING, 'asagao', '', 'Frame of the Marker (header.frame_id); the flower '
              'axis is +z of this frame (REP 103)', LIVE),
    ParamSpec('marker_ns', STRING, 'asagao', '', 'Marker namespace', LIVE),
    ParamSpec('marker_id', INTEGER, 0, '', 'Marker id', LIVE, (0, 2**31 - 1, 1)),
    ParamSpec('position_m', DOUBLE_ARRAY, [0.0, 0.0, 0.0], 'm', 'Position of the flower '
              'base in frame_id, so two flowers can stand side by side in one frame', LIVE),
    ParamSpec('publish_rate_hz', DOUBLE, 10.0, 'Hz', 'Frames per second: each frame '
              'advances plant time, steps the model and publishes', LIVE,
              (0.1, 100.0, 0.0)),
    ParamSpec('plant_hours_per_second', DOUBLE, DEFAULT_PLANT_HOURS_PER_SECOND, 'h/s',
              'Plant hours per second of ROS time (default 5/60: the 5 h fade plays in a '
              'minute; 1/3600 is real time)', LIVE, (1e-6, 100.0, 0.0)),
    ParamSpec('end_time_h', DOUBLE, _CFG.fade_duration_h, 'h', 'Plant time at which the '
              'fade ends: plant time stops there, and once the flower has settled the '
              'state is finished', LIVE, (0.001, 10000.0, 0.0)),
    ParamSpec('settle_timeout_s', DOUBLE, 120.0, 's', 'Longest wall time the flower may '
              'take to settle once plant time reached end_time_h; after it the fade counts '
              'as finished anyway (with a warning); 0 = wait as long as it takes', LIVE,
              (0.0, 86400.0, 0.0)),
    ParamSpec('max_short_steps_per_frame', INTEGER, 1, '', 'Solver iterations (or short '
              'steps) of one frame: the work per frame, never a wall-time budget, so two '
              'runs take the same path; a parameter set or service call is answered at '
              'once and applied at the next Newton iteration boundary', LIVE, (1, 10000000, 1)),
    ParamSpec('penetration_check_period_s', DOUBLE, 1.0, 's', 'How often the independent '
              'penetration count on /diagnostics is recomputed (tens of ms for the '
              'flower); 0 = never', LIVE, (0.0, 3600.0, 0.0)),
    ParamSpec('start_paused', BOOL, False, '', 'Start with plant time paused (resume with '
              '~/pause data: false)', STARTUP),
    ParamSpec('wait_for_subscriber_s', DOUBLE, 0.0, 's', 'Hold plant time at the bloom '
              'until ~/flower has a subscriber or this long has passed (a recorder '
              'then gets the whole fade); 0 = start at once', STARTUP, (0.0, 3600.0, 0.0)),
    ParamSpec('exit_on_finish', BOOL, False, '', 'End the process (exit 0) about a second '
              'after the state becomes finished', LIVE),
)

PARAMETERS = tuple(spec for spec in PARAMETERS if spec is not None)
PARAMETERS_BY_NAME = {spec.name: spec for spec in PARAMETERS}
CONFIG_FIELDS = tuple(f.name for f in dataclasses.fields(SimConfig))

# Parameters every rclpy node declares by itself.
ROS_BUILTIN_PARAMETERS = ('use_sim_time', 'start_type_description_service')


def defaults():
    """{name: default} of every parameter (fresh lists for arrays)."""
    return {s.name: list(s.default) if isinstance(s.default, list) else s.default
            for s in PARAMETERS}


def check_value(spec, value):
    """None if ``value`` is allowed for ``spec``, else a reason naming the allowed range."""
    allowed = spec.range_text()
    if spec.type == DOUBLE_ARRAY:
        try:
            values = [float(v) for v in value]
        except (TypeError, ValueError):
            return f'{spec.name} must be a list of 3 numbers, got {value!r}'
        if len(values) != 3 or not all(math.isfinite(v) for v in values):
            return f'{spec.name} must be {allowed} [{spec.unit}], got {value!r}'
        return None
    if spec.type == STRING:
        if not isinstance(value, str):
            return f'{spec.name} must be a string, got {value!r}'
        if spec.choices and value not in spec.choices:
            return f'{spec.name} must be {allowed}, got {value!r}'
        if spec.name == 'frame_id' and not value:
            return 'frame_id must not be empty'
        if '\x00' in value:
            return f'{spec.name} must not contain NUL characters'
        return None
    if spec.type == BOOL:
        return None if isinstance(value, bool) else f'{spec.name} must be a bool, got {value!r}'
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f'{spec.name} must be a number, got {value!r}'
    if spec.type == INTEGER and not isinstance(value, int):
        return f'{spec.name} must be an integer, got {value!r}'
    if not math.isfinite(value):
        return f'{spec.name} must be finite, got {value!r}'
    if spec.range is not None:
        low, high, _ = spec.range
        if not low <= value <= high:
            unit = f' {spec.unit}' if spec.unit else ''
            return f'{spec.name} must be in {allowed}{unit}, got {_num(value)}'
    return None


CONFIG_SPECS = tuple(spec for spec in PARAMETERS if spec.config)


def check_config(cfg):
    """The one check of a configuration's values: raise ValueError naming the first
    field outside its row's range or choices (the table is the only home of a range),
    or the first broken rule between two fields. What a value does to the paper's short
    steps on a built scene is :func:`.model.check_run`'s."""
    for spec in CONFIG_SPECS:
        reason = check_value(spec, getattr(cfg, spec.name))
        if reason:
            raise ValueError(reason)
    if cfg.contact_offset_m >= cfg.contact_margin_m:
        raise ValueError('contact_offset_m must be >= 0 and below contact_margin_m, got '
                         f'{_num(cfg.contact_offset_m)} m for a margin of '
                         f'{_num(cfg.contact_margin_m)} m')
    if cfg.contact_thickness_m > 0.5 * cfg.contact_margin_m:
        raise ValueError('contact_thickness_m must be in [0, contact_margin_m / 2] so that '
                         'every contact is in the candidate lists, got '
                         f'{_num(cfg.contact_thickness_m)} m for a margin of '
                         f'{_num(cfg.contact_margin_m)} m')


def config_from_values(values, base=None):
    """A SimConfig from parameter values ``{name: value}`` (missing fields from ``base``)."""
    cfg = base or SimConfig()
    changes = {name: values[name] for name in CONFIG_FIELDS if name in values}
    return dataclasses.replace(cfg, **changes)


def names(apply):
    """Names of the parameters applied as ``apply`` (STARTUP, RESET or LIVE)."""
    return tuple(s.name for s in PARAMETERS if s.apply == apply)


def markdown_line(spec):
    """One msg_docs line: **name** (type, default): meaning, unit, range, when applied."""
    default = spec.default
    if isinstance(default, list):
        default_text = '[' + ', '.join(_num(float(v)) for v in default) + ']'
    elif isinstance(default, str):
        default_text = f"'{default}'"
    else:
        default_text = _num(default)
    unit = f' [{spec.unit}]' if spec.unit else ''
    rng = f'; range {spec.range_text()}' if spec.range_text() else ''
    return (f'* **{spec.name}** ({spec.type}, {default_text}): {spec.doc.rstrip(".")}'
            f'{unit}{rng}; {spec.when}.')


def markdown_parameters():
    """The Parameters section body of msg_docs/asagao_sim.md, one line per parameter."""
    return '\n'.join(markdown_line(spec) for spec in PARAMETERS) + '\n'


BEGIN_MARK = '<!-- parameters: generated from asagao_ros/core/parameters.py; do not edit -->'
END_MARK = '<!-- end of parameters -->'


def msg_docs_section(text):
    """The generated parameter lines of a msg_docs text (between the two marks)."""
    start = text.index(BEGIN_MARK) + len(BEGIN_MARK)
    return text[start:text.index(END_MARK, start)].strip('\n') + '\n'


def update_msg_docs(path):
    """Rewrite the parameter lines of the msg_docs file at ``path`` from the table."""
    with open(path, encoding='utf-8') as f:
        text = f.read()
    start = text.index(BEGIN_MARK) + len(BEGIN_MARK)
    end = text.index(END_MARK, start)
    text = text[:start] + '\n' + markdown_parameters() + text[end:]
    with open(path, 'w', encoding='utf-8') as f:
        f.write(text)


if __name__ == '__main__':
    # python -m asagao_ros.core.parameters [msg_docs/asagao_sim.md]: print the lines, or
    # rewrite them in place.
    import sys
    if len(sys.argv) > 1:
        update_msg_docs(sys.argv[1])
    else:
        sys.stdout.write(markdown_parameters())
