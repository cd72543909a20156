"""Marker wire encoding from numpy arrays: same bytes as rclpy, round-trips, publishes.

``serialize_message`` (rmw_fastrtps) leaves CDR alignment padding uninitialised, so its
padding bytes are heap garbage that changes from call to call. The comparisons therefore
use an independent, generic CDR writer (``_reference_wire``, driven only by the message
type's own field list) that yields the expected bytes with zero padding and the padding
positions; our bytes must equal it exactly, and must equal rclpy's bytes everywhere
except those padding positions (and in length).
"""
import os
import struct
import subprocess
import sys
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from asagao_ros.marker_encoding import (  # noqa: E402
    BLOOM_BLUE, TRIANGLE_LIST, WILT_PINK, build_marker_message, encode_marker,
    fade_colors, triangle_list_points)

NODE_COUNT = 1050
TRIANGLE_COUNT = 2500

# ---------------------------------------------------------------------------------------
# Independent reference: a generic CDR (XCDR1, little endian) writer for ROS messages
# ---------------------------------------------------------------------------------------

_PRIMITIVE_FORMATS = {
    'boolean': '?', 'octet': 'B', 'uint8': 'B', 'int8': 'b', 'char': 'B',
    'int16': 'h', 'uint16': 'H', 'int32': 'i', 'uint32': 'I',
    'int64': 'q', 'uint64': 'Q', 'float': 'f', 'double': 'd',
}


class _CdrWriter:
    """Writes any message by walking ``get_fields_and_field_types()``; records padding."""

    def __init__(self):
        self.body = bytearray()
        self.padding = []  # body offsets of alignment bytes

    def _align(self, size):
        while len(self.body) % size:
            self.padding.append(len(self.body))
            self.body.append(0)

    def _primitive(self, type_name, value):
        fmt = '<' + _PRIMITIVE_FORMATS[type_name]
        self._align(struct.calcsize(fmt))
        self.body += struct.pack(fmt, value)

    def value(self, type_name, value):
        if type_name.startswith('sequence<'):
            inner = type_name[len('sequence<'):-1]
            self._primitive('uint32', len(value))
            for item in value:
                self.value(inner, item)
        elif type_name == 'string':
            data = value.encode('utf-8')
            self._primitive('uint32', len(data) + 1)
            self.body += data + b'\x00'
        elif type_name in _PRIMITIVE_FORMATS:
            self._primitive(type_name, value)
        elif '[' in type_name or '<' in type_name:
            raise NotImplementedError(type_name)  # not used by Marker
        else:
            self.message(value)

    def message(self, msg):
        for field, type_name in msg.get_fields_and_field_types().items():
            self.value(type_name, getattr(msg, field))


def _reference_wire(msg):
    """(expected bytes with zero padding, boolean mask of padding bytes) for ``msg``."""
    writer = _CdrWriter()
    writer.message(msg)
    wire = b'\x00\x01\x00\x00' + bytes(writer.body)
    padding = np.zeros(len(wire), dtype=bool)
    padding[np.asarray(writer.padding, dtype=np.intp) + 4] = True
    return wire, padding


def _assert_same_wire_as_rclpy(ours, msg):
    from rclpy.serialization import serialize_message
    theirs = serialize_message(msg)
    expected, padding = _reference_wire(msg)
    assert len(ours) == len(theirs) == len(expected)
    assert ours == expected
    a = np.frombuffer(ours, dtype=np.uint8)
    b = np.frombuffer(theirs, dtype=np.uint8)
    differing = np.flatnonzero(a != b)
    # Only padding may differ: rmw_fastrtps leaves it uninitialised, we write zeros.
    wrong = differing[~padding[differing]]
    assert wrong.size == 0, f'non-padding bytes differ at offsets {wrong.tolist()}'


def _mesh(seed=0):
    rng = np.random.default_rng(seed)
    positions = rng.normal(scale=0.03, size=(NODE_COUNT, 3))          # ~flower size, m
    triangles = rng.integers(0, NODE_COUNT, size=(TRIANGLE_COUNT, 3))
    wilt = rng.random(NODE_COUNT)
    return positions, triangles, wilt


def _kwargs(**overrides):
    kwargs = dict(stamp_sec=1_700_000_000, stamp_nanosec=123_456_789, frame_id='map',
                  ns='asagao', marker_id=0, points=np.zeros((0, 3)), colors=np.zeros((0, 4)))
    kwargs.update(overrides)
    return kwargs


def _both(**kwargs):
    return encode_marker(**kwargs), build_marker_message(**kwargs)


# ---------------------------------------------------------------------------------------
# Byte equality with serialize_message
# ---------------------------------------------------------------------------------------

