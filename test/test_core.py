"""The ROS-free core against physics and against the paper (no rclpy here)."""
import dataclasses
import math

import numpy as np
import pytest

from asagao_ros.core import SimConfig, Simulation
from asagao_ros.core.scene import topology as topo
from asagao_ros.core.dynamics.integrator import integrate, integrator_coefficients
from asagao_ros.core.scene.springs import spring_forces
from asagao_ros.core.model import build_model, check_run, tau_bound_s
from asagao_ros.core.simulation import step
from asagao_ros.core.scene.state import initial_state
from asagao_ros.core.scene.wilt import WiltSchedule, paper_contraction


# ----- topology: the paper's Table 1 ------------------------------------------------
@pytest.mark.parametrize('build, counts', [
    (lambda: topo.pillar_topology(20), (84, 446, 164)),
    (lambda: topo.flower_topology(20, 3, 5), (1050, 8625, 2500)),
])
def test_topology_counts_match_table_1(build, counts):
    t = build()
    assert (t.node_count, t.spring_count, t.triangle_count) == counts


def test_membrane_own_counts_match_table_1():
    own = topo.part_counts(20, 3)['membrane']
    assert own == (126, 1279, 336)
    t = topo.membrane_topology(20, 3)
    anchors = 4 * 21  # the two facing pillar edges, 2 layers x 21 nodes each
    anchor_springs = 2 * (2 * 20 + 21 + 2 * 20)  # along, through-thickness, face diagonals
    assert t.node_count - anchors == own[0]
    assert t.spring_count - anchor_springs == own[1]
    assert t.triangle_count == own[2]


@pytest.mark.parametrize('sections, columns, pillars', [(10, 2, 6), (7, 0, 3), (30, 4, 5)])
def test_counts_at_other_resolutions_follow_the_same_rule(sections, columns, pillars):
    rule = topo.part_counts(sections, columns)
    p, m = rule['pillar'], rule['membrane']
    pillar = topo.pillar_topology(sections)
    assert (pillar.node_count, pillar.spring_count, pillar.triangle_count) == p
    flower = topo.flower_topology(sections, columns, pillars)
    assert flower.node_count == pillars * (p[0] + m[0])
    assert flower.spring_count == pillars * (p[1] + m[1])
    assert flower.triangle_count == pillars * (p[2] + m[2])


def test_every_spring_has_a_kind_part_and_layer_and_no_spring_is_repeated():
    t = topo.flower_topology()
    pairs = {tuple(p) for p in t.spring_indices.tolist()}
    assert len(pairs) == t.spring_count
    assert set(np.unique(t.spring_kind)) == {topo.ALONG, topo.ACROSS, topo.DIAGONAL}
    assert set(np.unique(t.spring_part)) == {topo.PILLAR, topo.MEMBRANE}
    assert set(np.unique(t.spring_layer)) == {topo.INNER, topo.OUTER, topo.BETWEEN}
    # Along springs join consecutive sections of one node column.
    along = t.spring_indices[t.spring_kind == topo.ALONG]
    assert np.all(t.node_column[along[:, 0]] == t.node_column[along[:, 1]])
    assert np.all(np.abs(np.diff(t.node_section[along], axis=1)) == 1)
    # Layer roles follow the nodes' layers.
    inner = t.spring_indices[t.spring_layer == topo.INNER]
    assert np.all(t.node_layer[inner] == 0)


def test_stiffness_comes_from_table_2():
    sim = Simulation(SimConfig(solver='dynamics', scene='flower'))
    t = sim.topology
    pillar_along = (t.spring_part == topo.PILLAR) & (t.spring_kind == topo.ALONG)
    assert np.all(sim.spring_k[pillar_along] == 500.0)
    assert np.all(sim.spring_k[(t.spring_part == topo.PILLAR) & (t.spring_kind == topo.ACROSS)] == 300.0)
    assert np.all(sim.spring_k[(t.spring_part == topo.PILLAR) & (t.spring_kind == topo.DIAGONAL)] == 200.0)
    assert np.all(sim.spring_k[t.spring_part == topo.MEMBRANE] == 3.0)
    # c = alpha sqrt(k_max m) = 20 sqrt(500 * 5e-6) = 1 N s/m
    assert sim.damping_c == pytest.approx(1.0)


