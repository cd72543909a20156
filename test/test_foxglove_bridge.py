"""asagao_foxglove as msg_docs/asagao_foxglove.md starts it, seen by a WebSocket client.

``asagao_sim --ros-args --params-file params/flower.yaml`` and ``asagao_foxglove --port P
--legacy-port Q`` run as the console scripts in ``.venv/bin`` on a ROS domain of their own
(62-66) with free ports. Once per subprotocol (``foxglove.sdk.v1`` on P, Foxglove's;
``foxglove.websocket.v1`` on Q, Lichtblick's) a ``websockets`` client does what a viewer
does: serverInfo, the advertised channels and services, subscribe to the flower, set
``gamma_inner`` (and an out-of-range value), call pause. Everything it receives is decoded
by ``rosbags`` (its own CDR code) from the schema text the bridge advertised, as Foxglove
decodes it from that text; the node's state is checked independently with rclpy.
"""
import asyncio
import itertools
import json
import os
import re
import signal
import socket
import struct
import subprocess
import threading
import time
from pathlib import Path

import pytest
import websockets
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

from asagao_ros import recording

# Subprocesses, whole fades or sweeps: out of `make test-fast`.
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
BIN = REPO / '.venv' / 'bin'
START_TIMEOUT_S = 300.0     # a first start may compile the Numba kernels (minutes on a busy machine)
STEP_TIMEOUT_S = 15.0       # one answer from the bridge (a parameter set, a frame, a call)
EXIT_TIMEOUT_S = 20.0
FLOWER = '/asagao/flower'
SDK, LEGACY = 'foxglove.sdk.v1', 'foxglove.websocket.v1'
# Domains of this file only (other suites on this machine use others).
_DOMAINS = itertools.cycle(range(62, 67))


# ----- processes ---------------------------------------------------------------------------

def _env():
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(next(_DOMAINS)),
               PYTHONUNBUFFERED='1')
    return env


