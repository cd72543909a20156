"""Recordings every reader decodes: spec CDR in renders and live recordings.

The independent reader is ``rosbags`` (its own CDR code, types parsed from the schema text each
file carries, as Foxglove reads them): it rejects a payload with bytes left after the last field
("CDR message size mismatch"), which rclpy's own bytes of a ParameterEvent have. Every message
on every topic must decode with it, and rclpy must read the same bytes to the same message.
"""
import dataclasses
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

from asagao_ros import recording, render
from asagao_ros.marker_encoding import encode_marker, fade_colors, triangle_list_points
from test_recorder_node import START_TIMEOUT_S, kill, recorder_cmd, stop, wait_for
from test_render import START_NS, _run

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SIM_START_TIMEOUT_S = 60.0      # a first start may compile the Numba kernels
CALL_TIMEOUT_S = 10.0


# --------------------------------------------------------------------------------------
# The independent reader and the comparison with rclpy
# --------------------------------------------------------------------------------------

def _typestore(type_name, schema_text):
    store = get_typestore(Stores.EMPTY)     # no built-in types: only what the schema says
    store.register(get_types_from_msg(schema_text, type_name))
    return store


def _rosbags_plain(value):
    """A rosbags message as nested dicts and lists (numbers as Python numbers)."""
    if dataclasses.is_dataclass(value):
        # ROS field names start with a lower-case letter; rosbags also lists the constants
        # (UPPER_CASE) and its '__msgtype__', which are not on the wire.
        return {f.name: _rosbags_plain(getattr(value, f.name))
                for f in dataclasses.fields(value) if f.name[:1].islower()}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, list):
        return [_rosbags_plain(item) for item in value]
    return value


def _rclpy_plain(value):
    """An rclpy message in the same form (byte fields as ints, arrays as lists)."""
    plain = recording._plain(value)

    def lists(item):
        if isinstance(item, dict):
            return {key: lists(v) for key, v in item.items()}
        if isinstance(item, (list, tuple)):
            return [lists(v) for v in item]
        if isinstance(item, bytes):
            return list(item)
        tolist = getattr(item, 'tolist', None)
        return tolist() if tolist is not None else item
    return lists(plain)


def decode_every_message(path):
    """{topic: [rclpy message]} of an MCAP file; fails on any message rosbags rejects or
    that rosbags and rclpy read differently."""
    stores = {}
    by_topic = {}
    with open(path, 'rb') as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            assert channel.message_encoding == 'cdr' and schema.encoding == 'ros2msg'
            if schema.id not in stores:
                stores[schema.id] = _typestore(schema.name, schema.data.decode('utf-8'))
            try:
                theirs = stores[schema.id].deserialize_cdr(message.data, schema.name)
            except SerdeError as err:
                pytest.fail(f'{channel.topic} at {message.log_time}: rosbags: {err}')
            ours = deserialize_message(message.data, recording.message_class(schema.name))
            assert _rclpy_plain(ours) == _rosbags_plain(theirs), channel.topic
            by_topic.setdefault(channel.topic, []).append(ours)
    return by_topic


def _rejected_by_rosbags(type_name, data):
    store = _typestore(type_name, recording.message_definition(type_name))
    try:
        store.deserialize_cdr(data, type_name)
    except SerdeError:
        return True
    return False


# --------------------------------------------------------------------------------------
# SpecCdr
# --------------------------------------------------------------------------------------

def test_rclpy_bytes_of_the_start_event_are_rejected_and_spec_cdr_is_read_by_both():
    event = render._parameter_event(render.parameter_values(None), (1_750_000_000, 5))
    raw = serialize_message(event)
    assert _rejected_by_rosbags('rcl_interfaces/msg/ParameterEvent', raw)   # the bug itself
    cdr = recording.spec_cdr('rcl_interfaces/msg/ParameterEvent')
    assert not cdr.passthrough
    spec = cdr.serialize(event)
    assert len(spec) < len(raw)
    assert not _rejected_by_rosbags('rcl_interfaces/msg/ParameterEvent', spec)
    from rcl_interfaces.msg import ParameterEvent
    assert deserialize_message(spec, ParameterEvent) == event
    assert cdr.normalize(raw) == spec          # from rclpy's bytes: the same result


def _joint_state(frame_id):
    from sensor_msgs.msg import JointState
    msg = JointState()
    msg.header.frame_id = frame_id
    msg.name = ['petal']
    return msg


def _float64_multi_array(frame_id):
    from std_msgs.msg import Float64MultiArray
    msg = Float64MultiArray()
    msg.layout.data_offset = len(frame_id)
    return msg


def _marker(frame_id):
    from geometry_msgs.msg import Point
    from visualization_msgs.msg import Marker
    msg = Marker()
    msg.header.frame_id = frame_id
    msg.ns = frame_id * 3
    msg.text = frame_id
    msg.points = [Point(x=1.0, y=2.0, z=3.0)] * len(frame_id)
    return msg