# ----- integrator against analytic solutions ----------------------------------------
def test_exponential_step_is_exact_for_a_constant_force():
    m, c, tau, force = 5e-6, 1.0, 4e-4, 0.3
    decay, drift, gain, vgain = integrator_coefficients(np.array([m]), c, tau)
    x = np.zeros((1, 3))
    v = np.zeros((1, 3))
    f = np.array([[force, 0.0, 0.0]])
    for _ in range(10):
        integrate(x, v, f, np.array([0], np.int32), decay, drift, gain, vgain)
    t = 10 * tau
    # m x'' + c x' = F from rest: x = F/c t - F m / c^2 (1 - exp(-c t / m))
    exact = force / c * t - force * m / c ** 2 * (1 - math.exp(-c * t / m))
    assert x[0, 0] == pytest.approx(exact, rel=1e-12)
    assert v[0, 0] == pytest.approx(force / c * (1 - math.exp(-c * t / m)), rel=1e-12)


def test_integrator_follows_the_damped_spring_analytically():
    """A free node on a spring to a fixed node: m x'' + c x' + k x = 0 (overdamped)."""
    m, c, k, tau = 5e-6, 1.0, 500.0, 1e-5
    x = np.array([[0.0, 0.0, 0.0], [0.012, 0.0, 0.0]])  # rest length 0.01 m: 2 mm stretch
    v = np.zeros_like(x)
    force = np.zeros_like(x)
    decay, drift, gain, vgain = integrator_coefficients(np.full(2, m), c, tau)
    si, sj = np.array([0], np.int32), np.array([1], np.int32)
    free = np.array([1], np.int32)
    steps = 300
    for _ in range(steps):
        spring_forces(x, si, sj, np.array([k]), np.array([0.01]), np.zeros_like(x), force)
        integrate(x, v, force, free, decay, drift, gain, vgain)
    t = steps * tau
    disc = math.sqrt(c * c - 4 * m * k)
    r1, r2 = (-c + disc) / (2 * m), (-c - disc) / (2 * m)
    a = 0.002 * r2 / (r2 - r1)
    b = 0.002 - a
    exact = a * math.exp(r1 * t) + b * math.exp(r2 * t)
    assert x[1, 0] - 0.01 == pytest.approx(exact, rel=2e-2)


def test_unstable_short_step_is_refused_with_the_largest_stable_one():
    with pytest.raises(ValueError, match=r'largest stable short step is [0-9.e-]+ s'):
        Simulation(SimConfig(solver='dynamics', scene='pillar', tau_s=1e-3))


def test_tau_just_below_the_bound_runs_finite():
    bound = Simulation(SimConfig(solver='dynamics', scene='pillar')).tau_max_s
    sim = Simulation(SimConfig(solver='dynamics', scene='pillar', tau_s=0.98 * bound, max_short_steps=3000))
    sim.long_step()
    assert np.all(np.isfinite(sim.positions))


# ----- wilting schedule ---------------------------------------------------------------
def test_schedule_is_the_papers_curve_while_gamma_is_constant():
    sched = WiltSchedule(0.7, 0.05)
    for h in (0.0, 0.5, 1.7, 5.0):
        fi, fo, fb = sched.factors(h)
        assert fi == pytest.approx(paper_contraction(h, 0.7))
        assert fo == pytest.approx(paper_contraction(h, 0.05))
        assert fb == pytest.approx(0.5 * (fi + fo))
    assert sched.factors(0.0)[0] == 1.0


