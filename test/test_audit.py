"""The independent audit (asagao_ros.core.audit) against geometry worked out by hand, its
broad phase against all pairs, and the bloomed flower (no ROS here)."""
import math
from fractions import Fraction

import numpy as np
import pytest

from asagao_ros.core import audit
from asagao_ros.core.audit import crossings as audit_crossings
from asagao_ros.core.scene import topology as topo


@pytest.fixture(scope='module')
def flower():
    """The bloomed flower (built once: 20-60 s of compilation and relaxation cold)."""
    from asagao_ros.core.simulation import SimConfig, Simulation
    return Simulation(SimConfig(scene='flower'))


def _count(x, triangles):
    return audit.self_intersections(np.asarray(x, float), np.asarray(triangles))


# ----- orient3d ---------------------------------------------------------------------------
def _exact_orientation(a, b, c, d):
    fa, fb, fc, fd = ([Fraction(float(v)) for v in p] for p in (a, b, c, d))
    u, v, w = ([p[k] - fa[k] for k in range(3)] for p in (fb, fc, fd))
    det = (u[0] * (v[1] * w[2] - v[2] * w[1]) - u[1] * (v[0] * w[2] - v[2] * w[0])
           + u[2] * (v[0] * w[1] - v[1] * w[0]))
    return (det > 0) - (det < 0)


def test_orient3d_sign_is_exact_on_nearly_coplanar_points_where_floating_point_fails():
    rng = np.random.default_rng(7)
    wrong_naive = mismatches = zeros = 0
    for k in range(1500):
        a, b, c = rng.random((3, 3)) * 0.1 - 0.05
        u, v = rng.random(2) * 3 - 1
        d = a + u * (b - a) + v * (c - a)        # on the plane up to rounding
        if k % 3 == 0:
            d = d + rng.normal(size=3) * 1e-18   # just off it
        elif k % 3 == 1:                          # exactly coplanar on a coarse lattice
            a, b, d = (np.round(p, 3) for p in (a, b, d))
            c = a + 2 * (b - a)
        exact = _exact_orientation(a, b, c, d)
        naive = np.sign(np.linalg.det(np.array([b - a, c - a, d - a])))
        wrong_naive += naive != exact
        zeros += exact == 0
        mismatches += audit.orient3d(a, b, c, d) != exact
    assert mismatches == 0
    assert wrong_naive > 100 and zeros > 10   # the cases are hard ones


# ----- self-intersections: hand-counted configurations -----------------------------------
BIG = [(-1, -1, 0), (3, -1, 0), (-1, 3, 0)]   # a triangle in z = 0 around the origin


def test_a_spike_through_a_triangle_is_two_pairs():
    # Two edges of the spike pass through the big triangle's interior; its third edge and
    # all of the big triangle's edges miss the spike.
    x = BIG + [(0, 0, -1), (0.5, 0, 1), (0, 0.5, 1)]
    assert _count(x, [[0, 1, 2], [3, 4, 5]]) == (2, 2)


def test_linked_triangles_are_one_pair_each_way():
    # A in y = 0; B in x = 0: B's top edge goes through A and A's base edge through B.
    x = [(-1, 0, 0), (1, 0, 0), (0.3, 0, 2), (0, -1, 1), (0, 1, 1), (0, 0.2, -1)]
    pairs = audit.self_intersection_pairs(np.array(x, float), np.array([[0, 1, 2], [3, 4, 5]]))
    edges = audit.surface_edges([[0, 1, 2], [3, 4, 5]])
    assert sorted((tuple(edges[e]), f) for e, f in pairs) == [((0, 1), 1), ((3, 4), 0)]


def test_a_quad_through_a_big_triangle_counts_the_owners_of_the_crossing_edges():
    # The vertical quad (two triangles) cuts the big triangle along y = 0: its two side
    # edges and its diagonal cross, the big triangle's edges miss. Three triangles are
    # involved, two of them only as owners of crossing edges.
    quad = [(-0.5, 0, -1), (0.5, 0, -1), (0.5, 0, 1), (-0.5, 0, 1)]
    x = BIG + quad
    assert _count(x, [[0, 1, 2], [3, 4, 5], [3, 5, 6]]) == (3, 3)


def test_a_small_triangle_through_a_quad_diagonal():
    # A thin triangle in z = 0 around the origin pierced by the quad's diagonal; its two
    # long edges pierce one quad triangle each.
    quad = [(-1, 0, -1), (1, 0, -1), (1, 0, 1), (-1, 0, 1)]
    thin = [(-0.2, -1, 0), (0.2, -1, 0), (0, 1, 0)]
    assert _count(quad + thin, [[0, 1, 2], [0, 2, 3], [4, 5, 6]]) == (3, 3)