def _diagnostics(frame_id):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    msg = DiagnosticArray()
    msg.header.frame_id = frame_id
    msg.status = [DiagnosticStatus(level=DiagnosticStatus.WARN, name=frame_id,
                                   values=[KeyValue(key=frame_id, value='v')])]
    return msg


def _imu(frame_id):
    from sensor_msgs.msg import Imu
    msg = Imu()
    msg.header.frame_id = frame_id
    msg.orientation_covariance[4] = 0.25     # a float64[9]: a numpy array in rclpy
    return msg


# (type, builder, whether rclpy's bytes pass through)
CASES = [
    ('visualization_msgs/msg/Marker', _marker, True),
    ('diagnostic_msgs/msg/DiagnosticArray', _diagnostics, True),
    ('sensor_msgs/msg/Imu', _imu, True),
    ('sensor_msgs/msg/JointState', _joint_state, False),          # empty float64[] after
    ('std_msgs/msg/Float64MultiArray', _float64_multi_array, False),  # a count 4 mod 8
]


@pytest.mark.parametrize('type_name,build,passthrough', CASES)
@pytest.mark.parametrize('frame_id', ['', 'a', 'ab', 'abc', 'abcd'])
def test_spec_cdr_passes_rclpy_bytes_through_only_where_they_are_the_specs(
        type_name, build, passthrough, frame_id):
    from mcap_ros2._dynamic import serialize_dynamic
    msg = build(frame_id)
    cdr = recording.spec_cdr(type_name)
    assert cdr.passthrough == passthrough
    raw = serialize_message(msg)
    # The library's encoder is the reference for the layout check's verdict.
    reference = serialize_dynamic(type_name, recording.message_definition(type_name))[
        type_name](recording._plain(msg))
    ours = cdr.normalize(raw)
    if passthrough:
        assert ours is raw and len(raw) == len(reference)
    else:
        assert ours == reference == cdr.serialize(msg)
    assert not _rejected_by_rosbags(type_name, ours)
    assert deserialize_message(ours, type(msg)) == msg


@pytest.mark.parametrize('type_name,build', [(t, b) for t, b, p in CASES if not p])
def test_types_re_encoded_do_go_wrong_in_rclpy(type_name, build):
    # Not only conservative: for these types rclpy's bytes are rejected for some layout.
    assert any(_rejected_by_rosbags(type_name, serialize_message(build(f)))
               for f in ['', 'a', 'ab', 'abc'])


def test_flower_marker_passes_through_at_no_cost():
    from asagao_ros.core import Simulation
    from asagao_ros.core import parameters as table
    sim = Simulation(table.config_from_values(render.parameter_values(None)))
    triangles = sim.topology.triangles
    data = encode_marker(stamp_sec=1, stamp_nanosec=2, frame_id='asagao', ns='flower',
                         marker_id=0, points=triangle_list_points(sim.positions, triangles),
                         colors=fade_colors(sim.node_wilt(), triangles))
    assert len(triangles) >= 2500
    cdr = recording.spec_cdr('visualization_msgs/msg/Marker')
    begin = time.perf_counter()
    for _ in range(100):
        assert cdr.normalize(data) is data
    per_marker = (time.perf_counter() - begin) / 100
    print(f'\nflower Marker ({len(data)} bytes) through SpecCdr: {per_marker * 1e6:.2f} us')
    assert per_marker < 1e-3                   # the live recorder gets 100 ms per frame
    assert not _rejected_by_rosbags('visualization_msgs/msg/Marker', data)


# --------------------------------------------------------------------------------------
# An asagao_render file of the default scene
# --------------------------------------------------------------------------------------

@pytest.mark.slow
def test_render_of_the_default_scene_decodes_on_every_topic(tmp_path, ros_domain_id):
    path = str(tmp_path / 'flower.mcap')
    # The default scene (the whole flower), a short fade with capped long steps.
    result = _run(['-m', 'asagao_ros.render', '--output', path, '--end-hours', '1',
                   '--max-short-steps', '150', '--start-time-ns', str(START_NS),
                   '--no-progress'], ros_domain_id, timeout=240)
    assert result.returncode == 0, result.stderr
    by_topic = decode_every_message(path)
    assert set(by_topic) == {topic for topic, _, _ in render.TOPICS}
    assert len(by_topic['/asagao/flower']) >= 2
    assert len(by_topic['/diagnostics']) == len(by_topic['/asagao/flower'])
    event, = by_topic['/parameter_events']
    assert event.node == '/asagao' and len(event.new_parameters) > 50


# --------------------------------------------------------------------------------------
# A live recording: recorder first, then the simulator, then parameter changes
# --------------------------------------------------------------------------------------

def _start(ros_env, cmd, log):
    """A subprocess whose stderr goes to the file ``log`` (read while it runs)."""
    env = dict(ros_env)
    env['PYTHONPATH'] = REPO + os.pathsep + env.get('PYTHONPATH', '')
    with open(log, 'w') as stream:         # the child keeps its own copy of the descriptor
        return subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                                stderr=stream)


