"""From bud to bloom (start='bud', :mod:`asagao_ros.core.opening`): the bud is the upright
tube, it opens monotonically without crossing itself or inverting a cell, the opening ends
at the bloom, and the fade goes on from there. Self-intersection and inverted cells are
judged by the exact audit of :mod:`asagao_ros.core.audit`."""
import math

import numpy as np
import pytest

from asagao_ros.core.newton import solver as newton
from asagao_ros.core.model import newton_options
from asagao_ros.core.scene.opening import opening_progress
from asagao_ros.core.simulation import SimConfig, Simulation

# The opening ends at the rest state of the bloom's rest lengths (to the residual); the
# cached bloom was settled by the paper's dynamics to 1e-7 m per short step, which leaves
# it this far from that rest state (measured 0.28 mm for one pillar, 1.03 mm max and
# 0.22 mm RMS for the flower, in its thin membrane near the rim).
PILLAR_BLOOM_DISTANCE_M = 0.35e-3
FLOWER_BLOOM_DISTANCE_M = 1.2e-3
FLOWER_BLOOM_RMS_M = 0.3e-3
# ... and from the rest state itself (the residual 1e-6 N over springs of 3-500 N/m).
REST_DISTANCE_M = 1e-5


def _rim_radius(sim):
    """The flower's radius at its rim [m] (the tip cross-section; the base, fixed, is the
    widest part of the bud)."""
    x = sim.positions[sim.tip_nodes]
    return float(np.max(np.hypot(x[:, 0], x[:, 1])))


def _bloom_at_rest(sim):
    """The cached bloom brought to rest at the bloom's rest lengths, lower half free (as
    the opening solves it)."""
    moves = sim.model.opening
    x = sim.bloom_positions.copy()
    report = newton.solve_rest_state(
        x, moves.rest_problem, sim.spring_i, sim.spring_j, sim.spring_k,
        sim.spring_bloom_rest, sim.gravity_force, residual_tolerance_n=1e-9,
        max_iterations=200, **newton_options(sim.config))
    assert report.converged
    return x


def test_opening_progress_is_a_smoothstep_from_the_bud_to_full_bloom():
    duration = 2.0
    assert opening_progress(-2.0, duration) == 0.0
    assert opening_progress(-5.0, duration) == 0.0
    assert opening_progress(-1.0, duration) == pytest.approx(0.5)
    assert opening_progress(0.0, duration) == 1.0
    assert opening_progress(3.0, duration) == 1.0
    hours = np.linspace(-2.0, 0.0, 41)
    g = np.array([opening_progress(h, duration) for h in hours])
    assert np.all(np.diff(g) > 0)
    # Zero rate at both ends: the bud rests, and the rest lengths reach the bloom's smoothly.
    eps = 1e-4
    assert opening_progress(-2.0 + eps, duration) < 1e-7
    assert 1.0 - opening_progress(-eps, duration) < 1e-7
    with pytest.raises(ValueError, match='bloom_duration_h'):
        opening_progress(-1.0, 0.0)


def test_start_is_validated_with_its_choices():
    with pytest.raises(ValueError, match='start must be one of bloom, bud'):
        Simulation(SimConfig(scene='pillar', start='seed'))
    with pytest.raises(ValueError, match='bloom_duration_h'):
        Simulation(SimConfig(scene='pillar', start='bud', bloom_duration_h=-1.0))


def test_the_bud_is_the_upright_pillar_at_rest_before_full_bloom():
    cfg = SimConfig(scene='pillar', start='bud', bloom_duration_h=2.0)
    sim = Simulation(cfg)
    assert sim.plant_time_h == -2.0 and sim.phase == 'opening'
    assert sim.opening_progress() == 0.0
    # Upright (the pillar stands on the x axis, x radial): every node within the base's
    # half thickness and half width of the base circle (0.1 mm for the sag under gravity).
    x, y, _ = sim.positions.T
    assert np.all(np.abs(x - cfg.base_radius_m) <= cfg.thickness_base_m / 2 + 1e-4)
    assert np.all(np.abs(y) <= cfg.width_base_m / 2 + 1e-4)
    assert sim.residual_force() < cfg.residual_tolerance_n
    # The bud's colour is the red-purple end of the fade's scale, every node alike.
    assert np.all(sim.node_wilt() == 1.0)
    # reset goes back to it; a bloom start is unchanged.
    sim.long_step()
    sim.reset()
    assert sim.plant_time_h == -2.0
    np.testing.assert_array_equal(sim.positions, sim.model.bud_at_rest(sim.config))
    bloom = Simulation(cfg.replace(start='bloom'))
    assert bloom.plant_time_h == 0.0 and bloom.phase == 'fading'
    np.testing.assert_array_equal(bloom.positions, sim.bloom_positions)


