"""The rest-state solver and its contact: barrier derivatives, CCD that never lets a step
cross, converged rest states without self-intersection or inverted cells, judged by the
independent oracle of :mod:`asagao_ros.core.audit`."""
import dataclasses
import os

import numpy as np
import pytest

from asagao_ros.core import audit
from asagao_ros.core.geometry.tets import CELL_TETS, tet_volumes
from asagao_ros.core.newton import contact, solver as newton
from asagao_ros.core.linalg import projection
from asagao_ros.core.simulation import SimConfig, Simulation, newton_solve
from asagao_ros.core.warmup import config_from_params_file

D_HAT = 1e-4
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _mesh_one_triangle():
    """Nodes 0-2: a triangle in z = 0 (1 mm legs); node 3 above it; nodes 4-5 an edge."""
    x = np.array([[0.0, 0.0, 0.0], [1e-3, 0.0, 0.0], [0.0, 1e-3, 0.0],
                  [2e-4, 2e-4, 5e-5], [-2e-4, 3e-4, 4e-5], [6e-4, 3e-4, 4e-5]])
    vertices = np.array([3], np.int32)
    edges = np.array([[0, 1], [1, 2], [0, 2], [4, 5]], np.int32)
    triangles = np.array([[0, 1, 2]], np.int32)
    return x, vertices, edges, triangles


@pytest.mark.parametrize('kind', [0, 1])
def test_barrier_gradient_and_hessian_match_finite_differences(kind):
    x, vertices, edges, triangles = _mesh_one_triangle()
    pt = np.array([[0, 0]], np.int32) if kind == 0 else np.empty((0, 2), np.int32)
    ee = np.array([[3, 0]], np.int32) if kind == 1 else np.empty((0, 2), np.int32)
    # EE: edge 4-5 crosses above edge 0-1 at 0.04 mm; PT: node 3 0.05 mm over the face.
    if kind == 1:
        x[4] = [3e-4, -2e-4, 4e-5]
        x[5] = [3e-4, 2e-4, 4e-5]
    kappa = 10.0
    grad = np.zeros_like(x)
    nodes = np.zeros((1, 4), np.int64)
    blocks = np.zeros((1, 12, 12))
    energy, active, _ = contact.barrier_terms(x, pt, ee, vertices, edges, triangles, D_HAT,
                                              kappa, grad, nodes, blocks)
    assert active == 1 and energy > 0
    h = 1e-9
    for node in nodes[0]:
        for axis in range(3):
            xp, xm = x.copy(), x.copy()
            xp[node, axis] += h
            xm[node, axis] -= h
            fd = (contact.barrier_energy(xp, pt, ee, vertices, edges, triangles, D_HAT, kappa)
                  - contact.barrier_energy(xm, pt, ee, vertices, edges, triangles, D_HAT,
                                           kappa)) / (2 * h)
            assert fd == pytest.approx(grad[node, axis], rel=1e-5, abs=1e-9)
    # Hessian column by column from the analytic gradient.
    for k, node in enumerate(nodes[0]):
        for axis in range(3):
            gp, gm = np.zeros_like(x), np.zeros_like(x)
            xp, xm = x.copy(), x.copy()
            xp[node, axis] += h
            xm[node, axis] -= h
            contact.barrier_terms(xp, pt, ee, vertices, edges, triangles, D_HAT, kappa, gp,
                                  np.zeros((1, 4), np.int64), np.zeros((1, 12, 12)))
            contact.barrier_terms(xm, pt, ee, vertices, edges, triangles, D_HAT, kappa, gm,
                                  np.zeros((1, 4), np.int64), np.zeros((1, 12, 12)))
            column = ((gp - gm) / (2 * h))[nodes[0]].ravel()
            np.testing.assert_allclose(blocks[0][:, 3 * k + axis], column, rtol=1e-3,
                                       atol=1e-3 * np.abs(column).max())


def test_ccd_stops_a_node_aimed_straight_through_a_face_at_speed():
    x, vertices, edges, triangles = _mesh_one_triangle()
    free = np.zeros(x.shape[0], bool)
    free[3] = True
    dx = np.zeros_like(x)
    dx[3, 2] = -0.05   # 5 cm in one step: 1000x the gap, straight through the face
    pt, ee = contact.candidate_pairs(x, dx, (vertices, edges, triangles), free, D_HAT)
    assert pt.shape[0] == 1
    alpha = contact.ccd_step(x, dx, pt, ee, vertices, edges, triangles,
                             contact.CCD_MIN_FRACTION, contact.CCD_MAX_ITERATIONS)
    crossing = 5e-5 / 0.05
    assert 0.0 < alpha < crossing
    moved = x + alpha * dx
    assert moved[3, 2] > 0.0
    # Sampled densely, the path up to alpha never reaches the face.
    for t in np.linspace(0.0, alpha, 200):
        assert contact.pair_distance(x + t * dx, 0, 0, 0, vertices, edges, triangles) > 0.0


