"""The quasi-static solver: the same equations as the paper's dynamics, solved for rest.

Checked against physics and against the integrator: the residual it reports is the
integrator's force, it lands where the dynamics settle (the pillar's first long steps, run
to the same residual), no node crosses a face, the energy falls, fixed nodes stay put, a
state at rest is left alone, and its options are validated.
"""
import numpy as np
import pytest

from asagao_ros.core import quasistatic
from asagao_ros.core.kernels import spring_forces
from asagao_ros.core.simulation import SimConfig, Simulation


@pytest.fixture(scope='module')
def pillar_reference():
    """The pillar's first two long steps by the dynamics, run to a 1e-8 N residual."""
    cfg = SimConfig(solver='dynamics', scene='pillar', max_short_steps=2_000_000)
    sim = Simulation(cfg.replace(delta_x_m=1e-8 * cfg.tau_s / 1.0))
    assert sim.damping_c == pytest.approx(1.0)
    states = []
    for _ in range(2):
        sim.long_step()
        assert quasistatic.equilibrium_residual(sim.model, sim.state) < 2e-8
        states.append(sim.positions.copy())
    return states


def test_lands_where_the_dynamics_settle_on_the_pillar(pillar_reference):
    sim = Simulation(SimConfig(solver='dynamics', scene='pillar'))
    for ref in pillar_reference:
        report = quasistatic.long_step(sim.model, sim.state, residual_n=1e-8)
        assert report.converged and report.residual_n < 1e-8
        d = np.linalg.norm(sim.positions - ref, axis=1)
        assert np.sqrt(np.mean(d ** 2)) < 2e-4  # m: both at 1e-8 N, the same branch
        assert d.max() < 5e-4


def test_reported_residual_is_the_integrators_force():
    sim = Simulation(SimConfig(solver='dynamics', scene='pillar', collision_scope='none'))
    report = quasistatic.long_step(sim.model, sim.state, residual_n=1e-7)
    force = np.empty_like(sim.positions)
    spring_forces(sim.positions, sim.spring_i, sim.spring_j, sim.spring_k, sim.spring_rest,
                  sim.gravity_force, force)
    largest = np.max(np.linalg.norm(force[sim.free_nodes], axis=1))
    assert report.residual_n == pytest.approx(largest, rel=1e-9)
    assert largest == pytest.approx(sim.residual_force(), rel=1e-9)
    assert largest < 1e-7


def test_no_node_crosses_a_face_and_the_energy_falls():
    sim = Simulation(SimConfig(solver='dynamics', scene='pillar', audit_crossings=True))
    for _ in range(3):
        energy_before = None
        previous = sim.spring_rest.copy()
        sim.plant_time_h += 0.5
        sim.update_rest_lengths()
        energy_before = sim.energy()
        report = quasistatic.solve_equilibrium(sim.model, sim.state, residual_n=1e-8,
                                               start_rest=previous)
        assert report.crossings == 0
        assert report.energy_change_j < 0
        assert sim.energy() < energy_before
        assert sim.penetrations() == 0


def test_fixed_nodes_never_move_and_velocities_are_zero():
    sim = Simulation(SimConfig(solver='dynamics', scene='flower', fix_lower_half=True))
    fixed = sim.fixed_mask
    before = sim.positions[fixed].copy()
    quasistatic.long_step(sim.model, sim.state, residual_n=1e-4, max_iterations=500)
    assert np.array_equal(sim.positions[fixed], before)
    assert not np.any(sim.velocities)


def test_a_state_at_rest_is_left_alone():
    sim = Simulation(SimConfig(solver='dynamics', scene='pillar'))
    quasistatic.long_step(sim.model, sim.state, residual_n=1e-8)
    x = sim.positions.copy()
    report = quasistatic.solve_equilibrium(sim.model, sim.state, residual_n=1e-6)
    assert report.iterations == 0 and report.converged
    assert np.array_equal(sim.positions, x)


