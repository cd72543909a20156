"""Every schema a viewer meets, through the viewers' own parsers and CDR readers.

Foxglove Studio 1.48 and Lichtblick read a ``ros2msg`` channel with ``@foxglove/rosmsg``
5.0.5 / ``@lichtblick/rosmsg`` 1.0.0 and decode its messages with
``@foxglove/rosmsg2-serialization`` / ``@lichtblick/rosmsg2-serialization`` (pinned in
test/viewer_parsers/package-lock.json, installed by ``make venv``; Node runs
test/viewer_parsers/decode.js). Three sources, all that a user opens:

* the bridge as ``make run`` starts it (``python -m asagao_ros.run_all``, flower scene,
  ROS domain 67, free ports), on both ports (``foxglove.sdk.v1``, ``foxglove.websocket.v1``):
  every advertised channel and service schema, one message of each channel and one
  response of each service type;
* the MCAP that run's recorder wrote (asagao_recorder), every schema and one message per
  channel;
* a short asagao_render of the flower, the same.

Each decode must equal rclpy's reading of the same bytes, field by field, leave over no
more than DDS's padding of a payload to 4 bytes, and say what the scene is (a
TRIANGLE_LIST of 2500 triangles in frame ``asagao``, the node's diagnostics, the
ParameterEvent of a set).
"""
import asyncio
import base64
import json
import math
import os
import shutil
import signal
import struct
import subprocess
import sys
from pathlib import Path

import pytest
import websockets
from mcap.reader import make_reader
from rclpy.serialization import deserialize_message, serialize_message

from asagao_ros import recording, render, topics
from test_foxglove_bridge import (LEGACY, SDK, START_TIMEOUT_S, STEP_TIMEOUT_S, Proc,
                                  Viewer, _free_ports)

# Subprocesses, whole fades or sweeps: out of `make test-fast`.
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
PARSERS_DIR = REPO / 'test' / 'viewer_parsers'
DOMAIN_ID = 67              # this file's own (test_foxglove_bridge.py has 62-66)
NODE_TIMEOUT_S = 120.0      # node parsing and decoding everything (a second or two here)
FLOWER, DIAGNOSTICS, PARAMETER_EVENTS = '/asagao/flower', '/diagnostics', '/parameter_events'
TRIANGLES = 2500            # the flower scene's published triangles
TRIANGLE_LIST = 11          # visualization_msgs/Marker.TRIANGLE_LIST
PARSER_NAMES = ('foxglove', 'lichtblick')
# gamma_inner set through each port (distinct, so each port's event is its own).
GAMMA = {SDK: 0.45, LEGACY: 0.35}

# ----- the viewers' parsers --------------------------------------------------------------

def viewer_decode(cases):
    """Run decode.js over ``cases`` [{label, name, encoding, schema, data?: bytes}];
    ``{label: {parser: result}}`` (result: types, root, decoded, byteLength, error)."""
    assert shutil.which('node'), 'node (>= 20) is not on PATH'
    assert (PARSERS_DIR / 'node_modules').is_dir(), \
        f'{PARSERS_DIR}/node_modules is missing: make venv installs it (npm ci)'
    payload = [{**case, 'data': base64.b64encode(case['data']).decode('ascii')}
               if case.get('data') is not None else
               {k: v for k, v in case.items() if k != 'data'} for case in cases]
    result = subprocess.run(['node', str(PARSERS_DIR / 'decode.js')], cwd=PARSERS_DIR,
                            input=json.dumps(payload), capture_output=True, text=True,
                            timeout=NODE_TIMEOUT_S)
    assert result.returncode == 0, result.stderr
    out = {}
    for entry in json.loads(result.stdout):
        out.setdefault(entry['label'], {})[entry['parser']] = entry
    assert set(out) == {case['label'] for case in cases}
    return out


def _plain(value):
    """An rclpy message as the viewers' readers return it (a ``byte`` is their int8)."""
    fields = getattr(type(value), 'get_fields_and_field_types', None)
    if fields is not None:
        return {name: _plain(getattr(value, name)) for name in fields()}
    if isinstance(value, bytes):
        signed = list(struct.unpack(f'{len(value)}b', value))
        return signed[0] if len(value) == 1 else signed
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    if hasattr(value, 'tolist'):                # array.array, numpy arrays (T[N])
        return _plain(value.tolist())
    return value