def test_triangles_sharing_a_node_count_only_the_edge_that_shares_none():
    # B shares node 0 with A and folds through it: only B's far edge 3-4 passes through A;
    # the edges at the shared node touch A at that node and never count.
    x = [(0, 0, 0), (2, 0, 0), (0, 2, 0), (1, 1, 1), (0.5, 0.5, -1)]
    edges = audit.surface_edges([[0, 1, 2], [0, 3, 4]])
    pairs = audit.self_intersection_pairs(np.array(x, float), np.array([[0, 1, 2], [0, 3, 4]]))
    assert [(tuple(edges[e]), f) for e, f in pairs] == [((3, 4), 0)]
    # A flat fan around a node, and a quad folded flat onto itself along its diagonal
    # (coplanar overlap): nothing.
    fan = [(0, 0, 0)] + [(math.cos(a), math.sin(a), 0) for a in np.linspace(0, 5, 6)]
    assert _count(fan, [[0, k, k + 1] for k in range(1, 6)]) == (0, 0)
    folded = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0.8, 0.2, 0)]   # node 3 folded back over
    assert _count(folded, [[0, 1, 2], [0, 2, 3]]) == (0, 0)


@pytest.mark.parametrize('other, why', [
    ([(0, 0, 0.1), (0.5, 0, 1), (0, 0.5, 1)], 'above, separated'),
    ([(0, 0, 0), (0.5, 0, 1), (0, 0.5, 1)], 'a corner resting on the interior'),
    ([(0, 0, 0), (0.5, 0, 0), (0.2, 0.5, 1)], 'an edge lying in the plane'),
    ([(1, -1, 0), (1, -1, 1), (1, -2, -1)], 'an edge ending on an edge'),
    ([(-2, -1, 1), (4, -1, -1), (1, -3, 0.5)], "an edge through the big triangle's edge"),
    ([(-1, -1, 1), (-1, -1, -1), (-3, -3, 0)], "an edge through the big triangle's corner"),
    ([(0, 0, 0), (1, 0, 0), (0, 1, 0)], 'coplanar overlap'),
    ([(5, 5, -1), (6, 5, 1), (5, 6, 1)], 'through the plane but beside the triangle'),
])
def test_separated_and_touching_configurations_count_nothing(other, why):
    assert _count(BIG + other, [[0, 1, 2], [3, 4, 5]]) == (0, 0), why


def test_any_push_past_a_touch_is_counted():
    # The resting corner of the touching case, 1e-12 m further down: a crossing.
    x = BIG + [(0, 0, -1e-12), (0.5, 0, 1), (0, 0.5, 1)]
    assert _count(x, [[0, 1, 2], [3, 4, 5]]) == (2, 2)


def test_broad_phase_misses_nothing_on_random_meshes():
    rng = np.random.default_rng(2024)
    crossings = 0
    for k in range(300):
        n = int(rng.integers(5, 16))
        x = rng.random((n, 3)) * rng.choice([1e-3, 1.0, 50.0])
        if k % 3 == 0:
            x = np.round(x, 1)        # lattice points: many exact touches and coplanarities
        if k % 5 == 0:
            x[:, 2] *= 0.01            # flat meshes: long, thin boxes
        tris = np.array([rng.choice(n, 3, replace=False) for _ in range(rng.integers(2, 14))])
        grid = audit.self_intersections(x, tris)
        count, involved, pairs = audit_crossings._self_intersections_brute(x, tris)
        assert grid == (count, involved), k
        assert sorted(map(tuple, audit.self_intersection_pairs(x, tris))) == \
            sorted(map(tuple, pairs)), k
        crossings += count
    assert crossings > 300   # the meshes do cross: the comparison is not vacuous


# ----- the flower -------------------------------------------------------------------------
def test_bloom_surface_has_no_self_intersection_and_the_broad_phase_agrees(flower):
    x, tris = flower.positions, flower.topology.triangles
    assert audit.self_intersections(x, tris) == (0, 0)
    assert audit_crossings._self_intersections_brute(x, tris)[:2] == (0, 0)


def _outer_membrane_node(sim, section=15):
    """A free outer-layer node of membrane 0's middle column and its inner partner."""
    t = sim.topology
    D = t.sections
    first = sim.config.pillar_count * 4 * (D + 1)
    inner = first + 2 * (D + 1) + section   # own column 1, layer 0
    outer = inner + (D + 1)                 # own column 1, layer 1
    assert t.node_part[inner] == t.node_part[outer] == topo.MEMBRANE
    assert (t.node_layer[inner], t.node_layer[outer]) == (topo.INNER, topo.OUTER)
    assert t.node_section[inner] == t.node_section[outer] == section
    assert section > D // 2                 # above the fixed lower half: a free node
    return inner, outer


