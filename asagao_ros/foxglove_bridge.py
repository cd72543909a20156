"""asagao_foxglove: watch and steer a live asagao_sim from Foxglove or Lichtblick.

    asagao_foxglove [--host 127.0.0.1] [--port 8765] [--legacy-port 8766] [--node /asagao ...]
    python -m asagao_ros.foxglove_bridge ...

An rclpy node (``/asagao_foxglove``) that serves the simulator node(s) named by ``--node``
over the Foxglove WebSocket protocol, on two ports because the two kinds of client speak
two subprotocols and no one library here serves both:

* ``--port`` (default 8765, Foxglove's default): ``foxglove.sdk.v1``, the current Foxglove
  app, served by the ``foxglove-sdk`` package. Its server is in Rust and answers any other
  subprotocol with HTTP 400 during the handshake, which Python cannot hook.
* ``--legacy-port`` (default 8766; -1 = none): ``foxglove.websocket.v1``, Lichtblick and
  Foxglove Studio 1.x, served by the ``foxglove-websocket`` package (asyncio).

One port negotiating both would need a relay in front of the two servers, copying every
~300 kB flower message once more in Python; two ports cost the Lichtblick user one digit.

Both serve the same thing (msg_docs/asagao_foxglove.md):

* channels, encoding ``cdr``, schema encoding ``ros2msg``, the schema text a recording
  holds (:func:`asagao_ros.recording.message_definition`: the .msg text, each used type
  after a line of 80 ``=`` and ``MSG: pkg/Type`` as rosbag2 writes it, the form the
  fields name, which Foxglove's and Lichtblick's parsers need): ``<node>/flower`` per node,
  ``/diagnostics``, ``/parameter_events``. The bytes are CDR as the specification has it
  (:class:`asagao_ros.recording.SpecCdr`: rclpy's padding of empty 8-byte sequences, as in
  every ParameterEvent, re-encoded). A ROS topic is subscribed only while some client
  subscribes to its channel, so the bridge never counts as the subscriber the simulator
  waits for (``wait_for_subscriber_s``, the recorder); a client joining later still gets
  the current mesh (the flower is transient local).
* parameters: ``<node>.<parameter>`` (e.g. ``/asagao.gamma_inner``), read and set through
  the node's own parameter services, so the node validates every set. A refused value
  keeps its old value in the reply and the node's reason comes back as a status message
  (level warning). Clients may subscribe to parameter updates (from /parameter_events).
* services ``<node>/pause`` (std_srvs/srv/SetBool), ``<node>/step`` and ``<node>/reset``
  (std_srvs/srv/Trigger), request and response in CDR, forwarded to the node.

Exit codes: 0 after SIGINT/SIGTERM, 2 for bad arguments or a port already in use.
"""
import argparse
import asyncio
import base64
import logging
import queue
import re
import signal
import sys
import threading
import time
import warnings

import foxglove
import rclpy
from foxglove.websocket import Capability, ServerListener
from rcl_interfaces.msg import ParameterEvent, ParameterType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.signals import SignalHandlerOptions

from asagao_ros import recording, shutdown, topics

with warnings.catch_warnings():
    # foxglove-websocket 0.1.4 imports websockets' legacy server (deprecated since
    # websockets 14, still shipped in the pinned 17.4); that is all it needs.
    warnings.simplefilter('ignore', DeprecationWarning)
    from foxglove_websocket.server import FoxgloveServer, FoxgloveServerListener
    from foxglove_websocket.types import StatusLevel as LegacyStatusLevel

PROG = 'asagao_foxglove'
DEFAULT_HOST = topics.FOXGLOVE_HOST
DEFAULT_PORT = topics.FOXGLOVE_PORT
DEFAULT_LEGACY_PORT = topics.FOXGLOVE_LEGACY_PORT
SDK_SUBPROTOCOL = topics.FOXGLOVE_SUBPROTOCOL
LEGACY_SUBPROTOCOL = topics.FOXGLOVE_LEGACY_SUBPROTOCOL
BRIDGE_NODE_NAME = 'asagao_foxglove'

# How long a client's request waits for the simulator's parameter or service server [s]:
# a ~/reset that rebuilds the scene takes about 0.2 s, a first start compiles for longer.
_ROS_CALL_TIMEOUT_S = 10.0
# How long a request waits for the service to appear in the graph [s].
_SERVICE_WAIT_S = 2.0
# How long the legacy server may take to start listening [s] (about 50 ms here).
_SERVER_START_TIMEOUT_S = 10.0
# Longest the executor waits before looking at the stop flag again [s].
_STOP_CHECK_PERIOD_S = 0.1
# Flower messages in flight to the legacy server per channel before newer ones are dropped:
# a slow client then sees the latest mesh late instead of a growing queue.
_LEGACY_MAX_IN_FLIGHT = 4

# The services the bridge forwards, as (relative name, ROS type).
SERVICES = tuple((name, topics.SERVICE_TYPES[name])
                 for name in (topics.PAUSE, topics.STEP, topics.RESET))
