"""Offline render round trips: asagao_render files read back like a live recording.

The core is still being tuned and a full long step can take long, so renders here cap the
short steps of each long step (the API and the file do not depend on the cap): the pillar
over the whole 5 h fade (live frames, and one per long step), the flower over a short one.
"""
import importlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time

import pytest
import yaml
from mcap.reader import make_reader
from rclpy.serialization import deserialize_message

from asagao_ros import diagnostics, recording, render, replay
from asagao_ros.core import clock

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PILLAR_PARAMS = os.path.join(REPO, 'params', 'pillar.yaml')
LAYOUT = os.path.join(REPO, 'msg_docs', 'foxglove-layout.json')
START_NS = 1_750_000_000_123_456_789
PILLAR_CAP = 100          # short steps per long step in these tests
FLOWER_CAP = 150


def _message_class(type_name):
    package, namespace, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{namespace}'), name)


def _read(path):
    """(header, summary, metadata records, [(schema, channel, message)]) of an MCAP file."""
    with open(path, 'rb') as stream:
        reader = make_reader(stream)
        header = reader.get_header()
        summary = reader.get_summary()
        metadata = list(reader.iter_metadata())
        messages = list(reader.iter_messages(log_time_order=True))
    return header, summary, metadata, messages


def _status(array):
    return {kv.key: kv.value for kv in array.status[0].values}


def _env(domain):
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(domain)
    env['PYTHONPATH'] = REPO + os.pathsep + env.get('PYTHONPATH', '')
    env['PYTHONUNBUFFERED'] = '1'
    return env


def _run(args, domain, timeout=300):
    """Run a module; stdout/stderr decoded as they are (no newline translation, so the
    progress bar's carriage returns stay visible)."""
    result = subprocess.run([sys.executable, *args], cwd=REPO, env=_env(domain),
                            capture_output=True, timeout=timeout)
    result.stdout = result.stdout.decode('utf-8', 'replace')
    result.stderr = result.stderr.decode('utf-8', 'replace')
    return result


@pytest.fixture(scope='module')
def pillar(tmp_path_factory):
    """The pillar's whole fade rendered in-process with fixed stamps, live frames."""
    path = str(tmp_path_factory.mktemp('pillar') / 'pillar.mcap')
    overrides = render.load_params(PILLAR_PARAMS)
    summary = render.render(path, overrides=overrides, max_short_steps=PILLAR_CAP,
                            start_ns=START_NS)
    return path, summary, overrides


@pytest.fixture(scope='module')
def pillar_long_steps(tmp_path_factory):
    """The same fade with one frame per long step (--frames long-steps)."""
    path = str(tmp_path_factory.mktemp('pillar_ls') / 'pillar.mcap')
    overrides = render.load_params(PILLAR_PARAMS)
    summary = render.render(path, overrides=overrides, max_short_steps=PILLAR_CAP,
                            start_ns=START_NS, frames=render.LONG_STEPS)
    return path, summary, overrides


def _live_spacing_ns(overrides):
    """ROS time between two live frames [ns]: 1 / publish_rate_hz."""
    return round(1e9 / overrides['publish_rate_hz'])


def _crossings_per_frame(path, overrides=None):
    """The exact edge-triangle count (core/audit/) of every /asagao/flower frame of the
    recording, its node positions rebuilt from the Marker's TRIANGLE_LIST."""
    import numpy as np
    from asagao_ros import frames
    from asagao_ros.core import audit
    from asagao_ros.core import parameters as table
    from asagao_ros.core.model import build_model
    values = render.parameter_values(overrides)
    topology = build_model(table.config_from_values(values)).topology
    triangles = topology.triangles
    x = np.zeros((topology.node_count, 3))
    counts = []
    for topic, _schema, _log, _pub, data in recording.read_messages(path):
        if topic == render.FLOWER_TOPIC:
            mesh = frames.decode_marker(data)
            x[triangles.reshape(-1)] = mesh.triangles.reshape(-1, 3)
            counts.append(int(audit.self_intersections(x, triangles)[0]))
    return counts


@pytest.fixture(scope='module')
def flower(tmp_path_factory):
    """A short flower fade through the command line (progress bar and summary)."""
    path = str(tmp_path_factory.mktemp('flower') / 'out' / 'flower.mcap')
    result = _run(['-m', 'asagao_ros.render', '--output', path, '--end-hours', '1',
                   '--max-short-steps', str(FLOWER_CAP), '--start-time-ns', str(START_NS)], 92)
    return path, result


