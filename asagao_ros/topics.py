"""Topic and service names of asagao_sim and the QoS they are offered with, in one place.

Names are as the simulator node declares them: ``~/...`` is relative to the node (so two
flowers under different names or namespaces never clash), ``/...`` is global.
:func:`resolve` expands them for a node other than the caller (the recorder, the renderer
and the Foxglove bridge name the simulator's topics from outside it).

The QoS profiles are rclpy ``QoSProfile`` objects (what the publishers offer);
:func:`qos_dict` gives the rosbag2-style mapping a recording stores for them.
"""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos import qos_profile_parameter_events

#: Default fully qualified name of asagao_sim.
NODE_NAME = '/asagao'

#: visualization_msgs/msg/Marker, the petal surface as a TRIANGLE_LIST.
FLOWER = '~/flower'
#: diagnostic_msgs/msg/DiagnosticArray, one status per frame.
DIAGNOSTICS = '/diagnostics'
#: rcl_interfaces/msg/ParameterEvent, as rclpy publishes every accepted change.
PARAMETER_EVENTS = '/parameter_events'

#: std_srvs/srv/Trigger: back to the start (the bloom, or the bud with start: bud).
RESET = '~/reset'
#: std_srvs/srv/SetBool: data true pauses plant time, false resumes it.
PAUSE = '~/pause'
#: std_srvs/srv/Trigger: one long step while paused.
STEP = '~/step'

#: ROS type of each topic.
TOPIC_TYPES = {
    FLOWER: 'visualization_msgs/msg/Marker',
    DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
    PARAMETER_EVENTS: 'rcl_interfaces/msg/ParameterEvent',
}
#: ROS type of each service.
SERVICE_TYPES = {
    RESET: 'std_srvs/srv/Trigger',
    PAUSE: 'std_srvs/srv/SetBool',
    STEP: 'std_srvs/srv/Trigger',
}

# QoS of ~/flower: a viewer that joins late still gets the current mesh.
FLOWER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
# QoS of /diagnostics: what create_publisher(..., 10) gives (keep last 10, reliable, volatile).
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
# QoS of /parameter_events: rclpy's own profile for it (keep last 1000, reliable, volatile).
PARAMETER_EVENTS_QOS = qos_profile_parameter_events

# Where asagao_foxglove serves them (msg_docs/asagao_foxglove.md): one port per WebSocket
# subprotocol, loopback unless told otherwise.
FOXGLOVE_HOST = '127.0.0.1'
#: foxglove.sdk.v1, the current Foxglove app (and Foxglove's default port).
FOXGLOVE_PORT = 8765
FOXGLOVE_SUBPROTOCOL = 'foxglove.sdk.v1'
#: foxglove.websocket.v1, Lichtblick and Foxglove Studio 1.x.
FOXGLOVE_LEGACY_PORT = 8766
FOXGLOVE_LEGACY_SUBPROTOCOL = 'foxglove.websocket.v1'

#: QoS each topic is offered with.
TOPIC_QOS = {
    FLOWER: FLOWER_QOS,
    DIAGNOSTICS: DIAGNOSTICS_QOS,
    PARAMETER_EVENTS: PARAMETER_EVENTS_QOS,
}


def resolve(name, node=NODE_NAME):
    """The absolute name of topic or service ``name`` of the node ``node`` (fully qualified).

    ``resolve('~/flower', '/garden/asagao_a')`` is ``'/garden/asagao_a/flower'``; a global
    name (``'/diagnostics'``) stays as it is.
    """
    if not node.startswith('/'):
        raise ValueError(f'not a fully qualified node name: {node!r}')
    if name.startswith('~/'):
        return node.rstrip('/') + name[1:]
    if name.startswith('/'):
        return name
    raise ValueError(f"expected '~/name' or '/name', got {name!r}")


def qos_dict(profile):
    """``{'history', 'depth', 'reliability', 'durability'}`` of an rclpy QoS profile, in the
    lower-case names a rosbag2 ``offered_qos_profiles`` entry uses."""
    return {'history': profile.history.name.lower(), 'depth': int(profile.depth),
            'reliability': profile.reliability.name.lower(),
            'durability': profile.durability.name.lower()}