# Global topics, bridged once whatever the nodes.
_GLOBAL_TOPICS = (topics.DIAGNOSTICS, topics.PARAMETER_EVENTS)

_log = logging.getLogger(PROG)


# ----- schemas -------------------------------------------------------------------------------
def service_schemas(srv_type):
    """``((request name, request text), (response name, response text))`` of a ROS 2
    service type such as 'std_srvs/srv/SetBool', each a ``ros2msg`` schema, split from the
    installed .srv at its ``---`` line (the std_srvs types use no other message types)."""
    package, namespace, name = srv_type.split('/')
    # recording finds interface files in a full ROS install and in a venv of ROS wheels.
    text = recording.interface_text(package, namespace, name, '.srv')
    parts = re.split(r'^---[ \t]*$', text, maxsplit=1, flags=re.MULTILINE)
    if len(parts) != 2:
        raise LookupError(f'{srv_type}: no --- line in its .srv file')
    request, response = (part.strip('\n') + '\n' for part in parts)
    return (f'{srv_type}_Request', request), (f'{srv_type}_Response', response)


def _service_class(srv_type):
    package, namespace, name = srv_type.split('/')
    module = __import__(f'{package}.{namespace}', fromlist=[name])
    cls = getattr(module, name)
    for part in (cls.Request, cls.Response):
        # Forwarded as rclpy (de)serializes them: only right for types whose rclpy CDR is
        # the specification's (no 8-byte sequences), which SpecCdr's check tells.
        if not recording.rclpy_is_spec(part):
            raise LookupError(f'{srv_type}: rclpy CDR differs from the spec for this type')
    return cls


# ----- parameter values ------------------------------------------------------------------
#: ROS parameter type -> the protocol's type hint (None: the JSON value says it).
_TYPE_HINTS = {
    ParameterType.PARAMETER_DOUBLE: 'float64',
    ParameterType.PARAMETER_DOUBLE_ARRAY: 'float64_array',
    ParameterType.PARAMETER_BYTE_ARRAY: 'byte_array',
}


def from_ros_value(value_msg):
    """``(value, type hint)`` of an rcl_interfaces ParameterValue as the protocol carries
    it (JSON value; byte arrays base64), or None for an unset parameter."""
    if value_msg.type == ParameterType.PARAMETER_NOT_SET:
        return None
    value = parameter_value_to_python(value_msg)
    if value_msg.type == ParameterType.PARAMETER_BYTE_ARRAY:
        value = base64.b64encode(bytes(b[0] if isinstance(b, bytes) else b
                                       for b in value)).decode('ascii')
    elif value_msg.type in (ParameterType.PARAMETER_DOUBLE_ARRAY,):
        value = [float(v) for v in value]
    elif isinstance(value, (list, tuple)) or hasattr(value, 'tolist'):
        value = list(value.tolist() if hasattr(value, 'tolist') else value)
    return value, _TYPE_HINTS.get(value_msg.type)


def to_ros_parameter(name, value, type_hint=None, current_type=None):
    """An rclpy Parameter ``name`` from a protocol value and type hint.

    ``current_type`` (the parameter's ROS type now, if known) settles what JSON cannot
    say: a whole number for a double, an empty list. Raises ValueError for a value the
    protocol's types cannot carry into ROS.
    """
    t = Parameter.Type
    if type_hint == 'byte_array':
        return Parameter(name, t.BYTE_ARRAY, list(base64.b64decode(value)))
    if type_hint == 'float64':
        return Parameter(name, t.DOUBLE, float(value))
    if type_hint == 'float64_array':
        return Parameter(name, t.DOUBLE_ARRAY, [float(v) for v in value])
    if isinstance(value, bool):
        return Parameter(name, t.BOOL, value)
    if isinstance(value, int):
        if current_type == ParameterType.PARAMETER_DOUBLE:
            return Parameter(name, t.DOUBLE, float(value))
        return Parameter(name, t.INTEGER, value)
    if isinstance(value, float):
        return Parameter(name, t.DOUBLE, value)
    if isinstance(value, str):
        return Parameter(name, t.STRING, value)
    if isinstance(value, (list, tuple)):
        values = list(value)
        array_types = {ParameterType.PARAMETER_BOOL_ARRAY: t.BOOL_ARRAY,
                       ParameterType.PARAMETER_INTEGER_ARRAY: t.INTEGER_ARRAY,
                       ParameterType.PARAMETER_DOUBLE_ARRAY: t.DOUBLE_ARRAY,
                       ParameterType.PARAMETER_STRING_ARRAY: t.STRING_ARRAY}
        if not values and current_type in array_types:
            return Parameter(name, array_types[current_type], [])
        if values and all(isinstance(v, bool) for v in values):
            return Parameter(name, t.BOOL_ARRAY, values)
        if values and all(isinstance(v, str) for v in values):
            return Parameter(name, t.STRING_ARRAY, values)
        if values and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                          for v in values):
            if all(isinstance(v, int) for v in values) \
                    and current_type != ParameterType.PARAMETER_DOUBLE_ARRAY:
                return Parameter(name, t.INTEGER_ARRAY, values)
            return Parameter(name, t.DOUBLE_ARRAY, [float(v) for v in values])
    raise ValueError(f'{name}: a value of {value!r} cannot be a ROS parameter')


