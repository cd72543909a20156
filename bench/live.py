"""Does the live node keep up with plant time? Each preset through the real node.

    python bench/live.py [--presets flower,live,fast,accurate,paper] [--repeats 1] [--json]

For each parameter file ``params/<preset>.yaml`` the bench starts ``asagao_sim`` on it
(the 5 h fade in 60 s of ROS time at 10 Hz, ``max_short_steps_per_frame`` of solver work
a frame: the files' defaults), subscribes to ``/diagnostics`` and records every frame until the node reports
``finished`` (plant time at 5 h and the flower at rest) or ``--timeout`` passes. Per
preset it reports:

* ``lag_s``: seconds from plant time reaching 5 h to ``finished``. 0 means the mesh kept
  up with plant time; a preset whose long steps need more stepping than the frames of
  their plant time allow finishes that much later.
* ``unsettled_frames``: the share of frames whose long step was still running;
* ``frame_hz``: diagnostics frames per second (the node's frame rate, 10 Hz asked);
* ``wall_per_frame_s``: the median and largest frame's own wall time (the frame period
  100 ms), as the node measures it.

ROS traffic stays on loopback in its own domain (ROS_DOMAIN_ID, default 86). Run it when
the machine is otherwise quiet: the node shares the two cores with this process only.
"""
import argparse
import json
import statistics
import subprocess
import sys
import time

import _common

REPO = _common.REPO

PRESETS = ('flower', 'live', 'fast', 'accurate', 'paper')


def run_preset(executor, frames, env, preset, timeout_s):
    """Frames of one whole fade of ``params/<preset>.yaml``, as dicts of diagnostics."""
    # Frames of the previous node can still be queued: drain them first.
    drain_until = time.monotonic() + 1.0
    while time.monotonic() < drain_until:
        executor.spin_once(timeout_sec=0.05)
    frames.clear()
    path = _common.params_path(preset)
    cmd = [sys.executable, '-m', 'asagao_ros.simulator_node', '--ros-args',
           '--params-file', path]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    begin = time.monotonic()
    try:
        while not (frames and frames[-1][1].get('state') == 'finished'):
            if proc.poll() is not None:
                raise RuntimeError(f'asagao_sim exited with {proc.returncode}: '
                                   f'{proc.stderr.read()}')
            if time.monotonic() - begin > timeout_s:
                break
            executor.spin_once(timeout_sec=0.02)
        return list(frames)
    finally:
        _common.stop_process(proc)


def summarise(preset, frames, end_h=5.0):
    """The figures of one run (see the module docstring)."""
    running = [(t, f) for t, f in frames if f.get('state') in ('running', 'finished')]
    if len(running) < 2:
        raise RuntimeError(f'{preset}: the node published no running frames')
    at_end = next((t for t, f in running if float(f['plant_time_h']) >= end_h - 1e-9), None)
    done = next((t for t, f in running if f['state'] == 'finished'), None)
    walls = [float(f['wall_per_frame_s']) for _, f in running]
    span = running[-1][0] - running[0][0]
    return {
        'preset': preset,
        'finished': done is not None,
        'lag_s': (done - at_end) if done is not None and at_end is not None else None,
        'unsettled_frames': sum(f['settled'] != 'true' for _, f in running) / len(running),
        'frame_hz': (len(running) - 1) / span if span > 0 else 0.0,
        'wall_per_frame_median_s': statistics.median(walls),
        'wall_per_frame_max_s': max(walls),
        'frames': len(running),
        'penetrations_end': int(running[-1][1].get('penetrations', '0')),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--presets', default=','.join(PRESETS))
    parser.add_argument('--repeats', type=int, default=1)
    parser.add_argument('--timeout', type=float, default=240.0,
                        help='most seconds one fade may take (default 240)')
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args(argv)

    domain_id = _common.localhost_ros(86)
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from diagnostic_msgs.msg import DiagnosticArray

    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node('live_bench', context=context)
    frames = []

    def on_diagnostics(msg):
        for status in msg.status:
            if status.name == '/asagao':
                frames.append((time.monotonic(), {kv.key: kv.value for kv in status.values}))
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 100)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    env = _common.child_env(domain_id)
    results = []
    try:
        for preset in [p for p in args.presets.split(',') if p]:
            runs = [summarise(preset, run_preset(executor, frames, env, preset, args.timeout))
                    for _ in range(args.repeats)]
            lags = [r['lag_s'] for r in runs if r['lag_s'] is not None]
            r = dict(runs[0])
            r['lag_s'] = statistics.median(lags) if len(lags) == len(runs) else None
            r['unsettled_frames'] = statistics.median(x['unsettled_frames'] for x in runs)
            r['frame_hz'] = statistics.median(x['frame_hz'] for x in runs)
            r['wall_per_frame_median_s'] = statistics.median(
                x['wall_per_frame_median_s'] for x in runs)
            r['wall_per_frame_max_s'] = max(x['wall_per_frame_max_s'] for x in runs)
            results.append(r)
            lag = 'did not finish' if r['lag_s'] is None else f"lag {r['lag_s']:5.1f} s"
            print(f"{preset:9s} {lag}  unsettled frames {100 * r['unsettled_frames']:5.1f} %  "
                  f"{r['frame_hz']:5.2f} Hz  frame wall median "
                  f"{1e3 * r['wall_per_frame_median_s']:5.1f} ms, max "
                  f"{1e3 * r['wall_per_frame_max_s']:5.1f} ms  pen {r['penetrations_end']}",
                  flush=True)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    if args.json:
        print(json.dumps({'results': results, 'repeats': args.repeats}, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
