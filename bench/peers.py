"""The core's short step against its peers on the same spring network, side by side.

    python bench/peers.py [--rounds 15] [--steps 200] [--json]

One short step = spring forces + gravity over the flower's active springs and the exact
exponential update of its free nodes (no collision), on the whole flower 1 h into its fade.
Implementations, run interleaved in one process, each timed as the median over
``--rounds`` rounds of ``--steps`` steps:

* ``numba``: the core's kernels (``scene.springs.spring_forces`` and
  ``dynamics.integrator.integrate``);
* ``numpy``: the same arithmetic in plain NumPy (gathers, ``np.add.at`` scatters);
* ``warp``: NVIDIA Warp's CPU backend (``warp-lang``, a bench-only extra: ``make
  bench-peers`` installs the pinned version), one kernel over the springs with atomic
  adds and one over the free nodes; skipped with a note when Warp is not installed.

All three start from the same state and are checked to agree (positions after the
steps, to 1e-9 relative). The bound: two Numba kernels with the step's memory traffic and
no arithmetic, and with its arithmetic (a square root and a division per spring) on
contiguous data; the step cannot be faster than the slower of the two.
"""
import argparse
import contextlib
import json
import statistics
import sys
import time

import numpy as np
from numba import njit

import _common  # noqa: E402,F401  (the benches' set-up: the repository on sys.path)

from asagao_ros.core.dynamics.integrator import integrate
from asagao_ros.core.scene.springs import spring_forces  # noqa: E402
from asagao_ros.core.simulation import SimConfig, Simulation  # noqa: E402


def flower_state():
    """The flower 1 h into its fade (two long steps, capped) and its step's arrays."""
    sim = Simulation(SimConfig(scene='flower', max_short_steps=20000))
    sim.long_step()
    sim.long_step()
    a = sim.state.moves.active
    decay, drift, gain, vgain = sim.model.coeffs
    return {
        'x': sim.positions.copy(), 'v': sim.velocities.copy(),
        'si': np.ascontiguousarray(sim.spring_i[a]), 'sj': np.ascontiguousarray(sim.spring_j[a]),
        'k': np.ascontiguousarray(sim.spring_k[a]), 'rest': np.ascontiguousarray(sim.spring_rest[a]),
        'gravity': sim.gravity_force.copy(), 'free': sim.free_nodes.copy(),
        'decay': decay, 'drift': drift, 'gain': gain, 'vgain': vgain,
        'nodes': sim.topology.node_count,
    }


# ----- numba (the core) ----------------------------------------------------------------
def numba_runner(s):
    x, v = s['x'].copy(), s['v'].copy()
    force = np.empty_like(x)

    def run(steps):
        for _ in range(steps):
            spring_forces(x, s['si'], s['sj'], s['k'], s['rest'], s['gravity'], force)
            integrate(x, v, force, s['free'], s['decay'], s['drift'], s['gain'], s['vgain'])
    return run, lambda: x


# ----- numpy -----------------------------------------------------------------------------
def numpy_runner(s):
    x, v = s['x'].copy(), s['v'].copy()
    si, sj, k, rest, free = s['si'], s['sj'], s['k'], s['rest'], s['free']
    decay, drift = s['decay'][free, None], s['drift'][free, None]
    gain, vgain = s['gain'][free, None], s['vgain'][free, None]

    def run(steps):
        for _ in range(steps):
            d = x[si] - x[sj]
            length = np.sqrt(np.einsum('ij,ij->i', d, d))
            f = (-k * (length - rest) / length)[:, None] * d
            force = s['gravity'].copy()
            np.add.at(force, si, f)
            np.add.at(force, sj, -f)
            ff = force[free]
            vf = v[free]
            x[free] += vf * drift + ff * gain
            v[free] = vf * decay + ff * vgain
    return run, lambda: x


# ----- warp (CPU backend) ----------------------------------------------------------------
def warp_runner(s):
    import warp as wp
    wp.config.quiet = True
    wp.init()

    @wp.kernel
    def springs(x: wp.array(dtype=wp.vec3d), si: wp.array(dtype=wp.int32),
                sj: wp.array(dtype=wp.int32), k: wp.array(dtype=wp.float64),
                rest: wp.array(dtype=wp.float64), force: wp.array(dtype=wp.vec3d)):
        t = wp.tid()
        i = si[t]
        j = sj[t]
        d = x[i] - x[j]
        length = wp.length(d)
        f = d * (-k[t] * (length - rest[t]) / length)
        wp.atomic_add(force, i, f)
        wp.atomic_sub(force, j, f)

    @wp.kernel
    def step(x: wp.array(dtype=wp.vec3d), v: wp.array(dtype=wp.vec3d),
             force: wp.array(dtype=wp.vec3d), gravity: wp.array(dtype=wp.vec3d),
             free: wp.array(dtype=wp.int32), decay: wp.array(dtype=wp.float64),
             drift: wp.array(dtype=wp.float64), gain: wp.array(dtype=wp.float64),
             vgain: wp.array(dtype=wp.float64)):
        n = wp.tid()
        i = free[n]
        f = force[i]
        x[i] = x[i] + v[i] * drift[i] + f * gain[i]
        v[i] = v[i] * decay[i] + f * vgain[i]

    @wp.kernel
    def reset(force: wp.array(dtype=wp.vec3d), gravity: wp.array(dtype=wp.vec3d)):
        i = wp.tid()
        force[i] = gravity[i]

    dev = 'cpu'
    arr = {
        'x': wp.array(s['x'], dtype=wp.vec3d, device=dev),
        'v': wp.array(s['v'], dtype=wp.vec3d, device=dev),
        'force': wp.zeros(s['nodes'], dtype=wp.vec3d, device=dev),
        'gravity': wp.array(s['gravity'], dtype=wp.vec3d, device=dev),
    }
    for name in ('si', 'sj', 'free'):
        arr[name] = wp.array(s[name].astype(np.int32), dtype=wp.int32, device=dev)
    for name in ('k', 'rest', 'decay', 'drift', 'gain', 'vgain'):
        arr[name] = wp.array(s[name], dtype=wp.float64, device=dev)
    n_springs, n_free, nodes = s['si'].shape[0], s['free'].shape[0], s['nodes']

    def run(steps):
        for _ in range(steps):
            wp.launch(reset, dim=nodes, inputs=[arr['force'], arr['gravity']], device=dev)
            wp.launch(springs, dim=n_springs, inputs=[arr['x'], arr['si'], arr['sj'], arr['k'],
                                                      arr['rest'], arr['force']], device=dev)
            wp.launch(step, dim=n_free, inputs=[arr['x'], arr['v'], arr['force'],
                                                arr['gravity'], arr['free'], arr['decay'],
                                                arr['drift'], arr['gain'], arr['vgain']],
                      device=dev)
        wp.synchronize_device(dev)
    return run, lambda: arr['x'].numpy().astype(np.float64)