def test_gamma_change_mid_run_moves_no_rest_length_discontinuously():
    sim = Simulation(SimConfig(solver='dynamics', scene='pillar', max_short_steps=2000))
    sim.long_step()
    before = sim.spring_rest.copy()
    sim.set_gammas(gamma_inner=0.2)
    sim.long_step(hours=0.0)  # re-contract at the same instant
    assert np.allclose(sim.spring_rest, before, rtol=0, atol=1e-15)
    sim.long_step(hours=1e-4)
    assert np.max(np.abs(sim.spring_rest - before)) < 1e-6  # m, a rate, not a jump
    # and the new limit is approached afterwards
    later = Simulation(SimConfig(solver='dynamics', scene='pillar'))
    later.schedule.set_gammas(0.5, gamma_inner=0.2)
    assert later.schedule.factors(1e6)[0] == pytest.approx(0.8)


def test_gamma_set_that_breaks_the_bound_is_refused_and_changes_nothing():
    relaxed = SimConfig(solver='dynamics', scene='pillar', gamma_inner=0.0, gamma_outer=0.0)
    softest = Simulation(relaxed)  # without contraction the network is softest
    bound = min(softest.tau_max_s, softest.pillar_bloom_tau_max)
    sim = Simulation(relaxed.replace(tau_s=0.995 * bound))
    assert sim.tau_bound_s(gamma_inner=0.95) < sim.config.tau_s
    # check_gammas (the parameter service's validation) refuses what set_gammas does.
    for attempt in (sim.check_gammas, sim.set_gammas):
        with pytest.raises(ValueError, match='largest stable short step'):
            attempt(gamma_inner=0.95)
        assert sim.config.gamma_inner == 0.0
        assert sim.schedule.inner.gamma == 0.0
    sim.check_gammas(gamma_inner=0.0, gamma_outer=0.0)   # the configured pair passes


def test_the_fade_bound_refuses_only_the_paper_dynamics():
    """Newton has no short step: a scene whose tau_s is above the fade's bound (but within
    the bloom's, which short steps build whatever the solver) runs with newton, while the
    paper's dynamics are refused naming the bound, at start and in a live switch."""
    relaxed = SimConfig(scene='pillar', gamma_inner=0.0, gamma_outer=0.0)
    softest = Simulation(relaxed)
    fade_bound = softest.tau_bound_s(gamma_inner=0.95, gamma_outer=0.95)
    assert fade_bound < softest.pillar_bloom_tau_max
    tau = 0.5 * (fade_bound + softest.pillar_bloom_tau_max)
    cfg = relaxed.replace(tau_s=tau, gamma_inner=0.95, gamma_outer=0.95)
    sim = Simulation(cfg)                      # newton: taken
    sim.check(solver='newton')
    with pytest.raises(ValueError, match="unstable for the paper's short steps"):
        Simulation(cfg.replace(solver='dynamics'))
    with pytest.raises(ValueError, match='largest stable short step'):
        sim.check(solver='dynamics')
    with pytest.raises(ValueError, match='bloom of a pillar'):
        Simulation(cfg.replace(tau_s=1.01 * softest.pillar_bloom_tau_max))


@pytest.mark.parametrize('shape', [dict(membrane_columns=0), dict(pillar_count=12),
                                   dict(width_base_m=0.05)])
def test_a_bloom_that_passes_through_itself_is_refused_naming_its_shape(shape):
    """Ends of the ranges whose settled bloom crosses itself (membranes spanned straight
    through the pillars' sides, pillars wider than the ring that holds them): neither
    solver could take the crossing back, so the scene is refused with the shape's
    parameters named."""
    with pytest.raises(ValueError, match='passes through itself') as refused:
        Simulation(SimConfig(scene='flower', **shape))
    assert next(iter(shape)) in str(refused.value)


@pytest.mark.slow
def test_stiff_membranes_are_refused_by_the_bloom_settling_bound_and_settle_below_it():
    """The flower's bloom settles under gravity by short steps on every spring, membranes
    too: 1e4 N/m membrane springs at the default tau diverged to non-finite positions
    before their bound was checked. Above the bound: refused naming tau_s and the bound;
    at 90 % of it the bloom settles finite and whole (the symmetric bloom: with the
    natural variation the stiff membranes take 200,000 short steps to settle)."""
    stiff = SimConfig(scene='flower', k_membrane_along=1e4, variation=0.0)
    with pytest.raises(ValueError, match=r'tau_s = .* unstable for the bloom settling under '
                                         r'gravity: the largest stable short step is') as err:
        Simulation(stiff)
    bound = float(str(err.value).split('short step is ')[1].split(' s')[0])
    below = Simulation(stiff.replace(tau_s=0.9 * bound))
    assert below.settle_tau_max_s == pytest.approx(bound, rel=1e-3)
    assert np.all(np.isfinite(below.positions))
    assert below.self_intersections() == 0


