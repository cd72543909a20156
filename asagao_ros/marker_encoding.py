"""Fast wire encoding of a ``visualization_msgs/msg/Marker`` straight from numpy arrays.

Building thousands of ``geometry_msgs/Point`` and ``std_msgs/ColorRGBA`` Python objects
and letting rclpy convert and serialise them costs tens of milliseconds per frame for a
2,500-triangle flower. Instead we write the CDR bytes of the message ourselves: a few
scalar fields with ``struct`` and the two big arrays as single memory copies. Jazzy's
``Publisher.publish`` accepts these bytes as an already-serialised message.

Only numpy (and the standard library) is needed here, so the module imports without ROS;
``build_marker_message`` imports ``visualization_msgs`` lazily and is the slow, obvious
reference the tests and the benchmark compare against.

Wire format (XCDR1 "plain CDR", little endian, what rmw_fastrtps puts on the wire):

* a 4-byte encapsulation header ``00 01 00 00`` (CDR_LE, no options), then the body;
* every primitive is aligned to its own size (max 8), counted from the first body byte;
* ``string``: uint32 length including the terminating NUL, the UTF-8 bytes, the NUL;
* ``T[]``: uint32 element count, then the elements (each aligned as ``T``'s first
  member; an empty sequence adds no alignment after its count).

This is also the CDR specification's layout, byte for byte what mcap-ros2-support's
encoder writes for the same Marker (tested), so recordings keep these bytes as they are;
re-encoding a flower Marker with that pure-Python encoder would cost about 0.6 s.

Padding bytes are written as zeros. rmw_fastrtps leaves them uninitialised (whatever was
in the heap), so comparisons against ``rclpy.serialization.serialize_message`` must
ignore the padding bytes; every other byte, and the length, is identical.
"""
import operator
import struct
from typing import NamedTuple

import numpy as np

__all__ = [
    'ADD', 'TRIANGLE_LIST',
    'BLOOM_BLUE', 'WILT_VIOLET', 'WILT_PINK',
    'triangle_list_points', 'fade_colors', 'encode_marker', 'build_marker_message',
]

# visualization_msgs/Marker constants used here (the .msg defines more).
TRIANGLE_LIST = 11
ADD = 0

# Petal colours (linear RGB in [0, 1]). A fresh morning glory is blue; as the flower
# wilts the vacuolar sap turns acidic and the anthocyanin shifts through violet to
# purple-pink.
BLOOM_BLUE = (0.20, 0.35, 0.90)
WILT_VIOLET = (0.55, 0.30, 0.85)
WILT_PINK = (0.85, 0.35, 0.65)
# Wilt levels at which the three colours above are reached exactly (linear in between).
_COLOR_STOPS = np.array([0.0, 0.5, 1.0])
_COLOR_TABLE = np.array([BLOOM_BLUE, WILT_VIOLET, WILT_PINK])  # [3 stops, RGB]

# CDR_LE encapsulation: representation id 0x0001, options 0x0000.
_ENCAPSULATION = b'\x00\x01\x00\x00'

_INT32 = (-2**31, 2**31 - 1)
_UINT32 = (0, 2**32 - 1)

# Everything after ``colors`` is constant for our markers (all empty): texture_resource
# '', texture (CompressedImage: header stamp 0/0, frame_id '', format '', data []),
# uv_coordinates [], text '', mesh_resource '', mesh_file (filename '', data []),
# mesh_use_embedded_materials False. The byte before it (end of colors) is always
# 4-aligned and the tail holds nothing wider than 4 bytes, so its bytes never change.
_EMPTY_STRING = struct.pack('<I', 1) + b'\x00\x00\x00\x00'   # len 1, NUL, 3 padding
_TAIL = b''.join([
    _EMPTY_STRING,                        # texture_resource
    struct.pack('<iI', 0, 0),             # texture.header.stamp
    _EMPTY_STRING,                        # texture.header.frame_id
    _EMPTY_STRING,                        # texture.format
    struct.pack('<I', 0),                 # texture.data (count)
    struct.pack('<I', 0),                 # uv_coordinates (count)
    _EMPTY_STRING,                        # text
    _EMPTY_STRING,                        # mesh_resource
    _EMPTY_STRING,                        # mesh_file.filename
    struct.pack('<I', 0),                 # mesh_file.data (count)
    b'\x00',                              # mesh_use_embedded_materials
])

