"""A garden of flowers: independent states, one shared bloom, no contact between flowers
(refused where it could happen), fixed parts never stepped."""
import numpy as np
import pytest

from asagao_ros.core.garden import Garden, bounding_sphere, spacing_m
from asagao_ros.core.simulation import SimConfig, Simulation

SPACED = [(0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (0.0, 0.1, 0.0)]


@pytest.fixture(scope='module')
def config():
    # Without natural variation every flower is the same plant (one shared bloom).
    return SimConfig(solver='dynamics', scene='pillar', max_short_steps=20000, variation=0.0)


def test_each_flower_fades_exactly_as_it_would_alone(config):
    garden = Garden(config, SPACED)
    alone = Simulation(config)
    for _ in range(2):
        reports = garden.long_step()
        alone.long_step()
        assert len(reports) == 3
    for flower in garden.flowers:
        assert np.array_equal(flower.positions, alone.positions)


def test_with_variation_flower_k_is_seed_plus_k_and_fades_as_it_would_alone(config):
    """A garden with natural variation gives flower k the seed seed + k: its own bloom,
    and a fade bit-identical to that seed's alone."""
    from asagao_ros.core.garden import flower_config
    varied = config.replace(variation=0.02, seed=5)
    garden = Garden(varied, SPACED[:2])
    garden.long_step()
    assert [f.config.seed for f in garden.flowers] == [5, 6]
    assert not np.array_equal(garden.flowers[0].bloom_positions,
                              garden.flowers[1].bloom_positions)
    alone = Simulation(flower_config(varied, 1))
    alone.long_step()
    assert np.array_equal(garden.flowers[1].positions, alone.positions)


def test_flowers_share_the_bloom_but_not_their_state(config):
    garden = Garden(config, SPACED)
    a, b = garden.flowers[0], garden.flowers[1]
    assert a.model is b.model             # one Model: topology, springs, bloom
    assert a.state is not b.state
    for name in ('positions', 'velocities', 'spring_rest', 'schedule', 'contact_flags',
                 'collision_state'):
        assert getattr(a.state, name) is not getattr(b.state, name), name
    garden.set_gammas(1, gamma_inner=0.3)
    garden.long_step()
    assert a.config.gamma_inner == 0.7 and b.config.gamma_inner == 0.3
    assert not np.array_equal(a.positions, b.positions)


def test_world_positions_and_marker_ids(config):
    garden = Garden(config, SPACED, marker_id_base=7)
    assert [garden.marker_id(k) for k in range(3)] == [7, 8, 9]
    for k, base in enumerate(SPACED):
        assert np.allclose(garden.world_positions(k) - garden.flowers[k].positions, base)
    assert garden.node_count == 3 * garden.flowers[0].topology.node_count


def test_flowers_that_could_touch_are_refused_naming_them(config):
    with pytest.raises(ValueError, match='flowers 0 and 1 .* not modelled'):
        Garden(config, [(0.0, 0.0, 0.0), (0.01, 0.0, 0.0)])
    gap = spacing_m(config)
    Garden(config, [(0.0, 0.0, 0.0), (gap, 0.0, 0.0)])


def test_spheres_stay_apart_through_the_fade(config):
    garden = Garden(config, SPACED)
    for _ in range(3):
        garden.long_step()
        assert garden.overlapping_pairs() == []
    centre, radius = bounding_sphere(garden.flowers[0].positions)
    assert np.all(np.linalg.norm(garden.flowers[0].positions - centre, axis=1) <= radius)


def test_fixed_parts_are_never_stepped():
    garden = Garden(SimConfig(solver='dynamics', scene='flower', fix_lower_half=True, max_short_steps=3000),
                    SPACED[:2])
    fixed = garden.flowers[0].fixed_mask
    before = [f.positions[fixed].copy() for f in garden.flowers]
    garden.long_step()
    garden.long_step(max_short_steps=200)
    for flower, x in zip(garden.flowers, before):
        assert np.array_equal(flower.positions[fixed], x)
    assert garden.free_node_count < garden.node_count


def test_bad_layouts_and_solvers_are_refused(config):
    with pytest.raises(ValueError, match='positions'):
        Garden(config, [(0.0, 0.0)])
    with pytest.raises(ValueError, match='finite'):
        Garden(config, [(0.0, float('nan'), 0.0)])
    with pytest.raises(ValueError, match='solver'):
        Garden(config.replace(solver='lbfgs'), SPACED[:1])