def test_ccd_stops_an_edge_sweeping_through_an_edge():
    x, vertices, edges, triangles = _mesh_one_triangle()
    x[4] = [3e-4, -2e-4, 4e-5]
    x[5] = [3e-4, 2e-4, 4e-5]
    free = np.zeros(x.shape[0], bool)
    free[[4, 5]] = True
    dx = np.zeros_like(x)
    dx[[4, 5], 2] = -1e-3
    pt, ee = contact.candidate_pairs(x, dx, (vertices[:0], edges, triangles[:0]), free,
                                     D_HAT)
    alpha = contact.ccd_step(x, dx, pt, ee, vertices, edges, triangles,
                             contact.CCD_MIN_FRACTION, contact.CCD_MAX_ITERATIONS)
    assert 0.0 < alpha < 4e-5 / 1e-3
    assert (x + alpha * dx)[4, 2] > 0.0


def test_a_full_step_is_doubled_while_the_energy_falls_but_never_through_a_face():
    """:func:`newton._expanded_step`: a small free triangle 0.3 mm above a fixed one,
    pulled down by gravity, after a full step of 0.1 mm. Doubling lowers E until CCD
    stops it short of the face; without CCD the same doubling (E keeps falling once past
    the face, where the barrier is 0) would end 1.3 mm below it."""
    x = np.array([[-1e-3, -1e-3, 0.0], [2e-3, -1e-3, 0.0], [-1e-3, 2e-3, 0.0],
                  [2e-4, 2e-4, 3e-4], [4e-4, 2e-4, 3e-4], [2e-4, 4e-4, 3e-4]])
    triangles = np.array([[0, 1, 2], [3, 4, 5]], np.int32)
    free = np.array([False, False, False, True, True, True])
    none = np.zeros(0, np.int64)
    problem = newton.build_problem(free_mask=free, spring_i=none, spring_j=none,
                                   triangles=triangles, cells=np.zeros((0, 8), np.int64),
                                   cell_tets=CELL_TETS, reference_positions=x)
    gravity = np.zeros_like(x)
    gravity[3:, 2] = -1e-3   # [N]
    energy = newton._Energy(problem, none, none, np.zeros(0), np.zeros(0), gravity,
                            d_hat=D_HAT, kappa=100.0, volume_activation=0.0,
                            volume_stiffness=0.0, floor_z=-1.0, project=False)
    lists = contact.CandidateLists(problem.mesh, free, D_HAT)
    dx = np.zeros_like(x)
    dx[3:, 2] = -1e-4
    full = x + dx
    pt, ee = lists.near(full)
    e_full = energy.value(full, pt, ee)
    slope = float(np.sum(-gravity * dx))
    alpha, moved, e_moved, pt, ee = newton._expanded_step(energy, lists, x, dx, 1e-4,
                                                          2e-3, e_full, slope)
    assert alpha == 2.0 and e_moved < e_full
    np.testing.assert_array_equal(moved, x + 2.0 * dx)
    assert moved[3:, 2].min() > 0.0
    assert energy.value(moved, *lists.near(moved)) == pytest.approx(e_moved, rel=1e-12)
    # The same search with no contact to respect runs the triangle through the face.
    alpha, moved, _, _, _ = newton._expanded_step(energy, None, x, dx, 1e-4, 2e-3, e_full,
                                                  slope)
    assert alpha == 16.0 and moved[3:, 2].max() < -1e-3


def test_the_flowers_first_long_step_doubles_steps_and_its_energy_still_falls_every_time():
    """The flower's first long step (the petal first rolls onto itself) takes some
    doubled steps, each after a refused factorization, and E falls at every iteration;
    the rest state it reaches is settled, uncrossed and has no inverted cell."""
    sim = Simulation(SimConfig(scene='flower'))
    sim.plant_time_h += sim.config.long_step_h
    sim.update_rest_lengths()
    report = sim.solve_rest_newton(record_energy=True)
    e = np.array(sim.last_energies_j)
    assert report.settled and report.expansions > 0
    assert e.shape[0] == report.short_steps + 1
    assert np.all(np.diff(e) <= newton.ENERGY_ROUNDOFF * np.abs(e[:-1])), np.diff(e).max()
    assert sim.self_intersections() == 0 and sim.inverted_cells() == 0


