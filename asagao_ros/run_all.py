"""``make run``: the live simulator and the MCAP recorder, started and stopped together.

    python -m asagao_ros.run_all [--params-file FILE] [--output PATH] [--duration S]
                                 [--param NAME:=VALUE ...]

Starts ``python -m asagao_ros.recorder_node`` and ``python -m asagao_ros.simulator_node``
as two child processes (no ros2 launch needed), with ``ROS_AUTOMATIC_DISCOVERY_RANGE``
(LOCALHOST unless the caller set it) and ``ROS_DOMAIN_ID`` (the caller's) passed on. The
simulator holds the bloom until the recorder subscribes, so the file has the whole fade,
and exits by itself once the fade is finished; then the recorder is stopped and the file
closed. Ctrl-C (SIGINT) or SIGTERM stops both the same way; the exit code is 0 when both
children ended cleanly.
"""
import argparse
import os
import signal
import subprocess
import sys
import time

from asagao_ros import recording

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
    return parser.parse_args(argv)


def child_env(base=None):
    """The children's environment: loopback discovery unless chosen, the caller's domain."""
    env = dict(os.environ if base is None else base)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


def simulator_command(params_file=None, params=()):
    """The simulator child's command line."""
    cmd = [sys.executable, '-m', 'asagao_ros.simulator_node', '--ros-args']
    if params_file:
        cmd += ['--params-file', params_file]
    # After the file, so these win.
    cmd += ['-p', 'exit_on_finish:=true', '-p', f'wait_for_subscriber_s:={_WAIT_FOR_RECORDER_S}']
    for param in params:
        cmd += ['-p', param]
    return cmd


def recorder_command(output):
    """The recorder child's command line."""
    return [sys.executable, '-m', 'asagao_ros.recorder_node', '--ros-args',
            '-p', f'output:={output}']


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
    except OSError as err:
        print(f'run_all: error: {err}', file=sys.stderr)
        return 2

    stop = []
    previous = {}

    def request_stop(signum, frame):
        stop.append(signum)
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        previous[signum] = signal.signal(signum, request_stop)

    env = child_env()
    recorder = _spawn(recorder_command(output), env)
    simulator = _spawn(simulator_command(args.params_file, args.param), env)
    domain = env.get('ROS_DOMAIN_ID', '0')
    print(f'run_all: recording to {output}\n'
          f'run_all: live: /asagao/flower (visualization_msgs/Marker, frame \'asagao\') and '
          f'/diagnostics on ROS_DOMAIN_ID {domain}, '
          f'{env["ROS_AUTOMATIC_DISCOVERY_RANGE"]}\n'
          'run_all: to watch: open the MCAP in Foxglove (File > Open local file) once it is '
          'closed, or live with RViz (fixed frame \'asagao\', Marker display on '
          '/asagao/flower) or foxglove_bridge on the same domain\n'
          'run_all: Ctrl-C stops both; otherwise they stop when the fade is finished',
          flush=True)

    deadline = time.monotonic() + args.duration if args.duration > 0 else None
    reason = None
    try:
        while reason is None:
            if stop:
                reason = f'signal {signal.Signals(stop[0]).name}'
            elif simulator.poll() is not None:
                reason = ('the fade is finished' if simulator.returncode == 0
                          else f'the simulator exited with {simulator.returncode}')
            elif recorder.poll() is not None:
                reason = f'the recorder exited with {recorder.returncode}'
            elif deadline is not None and time.monotonic() >= deadline:
                reason = f'{args.duration:g} s passed'
            else:
                time.sleep(0.1)
        print(f'run_all: stopping ({reason})', flush=True)
    finally:
        sim_code = _stop(simulator, 'the simulator')
        rec_code = _stop(recorder, 'the recorder')
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    print(f'run_all: wrote {output}', flush=True)
    return 0 if sim_code == 0 and rec_code == 0 else 1


if __name__ == '__main__':
    sys.exit(main())
