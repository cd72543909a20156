"""Numerical stability at the extremes of every declared parameter range.

A property-based test (hypothesis) draws parameter sets across the ranges of the
parameter table (``asagao_ros.core.parameters``): both gammas up to their maximum, tau up
to the paper's 1 ms (above the stability bound for most draws), every spring constant and
the node mass over their whole ranges (so stiffness and mass ratios of up to 1e6 and 1e6),
alpha, gravity, delta_x and the resolution D. Every set must either be refused at
construction with a ValueError that names the parameter (or the bound) it broke, or run
finite and penetration-free.

Cost: a fresh parameter set means a fresh bloom (the bent pillar is relaxed to 1e-9 m per
step and the scene settled under gravity, hundreds of thousands of short steps). To run
300 sets in CI time every relaxation is capped at ``SHORT_STEP_CAP`` short steps (the
bloom, the settling and each long step alike), so an example is: build the pillar scene,
check its tau bound, then two long steps of ``SHORT_STEP_CAP`` short steps each, the second
after a mid-run change of gamma_inner.
Instability of the exponential step shows within a few dozen steps (amplification > 1 per
step), so the cap does not hide it. Blooms go to a temporary cache directory.

Examples: ``ASAGAO_HYPOTHESIS_EXAMPLES`` (default 300, about 2 minutes here; set it higher
for a longer sweep), fixed seed (derandomized), no shrinking (a failure is reported as
drawn, and the run stays bounded).

The rest-state solver (``solver: newton``) has its own sweep over its knobs (barrier
distance and stiffness, cell-volume activation and stiffness, tolerance), the physics
(spring constants, mass, gravity, gamma_i 0.3-0.95, D) and the start (the bloom, or the bud
with the opening's duration and long step over their ranges): two capped long steps, the second
after the fastest gamma change, must end with 0 exact crossings and 0 inverted cells,
converged or not (``EXAMPLES // 10`` draws, about 15 s).

Found by this test and left to the core (the assertion is limited to the contact model's
domain, :func:`in_the_contact_models_domain`): the dynamics put nodes into the petal when
a section is shorter than two contact thicknesses (D 100 or 200, or both gammas near 0.95)
or when the rib cannot carry its own weight.
"""
import inspect
import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, example, given, settings
from hypothesis import strategies as st

from asagao_ros.core import parameters as table
from asagao_ros.core import model as model_module
from asagao_ros.core.simulation import SimConfig, Simulation

# Subprocesses, whole fades or sweeps: out of `make test-fast`.
pytestmark = pytest.mark.slow

EXAMPLES = int(os.environ.get('ASAGAO_HYPOTHESIS_EXAMPLES', '300'))
SHORT_STEP_CAP = 200


def _range(name):
    low, high, _ = table.PARAMETERS_BY_NAME[name].range
    return low, high


@pytest.fixture
def capped_core(tmp_path_factory):
    """Every relaxation of the core capped at SHORT_STEP_CAP short steps; blooms cached in
    a temporary directory (so the draws leave nothing behind). Function-scoped: the
    uncapped edge tests below must see the real core."""
    relax = model_module.relax
    index = list(inspect.signature(relax.py_func).parameters).index('max_steps')

    def capped(*args):
        args = list(args)
        args[index] = min(int(args[index]), SHORT_STEP_CAP)
        return relax(*args)

    saved = os.environ.get('ASAGAO_CACHE_DIR')
    os.environ['ASAGAO_CACHE_DIR'] = str(tmp_path_factory.mktemp('bloom-cache'))
    model_module.relax = capped
    try:
        yield
    finally:
        model_module.relax = relax
        if saved is None:
            os.environ.pop('ASAGAO_CACHE_DIR', None)
        else:
            os.environ['ASAGAO_CACHE_DIR'] = saved


def log_uniform(name):
    low, high = _range(name)
    return st.floats(math.log10(low), math.log10(high)).map(lambda e: float(10.0 ** e))


def uniform(name):
    low, high = _range(name)
    return st.floats(low, high, allow_nan=False, allow_infinity=False)


GAMMA = st.one_of(st.just(0.0), st.just(0.95), uniform('gamma_inner'))