@pytest.fixture(scope='module')
def pillar_fades():
    """One pillar faded for 5 h at gamma_i 0.3 / 0.5 / 0.7 with the defaults (newton),
    audited at every long step."""
    out = {}
    for gamma in (0.3, 0.5, 0.7):
        sim = Simulation(SimConfig(scene='pillar', gamma_inner=gamma, solver='newton'))
        steps = []
        for _ in range(10):
            report = sim.long_step()
            steps.append(dict(report=report, curl=float(sim.pillar_curls_deg()[0]),
                              crossings=sim.self_intersections(),
                              inverted=sim.inverted_cells(), residual=report.residual_n))
        out[gamma] = (sim, steps)
    return out


def test_pillar_fade_converges_every_long_step_without_crossing_or_inverting(pillar_fades):
    for gamma, (sim, steps) in pillar_fades.items():
        for k, step in enumerate(steps):
            assert step['report'].settled, (gamma, k, step['residual'])
            assert step['residual'] <= sim.config.residual_tolerance_n
            assert step['crossings'] == 0, (gamma, k)
            assert step['inverted'] == 0, (gamma, k)


def test_larger_gamma_inner_curls_more_at_every_long_step(pillar_fades):
    curls = {g: [s['curl'] for s in steps] for g, (_, steps) in pillar_fades.items()}
    for k in range(10):
        assert curls[0.3][k] < curls[0.5][k] < curls[0.7][k], k
    assert curls[0.3][-1] > 90.0


def test_energy_decreases_monotonically_in_every_solve():
    sim = Simulation(SimConfig(scene='pillar', gamma_inner=0.7, solver='newton'))
    for _ in range(4):
        sim.plant_time_h += sim.config.long_step_h
        sim.update_rest_lengths()
        report = sim.solve_rest_newton(record_energy=True)
        e = np.array(sim.last_energies_j)
        assert report.settled and e.shape[0] == report.short_steps + 1
        assert np.all(np.diff(e) <= 1e-15), np.diff(e).max()


def test_a_solve_asked_for_less_than_round_off_stops_stalled_not_at_the_cap():
    # Below the round-off floor no step can lower E: the solve says so after STALL_STEPS
    # flat steps, where it used to run the 5,000-iteration cap out (the reference's 3.5 h
    # long step: 158 s).
    sim = Simulation(SimConfig(scene='pillar', solver='newton', variation=0.0))
    sim.long_step()
    report = sim.solve_rest_newton(residual_tolerance_n=1e-30, max_iterations=5000,
                                   record_energy=True)
    assert report.stalled and not report.settled and not report.hit_cap
    assert report.short_steps < 100
    e = np.array(sim.last_energies_j)
    assert np.all(e[-newton.STALL_STEPS:] == e[-1])   # the flat steps that ended it
    assert report.residual_n < 1e-9                   # at the floor, not stuck short of it


@pytest.mark.slow
def test_the_accurate_preset_rests_at_every_long_step_where_e_cannot_resolve_the_step():
    """accurate.yaml (1e-8 N) reaches its tolerance at every long step of the flower's fade.
    Its last long step ends with a Newton step that changes E (0.02 J) by round-off only;
    the energy line search alone halved it until the shift hit its ceiling and the solve
    stalled at 2.2e-8 N. The net force accepts it (ENERGY_ROUNDOFF)."""
    cfg = config_from_params_file(os.path.join(REPO, 'params', 'accurate.yaml'))[0]
    assert cfg.residual_tolerance_n == 1e-8 and cfg.solver == 'newton'
    sim = Simulation(cfg)
    while sim.plant_time_h < cfg.fade_duration_h - 1e-9:
        report = sim.long_step()
        assert report.settled, report.hours


def test_tightening_the_tolerance_tenfold_moves_no_node_more_than_a_tenth_of_a_mm():
    # The pillar, three long steps in (the flower: at every long step of flower_fades).
    sim = Simulation(SimConfig(scene='pillar', solver='newton'))
    for _ in range(3):
        assert sim.long_step().settled
    before = sim.positions.copy()
    report = sim.solve_rest_newton(residual_tolerance_n=0.1 * sim.config.residual_tolerance_n)
    assert report.settled
    assert np.max(np.linalg.norm(sim.positions - before, axis=1)) < 1e-4


def _tightened_move_m(sim):
    """The largest node move [m] when the rest state a long step ended at is solved on to a
    tenth of the tolerance, on a copy of the State (the fade goes on from the original)."""
    state = sim.state
    trial = dataclasses.replace(state, positions=state.positions.copy(),
                                velocities=state.velocities.copy(), newton_carry=(None, 0.0))
    report = newton_solve(sim.model, trial,
                          residual_tolerance_n=0.1 * sim.config.residual_tolerance_n)
    assert report.settled
    return float(np.max(np.linalg.norm(trial.positions - state.positions, axis=1)))