# Bytes of the fixed-size middle block: pose (7 float64) + scale (3 float64),
# color (4 float32), lifetime (int32 + uint32), frame_locked (1 byte).
_MIDDLE = struct.Struct('<10d4fiI?')


def _align(offset, size):
    """Round ``offset`` (bytes) up to a multiple of ``size`` (a power of two)."""
    return (offset + size - 1) & ~(size - 1)


# ---------------------------------------------------------------------------------------
# Input validation
# ---------------------------------------------------------------------------------------

def _finite_array(value, name, dtype):
    try:
        # A float32 overflow becomes inf, which the finiteness check below reports.
        with np.errstate(over='ignore'):
            arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be numeric: {exc}') from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} must be finite (no NaN or inf)')
    return arr


def _vertices(positions):
    arr = _finite_array(positions, 'positions', np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f'positions must have shape [node_count, 3], got {arr.shape}')
    return arr


def _triangle_indices(triangles, node_count):
    arr = np.asarray(triangles)
    if arr.size == 0:
        arr = arr.reshape(0, 3).astype(np.intp)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f'triangles must have shape [triangle_count, 3], got {arr.shape}')
    if not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f'triangles must hold integer node indices, got dtype {arr.dtype}')
    if arr.size and (arr.min() < 0 or arr.max() >= node_count):
        raise ValueError(
            f'triangle indices must lie in [0, {node_count}), '
            f'got range [{arr.min()}, {arr.max()}]')
    return arr


def _points(points):
    arr = _finite_array(points, 'points', np.float64)
    if arr.size == 0:
        return np.zeros((0, 3), dtype='<f8')
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f'points must have shape [K, 3], got {arr.shape}')
    # Little-endian, C-contiguous: its memory is exactly the CDR Point[] payload.
    return np.ascontiguousarray(arr, dtype='<f8')


def _colors(colors, point_count):
    arr = _finite_array(colors, 'colors', np.float32)
    if arr.size == 0:
        return np.zeros((0, 4), dtype='<f4')
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f'colors must have shape [K, 4] (RGBA) or be empty, got {arr.shape}')
    if arr.shape[0] != point_count:
        raise ValueError(
            f'colors must have one RGBA row per point ({point_count}) or be empty, '
            f'got {arr.shape[0]}')
    return np.ascontiguousarray(arr, dtype='<f4')


def _vector(value, length, name, dtype=np.float64):
    arr = _finite_array(value, name, dtype)
    if arr.shape != (length,):
        raise ValueError(f'{name} must have {length} elements, got shape {arr.shape}')
    return arr


def _integer(value, bounds, name):
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f'{name} must be an integer, got a bool')
    try:
        number = operator.index(value)     # int or numpy integer, never a float
    except TypeError:
        raise ValueError(f'{name} must be an integer, got {value!r}') from None
    low, high = bounds
    if not low <= number <= high:
        raise ValueError(f'{name} must lie in [{low}, {high}], got {number}')
    return number


def _string(value, name):
    if not isinstance(value, str):
        raise ValueError(f'{name} must be a str, got {type(value).__name__}')
    if '\x00' in value:
        # A ROS string ends at its first NUL; rclpy would silently truncate it.
        raise ValueError(f'{name} must not contain NUL characters')
    return value.encode('utf-8')


class MarkerFields(NamedTuple):
    """The arguments of :func:`encode_marker` and :func:`build_marker_message`, as given
    (units and shapes as documented there)."""

    stamp_sec: object
    stamp_nanosec: object
    frame_id: object
    ns: object
    marker_id: object
    points: object
    colors: object
    position: object
    orientation: object
    scale: object
    color: object
    action: object
    marker_type: object
    frame_locked: object
    lifetime_sec: object
    lifetime_nanosec: object