def test_a_live_change_is_one_check_and_one_apply():
    sim = Simulation(SimConfig(solver='dynamics', scene='pillar', max_short_steps=2000))
    cfg = sim.check(gamma_inner=0.3, residual_tolerance_n=1e-6)
    assert cfg.control.gamma_inner == 0.3 and cfg.newton.residual_tolerance_n == 1e-6
    assert sim.config.gamma_inner == 0.7           # check changes nothing
    sim.apply(gamma_inner=0.3, residual_tolerance_n=1e-6)
    assert sim.config == cfg and sim.schedule.inner.gamma == 0.3
    with pytest.raises(ValueError, match='tau_s cannot change while running'):
        sim.apply(tau_s=3e-4)
    with pytest.raises(ValueError, match=r'gamma_inner must be in \[0, 0.95\]'):
        sim.check(gamma_inner=1.2)


def test_the_config_parts_hold_every_field_once():
    cfg = SimConfig()
    parts = [cfg.scene_config, cfg.control, cfg.newton, cfg.dynamics, cfg.player]
    names = [f.name for part in parts for f in dataclasses.fields(part)]
    assert sorted(names) == sorted(f.name for f in dataclasses.fields(SimConfig))
    assert cfg.replace(barrier_stiffness=5.0).newton.barrier_stiffness == 5.0


def test_gamma_zero_changes_nothing():
    sim = Simulation(SimConfig(solver='dynamics', scene='pillar', gamma_inner=0.0, gamma_outer=0.0))
    start = sim.positions.copy()
    report = sim.long_step()
    assert report.settled
    assert np.max(np.abs(sim.positions - start)) < 1e-4


# ----- relaxation ---------------------------------------------------------------------
def test_energy_falls_during_relaxation_at_constant_rest_lengths():
    sim = Simulation(SimConfig(solver='dynamics', scene='flower', collision_scope='none'))
    sim.plant_time_h = 0.5
    sim.update_rest_lengths()
    energies = [sim.energy()]
    for _ in range(30):
        sim.relax(max_short_steps=50)
        energies.append(sim.energy())
    assert np.all(np.diff(energies) <= 1e-12)
    assert energies[-1] < energies[0]


def test_short_step_cap_is_reported_when_hit():
    sim = Simulation(SimConfig(solver='dynamics', scene='pillar', max_short_steps=5))
    report = sim.long_step()
    assert report.hit_cap and not report.settled and report.short_steps == 5


def test_fixed_lower_half_is_never_moved():
    sim = Simulation(SimConfig(solver='dynamics', scene='pillar', fix_lower_half=True, max_short_steps=3000))
    lower = sim.topology.node_section <= sim.topology.sections // 2
    start = sim.positions[lower].copy()
    sim.long_step()
    assert np.array_equal(sim.positions[lower], start)
    assert not np.array_equal(sim.positions[~lower], sim.bloom_positions[~lower])


def test_same_inputs_give_bit_identical_output():
    runs = []
    for _ in range(2):
        sim = Simulation(SimConfig(solver='dynamics', scene='flower', max_short_steps=1500))
        sim.long_step()
        sim.long_step()
        runs.append(sim.positions.copy())
    assert np.array_equal(runs[0], runs[1])


def _model_arrays(model):
    """Copies of every array a Model holds: its own, its fade's Moves' and their Newton
    problem's."""
    holders = {'': model, 'fading.': model.fading, 'problem.': model.fading.rest_problem}
    return {prefix + name: value.copy() for prefix, holder in holders.items()
            for name, value in vars(holder).items() if isinstance(value, np.ndarray)}