@pytest.fixture(scope='module')
def flower_fades():
    """The whole flower faded for 5 h at gamma_i 0.3 / 0.7 / 0.95 with the defaults
    (gamma_o 0.05, newton to 1e-7 N), audited at every long step, each long step's rest
    state also solved on to 1e-8 N: about 1, 15 and 20 s of solving on this machine's AMD
    EPYC (141, 755 and 884 Newton iterations)."""
    out = {}
    for gamma in (0.3, 0.7, 0.95):
        sim = Simulation(SimConfig(scene='flower', gamma_inner=gamma))
        steps = []
        while sim.plant_time_h < sim.config.fade_duration_h - 1e-9:
            report = sim.long_step()
            steps.append(dict(hours=report.hours, report=report,
                              curl=sim.tip_metrics()['tip_curl_deg'],
                              crossings=sim.self_intersections(),
                              inverted=sim.inverted_cells(),
                              tightened_move_m=_tightened_move_m(sim)))
        out[gamma] = (sim, steps)
    return out


@pytest.mark.slow
def test_whole_flower_fades_rest_at_every_long_step_without_crossing_or_inverting(
        flower_fades):
    """Issue 8's promise on the whole flower, from gentle to the strongest contraction:
    every long step ends at the rest state (residual at most the tolerance) and the exact
    audit finds no edge through a face and no inverted cell at any of them; the curling
    tips touch the petal (contacts act) at 0.7 and 0.95."""
    for gamma, (sim, steps) in flower_fades.items():
        assert len(steps) == 10
        for step in steps:
            report = step['report']
            assert report.settled, (gamma, step['hours'], report.residual_n)
            assert report.residual_n <= sim.config.residual_tolerance_n
            assert step['crossings'] == 0, (gamma, step['hours'])
            assert step['inverted'] == 0, (gamma, step['hours'])
        if gamma >= 0.7:
            assert max(s['report'].contacts for s in steps) > 0, gamma


@pytest.mark.slow
def test_each_long_steps_rest_state_moves_less_than_a_tenth_of_a_mm_when_tightened_tenfold(
        flower_fades):
    """The stated residual is accurate enough at every long step of the three fades: solved
    on from where each long step ended, to 1e-8 N, no node moves 0.1 mm (measured: at most
    ~1e-8 m at 0.7). Over the whole fade a tighter tolerance can still end on another rest
    state of the multistable flower (msg_docs/limits.md): that is the path, not the solve."""
    for gamma, (_, steps) in flower_fades.items():
        for step in steps:
            assert step['tightened_move_m'] < 1e-4, (gamma, step['hours'],
                                                     step['tightened_move_m'])


@pytest.mark.slow
def test_larger_gamma_inner_curls_the_flower_more_at_every_long_step(flower_fades):
    """The paper's qualitative result (larger gamma_i curls more) on the whole flower, at
    every long step of the fade, not only at its end."""
    curls = {g: [s['curl'] for s in steps] for g, (_, steps) in flower_fades.items()}
    for k in range(10):
        assert curls[0.3][k] < curls[0.7][k] < curls[0.95][k], (k, curls)
    assert curls[0.3][-1] > 90.0


def test_a_flower_solve_is_bit_identical_whatever_blas_threads_the_caller_allows():
    """The solve's BLAS calls (LAPACK's banded Cholesky, the 12 x 12 projections) may
    round differently on 1 and 2 threads, and on the multistable flower round-off picks
    the path; the solver pins its own solves to one thread."""
    from threadpoolctl import threadpool_limits

    def twenty_iterations(threads):
        sim = Simulation(SimConfig(scene='flower'))
        with threadpool_limits(limits=threads, user_api='blas'):
            sim.long_step(max_short_steps=20)
        return sim.positions

    assert np.array_equal(twenty_iterations(1), twenty_iterations(2))


def test_broad_phase_misses_no_overlapping_box_pair_on_random_meshes():
    rng = np.random.default_rng(3)
    for _ in range(8):
        n = 60
        x = rng.random((n, 3)) * 0.01
        dx = rng.standard_normal((n, 3)) * 1e-3 * (rng.random((n, 1)) < 0.3)
        triangles = np.array([rng.choice(n, 3, replace=False) for _ in range(40)], np.int32)
        mesh = contact.surface_mesh(triangles)
        free = rng.random(n) < 0.7
        pt, ee = contact.candidate_pairs(x, dx, mesh, free, D_HAT)
        vertices, edges, tris = mesh

        def box(nodes):
            p = np.concatenate([x[nodes], x[nodes] + dx[nodes]])
            return p.min(0) - D_HAT / 2, p.max(0) + D_HAT / 2

        def overlap(a, b):
            (la, ha), (lb, hb) = box(a), box(b)
            return np.all(la <= hb) and np.all(lb <= ha)

        want_pt = {(a, b) for a in range(len(vertices)) for b in range(len(tris))
                   if vertices[a] not in tris[b] and (free[vertices[a]] or free[tris[b]].any())
                   and overlap(np.array([vertices[a]]), tris[b])}
        want_ee = {(a, b) for a in range(len(edges)) for b in range(a + 1, len(edges))
                   if not set(edges[a]) & set(edges[b])
                   and (free[edges[a]].any() or free[edges[b]].any())
                   and overlap(edges[a], edges[b])}
        assert set(map(tuple, pt)) == want_pt
        assert {tuple(sorted(p)) for p in ee} == want_ee and len(ee) == len(want_ee)