def test_reference_writer_matches_rclpy_on_every_marker_field():
    """The generic writer used below is itself right, including texture, uv and mesh."""
    from rclpy.serialization import serialize_message
    from visualization_msgs.msg import UVCoordinate
    msg = build_marker_message(**_kwargs(points=np.ones((2, 3)), colors=np.ones((2, 4))))
    msg.texture_resource = 'package://x/t.png'
    msg.texture.header.frame_id = 'tex'
    msg.texture.format = 'png'
    msg.texture.data = [1, 2, 3]
    msg.uv_coordinates = [UVCoordinate(u=0.25, v=0.5)]
    msg.text = 'hello'
    msg.mesh_resource = 'file:///m.dae'
    msg.mesh_file.filename = 'm.dae'
    msg.mesh_file.data = [9, 8, 7, 6, 5]
    msg.mesh_use_embedded_materials = True
    theirs = np.frombuffer(serialize_message(msg), dtype=np.uint8)
    expected, padding = _reference_wire(msg)
    expected = np.frombuffer(expected, dtype=np.uint8)
    assert theirs.shape == expected.shape
    assert np.array_equal(theirs[~padding], expected[~padding])


def test_random_2500_triangle_mesh_with_colors_encodes_like_serialize_message():
    positions, triangles, wilt = _mesh()
    points = triangle_list_points(positions, triangles)
    colors = fade_colors(wilt, triangles)
    assert points.shape == (7500, 3) and colors.shape == (7500, 4)
    ours, msg = _both(**_kwargs(points=points, colors=colors, marker_id=3))
    _assert_same_wire_as_rclpy(ours, msg)


def test_points_without_colors_encode_like_serialize_message():
    points = np.random.default_rng(1).normal(size=(30, 3))
    ours, msg = _both(**_kwargs(points=points, colors=[]))
    _assert_same_wire_as_rclpy(ours, msg)


@pytest.mark.parametrize('points, colors', [
    (np.zeros((0, 3)), np.zeros((0, 4))),
    ([], []),
])
def test_empty_points_encode_like_serialize_message(points, colors):
    ours, msg = _both(**_kwargs(points=points, colors=colors))
    assert len(msg.points) == 0
    _assert_same_wire_as_rclpy(ours, msg)


@pytest.mark.parametrize('frame_id', ['', 'a', 'ab', 'abc', 'abcd', 'flower_base', 'アサガオ'])
@pytest.mark.parametrize('ns', ['', 'q', 'xyz', 'petal', 'asagao_x'])
@pytest.mark.parametrize('point_count', [0, 1, 3])
def test_odd_string_lengths_pad_for_alignment_like_serialize_message(frame_id, ns,
                                                                     point_count):
    # Every string length mod 4 (and multi-byte UTF-8, counted in bytes) moves ns, the
    # int32 ids and the padding before the 8-aligned float64 pose, with or without points.
    rng = np.random.default_rng(len(frame_id) * 31 + len(ns))
    ours, msg = _both(**_kwargs(frame_id=frame_id, ns=ns,
                                points=rng.normal(size=(point_count, 3)),
                                colors=rng.random((point_count, 4))))
    _assert_same_wire_as_rclpy(ours, msg)


def test_nonzero_pose_stamp_lifetime_and_flags_encode_like_serialize_message():
    rng = np.random.default_rng(2)
    ours, msg = _both(**_kwargs(
        stamp_sec=-5, stamp_nanosec=2**32 - 1, frame_id='odom', ns='fade', marker_id=-42,
        points=rng.normal(size=(9, 3)), colors=rng.random((9, 4)),
        position=(0.1, -0.2, 0.3), orientation=(0.1, 0.2, 0.3, 0.927362),
        scale=(2.0, 3.0, 0.5), color=(0.3, 0.6, 0.9, 0.5), action=3, marker_type=8,
        frame_locked=True, lifetime_sec=7, lifetime_nanosec=500_000_000))
    assert msg.pose.position.y == -0.2 and msg.lifetime.nanosec == 500_000_000
    _assert_same_wire_as_rclpy(ours, msg)


@pytest.mark.parametrize('frame_id', ['', 'a', 'ab', 'abc', 'アサガオ'])
@pytest.mark.parametrize('point_count', [0, 1, 7500])
def test_bytes_are_mcap_ros2_supports_spec_cdr_exactly(frame_id, point_count):
    # The spec's CDR as a library writes it (also zero padding): byte for byte the same,
    # so the recorder may pass the node's Marker through untouched (recording.SpecCdr).
    from mcap_ros2._dynamic import serialize_dynamic

    from asagao_ros.recording import _plain, message_definition
    name = 'visualization_msgs/msg/Marker'
    encode = serialize_dynamic(name, message_definition(name))[name]
    rng = np.random.default_rng(point_count)
    ours, msg = _both(**_kwargs(frame_id=frame_id, ns=frame_id * 2,
                                points=rng.normal(size=(point_count, 3)),
                                colors=rng.random((point_count, 4))))
    assert ours == encode(_plain(msg))