def _free_ports(count):
    socks = [socket.socket() for _ in range(count)]
    try:
        for s in socks:
            s.bind(('127.0.0.1', 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


class Proc:
    """A child process whose output is collected by threads (so it never blocks)."""

    def __init__(self, cmd, env):
        self.lines = []
        self.proc = subprocess.Popen([str(c) for c in cmd], cwd=REPO, env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line)

    @property
    def text(self):
        return ''.join(self.lines)

    def wait_for(self, pattern, timeout=START_TIMEOUT_S):
        """The first match of ``pattern`` in the output; fails if the process ends first."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            match = re.search(pattern, self.text)
            if match:
                return match
            assert self.proc.poll() is None, f'exited with {self.proc.returncode}:\n{self.text}'
            time.sleep(0.05)
        pytest.fail(f'no {pattern!r} within {timeout:g} s:\n{self.text}')

    def stop(self):
        """SIGINT and the exit code (killed, and failed, if it hangs)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=EXIT_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
                pytest.fail(f'did not stop on SIGINT:\n{self.text}')
        self._reader.join(timeout=5.0)
        return self.proc.returncode


class RosProbe:
    """An rclpy node on the live domain: the node's parameters and the flower's
    subscriber count, seen without the bridge."""

    def __init__(self, domain_id):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter_client import AsyncParameterClient
        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('foxglove_test_probe', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.params = AsyncParameterClient(self.node, '/asagao')

    def parameter(self, name):
        """The node's value of ``name`` now (rclpy's parameter service)."""
        # A request sent before discovery matched the service is lost (seen once in CI).
        assert self.params.wait_for_services(timeout_sec=STEP_TIMEOUT_S), \
            'the parameter services of /asagao were not discovered'
        future = self.params.get_parameters([name])
        self.executor.spin_until_future_complete(future, timeout_sec=STEP_TIMEOUT_S)
        assert future.done(), f'no answer for {name}'
        value = future.result().values[0]
        return value.double_value

    def flower_subscribers(self):
        """How many subscriptions /asagao/flower has (the node waits for the first)."""
        self.executor.spin_once(timeout_sec=0.05)
        return self.node.count_subscribers(FLOWER)

    def close(self):
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


@pytest.fixture(scope='module')
def live():
    """The simulator (flower scene) and the bridge on free ports, as the docs start them."""
    env = _env()
    sdk_port, legacy_port = _free_ports(2)
    sim = Proc([BIN / 'asagao_sim', '--ros-args', '--params-file', 'params/flower.yaml'], env)
    bridge = Proc([BIN / 'asagao_foxglove', '--port', sdk_port, '--legacy-port', legacy_port],
                  env)
    probe = None
    try:
        sim.wait_for(r'2500 triangles')
        bridge.wait_for(r'open ws://')
        probe = RosProbe(int(env['ROS_DOMAIN_ID']))
        urls = {SDK: f'ws://127.0.0.1:{sdk_port}', LEGACY: f'ws://127.0.0.1:{legacy_port}'}
        yield {'urls': urls, 'bridge': bridge, 'sim': sim, 'probe': probe}
        assert bridge.stop() == 0, bridge.text
        assert 'Traceback' not in bridge.text and 'Callback failed' not in bridge.text, \
            bridge.text
    finally:
        if probe is not None:
            probe.close()
        for proc in (bridge, sim):
            if proc.proc.poll() is None:
                proc.proc.kill()
                proc.proc.wait()


# ----- the client ----------------------------------------------------------------------------

def _typestore(schema_name, schema_text):
    """A rosbags type store that knows only what the advertised schema text says."""
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(schema_text, schema_name))
    return store


class Viewer:
    """A Foxglove WebSocket client: JSON and binary messages, waited for by predicate."""

    def __init__(self, ws):
        self.ws = ws
        self.backlog = []

    async def next(self, match, timeout=STEP_TIMEOUT_S):
        """The first message (parsed JSON dict or bytes) for which ``match`` is true."""
        for i, message in enumerate(self.backlog):
            if match(message):
                return self.backlog.pop(i)
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f'no matching message within {timeout:g} s; got '
                                     + repr([m if isinstance(m, dict) else m[:1]
                                             for m in self.backlog][-20:]))
            raw = await asyncio.wait_for(self.ws.recv(), left)
            message = json.loads(raw) if isinstance(raw, str) else raw
            if match(message):
                return message
            # Kept for a later wait (an event may come before the reply that caused it);
            # bounded, as the flower streams 300 kB ten times a second.
            self.backlog = self.backlog[-200:] + [message]

    async def op(self, name, **fields):
        return await self.next(lambda m: isinstance(m, dict) and m.get('op') == name
                               and all(m.get(k) == v for k, v in fields.items()))

    async def send(self, **message):
        await self.ws.send(json.dumps(message))

    async def message_on(self, subscription_id):
        """The payload of the next Message Data (opcode 1) of ``subscription_id``."""
        data = await self.next(lambda m: isinstance(m, bytes) and m[0] == 1
                               and struct.unpack_from('<I', m, 1)[0] == subscription_id)
        return data[1 + 4 + 8:]

    async def set_parameter(self, name, value, request_id):
        await self.send(op='setParameters', id=request_id,
                        parameters=[{'name': name, 'value': value, 'type': 'float64'}])
        reply = await self.op('parameterValues', id=request_id)
        return {p['name']: p['value'] for p in reply['parameters']}

    async def call(self, service, request, call_id):
        """Call ``service`` (an advertised service dict) with ``request`` (a dict of its
        request fields), CDR from the advertised schema; the decoded response."""
        store = get_typestore(Stores.EMPTY)
        names = []
        for part in (service['request'], service['response']):
            types = get_types_from_msg(part['schema'], part['schemaName'])
            store.register(types)
            names.append(next(iter(types)))     # as rosbags files it (pkg/srv/msg/T_Request)
        req_name, res_name = names
        payload = store.serialize_cdr(store.types[req_name](**request), req_name)
        encoding = b'cdr'
        await self.ws.send(struct.pack('<BIII', 2, service['id'], call_id, len(encoding))
                           + encoding + payload)
        data = await self.next(lambda m: (isinstance(m, bytes) and m[0] == 3
                                          and struct.unpack_from('<I', m, 5)[0] == call_id)
                               or (isinstance(m, dict) and m.get('op') == 'serviceCallFailure'
                                   and m.get('callId') == call_id))
        assert isinstance(data, bytes), f'service call failed: {data}'
        (length,) = struct.unpack_from('<I', data, 9)
        assert data[13:13 + length] == encoding
        return store.deserialize_cdr(data[13 + length:], res_name)


async def _session(url, subprotocol, probe, gamma):
    """One viewer's session; returns what it measured."""
    measured = {}
    async with websockets.connect(url, subprotocols=[subprotocol], max_size=None,
                                  open_timeout=STEP_TIMEOUT_S) as ws:
        assert ws.subprotocol == subprotocol
        viewer = Viewer(ws)
        info = await viewer.op('serverInfo')
        assert {'parameters', 'parametersSubscribe', 'services'} <= set(info['capabilities'])
        channels = {}
        while set(channels) != {FLOWER, '/diagnostics', '/parameter_events'}:
            for channel in (await viewer.op('advertise'))['channels']:
                channels[channel['topic']] = channel
        services = {}
        while set(services) != {'/asagao/pause', '/asagao/step', '/asagao/reset'}:
            for service in (await viewer.op('advertiseServices'))['services']:
                services[service['name']] = service
        for channel in channels.values():
            assert (channel['encoding'], channel['schemaEncoding']) == ('cdr', 'ros2msg')
            # The text a recording holds, section lines 'MSG: pkg/Type' as rosbag2 writes
            # them (with pkg/msg/Type, Foxglove's and Lichtblick's parsers fail).
            assert channel['schema'] == recording.message_definition(channel['schemaName'])
            lines = re.findall(r'^MSG: .*$', channel['schema'], re.MULTILINE)
            assert lines and all(re.fullmatch(r'MSG: \w+/\w+', line) for line in lines), lines
        stores = {topic: _typestore(c['schemaName'], c['schema'])
                  for topic, c in channels.items()}

        def decode(topic, payload):
            return stores[topic].deserialize_cdr(payload, channels[topic]['schemaName'])

        # The flower: the current mesh even though it was published before we came.
        await viewer.send(op='subscribe', subscriptions=[
            {'id': 1, 'channelId': channels[FLOWER]['id']},
            {'id': 2, 'channelId': channels['/diagnostics']['id']},
            {'id': 3, 'channelId': channels['/parameter_events']['id']}])
        start = time.perf_counter()
        marker = decode(FLOWER, await viewer.message_on(1))
        measured['first_flower_s'] = time.perf_counter() - start
        assert marker.type == 11 and marker.header.frame_id == 'asagao'   # TRIANGLE_LIST
        assert len(marker.points) == 3 * 2500 and len(marker.colors) == 3 * 2500
        # The bridge subscribed for us; the probe's graph sees it once discovery has run.
        deadline = time.monotonic() + 10.0
        while probe.flower_subscribers() < 1 and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        assert probe.flower_subscribers() >= 1

        # gamma_inner through setParameters: the node's value changes.
        name = '/asagao.gamma_inner'
        await viewer.send(op='subscribeParameterUpdates', parameterNames=[name])
        start = time.perf_counter()
        assert await viewer.set_parameter(name, gamma, 'set-ok') == {name: gamma}
        measured['set_parameter_s'] = time.perf_counter() - start
        assert probe.parameter('gamma_inner') == gamma
        # ... and the ParameterEvent the node published comes through, spec CDR.
        while True:
            event = decode('/parameter_events', await viewer.message_on(3))
            changed = {p.name: p.value.double_value for p in event.changed_parameters}
            if event.node == '/asagao' and changed.get('gamma_inner') == gamma:
                break
        # Out of range (asagao_ros/core/parameters.py: [0, 0.95]): refused, old value kept.
        assert await viewer.set_parameter(name, 2.0, 'set-bad') == {name: gamma}
        status = await viewer.op('status')
        assert status['level'] == 1 and 'gamma_inner' in status['message'] \
            and '0.95' in status['message'], status
        assert probe.parameter('gamma_inner') == gamma
        await viewer.send(op='getParameters', parameterNames=[], id='all')
        listed = {p['name']: p.get('value')
                  for p in (await viewer.op('parameterValues', id='all'))['parameters']}
        assert listed[name] == gamma and '/asagao.tau_s' in listed, sorted(listed)

        # pause: running first (a previous session paused it), then paused.
        await viewer.call(services['/asagao/pause'], {'data': False}, 10)
        response = await viewer.call(services['/asagao/pause'], {'data': True}, 11)
        assert response.success and response.message.startswith('paused at plant time'), \
            response.message
        while True:
            array = decode('/diagnostics', await viewer.message_on(2))
            if array.status[0].message == 'paused':
                break
        step = await viewer.call(services['/asagao/step'], {}, 12)
        assert step.success, step.message
    return measured


@pytest.mark.parametrize('subprotocol', [SDK, LEGACY])
def test_a_viewer_watches_and_steers_the_flower(live, subprotocol):
    gamma = {SDK: 0.5, LEGACY: 0.4}[subprotocol]
    measured = asyncio.run(_session(live['urls'][subprotocol], subprotocol, live['probe'],
                                    gamma))
    print(f'{subprotocol}: first flower {measured["first_flower_s"] * 1e3:.0f} ms after '
          f'subscribing, setParameters round trip {measured["set_parameter_s"] * 1e3:.0f} ms')


def test_the_bridge_subscribes_to_the_flower_only_while_a_viewer_does(live):
    """So it never stands in for the recorder the simulator waits for."""
    probe = live['probe']

    def subscribers_become(count):
        deadline = time.monotonic() + STEP_TIMEOUT_S
        while probe.flower_subscribers() != count and time.monotonic() < deadline:
            time.sleep(0.05)
        return probe.flower_subscribers() == count

    assert subscribers_become(0)

    async def watch():
        async with websockets.connect(live['urls'][SDK], subprotocols=[SDK],
                                      max_size=None) as ws:
            viewer = Viewer(ws)
            channel = next(c for c in (await viewer.op('advertise'))['channels']
                           if c['topic'] == FLOWER)
            await viewer.send(op='subscribe', subscriptions=[{'id': 5,
                                                              'channelId': channel['id']}])
            await viewer.message_on(5)
            return await asyncio.get_running_loop().run_in_executor(None, subscribers_become, 1)

    assert asyncio.run(watch())
    assert subscribers_become(0)


def test_the_live_layout_names_what_the_bridge_serves(live):
    """msg_docs/foxglove-live-layout.json: every topic, service, request field and
    diagnostics key it names is one the bridge serves."""
    with open(REPO / 'msg_docs' / 'foxglove-live-layout.json', encoding='utf-8') as f:
        layout = json.load(f)
    configs = layout['configById']
    placed = set(re.findall(r'"([\w ]+![\w-]+)"', json.dumps(layout['layout'])))
    assert placed == set(configs)
    kinds = {key.split('!')[0] for key in configs}
    assert {'3D', 'Parameters', 'CallService', 'Plot', 'RawMessages'} <= kinds

    async def served():
        async with websockets.connect(live['urls'][SDK], subprotocols=[SDK],
                                      max_size=None) as ws:
            viewer = Viewer(ws)
            channels = {c['topic']: c for c in (await viewer.op('advertise'))['channels']}
            services = {s['name']: s for s in (await viewer.op('advertiseServices'))['services']}
            diagnostics = channels['/diagnostics']
            await viewer.send(op='subscribe', subscriptions=[{'id': 9,
                                                              'channelId': diagnostics['id']}])
            array = _typestore(diagnostics['schemaName'], diagnostics['schema']).deserialize_cdr(
                await viewer.message_on(9), diagnostics['schemaName'])
            return channels, services, {kv.key for kv in array.status[0].values}

    channels, services, keys = asyncio.run(served())
    three_d = next(v for k, v in configs.items() if k.startswith('3D!'))
    assert three_d['followTf'] == 'asagao'
    assert [t for t, v in three_d['topics'].items() if v['visible']] == [FLOWER]
    for key, config in configs.items():
        if key.startswith('CallService!'):
            service = services[config['serviceName']]
            fields = set(re.findall(r'^\w+ (\w+)', service['request']['schema'], re.MULTILINE))
            assert set(json.loads(config['requestPayload'])) <= fields, key
        if key.startswith('Plot!'):
            for series in config['paths']:
                assert series['value'].split('.')[0] in channels
                assert set(re.findall(r'\{key=="(\w+)"\}', series['value'])) <= keys
        if key.startswith('RawMessages!'):
            assert config['topicPath'].split('.')[0] in channels


def test_a_port_in_use_is_a_clear_error():
    (port,) = _free_ports(1)
    with socket.socket() as taken:
        taken.bind(('127.0.0.1', port))
        taken.listen()
        result = subprocess.run([BIN / 'asagao_foxglove', '--port', str(port),
                                 '--legacy-port', '-1'], env=_env(), cwd=REPO,
                                capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stdout + result.stderr
    assert f'127.0.0.1:{port}' in result.stderr and 'in use' in result.stderr, result.stderr
    assert 'Traceback' not in result.stderr


def test_a_stalled_ros_teardown_ends_within_its_deadline_with_exit_0_and_the_stacks(
        stalled_teardown_cmd):
    """After SIGINT the servers close; if rclpy's teardown then hangs (the bridge's
    shutdown did once in CI), it still ends within shutdown.TEARDOWN_TIMEOUT_S, exit 0, and prints the
    threads' stacks naming the stalled call."""
    from asagao_ros.shutdown import TEARDOWN_TIMEOUT_S
    bridge = Proc(stalled_teardown_cmd('asagao_ros.foxglove_bridge', '--port', 0,
                                       '--legacy-port', 0), _env())
    try:
        port = int(bridge.wait_for(rf'{SDK} on ws://127\.0\.0\.1:(\d+)').group(1))
        bridge.wait_for('bridging /asagao')
        asked = time.monotonic()
        bridge.proc.send_signal(signal.SIGINT)
        bridge.proc.wait(timeout=TEARDOWN_TIMEOUT_S + EXIT_TIMEOUT_S)
        took_s = time.monotonic() - asked
        bridge._reader.join(timeout=5.0)
    finally:
        if bridge.proc.poll() is None:
            bridge.proc.kill()
            bridge.proc.wait()
    assert bridge.proc.returncode == 0, bridge.text
    assert TEARDOWN_TIMEOUT_S - 0.5 < took_s < TEARDOWN_TIMEOUT_S + 5.0, took_s
    assert 'shutdown did not finish' in bridge.text and 'stalled_teardown' in bridge.text
    assert 'Traceback' not in bridge.text, bridge.text
    with pytest.raises(ConnectionRefusedError):    # the server was closed before the stall
        socket.create_connection(('127.0.0.1', port), timeout=2.0).close()


def test_run_all_starts_the_bridge_prints_the_url_and_ends_with_the_fade(tmp_path):
    sdk_port, legacy_port = _free_ports(2)
    run = Proc([REPO / '.venv' / 'bin' / 'python', '-m', 'asagao_ros.run_all',
                '--params-file', 'params/pillar.yaml', '--output', tmp_path / 'fade.mcap',
                '--param', 'plant_hours_per_second:=0.5', '--param', 'end_time_h:=0.5',
                '--foxglove-port', sdk_port, '--foxglove-legacy-port', legacy_port], _env())
    try:
        run.wait_for(rf'Open Foxglove: ws://127\.0\.0\.1:{sdk_port}')
        assert f'ws://127.0.0.1:{legacy_port}' in run.text
        run.wait_for(rf'asagao_foxglove: {SDK} on ws://127\.0\.0\.1:{sdk_port}')
        run.proc.wait(timeout=120.0)
        run._reader.join(timeout=5.0)
        assert run.proc.returncode == 0, run.text
        assert 'the fade is finished' in run.text and 'Traceback' not in run.text, run.text
    finally:
        if run.proc.poll() is None:
            run.proc.kill()
            run.proc.wait()