def test_a_fade_steps_its_state_and_never_writes_to_its_model():
    # newton-style: a static Model, States stepped by step(model, state); two States of
    # one Model are independent, and the Model reads the same before and after a fade.
    cfg = SimConfig(scene='pillar')
    model = build_model(cfg)
    before = _model_arrays(model)
    assert len(before) > 20
    state, untouched = initial_state(model), initial_state(model)
    for _ in range(3):
        report = step(model, state)
        assert report.settled
    after = _model_arrays(model)
    assert after.keys() == before.keys()
    for name, array in before.items():
        assert np.array_equal(after[name], array), name
    assert untouched.plant_time_h == 0.0
    assert np.array_equal(untouched.positions, model.bloom_positions)
    # The facade is the same Model and State: it fades bit for bit alike.
    sim = Simulation(cfg)
    for _ in range(3):
        sim.long_step()
    assert np.array_equal(sim.positions, state.positions)
    # A check needs the Model only, and names what is wrong.
    with pytest.raises(ValueError, match='gamma_inner must be in'):
        check_run(model, cfg.replace(gamma_inner=1.2))
    assert tau_bound_s(model, cfg.replace(gamma_inner=0.0)) >= tau_bound_s(model, cfg)
    # A State may change what runs (gammas, solver), never what the Model was built from.
    assert initial_state(model, cfg.replace(gamma_inner=0.3, solver='dynamics')).config \
        .gamma_inner == 0.3
    with pytest.raises(ValueError, match=r"sections is 10, the model's 20"):
        initial_state(model, cfg.replace(sections=10))
    with pytest.raises(ValueError, match='pillar_height_m'):
        Simulation(cfg.replace(pillar_height_m=0.05), model=model)


# ----- the paper's results --------------------------------------------------------------
def test_pillar_curls_more_for_larger_gamma_inner():
    """Fig. 9: gamma_o = 0.05, gamma_i = 0.3 < 0.5 < 0.7 roll the tip increasingly inward.
    Measure: the tip segment's rotation toward the axis since the bloom, after each of the
    first two long steps."""
    curls = {}
    for gamma in (0.3, 0.5, 0.7):
        sim = Simulation(SimConfig(scene='pillar', gamma_inner=gamma, gamma_outer=0.05))
        curls[gamma] = []
        for _ in range(2):
            sim.long_step()
            curls[gamma].append(sim.tip_metrics()['tip_curl_deg'])
    for step in range(2):
        assert 0 < curls[0.3][step] < curls[0.5][step] < curls[0.7][step]