def test_default_options_are_an_identity_pose_triangle_list_add():
    msg = build_marker_message(**_kwargs())
    assert msg.type == TRIANGLE_LIST == 11 and msg.action == 0
    assert (msg.pose.orientation.w, msg.scale.x, msg.color.a) == (1.0, 1.0, 1.0)
    assert not msg.frame_locked


def test_deserialized_bytes_give_back_the_same_points_and_colors():
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import Marker
    positions, triangles, wilt = _mesh(seed=5)
    points = triangle_list_points(positions, triangles)
    colors = fade_colors(wilt, triangles)
    msg = deserialize_message(
        encode_marker(**_kwargs(points=points, colors=colors, ns='round', marker_id=9,
                                lifetime_sec=1)), Marker)
    got_points = np.array([(p.x, p.y, p.z) for p in msg.points])
    got_colors = np.array([(c.r, c.g, c.b, c.a) for c in msg.colors], dtype=np.float32)
    np.testing.assert_array_equal(got_points, points)
    np.testing.assert_array_equal(got_colors, colors)
    assert (msg.ns, msg.id, msg.type, msg.lifetime.sec) == ('round', 9, TRIANGLE_LIST, 1)
    assert (msg.header.frame_id, msg.header.stamp.nanosec) == ('map', 123_456_789)


# ---------------------------------------------------------------------------------------
# Geometry and colour helpers
# ---------------------------------------------------------------------------------------

def test_triangle_list_points_repeats_corners_in_triangle_order():
    positions = np.arange(15, dtype=float).reshape(5, 3)
    triangles = np.array([[0, 1, 2], [4, 2, 3]])
    points = triangle_list_points(positions, triangles)
    assert points.shape == (6, 3) and points.dtype == np.float64
    np.testing.assert_array_equal(points, positions[[0, 1, 2, 4, 2, 3]])
    assert triangle_list_points(positions, np.zeros((0, 3), int)).shape == (0, 3)


def test_fade_colors_wilt0_is_bloom_blue_and_wilt1_is_pink():
    triangles = np.array([[0, 1, 0]])
    colors = fade_colors(np.array([0.0, 1.0]), triangles)
    np.testing.assert_allclose(colors[0], (*BLOOM_BLUE, 1.0), atol=1e-6)
    np.testing.assert_allclose(colors[1], (*WILT_PINK, 1.0), atol=1e-6)
    np.testing.assert_allclose(colors[0, :3], (0.20, 0.35, 0.90), atol=0.05)
    np.testing.assert_allclose(colors[1, :3], (0.85, 0.35, 0.65), atol=0.05)


def test_fade_colors_turn_redder_and_less_blue_monotonically_as_wilt_rises():
    wilt = np.linspace(0.0, 1.0, 101)
    one_node_per_triangle = np.arange(101).repeat(3).reshape(101, 3)
    rgba = fade_colors(wilt, one_node_per_triangle)[::3]     # one row per node, in order
    assert np.all(np.diff(rgba[:, 0]) > 0)       # red rises
    assert np.all(np.diff(rgba[:, 2]) < 0)       # blue falls
    assert np.all(rgba[:, 3] == 1.0)
    mid = rgba[50]                               # violet: between blue and pink in red
    assert BLOOM_BLUE[0] < mid[0] < WILT_PINK[0]


def test_fade_colors_shape_dtype_vertex_order_and_clipping():
    _, triangles, wilt = _mesh(seed=3)
    colors = fade_colors(wilt, triangles)
    assert colors.shape == (3 * TRIANGLE_COUNT, 4) and colors.dtype == np.float32
    per_node = fade_colors(wilt, np.arange(NODE_COUNT)[:, None].repeat(3, axis=1))[::3]
    np.testing.assert_array_equal(colors, per_node[triangles.reshape(-1)])
    clipped = fade_colors(np.array([-3.0, 7.0]), np.array([[0, 1, 1]]))
    np.testing.assert_array_equal(clipped, fade_colors(np.array([0.0, 1.0]),
                                                       np.array([[0, 1, 1]])))


