"""params/*.yaml: ROS 2 form, declared keys only, floats with a decimal point, and a real
``--params-file`` load by the node (subprocess, its own domain) under every node name the
file has a section for (a garden names its flowers' nodes)."""
import glob
import os
import subprocess
import sys
import time

import pytest
import yaml

from asagao_ros import run_all
from asagao_ros.core import parameters as table

# Subprocesses, whole fades or sweeps: out of `make test-fast`.
pytestmark = pytest.mark.slow

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PARAMS_FILES = sorted(glob.glob(os.path.join(REPO, 'params', '*.yaml')))
START_TIMEOUT_S = 60.0
RETRY_S = 10.0  # a lost reply is asked again after this long


def sections(path):
    """{section: parameters} of a ROS 2 parameter file, checking its form."""
    with open(path, encoding='utf-8') as f:
        data = yaml.safe_load(f)
    assert '/**' in data, f'{path}: a "/**" section expected'
    for key, section in data.items():
        assert list(section) == ['ros__parameters'], f'{path}: {key}'
    return {key: section['ros__parameters'] for key, section in data.items()}


def load(path, node=None):
    """What the node ``node`` (fully qualified; None: any other name) gets from the file:
    the "/**" values, overridden by its own section's, as rcl merges them."""
    found = sections(path)
    values = dict(found['/**'])
    for key, section in found.items():
        if node is not None and '/' + key.strip('/') == node:
            values.update(section)
    return values


def test_both_scenes_have_a_file():
    names = {os.path.basename(p) for p in PARAMS_FILES}
    assert {'flower.yaml', 'pillar.yaml', 'garden.yaml'} <= names


@pytest.mark.parametrize('path, node', [(p, n) for p in PARAMS_FILES
                                         for n in run_all.node_names(p)],
                         ids=lambda v: os.path.basename(v) if v.endswith('.yaml') else v)
def test_every_key_is_declared_and_well_typed(path, node):
    values = load(path, node)
    unknown = sorted(set(values) - set(table.PARAMETERS_BY_NAME)
                     - set(table.ROS_BUILTIN_PARAMETERS))
    assert not unknown, f'{os.path.basename(path)}: not parameters of asagao_sim: {unknown}'
    for name, value in values.items():
        spec = table.PARAMETERS_BY_NAME[name]
        if spec.type == table.DOUBLE:
            # PyYAML reads 1 as int and 1e-6 as a string: both mean a missing decimal point,
            # which rcl would load as an integer (a type error for a double parameter).
            assert isinstance(value, float), f'{name}: write {value!r} with a decimal point'
        elif spec.type == table.INTEGER:
            assert isinstance(value, int) and not isinstance(value, bool), name
        elif spec.type == table.BOOL:
            assert isinstance(value, bool), name
        elif spec.type == table.STRING:
            assert isinstance(value, str), name
        assert table.check_value(spec, value) is None, table.check_value(spec, value)


def test_the_scenes_are_the_papers():
    flower = load(os.path.join(REPO, 'params', 'flower.yaml'))
    pillar = load(os.path.join(REPO, 'params', 'pillar.yaml'))
    assert flower['scene'] == 'flower' and pillar['scene'] == 'pillar'
    for values in (flower, pillar):
        assert values['gamma_inner'] == 0.7 and values['gamma_outer'] == 0.05
        assert values['k_pillar_along'] == 500.0 and values['node_mass_kg'] == 5e-6
        assert values['delta_x_m'] == 1e-6 and values['long_step_h'] == 0.5
        assert values['alpha'] == 20.0 and values['gravity_mps2'] == 9.8


@pytest.fixture
def client(ros_env):
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    context = Context()
    rclpy.init(context=context, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    node = rclpy.create_node('params_file_client', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize('path, name', [(p, n) for p in PARAMS_FILES
                                         for n in run_all.node_names(p)],
                         ids=lambda v: os.path.basename(v) if v.endswith('.yaml') else v)
def test_the_node_loads_it(path, name, ros_env, client, tmp_path):
    """--params-file: the node starts under that name (as run_all starts it), holds every
    value meant for it, and warns about no key."""
    from rclpy.parameter import parameter_value_to_python
    from rclpy.parameter_client import AsyncParameterClient
    node, executor = client
    values = load(path, name)
    env = dict(ros_env)
    env['PYTHONPATH'] = REPO + os.pathsep + env.get('PYTHONPATH', '')
    # Paused so the node stays idle.
    cmd = [sys.executable, '-m', 'asagao_ros.simulator_node', '--ros-args',
           '-r', f'__node:={name.rsplit("/", 1)[1]}', '--params-file', path,
           '-p', 'start_paused:=true']
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        params = AsyncParameterClient(node, name)
        deadline = time.monotonic() + START_TIMEOUT_S
        while not params.services_are_ready():
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < deadline, 'the node did not start'
            executor.spin_once(timeout_sec=0.1)
        names = sorted(values)
        # The services appear when the node object exists; it answers once its constructor
        # (scene build, a first Numba compile on a fresh clone) is done and it spins. A reply
        # can still be dropped: Fast DDS gives the reply writer 100 ms to match the client's
        # reply reader, and on a loaded machine discovery takes longer (ros2/ros2#1253,
        # ros2/rmw_fastrtps#842). The read is idempotent, so ask again until the deadline.
        while True:
            future = params.get_parameters(names)
            executor.spin_until_future_complete(
                future, timeout_sec=min(RETRY_S, max(0.1, deadline - time.monotonic())))
            if future.done() or time.monotonic() >= deadline:
                break
        if not future.done():
            proc.terminate()
            err = proc.communicate(timeout=20.0)[1]
            pytest.fail(f'{name} did not answer get_parameters in {START_TIMEOUT_S} s; '
                        f'its stderr ends: {err[-2000:]}')
        got = dict(zip(names, (parameter_value_to_python(v) for v in future.result().values)))
        for name in names:
            assert got[name] == pytest.approx(values[name]) if isinstance(values[name], float) \
                else got[name] == values[name], name
        proc.terminate()
        out, err = proc.communicate(timeout=20.0)
        assert proc.returncode == 0, err
        assert 'ignoring parameter override' not in err, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_an_unknown_key_is_named(ros_env, tmp_path):
    """The guard the real loads rely on: a key the node does not declare is reported."""
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    scene: pillar\n    gama_inner: 0.5\n'
                   '    start_paused: true\n')
    env = dict(ros_env)
    env['PYTHONPATH'] = REPO + os.pathsep + env.get('PYTHONPATH', '')
    proc = subprocess.Popen([sys.executable, '-m', 'asagao_ros.simulator_node', '--ros-args',
                             '--params-file', str(bad)], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        err = ''
        deadline = time.monotonic() + START_TIMEOUT_S
        # The warning is logged before the first frame; then stop the node.
        import selectors
        sel = selectors.DefaultSelector()
        sel.register(proc.stderr, selectors.EVENT_READ)
        while time.monotonic() < deadline and "'gama_inner'" not in err:
            if sel.select(timeout=0.5):
                line = proc.stderr.readline()
                if not line:
                    break
                err += line
        assert "ignoring parameter override 'gama_inner'" in err, err
    finally:
        proc.kill()
        proc.communicate()