def test_flower_shrinks_and_its_rim_curls_first_at_the_pillar_tips():
    """Fig. 10: the fading starts at the rim, at the pillar tips; the flower shrinks."""
    sim = Simulation(SimConfig(scene='flower'))
    t = sim.topology
    tips = t.node_section == t.sections
    pillar_tips = tips & (t.node_part == topo.PILLAR)
    membrane_tips = tips & (t.node_part == topo.MEMBRANE)
    radius0 = sim.tip_metrics()['flower_radius_m']
    sim.long_step()
    moved = np.linalg.norm(sim.positions - sim.bloom_positions, axis=1)
    # The pillar tips lead and pull the membrane rim along: 1.42x at the rest state of
    # the first long step (the dynamics, stopping earlier, show a larger lead).
    assert moved[pillar_tips].mean() > 1.25 * moved[membrane_tips].mean()
    assert moved[pillar_tips].mean() > moved[t.node_section == t.sections // 2].mean()
    assert sim.tip_metrics()['tip_curl_deg'] > 0
    assert sim.tip_metrics()['flower_radius_m'] < radius0


def test_no_node_crosses_a_face_in_a_full_pillar_fade():
    """Every short step of the whole 5 h fade is audited against every face (no candidate
    lists): a rolled tip rests on the petal instead of passing through it (Fig. 9)."""
    sim = Simulation(SimConfig(solver='dynamics', scene='pillar', audit_crossings=True, max_short_steps=20000))
    crossings = 0
    while sim.plant_time_h < sim.config.fade_duration_h - 1e-9:
        report = sim.long_step()
        crossings += report.crossings
    assert crossings == 0
    assert np.all(np.isfinite(sim.positions))
    assert np.all(sim.positions[sim.free_nodes, 2] > 0.0)  # above the receptacle plane


def _near_miss_scene(seed, nodes=400, faces=60):
    """Random triangles (1-3 mm) in a 6 mm cube and nodes within a millimetre of them, on
    and just off their spans, each stepping up to a millimetre: many pairs near contact,
    crossing or just missing. Returns (x_start, x, triangles, pair_node, pair_tri): every
    (node, face) pair, grouped by node; faces have their own corners."""
    rng = np.random.default_rng(seed)
    corners = rng.uniform(0.0, 6e-3, (faces, 1, 3)) + rng.uniform(-1.5e-3, 1.5e-3, (faces, 3, 3))
    x_faces = corners.reshape(-1, 3)
    triangles = np.arange(3 * faces, dtype=np.int32).reshape(faces, 3)
    host = rng.integers(0, faces, nodes)
    weights = rng.dirichlet((1.0, 1.0, 1.0), nodes) * 1.3 - 0.1   # some feet off the face
    tri = corners[host]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    start = (np.einsum('nk,nkd->nd', weights, tri)
             + normal * rng.uniform(-1e-3, 1e-3, (nodes, 1)))
    step_m = rng.normal(size=(nodes, 3))
    step_m *= (rng.uniform(0.0, 1e-3, nodes) / np.linalg.norm(step_m, axis=1))[:, None]
    x_start = np.concatenate([x_faces, start])
    x = np.concatenate([x_faces, start + step_m])
    node_ids = np.arange(3 * faces, 3 * faces + nodes, dtype=np.int32)
    pair_node = np.repeat(node_ids, faces).astype(np.int32)
    pair_tri = np.tile(np.arange(faces, dtype=np.int32), nodes)
    return x_start, x, triangles, pair_node, pair_tri


@pytest.mark.parametrize('seed', range(5))
def test_the_box_pretests_skip_no_pair_the_exact_node_face_tests_act_on(seed):
    """contact_forces and resolve_contacts settle most pairs by a box test before their
    exact one: on random near misses, the resting contacts (plane distance below the
    thickness, foot on the face) and the crossings (the exact test of every pair) they act
    on are exactly those of the exact tests alone, and the forces are bit for bit those
    of the active pairs alone."""
    from asagao_ros.core.dynamics import collision
    from asagao_ros.core.geometry.triangle import barycentric, plane_foot
    x_start, x, triangles, pair_node, pair_tri = _near_miss_scene(seed)
    thickness, stiffness = 5e-4, 30.0
    active = []
    for p, (i, f) in enumerate(zip(pair_node, pair_tri)):
        a, b, c = triangles[f]
        foot = plane_foot(x, i, a, b, c)
        if foot[0] and thickness - abs(foot[1]) > 0.0:
            ok, u, w = barycentric(*foot[5:])
            if ok and u >= 0.0 and w >= 0.0 and u + w <= 1.0:
                active.append(p)
    active = np.array(active, dtype=np.int64)
    assert 20 < active.size < 0.5 * pair_node.size
    force = np.zeros_like(x)
    count = collision.contact_forces(x, force, pair_node, pair_tri, triangles, thickness,
                                     stiffness)
    expected = np.zeros_like(x)
    collision.contact_forces(x, expected, pair_node[active], pair_tri[active], triangles,
                             thickness, stiffness)
    assert count == active.size
    assert np.array_equal(force, expected)
    # Crossings: faces' corners do not move (inverse mass 0), so each node's verdict is
    # its own pairs' exact tests at the start.
    hit = np.empty(8)
    crossing = {int(i) for i, f in zip(pair_node, pair_tri)
                if collision._crossing(x_start, x, i, triangles[f], hit)}
    assert len(crossing) > 10
    inv_mass = np.zeros(x.shape[0])
    inv_mass[pair_node] = 1.0
    flags = np.zeros(x.shape[0], np.int8)
    moved = collision.resolve_contacts(x_start, x.copy(), np.zeros_like(x), pair_node,
                                       pair_tri, triangles, 1e-5, flags, inv_mass)
    assert moved == len(crossing)
    assert set(np.flatnonzero(flags)) == crossing


@pytest.mark.parametrize('seed', range(5))
def test_the_near_pairs_keep_every_pair_that_can_act_while_nodes_stay_within_reach(seed):
    """relax runs the contact forces and the crossing test on the near pairs only: a lower
    bound on the distance at the list build within thickness + the node's reach + the
    largest of its face corners'. With every node moved up to its own reach (face corners
    too; one reach for all in odd seeds), the forces are bit for bit those of all pairs,
    and a crossing is seen exactly when one exists among all pairs."""
    from asagao_ros.core.dynamics import collision
    x_build, _, triangles, pair_node, pair_tri = _near_miss_scene(seed)
    thickness, stiffness = 5e-4, 30.0
    rng = np.random.default_rng(100 + seed)
    reach = np.full(len(x_build), 2e-4) if seed % 2 else rng.uniform(0.5e-4, 3e-4, len(x_build))
    bound = collision.pair_distance_bounds(x_build, pair_node, pair_tri, triangles)
    near_node, near_tri = collision.near_pairs(pair_node, pair_tri, bound, reach, triangles,
                                               thickness)
    assert 0.05 * pair_node.size < near_node.size < 0.5 * pair_node.size
    hit = np.empty(8)
    crossings = []
    corners = 3 * triangles.shape[0]     # the scene's faces own the first nodes
    for trial in range(26):
        if trial < 6:
            # The worst case: along one axis the faces move their whole reach one way and
            # the nodes the other, so gaps on that side shrink by both reaches.
            axis = np.zeros(3)
            axis[trial // 2] = 1.0 if trial % 2 else -1.0
            moves = np.zeros((2,) + x_build.shape)
            moves[:, :corners] = axis
            moves[:, corners:] = -axis
            moves[0] *= 0.5
        else:
            # Each node, a face corner too, moved its whole reach (then most of it).
            moves = rng.normal(size=(2,) + x_build.shape)
            scale = 1.0 if trial < 16 else rng.uniform(0.5, 1.0, (2, len(x_build)))
            moves *= (scale / np.linalg.norm(moves, axis=2))[..., None]
        moves *= reach[None, :, None]
        x_start, x = x_build + moves[0], x_build + moves[1]
        force, near_force = np.zeros_like(x), np.zeros_like(x)
        count = collision.contact_forces(x, force, pair_node, pair_tri, triangles, thickness,
                                         stiffness)
        near_count = collision.contact_forces(x, near_force, near_node, near_tri, triangles,
                                              thickness, stiffness)
        assert count > 0 and near_count == count
        assert np.array_equal(near_force, force)
        crossed = any(collision._crossing(x_start, x, i, triangles[f], hit)
                      for i, f in zip(pair_node, pair_tri))
        assert collision.any_crossing(x_start, x, near_node, near_tri, triangles) == crossed
        crossings.append(crossed)
    assert any(crossings)


@pytest.mark.slow
def test_no_node_ends_inside_the_petal_in_a_full_flower_fade():
    """Fig. 10's whole flower, 5 h, by the paper's method on the paper's exact (symmetric)
    flower: every long step settles and no node lies inside the material of a cell it
    does not belong to (an independent, static check). With the natural variation the
    paper's delta_x rule stops settling from 2.5 h on (msg_docs/limits.md)."""
    sim = Simulation(SimConfig(solver='dynamics', scene='flower', variation=0.0))
    while sim.plant_time_h < sim.config.fade_duration_h - 1e-9:
        report = sim.long_step()
        assert report.settled
        assert sim.penetrations() == 0, f'at {sim.plant_time_h} h'
    assert sim.tip_metrics()['flower_radius_m'] < 0.5 * 0.0324


def test_grid_broad_phase_stays_small_when_a_node_is_flung_far_away():
    """A diverging run can throw a node kilometres off; the dense grid must not grow with
    the scene's extent (it once allocated gigabytes here) and must find the same pairs as
    the axis window."""
    from asagao_ros.core.dynamics.collision import build_candidate_pairs
    sim = Simulation(SimConfig(solver='dynamics', scene='pillar'))
    x = sim.positions.copy()
    far = int(sim.free_nodes[-1])
    x[far] = (1.0e3, -2.0e3, 5.0e2)
    args = (x, sim.free_nodes, sim.collision_triangles, sim.nbr_ptr, sim.nbr_idx,
            sim.config.contact_margin_m)
    grid = set(zip(*build_candidate_pairs(*args, False)))
    window = set(zip(*build_candidate_pairs(*args, True)))
    assert grid == window
    assert grid and all(node != far for node, _ in grid)


def _turned_bloom(variation):
    """(the bloom [N, 3] m, its 72 deg turn's nearest-node distances [m] and images)."""
    from scipy.spatial import cKDTree
    model = build_model(SimConfig(scene='flower', variation=variation))
    x = model.bloom_positions
    angle = 2.0 * math.pi / 5
    turn = np.array([[math.cos(angle), -math.sin(angle), 0.0],
                     [math.sin(angle), math.cos(angle), 0.0], [0.0, 0.0, 1.0]])
    distance, image = cKDTree(x).query(x @ turn.T)
    return model, distance, image


def test_the_bloom_without_variation_is_five_fold_symmetric_to_round_off():
    """With variation 0 the flower's bloom (its state at t = 0) turned by 72 deg about the
    flower axis lands every node on another node to round-off, and that map takes each
    pillar tip to another pillar's: a symmetric start, whose symmetry the fade then breaks
    by round-off alone (msg_docs/limits.md)."""
    model, distance, image = _turned_bloom(0.0)
    x = model.bloom_positions
    assert distance.max() < 1e-12
    assert np.array_equal(np.sort(image), np.arange(x.shape[0]))      # a permutation
    tips = model.pillar_tip_nodes
    assert set(image[tips].tolist()) == set(tips.tolist())
    assert np.all(image[tips] != tips)


def test_natural_variation_breaks_the_symmetry_by_far_more_than_round_off():
    """At the default variation (2 %) the 72 deg turn of the bloom misses the nearest node
    by micrometres, not round-off: the seed picks the branch, yet the bloom stays the
    same flower (no node off by more than a millimetre)."""
    _, distance, _ = _turned_bloom(0.02)
    assert 1e-6 < distance.max() < 1e-3


def test_a_seed_names_one_flower_and_two_seeds_two():
    """The same seed gives a bit-identical bloom; another seed a different one; variation 0
    gives the symmetric bloom whatever the seed."""
    def bloom(**kw):
        return build_model(SimConfig(scene='flower', **kw)).bloom_positions
    a, b = bloom(seed=3), bloom(seed=3)
    assert np.array_equal(a, b)
    assert np.abs(bloom(seed=4) - a).max() > 1e-6
    assert np.array_equal(bloom(variation=0.0, seed=3), bloom(variation=0.0, seed=9))


def test_rest_length_factors_are_seeded_uniform_in_the_stated_band():
    """Factors lie in [1 - v, 1 + v], fill it (mean 1, spread v / sqrt 3), repeat per seed,
    and an amplitude outside [0, MAX_VARIATION] is refused with its name."""
    from asagao_ros.core.scene.variation import MAX_VARIATION, rest_length_factors
    f = rest_length_factors(20000, 0.05, 7)
    assert f.min() >= 0.95 and f.max() <= 1.05
    assert abs(f.mean() - 1.0) < 2e-3 and abs(f.std() - 0.05 / math.sqrt(3)) < 2e-3
    assert np.array_equal(f, rest_length_factors(20000, 0.05, 7))
    assert np.all(rest_length_factors(10, 0.0, 7) == 1.0)
    with pytest.raises(ValueError, match='variation'):
        rest_length_factors(10, MAX_VARIATION * 1.5, 0)