def _mismatches(ours, theirs, path='', out=None):
    """Where the viewer's decode ``theirs`` differs from rclpy's ``ours`` (first 10)."""
    out = [] if out is None else out
    if len(out) >= 10:
        return out
    if isinstance(ours, dict):
        if set(ours) == {'sec', 'nanosec'} and isinstance(theirs, dict) \
                and set(theirs) == {'sec', 'nsec'}:
            # builtin_interfaces Time / Duration: Lichtblick's reader names them as ROS 1
            # did (its app reads both forms).
            theirs = {'sec': theirs['sec'], 'nanosec': theirs['nsec']}
        if not isinstance(theirs, dict) or set(ours) != set(theirs):
            out.append(f'{path}: fields {sorted(ours)} != '
                       f'{sorted(theirs) if isinstance(theirs, dict) else theirs!r}')
            return out
        for key in ours:
            _mismatches(ours[key], theirs[key], f'{path}.{key}', out)
    elif isinstance(ours, list):
        if not isinstance(theirs, list) or len(ours) != len(theirs):
            out.append(f'{path}: {len(ours)} items, theirs '
                       f'{len(theirs) if isinstance(theirs, list) else theirs!r}')
            return out
        for i, (a, b) in enumerate(zip(ours, theirs)):
            _mismatches(a, b, f'{path}[{i}]', out)
    elif isinstance(ours, bool) or isinstance(theirs, bool):
        if ours is not theirs:
            out.append(f'{path}: {ours!r} != {theirs!r}')
    elif isinstance(ours, int) and isinstance(theirs, str):     # int64: a BigInt's digits
        if str(ours) != theirs:
            out.append(f'{path}: {ours!r} != {theirs!r}')
    elif isinstance(ours, float) and not math.isfinite(ours):
        if theirs != {math.inf: 'Infinity', -math.inf: '-Infinity'}.get(ours, 'NaN'):
            out.append(f'{path}: {ours!r} != {theirs!r}')
    elif ours != theirs:
        out.append(f'{path}: {ours!r} != {theirs!r}')
    return out


def _check_parsed(decoded, cases, classes):
    """Both parsers read every case's schema (with the .msg's fields at the root) and
    decode its message as rclpy does; returns {label: the decode both agree on}."""
    agreed = {}
    for case in cases:
        label = case['label']
        cls = classes[label]
        for parser in PARSER_NAMES:
            result = decoded[label][parser]
            assert 'error' not in result, f'{parser} on {label}: {result["error"]}'
            assert result['root'] == list(cls.get_fields_and_field_types()), (parser, label)
            if case.get('data') is None:
                continue
            if 'byteLength' in result:
                rest = case['data'][result['byteLength']:]
                # Only DDS's padding of a received payload to 4 bytes may be left over (as
                # rosbag2 records it); more is a CDR the reader takes for another layout.
                assert not rest or (len(rest) < 4 and not any(rest)
                                    and len(case['data']) % 4 == 0), \
                    f'{parser} left {len(rest)} bytes of {len(case["data"])} in {label}'
            ours = _plain(deserialize_message(case['data'], cls))
            wrong = _mismatches(ours, result['decoded'])
            assert not wrong, f'{parser} on {label}: ' + '; '.join(wrong)
            agreed[label] = result['decoded']
    return agreed


def _check_scene(messages, node='/asagao', gamma=None):
    """What the decoded flower, diagnostics and parameter event say."""
    marker = messages[FLOWER]
    assert marker['type'] == TRIANGLE_LIST and marker['header']['frame_id'] == 'asagao'
    assert len(marker['points']) == 3 * TRIANGLES == len(marker['colors'])
    assert all(set(p) == {'x', 'y', 'z'} and all(math.isfinite(v) for v in p.values())
               for p in marker['points'])
    status = messages[DIAGNOSTICS]['status'][0]
    assert status['hardware_id'] == 'asagao', status
    plant_h = {kv['key']: kv['value'] for kv in status['values']}['plant_time_h']
    assert math.isfinite(float(plant_h)), status['values']
    event = messages[PARAMETER_EVENTS]
    assert event['node'] == node
    if gamma is not None:
        changed = {p['name']: p['value'] for p in event['changed_parameters']}
        assert changed['gamma_inner']['double_value'] == gamma, changed


def _file_cases(path, pick=lambda topic, data: True):
    """Every schema of an MCAP file with the first message of each channel that
    ``pick(topic, data)`` takes."""
    with open(path, 'rb') as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        first = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.topic not in first and pick(channel.topic, message.data):
                first[channel.topic] = (schema, message.data)
    topics = {c.topic: c for c in summary.channels.values()}
    assert set(first) == set(topics), f'channels without a message: {set(topics) - set(first)}'
    assert {summary.schemas[c.schema_id].name for c in topics.values()} \
        == {s.name for s in summary.schemas.values()}
    cases = [{'label': topic, 'name': schema.name, 'encoding': schema.encoding,
              'schema': schema.data.decode('utf-8'), 'data': data}
             for topic, (schema, data) in first.items()]
    classes = {case['label']: recording.message_class(case['name']) for case in cases}
    return cases, classes


