"""Start-up time of asagao_sim: process start to the first Marker on ~/flower.

    python bench/startup.py [--scene flower|pillar] [--repeats N] [--json]

A *first* start runs with an empty Numba cache (a fresh NUMBA_CACHE_DIR, so every kernel
compiles) and an empty bloom cache (a fresh ASAGAO_CACHE_DIR, where the core keeps bent
pillars); a *second* start reuses both directories, as every later start of an installed
node does. Each round makes fresh directories, does one first and one second start, and
the medians over rounds are printed (and written as JSON with --json).

The time is measured here, in the subscribing process: from just before ``Popen`` to the
arrival of the first Marker (transient local, so it cannot be missed). It includes the
Python and rclpy imports, the kernel compilation or cache load, building the scene, and
DDS discovery. ROS traffic stays on loopback in its own domain (ROS_DOMAIN_ID, default 85).
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

TIMEOUT_S = 600.0


def first_marker_s(executor, received, env, scene):
    """Seconds from process start to the first Marker; the process is then stopped."""
    import signal
    received.clear()
    cmd = [sys.executable, '-m', 'asagao_ros.simulator_node', '--ros-args',
           '-p', f'scene:={scene}', '-p', 'start_paused:=true']
    begin = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        while not received:
            if proc.poll() is not None:
                raise RuntimeError(f'asagao_sim exited with {proc.returncode}: '
                                   f'{proc.stderr.read()}')
            if time.perf_counter() - begin > TIMEOUT_S:
                raise RuntimeError(f'no Marker within {TIMEOUT_S:g} s')
            executor.spin_once(timeout_sec=0.01)
        elapsed = received[0] - begin
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30.0)
        return elapsed
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--scene', default='flower', choices=('flower', 'pillar'))
    parser.add_argument('--repeats', type=int, default=3,
                        help='rounds of (first, second) start (default 3)')
    parser.add_argument('--json', metavar='PATH', nargs='?', const='-',
                        help='also write the results as JSON (to stdout with no PATH)')
    args = parser.parse_args(argv)

    os.environ.setdefault('ROS_DOMAIN_ID', '85')
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from visualization_msgs.msg import Marker
    from asagao_ros.simulator_node import FLOWER_QOS

    context = Context()
    rclpy.init(context=context, domain_id=int(os.environ['ROS_DOMAIN_ID']))
    node = rclpy.create_node('startup_bench', context=context)
    received = []
    node.create_subscription(Marker, '/asagao/flower',
                             lambda data: received.append(time.perf_counter()),
                             FLOWER_QOS, raw=True)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)

    first, second = [], []
    try:
        for round_index in range(args.repeats):
            with tempfile.TemporaryDirectory(prefix='asagao-startup-') as cache:
                env = dict(os.environ)
                env['PYTHONPATH'] = REPO + os.pathsep + env.get('PYTHONPATH', '')
                env['NUMBA_CACHE_DIR'] = os.path.join(cache, 'numba')
                env['ASAGAO_CACHE_DIR'] = os.path.join(cache, 'asagao')
                first.append(first_marker_s(executor, received, env, args.scene))
                second.append(first_marker_s(executor, received, env, args.scene))
            print(f'round {round_index + 1}: first start {first[-1]:.2f} s, '
                  f'second start {second[-1]:.2f} s', file=sys.stderr, flush=True)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)

    result = {
        'scene': args.scene,
        'repeats': args.repeats,
        'first_start_s': {'median': statistics.median(first), 'all': first},
        'second_start_s': {'median': statistics.median(second), 'all': second},
        'measured': 'process start to the first ~/flower Marker received',
        'python': sys.version.split()[0],
        'cpu_count': os.cpu_count(),
    }
    print(f'asagao_sim start-up ({args.scene}, median of {args.repeats}): first start '
          f'(empty caches) {result["first_start_s"]["median"]:.2f} s, second start '
          f'{result["second_start_s"]["median"]:.2f} s')
    if args.json:
        text = json.dumps(result, indent=2)
        if args.json == '-':
            print(text)
        else:
            with open(args.json, 'w', encoding='utf-8') as f:
                f.write(text + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
