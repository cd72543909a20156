"""``make run``: the live simulator, the MCAP recorder and the Foxglove bridge, together.

    python -m asagao_ros.run_all [--params-file FILE] [--output PATH] [--duration S]
                                 [--param NAME:=VALUE ...] [--no-foxglove]
                                 [--foxglove-port P] [--foxglove-legacy-port P]

Starts ``python -m asagao_ros.recorder_node``, ``python -m asagao_ros.simulator_node`` and
``python -m asagao_ros.foxglove_bridge`` (unless ``--no-foxglove``; it prints the URL to
open, ws://127.0.0.1:8765 for Foxglove, ws://127.0.0.1:8766 for Lichtblick / Foxglove
Studio 1.x) as child processes (no ros2 launch needed), with ``ROS_AUTOMATIC_DISCOVERY_RANGE``
(LOCALHOST unless the caller set it) and ``ROS_DOMAIN_ID`` (the caller's) passed on. The
simulator holds the bloom until the recorder subscribes, so the file has the whole fade,
and exits by itself once the fade is finished; then the bridge and the recorder are stopped
and the file closed. Ctrl-C (SIGINT) or SIGTERM stops them all the same way; the exit code
is 0 when every child ended cleanly. The bridge subscribes to the flower only while a
Foxglove client watches it, so it never stands in for the recorder the simulator waits
for. A bridge that cannot start (its port taken, say) is reported and the run goes on
without it: the recording does not need it.

A garden (``params/garden.yaml``): a parameter file whose sections name nodes
(``/asagao_a:`` beside ``/**:``) starts one simulator per named node, each under that
name (so on ``/<name>/flower``), and the recorder records every flower topic. The run ends
when every simulator has finished.
"""
import argparse
import os
import signal
import subprocess
import sys
import time

import yaml

from asagao_ros import recording, topics

# How long each child may take to shut down after SIGINT before it is killed [s].
_STOP_TIMEOUT_S = 20.0
# How long the simulator waits for the recorder's subscription before starting anyway [s].
_WAIT_FOR_RECORDER_S = 30.0


def _parse(argv):
    parser = argparse.ArgumentParser(
        prog='python -m asagao_ros.run_all',
        description='Run the asagao simulator and record it to MCAP until the fade ends.')
    parser.add_argument('--params-file', help='ROS 2 parameter file for the simulator '
                        '(e.g. params/flower.yaml)')
    parser.add_argument('--output', help='MCAP file to write '
                        '(default recordings/asagao-YYYYmmdd-HHMMSS.mcap)')
    parser.add_argument('--duration', type=float, default=0.0,
                        help='stop after this many seconds (default 0: when the fade ends)')
    parser.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE',
                        help='extra simulator parameter, as ros2 run -p takes it')
    parser.add_argument('--no-foxglove', action='store_true',
                        help='do not start the Foxglove bridge (asagao_foxglove)')
    parser.add_argument('--foxglove-port', type=int, default=topics.FOXGLOVE_PORT,
                        help=f'the bridge\'s {topics.FOXGLOVE_SUBPROTOCOL} port, for '
                        'Foxglove (default %(default)s)')
    parser.add_argument('--foxglove-legacy-port', type=int,
                        default=topics.FOXGLOVE_LEGACY_PORT,
                        help=f'the bridge\'s {topics.FOXGLOVE_LEGACY_SUBPROTOCOL} port, for '
                        'Lichtblick / Foxglove Studio 1.x (default %(default)s; -1 = none)')
    return parser.parse_args(argv)


def child_env(base=None):
    """The children's environment: loopback discovery unless chosen, the caller's domain."""
    env = dict(os.environ if base is None else base)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


def node_names(params_file):
    """Fully qualified names of the nodes a ROS 2 parameter file has sections for
    (``/name`` or ``/ns/name``), in file order; ``['/asagao']`` when it has only wildcard
    sections (or no file). Raises ValueError naming a section that is not a node name."""
    if not params_file:
        return [topics.NODE_NAME]
    with open(params_file, encoding='utf-8') as f:
        data = yaml.safe_load(f) or {}
    names = []
    for key in data:
        if '*' in key:
            continue
        name = '/' + key.strip('/')
        if not all(part.isidentifier() for part in name[1:].split('/')):
            raise ValueError(f'{params_file}: section {key!r} is not a node name')
        names.append(name)
    return names or [topics.NODE_NAME]


def simulator_command(params_file=None, params=(), node=topics.NODE_NAME):
    """The simulator child's command line, for the node ``node`` (fully qualified)."""
    cmd = [sys.executable, '-m', 'asagao_ros.simulator_node', '--ros-args']
    namespace, _, name = node.rpartition('/')
    if node != topics.NODE_NAME:
        cmd += ['-r', f'__node:={name}'] + (['-r', f'__ns:={namespace}'] if namespace else [])
    if params_file:
        cmd += ['--params-file', params_file]
    # After the file, so these win.
    cmd += ['-p', 'exit_on_finish:=true', '-p', f'wait_for_subscriber_s:={_WAIT_FOR_RECORDER_S}']
    for param in params:
        cmd += ['-p', param]
    return cmd


def recorder_command(output, recorded=None):
    """The recorder child's command line; the topics ``recorded`` default the recorder's
    own."""
    cmd = [sys.executable, '-m', 'asagao_ros.recorder_node', '--ros-args',
           '-p', f'output:={output}']
    if recorded:
        cmd += ['-p', 'topics:=[' + ','.join(f"'{t}'" for t in recorded) + ']']
    return cmd