# --------------------------------------------------------------------------------------
# File format
# --------------------------------------------------------------------------------------

def test_topics_schemas_and_encodings(pillar):
    path, _, _ = pillar
    header, summary, metadata, _ = _read(path)
    assert header.profile == 'ros2'
    topics = {c.topic: c for c in summary.channels.values()}
    assert set(topics) == {t for t, _, _ in render.TOPICS}
    for topic, type_name, _qos in render.TOPICS:
        channel = topics[topic]
        assert channel.message_encoding == 'cdr'
        schema = summary.schemas[channel.schema_id]
        assert schema.name == type_name
        assert schema.encoding == 'ros2msg'
        text = schema.data.decode('utf-8')
        headers = [line for line in text.splitlines() if line.startswith('MSG: ')]
        assert headers, f'{type_name} schema has no dependency definitions'
        for line in headers:
            # 'MSG: pkg/Type', never 'pkg/msg/Type' (Foxglove drops such topics).
            assert re.fullmatch(r'MSG: \w+/\w+', line), line
    marker_deps = {line[5:] for line in summary.schemas[topics['/asagao/flower'].schema_id]
                   .data.decode().splitlines() if line.startswith('MSG: ')}
    assert {'std_msgs/Header', 'geometry_msgs/Point', 'std_msgs/ColorRGBA'} <= marker_deps
    assert any(m.name == 'rosbag2' for m in metadata)
    assert summary.chunk_indexes and all(c.compression == 'zstd' for c in summary.chunk_indexes)


def test_qos_metadata_per_channel(pillar):
    path, _, _ = pillar
    _, summary, _, _ = _read(path)
    expected = {topic: qos for topic, _, qos in render.TOPICS}
    for channel in summary.channels.values():
        assert channel.metadata.get('topic_type_hash', '').startswith('RIHS01_')
        profiles = yaml.safe_load(channel.metadata['offered_qos_profiles'])
        assert isinstance(profiles, list) and len(profiles) == 1
        for key, value in expected[channel.topic].items():
            assert profiles[0][key] == value, (channel.topic, key)
    flower = next(c for c in summary.channels.values() if c.topic == '/asagao/flower')
    profile = yaml.safe_load(flower.metadata['offered_qos_profiles'])[0]
    assert (profile['durability'], profile['reliability'], profile['depth']) == \
        ('transient_local', 'reliable', 1)


def test_every_message_decodes(pillar):
    path, _, _ = pillar
    _, summary, _, messages = _read(path)
    assert summary.statistics.message_count == len(messages)
    for schema, channel, message in messages:
        cls = _message_class(schema.name)
        msg = deserialize_message(message.data, cls)
        # Encoded again as the recording encodes (spec CDR) it has the same length and
        # decodes to the same message (bytes may differ only in alignment padding).
        again = recording.spec_cdr(schema.name).serialize(msg)
        assert len(again) == len(message.data), channel.topic
        assert deserialize_message(again, cls) == msg, channel.topic


# --------------------------------------------------------------------------------------
# Content
# --------------------------------------------------------------------------------------

def test_one_marker_per_long_step_plus_bloom(pillar_long_steps):
    path, summary, overrides = pillar_long_steps
    _, _, _, messages = _read(path)
    markers = [m for _, c, m in messages if c.topic == '/asagao/flower']
    arrays = [m for _, c, m in messages if c.topic == '/diagnostics']
    long_steps = 10        # 5 h / 0.5 h
    assert overrides['long_step_h'] == 0.5 and overrides['end_time_h'] == 5.0
    assert len(markers) == long_steps + 1 == summary.frames
    assert len(arrays) == len(markers)
    assert summary.long_steps == long_steps and not summary.interrupted
    from visualization_msgs.msg import Marker
    first = deserialize_message(markers[0].data, Marker)
    assert first.header.frame_id == 'asagao' and first.ns == 'asagao' and first.id == 0
    assert first.type == Marker.TRIANGLE_LIST
    assert len(first.points) == 3 * 164 and len(first.colors) == len(first.points)


