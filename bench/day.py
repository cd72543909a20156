"""The whole day (bud -> bloom -> fade) against the fade alone, side by side.

    python bench/day.py [--scene flower] [--repeats 3] [--quick] [--json]

One repeat runs the fade from the bloom (plant time 0 to ``fade_duration_h``) and then the
day from the bud (``start: bud``, plant time -``bloom_duration_h`` to the same end) with
every other parameter the scene's defaults (the rest-state solver). The two are
interleaved, so a busy machine slows both alike; the result is the ratio of the medians
(issue target: the day under twice the fade), the medians, the opening's share and its
Newton iterations, and the audit of every long step of the day (exact self-intersections
and inverted cells, both must be 0) with the rim radius through the opening (it must
grow) and the fade (it shrinks, long step by long step) and the distance of full bloom
from the cached bloom. ``--quick``: the pillar,
for a smoke run. No ROS involved.
"""
import argparse
import statistics

import numpy as np

import _common

from asagao_ros.core import SimConfig, Simulation  # noqa: E402


def _rim_radius_m(sim):
    """The flower's radius at its rim [m] (the tip cross-section; the bud's widest part
    is its fixed base)."""
    x = sim.positions[sim.tip_nodes]
    return float(np.max(np.hypot(x[:, 0], x[:, 1])))


def run(config):
    """Run ``config`` from its start to the end of its fade; a JSON-ready dict of what
    every long step did. Wall times are the solver's own (the audit is not in them)."""
    sim = Simulation(config)
    end = config.fade_duration_h
    steps = [dict(hours=sim.plant_time_h, iterations=0, wall_s=0.0,
                  radius_m=_rim_radius_m(sim), crossings=sim.self_intersections(),
                  inverted=sim.inverted_cells())]
    bloom_distance = None
    while sim.plant_time_h < end - 1e-9:
        report = sim.long_step()
        steps.append(dict(hours=sim.plant_time_h, iterations=report.short_steps,
                          wall_s=report.wall_s, settled=report.settled,
                          radius_m=_rim_radius_m(sim),
                          crossings=sim.self_intersections(), inverted=sim.inverted_cells()))
        if abs(sim.plant_time_h) < 1e-9 and config.start == 'bud':
            d = np.linalg.norm(sim.positions - sim.bloom_positions, axis=1)
            bloom_distance = {'max_m': float(d.max()), 'rms_m': float(np.sqrt(np.mean(d ** 2)))}
    opening = [s for s in steps[1:] if s['hours'] <= 1e-9]
    return {'start': config.start, 'wall_s': sum(s['wall_s'] for s in steps),
            'iterations': sum(s['iterations'] for s in steps),
            'opening_wall_s': sum(s['wall_s'] for s in opening),
            'opening_iterations': sum(s['iterations'] for s in opening),
            'all_settled': all(s.get('settled', True) for s in steps),
            'crossings_max': max(s['crossings'] for s in steps),
            'inverted_max': max(s['inverted'] for s in steps),
            'opening_radius_grows': bool(np.all(np.diff(
                [s['radius_m'] for s in steps if s['hours'] <= 1e-9]) > 0)),
            'fade_radius_shrinks': bool(np.all(np.diff(
                [s['radius_m'] for s in steps if s['hours'] >= -1e-9]) < 0)),
            'bloom_distance': bloom_distance, 'long_steps': steps}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scene', default='flower', choices=('pillar', 'flower'))
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--quick', action='store_true', help='the pillar, one repeat')
    parser.add_argument('--json', action='store_true', help='print only the JSON report')
    args = parser.parse_args(argv)
    scene, repeats = ('pillar', 1) if args.quick else (args.scene, args.repeats)
    # A first, unmeasured construction compiles (or loads) the kernels.
    Simulation(SimConfig(scene='pillar', max_short_steps=1, start='bud')).long_step()
    fade_cfg = SimConfig(scene=scene)
    day_cfg = fade_cfg.replace(start='bud')
    fades, days = [], []
    for _ in range(max(1, repeats)):
        fades.append(run(fade_cfg))
        days.append(run(day_cfg))
    fade_s = statistics.median(r['wall_s'] for r in fades)
    day_s = statistics.median(r['wall_s'] for r in days)
    day = days[-1]
    document = {
        'scene': scene, 'repeats': len(days), 'machine': _common.machine_load(),
        'cpu': _common.cpu_name(), 'fade_wall_s': [r['wall_s'] for r in fades],
        'day_wall_s': [r['wall_s'] for r in days], 'fade_median_s': fade_s,
        'day_median_s': day_s, 'day_over_fade': day_s / fade_s if fade_s > 0 else None,
        'opening_median_s': statistics.median(r['opening_wall_s'] for r in days),
        'fade_iterations': fades[-1]['iterations'], 'day_iterations': day['iterations'],
        'opening_iterations': day['opening_iterations'], 'all_settled': day['all_settled'],
        'crossings_max': day['crossings_max'], 'inverted_max': day['inverted_max'],
        'fade_crossings_max': fades[-1]['crossings_max'],
        'fade_inverted_max': fades[-1]['inverted_max'],
        'opening_radius_grows': day['opening_radius_grows'],
        'fade_radius_shrinks': day['fade_radius_shrinks'],
        'bloom_distance': day['bloom_distance'], 'day_long_steps': day['long_steps']}
    if args.json:
        _common.emit_json(document)
        return
    print(f"{scene}: the day (bud at {day['long_steps'][0]['hours']:g} h to "
          f"{day_cfg.fade_duration_h:g} h) against the fade (0 to {fade_cfg.fade_duration_h:g} h), "
          f"{len(days)} interleaved repeats, load {document['machine']['load_1min']:.2f}")
    print(f"{'hours':>6} {'iters':>6} {'wall_s':>7} {'rim_r_mm':>9} {'cross':>5} {'inv':>4}")
    for s in day['long_steps']:
        print(f"{s['hours']:6.3f} {s['iterations']:6d} {s['wall_s']:7.2f} "
              f"{s['radius_m'] * 1e3:9.2f} {s['crossings']:5d} {s['inverted']:4d}")
    d = day['bloom_distance'] or {'max_m': float('nan'), 'rms_m': float('nan')}
    print(f"fade median {fade_s:.1f} s ({fades[-1]['iterations']} iterations); day median "
          f"{day_s:.1f} s ({day['iterations']} iterations, opening {day['opening_iterations']} "
          f"in {document['opening_median_s']:.1f} s); day / fade = {document['day_over_fade']:.2f} "
          f"(target < 2)")
    print(f"the fade alone: most crossings {document['fade_crossings_max']}, most inverted "
          f"cells {document['fade_inverted_max']}")
    print(f"every long step settled: {day['all_settled']}; most crossings {day['crossings_max']}, "
          f"most inverted cells {day['inverted_max']}; rim radius grows at every long step of "
          f"the opening: {day['opening_radius_grows']}, shrinks at every one of the fade: "
          f"{day['fade_radius_shrinks']}; full bloom from the cached bloom: max "
          f"{d['max_m'] * 1e3:.3f} mm, RMS {d['rms_m'] * 1e3:.3f} mm")


if __name__ == '__main__':
    main()