def test_a_node_pushed_through_the_inner_surface_is_counted(flower):
    inner, outer = _outer_membrane_node(flower)
    x = flower.positions.copy()
    x[outer] = x[inner] + (x[inner] - x[outer])   # mirrored through the inner layer
    tris = flower.topology.triangles
    count, involved = audit.self_intersections(x, tris)
    assert count > 0 and involved > 0
    assert audit_crossings._self_intersections_brute(x, tris)[:2] == (count, involved)
    signs = audit.cell_tet_signs(flower.bloom_positions, flower.topology.cells)
    assert audit.inverted_cells(x, flower.topology.cells, signs) > 0


def test_weld_of_the_published_triangle_list_recovers_the_mesh(flower):
    x, tris = flower.positions, flower.topology.triangles
    points = x[tris].reshape(-1, 3)
    nodes, welded = audit.weld_points(points)
    assert nodes.shape == (1050, 3) and welded.shape == (2500, 3)
    assert np.array_equal(nodes[welded], x[tris])
    assert audit.self_intersections(nodes, welded) == audit.self_intersections(x, tris)
    # Copies a little apart merge when rounded (to 1 um here: far below the node spacing,
    # far above the jitter, so no copy straddles a rounding boundary).
    jittered = points + np.random.default_rng(0).normal(size=points.shape) * 1e-15
    assert audit.weld_points(jittered, decimals=6)[0].shape == (1050, 3)
    assert audit.weld_points(jittered, decimals=None)[0].shape[0] > 1050


# ----- cells ------------------------------------------------------------------------------
def _unit_cell(mirror=False):
    # Corner (a, b, l) at x = l, y = b, z = a (the pillar's radial, tangential, up frame).
    x = np.array([[l, b, a] for a in (0, 1) for b in (0, 1) for l in (0, 1)], float)
    if mirror:
        x[:, 0] *= -1
    return x, np.arange(8, dtype=np.int32)[None]


def test_cell_tets_are_a_split_around_the_main_diagonal_with_one_orientation():
    assert audit.CELL_TETS.shape == (6, 4)
    assert all(0 in t and 7 in t for t in audit.CELL_TETS.tolist())
    assert len({frozenset(t) for t in audit.CELL_TETS.tolist()}) == 6
    x, cells = _unit_cell()
    vol = audit.cell_tet_volumes(x, cells)
    assert np.allclose(vol, 1 / 6)   # equal, all positive, sum = the cube's volume


@pytest.mark.parametrize('mirror', [False, True])
def test_a_corner_pushed_through_the_opposite_face_inverts_the_cell(mirror):
    x, cells = _unit_cell(mirror)
    signs = audit.cell_tet_signs(x, cells)
    assert np.all(signs == (-1 if mirror else 1))    # a mirrored part: judged by its reference
    assert audit.inverted_cells(x, cells, signs) == 0
    sheared = x.copy()
    sheared[4:, 0] += 0.4                             # the upper face slides: still fine
    assert audit.inverted_cells(sheared, cells, signs) == 0
    pushed = x.copy()
    pushed[7, 2] = -0.5                               # corner 7 below the lower face
    assert audit.inverted_cells(pushed, cells, signs) == 1
    assert audit.negative_volume_cells(pushed, cells, signs) == 0   # the cell as a whole is not
    everted = x.copy()
    everted[:, 2] *= -1                               # turned inside out
    assert audit.inverted_cells(everted, cells, signs) == 1
    assert audit.negative_volume_cells(everted, cells, signs) == 1
    flat = x.copy()
    flat[:, 2] = 0.0
    assert audit.inverted_cells(flat, cells, signs) == 1


def test_bloom_has_no_inverted_cell(flower):
    cells = flower.topology.cells
    signs = audit.cell_tet_signs(flower.bloom_positions, cells)
    assert np.all(signs != 0)
    assert audit.inverted_cells(flower.positions, cells, signs) == 0
    assert audit.negative_volume_cells(flower.positions, cells, signs) == 0


# ----- curl -------------------------------------------------------------------------------
L, W, T, R = 0.06, 0.003, 0.0025, 0.005