def test_stamps_follow_plant_time(pillar):
    """Live frames: one every 1 / publish_rate_hz of ROS time from the bloom, each at
    plant_hours_per_second times that of plant time; the diagnostics share the stamps."""
    path, summary, overrides = pillar
    _, _, _, messages = _read(path)
    from diagnostic_msgs.msg import DiagnosticArray
    from visualization_msgs.msg import Marker
    rate = overrides['plant_hours_per_second']
    spacing = _live_spacing_ns(overrides)
    plant, diag_stamps = [], []
    for _, channel, message in messages:
        assert message.log_time == message.publish_time
        if channel.topic == '/diagnostics':
            array = deserialize_message(message.data, DiagnosticArray)
            hours = float(_status(array)['plant_time_h'])
            stamp = array.header.stamp.sec * 10**9 + array.header.stamp.nanosec
            assert stamp == message.log_time
            # plant_time_h is written to 6 digits: within 1e-5 relative of the stamp's.
            assert hours == pytest.approx((stamp - START_NS) * 1e-9 * rate, rel=1e-5,
                                          abs=1e-9)
            plant.append(hours)
            diag_stamps.append(stamp)
        elif channel.topic == '/asagao/flower':
            marker = deserialize_message(message.data, Marker)
            stamp = marker.header.stamp.sec * 10**9 + marker.header.stamp.nanosec
            assert stamp == message.log_time
    markers = [m.log_time for _, c, m in messages if c.topic == '/asagao/flower']
    frames = round(5.0 / rate * overrides['publish_rate_hz']) + 1    # 5 h at the live rate
    assert len(markers) == frames == summary.frames == 601
    assert markers == [START_NS + k * spacing for k in range(frames)]
    assert diag_stamps == markers
    assert plant == sorted(plant)
    # The long steps' rest states stand at their own plant times, every 0.5 h.
    assert [plant[k] for k in range(0, frames, 60)] == pytest.approx([0.5 * i for i in range(11)])


def test_live_frames_keep_the_rest_states_bit_for_bit(pillar, pillar_long_steps):
    """The frames at the long steps are the same Marker bytes as one frame per long step
    writes (same stamps, same rest states, same colours); the frames between are new."""
    live = [m for _, c, m in _read(pillar[0])[3] if c.topic == '/asagao/flower']
    steps = [m for _, c, m in _read(pillar_long_steps[0])[3] if c.topic == '/asagao/flower']
    assert len(steps) == 11 and len(live) == 601
    by_stamp = {m.log_time: m.data for m in live}
    for m in steps:
        assert by_stamp[m.log_time] == m.data
    assert pillar[1].long_steps == pillar_long_steps[1].long_steps == 10
    assert pillar[1].short_steps == pillar_long_steps[1].short_steps


def test_live_frames_have_no_crossings(pillar):
    """Every written pillar frame, rest state or between, has 0 edge-triangle crossings."""
    path, summary, overrides = pillar
    counts = _crossings_per_frame(path, overrides)
    assert len(counts) == summary.frames == 601
    assert counts == [0] * len(counts)
    assert summary.frame_kinds[replay.REST] == 11
    assert sum(summary.frame_kinds.values()) == 601
    assert set(summary.frame_kinds) <= {replay.REST, replay.STRAIGHT, replay.SOLVER_PATH}


def test_diagnostics_run_then_finish(pillar):
    path, summary, _ = pillar
    _, _, _, messages = _read(path)
    from diagnostic_msgs.msg import DiagnosticArray
    states, kinds, settled = [], [], []
    for _, channel, message in messages:
        if channel.topic == '/diagnostics':
            array = deserialize_message(message.data, DiagnosticArray)
            assert array.status[0].name == render.NODE_NAME
            values = _status(array)
            assert values['scene'] == 'pillar'
            states.append(values['state'])
            kinds.append(values['replay_frame'])
            settled.append(values['settled'])
    assert states == [diagnostics.RUNNING] * 600 + [diagnostics.FINISHED]
    # A rest state every 60 frames; between them the solve is shown under way.
    assert [k for k in range(601) if kinds[k] == replay.REST] == list(range(0, 601, 60))
    assert all(settled[k] == 'false' for k in range(601) if kinds[k] != replay.REST)


def test_between_frames_colours_follow_plant_time(pillar):
    """A frame's vertex colours lie between those of the rest states around it, in
    proportion to its plant time."""
    import numpy as np
    from visualization_msgs.msg import Marker
    markers = [m for _, c, m in _read(pillar[0])[3] if c.topic == '/asagao/flower']

    def colours(k):
        msg = deserialize_message(markers[k].data, Marker)
        return np.array([(c.r, c.g, c.b) for c in msg.colors])
    a, b, mid = colours(120), colours(180), colours(150)
    assert not np.allclose(a, b)
    assert np.allclose(mid, 0.5 * (a + b), atol=2e-3)


