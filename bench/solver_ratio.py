"""Time to a 1e-8 N force residual: the quasi-static solver against the paper's integrator.

    python bench/solver_ratio.py [--scene pillar|flower] [--residual 1e-8] [--repeats 3]

From the bloom, the first long step (0 to 0.5 h, gamma_i 0.7, gamma_o 0.05, before any
contact) is brought to rest twice, side by side in one process: by the exponential
integrator with the stopping rule delta_x = residual x tau / c (an overdamped node moves
F tau / c per short step, so this stops at about that force), and by L-BFGS to the
residual. Both are then checked with the one residual measure
(``quasistatic.equilibrium_residual``). Medians of ``--repeats`` interleaved rounds, after
a warm-up that compiles the kernels.
"""
import argparse
import statistics
import sys
import time

import _common  # noqa: E402,F401  (the benches' set-up: the repository on sys.path)

from asagao_ros.core import quasistatic  # noqa: E402
from asagao_ros.core.simulation import SimConfig, Simulation  # noqa: E402


def by_dynamics(cfg, residual_n):
    # The paper's integrator, whatever the default solver is.
    sim = Simulation(cfg.replace(solver='dynamics', max_short_steps=5_000_000))
    delta_x = residual_n * cfg.tau_s / sim.damping_c
    sim.config = sim.config.replace(delta_x_m=delta_x)
    start = time.perf_counter()
    report = sim.long_step()
    wall = time.perf_counter() - start
    return wall, report.short_steps, quasistatic.equilibrium_residual(sim.model, sim.state)


def by_solver(cfg, residual_n):
    sim = Simulation(cfg.replace(solver='quasistatic', residual_tolerance_n=residual_n,
                                 max_short_steps=200_000))
    start = time.perf_counter()
    report = sim.long_step()
    wall = time.perf_counter() - start
    return wall, report.short_steps, quasistatic.equilibrium_residual(sim.model, sim.state)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scene', default='pillar', choices=('pillar', 'flower'))
    parser.add_argument('--residual', type=float, default=1e-8, help='force residual [N]')
    parser.add_argument('--repeats', type=int, default=3)
    args = parser.parse_args(argv)
    cfg = SimConfig(scene=args.scene)
    by_solver(cfg, 1e-3)  # compile
    dyn, qs = [], []
    for _ in range(args.repeats):
        dyn.append(by_dynamics(cfg, args.residual))
        qs.append(by_solver(cfg, args.residual))
    t_dyn = statistics.median(r[0] for r in dyn)
    t_qs = statistics.median(r[0] for r in qs)
    print(f'{args.scene}, first long step to {args.residual:g} N (median of {args.repeats}):')
    print(f'  integrator: {t_dyn:8.3f} s, {dyn[0][1]} short steps, residual {dyn[0][2]:.2e} N')
    print(f'  L-BFGS:     {t_qs:8.3f} s, {qs[0][1]} iterations, residual {qs[0][2]:.2e} N')
    print(f'  ratio {t_dyn / t_qs:.0f}x')
    return 0


if __name__ == '__main__':
    sys.exit(main())