def _eigen_projection(block):
    """The reference: the symmetric block with its negative eigenvalues set to 0."""
    w, v = np.linalg.eigh(block)
    return (v * np.maximum(w, 0.0)) @ v.T


def test_a_cells_analytic_projection_is_its_blocks_own_eigen_projection():
    """Newton's second rung projects a squeezed tet's volume-barrier Hessian through the
    SVD of its edges (no 12 x 12 eigensolver): the result is the block's own PSD
    projection, for either orientation and any shape."""
    rng = np.random.default_rng(11)
    indefinite = 0
    for trial in range(60):
        p = rng.standard_normal((4, 3)) * 1e-3
        if trial % 2:
            p[[1, 2]] = p[[2, 1]]            # a negatively oriented tet (V0 < 0)
        volume0 = tet_volumes(p, np.array([[0, 1, 2, 3]], np.int32))[0]
        # Squeeze the apex towards the base's centroid: V = ratio V0, under the activation.
        ratio = rng.uniform(0.002, 0.099)
        base = p[:3].mean(axis=0)
        p[3] = base + ratio * (p[3] - base)
        block = np.empty((12, 12))
        corners = np.arange(4, dtype=np.int32)   # the solver's index type: one compiled kernel
        newton._volume_barrier_hessian(p, *corners, volume0, 0.1, 1e6 * abs(volume0), block)
        blocks = block[None].copy()
        projection.project_volume_blocks(p, np.array([[0, 1, 2, 3]]), blocks, 0, 1)
        indefinite += np.linalg.eigvalsh(block)[0] < -1e-9 * np.abs(block).max()
        np.testing.assert_allclose(blocks[0], _eigen_projection(block), rtol=0,
                                   atol=1e-9 * np.abs(block).max())
    assert indefinite == 60   # every case projects something


@pytest.mark.parametrize('kind', [0, 1])
def test_a_contact_pairs_projection_is_its_blocks_own_eigen_projection(kind):
    """The contact pair's block projected in its 9 relative coordinates (the distance
    does not change under a common translation) equals the 12 x 12 eigen-projection."""
    rng = np.random.default_rng(12 + kind)
    for _ in range(40):
        pts = rng.standard_normal((4, 3)) * 1e-3
        # Bring the pair within the activation distance: the first side moved along the
        # distance's gradient (its closest points stay the closest).
        g = np.empty(12)
        d = contact._local_gradient(pts, kind, g)
        side = 1 if kind == 0 else 2
        normal = g.reshape(4, 3)[:side].sum(axis=0)    # the first side's weights sum to 1
        pts[:side] += normal * (rng.uniform(0.2, 0.9) * D_HAT - d)
        block = np.empty((12, 12))
        contact.barrier_hessian(pts, kind, D_HAT, 100.0, block)
        assert contact._local_gradient(pts, kind, g) < D_HAT
        blocks = block[None].copy()
        projection.project_pair_blocks(blocks, 1)
        np.testing.assert_allclose(blocks[0], _eigen_projection(block), rtol=0,
                                   atol=1e-7 * np.abs(block).max())
        assert np.linalg.eigvalsh(blocks[0])[0] >= -1e-9 * np.abs(block).max()


def _small_triangle_mesh(rng, n, size_m, triangle_count):
    """Random nodes in a cube of ``size_m``, triangles of a node and its two nearest (as
    on a mesh: most pairs are far), 70 % of the nodes free: (x, mesh, free)."""
    x = rng.random((n, 3)) * size_m
    near = np.argsort(np.linalg.norm(x[:, None] - x[None], axis=2), axis=1)[:, 1:3]
    triangles = np.array([[i, *near[i]] for i in rng.choice(n, triangle_count,
                                                              replace=False)], np.int32)
    mesh = contact.surface_mesh(triangles)
    return x, mesh, rng.random(n) < 0.7