# ---------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize('overrides, message', [
    ({'points': np.zeros((4, 2))}, 'points must have shape'),
    ({'points': np.zeros(6)}, 'points must have shape'),
    ({'points': [[0.0, np.nan, 0.0]]}, 'points must be finite'),
    ({'points': [[0.0, np.inf, 0.0]]}, 'points must be finite'),
    ({'points': np.zeros((2, 3)), 'colors': np.zeros((2, 3))}, 'colors must have shape'),
    ({'points': np.zeros((2, 3)), 'colors': np.zeros((3, 4))}, 'one RGBA row per point'),
    ({'points': np.zeros((1, 3)), 'colors': [[1.0, np.nan, 0.0, 1.0]]}, 'colors must be'),
    ({'points': np.zeros((1, 3)), 'colors': [[1e39, 0.0, 0.0, 1.0]]}, 'colors must be'),
    ({'points': [['a', 'b', 'c']]}, 'points must be numeric'),
    ({'frame_id': 'a\x00b'}, 'NUL'),
    ({'ns': 5}, 'ns must be a str'),
    ({'marker_id': 2**31}, 'marker_id must lie in'),
    ({'marker_id': 1.5}, 'marker_id must be an integer'),
    ({'stamp_nanosec': -1}, 'stamp_nanosec must lie in'),
    ({'lifetime_sec': -2**31 - 1}, 'lifetime_sec must lie in'),
    ({'orientation': (0.0, 0.0, 1.0)}, 'orientation must have 4 elements'),
    ({'position': (0.0, np.nan, 0.0)}, 'position must be finite'),
    ({'frame_locked': 1}, 'frame_locked must be a bool'),
])
def test_bad_marker_inputs_raise_value_error(overrides, message):
    with pytest.raises(ValueError, match=message):
        encode_marker(**_kwargs(**overrides))
    with pytest.raises(ValueError, match=message):
        build_marker_message(**_kwargs(**overrides))


@pytest.mark.parametrize('positions, triangles, message', [
    (np.zeros((4, 2)), [[0, 1, 2]], 'positions must have shape'),
    (np.full((4, 3), np.nan), [[0, 1, 2]], 'positions must be finite'),
    (np.zeros((4, 3)), [[0, 1]], 'triangles must have shape'),
    (np.zeros((4, 3)), [[0.0, 1.0, 2.0]], 'integer'),
    (np.zeros((4, 3)), [[0, 1, 4]], r'must lie in \[0, 4\)'),
    (np.zeros((4, 3)), [[0, -1, 2]], r'must lie in \[0, 4\)'),
])
def test_bad_mesh_inputs_raise_value_error(positions, triangles, message):
    with pytest.raises(ValueError, match=message):
        triangle_list_points(positions, triangles)


@pytest.mark.parametrize('wilt, triangles, message', [
    (np.zeros((4, 1)), [[0, 1, 2]], 'wilt must have shape'),
    (np.array([0.0, np.nan, 0.0]), [[0, 1, 2]], 'wilt must be finite'),
    (np.zeros(3), [[0, 1, 3]], r'must lie in \[0, 3\)'),
])
def test_bad_fade_inputs_raise_value_error(wilt, triangles, message):
    with pytest.raises(ValueError, match=message):
        fade_colors(wilt, triangles)


def test_module_imports_and_encodes_without_ros():
    code = ('import sys\n'
            'for name in ("rclpy", "visualization_msgs", "geometry_msgs", "std_msgs"):\n'
            '    sys.modules[name] = None  # any import of ROS now fails\n'
            'from asagao_ros.marker_encoding import encode_marker\n'
            'b = encode_marker(stamp_sec=0, stamp_nanosec=0, frame_id="", ns="",\n'
            '                  marker_id=0, points=[], colors=[])\n'
            'assert len(b) == 229, len(b)\n')
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    subprocess.run([sys.executable, '-c', code], cwd=root, check=True, timeout=60)


# ---------------------------------------------------------------------------------------
# Through a real publisher
# ---------------------------------------------------------------------------------------

def test_encoded_bytes_publish_and_arrive_as_a_7500_point_marker():
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from visualization_msgs.msg import Marker

    positions, triangles, wilt = _mesh(seed=7)
    points = triangle_list_points(positions, triangles)
    colors = fade_colors(wilt, triangles)
    wire = encode_marker(**_kwargs(points=points, colors=colors, ns='wire'))

    ctx = Context()
    # Its own domain, outside conftest's ranges; Fast DDS ports only exist up to 232
    # (a higher id makes rmw_fastrtps exit the process).
    rclpy.init(context=ctx, domain_id=230 + os.getpid() % 3)
    try:
        node = rclpy.create_node('marker_wire_test', context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        topic = f'asagao_marker_wire_{os.getpid()}'
        received = []
        node.create_subscription(Marker, topic, received.append, 10)
        publisher = node.create_publisher(Marker, topic, 10)
        deadline = time.monotonic() + 10.0
        while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert publisher.get_subscription_count() == 1
        publisher.publish(wire)
        while not received and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert received, 'no Marker arrived within 10 s'
        msg = received[0]
        assert (msg.type, msg.ns, len(msg.points), len(msg.colors)) == (
            TRIANGLE_LIST, 'wire', 7500, 7500)
        np.testing.assert_array_equal(
            np.array([(p.x, p.y, p.z) for p in msg.points]), points)
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