def _many_parameters():
    """A starting node's parameters, of every kind a ParameterValue holds."""
    params = []
    for i in range(12):
        params += [(f'gain_{i}', 0.5 + i), (f'count_{i}', i), (f'label_{i}', 'x' * i),
                   (f'flag_{i}', bool(i % 2)), (f'weights_{i}', [0.25] * (i % 3)),
                   (f'steps_{i}', [i] * (i % 2 + 1)), (f'names_{i}', ['a'] * (i % 2 + 1))]
    return params


@pytest.mark.slow
def test_live_recording_with_a_node_starting_and_parameter_changes_decodes(
        ros_env, tmp_path):
    import rclpy.parameter
    from rcl_interfaces.msg import Parameter, ParameterEvent, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    output = tmp_path / 'live.mcap'
    recorder_log, simulator_log = tmp_path / 'recorder.log', tmp_path / 'simulator.log'
    gammas = [0.65, 0.6, 0.55, 0.5]
    # What a player or a bridge publishes: bytes as rclpy's serialize_message made them.
    forwarded = render._parameter_event(render.parameter_values(None), (1_750_000_000, 0))
    forwarded.node = '/asagao_forwarded'
    assert _rejected_by_rosbags('rcl_interfaces/msg/ParameterEvent',
                                serialize_message(forwarded))
    context = Context()
    rclpy.init(context=context, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    executor = SingleThreadedExecutor(context=context)
    recorder = simulator = late = client_node = None
    try:
        recorder = _start(ros_env, recorder_cmd(output), recorder_log)
        client_node = rclpy.create_node('asagao_cdr_test', context=context)
        executor.add_node(client_node)
        # The recorder subscribes to /parameter_events at once (its own node publishes them).
        forwarder = client_node.create_publisher(ParameterEvent, '/parameter_events', 10)
        wait_for(lambda: forwarder.get_subscription_count() > 0, START_TIMEOUT_S,
                 'the recorder to subscribe to /parameter_events', recorder)
        forwarder.publish(serialize_message(forwarded))

        # The simulator starts while the recorder runs; its topics are discovered mid-run.
        simulator = _start(ros_env, [sys.executable, '-m', 'asagao_ros.simulator_node',
                                     '--ros-args', '-p', 'scene:=pillar'], simulator_log)
        wait_for(lambda: all(f'recording {topic}' in recorder_log.read_text()
                             for topic in ('/asagao/flower', '/diagnostics')),
                 SIM_START_TIMEOUT_S, 'the recorder to find the simulator', simulator)
        setter = client_node.create_client(SetParameters, '/asagao/set_parameters')
        assert setter.wait_for_service(timeout_sec=CALL_TIMEOUT_S)
        # Found by the graph means discovered; matching the simulator's /parameter_events
        # publisher follows within milliseconds on loopback.
        time.sleep(1.0)

        # A node starting with parameters of every kind (rclpy publishes one event per
        # declared parameter), then changing many of them in one event.
        late = rclpy.create_node('asagao_late_node', context=context)
        wait_for(lambda: late._parameter_event_publisher.get_subscription_count() > 0,
                 START_TIMEOUT_S, 'the recorder to match the late node', recorder)
        late.declare_parameters('', _many_parameters())
        result = late.set_parameters_atomically([
            rclpy.parameter.Parameter(name, value=value + 1)
            for name, value in _many_parameters()
            if isinstance(value, int) and not isinstance(value, bool)])
        assert result.successful, result.reason

        for gamma in gammas:
            request = SetParameters.Request(parameters=[Parameter(
                name='gamma_inner', value=ParameterValue(
                    type=ParameterType.PARAMETER_DOUBLE, double_value=gamma))])
            future = setter.call_async(request)
            executor.spin_until_future_complete(future, timeout_sec=CALL_TIMEOUT_S)
            assert future.done() and future.result().results[0].successful, gamma
            time.sleep(0.3)                    # mid-run: frames between the changes
        time.sleep(1.0)
        code, _, _ = stop(simulator, signal.SIGINT)
        assert code == 0, simulator_log.read_text()
        time.sleep(0.5)
        code, _, _ = stop(recorder, signal.SIGINT)
        log = recorder_log.read_text()
        assert code == 0, log
        assert 'Traceback' not in log and 'as received' not in log, log
    finally:
        for proc in (simulator, recorder):
            if proc is not None:
                kill(proc)
        if late is not None:
            late.destroy_node()
        if client_node is not None:
            client_node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)

    by_topic = decode_every_message(output)
    assert len(by_topic['/asagao/flower']) >= 3 and len(by_topic['/diagnostics']) >= 3
    events = by_topic['/parameter_events']
    assert [e for e in events if e.node == '/asagao_forwarded'] == [forwarded]
    late_events = [e for e in events if e.node == '/asagao_late_node']
    declared = {p.name for e in late_events for p in e.new_parameters}
    assert declared >= {name for name, _ in _many_parameters()}
    changed_at_once = [e for e in late_events if len(e.changed_parameters) > 1]
    assert len(changed_at_once) == 1 and len(changed_at_once[0].changed_parameters) == 12
    changed = [p.value.double_value for e in events if e.node == '/asagao'
               for p in e.changed_parameters if p.name == 'gamma_inner']
    assert changed == gammas
