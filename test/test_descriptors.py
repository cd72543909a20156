"""Shape descriptors (asagao_ros.core.descriptors) on shapes with known answers, and on the
real bloom."""
import json
import math

import numpy as np
import pytest

from asagao_ros.core import SimConfig, Simulation
from asagao_ros.core import audit
from asagao_ros.core import descriptors as d
from asagao_ros.core.scene import topology as topo
from asagao_ros.core.scene.bloom import upright_pillar_positions


# ----- known shapes -----------------------------------------------------------------------
def _tube(radius_bottom, radius_top, height, *, segments=40, rings=8, cap=False):
    """A triangulated truncated cone (a cylinder when the radii agree) about the z axis
    from z = 0 to ``height``, optionally closed at the top by a fan: (positions, triangles)."""
    angle = 2 * np.pi * np.arange(segments) / segments
    pts, tris = [], []
    for k in range(rings + 1):
        u = k / rings
        r = radius_bottom + (radius_top - radius_bottom) * u
        pts += [(r * math.cos(a), r * math.sin(a), height * u) for a in angle]
    for k in range(rings):
        for s in range(segments):
            a, b = k * segments + s, k * segments + (s + 1) % segments
            tris += [(a, b, b + segments), (a, b + segments, a + segments)]
    if cap:
        centre = len(pts)
        pts.append((0.0, 0.0, height))
        top = rings * segments
        tris += [(top + s, top + (s + 1) % segments, centre) for s in range(segments)]
    return np.array(pts), np.array(tris)


def _disk(radius, z=0.0, segments=36):
    """A flat regular polygon (a fan about its centre) at height ``z``."""
    angle = 2 * np.pi * np.arange(segments) / segments
    pts = [(0.0, 0.0, z)] + [(radius * math.cos(a), radius * math.sin(a), z) for a in angle]
    tris = [(0, 1 + s, 1 + (s + 1) % segments) for s in range(segments)]
    return np.array(pts), np.array(tris)


def _brute_aperture(x, tri, radius, base_z, grid):
    """Every ray against every triangle (barycentric coordinates), no rasterising."""
    x0, h, inside = d.aperture_rays(radius, grid)
    c = x0 + (np.arange(inside.shape[0]) + 0.5) * h
    px, py = np.meshgrid(c, c)
    px, py = px[inside], py[inside]
    p = x[tri]
    blocked = np.zeros(px.shape, bool)
    for a, b, cc in p:
        m = np.array([[b[0] - a[0], cc[0] - a[0]], [b[1] - a[1], cc[1] - a[1]]])
        if abs(np.linalg.det(m)) < 1e-18:
            continue
        uv = np.linalg.solve(m, np.stack([px - a[0], py - a[1]]))
        w = np.vstack([1 - uv.sum(axis=0), uv])
        z = w[0] * a[2] + w[1] * b[2] + w[2] * cc[2]
        blocked |= np.all(w >= -1e-12, axis=0) & (z > base_z + 1e-9)
    return 1.0 - blocked.mean()


def test_an_open_tube_is_fully_open_and_a_capped_one_closed():
    x, tri = _tube(0.004, 0.004, 0.03)
    assert d.mouth_aperture(x, tri, 0.0035) == 1.0
    x, tri = _tube(0.004, 0.004, 0.03, cap=True)
    assert d.mouth_aperture(x, tri, 0.0035) == 0.0


def test_a_tube_narrowing_over_the_mouth_leaves_its_top_opening_open():
    # Walls leaning in from r 4 mm at the base to 2 mm at the top: seen from above the
    # open part is the top ring's disk, (2 / 3.5)^2 of the mouth.
    x, tri = _tube(0.004, 0.002, 0.03, segments=120)
    value = d.mouth_aperture(x, tri, 0.0035)
    assert value == pytest.approx((2.0 / 3.5) ** 2, abs=0.01)
    assert value == pytest.approx(_brute_aperture(x, tri, 0.0035, 0.0, d.APERTURE_GRID),
                                  abs=1e-12)


def test_the_aperture_agrees_with_every_ray_against_every_triangle():
    # A crumpled sheet over the mouth, partly below the base: the rasterised count equals
    # the brute-force one ray for ray.
    rng = np.random.default_rng(3)
    x, tri = _tube(0.004, 0.001, 0.02, segments=24, rings=5)
    x = x + rng.normal(scale=0.0015, size=x.shape)
    x[:, 2] -= 0.002
    for grid in (16, 40):
        assert d.mouth_aperture(x, tri, 0.0035, grid=grid) == pytest.approx(
            _brute_aperture(x, tri, 0.0035, 0.0, grid), abs=1e-12)


