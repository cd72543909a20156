"""MCAP recording in the ROS 2 profile, written the way rosbag2's MCAP storage writes it.

The files this module writes open in Foxglove and in ``ros2 bag info/play`` (rosbag2 Jazzy with
``rosbag2_storage_mcap``) without any conversion:

* header profile ``ros2``; chunked, zstd-compressed, with message indexes, chunk indexes,
  statistics, repeated schemas/channels and summary offsets (``mcap.writer.Writer`` defaults);
* one schema per message type: name ``pkg/msg/Type``, encoding ``ros2msg``, data the full
  concatenated ``.msg`` text (see :func:`message_definition`);
* one channel per topic: message encoding ``cdr``, metadata ``offered_qos_profiles`` (the YAML
  rosbag2 Jazzy writes) and ``topic_type_hash`` (``RIHS01_...``) when it is known;
* at :meth:`Ros2McapWriter.close`, a metadata record named ``rosbag2`` whose single key
  ``serialized_metadata`` holds the bag's metadata (rosbag2 metadata version 9) as YAML.

The writer imports no rclpy: the payloads are CDR bytes already serialized by whoever calls
:meth:`Ros2McapWriter.write`, and ``.msg`` files are read from each package's ``share`` directory.

CDR as the specification has it
-------------------------------
rclpy's serializer (rmw_fastrtps, Fast CDR 2.2.5) counts alignment padding before the
elements of an *empty* sequence of 8-byte primitives (``int64[]``, ``float64[]``, ...) into the
message size although it writes none, so such a payload ends in garbage bytes; spec-following
readers (Foxglove's ``@foxglove/cdr``, ``rosbags``) reject it ("CDR message size mismatch").
Every ``rcl_interfaces/ParameterValue`` has two such sequences. :class:`SpecCdr` gives the
spec's bytes per type: a type whose layout cannot hit the case is passed through untouched
(decided once from its field types; a flower Marker costs nothing), any other message is read
with rclpy and written again with mcap-ros2-support's encoder, which follows the spec.
Only :class:`SpecCdr` needs rclpy, and imports it when used.

Recovering a recording that was killed
--------------------------------------
MCAP writes a chunk to the file only when it is complete, and the summary only at ``close()``.
A recorder killed with SIGKILL (or a power-off of the process) therefore leaves a file whose
data section ends in the middle of, or right after, a chunk, and which has no summary, so an
indexed (seeking) reader cannot use it. Every *completed* chunk is intact, though: a sequential
(non-seeking) read returns all its messages and then stops with an error at the truncation.
:func:`recover` does exactly that and copies what it read into a new, well-formed file::

    python -c "from asagao_ros.recording import recover; print(recover('killed.mcap', 'ok.mcap'))"

Only the messages of the last, unfinished chunk are lost; choose a smaller ``chunk_size`` (the
recorder's ``chunk_size_bytes`` parameter) to lose less, at some cost in compression ratio.
"""
import array
import functools
import io
import json
import os
import re
import struct
import sys
import threading
import time
from typing import Any, Dict, Iterable, Iterator, List, Optional, Tuple, Union

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer, __version__ as _MCAP_VERSION
import yaml

__all__ = [
    'DEFAULT_CHUNK_SIZE',
    'Ros2McapWriter',
    'SpecCdr',
    'UnwritablePathError',
    'check_writable',
    'default_output_path',
    'iter_records_until_error',
    'message_class',
    'message_definition',
    'offered_qos_profiles_yaml',
    'read_messages',
    'recover',
    'spec_cdr',
    'type_description_hash',
]

#: Default chunk size: large enough for good zstd ratios, small enough to lose little on SIGKILL.
DEFAULT_CHUNK_SIZE = 1024 * 1024

#: rosbag2 metadata version written by rosbag2 Jazzy (QoS policies serialized as names).
ROSBAG2_METADATA_VERSION = 9

_SEPARATOR = '=' * 80

# Builtin field types of the ROS 2 .msg format; everything else is a message type.
_PRIMITIVE_TYPES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring',
))

_IDL_INCLUDE = re.compile(r'^#include\s+["<]([A-Za-z0-9_/]+)\.idl[">]', re.MULTILINE)


def _package_version() -> str:
    try:
        from importlib.metadata import version
        return version('asagao_ros')
    except Exception:  # not installed (running from a source tree)
        return '0.1.0'


LIBRARY = f'asagao_ros/{_package_version()} (mcap-python/{_MCAP_VERSION})'


class UnwritablePathError(OSError):
    """The output path cannot be written; ``str()`` is a one-line message naming the path."""

    def __init__(self, message: str, path: str):
        super().__init__(message)
        self.message = message
        self.filename = path

    def __str__(self) -> str:
        return self.message


# --------------------------------------------------------------------------------------------
# Message definitions
# --------------------------------------------------------------------------------------------

def _split_type(type_name: str) -> Tuple[str, str, str]:
    """Split 'pkg/msg/Type' or 'pkg/Type' into (pkg, 'msg', 'Type')."""
    parts = type_name.strip().split('/')
    if len(parts) == 2:
        return parts[0], 'msg', parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise ValueError(f"not a ROS 2 type name (expected 'pkg/msg/Type'): {type_name!r}")


