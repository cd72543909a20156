"""Ensembles over seeds (asagao_ros.ensemble): the statistics against known answers, and a
real ensemble of pillar fades through the sweep executor and the command line."""
import json
import math

import numpy as np
import pytest

from asagao_ros import ensemble
from asagao_ros.core.simulation import SimConfig


def test_benjamini_hochberg_matches_the_step_up_rule_by_hand():
    """p = (0.01, 0.04, 0.03, 0.5): sorted ranks give 0.04, 0.04 x 4/3, 0.03 x 4/2 ... and
    the running minimum from the top; NaN stays NaN and is not counted."""
    q = ensemble.benjamini_hochberg([0.01, 0.04, 0.03, 0.5, math.nan])
    assert q[:4] == pytest.approx([0.04, 0.04 * 4 / 3 * 1.0, 0.04 * 4 / 3, 0.5])
    assert math.isnan(q[4])
    assert np.all(ensemble.benjamini_hochberg([0.9, 0.95]) <= 1.0)


def test_wasserstein1_of_a_shifted_sample_is_the_shift():
    """W1 between a sample and itself moved by d is d, in the samples' unit."""
    a = np.random.default_rng(0).normal(size=40)
    assert ensemble.wasserstein1(a, a + 0.25) == pytest.approx(0.25)
    assert ensemble.wasserstein1(a, a) == 0.0


def test_compare_tells_a_shift_apart_and_not_the_same_distribution():
    """Two samples of one distribution: q well above 0.05 and an interval around a small
    W1; a shift of two standard deviations: q far below 0.05, the interval around it.
    A descriptor that is one constant in both is skipped."""
    rng = np.random.default_rng(1)
    a = {'x': rng.normal(size=30), 'c': np.full(30, 3.5)}
    same = {'x': rng.normal(size=30), 'c': np.full(30, 3.5)}
    shifted = {'x': rng.normal(size=30) + 2.0, 'c': np.full(30, 3.5)}
    (d_same,) = ensemble.compare(a, same)
    (d_shift,) = ensemble.compare(a, shifted)
    assert d_same.name == 'x' and d_same.q > 0.05
    assert d_shift.q < 1e-6 and d_shift.low < d_shift.w1 < d_shift.high
    assert 1.5 < d_shift.w1 < 2.5


def test_samples_flatten_lists_per_rank_and_pick_the_plant_time():
    results = [{'hours': np.array([0.5, 1.0]),
                'descriptors': [{'a': 1.0, 'c': [1.0, 2.0]}, {'a': 2.0 + k, 'c': [3.0, 4.0],
                                                             'none': None}]}
               for k in range(3)] + [{'error': np.asarray('refused')}]
    s = ensemble.samples(results, 1.0)
    assert sorted(s) == ['a', 'c[0]', 'c[1]']
    assert list(s['a']) == [2.0, 3.0, 4.0] and list(s['c[1]']) == [4.0] * 3


def test_a_1_h_grid_gets_a_long_step_to_2_5_h():
    """Every ensemble has a state at each compare time, whatever its long step."""
    assert ensemble.fade_hours(SimConfig(long_step_h=1.0)) == (1.0, 2.0, 2.5, 3.0, 4.0, 5.0)
    assert ensemble.fade_hours(SimConfig()) == tuple(0.5 * k for k in range(1, 11))


def test_an_ensemble_of_pillars_is_one_fade_per_seed_and_a_seed_repeats_bit_for_bit(tmp_path):
    """Three seeds of the pillar with 2 % variation through the sweep (serially): three
    different rest states; the same seeds again (no cache) end bit-identical."""
    cfg = SimConfig(scene='pillar', variation=0.02, max_short_steps=2000)
    hours = (0.5, 1.0)
    first, _ = ensemble.run(cfg, [0, 1, 2], hours=hours, workers=1, progress=False,
                            cache_dir=str(tmp_path))
    again, _ = ensemble.run(cfg, [0, 1, 2], hours=hours, workers=1, progress=False,
                            cache_dir=str(tmp_path), use_cache=False)
    ends = [r['positions'][-1] for r in first]
    assert all(np.array_equal(a, r['positions'][-1]) for a, r in zip(ends, again))
    assert np.abs(ends[0] - ends[1]).max() > 1e-6 and np.abs(ends[1] - ends[2]).max() > 1e-6
    assert all(len(r['descriptors']) == 2 and r['descriptors'][-1]['height_m'] > 0
               for r in first)


def test_the_command_line_prints_each_descriptor_and_writes_the_seeds(tmp_path, capsys):
    out = tmp_path / 'ens.json'
    status = ensemble.main(['--params-file', 'params/pillar.yaml', '--param', 'variation:=0.02',
                            '--seeds', '2', '--workers', '1', '--cache-dir', str(tmp_path),
                            '--json', str(out)])
    assert status == 0
    text = capsys.readouterr().out
    assert '2 seeds' in text and 'at 5 h' in text and 'tip_curl_deg[0]' in text
    data = json.loads(out.read_text())
    assert data['seeds'] == [0, 1] and len(data['descriptors']) == 2


def test_a_bad_override_is_refused_naming_it():
    with pytest.raises(ValueError, match='variation'):
        ensemble.config_of(None, ['variation:=0.5'])
    with pytest.raises(ValueError, match='no such parameter'):
        ensemble.config_of(None, ['gamma:=0.5'])