def test_the_contact_filter_keeps_every_pair_that_comes_within_d_hat_along_a_step():
    """The skinned candidate lists with their remembered distance bounds, over a
    sequence of steps: every pair (sharing no node, one side moving) whose distance falls
    below d_hat somewhere on x -> x + dx (sampled) is among the pairs kept for the
    barrier and the CCD line search."""
    rng = np.random.default_rng(7)
    d_hat = 4e-4
    checked = 0
    for _ in range(6):
        n = 60
        x, mesh, free = _small_triangle_mesh(rng, n, 4e-3, 40)
        vertices, edges, tris = mesh
        lists = contact.CandidateLists(mesh, free, d_hat, skin=1.5e-3)
        pairs = ([(0, a, b) for a in range(len(vertices)) for b in range(len(tris))
                  if vertices[a] not in tris[b] and (free[vertices[a]] or free[tris[b]].any())]
                 + [(1, a, b) for a in range(len(edges)) for b in range(a + 1, len(edges))
                    if not set(edges[a]) & set(edges[b])
                    and (free[edges[a]].any() or free[edges[b]].any())])
        # Each pair's four nodes, the first side's first (PT 1 | 3, EE 2 | 2).
        quads = np.array([[vertices[a], *tris[b]] if kind == 0 else [*edges[a], *edges[b]]
                          for kind, a, b in pairs])
        first = np.array([kind + 1 for kind, _, _ in pairs])[:, None, None]
        # A drift plus jitter, so that pairs close in over several steps while their
        # remembered bounds are in use.
        drift = rng.standard_normal((n, 3)) * 1e-4 * free[:, None]
        for _step in range(10):
            dx = drift + rng.standard_normal((n, 3)) * 5e-5 * free[:, None]
            pt, ee = lists.reachable(x, dx)
            kept = ({(0, a, b) for a, b in pt}
                    | {(1, min(a, b), max(a, b)) for a, b in ee})
            # Only pairs whose sides' boxes swept along the step come within d_hat can
            # touch; those are sampled along it.
            ends = np.concatenate([x[quads], (x + dx)[quads]], axis=1)    # [pairs, 8, 3]
            on_a = (np.arange(8) % 4)[None, :, None] < first
            lo_a = np.where(on_a, ends, np.inf).min(1)
            hi_a = np.where(on_a, ends, -np.inf).max(1)
            lo_b = np.where(on_a, np.inf, ends).min(1)
            hi_b = np.where(on_a, -np.inf, ends).max(1)
            gap = np.maximum(0.0, np.maximum(lo_a - hi_b, lo_b - hi_a))
            samples = [x + s * dx for s in np.linspace(0.0, 1.0, 11)]
            for q in np.flatnonzero(np.linalg.norm(gap, axis=1) < d_hat):
                kind, a, b = pairs[q]
                closest = min(contact.pair_distance(y, kind, a, b, vertices, edges, tris)
                              for y in samples)
                if closest < d_hat:
                    checked += 1
                    assert (kind, a, b) in kept
            x = x + rng.uniform(0.5, 1.0) * dx
        assert lists.updates > 0   # node-by-node updates were exercised, not only builds
    assert checked > 100   # the meshes are dense enough to test something


def test_lists_kept_node_by_node_hold_every_pair_a_whole_build_finds_in_canonical_order():
    """Along a drifting sequence of steps the candidate lists, updated only for the
    nodes that left their reach, hold every pair a whole broad phase of the same step
    finds (boxes grown by d_hat / 2), each once, in ascending key order; and the pairs
    they keep for the barrier and the CCD are exactly those kept from a fresh list of
    another skin (no bound history): what the solver sees does not depend on the list."""
    rng = np.random.default_rng(11)
    d_hat = 2e-4
    updates = 0
    for _ in range(4):
        n = 80
        x, mesh, free = _small_triangle_mesh(rng, n, 5e-3, 60)
        lists = contact.CandidateLists(mesh, free, d_hat, skin=1e-3)
        # A few nodes drift far each step (most broad phases follow a few tip nodes).
        fast = rng.random(n) < 0.15
        for _step in range(12):
            dx = (rng.standard_normal((n, 3)) * np.where(fast, 3e-4, 3e-5)[:, None]
                  * free[:, None])
            pt, ee = lists.along(x, dx)
            whole_pt, whole_ee = contact.candidate_pairs(x, dx, mesh, free, d_hat)
            for kept, whole, count in ((pt, whole_pt, len(mesh[2])), (ee, whole_ee,
                                                                    len(mesh[1]))):
                assert np.all(np.diff(contact.pair_keys(kept, count)) > 0)
                assert set(map(tuple, whole)) <= set(map(tuple, kept))
            fresh = contact.candidate_pairs(x, dx, mesh, free, 2e-3)
            for mine, theirs in zip(lists.reachable(x, dx),
                                    contact.reachable_pairs(x, dx, *fresh, mesh, d_hat)):
                assert np.array_equal(mine, theirs)
            x = x + dx
        updates += lists.updates
    assert updates > 10


