"""Steering latency: how fast asagao_sim answers a parameter set or a service call while
the flower steps.

    python bench/steering.py [--sets 60] [--gap-s 0.1,0.4] [--node-repo PATH] [--json]

Starts ``asagao_sim`` on the default flower (the 5 h Newton fade in 60 s) and, once it
steps, sends requests as Foxglove's Parameters panel and buttons do, one at a time, each
timed from the request to its answer in this process:

* ``set``: ``gamma_inner`` alternating 0.6 / 0.7 (valid values), through the node's
  ``rcl_interfaces/srv/SetParameters`` service, as ``ros2 param set`` does and as
  ``asagao_foxglove`` does for one set from Foxglove's panel (one round trip:
  test/test_bridge_parameters.py);
* ``service``: ``~/step`` (refused while running, answered from the callback) and
  ``~/pause`` true then false (each call timed).

A random wait of ``--gap-s`` between requests lands them at every phase of the node's
frames. Each sample notes whether the long step shown was still relaxing (``settled``
false on the last /diagnostics), i.e. whether the solver was working when it was asked.
Reported: p50 / p95 / max latency [ms] per kind and over all requests, the node's frame
wall times, and that every set took effect (``gamma_inner`` on /diagnostics follows).
Target: p95 <= 100 ms.

``--node-repo`` runs the node of another checkout (e.g. an export of main, for the
before/after comparison on the same machine and load). ROS traffic stays on loopback in
its own domain (ROS_DOMAIN_ID, default 87). The two cores are shared with this process,
and with whatever else runs: the load average is printed with the results.
"""
import argparse
import os
import random
import statistics
import subprocess
import sys
import time

import _common

REPO = _common.REPO
START_TIMEOUT_S = 120.0
CALL_TIMEOUT_S = 10.0


