"""asagao_recorder: record topics to an MCAP file as ``ros2 bag record -s mcap`` would.

Subscribes to each topic in the ``topics`` parameter as serialized bytes, resolving its type
from the ROS graph, and writes them through :class:`asagao_ros.recording.Ros2McapWriter` as CDR
the specification has it (:class:`asagao_ros.recording.SpecCdr`: the bytes as received for a
type whose rclpy CDR is already the spec's, such as the flower Marker; re-encoded otherwise,
such as every ParameterEvent). Stop it with Ctrl-C (SIGINT) or SIGTERM: the file
is closed with its summary and the process exits 0. If it is killed with SIGKILL instead, see
:func:`asagao_ros.recording.recover`.

Parameters:
  output (string)          file to write; '' = recordings/asagao-YYYYmmdd-HHMMSS.mcap
  topics (string[])        topics to record
  chunk_size_bytes (int)   MCAP chunk size; smaller loses less on SIGKILL, compresses worse
"""
import signal
import sys
import threading

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from asagao_ros import recording, shutdown, topics

DEFAULT_TOPICS = [topics.resolve(topics.FLOWER), topics.DIAGNOSTICS, topics.PARAMETER_EVENTS]

# How often the graph is polled for topics that have no publisher yet.
_DISCOVERY_PERIOD_S = 0.25

# Longest the executor waits before looking at the stop flag again.
_STOP_CHECK_PERIOD_S = 0.2