def test_other_solvers_interpolate_unchecked(tmp_path):
    """The paper's dynamics keep no states apart: its frames between rest states are the
    straight interpolation, marked unchecked."""
    path = str(tmp_path / 'dyn.mcap')
    overrides = dict(render.load_params(PILLAR_PARAMS), solver='dynamics')
    summary = render.render(path, overrides=overrides, end_hours=0.5, max_short_steps=20,
                            start_ns=START_NS)
    assert summary.frame_kinds == {replay.REST: 2, replay.UNCHECKED: 59}


def test_parameter_event_at_start(pillar):
    path, _, overrides = pillar
    _, _, _, messages = _read(path)
    from rcl_interfaces.msg import ParameterEvent
    events = [m for _, c, m in messages if c.topic == '/parameter_events']
    assert len(events) == 1 and events[0].log_time == START_NS
    event = deserialize_message(events[0].data, ParameterEvent)
    assert event.node == '/asagao'
    assert event.stamp.sec * 10**9 + event.stamp.nanosec == START_NS
    params = {p.name: p.value for p in event.new_parameters}
    assert params['scene'].string_value == 'pillar'
    assert params['gamma_inner'].double_value == overrides['gamma_inner']
    assert params['plant_hours_per_second'].double_value == overrides['plant_hours_per_second']
    assert params['sections'].integer_value == 20
    assert list(params['position_m'].double_array_value) == [0.0, 0.0, 0.0]
    assert 'use_sim_time' in params


def test_flower_command_line(flower):
    path, result = flower
    assert result.returncode == 0, result.stderr
    assert '\r' in result.stderr and 'asagao_render [' in result.stderr   # the progress bar
    assert 'frames' in result.stdout and 'wall' in result.stdout
    _, summary, _, messages = _read(path)
    markers = [m for _, c, m in messages if c.topic == '/asagao/flower']
    # 1 h at 5 h per 60 s and 10 Hz: a frame every 100 ms of ROS time, 12 s in all.
    assert len(markers) == 121
    assert [m.log_time for m in markers] == [START_NS + k * 100_000_000 for k in range(121)]
    from visualization_msgs.msg import Marker
    last = deserialize_message(markers[-1].data, Marker)
    assert len(last.points) == 3 * 2500
    assert summary.statistics.message_count == 121 + 121 + 1


def test_flower_frames_have_no_crossings(flower):
    """Every flower frame of the short render, the rest states and the 118 between them
    (on the solver's path where the straight segment would cross), has 0 crossings by
    the exact edge-triangle test."""
    path, result = flower
    assert result.returncode == 0, result.stderr
    counts = _crossings_per_frame(path)
    assert len(counts) == 121
    assert counts == [0] * 121


# --------------------------------------------------------------------------------------
# Refusals and interruption
# --------------------------------------------------------------------------------------

def test_unknown_params_key_is_named(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    scene: pillar\n    gamma_innr: 0.5\n')
    with pytest.raises(render.ParamsError, match="'gamma_innr'"):
        render.load_params(bad)
    result = _run(['-m', 'asagao_ros.render', '--params', str(bad),
                   '--output', str(tmp_path / 'x.mcap')], 93)
    assert result.returncode == 2
    assert 'gamma_innr' in result.stderr and 'Traceback' not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / 'x.mcap').exists()


def test_bad_params_value_and_other_nodes(tmp_path):
    bad = tmp_path / 'range.yaml'
    bad.write_text('asagao:\n  ros__parameters:\n    gamma_inner: 2.0\n')
    with pytest.raises(render.ParamsError, match='gamma_inner'):
        render.load_params(bad)
    good = tmp_path / 'good.yaml'
    good.write_text('/**:\n  ros__parameters:\n    long_step_h: 1\n    use_sim_time: false\n'
                    'asagao_recorder:\n  ros__parameters:\n    output: x.mcap\n')
    values = render.load_params(good)
    assert values == {'long_step_h': 1.0, 'use_sim_time': False}
    assert isinstance(values['long_step_h'], float)
    none = tmp_path / 'none.yaml'
    none.write_text('asagao_recorder:\n  ros__parameters:\n    output: x.mcap\n')
    with pytest.raises(render.ParamsError, match='no parameters'):
        render.load_params(none)