def test_the_flowers_path_does_not_depend_on_the_broad_phase_or_on_skipped_factorizations(
        monkeypatch):
    """The first long step of the flower (contacts and refused factorizations) rests
    bit for bit where it rests with whole rebuilds of 2 mm skin lists at every broad
    phase and every shift tried: the lists' canonical order makes the barrier's sums
    independent of the broad phase, and the shifts skipped are ones that fail."""
    def first_long_step():
        sim = Simulation(SimConfig(scene='flower'))
        report = sim.long_step()
        return sim.positions.copy(), report

    x_default, default = first_long_step()
    monkeypatch.setattr(contact, 'CANDIDATE_SKIN_M', 2e-3)
    monkeypatch.setattr(contact, 'PARTIAL_UPDATE_MAX_FRACTION', 0.0)
    monkeypatch.setattr(newton, 'INDEFINITE_MARGIN', 0.0)
    x_plain, plain = first_long_step()
    assert np.array_equal(x_default, x_plain)
    assert default.short_steps == plain.short_steps


def test_block_cholesky_matches_a_dense_solve_and_refuses_an_indefinite_matrix():
    """The flower's linear solve (3 x 3 node blocks, L D L^T in a fill-reducing order):
    block triplets with duplicates, in scrambled order, sum to the matrix; its solution
    is the dense one; a matrix with one negative eigenvalue is refused at any shift below
    it and accepted above."""
    rng = np.random.default_rng(3)
    nodes = 40
    n = 3 * nodes
    # A sparse node graph (a ring with chords), SPD blocks on it, one negative mode.
    pairs = [(i, (i + 1) % nodes) for i in range(nodes)] + [(i, (i + 7) % nodes)
                                                            for i in range(0, nodes, 3)]
    dense = np.zeros((n, n))
    for i, j in pairs:
        g = rng.normal(size=(3, 3))
        block = g @ g.T
        for a, b, sign in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
            dense[3 * a:3 * a + 3, 3 * b:3 * b + 3] += sign * block
    w, v = np.linalg.eigh(dense)
    w = np.maximum(w, 0.0) + 1.0
    w[0] = -2.0
    dense = (v * w) @ v.T
    dense = 0.5 * (dense + dense.T)
    rank = newton.block_cholesky.fill_reducing_rank(nodes, *np.array(pairs).T)
    assert sorted(rank) == list(range(nodes))
    rows, cols, vals = [], [], []
    for p in range(nodes):
        for q in range(nodes):
            block = dense[3 * p:3 * p + 3, 3 * q:3 * q + 3]
            if rank[p] <= rank[q]:
                for part in (0.25, 0.75):   # each block split into two duplicates
                    rows.append(rank[p])
                    cols.append(rank[q])
                    vals.append(part * block)
    order = rng.permutation(len(rows))
    matrix = newton.block_cholesky.BlockMatrix(
        nodes, np.array(rows)[order], np.array(cols)[order], np.array(vals)[order])
    rhs = rng.normal(size=(nodes, 3))
    permuted = np.empty_like(rhs)
    permuted[rank] = rhs
    assert matrix.solve_shifted(1.9, permuted) is None
    solution = matrix.solve_shifted(2.1, permuted)
    assert solution is not None
    np.testing.assert_allclose(solution[rank].ravel(),
                               np.linalg.solve(dense + 2.1 * np.eye(n), rhs.ravel()),
                               rtol=1e-9, atol=1e-12)