def test_a_lid_above_the_base_closes_the_mouth_and_one_below_it_does_not():
    x, tri = _disk(0.01, z=0.02)
    assert d.mouth_aperture(x, tri, 0.0035) == 0.0
    x, tri = _disk(0.01, z=-0.001)
    assert d.mouth_aperture(x, tri, 0.0035) == 1.0
    # A lid covering half the mouth (x > 0) closes about half of it.
    x = np.array([[0.0, -0.01, 0.01], [0.01, -0.01, 0.01], [0.01, 0.01, 0.01],
                  [0.0, 0.01, 0.01]])
    half = d.mouth_aperture(x, np.array([[0, 1, 2], [0, 2, 3]]), 0.0035)
    assert half == pytest.approx(0.5, abs=0.02)


def test_a_flat_disk_has_no_height_its_diameter_and_a_profile_only_at_the_base():
    x, tri = _disk(0.02, segments=36)
    edges = d.surface_edges(tri)
    assert d.corolla_height(x) == 0.0
    assert d.corolla_diameter(x) == pytest.approx(0.04, rel=1e-12)  # opposite vertices
    profile = d.radius_profile(x, edges, (0.0, 0.005, 0.01))
    np.testing.assert_allclose(profile, [0.02, 0.0, 0.0], rtol=1e-12)


def test_the_profile_of_a_cone_grows_linearly_with_height():
    x, tri = _tube(0.004, 0.012, 0.04, segments=30, rings=4)
    heights = np.linspace(0.0, 0.04, 9)
    expected = 0.004 + (0.012 - 0.004) * heights / 0.04
    np.testing.assert_allclose(d.radius_profile(x, d.surface_edges(tri), heights), expected,
                               rtol=1e-12)
    assert d.corolla_height(x) == pytest.approx(0.04)
    assert d.radius_profile(x, d.surface_edges(tri), (0.05,))[0] == 0.0


def test_the_diameter_is_the_largest_pairwise_distance_even_off_the_axis():
    rng = np.random.default_rng(7)
    for shift in ((0.0, 0.0), (0.05, -0.02)):
        x = rng.normal(scale=(0.01, 0.02, 0.01), size=(400, 3))
        x[:, :2] += shift
        diff = x[:, None, :2] - x[None, :, :2]
        brute = float(np.sqrt(np.max(np.sum(diff ** 2, axis=2))))
        assert d.corolla_diameter(x) == pytest.approx(brute, rel=1e-12)


def _bent_pillar(topology, upright, angle_rad):
    """``upright`` (a pillar in its local frame, x radial) with its cross-sections turned
    toward the axis (-x) by angle_rad s / D about their width axis, rigidly, along an arc."""
    D = topology.sections
    x = np.empty_like(upright)
    centre = np.zeros(3)
    length = upright[topology.node_section == 1, 2].mean()  # section spacing
    for s in range(D + 1):
        phi = angle_rad * s / D
        if s > 0:
            mid = angle_rad * (s - 0.5) / D
            centre = centre + length * np.array([-math.sin(mid), 0.0, math.cos(mid)])
        rot = np.array([[math.cos(phi), 0.0, -math.sin(phi)], [0.0, 1.0, 0.0],
                        [math.sin(phi), 0.0, math.cos(phi)]])
        m = topology.node_section == s
        local = upright[m] - np.array([0.0, 0.0, upright[m, 2].mean()])
        x[m] = centre + local @ rot.T
    return x


def _upright(t):
    """An upright pillar of topology ``t`` in its local frame (the default flower's sizes)."""
    return upright_pillar_positions(t, height_m=0.06, width_base_m=0.004, width_tip_m=0.006,
                                    thickness_base_m=0.003, thickness_tip_m=0.001)


@pytest.mark.parametrize('degrees', [120.0, -30.0, 400.0])
def test_a_pillar_turned_by_a_known_angle_has_that_curl(degrees):
    t = topo.pillar_topology(10)
    upright = _upright(t)
    bent = _bent_pillar(t, upright, math.radians(degrees))
    # The rib's own shape is rigidly the same wherever it stands.
    turn = np.array([[0.6, -0.8, 0.0], [0.8, 0.6, 0.0], [0.0, 0.0, 1.0]])
    bent = bent @ turn.T + np.array([0.005, 0.0, 0.0])
    upright = upright @ turn.T + np.array([0.005, 0.0, 0.0])
    np.testing.assert_allclose(d.tip_curls_sorted(bent, upright, t, 1), [degrees], atol=1e-9)