def _shown(value):
    return f'{value:.6g}' if isinstance(value, float) else repr(value)


class BridgeError(RuntimeError):
    """A client's request could not be carried out (its message goes to the client)."""


# ----- the ROS side --------------------------------------------------------------------------
class FoxgloveBridge(Node):
    """The ROS side of the bridge: topic relays, parameter and service forwarding.

    Servers (:class:`SdkServer`, :class:`LegacyServer`) call the public methods from their
    own threads; those block on rclpy futures that this node's executor (spun by the
    caller, in another thread) completes. Subscriptions are made and destroyed only on the
    executor's thread (requests are queued and a guard condition wakes it).
    """

    def __init__(self, nodes=(topics.NODE_NAME,), node_name=BRIDGE_NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self.bridged_nodes = tuple(nodes)
        if not self.bridged_nodes:
            raise ValueError('no node to bridge')
        for node in self.bridged_nodes:
            topics.resolve(topics.FLOWER, node)     # raises for a name that is not absolute
        # (absolute topic, ROS type, QoS) of every channel, in advertising order.
        self.channels = []
        for node in self.bridged_nodes:
            self.channels.append((topics.resolve(topics.FLOWER, node),
                                  topics.TOPIC_TYPES[topics.FLOWER], topics.FLOWER_QOS))
        for topic in _GLOBAL_TOPICS:
            self.channels.append((topic, topics.TOPIC_TYPES[topic], topics.TOPIC_QOS[topic]))
        self._channel = {topic: (type_name, qos) for topic, type_name, qos in self.channels}
        self._cdr = {topic: recording.spec_cdr(type_name) for topic, type_name, _ in self.channels}
        self._latched = {topic for topic, _, qos in self.channels
                         if qos.durability == topics.FLOWER_QOS.durability}
        self._servers = []
        self._lock = threading.Lock()
        self._subscribers = {topic: 0 for topic in self._channel}
        self._relay_subscriptions = {}
        self._latest = {}
        self._requests = queue.SimpleQueue()
        self._wake = self.create_guard_condition(self._drain_requests)

        self._param_clients = {node: AsyncParameterClient(self, node)
                               for node in self.bridged_nodes}
        # The bridged nodes' parameter values as last seen ({node: {name: ParameterValue
        # msg}}, under _lock): from getParameters replies and /parameter_events. A set
        # takes a value's ROS type and a refused value's old value from here, so it is one
        # round trip to the node.
        self._known = {node: {} for node in self.bridged_nodes}
        #: Foxglove service name -> (ROS client, service class).
        self.forwarded_services = {}
        for node in self.bridged_nodes:
            for name, srv_type in SERVICES:
                cls = _service_class(srv_type)
                full = topics.resolve(name, node)
                self.forwarded_services[full] = (self.create_client(cls, full), cls, srv_type)
        # Always subscribed (parameter updates for the clients); its channel relays from here.
        self._events_sub = self.create_subscription(
            ParameterEvent, topics.PARAMETER_EVENTS, self._on_parameter_event,
            topics.PARAMETER_EVENTS_QOS, raw=True)

    # ----- servers and subscriptions ----------------------------------------------------
    def add_server(self, server):
        """Deliver channel messages and parameter updates to ``server`` from now on."""
        with self._lock:
            self._servers.append(server)

    def remove_server(self, server):
        """Stop delivering to ``server``."""
        with self._lock:
            if server in self._servers:
                self._servers.remove(server)

    def subscriber_added(self, topic, server):
        """A client of ``server`` subscribed to the channel of ``topic`` (any thread)."""
        self._post(self._on_subscriber_added, topic, server)

    def subscriber_removed(self, topic):
        """A client unsubscribed from (or left) the channel of ``topic`` (any thread)."""
        self._post(self._on_subscriber_removed, topic)

    def _post(self, fn, *args):
        self._requests.put((fn, args))
        self._wake.trigger()

    def _drain_requests(self):
        while True:
            try:
                fn, args = self._requests.get_nowait()
            except queue.Empty:
                return
            fn(*args)

    def _on_subscriber_added(self, topic, server):
        if topic not in self._subscribers:
            return
        self._subscribers[topic] += 1
        if topic == topics.PARAMETER_EVENTS:
            return      # always subscribed
        if topic not in self._relay_subscriptions:
            type_name, qos = self._channel[topic]
            # A transient-local topic hands the new subscription its current message.
            self._relay_subscriptions[topic] = self.create_subscription(
                recording.message_class(type_name), topic,
                lambda data, topic=topic: self._relay(topic, data), qos, raw=True)
            self.get_logger().info(f'subscribed to {topic} for Foxglove')
        elif topic in self._latest:
            # Already subscribed: the ROS message it would get went out before this client
            # came, so it gets the latest again.
            server.publish(topic, *self._latest[topic])

    def _on_subscriber_removed(self, topic):
        if topic not in self._subscribers or self._subscribers[topic] == 0:
            return
        self._subscribers[topic] -= 1
        if self._subscribers[topic] == 0 and topic in self._relay_subscriptions:
            self.destroy_subscription(self._relay_subscriptions.pop(topic))
            self._latest.pop(topic, None)
            self.get_logger().info(f'unsubscribed from {topic}: no Foxglove client left')

    def _relay(self, topic, data):
        if not self._subscribers.get(topic):
            return
        log_time_ns = time.time_ns()
        try:
            data = self._cdr[topic].normalize(data)
        except Exception as err:  # one odd message must not stop the relay
            self.get_logger().warning(f'{topic}: passing the bytes on as received: {err}')
        if topic in self._latched:
            self._latest[topic] = (data, log_time_ns)
        with self._lock:
            servers = list(self._servers)
        for server in servers:
            server.publish(topic, data, log_time_ns)

    def _on_parameter_event(self, data):
        self._relay(topics.PARAMETER_EVENTS, data)
        event = deserialize_message(bytes(data), ParameterEvent)
        if event.node not in self.bridged_nodes:
            return
        with self._lock:
            known = self._known[event.node]
            for param in list(event.new_parameters) + list(event.changed_parameters):
                known[param.name] = param.value
            for param in event.deleted_parameters:
                known.pop(param.name, None)
        updates = []
        for param in list(event.new_parameters) + list(event.changed_parameters):
            value = from_ros_value(param.value)
            if value is not None:
                updates.append((f'{event.node}.{param.name}',) + value)
        if updates:
            with self._lock:
                servers = list(self._servers)
            for server in servers:
                server.publish_parameters(updates)

    # ----- blocking calls, from the servers' threads -------------------------------------
    def _wait(self, future, what, cancel=None):
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        if not done.wait(_ROS_CALL_TIMEOUT_S):
            if cancel is not None:
                cancel(future)
            raise BridgeError(f'{what}: no answer within {_ROS_CALL_TIMEOUT_S:g} s')
        if future.exception() is not None:
            raise BridgeError(f'{what}: {future.exception()}')
        return future.result()

    def _parameter_client(self, node):
        client = self._param_clients[node]
        if not client.services_are_ready() and not client.wait_for_services(_SERVICE_WAIT_S):
            raise BridgeError(f'the parameter services of {node} are not available '
                              '(is asagao_sim running on this ROS_DOMAIN_ID?)')
        return client

    def split_name(self, full_name):
        """``(node, parameter)`` of a protocol parameter name ``<node>.<parameter>``; with
        one bridged node a bare parameter name is taken as that node's. Raises BridgeError."""
        for node in sorted(self.bridged_nodes, key=len, reverse=True):
            if full_name.startswith(node + '.'):
                return node, full_name[len(node) + 1:]
        if len(self.bridged_nodes) == 1 and not full_name.startswith('/'):
            return self.bridged_nodes[0], full_name
        raise BridgeError(f'{full_name!r} names no parameter of '
                          f'{", ".join(self.bridged_nodes)} (expected <node>.<parameter>)')

    def _get(self, node, names):
        """{name: ParameterValue msg} of ``node``'s ``names``."""
        client = self._parameter_client(node)
        response = self._wait(client.get_parameters(list(names)),
                              f'getting parameters of {node}')
        values = dict(zip(names, response.values))
        with self._lock:
            self._known[node].update(values)
        return values

    def get_parameters(self, full_names=()):
        """``[(full name, value, type hint)]`` of the named parameters, or of every
        parameter of every bridged node when ``full_names`` is empty. Raises BridgeError."""
        by_node = {}
        if full_names:
            for full in full_names:
                node, name = self.split_name(full)
                by_node.setdefault(node, []).append(name)
        else:
            for node in self.bridged_nodes:
                client = self._parameter_client(node)
                listed = self._wait(client.list_parameters(), f'listing parameters of {node}')
                by_node[node] = sorted(listed.result.names)
        result = []
        for node, names in by_node.items():
            if not names:
                continue
            for name, value_msg in self._get(node, names).items():
                value = from_ros_value(value_msg)
                if value is not None:
                    result.append((f'{node}.{name}',) + value)
        return result

    def set_parameters(self, requested):
        """Set ``[(full name, value, type hint)]`` on the nodes, each through the node's own
        validation. Returns ``(values, refusals)``: every named parameter's value afterwards
        (a refused one keeps its old value) and one sentence per refusal, with the node's
        reason. Raises BridgeError when a node cannot be reached.

        One round trip per node: the set itself. The values' ROS types and the old values
        come from what the bridge has seen (:attr:`_known`); only names it has never seen
        (a set before any getParameters) are fetched first."""
        by_node = {}
        refusals = []
        for full, value, hint in requested:
            try:
                node, name = self.split_name(full)
            except BridgeError as err:
                refusals.append(str(err))
                continue
            by_node.setdefault(node, []).append((full, name, value, hint))
        values = []
        for node, items in by_node.items():
            names = [name for _, name, _, _ in items]
            with self._lock:
                before = {name: self._known[node][name] for name in names
                          if name in self._known[node]}
            unseen = [name for name in names if name not in before]
            if unseen:
                before.update(self._get(node, unseen))
            after = dict(before)
            params = []
            for full, name, value, hint in items:
                if value is None:
                    refusals.append(f'{full}: unsetting a parameter is not supported')
                    continue
                try:
                    params.append((full, to_ros_parameter(name, value, hint,
                                                          before[name].type)))
                except ValueError as err:
                    refusals.append(f'{full} = {value!r} refused: {err}')
            if params:
                client = self._parameter_client(node)
                response = self._wait(client.set_parameters([p for _, p in params]),
                                      f'setting parameters of {node}')
                accepted = {}
                for (full, param), result in zip(params, response.results):
                    if result.successful:
                        accepted[param.name] = param.get_parameter_value()
                    else:
                        refusals.append(f'{full} = {_shown(param.value)} refused by {node}: '
                                        f'{result.reason or "no reason given"}')
                after.update(accepted)
                with self._lock:
                    self._known[node].update(accepted)
            for name in names:
                value = from_ros_value(after[name])
                if value is not None:
                    values.append((f'{node}.{name}',) + value)
        return values, refusals

    def call_service(self, service_name, payload):
        """Forward one CDR request to the ROS service ``service_name``; its CDR response.
        Raises BridgeError (unknown or unavailable service, timeout, bad request)."""
        if service_name not in self.forwarded_services:
            raise BridgeError(f'no service {service_name!r}')
        client, cls, srv_type = self.forwarded_services[service_name]
        try:
            request = deserialize_message(bytes(payload), cls.Request)
        except Exception as err:
            raise BridgeError(f'{service_name}: the request is not {srv_type} CDR: {err}')
        if not client.service_is_ready() and not client.wait_for_service(_SERVICE_WAIT_S):
            raise BridgeError(f'{service_name} is not available '
                              '(is asagao_sim running on this ROS_DOMAIN_ID?)')
        response = self._wait(client.call_async(request), f'calling {service_name}',
                              cancel=client.remove_pending_request)
        return serialize_message(response)

    def failed_service_response(self, service_name, reason):
        """A CDR response of ``service_name``'s type saying success false and ``reason``
        (for clients of a server that has no way to report a failed call)."""
        _, cls, _ = self.forwarded_services[service_name]
        return serialize_message(cls.Response(success=False, message=f'bridge: {reason}'))


# ----- the two WebSocket servers ---------------------------------------------------------
class SdkServer(ServerListener):
    """``foxglove.sdk.v1`` (the current Foxglove app) through foxglove-sdk's server.

    The SDK calls the listener methods (``on_*``) from its own threads; they may block on
    the ROS side. Services are answered on the SDK's blocking-task threads. Parameter
    subscriptions are the SDK's own bookkeeping (the listener's defaults): the bridge
    publishes every change it sees on /parameter_events and the SDK sends it to the
    clients that subscribed to that parameter.
    """

    subprotocol = SDK_SUBPROTOCOL

    def __init__(self, bridge, host, port):
        self._bridge = bridge
        self._context = foxglove.Context()
        self._channels = {}
        for topic, type_name, _ in bridge.channels:
            text = recording.message_definition(type_name)
            schema = foxglove.Schema(name=type_name, encoding='ros2msg',
                                     data=text.encode('utf-8'))
            self._channels[topic] = foxglove.Channel(topic, schema=schema,
                                                     message_encoding='cdr',
                                                     context=self._context)
        self._topic_of = {channel.id(): topic for topic, channel in self._channels.items()}
        services = []
        for name, (_, _, srv_type) in bridge.forwarded_services.items():
            (req_name, req_text), (res_name, res_text) = service_schemas(srv_type)
            schema = foxglove.ServiceSchema(
                srv_type,
                request=foxglove.MessageSchema(encoding='cdr', schema=foxglove.Schema(
                    name=req_name, encoding='ros2msg', data=req_text.encode('utf-8'))),
                response=foxglove.MessageSchema(encoding='cdr', schema=foxglove.Schema(
                    name=res_name, encoding='ros2msg', data=res_text.encode('utf-8'))))
            services.append(foxglove.Service(
                name, schema=schema,
                handler=lambda request, name=name: bridge.call_service(name, request.payload)))
        try:
            self._server = foxglove.start_server(
                name=PROG, host=host, port=port,
                capabilities=[Capability.Parameters, Capability.Services],
                server_listener=self, supported_encodings=['cdr'], services=services,
                context=self._context)
        except RuntimeError as err:
            raise OSError(f'{SDK_SUBPROTOCOL} server on {host}:{port}: {err}') from None
        self.host = host
        self.port = self._server.port
        bridge.add_server(self)

    @property
    def url(self):
        """The address to open in the client."""
        return f'ws://{self.host}:{self.port}'

    def stop(self):
        """Stop serving (clients are disconnected)."""
        self._bridge.remove_server(self)
        self._server.stop()

    # Called by the bridge (ROS thread).
    def publish(self, topic, data, log_time_ns):
        """Send one CDR message of ``topic`` to the subscribed clients."""
        self._channels[topic].log(bytes(data), log_time=log_time_ns)

    def publish_parameters(self, values):
        """Send ``[(name, value, hint)]`` to the clients subscribed to those parameters."""
        self._server.publish_parameter_values([_sdk_parameter(*v) for v in values])

    # Listener (SDK threads).
    def on_subscribe(self, client, channel):
        """A client subscribed to a channel."""
        topic = self._topic_of.get(channel.id)
        if topic is not None:
            self._bridge.subscriber_added(topic, self)

    def on_unsubscribe(self, client, channel):
        """A client unsubscribed from a channel, or left."""
        topic = self._topic_of.get(channel.id)
        if topic is not None:
            self._bridge.subscriber_removed(topic)

    def on_get_parameters(self, client, param_names, request_id=None):
        """The parameters named (all when none are), read from the nodes."""
        try:
            return [_sdk_parameter(*v) for v in self._bridge.get_parameters(param_names)]
        except Exception as err:  # BridgeError, or a bug: either way the client is told
            self._server.publish_status(f'getParameters: {err}', foxglove.StatusLevel.Error)
            return []

    def on_set_parameters(self, client, parameters, request_id=None):
        """Forward a set to the nodes; the reply holds every named parameter's value after
        it, refusals also go out as a warning status with the node's reason."""
        requested = []
        for p in parameters:
            # (ParameterType is not hashable, so no dict lookup.)
            hint = next((h for t, h in _SDK_HINTS if p.type == t), None)
            value = p.get_value()
            if isinstance(value, bytes):
                value, hint = base64.b64encode(value).decode('ascii'), 'byte_array'
            requested.append((p.name, value, hint))
        try:
            values, refusals = self._bridge.set_parameters(requested)
        except Exception as err:  # BridgeError, or a bug: either way the client is told
            self._server.publish_status(f'setParameters: {err}', foxglove.StatusLevel.Error)
            return []
        for refusal in refusals:
            self._server.publish_status(refusal, foxglove.StatusLevel.Warning)
        return [_sdk_parameter(*v) for v in values]


_SDK_HINTS = ((foxglove.ParameterType.Float64, 'float64'),
              (foxglove.ParameterType.Float64Array, 'float64_array'),
              (foxglove.ParameterType.ByteArray, 'byte_array'))


def _sdk_parameter(name, value, hint):
    if hint == 'byte_array':
        return foxglove.Parameter(name, value=base64.b64decode(value),
                                  type=foxglove.ParameterType.ByteArray)
    if hint == 'float64':
        return foxglove.Parameter(name, value=float(value), type=foxglove.ParameterType.Float64)
    if hint == 'float64_array':
        return foxglove.Parameter(name, value=[float(v) for v in value],
                                  type=foxglove.ParameterType.Float64Array)
    return foxglove.Parameter(name, value=value)


class LegacyServer(FoxgloveServerListener):
    """``foxglove.websocket.v1`` (Lichtblick, Foxglove Studio 1.x) through the
    foxglove-websocket package, on an asyncio loop in a thread of its own.

    Requests that need the ROS side run in the loop's thread pool, so one slow request
    never holds up the messages to other clients.
    """

    subprotocol = LEGACY_SUBPROTOCOL

    def __init__(self, bridge, host, port):
        self._bridge = bridge
        self.host = host
        self.port = None
        self._topic_of = {}
        self._channel_of = {}
        self._service_of = {}
        self._in_flight = {}
        # The ROS thread counts a message in, the loop's thread out.
        self._in_flight_lock = threading.Lock()
        self._started = threading.Event()
        self._error = None
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._run, args=(port,), name='legacy-ws',
                                        daemon=True)
        self._thread.start()
        if not self._started.wait(_SERVER_START_TIMEOUT_S):
            # The loop's thread is a daemon: it ends with the process.
            raise OSError(f'{LEGACY_SUBPROTOCOL} server on {host}:{port}: not listening '
                          f'after {_SERVER_START_TIMEOUT_S:g} s')
        if self._error is not None:
            self._thread.join()
            raise OSError(f'{LEGACY_SUBPROTOCOL} server on {host}:{port}: {self._error}')
        bridge.add_server(self)

    @property
    def url(self):
        """The address to open in the client."""
        return f'ws://{self.host}:{self.port}'

    def _run(self, port):
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._serve(port))
        finally:
            self._started.set()
            self._loop.close()

    async def _serve(self, port):
        logger = logging.getLogger(f'{PROG}.legacy')
        self._server = FoxgloveServer(
            self.host, port, PROG, capabilities=['parameters', 'parametersSubscribe',
                                                 'services'],
            supported_encodings=['cdr'], logger=logger)
        self._server.set_listener(self)
        self._server.start()
        opened = asyncio.ensure_future(self._server.wait_opened())
        # wait_closed ends with the server's task, raising what ended it.
        ended = asyncio.ensure_future(self._server.wait_closed())
        await asyncio.wait([opened, ended], return_when=asyncio.FIRST_COMPLETED)
        if not opened.done():
            # The server task ended before listening: the bind failed.
            opened.cancel()
            self._error = ended.exception() or 'did not start'
            return
        sockets = opened.result().sockets or []
        self.port = sockets[0].getsockname()[1] if sockets else port
        for topic, type_name, _ in self._bridge.channels:
            self._channel_of[topic] = await self._server.add_channel({
                'topic': topic, 'encoding': 'cdr', 'schemaName': type_name,
                'schemaEncoding': 'ros2msg',
                'schema': recording.message_definition(type_name)})
            self._topic_of[self._channel_of[topic]] = topic
        for name, (_, _, srv_type) in self._bridge.forwarded_services.items():
            (req_name, req_text), (res_name, res_text) = service_schemas(srv_type)
            service_id = await self._server.add_service({
                'name': name, 'type': srv_type,
                'request': {'encoding': 'cdr', 'schemaName': req_name,
                            'schemaEncoding': 'ros2msg', 'schema': req_text},
                'response': {'encoding': 'cdr', 'schemaName': res_name,
                             'schemaEncoding': 'ros2msg', 'schema': res_text},
                # The older fields, for clients from before request/response.
                'requestSchema': req_text, 'responseSchema': res_text})
            self._service_of[service_id] = name
        self._started.set()
        await ended

    def stop(self):
        """Stop serving and end the loop's thread."""
        self._bridge.remove_server(self)
        if self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._server.close)
            self._thread.join(timeout=5.0)

    # Called by the bridge (ROS thread).
    def publish(self, topic, data, log_time_ns):
        """Send one CDR message of ``topic`` to the subscribed clients (dropped while
        _LEGACY_MAX_IN_FLIGHT earlier ones of that topic are still being sent)."""
        channel = self._channel_of.get(topic)
        with self._in_flight_lock:
            if channel is None or self._in_flight.get(topic, 0) >= _LEGACY_MAX_IN_FLIGHT:
                return
            self._in_flight[topic] = self._in_flight.get(topic, 0) + 1
        future = asyncio.run_coroutine_threadsafe(
            self._server.send_message(channel, log_time_ns, bytes(data)), self._loop)
        future.add_done_callback(lambda _: self._sent(topic))

    def _sent(self, topic):
        with self._in_flight_lock:
            self._in_flight[topic] -= 1

    def publish_parameters(self, values):
        """Send ``[(name, value, hint)]`` to the clients subscribed to those parameters."""
        asyncio.run_coroutine_threadsafe(
            self._server.update_parameters([_legacy_parameter(*v) for v in values]),
            self._loop)

    # Listener (the loop's thread).
    def on_subscribe(self, server, channel_id):
        """The first client subscribed to a channel."""
        topic = self._topic_of.get(channel_id)
        if topic is not None:
            self._bridge.subscriber_added(topic, self)

    def on_unsubscribe(self, server, channel_id):
        """The last client unsubscribed from a channel."""
        topic = self._topic_of.get(channel_id)
        if topic is not None:
            self._bridge.subscriber_removed(topic)

    async def on_get_parameters(self, server, param_names, request_id):
        """The parameters named (all when none are), read from the nodes."""
        try:
            values = await self._loop.run_in_executor(None, self._bridge.get_parameters,
                                                      list(param_names))
        except Exception as err:  # BridgeError, or a bug: either way the client is told
            await server.send_status(LegacyStatusLevel.ERROR, f'getParameters: {err}')
            return []
        return [_legacy_parameter(*v) for v in values]

    async def on_set_parameters(self, server, params, request_id):
        """Forward a set to the nodes; the reply holds every named parameter's value after
        it, refusals also go out as a warning status with the node's reason."""
        requested = [(p['name'], p.get('value'), p.get('type')) for p in params]
        try:
            values, refusals = await self._loop.run_in_executor(
                None, self._bridge.set_parameters, requested)
        except Exception as err:  # BridgeError, or a bug: either way the client is told
            await server.send_status(LegacyStatusLevel.ERROR, f'setParameters: {err}')
            return []
        for refusal in refusals:
            await server.send_status(LegacyStatusLevel.WARNING, refusal)
        return [_legacy_parameter(*v) for v in values]

    async def on_service_request(self, server, service_id, call_id, encoding, payload):
        """Forward a service call. This library has no failure reply, so a call that could
        not be made is answered with success false and the reason, as a status too."""
        name = self._service_of.get(service_id)
        if name is None:
            raise BridgeError(f'unknown service id {service_id}')
        try:
            if encoding != 'cdr':
                raise BridgeError(f'{name}: request encoding {encoding!r}, expected cdr')
            return await self._loop.run_in_executor(None, self._bridge.call_service, name,
                                                    payload)
        except BridgeError as err:
            await server.send_status(LegacyStatusLevel.ERROR, str(err))
            return self._bridge.failed_service_response(name, str(err))