def _prefix_candidates() -> List[str]:
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes += [sys.prefix, sys.base_prefix]
    distro = os.environ.get('ROS_DISTRO') or 'jazzy'
    prefixes.append(os.path.join('/opt/ros', distro))
    seen = []
    for prefix in prefixes:
        if prefix not in seen:
            seen.append(prefix)
    return seen


def _share_dirs(package: str) -> List[str]:
    """Candidate share directories of ``package``: the ament index first, then known prefixes."""
    dirs = []
    try:
        from ament_index_python.packages import get_package_share_directory
        dirs.append(get_package_share_directory(package))
    except Exception:
        # No AMENT_PREFIX_PATH (a plain virtualenv with ROS wheels) or package not indexed.
        pass
    for prefix in _prefix_candidates():
        candidate = os.path.join(prefix, 'share', package)
        if candidate not in dirs:
            dirs.append(candidate)
    return dirs


@functools.lru_cache(maxsize=None)
def _interface_file(package: str, namespace: str, name: str, ext: str) -> str:
    """Path of ``share/<package>/<namespace>/<name><ext>``; LookupError if none exists."""
    tried = []
    for share in _share_dirs(package):
        path = os.path.join(share, namespace, name + ext)
        if os.path.isfile(path):
            return path
        tried.append(path)
    raise LookupError(f'no {ext} file for {package}/{namespace}/{name} (looked in: '
                      + ', '.join(tried) + ')')


@functools.lru_cache(maxsize=None)
def interface_text(package: str, namespace: str, name: str, ext: str) -> str:
    """The text of interface ``package/namespace/name`` + ``ext`` ('.msg', '.srv', '.idl')
    as installed (a full ROS install or a virtualenv of ROS wheels)."""
    with open(_interface_file(package, namespace, name, ext), encoding='utf-8') as f:
        return f.read()


def _msg_fields(text: str) -> Iterator[Tuple[str, str, bool]]:
    """Yield (type, name, is_constant) for each field/constant line of a .msg text."""
    for raw_line in text.splitlines():
        # A comment can follow a field; the type and name always come before any '#'.
        line = raw_line.split('#', 1)[0].strip()
        if not line:
            continue
        parts = line.split(None, 1)
        if len(parts) < 2:
            continue
        ftype, rest = parts
        yield ftype, rest.split()[0].split('=')[0], '=' in rest


def _normalize_field_type(ftype: str, package: str) -> Optional[str]:
    """Return 'pkg/Type' for a message-typed field, None for a builtin one."""
    base = ftype.split('[', 1)[0]          # arrays: T[], T[3], T[<=3]
    base = base.split('<=', 1)[0]          # bounded strings: string<=10
    if base in _PRIMITIVE_TYPES:
        return None
    if base == 'Header':                   # shorthand kept by the .msg format
        return 'std_msgs/Header'
    parts = base.split('/')
    if len(parts) == 1:
        return f'{package}/{base}'         # same-package reference
    if len(parts) == 3:
        return f'{parts[0]}/{parts[2]}'    # pkg/msg/Type written out in full
    return base


def _msg_dependencies(text: str, package: str) -> List[str]:
    deps = set()
    for ftype, _name, _const in _msg_fields(text):
        dep = _normalize_field_type(ftype, package)
        if dep is not None:
            deps.add(dep)
    # Sorted, as rosbag2 keeps them in a std::set, so files are byte-identical to rosbag2's.
    return sorted(deps)


def message_definition(type_name: str) -> str:
    """Full ``ros2msg`` schema text of ``type_name`` ('pkg/msg/Type' or 'pkg/Type').

    The type's own ``.msg`` text, followed by each message type it uses (recursively, each
    once, depth first, in sorted order per level like rosbag2), every one introduced by a line
    of 80 ``=`` and a line ``MSG: pkg/Type``. Raises LookupError if a ``.msg`` is missing.

    The one schema text of every ``ros2msg`` consumer here: the recorder, asagao_render and
    the Foxglove bridge. The section lines name a type as the fields do (``pkg/Type``), as
    rosbag2 writes them: Foxglove's and Lichtblick's parsers (``@foxglove/rosmsg``,
    ``@lichtblick/rosmsg``) look a field's type up by that exact name and reject a text
    whose sections say ``pkg/msg/Type`` (test/test_viewer_parsers.py runs both).
    """
    package, namespace, name = _split_type(type_name)
    return _full_text(package, namespace, name)


@functools.lru_cache(maxsize=None)
def _full_text(package: str, namespace: str, name: str) -> str:
    seen = set()

    def append(pkg: str, ns: str, nm: str, depth: int) -> str:
        if depth <= 0:
            raise LookupError(f'message definition of {package}/{ns}/{name} nests too deeply')
        text = interface_text(pkg, ns, nm, '.msg')
        result = text
        for dep in _msg_dependencies(text, pkg):
            if dep in seen:
                continue
            seen.add(dep)
            dep_pkg, dep_name = dep.split('/')
            result += f'\n{_SEPARATOR}\nMSG: {dep}\n' + append(dep_pkg, 'msg', dep_name, depth - 1)
        return result

    return append(package, namespace, name, 50)