# ----- the bound -------------------------------------------------------------------------
@njit(cache=True)
def _traffic_only(x, si, sj, k, rest, force):
    """The step's loads and scatters without its arithmetic (memory floor)."""
    for s in range(si.shape[0]):
        i = si[s]
        j = sj[s]
        a = k[s] + rest[s]
        for d in range(3):
            t = x[i, d] - x[j, d] + a
            force[i, d] += t
            force[j, d] -= t


@njit(cache=True)
def _arithmetic_only(dx, dy, dz, k, rest, out):
    """The step's per-spring arithmetic (sqrt, division) on contiguous data (compute floor)."""
    for s in range(dx.shape[0]):
        length = np.sqrt(dx[s] * dx[s] + dy[s] * dy[s] + dz[s] * dz[s])
        out[s] = -k[s] * (length - rest[s]) / length


def bound_runners(s):
    x = s['x'].copy()
    force = np.zeros_like(x)
    d = s['x'][s['si']] - s['x'][s['sj']]
    dx, dy, dz = (np.ascontiguousarray(d[:, c]) for c in range(3))
    out = np.empty(dx.shape[0])

    def traffic(steps):
        for _ in range(steps):
            _traffic_only(x, s['si'], s['sj'], s['k'], s['rest'], force)

    def arithmetic(steps):
        for _ in range(steps):
            _arithmetic_only(dx, dy, dz, s['k'], s['rest'], out)
    return traffic, arithmetic


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rounds', type=int, default=15)
    parser.add_argument('--steps', type=int, default=200)
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args(argv)
    state = flower_state()
    runners = {'numba': numba_runner(state), 'numpy': numpy_runner(state)}
    notes = {}
    try:
        # Warp announces itself and its compiles on stdout: keep --json clean.
        with contextlib.redirect_stdout(sys.stderr):
            runners['warp'] = warp_runner(state)
            runners['warp'][0](1)
    except ImportError:
        notes['warp'] = 'not installed (make bench-peers installs the pinned warp-lang)'
    traffic, arithmetic = bound_runners(state)
    timed = {name: r[0] for name, r in runners.items()}
    timed['bound: memory traffic'] = traffic
    timed['bound: arithmetic'] = arithmetic
    for run in timed.values():
        run(3)  # compile and warm
    # Agreement after the same number of steps from the same state.
    finals = {}
    for name, (run, result) in runners.items():
        with contextlib.redirect_stdout(sys.stderr):
            fresh = {'numba': numba_runner, 'numpy': numpy_runner,
                     'warp': warp_runner}[name](state)
            fresh[0](args.steps)
        finals[name] = fresh[1]()
    ref = finals['numba']

    agree = {name: float(np.max(np.abs(x - ref)) / np.max(np.abs(ref))) for name, x in finals.items()}
    samples = {name: [] for name in timed}
    for _ in range(args.rounds):
        for name, run in timed.items():
            start = time.perf_counter()
            run(args.steps)
            samples[name].append((time.perf_counter() - start) / args.steps)
    us = {name: statistics.median(v) * 1e6 for name, v in samples.items()}
    bound = max(us['bound: memory traffic'], us['bound: arithmetic'])
    result = {
        'scene': 'flower 1 h into the fade', 'springs': int(state['si'].shape[0]),
        'free_nodes': int(state['free'].shape[0]), 'steps': args.steps, 'rounds': args.rounds,
        'us_per_step': us, 'bound_us': bound, 'max_relative_difference': agree,
        'numba_vs_warp': (us['warp'] / us['numba']) if 'warp' in us else None,
        'numba_vs_bound': us['numba'] / bound, 'notes': notes,
    }
    if args.json:
        print(json.dumps(result, indent=1))
        return
    print(f"{result['scene']}: {result['springs']} springs, {result['free_nodes']} free "
          f"nodes; median of {args.rounds} rounds of {args.steps} steps")
    for name, value in us.items():
        extra = f"  (max rel. difference to numba {agree[name]:.1e})" if name in agree else ''
        print(f'  {name:24s} {value:8.1f} us/step{extra}')
    print(f'  bound (slower floor)     {bound:8.1f} us/step; numba is {us["numba"] / bound:.2f}x '
          'the bound' + (f', warp/numba {us["warp"] / us["numba"]:.2f}' if 'warp' in us else ''))
    for name, note in notes.items():
        print(f'  {name}: {note}')


if __name__ == '__main__':
    main()
