"""Cost of one short step on the whole flower: the Numba core against plain NumPy, and
where the core's time goes (forces, integration, collision), side by side in one run.

    python bench/step_cost.py [--repeats 15] [--json]

The state is the flower 1 h into its fade (contacts in the candidate lists). Every figure
is a median over ``--repeats`` interleaved rounds of ``--steps`` steps each.
"""
import argparse
import json
import time

import numpy as np

import _common  # noqa: E402,F401  (the benches' set-up: the repository on sys.path)

from asagao_ros.core import SimConfig, Simulation  # noqa: E402
from asagao_ros.core.dynamics.collision import (any_crossing, build_candidate_pairs,
                                                contact_forces, near_pairs,
                                                pair_distance_bounds)
from asagao_ros.core.dynamics.integrator import integrate
from asagao_ros.core.scene.springs import spring_forces  # noqa: E402
from asagao_ros.core.dynamics.relaxation import NEAR_SKIN_M  # noqa: E402


def numpy_step(x, v, si, sj, k, rest, gravity, free, coeffs):
    """The same forces and exponential update in plain NumPy (no collision)."""
    decay, drift, gain, vgain = coeffs
    d = x[si] - x[sj]
    length = np.linalg.norm(d, axis=1)
    f = (-k * (length - rest) / length)[:, None] * d
    force = gravity.copy()
    np.add.at(force, si, f)
    np.add.at(force, sj, -f)
    dx = v[free] * drift[free, None] + force[free] * gain[free, None]
    v[free] = v[free] * decay[free, None] + force[free] * vgain[free, None]
    x[free] += dx


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=15)
    parser.add_argument('--steps', type=int, default=200)
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args(argv)
    # The paper's dynamics: the short step is theirs (the default solver, newton, takes
    # no short steps and rests its contacts at other gaps).
    sim = Simulation(SimConfig(scene='flower', solver='dynamics'))
    sim.long_step()
    sim.long_step()
    cfg = sim.config
    a = sim.state.moves.active
    si, sj = sim.spring_i[a].copy(), sim.spring_j[a].copy()
    k, rest = sim.spring_k[a].copy(), sim.spring_rest[a].copy()
    coeffs = sim.model.coeffs
    x0, v0 = sim.positions.copy(), sim.velocities.copy()
    tris = sim.collision_triangles
    pn, pt = build_candidate_pairs(x0, sim.free_nodes, tris, sim.nbr_ptr, sim.nbr_idx,
                                   cfg.contact_margin_m, cfg.axis_window)
    # What relax tests each step: the near pairs, as right after a list build (every free
    # node's reach the skin).
    reach = np.zeros(sim.topology.node_count)
    reach[sim.free_nodes] = NEAR_SKIN_M
    near_n, near_t = near_pairs(pn, pt, pair_distance_bounds(x0, pn, pt, tris), reach, tris,
                                cfg.contact_thickness_m)
    force = np.empty_like(x0)

    def numba_forces():
        spring_forces(x, si, sj, k, rest, sim.gravity_force, force)

    def numba_integrate():
        integrate(x, v, force, sim.free_nodes, *coeffs)

    def numba_contacts():
        contact_forces(x, force, near_n, near_t, tris, cfg.contact_thickness_m,
                       cfg.contact_stiffness)
        any_crossing(x0, x, near_n, near_t, tris)

    def numba_build():
        build_pn, build_pt = build_candidate_pairs(
            x, sim.free_nodes, tris, sim.nbr_ptr, sim.nbr_idx, cfg.contact_margin_m,
            cfg.axis_window)
        pair_distance_bounds(x, build_pn, build_pt, tris)

    def numpy_full():
        numpy_step(x, v, si, sj, k, rest, sim.gravity_force, sim.free_nodes, coeffs)

    parts = {'forces': numba_forces, 'integration': numba_integrate,
             'collision_per_step': numba_contacts, 'numpy_forces_and_integration': numpy_full}
    samples = {name: [] for name in parts}
    samples['candidate_build'] = []
    for f in list(parts.values()) + [numba_build]:  # warm up (compile or load)
        x, v = x0.copy(), v0.copy()
        f()
    for _ in range(args.repeats):
        for name, f in parts.items():
            x, v = x0.copy(), v0.copy()
            start = time.perf_counter()
            for _ in range(args.steps):
                f()
            samples[name].append((time.perf_counter() - start) / args.steps)
        x = x0.copy()
        start = time.perf_counter()
        numba_build()
        samples['candidate_build'].append(time.perf_counter() - start)
    med = {name: float(np.median(s)) * 1e6 for name, s in samples.items()}
    core = med['forces'] + med['integration']
    result = {'repeats': args.repeats, 'steps': args.steps, 'pairs': int(pn.shape[0]),
              'near_pairs': int(near_n.shape[0]),
              'median_us': med, 'numpy_over_numba_forces_and_integration':
              med['numpy_forces_and_integration'] / core}
    if args.json:
        print(json.dumps(result, indent=1))
        return
    print(f'flower at 1 h, {pn.shape[0]} candidate pairs, {near_n.shape[0]} near ones; '
          f'medians of {args.repeats} rounds:')
    for name, us in med.items():
        print(f'  {name:32s} {us:9.1f} us')
    print(f'  NumPy / Numba (forces + integration): {result["numpy_over_numba_forces_and_integration"]:.1f}x')


if __name__ == '__main__':
    main()
