"""Offline render of the whole fade: wall time, frames, file size, frames per second, and
the live-rate frames (``--frames live``, the default) against one frame per long step
(``--frames long-steps``).

Runs ``python -m asagao_ros.render --json`` on the default scene (the flower, SimConfig()
defaults, 5 h of plant time in long steps of 0.5 h) ``--repeats`` times in each frame mode,
the two modes alternating (live, long-steps, live, ...) so that a busy machine slows both
alike, each run a fresh process as a user would run it (Numba's on-disk cache warm after a
first, untimed warm-up run), and reports the medians of each mode side by side:

* ``command_wall_s``: the whole command, interpreter start to exit;
* ``render_wall_s``: inside the command, scene build + fade + file (the render's own clock);
* ``build_s``: of that, building the scene (the bloom's relaxation);
* ``frames``, ``frame_kinds`` (how the frames between rest states were made:
  ``asagao_ros.replay``), ``bytes``, ``frames_per_s`` (frames / render_wall_s),
  ``short_steps``, ``hit_cap_frames`` (long steps that ended at the short-step cap);
* ``cost_ratio``: live over long-steps, of the medians of ``command_wall_s`` and of
  ``render_wall_s``;
* ``audit`` (live file of the last repeat): every ``/asagao/flower`` frame's mesh, rebuilt
  from its Marker, through the exact edge-triangle test
  (``asagao_ros.core.audit.self_intersections``): frames audited and frames with a crossing;
  ``stamp_steps_ns``: the distinct gaps between consecutive frame stamps;
* ``complete`` (no long step capped) and ``under_target`` (complete, long-steps under 10 s).

``--max-short-steps 1`` measures the renderer itself (scene build, encoding, penetration
checks, file) with almost no physics. ``--modes`` picks one mode only; ``--no-audit``
skips the audit.

Targets: the whole fade of the default scene in under 10 s; the default render has at
least 300 flower frames, none with a crossing. ``--json`` prints only the
JSON object. ``--max-short-steps`` / ``--params`` / ``--end-hours`` pass through, e.g. to
time a capped run while the core is being tuned; ``--timeout`` bounds each run.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import _common

REPO = _common.REPO
TARGET_S = 10.0


def _env():
    # rclpy is imported (serialisation only): no DDS traffic leaves this machine anyway.
    return _common.child_env(os.environ.get('ROS_DOMAIN_ID', '98'))


def run_once(output, extra, timeout):
    """One render in a fresh process: (command wall [s], the render's JSON summary)."""
    cmd = [sys.executable, '-m', 'asagao_ros.render', '--output', output, '--json', *extra]
    begin = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, env=_env(), capture_output=True, text=True,
                          timeout=timeout)
    wall = time.perf_counter() - begin
    if proc.returncode != 0:
        raise RuntimeError(f'render failed ({proc.returncode}): {proc.stderr.strip()}')
    return wall, json.loads(proc.stdout.strip().splitlines()[-1])


def audit_file(path, overrides=None):
    """Every flower frame of the recording ``path`` through the exact edge-triangle test:
    {'frames': n, 'crossing_frames': k, 'most_crossings': m, 'stamp_steps_ns': [...]}.
    The node positions are rebuilt from each Marker's TRIANGLE_LIST (vertex k of triangle
    t is node triangles[t, k]; the pose is the identity at the default position_m)."""
    import numpy as np
    from asagao_ros import frames as frames_mod
    from asagao_ros import render
    from asagao_ros.core import audit
    from asagao_ros.core import parameters as table
    from asagao_ros.core.model import build_model
    from asagao_ros.recording import read_messages
    values = render.parameter_values(overrides)
    topology = build_model(table.config_from_values(values)).topology
    triangles = topology.triangles
    x = np.zeros((topology.node_count, 3))
    frames = bad = worst = 0
    stamps = []
    for topic, _schema, log_time, _pub, data in read_messages(path):
        if topic != render.FLOWER_TOPIC:
            continue
        mesh = frames_mod.decode_marker(data)
        x[triangles.reshape(-1)] = mesh.triangles.reshape(-1, 3) - np.asarray(
            values['position_m'], dtype=float)
        count = int(audit.self_intersections(x, triangles)[0])
        frames += 1
        bad += count > 0
        worst = max(worst, count)
        stamps.append(log_time)
    steps = sorted({int(b - a) for a, b in zip(stamps, stamps[1:])})
    return {'frames': frames, 'crossing_frames': bad, 'most_crossings': worst,
            'stamp_steps_ns': steps}