def test_a_refused_factorization_bounds_the_shift_still_too_small():
    """A factorization refused at a shift s reports t (block_cholesky.indefinite_shift)
    with the matrix indefinite at every shift below s + t: t never exceeds the exact
    -lambda_min - s, and it is not vacuous (over half of the exact value on these
    matrices with one to three negative modes)."""
    rng = np.random.default_rng(5)
    nodes = 30
    n = 3 * nodes
    pairs = [(i, (i + 1) % nodes) for i in range(nodes)] + [(i, (i + 5) % nodes)
                                                            for i in range(0, nodes, 4)]
    rank = newton.block_cholesky.fill_reducing_rank(nodes, *np.array(pairs).T)
    ratios = []
    for trial in range(20):
        dense = np.zeros((n, n))
        for i, j in pairs:
            g = rng.normal(size=(3, 3))
            block = g @ g.T + (0.2 * np.eye(3) if trial % 2 else 0.0)
            for a, b, sign in ((i, i, 1.5), (j, j, 1.5), (i, j, -1), (j, i, -1)):
                dense[3 * a:3 * a + 3, 3 * b:3 * b + 3] += sign * block
        # Soften one to three nodes' blocks until their modes go negative.
        for node in rng.choice(nodes, 1 + trial % 3, replace=False):
            dense[3 * node:3 * node + 3, 3 * node:3 * node + 3] -= rng.uniform(2, 8) * np.eye(3)
        least = np.linalg.eigvalsh(dense)[0]
        if not least < 0:
            continue
        rows, cols, vals = [], [], []
        for p in range(nodes):
            for q in range(nodes):
                block = dense[3 * p:3 * p + 3, 3 * q:3 * q + 3]
                if rank[p] <= rank[q] and np.any(block):
                    rows.append(rank[p])
                    cols.append(rank[q])
                    vals.append(block)
        matrix = newton.block_cholesky.BlockMatrix(nodes, np.array(rows), np.array(cols),
                                                   np.array(vals))
        for shift in (0.0, 0.5 * -least):
            assert matrix.solve_shifted(shift, np.ones((nodes, 3))) is None
            exact = -least - shift
            assert 0.0 < matrix.indefinite_by <= exact * (1 + 1e-9)
            ratios.append(matrix.indefinite_by / exact)
        assert matrix.solve_shifted(-least * 1.01, np.ones((nodes, 3))) is not None
    assert len(ratios) >= 20 and np.median(ratios) > 0.5, ratios
    # A non-finite entry is refused (at a shift that makes the matrix definite without
    # it) and proves no shift too small.
    vals[0] = np.full((3, 3), np.nan)
    matrix = newton.block_cholesky.BlockMatrix(nodes, np.array(rows), np.array(cols),
                                               np.array(vals))
    assert matrix.solve_shifted(-least * 1.01, np.ones((nodes, 3))) is None
    assert matrix.indefinite_by == 0.0


def test_the_fill_reducing_order_is_the_minimum_degree_order_of_a_complete_lu():
    """fill_reducing_rank takes SuperLU's column order from an incomplete LU that drops
    every off-diagonal entry (cheaper): it must be the order the complete LU chooses, on
    the flower's free-node spring graph with contacts joining far nodes as the curled
    petal does, and it must cut L's fill against the band order (the springs' reverse
    Cuthill-McKee, in which the problem numbers its nodes)."""
    import scipy.sparse
    import scipy.sparse.linalg
    from asagao_ros.core.linalg import block_cholesky
    sim = Simulation(SimConfig(scene='flower'))
    problem = sim.state.moves.rest_problem
    n = problem.dof_count // 3
    rng = np.random.default_rng(11)
    contacts = rng.integers(0, n, size=(60, 2))
    contacts = contacts[contacts[:, 0] != contacts[:, 1]]
    pairs = np.concatenate([problem.spring_pairs, contacts])
    rank = block_cholesky.fill_reducing_rank(n, pairs[:, 0], pairs[:, 1])
    indptr, indices, data = block_cholesky._dominant_csc(n, pairs[:, 0], pairs[:, 1])
    dominant = scipy.sparse.csc_matrix((data, indices, indptr), shape=(n, n))
    complete = scipy.sparse.linalg.splu(dominant, permc_spec='MMD_AT_PLUS_A',
                                        diag_pivot_thresh=0.0,
                                        options=dict(SymmetricMode=True))
    np.testing.assert_array_equal(rank, complete.perm_c)

    def fill(position):
        a, b = position[pairs[:, 0]], position[pairs[:, 1]]
        colptr, rows, _ = block_cholesky.upper_pattern(n, np.minimum(a, b), np.maximum(a, b))
        return int(block_cholesky.symbolic(n, colptr, rows)[1][-1])

    band_order = np.arange(n)
    assert fill(rank) < 0.7 * fill(band_order)   # measured 17,705 against 30,908 blocks


def test_a_long_step_in_one_iteration_slices_rests_where_one_call_rests():
    """As the live node plays it (Player: a few iterations a frame): the slices carry the
    shift and the candidate lists, and end at the one-call rest state."""
    cfg = SimConfig(scene='pillar', solver='newton', residual_tolerance_n=1e-8)
    whole, sliced = Simulation(cfg), Simulation(cfg)
    for _ in range(3):
        report = whole.long_step()
        assert report.settled
        step = sliced.long_step(max_short_steps=1)
        slices = 1
        while not step.settled:
            step = sliced.long_step(0.0, max_short_steps=1)
            slices += 1
            assert slices < 500, 'the sliced solve does not converge'
        assert sliced.plant_time_h == whole.plant_time_h
        assert np.max(np.abs(sliced.positions - whole.positions)) < 1e-6
    assert audit.self_intersections(sliced.positions, sliced.topology.triangles)[0] == 0