def test_warm_start_from_the_previous_long_step_is_cheaper_than_from_the_bloom():
    sim = Simulation(SimConfig(solver='dynamics', scene='pillar'))
    quasistatic.long_step(sim.model, sim.state, residual_n=1e-8)
    quasistatic.long_step(sim.model, sim.state, residual_n=1e-8)
    warm = quasistatic.long_step(sim.model, sim.state, residual_n=1e-8)
    cold = Simulation(SimConfig(solver='dynamics', scene='pillar'))
    cold.plant_time_h = sim.plant_time_h
    cold.update_rest_lengths()
    from_bloom = quasistatic.solve_equilibrium(cold.model, cold.state, residual_n=1e-8)
    assert warm.iterations < from_bloom.iterations


@pytest.mark.parametrize('scope', ['none', 'tips_first', 'all'])
def test_every_collision_scope_runs_and_tips_first_widens_after_a_contact(scope):
    sim = Simulation(SimConfig(solver='dynamics', scene='pillar', collision_scope=scope))
    for _ in range(3):
        report = quasistatic.long_step(sim.model, sim.state, residual_n=1e-6, max_iterations=5000)
        assert np.all(np.isfinite(sim.positions))
    if scope == 'none':
        assert report.contacts == 0 and not sim.contact_flags.any()
    else:
        assert report.contacts > 0  # by 1.5 h the coil rests on itself
        assert sim.state.collision_state[0] == 1


def test_the_dynamics_finish_a_long_step_the_solver_could_not():
    sim = Simulation(SimConfig(solver='dynamics', scene='pillar'))
    report = quasistatic.long_step(sim.model, sim.state, residual_n=1e-8, max_iterations=5,
                                   fallback_short_steps=300000)
    assert report.iterations == 5 and report.short_steps > 0
    assert report.converged and report.residual_n < 1e-8


def test_substeps_apply_the_contraction_gradually_to_the_same_rest():
    one = Simulation(SimConfig(solver='dynamics', scene='pillar', collision_scope='none'))
    four = Simulation(SimConfig(solver='dynamics', scene='pillar', collision_scope='none'))
    a = quasistatic.long_step(one.model, one.state, residual_n=1e-8)
    b = quasistatic.long_step(four.model, four.state, residual_n=1e-8, substeps=4)
    assert a.converged and b.converged and b.substeps == 4
    assert np.max(np.linalg.norm(one.positions - four.positions, axis=1)) < 1e-4


@pytest.mark.parametrize('kwargs, match', [
    (dict(residual_n=0.0), 'residual_n'),
    (dict(residual_n=float('nan')), 'residual_n'),
    (dict(history=0), 'history'),
    (dict(substeps=2), 'start_rest'),
])
def test_bad_options_are_refused(kwargs, match):
    sim = Simulation(SimConfig(solver='dynamics', scene='pillar'))
    with pytest.raises(ValueError, match=match):
        quasistatic.solve_equilibrium(sim.model, sim.state, **kwargs)


def test_simulation_long_step_uses_the_configured_solver_to_its_tolerance():
    cfg = SimConfig(scene='pillar', solver='quasistatic', residual_tolerance_n=1e-7)
    sim = Simulation(cfg)
    for _ in range(2):
        report = sim.long_step()
        assert report.settled and not report.hit_cap
        assert report.residual_n < 1e-7
        residual = quasistatic.equilibrium_residual(sim.model, sim.state)
        assert residual == pytest.approx(report.residual_n)
    # Switching solver mid-run continues from the current state.
    sim.config = sim.config.replace(solver='dynamics')
    report = sim.long_step()
    assert np.isnan(report.residual_n) and report.short_steps > 0
    with pytest.raises(ValueError, match='solver'):
        Simulation(cfg.replace(solver='verlet'))
    with pytest.raises(ValueError, match='residual_tolerance_n'):
        Simulation(cfg.replace(residual_tolerance_n=0.0))