# ----- the live run ------------------------------------------------------------------------

def _service_class(srv_type):
    package, namespace, name = srv_type.split('/')
    return getattr(__import__(f'{package}.{namespace}', fromlist=[name]), name)


async def _call(viewer, service, request, call_id):
    """Call ``service`` with the rclpy ``request``; the response's CDR bytes."""
    encoding = b'cdr'
    await viewer.ws.send(struct.pack('<BIII', 2, service['id'], call_id, len(encoding))
                         + encoding + serialize_message(request))
    data = await viewer.next(lambda m: (isinstance(m, bytes) and m[0] == 3
                                        and struct.unpack_from('<I', m, 5)[0] == call_id)
                             or (isinstance(m, dict) and m.get('op') == 'serviceCallFailure'
                                 and m.get('callId') == call_id))
    assert isinstance(data, bytes), f'service call failed: {data}'
    (length,) = struct.unpack_from('<I', data, 9)
    return data[13 + length:]


async def _serve(url, subprotocol):
    """What a viewer gets on one port: (advertised channels, services, one payload per
    channel, one response per service type)."""
    async with websockets.connect(url, subprotocols=[subprotocol], max_size=None,
                                  open_timeout=STEP_TIMEOUT_S) as ws:
        assert ws.subprotocol == subprotocol
        viewer = Viewer(ws)
        channels, services = {}, {}
        while set(channels) != {FLOWER, DIAGNOSTICS, PARAMETER_EVENTS}:
            for channel in (await viewer.op('advertise'))['channels']:
                channels[channel['topic']] = channel
        while set(services) != {'/asagao/pause', '/asagao/step', '/asagao/reset'}:
            for service in (await viewer.op('advertiseServices'))['services']:
                services[service['name']] = service
        ids = {topic: i for i, topic in enumerate(sorted(channels), start=1)}
        await viewer.send(op='subscribe', subscriptions=[
            {'id': ids[topic], 'channelId': channels[topic]['id']} for topic in channels])
        # The first flower may wait for the node's start (the Numba cache loads first).
        first = await viewer.next(lambda m: isinstance(m, bytes) and m[0] == 1
                                  and struct.unpack_from('<I', m, 1)[0] == ids[FLOWER],
                                  timeout=START_TIMEOUT_S)
        payloads = {FLOWER: first[1 + 4 + 8:]}
        payloads[DIAGNOSTICS] = await viewer.message_on(ids[DIAGNOSTICS])
        # A ParameterEvent of our own: the set, as the Parameters panel does it.
        name, gamma = '/asagao.gamma_inner', GAMMA[subprotocol]
        await viewer.send(op='setParameters', id='set', parameters=[
            {'name': name, 'value': gamma, 'type': 'float64'}])
        reply = await viewer.op('parameterValues', id='set')
        assert {p['name']: p['value'] for p in reply['parameters']} == {name: gamma}
        event_class = recording.message_class(channels[PARAMETER_EVENTS]['schemaName'])
        while True:
            payload = await viewer.message_on(ids[PARAMETER_EVENTS])
            event = deserialize_message(payload, event_class)
            if any(p.name == 'gamma_inner' and p.value.double_value == gamma
                   for p in event.changed_parameters):
                payloads[PARAMETER_EVENTS] = payload
                break
        set_bool, trigger = _service_class('std_srvs/srv/SetBool'), \
            _service_class('std_srvs/srv/Trigger')
        responses = {
            '/asagao/pause': await _call(viewer, services['/asagao/pause'],
                                         set_bool.Request(data=True), 1),
            '/asagao/step': await _call(viewer, services['/asagao/step'],
                                        trigger.Request(), 2),
        }
    return channels, services, payloads, responses


@pytest.fixture(scope='module')
def live(tmp_path_factory):
    """``make run``'s processes (run_all: simulator, recorder, bridge) on the flower; what
    a viewer got on each port; then the run stopped and its recording."""
    sdk_port, legacy_port = _free_ports(2)
    output = tmp_path_factory.mktemp('live') / 'live.mcap'
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=str(DOMAIN_ID), PYTHONUNBUFFERED='1')
    env['PYTHONPATH'] = os.pathsep.join(filter(None, [str(REPO), env.get('PYTHONPATH')]))
    run = Proc([sys.executable, '-m', 'asagao_ros.run_all', '--params-file',
                'params/flower.yaml', '--output', output, '--foxglove-port', sdk_port,
                '--foxglove-legacy-port', legacy_port], env)
    try:
        run.wait_for(rf'{LEGACY} on ws://127\.0\.0\.1:{legacy_port}')
        served = {SDK: asyncio.run(_serve(f'ws://127.0.0.1:{sdk_port}', SDK)),
                  LEGACY: asyncio.run(_serve(f'ws://127.0.0.1:{legacy_port}', LEGACY))}
        assert run.stop() == 0, run.text
        assert 'Traceback' not in run.text, run.text
        yield served, output
    finally:
        if run.proc.poll() is None:
            run.proc.kill()
            run.proc.wait()


