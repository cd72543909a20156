"""What the benches share: the repository's paths, the environment of a child process,
scene and preset loading, where results go, JSON output and the median of repeats.

Imported by the scripts of ``bench/`` (``import _common``: a script's own folder is first
on ``sys.path``); importing it puts the repository first on ``sys.path`` too, so the
scripts run from a plain clone without an install.

Where results go: a full run writes its page and figures into ``msg_docs/`` (unless
``--no-write``); a ``--quick`` run writes them into ``build/bench-quick/`` (same names),
and into ``msg_docs/`` only with ``--write``, so a quick check can never replace the
committed results of a full one.
"""
import json
import os
import statistics
import sys
import time

BENCH = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(BENCH)
MSG_DOCS = os.path.join(REPO, 'msg_docs')
SCRATCH = os.path.join(REPO, 'build', 'bench-quick')

if REPO not in sys.path:
    sys.path.insert(0, REPO)

from asagao_ros.sweep import cpu_name  # noqa: E402,F401  (the benches' tables name the CPU)


def child_env(ros_domain_id=None, **extra):
    """The environment of a child process running this checkout: PYTHONPATH starts with
    the repository, DDS discovery stays on loopback, and ROS_DOMAIN_ID is
    ``ros_domain_id`` when given (else the caller's)."""
    env = dict(os.environ)
    env['PYTHONPATH'] = REPO + os.pathsep + env.get('PYTHONPATH', '')
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if ros_domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(ros_domain_id)
    env.update({k: str(v) for k, v in extra.items()})
    return env


def localhost_ros(default_domain_id):
    """Keep this process's DDS on loopback, on ``default_domain_id`` unless the caller
    chose a domain; returns the domain id."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('ROS_DOMAIN_ID', str(default_domain_id))
    return int(os.environ['ROS_DOMAIN_ID'])


def params_path(name):
    """``params/<name>.yaml`` of this checkout."""
    return os.path.join(REPO, 'params', f'{name}.yaml')


def preset_values(name):
    """``{key: value}`` of the ``/**`` section of ``params/<name>.yaml``."""
    import yaml
    with open(params_path(name), encoding='utf-8') as f:
        return yaml.safe_load(f)['/**']['ros__parameters']


def scene_config(scene=None, params_file=None, **overrides):
    """A SimConfig: the defaults, or a ROS 2 params file's (checked as the node checks
    them), with ``scene`` and ``overrides`` applied."""
    from asagao_ros.core import parameters
    from asagao_ros.core.simulation import SimConfig
    cfg = SimConfig()
    if params_file:
        from asagao_ros.render import load_params
        cfg = parameters.config_from_values(load_params(params_file))
    if scene is not None:
        overrides['scene'] = scene
    return cfg.replace(**overrides)


def add_output_arguments(parser, what):
    """``--write`` / ``--no-write`` for a bench that writes ``what`` (e.g.
    'msg_docs/tradeoff.md and msg_docs/img/tradeoff.png')."""
    parser.add_argument('--write', action='store_true',
                        help=f'write {what} even with --quick (a quick run writes into '
                             'build/bench-quick/ otherwise)')
    parser.add_argument('--no-write', action='store_true', help=f'do not write {what}')
    return parser


def output_path(relative, *, quick, write=False):
    """Where a result named ``relative`` (a path under msg_docs/, e.g. 'img/x.png') goes:
    ``msg_docs/`` for a full run or with ``write``, ``build/bench-quick/`` for a quick
    one."""
    root = MSG_DOCS if write or not quick else SCRATCH
    return os.path.join(root, relative)


def emit_json(document, stream=None):
    """Print ``document`` as indented JSON (numpy arrays and scalars as plain values)."""
    stream = sys.stdout if stream is None else stream
    json.dump(document, stream, indent=1, default=_jsonable)
    stream.write('\n')
    stream.flush()


def _jsonable(value):
    if hasattr(value, 'tolist'):
        return value.tolist()
    raise TypeError(f'not JSON-able: {type(value).__name__}')


def median_of_repeats(function, repeats):
    """Call ``function()`` ``repeats`` times; returns (median wall time [s], all times,
    the last return value)."""
    walls, value = [], None
    for _ in range(max(1, int(repeats))):
        start = time.perf_counter()
        value = function()
        walls.append(time.perf_counter() - start)
    return statistics.median(walls), walls, value


def machine_load():
    """The 1-minute load average and the core count: how busy the machine was."""
    return {'load_1min': os.getloadavg()[0], 'cores': os.cpu_count()}


def stop_process(proc, timeout_s=30.0):
    """End a node the bench started: SIGINT (its own clean shutdown), then SIGKILL if it
    is still alive after ``timeout_s`` [s]; nothing if it has exited."""
    import signal
    import subprocess
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