def _idl_definition(type_name: str) -> str:
    """rosbag2's fallback when no .msg exists: IDL texts, each after an ``IDL: pkg/msg/T``."""
    seen = set()

    def append(full: str, depth: int) -> str:
        if depth <= 0:
            raise LookupError(f'IDL definition of {type_name} nests too deeply')
        pkg, ns, nm = _split_type(full)
        text = interface_text(pkg, ns, nm, '.idl')
        result = text
        for dep in sorted(set(_IDL_INCLUDE.findall(text))):
            if dep not in seen:
                seen.add(dep)
                result += f'\n{_SEPARATOR}\nIDL: {dep}\n' + append(dep, depth - 1)
        return result

    pkg, ns, nm = _split_type(type_name)
    root = f'{pkg}/{ns}/{nm}'
    return f'{_SEPARATOR}\nIDL: {root}\n' + append(root, 50)


def _schema_for(type_name: str) -> Tuple[str, bytes]:
    """(schema encoding, schema data) as rosbag2 chooses them: .msg, else .idl, else unknown."""
    try:
        return 'ros2msg', message_definition(type_name).encode('utf-8')
    except LookupError:
        pass
    try:
        return 'ros2idl', _idl_definition(type_name).encode('utf-8')
    except LookupError:
        return 'unknown', b''


@functools.lru_cache(maxsize=None)
def type_description_hash(type_name: str) -> Optional[str]:
    """RIHS01 type hash of ``type_name`` from the ``<Type>.json`` rosidl installs, or None.

    rosidl_generator_type_description installs ``share/<pkg>/msg/<Type>.json`` holding the
    type description and its ``type_hashes``; that is the same value the type support reports.
    """
    try:
        package, namespace, name = _split_type(type_name)
        with open(_interface_file(package, namespace, name, '.json'), encoding='utf-8') as f:
            doc = json.load(f)
    except (LookupError, OSError, ValueError):
        return None
    full = f'{package}/{namespace}/{name}'
    for entry in doc.get('type_hashes', []):
        if entry.get('type_name') == full and str(entry.get('hash_string', '')).startswith('RIHS'):
            return entry['hash_string']
    return None


@functools.lru_cache(maxsize=None)
def _starts_with_stamp(type_name: str) -> bool:
    """True if the CDR payload begins with a builtin_interfaces/Time (header.stamp or stamp)."""
    try:
        package, namespace, name = _split_type(type_name)
        text = interface_text(package, namespace, name, '.msg')
    except (LookupError, ValueError, OSError):
        return False
    for ftype, fname, constant in _msg_fields(text):
        if constant:
            continue
        dep = _normalize_field_type(ftype, package)
        if '[' in ftype:
            return False
        if dep == 'std_msgs/Header':
            return True
        return dep == 'builtin_interfaces/Time' and fname == 'stamp'
    return False


def _stamp_ns(data: bytes) -> Optional[int]:
    """The leading Time of a CDR message as ns, None if absent or unset (all zero)."""
    if len(data) < 12:
        return None
    # Encapsulation header: 0x00 0x01 = CDR little endian, 0x00 0x00 = big endian.
    endian = '<' if data[1] & 1 else '>'
    sec, nanosec = struct.unpack_from(endian + 'iI', data, 4)
    if (sec == 0 and nanosec == 0) or sec < 0 or nanosec >= 1_000_000_000:
        return None
    return sec * 1_000_000_000 + nanosec


# --------------------------------------------------------------------------------------------
# CDR as the specification has it (see the module docstring)
# --------------------------------------------------------------------------------------------

# Size (= alignment) in bytes of each rosidl_parser BasicType.
_BASIC_SIZES = {
    'boolean': 1, 'octet': 1, 'char': 1, 'int8': 1, 'uint8': 1,
    'int16': 2, 'uint16': 2, 'short': 2, 'unsigned short': 2,
    'int32': 4, 'uint32': 4, 'long': 4, 'unsigned long': 4, 'float': 4,
    'int64': 8, 'uint64': 8, 'long long': 8, 'unsigned long long': 8, 'double': 8,
}


class _UnknownLayout(Exception):
    """A field type the layout check does not know: treat the type as needing re-encoding."""


def message_class(type_name: str) -> type:
    """The rclpy message class of 'pkg/msg/Type' (imports ``pkg.msg``)."""
    import importlib
    package, namespace, name = _split_type(type_name)
    return getattr(importlib.import_module(f'{package}.{namespace}'), name)


# The body offset is tracked as "offset = residue (mod modulus)", modulus 1, 2, 4 or 8: after
# a string or a sequence it is only known as far as the alignment guarantees.
def _aligned(state: Tuple[int, int], size: int) -> Tuple[int, int]:
    modulus, residue = state
    if modulus < size:
        return size, 0
    return modulus, (residue + (-residue) % size) % modulus


def _advanced(state: Tuple[int, int], count: int) -> Tuple[int, int]:
    modulus, residue = state
    return modulus, (residue + count) % modulus


def _either(a: Tuple[int, int], b: Tuple[int, int]) -> Tuple[int, int]:
    """What is known of the offset if it is ``a`` or ``b``."""
    modulus = min(a[0], b[0])
    while a[1] % modulus != b[1] % modulus:
        modulus //= 2
    return modulus, a[1] % modulus


