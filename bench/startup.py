"""Start-up time of asagao_sim: process start to the first Marker on ~/flower.

    python bench/startup.py [--scene flower|pillar] [--repeats N] [--run-all] [--json]

Three starts a round, side by side:

* *first* (cold): an empty Numba cache (a fresh NUMBA_CACHE_DIR, so every kernel
  compiles) and an empty bloom cache (a fresh ASAGAO_CACHE_DIR, where the core keeps bent
  pillars), as a clone without the set-up's warm-up would start;
* *second* (warm): the same directories again, as every later start does;
* *after set-up*: other fresh directories, first warmed the way ``make venv`` warms
  (``python -m asagao_ros.core.warmup --params-file params/flower.yaml``, timed apart),
  then the node's first start: what a user gets on the first ``make run``.

``--run-all`` starts what ``make run`` starts instead of the node alone:
``python -m asagao_ros.run_all --params-file params/<scene>.yaml`` (recorder, simulator and
Foxglove bridge, the bridge on ports 18765/18766 so that it cannot meet a running one).

The starts run a snapshot of the package taken when the bench begins (``asagao_ros/``
and ``params/`` copied to a temporary folder): an edit to the working tree during the bench
would otherwise change the core's source digest and drop the cache between two starts.

Each start also counts the Numba index files it wrote (kernels it had to compile): the
after-set-up start must write none. The medians over rounds and the ratios of the medians
are printed (and written as JSON with --json).

The time is measured here, in the subscribing process: from just before ``Popen`` to the
arrival of the first Marker (transient local, so it cannot be missed). It includes the
Python and rclpy imports, the kernel compilation or cache load, building the scene, and
DDS discovery. ROS traffic stays on loopback in its own domain (ROS_DOMAIN_ID, default 85).
"""
import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

import _common  # noqa: E402  (bench/ is on the path of a script run from it)

TIMEOUT_S = 600.0


def _index_files(folder):
    """{path: mtime_ns} of the Numba cache index files under ``folder``."""
    found = {}
    for root, _, files in os.walk(folder):
        for name in files:
            if name.endswith('.nbi'):
                path = os.path.join(root, name)
                found[path] = os.stat(path).st_mtime_ns
    return found


def warm_up_s(env, root):
    """Seconds of the set-up's warm-up (the Makefile's command) in ``env``'s caches, for
    the package in ``root``."""
    cmd = [sys.executable, '-m', 'asagao_ros.core.warmup', '--quiet',
           '--params-file', os.path.join(root, 'params', 'flower.yaml')]
    begin = time.perf_counter()
    subprocess.run(cmd, cwd=root, env=env, check=True, stdout=subprocess.DEVNULL,
                   timeout=TIMEOUT_S)
    return time.perf_counter() - begin


def timed_start(executor, received, env, cmd, root):
    """(seconds to the first Marker, Numba index files written by that start)."""
    before = _index_files(env['NUMBA_CACHE_DIR'])
    elapsed = first_marker_s(executor, received, env, cmd, root)
    after = _index_files(env['NUMBA_CACHE_DIR'])
    return elapsed, sum(1 for path, mtime in after.items() if before.get(path) != mtime)


def snapshot(folder):
    """Copy the package and its params files into ``folder``; returns ``folder``."""
    ignore = shutil.ignore_patterns('__pycache__', '*.pyc')
    for name in ('asagao_ros', 'params'):
        shutil.copytree(os.path.join(REPO, name), os.path.join(folder, name), ignore=ignore)
    return folder


def start_command(scene, run_all, output, root):
    """The command line of one start: the node alone (paused), or ``make run``'s
    recording to ``output``."""
    if run_all:
        return [sys.executable, '-m', 'asagao_ros.run_all',
                '--params-file', os.path.join(root, 'params', f'{scene}.yaml'),
                '--output', output,
                '--foxglove-port', '18765', '--foxglove-legacy-port', '18766']
    return [sys.executable, '-m', 'asagao_ros.simulator_node', '--ros-args',
            '-p', f'scene:={scene}', '-p', 'start_paused:=true']