def _normalise(raw):
    """Validate and convert every field of ``raw`` (:class:`MarkerFields`); a dict of
    the converted fields."""
    if not isinstance(raw.frame_locked, (bool, np.bool_)):
        raise ValueError(f'frame_locked must be a bool, got {type(raw.frame_locked).__name__}')
    pts = _points(raw.points)
    return {
        'stamp_sec': _integer(raw.stamp_sec, _INT32, 'stamp_sec'),
        'stamp_nanosec': _integer(raw.stamp_nanosec, _UINT32, 'stamp_nanosec'),
        'frame_id': _string(raw.frame_id, 'frame_id'),
        'ns': _string(raw.ns, 'ns'),
        'marker_id': _integer(raw.marker_id, _INT32, 'marker_id'),
        'marker_type': _integer(raw.marker_type, _INT32, 'marker_type'),
        'action': _integer(raw.action, _INT32, 'action'),
        'points': pts,
        'colors': _colors(raw.colors, pts.shape[0]),
        'position': _vector(raw.position, 3, 'position'),
        'orientation': _vector(raw.orientation, 4, 'orientation'),
        'scale': _vector(raw.scale, 3, 'scale'),
        'color': _vector(raw.color, 4, 'color', np.float32),
        'frame_locked': bool(raw.frame_locked),
        'lifetime_sec': _integer(raw.lifetime_sec, _INT32, 'lifetime_sec'),
        'lifetime_nanosec': _integer(raw.lifetime_nanosec, _UINT32, 'lifetime_nanosec'),
    }


# ---------------------------------------------------------------------------------------
# Geometry and colour
# ---------------------------------------------------------------------------------------

def triangle_list_points(positions, triangles):
    """Vertices of a mesh in TRIANGLE_LIST order.

    :param positions: node positions, shape [node_count, 3], float64, metres.
    :param triangles: node indices, shape [triangle_count, 3], integer.
    :return: new float64 array of shape [3 * triangle_count, 3] (metres): the three
        corners of triangle 0, then of triangle 1, and so on.
    :raises ValueError: on a wrong shape, non-finite positions, non-integer or
        out-of-range indices.
    """
    pos = _vertices(positions)
    tri = _triangle_indices(triangles, pos.shape[0])
    # One gather; TRIANGLE_LIST wants every corner repeated per triangle (no indices).
    return pos[tri.reshape(-1)]


def fade_colors(wilt, triangles):
    """Per-vertex petal colours for a TRIANGLE_LIST from each node's wilt level.

    The colour runs from morning-glory blue :data:`BLOOM_BLUE` (wilt 0) through
    :data:`WILT_VIOLET` (wilt 0.5) to purple-pink :data:`WILT_PINK` (wilt 1), linearly
    between those stops: red rises and blue falls monotonically as the petal wilts.

    :param wilt: wilt level per node, shape [node_count], dimensionless; 0 = fresh bloom,
        1 = fully wilted. Values outside [0, 1] are clipped; NaN/inf are rejected.
    :param triangles: node indices, shape [triangle_count, 3], integer.
    :return: float32 RGBA array of shape [3 * triangle_count, 4], alpha 1, in the same
        vertex order as :func:`triangle_list_points`.
    :raises ValueError: on a wrong shape, non-finite wilt or bad indices.
    """
    level = _finite_array(wilt, 'wilt', np.float64)
    if level.ndim != 1:
        raise ValueError(f'wilt must have shape [node_count], got {level.shape}')
    tri = _triangle_indices(triangles, level.shape[0])
    level = np.clip(level, 0.0, 1.0)
    # Colour the nodes first (node_count << vertex count), then gather to vertices.
    node_rgba = np.ones((level.shape[0], 4), dtype=np.float32)
    for channel in range(3):
        node_rgba[:, channel] = np.interp(level, _COLOR_STOPS, _COLOR_TABLE[:, channel])
    return node_rgba[tri.reshape(-1)]


# ---------------------------------------------------------------------------------------
# Marker encoding
# ---------------------------------------------------------------------------------------