def _max_alignment(slot: Any) -> int:
    from rosidl_parser import definition as d
    if isinstance(slot, d.BasicType):
        if slot.typename not in _BASIC_SIZES:
            raise _UnknownLayout(slot.typename)
        return _BASIC_SIZES[slot.typename]
    if isinstance(slot, (d.AbstractGenericString, d.AbstractSequence)):
        return 4 if isinstance(slot, d.AbstractGenericString) \
            else max(4, _max_alignment(slot.value_type))
    if isinstance(slot, d.Array):
        return _max_alignment(slot.value_type)
    if isinstance(slot, d.NamespacedType):
        cls = message_class('/'.join(slot.namespaces + [slot.name]))
        return max([_max_alignment(s) for s in cls.SLOT_TYPES] or [1])
    raise _UnknownLayout(type(slot).__name__)


def _walk(slot: Any, state: Tuple[int, int]) -> Tuple[int, int]:
    """The offset state after ``slot``; raises _UnknownLayout where Fast CDR may differ."""
    from rosidl_parser import definition as d
    if isinstance(slot, d.BasicType):
        size = _max_alignment(slot)
        return _advanced(_aligned(state, size), size)
    if isinstance(slot, d.AbstractGenericString):
        return 1, 0                                     # uint32 length + bytes: unknown
    if isinstance(slot, d.NamespacedType):
        cls = message_class('/'.join(slot.namespaces + [slot.name]))
        if not cls.SLOT_TYPES:                          # an empty .msg is one uint8 on the wire
            return _advanced(state, 1)
        for member in cls.SLOT_TYPES:
            state = _walk(member, state)
        return state
    if isinstance(slot, d.Array):
        for _ in range(slot.size):
            state = _walk(slot.value_type, state)
        return state
    if isinstance(slot, d.AbstractSequence):
        after_count = _advanced(_aligned(state, 4), 4)
        element = _max_alignment(slot.value_type)
        # The one case: elements that align to 8 right after a count that may not be 8-aligned.
        # Fast CDR then sizes an empty sequence with padding the spec (and its data) lacks.
        # Checked for message elements too, although only primitives were seen to do it.
        if element >= 8 and not (after_count[0] == 8 and after_count[1] == 0):
            raise _UnknownLayout('8-byte elements after a count not 8-aligned')
        _walk(slot.value_type, (1, 0))                  # nothing inside an element either
        if isinstance(slot.value_type, d.BasicType):
            return _either(after_count, (element, 0))     # empty, or ends on an element
        return 1, 0
    raise _UnknownLayout(type(slot).__name__)


def rclpy_is_spec(cls: type) -> bool:
    """True if rclpy's CDR of every ``cls`` message is the spec's (up to padding values)."""
    state = (8, 0)
    try:
        for slot in cls.SLOT_TYPES:
            state = _walk(slot, state)
    except _UnknownLayout:
        return False
    return True


def _plain(value: Any) -> Any:
    """An rclpy message as nested dicts and lists, in the forms mcap-ros2-support writes."""
    fields = getattr(type(value), 'get_fields_and_field_types', None)
    if fields is not None:
        return {name: _plain(getattr(value, name)) for name in fields()}
    if isinstance(value, list):
        if value and isinstance(value[0], bytes):       # byte[]: a list of 1-byte bytes
            return b''.join(value)
        return [_plain(item) for item in value]
    if isinstance(value, bytes) and len(value) == 1:    # a byte field: rclpy's bytes([b])
        return value[0]
    if isinstance(value, array.array):                  # T[] of numbers: written as it is
        return value
    tolist = getattr(value, 'tolist', None)             # T[N] is a numpy array in rclpy
    return tolist() if tolist is not None else value


class SpecCdr:
    """Serializes messages of one ROS 2 type as CDR the specification has it.

    ``type_name`` is 'pkg/msg/Type'; ``cls`` its rclpy class (imported if not given). The
    schema text for the encoder comes from :func:`message_definition`, the same text the
    recording stores, found in a full ROS install and in a virtualenv of ROS wheels alike.
    """

    def __init__(self, type_name: str, cls: Optional[type] = None):
        self.type_name = '/'.join(_split_type(type_name))
        self.cls = cls if cls is not None else message_class(self.type_name)
        #: True when rclpy's bytes are already the spec's, so they pass through untouched.
        self.passthrough = rclpy_is_spec(self.cls)
        self._encode = None
        if not self.passthrough:
            from mcap_ros2._dynamic import serialize_dynamic  # mcap-ros2-support's encoder
            encoders = serialize_dynamic(self.type_name, message_definition(self.type_name))
            self._encode = encoders[self.type_name]

    def serialize(self, message: Any) -> bytes:
        """Spec CDR bytes (with the encapsulation header) of an rclpy ``message``."""
        if self.passthrough:
            from rclpy.serialization import serialize_message
            return serialize_message(message)
        return self._encode(_plain(message))

    def normalize(self, data: bytes) -> bytes:
        """Spec CDR bytes of a payload rclpy wrote (or any payload rclpy reads)."""
        if self.passthrough:
            return data
        from rclpy.serialization import deserialize_message
        return self._encode(_plain(deserialize_message(bytes(data), self.cls)))


@functools.lru_cache(maxsize=None)
def spec_cdr(type_name: str) -> SpecCdr:
    """The (cached) :class:`SpecCdr` of ``type_name`` ('pkg/msg/Type')."""
    return SpecCdr(type_name)