@pytest.mark.parametrize('subprotocol', [SDK, LEGACY])
def test_both_viewers_parse_every_schema_the_bridge_advertises_and_decode_its_messages(
        live, subprotocol):
    channels, services, payloads, responses = live[0][subprotocol]
    cases, classes = [], {}
    for topic, channel in channels.items():
        assert (channel['encoding'], channel['schemaEncoding']) == ('cdr', 'ros2msg')
        cases.append({'label': topic, 'name': channel['schemaName'],
                      'encoding': channel['schemaEncoding'], 'schema': channel['schema'],
                      'data': payloads[topic]})
        classes[topic] = recording.message_class(channel['schemaName'])
    for name, service in services.items():
        srv = _service_class(service['type'])
        for part, cls in (('request', srv.Request), ('response', srv.Response)):
            label = f'{name} {part}'
            schema = service[part]
            cases.append({'label': label, 'name': schema['schemaName'],
                          'encoding': schema['schemaEncoding'], 'schema': schema['schema'],
                          'data': responses.get(name) if part == 'response' else None})
            classes[label] = cls
        for field, cls in (('requestSchema', srv.Request), ('responseSchema', srv.Response)):
            if field in service:            # the older fields, on the legacy port
                label = f'{name} {field}'
                cases.append({'label': label, 'name': service[field.replace('Schema', '')]
                              ['schemaName'], 'encoding': 'ros2msg', 'schema': service[field]})
                classes[label] = cls
    decoded = _check_parsed(viewer_decode(cases), cases, classes)
    _check_scene(decoded, gamma=GAMMA[subprotocol])
    pause, step = decoded['/asagao/pause response'], decoded['/asagao/step response']
    assert pause['success'] is True and 'paused at plant time' in pause['message'], pause
    assert step['success'] is True and step['message'].startswith('one long step'), step


def test_both_viewers_parse_and_decode_the_live_recording(live):
    _, output = live
    event_class = recording.message_class(topics.TOPIC_TYPES[topics.PARAMETER_EVENTS])

    def our_set(topic, data):
        """The node's event of a set through either port (the bridge's own node publishes
        events too). Either will do: the recorder's volatile subscription may match the
        simulator's event publisher only after the first set on a loaded machine (one CI
        run of many saw that), as ros2 bag record's would."""
        if topic != PARAMETER_EVENTS:
            return True
        event = deserialize_message(data, event_class)
        return event.node == '/asagao' and any(
            p.name == 'gamma_inner' and p.value.double_value in GAMMA.values()
            for p in event.changed_parameters)

    cases, classes = _file_cases(output, our_set)
    assert {case['label'] for case in cases} == {FLOWER, DIAGNOSTICS, PARAMETER_EVENTS}
    decoded = _check_parsed(viewer_decode(cases), cases, classes)
    _check_scene(decoded, gamma=next(
        p['value']['double_value'] for p in decoded[PARAMETER_EVENTS]['changed_parameters']
        if p['name'] == 'gamma_inner'))


def test_both_viewers_parse_and_decode_a_render(tmp_path):
    path = tmp_path / 'render.mcap'
    render.render(str(path), end_hours=0.5, max_short_steps=50,
                  start_ns=1_750_000_000_000_000_000)
    cases, classes = _file_cases(path)
    assert {case['label'] for case in cases} == {c[0] for c in render.TOPICS}
    _check_scene(_check_parsed(viewer_decode(cases), cases, classes))


def test_a_schema_whose_sections_say_pkg_msg_type_is_refused_by_both():
    """The form the bridge once advertised: the parsers fail on it, so the tests above
    would catch its return."""
    text = recording.message_definition('visualization_msgs/msg/Marker').replace(
        'MSG: std_msgs/Header', 'MSG: std_msgs/msg/Header')
    result = viewer_decode([{'label': 'x', 'name': 'visualization_msgs/msg/Marker',
                             'encoding': 'ros2msg', 'schema': text}])['x']
    for parser in PARSER_NAMES:
        assert "top level type definition for 'std_msgs/Header'" in result[parser]['error']
