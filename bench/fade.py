"""Fade a scene for the whole plant time and report every long step.

    python bench/fade.py [--params params/fast.yaml] [--scene flower] [--gamma-inner 0.7]
                         [--gamma-outer 0.05] [--solver newton] [--residual-tolerance-n 1e-7]
                         [--json] [--plot FILE]

``--params FILE`` starts from a ROS 2 params file (any preset in params/, checked as the
node checks it); the other options override it; without it the defaults are the node's.

Prints, per long step: short steps, wall time, penetrations (nodes inside the petal
material of a part they are not attached to; must be 0), self-intersections (pairs of a
surface edge and a surface triangle sharing no node where the edge passes through the
triangle; must be 0), inverted cells (cells with a tetrahedron turned inside out against
the bloom; must be 0), tip radius and height, tip curl (the pillars' mean), the spread of
the pillars' curls (``curl_range``: the five-fold symmetric flower does not stay symmetric,
see msg_docs/limits.md) and the flower's overall radius, then the shape descriptors
(:mod:`asagao_ros.core.descriptors`: mouth aperture, corolla diameter and height; in the
JSON every descriptor of :func:`~asagao_ros.core.descriptors.describe` under
``descriptors``, with the profile's heights once at the top, ``radius_profile_heights_m``).
``--plot FILE`` writes a PNG of the aperture and the diameter over plant time.
The two counts come from the independent audit (:mod:`asagao_ros.core.audit`), not
from the solver. The first entry is the bloomed state. ``--json`` prints only the JSON
document. The ratio to the paper's processing time (Table 5: 7 h 20 min for the whole
flower, Table 4 for one pillar) is printed too. No ROS involved.
"""
import argparse
import json
import os
import sys
import time

import _common  # noqa: E402,F401  (the benches' set-up: the repository on sys.path)

from asagao_ros.core import SimConfig, Simulation  # noqa: E402
from asagao_ros.core.audit.cells import cell_tet_signs, inverted_cells
from asagao_ros.core.audit.crossings import self_intersections
from asagao_ros.core.descriptors import PROFILE_HEIGHTS_M, describe  # noqa: E402

# Paper's processing time for the whole fade [s]: Table 5 (flower, gamma_i 0.7) and
# Table 4 (pillar, gamma_i 0.7: 0 + 0 + 2 + 5 + 7 min).
PAPER_WALL_S = {'flower': 440 * 60.0, 'pillar': 14 * 60.0}


def run(scene=None, *, gamma_inner=None, gamma_outer=None, end_hours=None, overrides=None,
        params_file=None):
    """Run one fade of ``params_file``'s configuration (default: the node's defaults) with
    ``scene`` and the other arguments overriding it; returns the JSON-ready report dict."""
    changes = dict(overrides or {})
    if gamma_inner is not None:
        changes['gamma_inner'] = gamma_inner
    if gamma_outer is not None:
        changes['gamma_outer'] = gamma_outer
    cfg = _common.scene_config(scene, params_file, **changes)
    scene = cfg.scene
    sim = Simulation(cfg)
    end = cfg.fade_duration_h if end_hours is None else end_hours
    # The bloom's tetrahedron orientations are what "not inverted" means later.
    signs = cell_tet_signs(sim.bloom_positions, sim.topology.cells)

    def audit():
        return dict(pillar_curls_deg=[float(c) for c in sim.pillar_curls_deg()],
                    penetrations=sim.penetrations(),
                    self_intersections=self_intersections(sim.positions,
                                                          sim.topology.triangles)[0],
                    inverted_cells=inverted_cells(sim.positions, sim.topology.cells, signs),
                    descriptors=describe(sim.model, sim.state))

    steps = [dict(hours=0.0, short_steps=0, wall_s=0.0, settled=True, **audit(),
                  **sim.tip_metrics())]
    total = 0.0
    while sim.plant_time_h < end - 1e-9:
        report = sim.long_step()
        total += report.wall_s
        steps.append(dict(hours=report.hours, short_steps=report.short_steps,
                          wall_s=report.wall_s, settled=report.settled, **audit(),
                          **sim.tip_metrics()))
    t = sim.topology
    return {'scene': scene, 'nodes': t.node_count, 'springs': t.spring_count,
            'triangles': t.triangle_count, 'total_wall_s': total,
            'paper_ratio': PAPER_WALL_S.get(scene, float('nan')) / total if total > 0 else None,
            'config': {k: getattr(cfg, k) for k in ('gamma_inner', 'gamma_outer', 'tau_s',
                                                     'delta_x_m', 'long_step_h',
                                                     'collision_scope', 'fix_lower_half')},
            'radius_profile_heights_m': list(PROFILE_HEIGHTS_M),
            'long_steps': steps}