def encode_marker(*, stamp_sec, stamp_nanosec, frame_id, ns, marker_id, points, colors,
                  position=(0.0, 0.0, 0.0), orientation=(0.0, 0.0, 0.0, 1.0),
                  scale=(1.0, 1.0, 1.0), color=(1.0, 1.0, 1.0, 1.0), action=ADD,
                  marker_type=TRIANGLE_LIST, frame_locked=False,
                  lifetime_sec=0, lifetime_nanosec=0):
    """Serialise a ``visualization_msgs/msg/Marker`` to CDR bytes without message objects.

    The result can be passed to ``Publisher.publish`` (a Marker publisher) directly. It
    equals ``rclpy.serialization.serialize_message`` of :func:`build_marker_message` with
    the same arguments in length and in every byte except alignment padding, which is
    zero here and uninitialised memory in rmw_fastrtps (see the module docstring).
    Fields not listed (texture, uv_coordinates, text, mesh_*) are left empty/false.

    :param stamp_sec: header.stamp seconds (int32), s.
    :param stamp_nanosec: header.stamp nanoseconds (uint32), ns.
    :param frame_id: header.frame_id (str, no NUL).
    :param ns: marker namespace (str, no NUL).
    :param marker_id: marker id (int32).
    :param points: vertices, shape [K, 3], float64, metres (K may be 0).
    :param colors: per-vertex RGBA, shape [K, 4] (stored as float32), or empty.
    :param position: pose.position (x, y, z), metres.
    :param orientation: pose.orientation quaternion (x, y, z, w), unitless.
    :param scale: scale (x, y, z), unitless for TRIANGLE_LIST.
    :param color: marker-wide RGBA (float32), used by viewers when ``colors`` is empty.
    :param action: ADD=0, DELETE=2, DELETEALL=3 (int32).
    :param marker_type: marker type (int32), default TRIANGLE_LIST=11.
    :param frame_locked: whether the marker follows its frame (bool).
    :param lifetime_sec: lifetime seconds (int32), s; 0 with 0 ns = forever.
    :param lifetime_nanosec: lifetime nanoseconds (uint32), ns.
    :return: the serialised message: 4-byte encapsulation header + CDR body.
    :raises ValueError: on a wrong shape, non-finite value, out-of-range integer or
        invalid string.
    """
    f = _normalise(MarkerFields(
        stamp_sec=stamp_sec, stamp_nanosec=stamp_nanosec, frame_id=frame_id, ns=ns,
        marker_id=marker_id, points=points, colors=colors, position=position,
        orientation=orientation, scale=scale, color=color, action=action,
        marker_type=marker_type, frame_locked=frame_locked, lifetime_sec=lifetime_sec,
        lifetime_nanosec=lifetime_nanosec))
    frame, name = f['frame_id'], f['ns']
    pts, cols = f['points'], f['colors']

    # Offsets are counted from the first body byte (after the encapsulation header).
    o_frame = 8                                      # after stamp (int32 + uint32)
    o_ns = _align(o_frame + 4 + len(frame) + 1, 4)
    o_ids = _align(o_ns + 4 + len(name) + 1, 4)      # id, type, action (3 x int32)
    o_middle = _align(o_ids + 12, 8)                 # pose starts with a float64
    o_npts = _align(o_middle + _MIDDLE.size, 4)
    # The first Point aligns to 8, none when there are no points. (Always a no-op for
    # Marker: pose..frame_locked is 113 bytes from an 8-aligned start, padded to 116,
    # plus the 4-byte count = 120.) Kept so the layout reads like the spec.
    o_pts = _align(o_npts + 4, 8) if len(pts) else o_npts + 4
    o_ncol = _align(o_pts + pts.nbytes, 4)
    o_cols = o_ncol + 4                              # ColorRGBA: float32, already aligned
    o_tail = o_cols + cols.nbytes                    # 4-aligned, so _TAIL is constant
    body_size = o_tail + len(_TAIL)

    h = len(_ENCAPSULATION)
    out = np.zeros(h + body_size, dtype=np.uint8)    # zeros = the padding bytes
    out[:h] = np.frombuffer(_ENCAPSULATION, dtype=np.uint8)
    struct.pack_into('<iII', out, h, f['stamp_sec'], f['stamp_nanosec'], len(frame) + 1)
    out[h + o_frame + 4:h + o_frame + 4 + len(frame)] = np.frombuffer(frame, np.uint8)
    struct.pack_into('<I', out, h + o_ns, len(name) + 1)
    out[h + o_ns + 4:h + o_ns + 4 + len(name)] = np.frombuffer(name, np.uint8)
    struct.pack_into('<3i', out, h + o_ids,
                     f['marker_id'], f['marker_type'], f['action'])
    _MIDDLE.pack_into(out, h + o_middle,
                      *f['position'].tolist(), *f['orientation'].tolist(),
                      *f['scale'].tolist(), *f['color'].tolist(),
                      f['lifetime_sec'], f['lifetime_nanosec'], f['frame_locked'])
    struct.pack_into('<I', out, h + o_npts, len(pts))
    # The bulk of the message: two memcpy-speed copies instead of 15,000 objects.
    out[h + o_pts:h + o_pts + pts.nbytes] = pts.reshape(-1).view(np.uint8)
    struct.pack_into('<I', out, h + o_ncol, len(cols))
    out[h + o_cols:h + o_cols + cols.nbytes] = cols.reshape(-1).view(np.uint8)
    out[h + o_tail:] = np.frombuffer(_TAIL, dtype=np.uint8)
    return out.tobytes()