def test_curls_come_sorted_whatever_pillar_has_them():
    t = topo.flower_topology(sections=6, columns=1, pillars=5)
    n_pillar = 4 * (t.sections + 1)
    pt = topo.pillar_topology(6)
    one = _upright(pt)
    reference = np.zeros((t.node_count, 3))
    x = np.zeros((t.node_count, 3))
    angles = [50.0, -10.0, 200.0, 5.0, 90.0]
    for p, a in enumerate(angles):
        reference[p * n_pillar:(p + 1) * n_pillar] = one
        x[p * n_pillar:(p + 1) * n_pillar] = _bent_pillar(pt, one, math.radians(a))
    np.testing.assert_allclose(d.tip_curls_sorted(x, reference, t, 5), sorted(angles),
                               atol=1e-9)


# ----- the real flower ----------------------------------------------------------------
@pytest.fixture(scope='module')
def bloom():
    # The symmetric bloom (variation 0): the 72 deg turn test maps it onto itself.
    return Simulation(SimConfig(variation=0.0))


def test_the_bloom_is_open_tall_and_wide_with_no_curl(bloom):
    cfg = bloom.config
    got = d.describe(bloom.model, bloom.state)
    json.dumps(got, allow_nan=False)   # plain JSON numbers and lists
    # The mouth: the middle of a pillar's inner face, R - T_b / 2.
    assert got['mouth_radius_m'] == pytest.approx(cfg.base_radius_m - cfg.thickness_base_m / 2)
    assert got['aperture'] == 1.0      # the bloom's tube hides nothing of its mouth
    x = bloom.bloom_positions
    r_max = float(np.max(np.hypot(x[:, 0], x[:, 1])))
    assert 2 * r_max * math.cos(math.pi / 20) <= got['diameter_m'] <= 2 * r_max + 1e-12
    assert got['height_m'] == pytest.approx(float(x[:, 2].max()))
    assert 0.5 * cfg.pillar_height_m < got['height_m'] < cfg.pillar_height_m
    profile = got['radius_profile_m']
    assert len(profile) == len(d.PROFILE_HEIGHTS_M)
    # The funnel widens from the base up to the rim, and nothing is above the flower.
    top = [r for z, r in zip(d.PROFILE_HEIGHTS_M, profile) if z <= got['height_m']]
    assert profile[0] >= cfg.base_radius_m and all(np.diff(top[1:]) > 0)
    assert all(r == 0.0 for z, r in zip(d.PROFILE_HEIGHTS_M, profile) if z > got['height_m'])
    assert got['tip_curl_deg'] == [0.0] * cfg.pillar_count
    assert got['energy_j'] == pytest.approx(bloom.energy(), rel=1e-12)
    assert d.describe(bloom.model, bloom.bloom_positions)['energy_j'] is None
    assert d.describe(bloom.model, bloom.bloom_positions)['aperture'] == got['aperture']


def _rotate_labels(model, x, turns=1):
    """The flower ``x`` turned by turns x 360/P deg about the axis, relabelled so that
    pillar p + turns stands where pillar p was turned to (the bloom maps onto itself)."""
    t = model.topology
    P, D = model.config.pillar_count, t.sections
    n_pillar = 4 * (D + 1)
    per_membrane = 2 * model.config.membrane_columns * (D + 1)
    source = np.empty(t.node_count, dtype=np.int64)
    for p in range(P):
        q = (p + turns) % P
        source[q * n_pillar:(q + 1) * n_pillar] = np.arange(p * n_pillar, (p + 1) * n_pillar)
        base = P * n_pillar
        source[base + q * per_membrane: base + (q + 1) * per_membrane] = np.arange(
            base + p * per_membrane, base + (p + 1) * per_membrane)
    a = 2 * math.pi * turns / P
    turn = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0],
                     [0.0, 0.0, 1.0]])
    return x[source] @ turn.T


