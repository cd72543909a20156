"""The paper's Fig. 9: one pillar after the 5 h fade for gamma_i 0.3 / 0.5 / 0.7, side view.

    python bench/fig9.py [--solver newton] [--output msg_docs/img/fig9.png]

Each pillar fades from the bloom with gamma_o 0.05 and the given solver (default the
intersection-free rest state, ``newton``), and is drawn in the vertical plane through the
axis and its base (radius outward, height up; the bloom in grey behind it), with its tip
curl (:func:`asagao_ros.core.audit.pillar_curls_deg`), the exact self-intersection and
inverted-cell counts of its final state and its wall time in the title. No ROS involved.
"""
import argparse
import os
import time

import numpy as np

import _common

from asagao_ros.atlas import draw_side_view  # noqa: E402  (shared with the atlas)
from asagao_ros.core import SimConfig, Simulation  # noqa: E402

GAMMAS = (0.3, 0.5, 0.7)
DEFAULT_OUTPUT = os.path.join(_common.MSG_DOCS, 'img', 'fig9.png')


def fade(gamma_inner, solver):
    """The pillar after its whole fade: (simulation, wall time [s])."""
    sim = Simulation(SimConfig(scene='pillar', gamma_inner=gamma_inner, solver=solver))
    start = time.perf_counter()
    while sim.plant_time_h < sim.config.fade_duration_h - 1e-9:
        sim.long_step()
    return sim, time.perf_counter() - start


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--solver', default='newton',
                        choices=('newton', 'dynamics'))
    parser.add_argument('--output', default=DEFAULT_OUTPUT)
    args = parser.parse_args(argv)
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(GAMMAS), figsize=(3.2 * len(GAMMAS), 3.6), sharey=True)
    for ax, gamma in zip(axes, GAMMAS):
        sim, wall = fade(gamma, args.solver)
        base = np.flatnonzero(sim.topology.node_section == 0)
        draw_side_view(ax, sim.topology.triangles, base, sim.bloom_positions, sim.positions)
        curl = float(np.max(sim.pillar_curls_deg()))
        ax.set_title(f'gamma_i {gamma}: curl {curl:.0f} deg\n'
                     f'{sim.self_intersections()} crossings, {sim.inverted_cells()} '
                     f'inverted, {wall:.1f} s', fontsize=8)
        ax.set_xlabel('radius [mm]')
        print(f'gamma_i {gamma}: curl {curl:.1f} deg, {sim.self_intersections()} crossings, '
              f'{sim.inverted_cells()} inverted cells, {wall:.2f} s', flush=True)
    axes[0].set_ylabel('height [mm]')
    fig.suptitle(f'One pillar after 5 h, gamma_o 0.05 ({args.solver}); grey: the bloom',
                 fontsize=9)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    fig.savefig(args.output, dpi=110)
    print(f'wrote {args.output}')


if __name__ == '__main__':
    main()