def first_marker_s(executor, received, env, cmd, root):
    """Seconds from process start to the first Marker; the process is then stopped."""
    received.clear()
    begin = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=root, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        while not received:
            if proc.poll() is not None:
                raise RuntimeError(f'asagao_sim exited with {proc.returncode}: '
                                   f'{proc.stderr.read()}')
            if time.perf_counter() - begin > TIMEOUT_S:
                raise RuntimeError(f'no Marker within {TIMEOUT_S:g} s')
            executor.spin_once(timeout_sec=0.01)
        return received[0] - begin
    finally:
        # The start is measured: a node slow to shut down is ended, not a failed round.
        _common.stop_process(proc)


def start_round(executor, received, args, root, times, compiled, warm_ups):
    """One round: the first, second and after-set-up starts of the package in ``root``,
    each time and compile count appended to ``times`` / ``compiled``."""
    with tempfile.TemporaryDirectory(prefix='asagao-startup-') as cache:
        env = dict(os.environ)
        env['PYTHONPATH'] = root + os.pathsep + env.get('PYTHONPATH', '')
        for case in times:
            # first and second share one pair of caches, after_setup has its own.
            own = 'setup' if case == 'after_setup' else 'plain'
            env['NUMBA_CACHE_DIR'] = os.path.join(cache, own, 'numba')
            env['ASAGAO_CACHE_DIR'] = os.path.join(cache, own, 'asagao')
            if case == 'after_setup':
                warm_ups.append(warm_up_s(env, root))
            cmd = start_command(args.scene, args.run_all,
                                os.path.join(cache, f'{case}.mcap'), root)
            elapsed, count = timed_start(executor, received, env, cmd, root)
            times[case].append(elapsed)
            compiled[case].append(count)
    print(f'round {len(warm_ups)}: first start {times["first"][-1]:.2f} s '
          f'({compiled["first"][-1]} kernels compiled), second start '
          f'{times["second"][-1]:.2f} s ({compiled["second"][-1]}), after set-up (warm-up '
          f'{warm_ups[-1]:.1f} s) {times["after_setup"][-1]:.2f} s '
          f'({compiled["after_setup"][-1]} compiled)', file=sys.stderr, flush=True)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--scene', default='flower', choices=('flower', 'pillar'))
    parser.add_argument('--repeats', type=int, default=3,
                        help='rounds of (first, second, after set-up) starts (default 3)')
    parser.add_argument('--run-all', action='store_true',
                        help="time make run's processes (run_all) instead of the node alone")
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

    cases = ('first', 'second', 'after_setup')
    times = {case: [] for case in cases}
    compiled = {case: [] for case in cases}
    warm_ups = []
    try:
        with tempfile.TemporaryDirectory(prefix='asagao-startup-src-') as source:
            root = snapshot(source)
            for _ in range(args.repeats):
                start_round(executor, received, args, root, times, compiled, warm_ups)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)

    median = {case: statistics.median(times[case]) for case in cases}
    result = {
        'scene': args.scene,
        'started': 'run_all (make run)' if args.run_all else 'asagao_sim, paused',
        'repeats': args.repeats,
        **{f'{case}_start_s': {'median': median[case], 'all': times[case]}
           for case in cases},
        'kernels_compiled': compiled,
        'warm_up_s': {'median': statistics.median(warm_ups), 'all': warm_ups},
        'ratio_first_to_after_setup': median['first'] / median['after_setup'],
        'ratio_after_setup_to_second': median['after_setup'] / median['second'],
        'measured': 'process start to the first ~/flower Marker received',
        'python': sys.version.split()[0],
        'cpu_count': os.cpu_count(),
    }
    what = 'make run (run_all)' if args.run_all else 'asagao_sim'
    print(f'{what} start-up ({args.scene}, median of {args.repeats}): first start '
          f'(empty caches) {median["first"]:.2f} s, second start {median["second"]:.2f} s, '
          f'first start after set-up {median["after_setup"]:.2f} s '
          f'(warm-up {result["warm_up_s"]["median"]:.1f} s, '
          f'{max(compiled["after_setup"])} kernels left to compile); first / after set-up '
          f'{result["ratio_first_to_after_setup"]:.1f}x, after set-up / second '
          f'{result["ratio_after_setup_to_second"]:.2f}x')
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