# --------------------------------------------------------------------------------------------
# QoS and rosbag2 metadata, serialized as rosbag2 Jazzy (yaml-cpp) does
# --------------------------------------------------------------------------------------------

# rmw enum values (as rclpy's QoS*Policy enums carry them) -> rmw_qos_*_policy_to_str names.
_POLICY_NAMES = {
    'history': {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'},
    'reliability': {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
                    4: 'best_available'},
    'durability': {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
                   4: 'best_available'},
    'liveliness': {0: 'system_default', 1: 'automatic', 3: 'manual_by_topic', 4: 'unknown',
                   5: 'best_available'},
}

# rclcpp::QoS defaults (rmw_qos_profile_default), used for keys a caller leaves out.
_QOS_DEFAULTS = {
    'history': 'keep_last', 'depth': 10, 'reliability': 'reliable', 'durability': 'volatile',
    'deadline': 0, 'lifespan': 0, 'liveliness': 'system_default',
    'liveliness_lease_duration': 0, 'avoid_ros_namespace_conventions': False,
}

_DURATION_KEYS = ('deadline', 'lifespan', 'liveliness_lease_duration')
_QOS_KEYS = ('history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan',
             'liveliness', 'liveliness_lease_duration', 'avoid_ros_namespace_conventions')


def _policy_name(kind: str, value: Any) -> str:
    if isinstance(value, str):
        return value.strip().lower()
    name = getattr(value, 'name', None)  # rclpy enum member
    if isinstance(name, str):
        return name.lower()
    return _POLICY_NAMES[kind].get(int(value), 'unknown')


def _duration(value: Any) -> Dict[str, int]:
    if value is None:
        return {'sec': 0, 'nsec': 0}
    if isinstance(value, dict):
        return {'sec': int(value.get('sec', 0)), 'nsec': int(value.get('nsec', 0))}
    ns = getattr(value, 'nanoseconds', value)  # rclpy Duration, or plain ns
    ns = int(ns)
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def _qos_profile(qos: Any) -> Dict[str, Any]:
    """One QoS (dict or rclpy QoSProfile-like object) as rosbag2's ordered YAML mapping."""
    def get(key):
        if isinstance(qos, dict):
            return qos.get(key, _QOS_DEFAULTS[key])
        return getattr(qos, key, _QOS_DEFAULTS[key])

    out: Dict[str, Any] = {}
    for key in _QOS_KEYS:
        value = get(key)
        if key in _POLICY_NAMES:
            out[key] = _policy_name(key, value)
        elif key in _DURATION_KEYS:
            out[key] = _duration(value)
        elif key == 'depth':
            out[key] = int(value)
        else:
            out[key] = bool(value)
    return out


def _qos_profiles(qos: Any) -> List[Dict[str, Any]]:
    if qos is None:
        return []
    if isinstance(qos, (list, tuple)):
        return [_qos_profile(q) for q in qos]
    return [_qos_profile(qos)]


class _RosbagYamlDumper(yaml.SafeDumper):
    """PyYAML's safe dumper set to write what rosbag2 Jazzy's yaml-cpp ``YAML::Dump`` writes.

    yaml-cpp indents a sequence under its mapping key (PyYAML's default does not), quotes
    with double quotes (PyYAML prefers single) and writes null as ``~``; the rest (block
    style, keys in insertion order, quoting only where a plain scalar would read back as
    something else) is PyYAML's own.
    """

    def increase_indent(self, flow=False, indentless=False):
        return super().increase_indent(flow, False)

    def choose_scalar_style(self):
        style = super().choose_scalar_style()
        return '"' if style == "'" else style


_RosbagYamlDumper.add_representer(
    type(None), lambda dumper, _: dumper.represent_scalar('tag:yaml.org,2002:null', '~'))


def _dump_yaml(value: Any) -> str:
    """``value`` as block-style YAML with no trailing newline, as yaml-cpp's Dump gives it."""
    # width: no line folding (a long type name or hash stays on its line).
    text = yaml.dump(value, Dumper=_RosbagYamlDumper, default_flow_style=False,
                     sort_keys=False, allow_unicode=True, width=1 << 30)
    # A bare top-level scalar ends in PyYAML's document end marker; yaml-cpp writes none.
    if text.endswith('\n...\n'):
        text = text[:-4]
    return text.rstrip('\n')


def offered_qos_profiles_yaml(qos: Any) -> str:
    """The ``offered_qos_profiles`` text rosbag2 Jazzy stores in channel metadata.

    ``qos`` is one QoS or a list of them (one per publisher); each is a dict or an object
    with rclpy QoSProfile attributes. Policies are written by name (metadata version 9).
    """
    return _dump_yaml(_qos_profiles(qos))


# --------------------------------------------------------------------------------------------
# Paths
# --------------------------------------------------------------------------------------------

def default_output_path() -> str:
    """``recordings/asagao-YYYYmmdd-HHMMSS.mcap``, relative to the current directory."""
    return os.path.join('recordings', time.strftime('asagao-%Y%m%d-%H%M%S.mcap'))


def check_writable(path: Union[str, os.PathLike]) -> str:
    """Make sure a recording can be created at ``path``; return its absolute path.

    Creates missing parent directories. Raises :class:`UnwritablePathError` (an OSError) with
    a one-line message naming the path if it is a directory, its directory cannot be created,
    or the file cannot be opened for writing. Leaves no file behind.
    """
    shown = os.fspath(path)
    if not shown:
        raise UnwritablePathError('cannot record: empty output path', shown)
    full = os.path.abspath(shown)
    if os.path.isdir(full):
        raise UnwritablePathError(f"cannot record to '{shown}': it is a directory", shown)
    parent = os.path.dirname(full)
    try:
        os.makedirs(parent, exist_ok=True)
    except OSError as err:
        reason = err.strerror or str(err)
        if isinstance(err, FileExistsError):
            reason = 'a file is in the way'
        raise UnwritablePathError(
            f"cannot record to '{shown}': cannot create directory '{parent}': {reason}",
            shown) from None
    existed = os.path.exists(full)
    try:
        with open(full, 'ab'):
            pass
    except OSError as err:
        raise UnwritablePathError(
            f"cannot record to '{shown}': {err.strerror or err}", shown) from None
    if not existed:
        try:
            os.unlink(full)
        except OSError:
            pass
    return full


# --------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------

class _Topic:
    __slots__ = ('channel_id', 'topic', 'type_name', 'qos', 'type_hash', 'stamped', 'count')

    def __init__(self, channel_id, topic, type_name, qos, type_hash, stamped):
        self.channel_id = channel_id
        self.topic = topic
        self.type_name = type_name
        self.qos = qos
        self.type_hash = type_hash
        self.stamped = stamped
        self.count = 0


class Ros2McapWriter:
    """Write a ROS 2 MCAP recording as rosbag2's MCAP storage plugin (Jazzy) does.

    ``output`` is a path or a binary stream opened for writing (a stream is not closed).
    ``chunk_size`` is the uncompressed size at which a chunk is compressed and written; what
    is still in the open chunk is what a SIGKILL loses (see :func:`recover`).

    Use as a context manager, or call :meth:`close` (idempotent), which writes the
    ``rosbag2`` metadata record and the summary. I/O errors (e.g. a full disk) raise OSError
    naming the path; after one, the writer refuses further writes.
    """

    def __init__(self, output: Union[str, os.PathLike, Any], *,
                 chunk_size: int = DEFAULT_CHUNK_SIZE, ros_distro: str = 'jazzy',
                 library: str = LIBRARY):
        if int(chunk_size) <= 0:
            raise ValueError(f'chunk_size must be positive, got {chunk_size}')
        self._lock = threading.RLock()
        self._closed = False
        self._broken = False
        self._ros_distro = ros_distro
        if isinstance(output, (str, os.PathLike)):
            self._path = os.fspath(output)
            try:
                self._stream = open(self._path, 'wb')
            except OSError as err:
                raise OSError(err.errno, f'cannot open recording for writing: {err.strerror}',
                              self._path) from err
            self._owns_stream = True
        else:
            self._path = getattr(output, 'name', '<stream>')
            if not isinstance(self._path, str):
                self._path = '<stream>'
            # A raw stream gets its buffer here rather than inside mcap's Writer, so that
            # flush() below reaches the raw stream.
            self._stream = io.BufferedWriter(output) if isinstance(output, io.RawIOBase) \
                else output
            self._owns_stream = False
        self._topics: Dict[str, _Topic] = {}
        self._by_channel: Dict[int, _Topic] = {}
        self._schemas: Dict[str, int] = {}
        self._message_count = 0
        self._start_ns: Optional[int] = None
        self._end_ns: Optional[int] = None
        self._writer = Writer(
            self._stream,
            chunk_size=int(chunk_size),
            compression=CompressionType.ZSTD,
            index_types=IndexType.ALL,
            repeat_channels=True,
            repeat_schemas=True,
            use_chunking=True,
            use_statistics=True,
            use_summary_offsets=True,
        )
        # The header goes out at once, so even a recording killed right away is an MCAP file.
        try:
            self._io(lambda: self._writer.start(profile='ros2', library=library))
        except OSError:
            self._closed = True
            if self._owns_stream:
                try:
                    self._stream.close()
                except OSError:
                    pass  # the same failure again, already being reported
            raise

    # -- properties -------------------------------------------------------------------------

    @property
    def path(self) -> str:
        """The output path (or the stream's name)."""
        return self._path

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self._message_count

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has run."""
        return self._closed

    def channel_id(self, topic: str) -> Optional[int]:
        """Channel id of ``topic``, None if it was not added."""
        entry = self._topics.get(topic)
        return entry.channel_id if entry else None

    # -- writing ----------------------------------------------------------------------------

    def _io(self, action):
        """Run a write on the underlying stream, turning I/O failures into an OSError naming
        the file, and making the writer refuse to go on (its output is incomplete)."""
        if self._broken:
            raise OSError(f'recording {self._path!r} is unusable after an earlier write error')
        try:
            result = action()
            self._stream.flush()  # completed chunks reach the OS, so a SIGKILL loses little
            return result
        except OSError as err:
            self._broken = True
            raise OSError(err.errno, f'writing the recording failed: {err.strerror or err}',
                          self._path) from err

    def _check_open(self):
        if self._closed:
            raise ValueError(f'recording {self._path!r} is closed')

    def add_topic(self, topic: str, type_name: str, *, qos: Any = None,
                  type_hash: Optional[str] = None) -> int:
        """Add a channel for ``topic`` of ROS type ``type_name`` ('pkg/msg/Type'); return its id.

        ``qos`` is the publishers' offered QoS: a dict (history, depth, reliability, durability,
        deadline, lifespan, liveliness, liveliness_lease_duration,
        avoid_ros_namespace_conventions; enums by name, value or rclpy enum; durations in ns,
        rclpy Duration or {sec, nsec}), an rclpy QoSProfile, or a list of them. ``type_hash``
        (RIHS01_...) defaults to the one rosidl installed with the type. The schema is written
        once per type. Adding a topic again with the same type returns the same channel.
        """
        with self._lock:
            self._check_open()
            if '/' in type_name and type_name.count('/') == 1:
                pkg, name = type_name.split('/')
                type_name = f'{pkg}/msg/{name}'
            _split_type(type_name)
            existing = self._topics.get(topic)
            if existing is not None:
                if existing.type_name != type_name:
                    raise ValueError(f'topic {topic} already recorded as {existing.type_name}, '
                                     f'not {type_name}')
                return existing.channel_id
            if not type_hash or not str(type_hash).startswith('RIHS'):
                type_hash = type_description_hash(type_name)
            schema_id = self._schemas.get(type_name)
            if schema_id is None:
                encoding, data = _schema_for(type_name)
                schema_id = self._io(lambda: self._writer.register_schema(
                    name=type_name, encoding=encoding, data=data))
                self._schemas[type_name] = schema_id
            profiles = _qos_profiles(qos)
            return self._add_channel(topic, type_name, schema_id, profiles, type_hash,
                                     _starts_with_stamp(type_name))

    def _add_channel(self, topic, type_name, schema_id, profiles, type_hash, stamped,
                     metadata=None) -> int:
        if metadata is None:
            metadata = {'offered_qos_profiles': _dump_yaml(profiles)}
            if type_hash:
                metadata['topic_type_hash'] = type_hash
        channel_id = self._io(lambda: self._writer.register_channel(
            topic=topic, message_encoding='cdr', schema_id=schema_id, metadata=metadata))
        entry = _Topic(channel_id, topic, type_name, profiles, type_hash, stamped)
        self._topics[topic] = entry
        self._by_channel[channel_id] = entry
        return channel_id

    def write(self, channel: Union[int, str], data: bytes, *, log_time_ns: int,
              publish_time_ns: Optional[int] = None, sequence: int = 0) -> None:
        """Write one serialized (CDR) message to ``channel`` (a channel id or a topic name).

        ``log_time_ns`` is the receive time. ``publish_time_ns`` defaults to the message's
        leading header stamp (std_msgs/Header, or a builtin_interfaces/Time ``stamp``) when the
        type has one and it is set, else to ``log_time_ns``.
        """
        with self._lock:
            self._check_open()
            entry = self._topics.get(channel) if isinstance(channel, str) \
                else self._by_channel.get(channel)
            if entry is None:
                raise KeyError(f'unknown channel {channel!r}; call add_topic() first')
            data = bytes(data)
            log_time_ns = int(log_time_ns)
            if publish_time_ns is None:
                publish_time_ns = _stamp_ns(data) if entry.stamped else None
                if publish_time_ns is None:
                    publish_time_ns = log_time_ns
            self._io(lambda: self._writer.add_message(
                channel_id=entry.channel_id, log_time=log_time_ns, data=data,
                publish_time=int(publish_time_ns), sequence=int(sequence)))
            entry.count += 1
            self._message_count += 1
            if self._start_ns is None or log_time_ns < self._start_ns:
                self._start_ns = log_time_ns
            if self._end_ns is None or log_time_ns > self._end_ns:
                self._end_ns = log_time_ns

    def flush(self) -> None:
        """Write the open chunk now (even if small) and flush the stream."""
        with self._lock:
            self._check_open()
            self._io(self._writer.flush)

    def bag_metadata(self) -> Dict[str, Any]:
        """The rosbag2 BagMetadata (version 9) of what was written so far, as a dict."""
        start = self._start_ns or 0
        duration = (self._end_ns - self._start_ns) if self._start_ns is not None else 0
        file_name = os.path.basename(self._path)
        topics = []
        for entry in self._topics.values():
            topics.append({
                'topic_metadata': {
                    'name': entry.topic,
                    'type': entry.type_name,
                    'serialization_format': 'cdr',
                    'offered_qos_profiles': entry.qos,
                    'type_description_hash': entry.type_hash or '',
                },
                'message_count': entry.count,
            })
        return {
            'version': ROSBAG2_METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': self._message_count,
            'topics_with_message_count': topics,
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [file_name],
            'files': [{
                'path': file_name,
                'starting_time': {'nanoseconds_since_epoch': start},
                'duration': {'nanoseconds': duration},
                'message_count': self._message_count,
            }],
            'custom_data': None,
            'ros_distro': self._ros_distro,
        }

    def close(self) -> None:
        """Write the ``rosbag2`` metadata record and the summary, then close the file.

        Safe to call more than once. After an earlier write error it only releases the file.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                if not self._broken:
                    serialized = _dump_yaml(self.bag_metadata())
                    self._io(lambda: self._writer.add_metadata(
                        'rosbag2', {'serialized_metadata': serialized}))
                    self._io(self._writer.finish)
            finally:
                if self._owns_stream:
                    try:
                        self._stream.close()
                    except OSError as err:
                        if not self._broken:
                            self._broken = True
                            raise OSError(err.errno, 'closing the recording failed: '
                                          f'{err.strerror or err}', self._path) from err

    def __enter__(self) -> 'Ros2McapWriter':
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()