def test_a_pillar_opens_to_the_bloom_and_fades_to_where_the_bloom_fades():
    """Plant time from -1 h in opening_long_step_h, then the fade in long_step_h; the
    opening widens the pillar at every long step and ends where the bloom is, and the
    fade from there ends where the fade from the built bloom ends."""
    sim = Simulation(SimConfig(scene='pillar', start='bud', bloom_duration_h=1.0,
                               variation=0.0))
    radii, hours = [_rim_radius(sim)], [sim.plant_time_h]
    while sim.plant_time_h < -1e-9:
        report = sim.long_step()
        assert report.settled
        assert sim.self_intersections() == 0 and sim.inverted_cells() == 0
        radii.append(_rim_radius(sim))
        hours.append(sim.plant_time_h)
    assert np.allclose(np.diff(hours), sim.config.opening_long_step_h)
    assert hours[-1] == pytest.approx(0.0, abs=1e-12)
    assert np.all(np.diff(radii) > 0), radii
    # The bloom's blue (to the few-micrometre distance from the built bloom).
    assert np.all(sim.node_wilt() < 1e-3)
    distance = np.linalg.norm(sim.positions - sim.bloom_positions, axis=1)
    assert distance.max() < PILLAR_BLOOM_DISTANCE_M
    np.testing.assert_allclose(sim.positions, _bloom_at_rest(sim), atol=REST_DISTANCE_M)
    # The fade from here, beside the fade from the built bloom: the 0.28 mm at full bloom
    # may part them for a while where the tip meets itself (2.9 mm at 2 h, measured), but
    # both end at the same rest state (0.12 mm apart, curl within 0.4 deg, at 5 h).
    from_bloom = Simulation(sim.config.replace(start='bloom'))
    while from_bloom.plant_time_h < from_bloom.config.fade_duration_h - 1e-9:
        assert sim.long_step().settled and from_bloom.long_step().settled
        assert sim.phase == 'fading'
        assert sim.self_intersections() == 0 and sim.inverted_cells() == 0
    assert sim.plant_time_h == pytest.approx(from_bloom.plant_time_h)
    assert np.max(np.linalg.norm(sim.positions - from_bloom.positions, axis=1)) < 0.25e-3
    curl = sim.tip_metrics()['tip_curl_deg']
    assert curl > 600 and curl == pytest.approx(from_bloom.tip_metrics()['tip_curl_deg'], abs=1.0)


def test_gamma_set_before_full_bloom_starts_the_fade_at_full_bloom():
    """The fade's curve is anchored at full bloom whatever happens while the bud opens."""
    sim = Simulation(SimConfig(scene='pillar', start='bud', bloom_duration_h=0.5))
    sim.long_step()
    sim.set_gammas(gamma_inner=0.5)
    assert sim.contraction() == (1.0, 1.0, 1.0)
    while sim.plant_time_h < -1e-9:
        sim.long_step()
    np.testing.assert_array_equal(sim.spring_rest, sim.spring_bloom_rest)
    sim.long_step(0.5)
    fi, _, _ = sim.contraction()
    assert fi == pytest.approx(0.5 * math.exp(-5.0 * 0.5 / 5.0) + 0.5)


def test_the_flower_opens_and_fades_without_crossing_or_inverting():
    """The whole flower from the bud (-2 h): the rim widens at every long step of the
    opening, which ends at the bloom's rest state, within the stated distance of the cached
    bloom; then it shrinks at every long step of the fade's first hour, where the tips
    first touch the inner surface. At every long step the exact audit finds no edge
    through a face and no inverted cell. (bench/day.py runs the whole day to 5 h.)"""
    # The exact flower (variation 0): its opening is held against its built bloom. With
    # the 2 % natural variation the opened flower ends up to 2.0 mm from the built one
    # (measured), the perturbed bloom being a rest state the two paths reach apart.
    sim = Simulation(SimConfig(scene='flower', start='bud', variation=0.0))
    radii = [_rim_radius(sim)]
    assert sim.self_intersections() == 0 and sim.inverted_cells() == 0
    while sim.plant_time_h < -1e-9:
        report = sim.long_step()
        assert report.settled and report.residual_n <= sim.config.residual_tolerance_n
        assert sim.self_intersections() == 0 and sim.inverted_cells() == 0, sim.plant_time_h
        radii.append(_rim_radius(sim))
    assert len(radii) == 1 + 16
    assert np.all(np.diff(radii) > 0), radii
    distance = np.linalg.norm(sim.positions - sim.bloom_positions, axis=1)
    assert distance.max() < FLOWER_BLOOM_DISTANCE_M
    assert math.sqrt(np.mean(distance ** 2)) < FLOWER_BLOOM_RMS_M
    np.testing.assert_allclose(sim.positions, _bloom_at_rest(sim), atol=REST_DISTANCE_M)
    fading = [radii[-1]]
    while sim.plant_time_h < 1.0 - 1e-9:
        report = sim.long_step()
        assert sim.phase == 'fading' and report.settled
        assert sim.self_intersections() == 0 and sim.inverted_cells() == 0, sim.plant_time_h
        fading.append(_rim_radius(sim))
    assert report.contacts > 0
    assert len(fading) == 3 and np.all(np.diff(fading) < 0), fading