@pytest.mark.parametrize('where', ['directory', 'under_a_file'])
def test_unwritable_output_refused_at_start(tmp_path, where):
    if where == 'directory':
        target = tmp_path
    else:
        blocker = tmp_path / 'plain.txt'
        blocker.write_text('x')
        target = blocker / 'out.mcap'
    began = time.monotonic()
    result = _run(['-m', 'asagao_ros.render', '--output', str(target)], 94)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('asagao_render: error: cannot record')
    assert str(target) in lines[0]
    assert 'Traceback' not in result.stderr and result.stdout == ''
    # Refused before the scene is built or any step runs.
    assert time.monotonic() - began < 60


def _start_and_wait_for_bloom(path, domain):
    """Start a long render; return (process, stderr chunks) once the bloom is written."""
    proc = subprocess.Popen(
        [sys.executable, '-m', 'asagao_ros.render', '--output', str(path),
         '--end-hours', '100'], cwd=REPO, env=_env(domain), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE)
    seen = threading.Event()
    err = []

    def watch():
        for chunk in iter(lambda: proc.stderr.read1(256), b''):
            err.append(chunk)
            # The bar is redrawn (a second '\r') once the bloom frame is in the file.
            data = b''.join(err)
            if b'bloom' in data and data.count(b'\r') >= 2:
                seen.set()
    threading.Thread(target=watch, daemon=True).start()
    if not seen.wait(120):
        proc.kill()
        proc.wait()
        pytest.fail('no progress: ' + b''.join(err).decode(errors='replace'))
    return proc, err


def test_sigint_closes_the_file_with_its_summary(tmp_path):
    path = tmp_path / 'interrupted.mcap'
    proc, err = _start_and_wait_for_bloom(path, 95)
    try:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, b''.join(err).decode(errors='replace')
    assert b'interrupted' in out
    _, summary, metadata, messages = _read(path)
    assert summary is not None and summary.statistics.message_count == len(messages)
    assert any(m.name == 'rosbag2' for m in metadata)
    markers = [m for _, c, m in messages if c.topic == '/asagao/flower']
    assert 1 <= len(markers) < 201
    assert b'Traceback' not in b''.join(err)


def test_sigkill_keeps_every_finished_frame(tmp_path):
    from asagao_ros.recording import read_messages, recover
    path = tmp_path / 'killed.mcap'
    proc, _ = _start_and_wait_for_bloom(path, 99)
    proc.kill()
    proc.wait()
    fixed = tmp_path / 'fixed.mcap'
    count = recover(path, fixed)
    topics = [topic for topic, *_ in read_messages(fixed)]
    # The parameter event and at least the bloom's Marker and diagnostics.
    assert count == len(topics) >= 3
    assert topics[:3] == ['/parameter_events', '/asagao/flower', '/diagnostics']


# --------------------------------------------------------------------------------------
# Frames and the Foxglove layout
# --------------------------------------------------------------------------------------

def _check_png(path, size):
    from PIL import Image
    assert os.path.getsize(path) > 0
    with Image.open(path) as image:
        assert image.format == 'PNG'
        assert image.size == size
        colors = image.convert('RGB').getcolors(maxcolors=1 << 16)
    # Not a blank canvas: the shaded petals need many colours.
    assert colors is None or len(colors) > 20


def test_frames_from_recording(pillar, tmp_path):
    path, _, _ = pillar
    out = tmp_path / 'frames'
    result = _run(['-m', 'asagao_ros.frames', '--input', path, '--output-dir', str(out),
                   '--hours', '0,2.5,5', '--size', '320', '--montage-height', '200'], 96)
    assert result.returncode == 0, result.stderr
    for name in ('asagao_00.00h.png', 'asagao_02.50h.png', 'asagao_05.00h.png'):
        _check_png(out / name, (320, 320))
    _check_png(out / 'fade.png', (3 * 200, 200))


def test_frames_from_a_fresh_run(tmp_path):
    out = tmp_path / 'fresh'
    result = _run(['-m', 'asagao_ros.frames', '--params', PILLAR_PARAMS, '--output-dir',
                   str(out), '--end-hours', '1', '--max-short-steps', '50', '--size', '200',
                   '--montage-height', '150'], 97)
    assert result.returncode == 0, result.stderr
    names = sorted(os.listdir(out))
    assert names == ['asagao_00.00h.png', 'asagao_00.50h.png', 'asagao_01.00h.png', 'fade.png']
    _check_png(out / 'asagao_00.50h.png', (200, 200))
    _check_png(out / 'fade.png', (450, 150))