def percentile(values, q):
    """The ``q`` quantile (0..1) of ``values``, nearest rank (no interpolation)."""
    ordered = sorted(values)
    rank = max(1, min(len(ordered), int(-(-q * len(ordered) // 1))))
    return ordered[rank - 1]


def summary_ms(samples):
    """{n, p50_ms, p95_ms, max_ms} of latencies [s]."""
    if not samples:
        return {'n': 0}
    return {'n': len(samples), 'p50_ms': 1e3 * statistics.median(samples),
            'p95_ms': 1e3 * percentile(samples, 0.95), 'max_ms': 1e3 * max(samples)}


class Probe:
    """A client node: the simulator's parameter and service clients, its /diagnostics."""

    def __init__(self, context, node_name):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rcl_interfaces.srv import SetParameters
        from rclpy.executors import SingleThreadedExecutor
        from std_srvs.srv import SetBool, Trigger
        self.node = rclpy.create_node('steering_bench', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.fqn = node_name
        self.frames = []     # /diagnostics values of the simulator, in order
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 100)
        self.set_client = self.node.create_client(SetParameters, f'{node_name}/set_parameters')
        self.step_client = self.node.create_client(Trigger, f'{node_name}/step')
        self.pause_client = self.node.create_client(SetBool, f'{node_name}/pause')

    def _on_diag(self, msg):
        for status in msg.status:
            if status.name == self.fqn:
                self.frames.append({kv.key: kv.value for kv in status.values})

    @property
    def state(self):
        return self.frames[-1] if self.frames else {}

    def spin_for(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=max(0.0, min(0.01, end - time.monotonic())))

    def call(self, client, request):
        """(seconds to the answer, response)."""
        begin = time.perf_counter()
        future = client.call_async(request)
        self.executor.spin_until_future_complete(future, timeout_sec=CALL_TIMEOUT_S)
        if not future.done():
            raise RuntimeError(f'no answer from {client.srv_name} in {CALL_TIMEOUT_S} s')
        return time.perf_counter() - begin, future.result()

    def set_gamma(self, value):
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters
        request = SetParameters.Request(parameters=[Parameter(
            name='gamma_inner', value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                     double_value=value))])
        seconds, response = self.call(self.set_client, request)
        if not response.results[0].successful:
            raise RuntimeError(f'gamma_inner = {value} refused: {response.results[0].reason}')
        return seconds

    def step(self):
        from std_srvs.srv import Trigger
        seconds, response = self.call(self.step_client, Trigger.Request())
        if response.success:
            raise RuntimeError('~/step succeeded while running: ' + response.message)
        return seconds

    def pause(self, paused):
        from std_srvs.srv import SetBool
        seconds, response = self.call(self.pause_client, SetBool.Request(data=paused))
        if not response.success:
            raise RuntimeError('~/pause failed: ' + response.message)
        return seconds


def wait_stepping(probe, proc):
    """Until the node runs, its services answer and a frame did solver work."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f'asagao_sim exited with {proc.returncode}: {proc.stderr.read()}')
        probe.spin_for(0.05)
        ready = all(c.service_is_ready() for c in (probe.set_client,
                                                   probe.step_client, probe.pause_client))
        state = probe.state
        if ready and state.get('state') == 'running' \
                and int(state.get('short_steps_last_frame', 0)) > 0:
            return
    raise RuntimeError('asagao_sim did not start stepping in time')


def run(probe, sets, gap_s, rng):
    """The request sequence; {kind: [(seconds, solver working)]}."""
    samples = {'set': [], 'service': []}
    values = (0.6, 0.7)
    for i in range(sets):
        probe.spin_for(rng.uniform(*gap_s))
        working = probe.state.get('settled') == 'false'
        value = values[i % 2]
        samples['set'].append((probe.set_gamma(value), working))
        if i % 4 == 3:
            probe.spin_for(rng.uniform(*gap_s))
            samples['service'].append((probe.step(), probe.state.get('settled') == 'false'))
        if i % 12 == 11:
            probe.spin_for(rng.uniform(*gap_s))
            working = probe.state.get('settled') == 'false'
            samples['service'].append((probe.pause(True), working))
            samples['service'].append((probe.pause(False), working))
    return samples, values[(sets - 1) % 2]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--sets', type=int, default=60,
                        help='parameter sets (every third as the bridge does it; >= 30)')
    parser.add_argument('--gap-s', default='0.1,0.4',
                        help='random wait between requests, low,high [s]')
    parser.add_argument('--node-repo', default=REPO,
                        help='checkout whose asagao_ros the node runs (default this one)')
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--json', action='store_true', help='print the results as JSON too')
    args = parser.parse_args(argv)
    gap_s = tuple(float(v) for v in args.gap_s.split(','))

    domain_id = _common.localhost_ros(87)
    import rclpy
    from rclpy.context import Context

    node_repo = os.path.abspath(args.node_repo)
    env = _common.child_env(domain_id)
    env['PYTHONPATH'] = node_repo + os.pathsep + env['PYTHONPATH']
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    probe = Probe(context, '/asagao')
    proc = subprocess.Popen([sys.executable, '-m', 'asagao_ros.simulator_node'],
                            cwd=node_repo, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        wait_stepping(probe, proc)
        first_frame = len(probe.frames)
        begin = time.monotonic()
        samples, last_value = run(probe, args.sets, gap_s, random.Random(args.seed))
        span_s = time.monotonic() - begin
        probe.spin_for(0.5)
        frames = probe.frames[first_frame:]
        took_effect = float(probe.state['gamma_inner']) == last_value
        end_state = probe.state.get('state')
    finally:
        _common.stop_process(proc)
        probe.executor.shutdown()
        probe.node.destroy_node()
        rclpy.try_shutdown(context=context)

    everything = [s for kind in ('set', 'service') for s, _ in samples[kind]]
    result = {kind: summary_ms([s for s, _ in pairs]) for kind, pairs in samples.items()}
    result['all (set, service)'] = summary_ms(everything)
    result['set while relaxing'] = summary_ms([s for s, w in samples['set'] if w])
    walls = [float(f['wall_per_frame_s']) for f in frames if f.get('state') == 'running']
    report = {
        'node_repo': node_repo, 'latency': result, 'span_s': span_s,
        'frames': len(frames), 'frame_hz': len(frames) / span_s if span_s else 0.0,
        'frame_wall_p50_ms': 1e3 * statistics.median(walls) if walls else None,
        'frame_wall_max_ms': 1e3 * max(walls) if walls else None,
        'plant_time_h_end': float(frames[-1]['plant_time_h']) if frames else None,
        'last_set_took_effect': took_effect, 'state_at_end': end_state,
        'cpu': _common.cpu_name(), **_common.machine_load()}
    print(f'asagao_sim of {node_repo}: {args.sets} sets in {span_s:.1f} s, '
          f'{report["frame_hz"]:.1f} frames/s, frame wall median '
          f'{report["frame_wall_p50_ms"]:.0f} ms (max {report["frame_wall_max_ms"]:.0f}), '
          f'plant time to {report["plant_time_h_end"]:.3g} h; load '
          f'{report["load_1min"]:.2f} on {report["cores"]} cores')
    for kind, s in result.items():
        if s['n']:
            print(f'{kind:20s} n {s["n"]:3d}  p50 {s["p50_ms"]:6.1f} ms  p95 '
                  f'{s["p95_ms"]:6.1f} ms  max {s["max_ms"]:6.1f} ms')
    print(f'the last set took effect: {took_effect}; state at the end: {end_state}')
    if args.json:
        _common.emit_json(report)
    return 0 if took_effect else 1


if __name__ == '__main__':
    sys.exit(main())
