"""The asagao_recorder node with real ROS: a recorder subprocess and an in-process publisher.

The publisher runs in a private rclpy Context on the recorder's domain (from ``ros_env``), so
nothing else on the machine, or in other tests, is seen. Every wait is bounded and every
subprocess is killed in ``finally``.
"""
import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

START_TIMEOUT_S = 30.0
EXIT_TIMEOUT_S = 20.0


def recorder_cmd(output, **params):
    cmd = [sys.executable, '-m', 'asagao_ros.recorder_node', '--ros-args',
           '-p', f'output:={output}']
    for name, value in params.items():
        cmd += ['-p', f'{name}:={value}']
    return cmd


def start_recorder(ros_env, output, **params):
    env = dict(ros_env)
    env['PYTHONPATH'] = REPO + os.pathsep + env.get('PYTHONPATH', '')
    return subprocess.Popen(recorder_cmd(output, **params), cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def stop(proc, sig=signal.SIGINT):
    """Send ``sig`` and wait (bounded); return (returncode, stdout, stderr)."""
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=EXIT_TIMEOUT_S)
    return proc.returncode, out, err


def kill(proc):
    if proc.poll() is None:
        proc.kill()
        try:
            proc.communicate(timeout=EXIT_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            pass


def wait_for(predicate, timeout, what, proc=None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        if proc is not None and proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f'recorder exited early ({proc.returncode}) waiting for {what}:\n{err}')
        time.sleep(0.05)
    pytest.fail(f'timed out after {timeout}s waiting for {what}')


@pytest.fixture
def publisher_node(ros_env):
    """A node in a private Context on the recorder's domain."""
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    node = rclpy.create_node('asagao_test_publisher', context=context)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def latched_qos(depth=1):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def make_marker(i, text=''):
    from visualization_msgs.msg import Marker
    marker = Marker()
    marker.header.frame_id = 'asagao'
    marker.header.stamp.sec = 1_700_000_000 + i
    marker.header.stamp.nanosec = 1000 + i
    marker.ns = 'petal'
    marker.id = i
    marker.type = Marker.TRIANGLE_LIST
    marker.pose.orientation.w = 1.0
    marker.scale.x = marker.scale.y = marker.scale.z = 1.0
    marker.color.r, marker.color.a = 0.75, 1.0  # exact in float32
    marker.text = text
    return marker


def make_diagnostics(i):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    array = DiagnosticArray()
    array.header.stamp.sec = 1_800_000_000 + i
    status = DiagnosticStatus(level=DiagnosticStatus.OK, name='asagao: fade',
                              message=f'step {i}', hardware_id='sim')
    status.values.append(KeyValue(key='step', value=str(i)))
    array.status.append(status)
    return array


def read_all(path):
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        metadata = list(reader.iter_metadata())
        messages = list(reader.iter_messages(log_time_order=False))
    return summary, metadata, messages


def test_records_late_joined_latched_marker_and_diagnostics(ros_env, publisher_node, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import Marker

    output = tmp_path / 'x.mcap'
    marker_pub = publisher_node.create_publisher(Marker, '/asagao/flower', latched_qos())
    diag_pub = publisher_node.create_publisher(DiagnosticArray, '/diagnostics', 10)
    # Published before the recorder exists: only transient-local delivery can bring it in.
    markers = [make_marker(0, 'latched mesh')]
    marker_pub.publish(markers[0])

    proc = start_recorder(ros_env, output)
    try:
        wait_for(lambda: marker_pub.get_subscription_count() > 0
                 and diag_pub.get_subscription_count() > 0,
                 START_TIMEOUT_S, 'the recorder to subscribe', proc)
        # With depth 1 a newer marker replaces the latched one in the publisher's history;
        # give the late joiner's historical delivery (milliseconds) time to happen first.
        time.sleep(1.0)
        diagnostics = []
        for i in range(1, 4):
            markers.append(make_marker(i))
            marker_pub.publish(markers[-1])
            diagnostics.append(make_diagnostics(i))
            diag_pub.publish(diagnostics[-1])
            time.sleep(0.05)
        time.sleep(1.5)  # loopback delivery is milliseconds; leave a wide margin
        code, out, err = stop(proc, signal.SIGINT)
    finally:
        kill(proc)

    assert code == 0, err
    assert 'Traceback' not in err and 'Traceback' not in out
    assert str(output) in err + out  # the output path is announced at start

    summary, metadata, messages = read_all(output)
    assert summary is not None and summary.statistics.message_count == len(messages)
    by_topic = {}
    for schema, channel, message in messages:
        by_topic.setdefault(channel.topic, []).append((schema, channel, message))

    got_markers = [deserialize_message(m.data, Marker) for _, _, m in by_topic['/asagao/flower']]
    assert got_markers == markers
    got_diags = [deserialize_message(m.data, DiagnosticArray)
                 for _, _, m in by_topic['/diagnostics']]
    assert got_diags == diagnostics

    # publish_time is the header stamp; log_time the receive time (now-ish, ordered).
    for (_, _, message), marker in zip(by_topic['/asagao/flower'], markers):
        stamp = marker.header.stamp
        assert message.publish_time == stamp.sec * 1_000_000_000 + stamp.nanosec
        assert abs(message.log_time - time.time_ns()) < 120e9

    schema, channel, _ = by_topic['/asagao/flower'][0]
    assert schema.name == 'visualization_msgs/msg/Marker' and schema.encoding == 'ros2msg'
    assert 'MSG: std_msgs/Header' in schema.data.decode()
    assert channel.message_encoding == 'cdr'
    offered = yaml.safe_load(channel.metadata['offered_qos_profiles'])
    assert offered and offered[0]['durability'] == 'transient_local'
    assert offered[0]['reliability'] == 'reliable'
    assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
    _, diag_channel, _ = by_topic['/diagnostics'][0]
    assert yaml.safe_load(diag_channel.metadata['offered_qos_profiles'])[0][
        'durability'] == 'volatile'

    assert [m.name for m in metadata] == ['rosbag2']
    bag = yaml.safe_load(metadata[0].metadata['serialized_metadata'])
    assert bag['message_count'] == len(messages)
    assert bag['ros_distro'] == 'jazzy'
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in bag['topics_with_message_count']}
    assert counts['/asagao/flower'] == len(markers)
    assert counts['/diagnostics'] == len(diagnostics)


def send_diagnostics(diag_pub, proc, count=3):
    """Once the recorder subscribed, publish ``count`` DiagnosticArrays and give them a
    second to arrive; returns them."""
    wait_for(lambda: diag_pub.get_subscription_count() > 0, START_TIMEOUT_S,
             'the recorder to subscribe', proc)
    sent = [make_diagnostics(i) for i in range(count)]
    for msg in sent:
        diag_pub.publish(msg)
    time.sleep(1.0)
    return sent


def test_sigterm_closes_the_file_and_exits_zero(ros_env, publisher_node, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    output = tmp_path / 'term.mcap'
    diag_pub = publisher_node.create_publisher(DiagnosticArray, '/diagnostics', 10)
    proc = start_recorder(ros_env, output, topics="['/diagnostics']")
    try:
        sent = send_diagnostics(diag_pub, proc)
        code, out, err = stop(proc, signal.SIGTERM)
    finally:
        kill(proc)
    assert code == 0, err
    assert 'Traceback' not in err
    summary, metadata, messages = read_all(output)
    assert summary is not None
    assert {c.topic for c in summary.channels.values()} == {'/diagnostics'}
    assert [deserialize_message(m.data, DiagnosticArray) for _, _, m in messages] == sent
    assert [m.name for m in metadata] == ['rosbag2']


@pytest.mark.slow
def test_a_stalled_ros_teardown_ends_within_its_deadline_after_the_file_is_closed(
        ros_env, publisher_node, tmp_path, stalled_teardown_cmd):
    """If rclpy's teardown hangs (a bridge's shutdown did once in CI), the recorder, its
    MCAP already closed, ends within shutdown.TEARDOWN_TIMEOUT_S with exit 0 and every
    message kept."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    from asagao_ros.shutdown import TEARDOWN_TIMEOUT_S
    output = tmp_path / 'stalled.mcap'
    diag_pub = publisher_node.create_publisher(DiagnosticArray, '/diagnostics', 10)
    env = dict(ros_env, PYTHONPATH=REPO + os.pathsep + ros_env.get('PYTHONPATH', ''))
    proc = subprocess.Popen(
        stalled_teardown_cmd('asagao_ros.recorder_node', '--ros-args', '-p', f'output:={output}',
                             '-p', "topics:=['/diagnostics']"),
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        sent = send_diagnostics(diag_pub, proc)
        asked = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=TEARDOWN_TIMEOUT_S + EXIT_TIMEOUT_S)
        took_s = time.monotonic() - asked
    finally:
        kill(proc)
    assert proc.returncode == 0, err
    assert TEARDOWN_TIMEOUT_S - 0.5 < took_s < TEARDOWN_TIMEOUT_S + 5.0, took_s
    assert 'shutdown did not finish' in err and 'stalled_teardown' in err, err
    summary, _, messages = read_all(output)
    assert summary is not None
    assert [deserialize_message(m.data, DiagnosticArray) for _, _, m in messages] == sent


def test_sigkill_loses_only_the_open_chunk(ros_env, publisher_node, tmp_path):
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import Marker

    from asagao_ros.recording import iter_records_until_error, read_messages, recover

    output = tmp_path / 'killed.mcap'
    chunk_size = 4096
    # A deep history, so a fast burst is never thinned out by KEEP_LAST on the way.
    marker_pub = publisher_node.create_publisher(Marker, '/asagao/flower', latched_qos(200))
    proc = start_recorder(ros_env, output, chunk_size_bytes=chunk_size,
                          topics="['/asagao/flower']")
    try:
        wait_for(lambda: marker_pub.get_subscription_count() > 0, START_TIMEOUT_S,
                 'the recorder to subscribe', proc)
        sent = []
        for i in range(150):
            sent.append(make_marker(i, text='petal vertex data ' * 16))
            marker_pub.publish(sent[-1])
            time.sleep(0.005)
        time.sleep(1.5)
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=EXIT_TIMEOUT_S)
    finally:
        kill(proc)
    assert proc.returncode == -signal.SIGKILL

    # The file is cut short: no summary, so it cannot be read the indexed way.
    in_completed_chunks = sum(1 for r in iter_records_until_error(output)
                              if type(r).__name__ == 'Message')
    recovered_path = tmp_path / 'recovered.mcap'
    count = recover(output, recovered_path)
    assert count == in_completed_chunks
    per_chunk = chunk_size // len(sent[0].text) + 1
    assert len(sent) - per_chunk - 1 <= count < len(sent)

    got = [deserialize_message(data, Marker) for *_, data in read_messages(recovered_path)]
    assert got == sent[:count]
    summary, metadata, _ = read_all(recovered_path)
    assert summary.statistics.message_count == count
    assert [m.name for m in metadata] == ['rosbag2']


@pytest.mark.parametrize('where', ['proc', 'under_file', 'directory'])
def test_unwritable_output_exits_2_with_one_line(ros_env, tmp_path, where):
    if where == 'proc':
        output = '/proc/asagao-nope/y.mcap'
    elif where == 'under_file':
        blocker = tmp_path / 'a_file'
        blocker.write_text('x')
        output = str(blocker / 'y.mcap')
    else:
        output = str(tmp_path)
    proc = start_recorder(ros_env, output)
    try:
        out, err = proc.communicate(timeout=START_TIMEOUT_S)
    finally:
        kill(proc)
    assert proc.returncode == 2
    assert 'Traceback' not in err and 'Traceback' not in out
    lines = [line for line in err.splitlines() if 'error' in line]
    assert len(lines) == 1 and output in lines[0] and 'cannot record' in lines[0]