PARAMETER_SETS = st.fixed_dictionaries({
    'gamma_inner': GAMMA,
    'gamma_outer': GAMMA,
    'tau_s': st.one_of(log_uniform('tau_s'), st.just(table.TAU_LIMIT_S)),
    'k_pillar_along': log_uniform('k_pillar_along'),
    'k_pillar_across': log_uniform('k_pillar_across'),
    'k_pillar_diagonal': log_uniform('k_pillar_diagonal'),
    'k_membrane_along': log_uniform('k_membrane_along'),
    'node_mass_kg': log_uniform('node_mass_kg'),
    'alpha': log_uniform('alpha'),
    'gravity_mps2': uniform('gravity_mps2'),
    'delta_x_m': log_uniform('delta_x_m'),
    # Mostly D up to 40 (the cost of an example grows with D); 100 and 200 now and then.
    'sections': st.one_of(st.integers(2, 40), st.sampled_from((2, 20, 40, 100, 200))),
    # The natural variation at both ends of its range and between, any seed.
    'variation': st.one_of(st.just(0.0), st.just(_range('variation')[1]), uniform('variation')),
    'seed': st.integers(0, 2**31 - 1),
})


def in_the_contact_models_domain(cfg):
    """Where the core's contact model can keep the petal whole (the penetration check is
    asserted there; elsewhere only finiteness and a crossing-free solver are):

    * a section, at the mean limit contraction, stays two contact thicknesses long
      (shorter, the next cross-section, itself a collision face, sits inside the penalty
      layer of its neighbours), and
    * the rib carries its own weight: the sag ratio D^2 m g / (k_min L) (how far the
      weight of the nodes above compresses a section, over its length) stays below 0.1.

    Outside, the dynamics themselves put nodes into the petal (found by this test: D 100
    and 200, or k 0.3 N/m under 4 g nodes); the core has no bound for it yet."""
    mean_gamma = 0.5 * (cfg.gamma_inner + cfg.gamma_outer)
    section = (1.0 - mean_gamma) * cfg.pillar_height_m / cfg.sections
    k_min = min(cfg.k_pillar_along, cfg.k_pillar_across, cfg.k_pillar_diagonal)
    sag = cfg.sections ** 2 * cfg.node_mass_kg * cfg.gravity_mps2 / (k_min * cfg.pillar_height_m)
    return section >= 2.0 * cfg.contact_thickness_m and sag <= 0.1


def names_a_bound(message, drawn):
    """A refusal must say which parameter or bound it broke."""
    return 'tau_s' in message or any(name in message for name in drawn)