def _subscription_qos(publishers):
    """A QoS that matches every offering publisher, as rosbag2's recorder chooses it.

    Reliable only if all publishers are reliable, and transient-local only if all are, so the
    recorder connects to each of them and still gets latched messages when it joins late.
    """
    profiles = [info.qos_profile for info in publishers]
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in profiles)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles)
    return QoSProfile(
        # Deeper than rosbag2's 10, so a burst is not overwritten while a chunk compresses.
        history=HistoryPolicy.KEEP_LAST,
        depth=100,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class AsagaoRecorder(Node):
    """Records the configured topics, raw, into one MCAP file (ROS 2 profile)."""

    def __init__(self, node_name='asagao_recorder', **kwargs):
        super().__init__(node_name, **kwargs)
        self.declare_parameter('output', '')
        self.declare_parameter('topics', list(DEFAULT_TOPICS))
        self.declare_parameter('chunk_size_bytes', recording.DEFAULT_CHUNK_SIZE)

        output = self.get_parameter('output').get_parameter_value().string_value
        topics = list(self.get_parameter('topics').get_parameter_value().string_array_value)
        chunk_size = self.get_parameter('chunk_size_bytes').get_parameter_value().integer_value

        path = recording.check_writable(output or recording.default_output_path())
        self._writer = recording.Ros2McapWriter(path, chunk_size=max(1, chunk_size))
        self.get_logger().info(f'recording to {path}')

        self._pending = {}
        for topic in topics:
            resolved = self.resolve_topic_name(topic)
            self._pending[resolved] = topic
        self._recorded_subscriptions = {}
        self._announced_wait = set()
        self._encode_failures = set()
        self._discovery_timer = self.create_timer(_DISCOVERY_PERIOD_S, self._discover)
        self._discover()

    @property
    def output_path(self):
        """Path of the file being written."""
        return self._writer.path

    def _discover(self):
        """Subscribe to every pending topic that now has a publisher (and so a type)."""
        if not self._pending:
            return
        types = dict(self.get_topic_names_and_types())
        for topic in list(self._pending):
            publishers = self.get_publishers_info_by_topic(topic) if topic in types else []
            if not publishers:
                if topic not in self._announced_wait:
                    self._announced_wait.add(topic)
                    self.get_logger().info(f'waiting for a publisher on {topic}')
                continue
            type_names = types[topic]
            if len(type_names) > 1:
                self.get_logger().warning(
                    f'{topic} has several types {type_names}; recording {type_names[0]}')
            self._subscribe(topic, type_names[0], publishers)
            del self._pending[topic]
        if not self._pending:
            # Everything is found; stop polling the graph.
            self._discovery_timer.cancel()

    def _subscribe(self, topic, type_name, publishers):
        offered = [info.qos_profile for info in publishers if info.topic_type == type_name]
        hashes = {str(info.topic_type_hash) for info in publishers
                  if info.topic_type == type_name}
        type_hash = next((h for h in sorted(hashes) if h.startswith('RIHS')), None)
        channel = self._writer.add_topic(topic, type_name, qos=offered, type_hash=type_hash)
        qos = _subscription_qos(publishers)
        try:
            cdr = recording.spec_cdr(type_name)
        except LookupError as err:
            # No .msg for the encoder: the bytes go in as received (rclpy reads them).
            self.get_logger().warning(f'{topic}: recording the bytes as received ({err})')
            cdr = None
        self._recorded_subscriptions[topic] = self.create_subscription(
            recording.message_class(type_name), topic,
            lambda data, channel=channel, cdr=cdr: self._on_message(channel, cdr, data),
            qos, raw=True)
        self.get_logger().info(
            f'recording {topic} [{type_name}] ({qos.reliability.name.lower()}, '
            f'{qos.durability.name.lower()})')

    def _on_message(self, channel, cdr, data):
        # Receive time on the node clock, as rosbag2 stamps recv_timestamp.
        now_ns = self.get_clock().now().nanoseconds
        if cdr is not None:
            try:
                data = cdr.normalize(data)
            except Exception as err:  # one odd message must not stop the recording
                if cdr.type_name not in self._encode_failures:
                    self._encode_failures.add(cdr.type_name)
                    self.get_logger().warning(
                        f'{cdr.type_name}: recording the bytes as received, re-encoding '
                        f'failed: {err}')
        self._writer.write(channel, data, log_time_ns=now_ns)

    def close_recording(self):
        """Write the summary and close the file (safe to call more than once)."""
        if self._writer.closed:
            return
        self._writer.close()
        self.get_logger().info(
            f'wrote {self._writer.message_count} messages to {self._writer.path}')


def _install_stop_handlers(stop):
    """Turn SIGINT/SIGTERM into a stop request instead of an exception or a context shutdown.

    Nothing is raised in the middle of a write, so the file never ends with a half-registered
    chunk, and the node and its context are still alive while the summary is written (rclpy's
    own handlers, which would shut the context down first, are not installed).
    """
    def request_stop(signum, frame):
        stop.set()
    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)


def _ignore_stop_signals():
    # While the summary is written, a second Ctrl-C must not cut it short.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def main(args=None):
    """Run the recorder until SIGINT/SIGTERM; return the process exit code."""
    stop = threading.Event()
    _install_stop_handlers(stop)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    code = 0
    try:
        node = AsagaoRecorder()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        # Signals do not wake the executor's wait, so it is bounded: a stop request is
        # noticed within _STOP_CHECK_PERIOD_S.
        while rclpy.ok() and not stop.is_set():
            executor.spin_once(timeout_sec=_STOP_CHECK_PERIOD_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        # Another part of the process shut rclpy down, or a signal arrived before our handlers.
        pass
    except recording.UnwritablePathError as err:
        print(f'asagao_recorder: error: {err}', file=sys.stderr)
        code = 2
    except OSError as err:
        # e.g. the disk filled up: one clear line, no traceback.
        print(f'asagao_recorder: error: {err}', file=sys.stderr)
        code = 1
    finally:
        _ignore_stop_signals()
        if node is not None:
            try:
                node.close_recording()
            except OSError as err:
                print(f'asagao_recorder: error: {err}', file=sys.stderr)
                code = code or 1
        # The MCAP is closed: the ROS teardown may be cut short.
        shutdown.end_node('asagao_recorder', node, exit_code=code)
    return code


if __name__ == '__main__':
    sys.exit(main())