# --------------------------------------------------------------------------------------------
# Reading and recovery
# --------------------------------------------------------------------------------------------

def read_messages(path: Union[str, os.PathLike]) -> Iterator[Tuple[str, str, int, int, bytes]]:
    """Yield (topic, schema_name, log_time_ns, publish_time_ns, data) in file order.

    Uses the summary and indexes of a complete file; a file without a summary is read
    sequentially (and a truncated one raises at the truncation: use :func:`recover`).
    """
    with open(path, 'rb') as stream:
        reader = make_reader(stream)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            yield (channel.topic, schema.name if schema is not None else '',
                   message.log_time, message.publish_time, message.data)


# What a sequential read of a truncated or torn file raises where the good data ends.
_TRUNCATION_ERRORS: Tuple[type, ...] = (McapError, struct.error, ValueError, EOFError)
try:
    import zstandard as _zstandard
    _TRUNCATION_ERRORS += (_zstandard.ZstdError,)
except ImportError:  # pragma: no cover - zstandard is a dependency of the writer
    pass


def recover(src: Union[str, os.PathLike], dst: Union[str, os.PathLike], *,
            chunk_size: int = DEFAULT_CHUNK_SIZE) -> int:
    """Copy every message of the completed chunks of ``src`` into a new, complete ``dst``.

    ``src`` is typically a recording whose writer was killed: it has no summary and may end
    inside a chunk. It is read sequentially (mcap's non-seeking StreamReader, chunk CRCs
    checked) until the first error; schemas, channels (with their metadata), messages (with
    their log/publish times and sequence numbers) and metadata records read so far go to
    ``dst``, which gets a fresh ``rosbag2`` metadata record and a summary. Returns the number
    of messages recovered. A ``src`` that is not an MCAP file at all raises McapError.
    """
    if os.path.abspath(os.fspath(src)) == os.path.abspath(os.fspath(dst)):
        raise ValueError('recover() needs a destination different from its source')
    schemas: Dict[int, Schema] = {}
    channel_map: Dict[int, int] = {}
    copied = 0
    with open(src, 'rb') as stream:
        records = StreamReader(stream, validate_crcs=True).records
        # Not even a magic and a header: not an MCAP file, which recovery cannot fix.
        first = next(records, None)
        if not isinstance(first, Header):
            raise McapError(f'{os.fspath(src)!r} does not start with an MCAP header')
        with Ros2McapWriter(dst, chunk_size=chunk_size) as out:
            try:
                for record in records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        if record.id not in channel_map:
                            channel_map[record.id] = _copy_channel(out, record, schemas)
                    elif isinstance(record, Message):
                        target = channel_map.get(record.channel_id)
                        if target is None:
                            continue
                        out.write(target, record.data, log_time_ns=record.log_time,
                                  publish_time_ns=record.publish_time,
                                  sequence=record.sequence)
                        copied += 1
                    elif isinstance(record, Metadata) and record.name != 'rosbag2':
                        # The rosbag2 record is rewritten by close() from what was copied.
                        out._io(lambda r=record: out._writer.add_metadata(r.name, r.metadata))
            except _TRUNCATION_ERRORS:
                pass  # the end of the good data
    return copied


