"""Offline render of the whole fade: wall time, frames, file size, frames per second.

Runs ``python -m asagao_ros.render --json`` on the default scene (the flower, SimConfig()
defaults, 5 h of plant time in long steps of 0.5 h) ``--repeats`` times, each a fresh
process as a user would run it (Numba's on-disk cache warm after a first, untimed warm-up
run), and reports the medians:

* ``command_wall_s``: the whole command, interpreter start to exit;
* ``render_wall_s``: inside the command, scene build + fade + file (the render's own clock);
* ``build_s``: of that, building the scene (the bloom's relaxation);
* ``frames``, ``bytes``, ``frames_per_s`` (frames / render_wall_s), ``short_steps``,
  ``hit_cap_frames`` (long steps that ended at the short-step cap, not at rest);
* ``complete`` (no long step capped) and ``under_target`` (complete and under 10 s).

``--max-short-steps 1`` measures the renderer itself (scene build, encoding, penetration
checks, file) with almost no physics.

Target (issue 4): the whole fade of the default scene in under 10 s. ``--json`` prints only
the JSON object. ``--max-short-steps`` / ``--params`` / ``--end-hours`` pass through, e.g.
to time a capped run while the core is being tuned; ``--timeout`` bounds each run.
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


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--params', metavar='FILE')
    parser.add_argument('--end-hours', type=float)
    parser.add_argument('--max-short-steps', type=int)
    parser.add_argument('--timeout', type=float, default=1800.0, help='per run [s]')
    parser.add_argument('--no-warmup', action='store_true')
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args(argv)
    extra = []
    if args.params:
        extra += ['--params', args.params]
    if args.end_hours is not None:
        extra += ['--end-hours', str(args.end_hours)]
    if args.max_short_steps is not None:
        extra += ['--max-short-steps', str(args.max_short_steps)]
    runs = []
    with tempfile.TemporaryDirectory(prefix='asagao-bench-') as tmp:
        output = os.path.join(tmp, 'fade.mcap')
        if not args.no_warmup:
            # Fills Numba's cache if the kernels changed; a short fade is enough for that.
            run_once(output, extra + ['--end-hours', '0.5', '--max-short-steps', '10'],
                     args.timeout)
        for _ in range(max(1, args.repeats)):
            try:
                runs.append(run_once(output, extra, args.timeout))
            except subprocess.TimeoutExpired:
                result = {'timed_out': True, 'timeout_s': args.timeout,
                          'max_short_steps': args.max_short_steps, 'target_s': TARGET_S,
                          'under_target': False}
                print(json.dumps(result) if args.json else
                      f'offline render did not finish within {args.timeout:g} s '
                      f'(target < {TARGET_S:g} s): NOT met')
                return 1
            if not args.json:
                wall, s = runs[-1]
                print(f'  run: {wall:.2f} s command, {s["wall_s"]:.2f} s render, '
                      f'{s["frames"]} frames', file=sys.stderr)
    summaries = [s for _, s in runs]
    result = {
        'scene': summaries[0]['scene'],
        'end_hours': summaries[0]['end_hours'],
        'repeats': len(runs),
        'command_wall_s': statistics.median(w for w, _ in runs),
        'render_wall_s': statistics.median(s['wall_s'] for s in summaries),
        'build_s': statistics.median(s['build_s'] for s in summaries),
        'frames': summaries[0]['frames'],
        'bytes': summaries[0]['bytes'],
        'short_steps': summaries[0]['short_steps'],
        'hit_cap_frames': summaries[0]['hit_cap_frames'],
        'max_short_steps': args.max_short_steps,
    }
    result['frames_per_s'] = result['frames'] / result['render_wall_s']
    result['target_s'] = TARGET_S
    # The target is about the real fade: a run whose long steps ended at a cap is not one.
    result['complete'] = result['hit_cap_frames'] == 0
    result['under_target'] = result['complete'] and result['command_wall_s'] < TARGET_S
    if args.json:
        print(json.dumps(result))
    else:
        cap = f', cap {args.max_short_steps} short steps/long step' \
            if args.max_short_steps else ''
        print(f"offline render, {result['scene']}, {result['end_hours']:g} h{cap}: "
              f"median of {result['repeats']}: {result['command_wall_s']:.2f} s command "
              f"({result['render_wall_s']:.2f} s render, {result['build_s']:.2f} s build), "
              f"{result['frames']} frames, {result['bytes'] / 1e6:.2f} MB, "
              f"{result['frames_per_s']:.2f} frames/s; {result['short_steps']} short steps, "
              f"{result['hit_cap_frames']} long steps at the cap; target < {TARGET_S:g} s: "
              + ('met' if result['under_target'] else
                 'NOT met' if result['complete'] else 'n/a (long steps capped)'))
    return 0


if __name__ == '__main__':
    sys.exit(main())