def _bent_pillar(theta_deg, D=20, angle=0.0):
    """Positions of pillar_topology(D) bent into a circular arc of total angle theta about
    its width axis, cross-sections rotated rigidly, the tip rolling toward the flower axis
    for theta > 0; the pillar stands at radius R, azimuth ``angle`` [rad]."""
    theta = math.radians(theta_deg)
    x = np.empty((4 * (D + 1), 3))
    for k, (column, layer) in enumerate(topo.PILLAR_CORNERS):
        ox = T / 2 if layer == 1 else -T / 2     # outer layer away from the axis
        oy = W / 2 if column == 1 else -W / 2    # plus side counter-clockwise
        for s in range(D + 1):
            phi = theta * s / D
            if abs(theta) < 1e-12:
                cx, cz = 0.0, L * s / D
            else:
                rho = L / theta
                cx, cz = -rho * (1 - math.cos(phi)), rho * math.sin(phi)
            # Rotation about +y by -phi: the centre line turns from +z toward -x.
            x[k * (D + 1) + s] = (R + cx + ox * math.cos(phi), oy, cz + ox * math.sin(phi))
    c, s_ = math.cos(angle), math.sin(angle)
    return x @ np.array([[c, s_, 0], [-s_, c, 0], [0, 0, 1]])


@pytest.mark.parametrize('theta', [90.0, 270.0, 400.0, -60.0])
def test_curl_of_an_arc_is_its_angle_positive_toward_the_axis(theta):
    t = topo.pillar_topology(20)
    curl = audit.pillar_curls_deg(_bent_pillar(theta), _bent_pillar(0.0), t, 1)
    assert curl.shape == (1,)
    assert curl[0] == pytest.approx(theta, abs=1.0)


def test_curl_does_not_jump_as_the_rib_rolls_past_a_full_turn():
    t = topo.pillar_topology(20)
    straight = _bent_pillar(0.0)
    thetas = np.arange(0.0, 500.1, 5.0)
    curls = np.array([audit.pillar_curls_deg(_bent_pillar(a), straight, t, 1)[0]
                      for a in thetas])
    assert np.max(np.abs(curls - thetas)) < 1.0
    assert np.all(np.abs(np.diff(curls) - 5.0) < 1.0)
    # Against a bent reference: only the change counts.
    assert audit.pillar_curls_deg(_bent_pillar(300.0), _bent_pillar(120.0), t, 1)[0] == \
        pytest.approx(180.0, abs=1.0)


def test_curl_is_measured_per_pillar_of_a_flower():
    t = topo.flower_topology(20, 3, 5)
    n = 4 * 21
    thetas = [10.0, 100.0, 190.0, 280.0, 370.0]
    x = np.zeros((t.node_count, 3))
    ref = np.zeros((t.node_count, 3))
    for p, theta in enumerate(thetas):
        x[p * n:(p + 1) * n] = _bent_pillar(theta, angle=2 * math.pi * p / 5)
        ref[p * n:(p + 1) * n] = _bent_pillar(0.0, angle=2 * math.pi * p / 5)
    assert audit.pillar_curls_deg(x, ref, t, 5) == pytest.approx(thetas, abs=1.0)
    with pytest.raises(ValueError):
        audit.pillar_curls_deg(x, ref, t, 6)      # part 5 is a membrane
    with pytest.raises(ValueError):                # no pillar layout at the start
        m = topo.membrane_topology(20, 3)
        audit.pillar_curls_deg(np.zeros((m.node_count, 3)), np.zeros((m.node_count, 3)), m, 1)


def test_bloom_opens_the_ribs_away_from_the_axis(flower):
    # The bloom bends each rib outward from its upright start (Fig. 3): a negative curl.
    from asagao_ros.core.scene.bloom import place_radially, upright_pillar_positions
    cfg, t = flower.config, flower.topology
    upright = upright_pillar_positions(
        topo.pillar_topology(cfg.sections), height_m=cfg.pillar_height_m,
        width_base_m=cfg.width_base_m, width_tip_m=cfg.width_tip_m,
        thickness_base_m=cfg.thickness_base_m, thickness_tip_m=cfg.thickness_tip_m)
    ref = flower.bloom_positions.copy()
    n = upright.shape[0]
    for p in range(cfg.pillar_count):
        ref[p * n:(p + 1) * n] = place_radially(upright, 2 * math.pi * p / cfg.pillar_count,
                                                cfg.base_radius_m)
    curls = audit.pillar_curls_deg(flower.bloom_positions, ref, t, cfg.pillar_count)
    assert np.all(curls < -30.0)
    assert np.allclose(audit.pillar_curls_deg(flower.bloom_positions, flower.bloom_positions,
                                              t, cfg.pillar_count), 0.0)