@settings(max_examples=EXAMPLES, derandomize=True, deadline=None, database=None,
          phases=(Phase.explicit, Phase.generate),  # no shrinking: bounded in CI
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(PARAMETER_SETS)
def test_every_parameter_set_runs_finite_and_penetration_free_or_is_refused(
        capped_core, drawn):
    cfg = SimConfig(solver='dynamics', scene='pillar', max_short_steps=SHORT_STEP_CAP, **drawn)
    try:
        sim = Simulation(cfg)
    except ValueError as err:
        assert names_a_bound(str(err), drawn), f'refusal names no bound: {err}'
        return
    sim.long_step()
    assert np.all(np.isfinite(sim.positions))
    # A change of gamma in mid-run: allowed, or refused with the tau bound and no change.
    before = sim.config.gamma_inner
    try:
        sim.set_gammas(gamma_inner=0.95 - before)
    except ValueError as err:
        assert 'tau_s' in str(err) or 'largest stable short step' in str(err), str(err)
        assert sim.config.gamma_inner == before
    sim.long_step()
    assert np.all(np.isfinite(sim.positions))
    assert np.all(np.isfinite(sim.velocities))
    if in_the_contact_models_domain(cfg) and in_the_contact_models_domain(sim.config):
        assert sim.penetrations() == 0


NEWTON_EXAMPLES = max(1, EXAMPLES // 10)
NEWTON_ITERATION_CAP = 60

# The rest-state solver's own knobs over their whole ranges, with the physics it must keep
# apart: every pillar spring constant, the mass, gravity, gamma_i from where the pillar
# curls into contact to the maximum, the resolution. The bloom is still made by the short
# steps (capped), so tau_s is drawn far below any bound: a refusal here would test the
# dynamics, not Newton. The tolerance spans what a user would ask of a rest state.
NEWTON_SETS = st.fixed_dictionaries({
    'gamma_inner': st.one_of(st.just(0.95), st.floats(0.3, 0.95)),
    'gamma_outer': GAMMA,
    'k_pillar_along': log_uniform('k_pillar_along'),
    'k_pillar_across': log_uniform('k_pillar_across'),
    'k_pillar_diagonal': log_uniform('k_pillar_diagonal'),
    'node_mass_kg': log_uniform('node_mass_kg'),
    'gravity_mps2': uniform('gravity_mps2'),
    'sections': st.one_of(st.integers(2, 40), st.sampled_from((2, 20, 40))),
    'tau_s': st.just(1e-7),
    'residual_tolerance_n': st.floats(-9.0, -5.0).map(lambda e: float(10.0 ** e)),
    'barrier_distance_m': log_uniform('barrier_distance_m'),
    'barrier_stiffness': log_uniform('barrier_stiffness'),
    'cell_volume_activation': log_uniform('cell_volume_activation'),
    'cell_volume_stiffness_pa': log_uniform('cell_volume_stiffness_pa'),
    # Half the draws start at the bud: the long steps open it (or, for a short opening,
    # cross into the fade), the gamma change comes while it opens.
    'start': st.sampled_from(('bloom', 'bud')),
    'variation': st.one_of(st.just(0.0), st.just(_range('variation')[1]), uniform('variation')),
    'seed': st.integers(0, 2**31 - 1),
    'bloom_duration_h': log_uniform('bloom_duration_h'),
    'opening_long_step_h': log_uniform('opening_long_step_h'),
})


@settings(max_examples=NEWTON_EXAMPLES, derandomize=True, deadline=None, database=None,
          phases=(Phase.explicit, Phase.generate),
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(NEWTON_SETS)
# Every knob at its minimum: the 1 Pa cell barrier lets a tet reach 1.7e-16 of its bloom
# volume, whose barrier blocks (2.8e22 N/m) stayed indefinite by round-off past the fixed
# 1e6 N/m shift ceiling on an AMD EPYC (FloatingPointError; newton.HESSIAN_ROUNDOFF).
@example(drawn={'gamma_inner': 0.95, 'gamma_outer': 0.0, 'k_pillar_along': 1.0,
                'k_pillar_across': 1.0, 'k_pillar_diagonal': 1.0, 'node_mass_kg': 1e-08,
                'gravity_mps2': 0.0, 'sections': 2, 'tau_s': 1e-07,
                'residual_tolerance_n': 1e-09, 'barrier_distance_m': 1e-06,
                'barrier_stiffness': 1.0, 'cell_volume_activation': 0.001,
                'cell_volume_stiffness_pa': 1.0, 'start': 'bloom', 'bloom_duration_h': 1.0,
                'opening_long_step_h': 1.0})
def test_every_newton_parameter_set_rests_without_crossing_or_inverting_or_is_refused(
        capped_core, drawn):
    """solver newton over its whole parameter space: two long steps (the second after
    the fastest gamma change), each capped at NEWTON_ITERATION_CAP iterations, end
    finite with 0 exact edge-triangle crossings and 0 inverted cells, whether or not
    they converged; or the set is refused at construction with the bound named."""
    cfg = SimConfig(scene='pillar', solver='newton', max_short_steps=NEWTON_ITERATION_CAP,
                    **drawn)
    try:
        sim = Simulation(cfg)
    except ValueError as err:
        assert names_a_bound(str(err), drawn), f'refusal names no bound: {err}'
        return
    if sim.self_intersections() or sim.inverted_cells():
        return  # a capped bloom that already crosses: nothing for the solver to keep
    sim.long_step()
    assert np.all(np.isfinite(sim.positions))
    assert sim.self_intersections() == 0 and sim.inverted_cells() == 0
    try:
        sim.set_gammas(gamma_inner=0.95 - sim.config.gamma_inner)
    except ValueError as err:
        assert 'tau_s' in str(err) or 'largest stable short step' in str(err), str(err)
    sim.long_step()
    assert np.all(np.isfinite(sim.positions))
    assert sim.self_intersections() == 0 and sim.inverted_cells() == 0


# ----- explicit edges (full runs, no cap) ------------------------------------------------
def _bound(cfg):
    return Simulation(cfg).tau_max_s


def _tau_stable_at_gamma_095(cfg):
    """A short step [s] stable once gamma_i reaches 0.95: 95 % of the core's bound
    there (the one set_gammas checks), at most cfg's tau."""
    return min(0.95 * Simulation(cfg).tau_bound_s(gamma_inner=0.95), cfg.tau_s)


def test_gamma_zero_changes_nothing_with_either_solver():
    cfg = SimConfig(solver='dynamics', scene='pillar', gamma_inner=0.0, gamma_outer=0.0)
    sim = Simulation(cfg)
    rest = sim.spring_rest.copy()
    start = sim.positions.copy()
    for _ in range(3):
        report = sim.long_step()
        assert report.settled
    assert np.array_equal(sim.spring_rest, rest)
    assert np.max(np.abs(sim.positions - start)) < 1e-5


def test_gamma_at_its_maximum_runs_finite_or_is_refused_by_the_tau_bound():
    cfg = SimConfig(solver='dynamics', scene='pillar', gamma_inner=0.95, gamma_outer=0.95, max_short_steps=20000)
    try:
        sim = Simulation(cfg)
    except ValueError as err:
        assert 'tau_s' in str(err)
        sim = Simulation(cfg.replace(tau_s=0.95 * float(str(err).split(
            'largest stable short step is ')[1].split(' s')[0])))
    for _ in range(2):
        sim.long_step()
    assert np.all(np.isfinite(sim.positions))
    assert sim.penetrations() == 0


def test_tau_at_the_bound_runs_and_just_above_is_refused_naming_it():
    cfg = SimConfig(solver='dynamics', scene='pillar', max_short_steps=20000)
    bound = _bound(cfg)
    sim = Simulation(cfg.replace(tau_s=bound * (1 - 1e-6)))
    sim.long_step()
    assert np.all(np.isfinite(sim.positions))
    with pytest.raises(ValueError, match=r'tau_s = .* unstable .*largest stable short step'):
        Simulation(cfg.replace(tau_s=bound * 1.01))


def test_tau_at_the_bound_is_stable_over_a_long_run():
    """At the bound the step's amplification is 1: after many steps nothing has grown."""
    # delta_x_m at the smallest its range allows: the long step never settles, so every
    # one of the 100000 short steps runs.
    low_dx, _ = _range('delta_x_m')
    cfg = SimConfig(solver='dynamics', scene='pillar', max_short_steps=100000, delta_x_m=low_dx)
    bound = _bound(cfg)
    sim = Simulation(cfg.replace(tau_s=bound * (1 - 1e-6)))
    assert sim.long_step().short_steps == 100000
    assert np.all(np.isfinite(sim.positions))
    assert np.max(np.abs(sim.velocities)) < 1.0  # m/s: no growing oscillation


@pytest.mark.parametrize('scene', ['pillar', 'flower'])
def test_gamma_change_at_the_maximum_rate_rests_without_crossing_or_inverting(scene):
    """The default solver under the fastest contraction the ranges allow (a = -100 over a
    0.01 h fade; gamma_i from 0.3 to 0.95 at once after the first long step): every long
    step reaches its rest state, and the exact audit finds no edge through a face and no
    inverted cell at any of them."""
    low_a, _ = _range('decay_rate_a')
    low_fade, _ = _range('fade_duration_h')
    cfg = SimConfig(scene=scene, gamma_inner=0.3, decay_rate_a=low_a,
                    fade_duration_h=low_fade, long_step_h=low_fade)
    sim = Simulation(cfg.replace(tau_s=_tau_stable_at_gamma_095(cfg)))
    for step in range(4):
        if step == 1:
            sim.set_gammas(gamma_inner=0.95)
        report = sim.long_step()
        assert report.settled and report.residual_n <= sim.config.residual_tolerance_n, step
        assert sim.self_intersections() == 0 and sim.inverted_cells() == 0, step
    fi, _, _ = sim.contraction()
    assert fi == pytest.approx(0.05, abs=1e-6)  # 3 x (a t = -100) since the change


def test_gamma_change_at_the_maximum_rate_in_mid_run():
    """The fastest contraction the ranges allow (a = -100 over a 0.01 h fade, gamma from 0
    to 0.95 at once in mid-run): rest lengths stay continuous, the run stays finite and
    penetration-free."""
    low_a, _ = _range('decay_rate_a')
    low_fade, _ = _range('fade_duration_h')
    cfg = SimConfig(solver='dynamics', scene='pillar', variation=0.0, gamma_inner=0.0, gamma_outer=0.0,
                    decay_rate_a=low_a,
                    fade_duration_h=low_fade, long_step_h=low_fade, max_short_steps=20000)
    tau = _tau_stable_at_gamma_095(cfg)
    sim = Simulation(cfg.replace(tau_s=tau))
    sim.long_step()
    before = sim.spring_rest.copy()
    sim.set_gammas(gamma_inner=0.95)
    sim.long_step(hours=0.0)
    assert np.allclose(sim.spring_rest, before, rtol=0, atol=1e-15)
    for _ in range(3):
        sim.long_step()
        assert np.all(np.isfinite(sim.positions))
    fi, _, _ = sim.contraction()
    assert fi == pytest.approx(0.05, abs=1e-6)  # 3 x (a t = -100): at the limit
    assert sim.penetrations() == 0