def plot(result, path):
    """A PNG at ``path`` of the mouth aperture [-] and the corolla diameter [mm] over plant
    time [h], one point per long step of ``result`` (:func:`run`)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    steps = result['long_steps']
    hours = [s['hours'] for s in steps]
    aperture = [s['descriptors']['aperture'] for s in steps]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(5.0, 4.2), sharex=True)
    if all(a is not None for a in aperture):
        top.plot(hours, aperture, 'o-', color='#2f6fd0', ms=3)
    else:                       # one pillar: no tube, no mouth
        top.text(0.5, 0.5, 'no mouth (one pillar)', ha='center', va='center',
                 transform=top.transAxes)
    top.set_ylim(-0.02, 1.02)
    top.set_ylabel('mouth aperture [-]')
    bottom.plot(hours, [s['descriptors']['diameter_m'] * 1e3 for s in steps], 'o-',
                color='#7b3fa0', ms=3)
    bottom.set_ylabel('corolla diameter [mm]')
    bottom.set_xlabel('plant time [h]')
    cfg = result['config']
    fig.suptitle(f"{result['scene']}, gamma_i {cfg['gamma_inner']:g}, gamma_o "
                 f"{cfg['gamma_outer']:g}: what a user sees", fontsize=9)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _aperture_text(descriptors):
    a = descriptors['aperture']
    return '-' if a is None else f'{a:.3f}'


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--params', metavar='FILE',
                        help='a ROS 2 params file to start from (e.g. params/fast.yaml)')
    parser.add_argument('--scene', choices=('pillar', 'flower'),
                        help="the scene (default: the params file's, else flower)")
    parser.add_argument('--gamma-inner', type=float)
    parser.add_argument('--gamma-outer', type=float)
    parser.add_argument('--end-hours', type=float)
    parser.add_argument('--solver', choices=('dynamics', 'newton'),
                        help='how each long step reaches rest (default: the config\'s)')
    parser.add_argument('--residual-tolerance-n', type=float,
                        help='the newton stopping rule [N] (default: the config\'s)')
    parser.add_argument('--json', action='store_true', help='print only the JSON report')
    parser.add_argument('--plot', metavar='FILE',
                        help='write a PNG of the aperture and diameter over plant time')
    args = parser.parse_args(argv)
    # A first, unmeasured construction compiles (or loads) the kernels.
    Simulation(SimConfig(scene='pillar', max_short_steps=1)).long_step()
    start = time.perf_counter()
    result = run(args.scene, gamma_inner=args.gamma_inner, gamma_outer=args.gamma_outer,
                 end_hours=args.end_hours, params_file=args.params,
                 overrides={k: v for k, v in (('solver', args.solver),
                                              ('residual_tolerance_n',
                                               args.residual_tolerance_n)) if v is not None})
    result['process_wall_s'] = time.perf_counter() - start
    if args.plot:
        plot(result, args.plot)
    if args.json:
        json.dump(result, sys.stdout, indent=1)
        print()
        return
    print(f"scene {result['scene']}: {result['nodes']} nodes, {result['springs']} springs, "
          f"{result['triangles']} triangles")
    print(f"{'hours':>6} {'short':>7} {'wall_s':>8} {'pen':>4} {'self_x':>6} {'inv':>4} "
          f"{'tip_r_mm':>9} {'tip_z_mm':>9} {'curl_deg':>9} {'curl_range':>13} {'R_mm':>7} "
          f"{'aperture':>8} {'diam_mm':>7} {'height_mm':>9}")
    for s in result['long_steps']:
        print(f"{s['hours']:6.2f} {s['short_steps']:7d} {s['wall_s']:8.3f} {s['penetrations']:4d} "
              f"{s['self_intersections']:6d} {s['inverted_cells']:4d} "
              f"{s['tip_radius_m'] * 1e3:9.2f} {s['tip_height_m'] * 1e3:9.2f} "
              f"{s['tip_curl_deg']:9.1f} "   # + 0.0 below: the bloom's -0.0 prints as 0.0
              f"{min(s['pillar_curls_deg']) + 0.0:6.1f}..{max(s['pillar_curls_deg']) + 0.0:<6.1f} "
              f"{s['flower_radius_m'] * 1e3:7.2f} {_aperture_text(s['descriptors']):>8} "
              f"{s['descriptors']['diameter_m'] * 1e3:7.2f} "
              f"{s['descriptors']['height_m'] * 1e3:9.2f}")
    ratio = result['paper_ratio']  # None when no long step ran (--end-hours 0)
    if args.plot:
        print(f'wrote {args.plot}')
    print(f"total wall {result['total_wall_s']:.3f} s; paper {PAPER_WALL_S[result['scene']]:.0f} s; "
          f"ratio {'-' if ratio is None else format(ratio, '.0f')}")


if __name__ == '__main__':
    main()