def bridge_command(nodes, port=topics.FOXGLOVE_PORT,
                   legacy_port=topics.FOXGLOVE_LEGACY_PORT):
    """The Foxglove bridge child's command line, bridging the simulator nodes ``nodes``."""
    cmd = [sys.executable, '-m', 'asagao_ros.foxglove_bridge', '--port', str(port),
           '--legacy-port', str(legacy_port)]
    for node in nodes:
        cmd += ['--node', node]
    return cmd


def _die_with_parent():
    """In the child before exec: get SIGTERM if run_all itself is killed (Linux)."""
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)    # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # elsewhere a killed run_all leaves the children to be stopped by hand


def _spawn(cmd, env):
    # Own process group: a Ctrl-C in the terminal reaches only run_all, which then stops
    # the children in order (simulator first, so the recorder gets its last frame).
    preexec = _die_with_parent if sys.platform.startswith('linux') else None
    return subprocess.Popen(cmd, env=env, process_group=0, preexec_fn=preexec)


def _stop(proc, name):
    """SIGINT, wait, kill if it hangs; returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=_STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            print(f'run_all: {name} did not stop in {_STOP_TIMEOUT_S:g} s; killing it',
                  file=sys.stderr)
            proc.kill()
            proc.wait()
    return proc.returncode


def main(argv=None):
    """Run both children until the fade ends, --duration passes or a signal; exit code."""
    args = _parse(sys.argv[1:] if argv is None else argv)
    if args.params_file and not os.path.isfile(args.params_file):
        print(f'run_all: error: no parameter file {args.params_file!r}', file=sys.stderr)
        return 2
    try:
        output = recording.check_writable(args.output or recording.default_output_path())
        nodes = node_names(args.params_file)
    except (OSError, ValueError, yaml.YAMLError) as err:
        print(f'run_all: error: {err}', file=sys.stderr)
        return 2
    flower_topics = [topics.resolve(topics.FLOWER, node) for node in nodes]

    stop = []
    previous = {}

    def request_stop(signum, frame):
        stop.append(signum)
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        previous[signum] = signal.signal(signum, request_stop)

    env = child_env()
    recorded = None if nodes == [topics.NODE_NAME] else \
        flower_topics + [topics.DIAGNOSTICS, topics.PARAMETER_EVENTS]
    recorder = _spawn(recorder_command(output, recorded), env)
    simulators = [_spawn(simulator_command(args.params_file, args.param, node), env)
                  for node in nodes]
    bridge = None
    if not args.no_foxglove:
        bridge = _spawn(bridge_command(nodes, args.foxglove_port, args.foxglove_legacy_port),
                        env)
    domain = env.get('ROS_DOMAIN_ID', '0')
    host = topics.FOXGLOVE_HOST
    if bridge is not None:
        watch = (f'run_all: Open Foxglove: ws://{host}:{args.foxglove_port} (layout '
                 'msg_docs/foxglove-live-layout.json)'
                 + (f'; Lichtblick / Foxglove Studio 1.x: ws://{host}:'
                    f'{args.foxglove_legacy_port}' if args.foxglove_legacy_port >= 0 else '')
                 + '\n')
    else:
        watch = ''
    print(f'run_all: recording to {output}\n'
          f'run_all: live: {", ".join(flower_topics)} (visualization_msgs/Marker) and '
          f'/diagnostics on ROS_DOMAIN_ID {domain}, '
          f'{env["ROS_AUTOMATIC_DISCOVERY_RANGE"]}\n'
          + watch +
          'run_all: afterwards: open the MCAP in Foxglove (File > Open local file) once it is '
          'closed; live also with RViz (fixed frame as the frame_id parameter, default '
          '\'asagao\'; a Marker display per flower topic)\n'
          'run_all: Ctrl-C stops everything; otherwise it stops when the fade is finished',
          flush=True)

    deadline = time.monotonic() + args.duration if args.duration > 0 else None
    reason = None
    try:
        while reason is None:
            if stop:
                reason = f'signal {signal.Signals(stop[0]).name}'
            elif any(sim.poll() not in (None, 0) for sim in simulators):
                code = next(sim.returncode for sim in simulators if sim.poll() not in (None, 0))
                reason = f'a simulator exited with {code}'
            elif all(sim.poll() == 0 for sim in simulators):
                reason = 'the fade is finished'
            elif recorder.poll() is not None:
                reason = f'the recorder exited with {recorder.returncode}'
            elif deadline is not None and time.monotonic() >= deadline:
                reason = f'{args.duration:g} s passed'
            else:
                if bridge is not None and bridge.poll() is not None:
                    # Watching live is optional; the recording goes on without it.
                    print(f'run_all: the Foxglove bridge exited with {bridge.returncode} '
                          '(its reason above); the run goes on without it', file=sys.stderr,
                          flush=True)
                    bridge = None
                time.sleep(0.1)
        print(f'run_all: stopping ({reason})', flush=True)
    finally:
        sim_codes = [_stop(sim, f'the simulator {node}')
                     for sim, node in zip(simulators, nodes)]
        # A bridge that died early was reported and dropped; one still running must stop
        # cleanly like the others.
        bridge_code = _stop(bridge, 'the Foxglove bridge') if bridge is not None else 0
        rec_code = _stop(recorder, 'the recorder')
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    print(f'run_all: wrote {output}', flush=True)
    return 0 if all(code == 0 for code in sim_codes) and rec_code == 0 \
        and bridge_code == 0 else 1


if __name__ == '__main__':
    sys.exit(main())