def build_marker_message(*, stamp_sec, stamp_nanosec, frame_id, ns, marker_id, points,
                         colors, position=(0.0, 0.0, 0.0),
                         orientation=(0.0, 0.0, 0.0, 1.0), scale=(1.0, 1.0, 1.0),
                         color=(1.0, 1.0, 1.0, 1.0), action=ADD,
                         marker_type=TRIANGLE_LIST, frame_locked=False,
                         lifetime_sec=0, lifetime_nanosec=0):
    """The same Marker as :func:`encode_marker`, built field by field as message objects.

    Slow (one ``Point`` and one ``ColorRGBA`` object per vertex) but obviously correct:
    the reference for tests and benchmarks. Arguments, units and shapes are exactly those
    of :func:`encode_marker`; requires ``visualization_msgs`` (ROS 2).

    :return: a ``visualization_msgs.msg.Marker``.
    :raises ValueError: as :func:`encode_marker`.
    """
    # Imported here so this module stays importable without ROS.
    from geometry_msgs.msg import Point
    from std_msgs.msg import ColorRGBA
    from visualization_msgs.msg import Marker

    f = _normalise(MarkerFields(
        stamp_sec=stamp_sec, stamp_nanosec=stamp_nanosec, frame_id=frame_id, ns=ns,
        marker_id=marker_id, points=points, colors=colors, position=position,
        orientation=orientation, scale=scale, color=color, action=action,
        marker_type=marker_type, frame_locked=frame_locked, lifetime_sec=lifetime_sec,
        lifetime_nanosec=lifetime_nanosec))
    m = Marker()
    m.header.stamp.sec = f['stamp_sec']
    m.header.stamp.nanosec = f['stamp_nanosec']
    m.header.frame_id = f['frame_id'].decode('utf-8')
    m.ns = f['ns'].decode('utf-8')
    m.id = f['marker_id']
    m.type = f['marker_type']
    m.action = f['action']
    px, py, pz = f['position'].tolist()
    m.pose.position.x, m.pose.position.y, m.pose.position.z = px, py, pz
    qx, qy, qz, qw = f['orientation'].tolist()
    m.pose.orientation.x, m.pose.orientation.y = qx, qy
    m.pose.orientation.z, m.pose.orientation.w = qz, qw
    m.scale.x, m.scale.y, m.scale.z = f['scale'].tolist()
    m.color.r, m.color.g, m.color.b, m.color.a = f['color'].tolist()
    m.lifetime.sec = f['lifetime_sec']
    m.lifetime.nanosec = f['lifetime_nanosec']
    m.frame_locked = f['frame_locked']
    m.points = [Point(x=x, y=y, z=z) for x, y, z in f['points'].tolist()]
    m.colors = [ColorRGBA(r=r, g=g, b=b, a=a) for r, g, b, a in f['colors'].tolist()]
    return m