def _legacy_parameter(name, value, hint):
    param = {'name': name, 'value': value}
    if hint is not None:
        param['type'] = hint
    return param


# ----- the executable --------------------------------------------------------------------
def _parse(argv):
    parser = argparse.ArgumentParser(
        prog=PROG, description='Serve a live asagao_sim to Foxglove (foxglove.sdk.v1) and to '
        'Lichtblick / Foxglove Studio 1.x (foxglove.websocket.v1).')
    parser.add_argument('--host', default=DEFAULT_HOST,
                        help='address to listen on (default %(default)s; 0.0.0.0 for every '
                        'interface)')
    parser.add_argument('--port', type=int, default=DEFAULT_PORT,
                        help=f'{SDK_SUBPROTOCOL} port, the Foxglove app (default %(default)s; '
                        '0 = any free port)')
    parser.add_argument('--legacy-port', type=int, default=DEFAULT_LEGACY_PORT,
                        help=f'{LEGACY_SUBPROTOCOL} port, Lichtblick and Foxglove Studio 1.x '
                        '(default %(default)s; -1 = none, 0 = any free port)')
    parser.add_argument('--node', action='append', default=None, metavar='NAME',
                        help='fully qualified name of a simulator node to bridge; repeat for '
                        f'several (default {topics.NODE_NAME})')
    parser.add_argument('ros_args', nargs=argparse.REMAINDER,
                        help='--ros-args ... passed on to rclpy')
    args = parser.parse_args(argv)
    args.node = args.node or [topics.NODE_NAME]
    for node in args.node:
        if not node.startswith('/') or not all(
                part.isidentifier() for part in node[1:].split('/')):
            parser.error(f'--node {node!r}: expected a fully qualified node name such as '
                         f'{topics.NODE_NAME}')
    if not 0 <= args.port <= 65535:
        parser.error(f'--port {args.port}: not a port (0 to 65535)')
    if not -1 <= args.legacy_port <= 65535:
        parser.error(f'--legacy-port {args.legacy_port}: not a port (0 to 65535, or -1)')
    return args