def _median_summary(runs):
    summaries = [s for _, s in runs]
    out = {
        'repeats': len(runs),
        'command_wall_s': statistics.median(w for w, _ in runs),
        'render_wall_s': statistics.median(s['wall_s'] for s in summaries),
        'build_s': statistics.median(s['build_s'] for s in summaries),
        'frames': summaries[0]['frames'],
        'frame_kinds': summaries[0].get('frame_kinds', {}),
        'bytes': summaries[0]['bytes'],
        'short_steps': summaries[0]['short_steps'],
        'hit_cap_frames': summaries[0]['hit_cap_frames'],
    }
    out['frames_per_s'] = out['frames'] / out['render_wall_s']
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--params', metavar='FILE')
    parser.add_argument('--end-hours', type=float)
    parser.add_argument('--max-short-steps', type=int)
    parser.add_argument('--modes', default='live,long-steps',
                        help='frame modes to run, comma-separated (default %(default)s)')
    parser.add_argument('--no-audit', action='store_true')
    parser.add_argument('--timeout', type=float, default=1800.0, help='per run [s]')
    parser.add_argument('--no-warmup', action='store_true')
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args(argv)
    modes = [m.strip() for m in args.modes.split(',') if m.strip()]
    if not modes or any(m not in ('live', 'long-steps') for m in modes):
        parser.error(f'--modes takes live and/or long-steps, got {args.modes!r}')
    extra = []
    if args.params:
        extra += ['--params', args.params]
    if args.end_hours is not None:
        extra += ['--end-hours', str(args.end_hours)]
    if args.max_short_steps is not None:
        extra += ['--max-short-steps', str(args.max_short_steps)]
    runs = {mode: [] for mode in modes}
    audit_result = None
    with tempfile.TemporaryDirectory(prefix='asagao-bench-') as tmp:
        if not args.no_warmup:
            # Fills Numba's cache if the kernels changed; a short fade is enough for that.
            run_once(os.path.join(tmp, 'warm.mcap'),
                     extra + ['--end-hours', '0.5', '--max-short-steps', '10'], args.timeout)
        for _ in range(max(1, args.repeats)):
            for mode in modes:
                output = os.path.join(tmp, f'{mode}.mcap')
                try:
                    runs[mode].append(run_once(output, extra + ['--frames', mode],
                                               args.timeout))
                except subprocess.TimeoutExpired:
                    result = {'timed_out': True, 'timeout_s': args.timeout, 'mode': mode,
                              'max_short_steps': args.max_short_steps, 'target_s': TARGET_S,
                              'under_target': False}
                    print(json.dumps(result) if args.json else
                          f'offline render ({mode}) did not finish within {args.timeout:g} '
                          f's (target < {TARGET_S:g} s): NOT met')
                    return 1
                if not args.json:
                    wall, s = runs[mode][-1]
                    print(f'  {mode}: {wall:.2f} s command, {s["wall_s"]:.2f} s render, '
                          f'{s["frames"]} frames', file=sys.stderr)
        if 'live' in modes and not args.no_audit:
            from asagao_ros import render
            overrides = render.load_params(args.params) if args.params else None
            audit_result = audit_file(os.path.join(tmp, 'live.mcap'), overrides)
    first = next(iter(runs.values()))[0][1]
    result = {'scene': first['scene'], 'end_hours': first['end_hours'],
              'max_short_steps': args.max_short_steps}
    for mode in modes:
        result[mode] = _median_summary(runs[mode])
    if len(modes) == 2:
        live, before = result['live'], result['long-steps']
        result['cost_ratio'] = {
            'command_wall_s': live['command_wall_s'] / before['command_wall_s'],
            'render_wall_s': live['render_wall_s'] / before['render_wall_s']}
    if audit_result is not None:
        result['audit'] = audit_result
    result['target_s'] = TARGET_S
    # The target is about the real fade: a run whose long steps ended at a cap is not one.
    base = result.get('long-steps', result[modes[0]])
    result['complete'] = base['hit_cap_frames'] == 0
    result['under_target'] = result['complete'] and base['command_wall_s'] < TARGET_S
    if args.json:
        print(json.dumps(result))
        return 0
    cap = f', cap {args.max_short_steps} short steps/long step' if args.max_short_steps else ''
    print(f"offline render, {result['scene']}, {result['end_hours']:g} h{cap}, medians of "
          f"{args.repeats} (modes alternating):")
    print(f"  {'':22s}" + ''.join(f'{m:>14s}' for m in modes))
    rows = [('command wall [s]', 'command_wall_s', '{:.2f}'),
            ('render wall [s]', 'render_wall_s', '{:.2f}'),
            ('scene build [s]', 'build_s', '{:.2f}'),
            ('flower frames', 'frames', '{:d}'),
            ('file [MB]', 'bytes', '{:.2f}'),
            ('frames/s', 'frames_per_s', '{:.2f}'),
            ('short steps', 'short_steps', '{:d}'),
            ('long steps at cap', 'hit_cap_frames', '{:d}')]
    for label, key, fmt in rows:
        cells = []
        for m in modes:
            value = result[m][key]
            cells.append(fmt.format(value / 1e6 if key == 'bytes' else value))
        print(f'  {label:22s}' + ''.join(f'{c:>14s}' for c in cells))
    if 'live' in modes:
        kinds = ', '.join(f'{n} {k}' for k, n in sorted(result['live']['frame_kinds'].items()))
        print(f'  live frames: {kinds}')
    if 'cost_ratio' in result:
        r = result['cost_ratio']
        print(f"  cost of live frames: {r['command_wall_s']:.2f}x the command, "
              f"{r['render_wall_s']:.2f}x the render")
    if audit_result is not None:
        a = audit_result
        print(f"  audit of the live file: {a['frames']} flower frames, {a['crossing_frames']} "
              f"with an edge-triangle crossing (most {a['most_crossings']}); stamp steps "
              f"{a['stamp_steps_ns']} ns")
    print(f"  target < {TARGET_S:g} s (long-steps command): "
          + ('met' if result['under_target'] else
             'NOT met' if result['complete'] else 'n/a (long steps capped)'))
    return 0


if __name__ == '__main__':
    sys.exit(main())
