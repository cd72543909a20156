"""The core's Player: how far a frame steps depends on work done, never on wall time."""
import random
import time

import numpy as np
import pytest

from asagao_ros.core import SimConfig, Simulation
from asagao_ros.core.player import Player

# The pillar, long steps short enough that a few of them fit in a quick test, and slices
# small enough that every long step spans several frames.
CONFIG = SimConfig(solver='dynamics', scene='pillar', long_step_h=0.25)
STEPS_PER_FRAME = 300
END_H = 1.0
PLANT_HOURS_PER_SECOND = 0.1    # a long step every 2.5 s of the simulated clock


def _play(seed, frames):
    """Drive a player from a simulated plant clock whose frames come with random delays
    (as a loaded machine's timer does); returns the state after every frame."""
    rng = random.Random(seed)
    sim = Simulation(CONFIG)
    player = Player(sim, steps_per_frame=STEPS_PER_FRAME, end_time_h=END_H)
    clock_s = 0.0
    states = []
    for _ in range(frames):
        # 0 to 150 ms between frames: sometimes the clock races ahead of the plant,
        # sometimes the plant waits for it.
        clock_s += rng.uniform(0.0, 0.15)
        player.set_target(clock_s * PLANT_HOURS_PER_SECOND)
        report = player.frame()
        states.append((report is not None, sim.plant_time_h, sim.positions.copy(),
                       player.lag_h))
    return states


def _working(states):
    # The states of the frames that did work, in order: what the frames show.
    return [(plant, x) for worked, plant, x, _ in states if worked]


def test_same_config_same_positions_frame_by_frame_whatever_the_delays():
    a = _working(_play(seed=1, frames=160))
    b = _working(_play(seed=2, frames=160))
    n = min(len(a), len(b))
    assert n > 12, (len(a), len(b))
    for k in range(n):
        assert a[k][0] == b[k][0], f'frame {k}: plant time {a[k][0]} vs {b[k][0]}'
        np.testing.assert_array_equal(a[k][1], b[k][1], err_msg=f'working frame {k}')
    # Several long steps and several frames per long step were compared.
    assert a[n - 1][0] >= 0.5
    assert len({plant for plant, _ in a[:n]}) < n


def test_the_two_clocks_did_differ():
    # Guards the test above: the delays really changed when the plant waited.
    a = _play(seed=1, frames=160)
    b = _play(seed=2, frames=160)
    idle_a = [k for k, s in enumerate(a) if not s[0]]
    idle_b = [k for k, s in enumerate(b) if not s[0]]
    assert idle_a and idle_b and idle_a != idle_b


def test_a_frame_runs_at_most_its_steps_and_waits_for_the_clock():
    sim = Simulation(CONFIG)
    player = Player(sim, steps_per_frame=STEPS_PER_FRAME, end_time_h=END_H)
    # The clock has not moved: nothing to do.
    assert player.frame() is None and sim.plant_time_h == 0.0
    # The clock enters the first long step: it starts, with one frame's steps.
    player.set_target(0.1)
    report = player.frame()
    assert sim.plant_time_h == pytest.approx(0.25)
    assert 0 < report.short_steps <= STEPS_PER_FRAME
    assert player.lag_h == 0.0
    # The clock passes the long step while it still relaxes: the player lags.
    player.set_target(0.3)
    assert player.lag_h == pytest.approx(0.05)
    # Relax the long step to rest, slice by slice; plant time stays.
    frames = 1
    while not player.settled:
        report = player.frame()
        assert report.short_steps <= STEPS_PER_FRAME
        frames += 1
    assert frames > 1 and sim.plant_time_h == pytest.approx(0.25)
    assert player.report.settled
    assert player.report.short_steps > STEPS_PER_FRAME
    # Settled: the next long step starts, as the clock is inside it.
    player.frame()
    assert sim.plant_time_h == pytest.approx(0.5) and player.lag_h == 0.0
    # The end: plant time stops at end_time_h and the player idles once settled.
    player.set_target(5.0)
    assert player.target_h == END_H
    while not (player.at_end and player.settled):
        player.frame()
    assert sim.plant_time_h == pytest.approx(END_H)
    assert player.frame() is None


def test_wall_time_does_not_enter():
    # The same player driven with real sleeps between frames and without: same states.
    def run(sleep_s):
        sim = Simulation(CONFIG)
        player = Player(sim, steps_per_frame=STEPS_PER_FRAME, end_time_h=0.5)
        player.set_target(0.5)
        out = []
        while not (player.at_end and player.settled):
            player.frame()
            time.sleep(sleep_s)
            out.append(sim.positions.copy())
        return out
    fast, slow = run(0.0), run(0.01)
    assert len(fast) == len(slow) > 2
    for x, y in zip(fast, slow):
        np.testing.assert_array_equal(x, y)


def test_steps_per_frame_must_be_positive():
    with pytest.raises(ValueError, match='steps_per_frame'):
        Player(Simulation(CONFIG), steps_per_frame=0)