def test_a_72_degree_turn_of_the_flower_keeps_its_descriptors(bloom):
    model = bloom.model
    np.testing.assert_allclose(_rotate_labels(model, bloom.bloom_positions),
                               bloom.bloom_positions, atol=1e-12)
    # An asymmetric flower: the bloom with every petal crumpled its own way (the base and
    # the tube kept).
    rng = np.random.default_rng(11)
    x = bloom.bloom_positions.copy()
    free = model.topology.node_section > model.topology.sections // 2
    x[free] += rng.normal(scale=0.004, size=(int(free.sum()), 3))
    x[free, :2] *= 0.3                  # pulled in over the mouth
    turned = _rotate_labels(model, x)
    a, b = d.describe(model, x), d.describe(model, turned)
    curls = d.tip_curls_sorted(x, bloom.bloom_positions, model.topology, 5)
    assert len(set(np.round(curls, 6))) == 5      # five different curls
    np.testing.assert_allclose(b['tip_curl_deg'], a['tip_curl_deg'], atol=1e-9)
    unsorted = audit.pillar_curls_deg(turned, bloom.bloom_positions, model.topology, 5)
    np.testing.assert_allclose(
        unsorted, np.roll(audit.pillar_curls_deg(x, bloom.bloom_positions,
                                                   model.topology, 5), 1), atol=1e-9)
    assert b['diameter_m'] == pytest.approx(a['diameter_m'], rel=1e-12)
    assert b['height_m'] == pytest.approx(a['height_m'], rel=1e-12)
    np.testing.assert_allclose(b['radius_profile_m'], a['radius_profile_m'], rtol=1e-12)
    # The square ray grid is not five-fold symmetric: equal to within its resolution.
    assert 0.0 < a['aperture'] < 1.0
    assert b['aperture'] == pytest.approx(a['aperture'], abs=0.01)


def test_bad_positions_are_refused_with_the_shape_named(bloom):
    with pytest.raises(ValueError, match=r'\[1050, 3\]'):
        d.describe(bloom.model, np.zeros((10, 3)))
    x = bloom.bloom_positions.copy()
    x[5, 0] = np.nan
    with pytest.raises(ValueError, match='finite'):
        d.describe(bloom.model, x)
    with pytest.raises(ValueError, match='mouth radius'):
        d.mouth_aperture(x, bloom.topology.triangles, 0.0)


def test_one_pillar_has_no_mouth():
    sim = Simulation(SimConfig(scene='pillar'))
    got = d.describe(sim.model, sim.state)
    assert got['aperture'] is None and got['mouth_radius_m'] is None
    assert got['tip_curl_deg'] == [0.0] and got['height_m'] > 0


# ----- where they are shown -------------------------------------------------------------
def test_diagnostics_carry_the_scalar_descriptors_and_follow_the_positions(bloom):
    from asagao_ros import diagnostics

    def values():
        return dict(diagnostics.status_values(bloom, None, state='running',
                                              wall_per_frame_s=0.0, realtime_factor=0.0))
    got = d.describe(bloom.model, bloom.state)
    shown = values()
    assert float(shown['aperture']) == pytest.approx(got['aperture'], rel=1e-5)
    assert float(shown['diameter_m']) == pytest.approx(got['diameter_m'], rel=1e-5)
    assert float(shown['height_m']) == pytest.approx(got['height_m'], rel=1e-5)
    assert float(shown['energy_j']) == pytest.approx(got['energy_j'], rel=1e-5)
    assert shown['tip_curl_max_deg'] == shown['tip_curl_min_deg'] == '0'
    saved = bloom.positions.copy()
    try:
        # Lifting the whole flower by 1 cm keeps its shape and raises its gravity energy.
        bloom.positions[:, 2] += 0.01
        lifted = values()
        assert float(lifted['height_m']) == pytest.approx(got['height_m'] + 0.01, rel=1e-5)
        assert float(lifted['energy_j']) > float(shown['energy_j'])
    finally:
        bloom.positions[:] = saved
    assert values() == shown


def test_fade_bench_reports_descriptors_per_long_step_and_plots_them(tmp_path, ros_env):
    import os
    import subprocess
    import sys
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    png = tmp_path / 'fade.png'
    result = subprocess.run(
        [sys.executable, os.path.join('bench', 'fade.py'), '--scene', 'pillar',
         '--end-hours', '1', '--json', '--plot', str(png)],
        cwd=repo, env=ros_env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report['radius_profile_heights_m'] == list(d.PROFILE_HEIGHTS_M)
    steps = report['long_steps']
    assert [s['hours'] for s in steps] == [0.0, 0.5, 1.0]
    for s in steps:
        got = s['descriptors']
        assert got['aperture'] is None                  # one pillar has no mouth
        assert got['tip_curl_deg'] == pytest.approx(s['pillar_curls_deg'])
        assert got['height_m'] > 0 and got['energy_j'] > 0
        assert len(got['radius_profile_m']) == len(d.PROFILE_HEIGHTS_M)
    # The rib rolls in: its outline shrinks.
    assert steps[-1]['descriptors']['diameter_m'] < steps[0]['descriptors']['diameter_m']
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