def test_foxglove_layout(pillar):
    with open(LAYOUT, encoding='utf-8') as f:
        layout = json.load(f)
    for key in ('configById', 'layout', 'globalVariables', 'userNodes', 'playbackConfig'):
        assert key in layout
    configs = layout['configById']
    three_d = [v for k, v in configs.items() if k.startswith('3D!')]
    assert len(three_d) == 1
    panel = three_d[0]
    assert panel['topics']['/asagao/flower']['visible'] is True
    assert panel['followTf'] == 'asagao'
    camera = panel['cameraState']
    assert 0.05 < camera['distance'] < 1.0 and camera['near'] < 0.01
    plots = [v for k, v in configs.items() if k.startswith('Plot!')]
    assert plots
    # Keys the plot filters on must be keys the diagnostics actually carry.
    path, _, _ = pillar
    _, _, _, messages = _read(path)
    from diagnostic_msgs.msg import DiagnosticArray
    emitted = set(_status(deserialize_message(
        next(m for _, c, m in messages if c.topic == '/diagnostics').data, DiagnosticArray)))
    referenced = set()
    for plot in plots:
        for series in plot['paths']:
            assert series['value'].startswith('/diagnostics.status[0].values[:]')
            referenced |= set(re.findall(r'\{key=="(\w+)"\}', series['value']))
    assert {'contraction_inner', 'contraction_outer'} <= referenced <= emitted
    # Every panel in the mosaic has a config, and every config is placed.
    placed = set(re.findall(r'"([\w ]+![\w-]+)"', json.dumps(layout['layout'])))
    assert placed == set(configs)


def test_a_day_from_the_bud_renders_the_opening_then_the_fade(tmp_path):
    """start: bud: the first frame is the bud at plant time -bloom_duration_h, the opening
    in opening_long_step_h, full bloom at 0, then the fade in long_step_h; stamps follow
    plant time from the first frame (the bud's) at START_NS."""
    path = str(tmp_path / 'day.mcap')
    overrides = dict(render.load_params(PILLAR_PARAMS), start='bud', bloom_duration_h=0.5)
    # One frame per long step: the long steps' sequence is what this is about.
    summary = render.render(path, overrides=overrides, end_hours=1.0,
                            max_short_steps=PILLAR_CAP, start_ns=START_NS,
                            frames=render.LONG_STEPS)
    assert summary.start_time_h == -0.5 and summary.plant_time_h == 1.0
    assert 'plant time -0.5 to 1 h' in summary.text()
    _, _, _, messages = _read(path)
    from diagnostic_msgs.msg import DiagnosticArray
    states = [_status(deserialize_message(m.data, DiagnosticArray))
              for _, c, m in messages if c.topic == '/diagnostics']
    plant = [float(s['plant_time_h']) for s in states]
    assert plant == pytest.approx([-0.5, -0.375, -0.25, -0.125, 0.0, 0.5, 1.0])
    assert summary.frames == len(plant)
    assert [s['phase'] for s in states] == ['opening'] * 4 + ['fading'] * 3
    assert [s['state'] for s in states][-1] == 'finished'
    markers = [m.log_time for _, c, m in messages if c.topic == '/asagao/flower']
    assert markers == [clock.stamp_ns(h + 0.5, start_ns=START_NS,
                                      plant_hours_per_second=overrides['plant_hours_per_second'])
                       for h in plant]
    # The first frame (the bud) at start_ns, with the parameters: nothing before it.
    assert markers[0] == START_NS == min(m.log_time for _, _, m in messages)


def test_frames_take_plant_times_before_full_bloom():
    """--hours=-2,-1,0 selects the opening of a day from the bud; the titles say which
    part of the day a frame shows."""
    from asagao_ros import frames
    args = frames.build_parser().parse_args(['-o', 'x', '--hours=-2,-1,0,2.5'])
    assert args.hours == [-2.0, -1.0, 0.0, 2.5]
    assert frames.select_frames([-2.0, -1.875, -1.0, 0.0, 0.5], [-1.0, 0.0]) == [2, 3]
    labels = [frames._label(frames.MeshFrame(h, 0, None, None, 'asagao'))
              for h in (-1.0, 0.0, 2.5)]
    assert labels == ['opening, plant time -1.0 h', 'bloom, plant time 0.0 h',
                      'plant time 2.5 h']