def _copy_channel(out: Ros2McapWriter, channel: Channel, schemas: Dict[int, Schema]) -> int:
    schema = schemas.get(channel.schema_id)
    type_name = schema.name if schema is not None else ''
    schema_id = out._schemas.get(type_name)
    if schema_id is None:
        if schema is not None:
            schema_id = out._io(lambda: out._writer.register_schema(
                name=schema.name, encoding=schema.encoding, data=schema.data))
        else:
            schema_id = 0
        out._schemas[type_name] = schema_id
    profiles: List[Dict[str, Any]] = []
    text = channel.metadata.get('offered_qos_profiles', '')
    if text:
        try:
            loaded = yaml.safe_load(text)
            if isinstance(loaded, list):
                profiles = [_qos_profile(p) for p in loaded if isinstance(p, dict)]
        except Exception:
            profiles = []
    # The channel metadata is kept verbatim; the parsed profiles feed the rosbag2 record.
    return out._add_channel(channel.topic, type_name, schema_id, profiles,
                            channel.metadata.get('topic_type_hash') or None,
                            _starts_with_stamp(type_name) if type_name else False,
                            metadata=dict(channel.metadata))


def iter_records_until_error(path: Union[str, os.PathLike]) -> Iterable[Any]:
    """Yield the records a sequential read of ``path`` gets before any error (for tools)."""
    with open(path, 'rb') as stream:
        try:
            for record in StreamReader(stream, validate_crcs=True).records:
                yield record
        except _TRUNCATION_ERRORS:
            return