def main(argv=None):
    """Run the bridge until SIGINT/SIGTERM; returns the exit code (0, or 2 for bad
    arguments or a port already in use)."""
    args = _parse(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.WARNING, format=f'{PROG}: %(name)s: %(message)s')
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda signum, frame: stop.set())
    rclpy.init(args=[PROG] + args.ros_args, signal_handler_options=SignalHandlerOptions.NO)
    bridge = None
    spinner = None
    servers = []
    code = 0
    try:
        bridge = FoxgloveBridge(args.node)
        executor = SingleThreadedExecutor()
        executor.add_node(bridge)
        # The executor runs before the servers start: their first requests need it.
        spinner = threading.Thread(target=_spin, args=(executor, stop), name='ros',
                                   daemon=True)
        spinner.start()
        try:
            servers.append(SdkServer(bridge, args.host, args.port))
            if args.legacy_port >= 0:
                servers.append(LegacyServer(bridge, args.host, args.legacy_port))
        except OSError as err:
            print(f'{PROG}: error: {err}', file=sys.stderr)
            code = 2
            stop.set()
        if not code:
            lines = [f'{PROG}: {s.subprotocol} on {s.url} ('
                     + ('Foxglove' if isinstance(s, SdkServer) else
                        'Lichtblick / Foxglove Studio 1.x') + ')' for s in servers]
            print('\n'.join(lines) + f'\n{PROG}: bridging {", ".join(args.node)}; open '
                  f'{servers[0].url} in Foxglove', flush=True)
        while not stop.is_set() and spinner.is_alive():
            stop.wait(_STOP_CHECK_PERIOD_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        stop.set()
        # The bridge keeps nothing: whatever stalls from here on may be cut short.
        with shutdown.deadline(PROG, exit_code=code):
            if spinner is not None:
                spinner.join()
            for server in servers:
                server.stop()
            if bridge is not None:
                bridge.destroy_node()
            rclpy.try_shutdown()
    return code


def _spin(executor, stop):
    try:
        while rclpy.ok() and not stop.is_set():
            executor.spin_once(timeout_sec=_STOP_CHECK_PERIOD_S)
    except ExternalShutdownException:
        pass


if __name__ == '__main__':
    sys.exit(main())
