"""ROS-free tests of the MCAP writer in asagao_ros.recording (no rclpy here)."""
import errno
import io
import os
import re
import shutil
import struct

import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from asagao_ros import recording
from asagao_ros.recording import (
    Ros2McapWriter, UnwritablePathError, check_writable, default_output_path,
    message_definition, read_messages, recover,
)

MARKER = 'visualization_msgs/msg/Marker'
DIAG = 'diagnostic_msgs/msg/DiagnosticArray'
STRING = 'std_msgs/msg/String'

LATCHED = {'history': 'keep_last', 'depth': 1, 'reliability': 'reliable',
           'durability': 'transient_local'}
# What Fast DDS reports for a default publisher (history unknown, infinite durations).
INFINITE_NS = 2 ** 63 - 1
DISCOVERED = {'history': 3, 'depth': 0, 'reliability': 1, 'durability': 2,
              'deadline': INFINITE_NS, 'lifespan': INFINITE_NS, 'liveliness': 1,
              'liveliness_lease_duration': INFINITE_NS,
              'avoid_ros_namespace_conventions': False}


def stamped_cdr(sec, nanosec, payload=b'', big_endian=False):
    """CDR bytes of a message starting with a Time (e.g. a Header), then arbitrary bytes."""
    if big_endian:
        return b'\x00\x00\x00\x00' + struct.pack('>iI', sec, nanosec) + payload
    return b'\x00\x01\x00\x00' + struct.pack('<iI', sec, nanosec) + payload


def string_cdr(text):
    raw = text.encode() + b'\x00'
    return b'\x00\x01\x00\x00' + struct.pack('<I', len(raw)) + raw


def share_file(package, name, ext='.msg'):
    for share in recording._share_dirs(package):
        path = os.path.join(share, 'msg', name + ext)
        if os.path.isfile(path):
            return path
    raise AssertionError(f'{package}/{name}{ext} not installed')


def read_text(package, name):
    with open(share_file(package, name), encoding='utf-8') as f:
        return f.read()


def sections(definition):
    """Split a full definition into [(None, main_text), ('pkg/Type', text), ...]."""
    parts = definition.split('\n' + '=' * 80 + '\n')
    out = [(None, parts[0])]
    for part in parts[1:]:
        header, _, text = part.partition('\n')
        assert header.startswith('MSG: '), header
        out.append((header[len('MSG: '):], text))
    return out


def summary_of(path):
    with open(path, 'rb') as f:
        reader = make_reader(f)
        return reader.get_header(), reader.get_summary(), list(reader.iter_metadata())


# ---------------------------------------------------------------------------- definitions

def test_marker_definition_lists_each_dependency_once_as_pkg_type():
    text = message_definition(MARKER)
    parts = sections(text)
    assert parts[0][1] == read_text('visualization_msgs', 'Marker')
    names = [name for name, _ in parts[1:]]
    assert len(names) == len(set(names))
    for expected in ('std_msgs/Header', 'builtin_interfaces/Time', 'builtin_interfaces/Duration',
                     'geometry_msgs/Pose', 'geometry_msgs/Point', 'geometry_msgs/Quaternion',
                     'geometry_msgs/Vector3', 'std_msgs/ColorRGBA',
                     'visualization_msgs/MeshFile', 'visualization_msgs/UVCoordinate',
                     'sensor_msgs/CompressedImage'):
        assert expected in names
    assert 'MSG: std_msgs/Header\n' in text
    assert not re.search(r'^MSG: \w+/msg/', text, re.MULTILINE)
    for name, body in parts[1:]:
        package, type_name = name.split('/')
        assert body.rstrip('\n') == read_text(package, type_name).rstrip('\n')
    # Same-package references and 'pkg/Type' accepted as input.
    assert message_definition('visualization_msgs/Marker') == text


def test_same_package_dependencies_are_qualified():
    names = [n for n, _ in sections(message_definition('rcl_interfaces/msg/ParameterEvent'))[1:]]
    assert names == ['builtin_interfaces/Time', 'rcl_interfaces/Parameter',
                     'rcl_interfaces/ParameterValue']


def test_definition_parser_handles_shorthand_bounds_arrays_constants(tmp_path, monkeypatch):
    msg_dir = tmp_path / 'share' / 'asagao_fake_msgs' / 'msg'
    msg_dir.mkdir(parents=True)
    (msg_dir / 'Thing.msg').write_text(
        '# A test type.\n'
        'Header header  # shorthand for std_msgs/Header\n'
        'int32 KIND_A=1  # a constant, not a field\n'
        'string<=10 short_name\n'
        'int32[<=3] bounded\n'
        'float64[4] fixed\n'
        'Other[] others\n'
        'builtin_interfaces/msg/Duration spelled_out\n'
        'string MOTTO="keep # this"\n')
    (msg_dir / 'Other.msg').write_text('uint8 value\nstd_msgs/ColorRGBA color\n')
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(tmp_path))
    parts = sections(message_definition('asagao_fake_msgs/msg/Thing'))
    assert [n for n, _ in parts[1:]] == [
        'asagao_fake_msgs/Other', 'std_msgs/ColorRGBA', 'builtin_interfaces/Duration',
        'std_msgs/Header', 'builtin_interfaces/Time']
    assert recording._starts_with_stamp('asagao_fake_msgs/msg/Thing')
    assert not recording._starts_with_stamp('asagao_fake_msgs/msg/Other')


def test_missing_definition_raises_lookup_error():
    with pytest.raises(LookupError):
        message_definition('asagao_no_such_msgs/msg/Nothing')


# ---------------------------------------------------------------------------- file layout

def write_sample(path, chunk_size=recording.DEFAULT_CHUNK_SIZE):
    with Ros2McapWriter(path, chunk_size=chunk_size) as writer:
        marker = writer.add_topic('/asagao/flower', MARKER, qos=LATCHED)
        diag = writer.add_topic('/diagnostics', DIAG, qos=[DISCOVERED, DISCOVERED])
        for i in range(5):
            writer.write(marker, stamped_cdr(100 + i, 7, b'm' * 50), log_time_ns=1000 + i)
            writer.write('/diagnostics', stamped_cdr(200 + i, 9), log_time_ns=2000 + i)
        assert writer.message_count == 10
        return marker, diag


def test_profile_encodings_chunks_and_summary(tmp_path):
    path = tmp_path / 'sample.mcap'
    write_sample(str(path))
    header, summary, _ = summary_of(path)
    assert header.profile == 'ros2'
    assert 'asagao_ros' in header.library
    assert {s.name: s.encoding for s in summary.schemas.values()} == {
        MARKER: 'ros2msg', DIAG: 'ros2msg'}
    for schema in summary.schemas.values():
        assert schema.data.decode() == message_definition(schema.name)
    assert {c.topic: c.message_encoding for c in summary.channels.values()} == {
        '/asagao/flower': 'cdr', '/diagnostics': 'cdr'}
    stats = summary.statistics
    assert stats.message_count == 10
    assert stats.schema_count == 2 and stats.channel_count == 2
    assert sorted(stats.channel_message_counts.values()) == [5, 5]
    assert stats.message_start_time == 1000 and stats.message_end_time == 2004
    assert summary.chunk_indexes and all(c.compression == 'zstd' for c in summary.chunk_indexes)
    assert all(c.message_index_offsets for c in summary.chunk_indexes)
    assert [m.name for m in summary.metadata_indexes] == ['rosbag2']
    with open(path, 'rb') as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks and {c.compression for c in chunks} == {'zstd'}


def test_schema_written_once_per_type(tmp_path):
    path = tmp_path / 'two.mcap'
    with Ros2McapWriter(str(path)) as writer:
        first = writer.add_topic('/a', STRING)
        second = writer.add_topic('/b', 'std_msgs/String')
        assert first != second
        assert writer.add_topic('/a', STRING) == first
        with pytest.raises(ValueError):
            writer.add_topic('/a', MARKER)
    _, summary, _ = summary_of(path)
    assert len(summary.schemas) == 1 and len(summary.channels) == 2


def test_small_chunk_size_makes_many_chunks(tmp_path):
    path = tmp_path / 'small.mcap'
    write_sample(str(path), chunk_size=200)
    _, summary, _ = summary_of(path)
    assert len(summary.chunk_indexes) >= 4


def test_qos_and_type_hash_metadata_per_channel(tmp_path):
    path = tmp_path / 'qos.mcap'
    write_sample(str(path))
    _, summary, _ = summary_of(path)
    channels = {c.topic: c for c in summary.channels.values()}
    marker_qos = channels['/asagao/flower'].metadata['offered_qos_profiles']
    # Exactly what rosbag2 Jazzy's YAML::Dump of the profile vector gives.
    assert marker_qos == (
        '- history: keep_last\n'
        '  depth: 1\n'
        '  reliability: reliable\n'
        '  durability: transient_local\n'
        '  deadline:\n'
        '    sec: 0\n'
        '    nsec: 0\n'
        '  lifespan:\n'
        '    sec: 0\n'
        '    nsec: 0\n'
        '  liveliness: system_default\n'
        '  liveliness_lease_duration:\n'
        '    sec: 0\n'
        '    nsec: 0\n'
        '  avoid_ros_namespace_conventions: false')
    diag_qos = yaml.safe_load(channels['/diagnostics'].metadata['offered_qos_profiles'])
    assert len(diag_qos) == 2
    assert diag_qos[0] == {
        'history': 'unknown', 'depth': 0, 'reliability': 'reliable', 'durability': 'volatile',
        'deadline': {'sec': 9223372036, 'nsec': 854775807},
        'lifespan': {'sec': 9223372036, 'nsec': 854775807},
        'liveliness': 'automatic',
        'liveliness_lease_duration': {'sec': 9223372036, 'nsec': 854775807},
        'avoid_ros_namespace_conventions': False}
    for channel in channels.values():
        schema = summary.schemas[channel.schema_id].name
        assert channel.metadata['topic_type_hash'] == recording.type_description_hash(schema)
        assert re.fullmatch(r'RIHS01_[0-9a-f]{64}', channel.metadata['topic_type_hash'])


def test_rosbag2_metadata_record(tmp_path):
    path = tmp_path / 'meta.mcap'
    write_sample(str(path))
    _, _, metadata = summary_of(path)
    assert [m.name for m in metadata] == ['rosbag2']
    assert list(metadata[0].metadata) == ['serialized_metadata']
    bag = yaml.safe_load(metadata[0].metadata['serialized_metadata'])
    assert bag['version'] == 9
    assert bag['storage_identifier'] == 'mcap'
    assert bag['ros_distro'] == 'jazzy'
    assert bag['message_count'] == 10
    assert bag['starting_time'] == {'nanoseconds_since_epoch': 1000}
    assert bag['duration'] == {'nanoseconds': 1004}
    assert bag['relative_file_paths'] == ['meta.mcap']
    assert bag['files'] == [{'path': 'meta.mcap',
                             'starting_time': {'nanoseconds_since_epoch': 1000},
                             'duration': {'nanoseconds': 1004}, 'message_count': 10}]
    assert bag['compression_format'] == '' and bag['compression_mode'] == ''
    assert bag['custom_data'] is None
    topics = {t['topic_metadata']['name']: t for t in bag['topics_with_message_count']}
    assert set(topics) == {'/asagao/flower', '/diagnostics'}
    flower = topics['/asagao/flower']
    assert flower['message_count'] == 5
    assert flower['topic_metadata']['type'] == MARKER
    assert flower['topic_metadata']['serialization_format'] == 'cdr'
    assert flower['topic_metadata']['offered_qos_profiles'][0]['durability'] == 'transient_local'
    assert flower['topic_metadata']['type_description_hash'].startswith('RIHS01_')


# ---------------------------------------------------------------------------- timestamps

def test_publish_time_comes_from_the_header_stamp(tmp_path):
    path = tmp_path / 'stamps.mcap'
    with Ros2McapWriter(str(path)) as writer:
        diag = writer.add_topic('/diagnostics', DIAG)
        events = writer.add_topic('/parameter_events', 'rcl_interfaces/msg/ParameterEvent')
        text = writer.add_topic('/chatter', STRING)
        writer.write(diag, stamped_cdr(12, 345), log_time_ns=99)
        writer.write(diag, stamped_cdr(13, 5, big_endian=True), log_time_ns=100)
        writer.write(diag, stamped_cdr(0, 0), log_time_ns=101)        # unset stamp
        writer.write(diag, stamped_cdr(14, 0), log_time_ns=102, publish_time_ns=7)
        writer.write(events, stamped_cdr(15, 1), log_time_ns=103)     # Time 'stamp' first
        writer.write(text, string_cdr('hello'), log_time_ns=104)      # no stamp at all
        writer.write(diag, b'\x00\x01', log_time_ns=105)              # too short to hold one
    got = [(topic, log, pub) for topic, _, log, pub, _ in read_messages(path)]
    assert got == [
        ('/diagnostics', 99, 12_000_000_345),
        ('/diagnostics', 100, 13_000_000_005),
        ('/diagnostics', 101, 101),
        ('/diagnostics', 102, 7),
        ('/parameter_events', 103, 15_000_000_001),
        ('/chatter', 104, 104),
        ('/diagnostics', 105, 105),
    ]


def test_read_messages_returns_schema_name_and_bytes(tmp_path):
    path = tmp_path / 'read.mcap'
    write_sample(str(path))
    messages = list(read_messages(path))
    assert len(messages) == 10
    topic, schema, log, pub, data = messages[0]
    assert (topic, schema, log, pub) == ('/asagao/flower', MARKER, 1000, 100_000_000_007)
    assert data == stamped_cdr(100, 7, b'm' * 50)


# ---------------------------------------------------------------------------- lifecycle

def test_close_is_idempotent_and_write_after_close_fails(tmp_path):
    writer = Ros2McapWriter(str(tmp_path / 'c.mcap'))
    channel = writer.add_topic('/chatter', STRING)
    writer.write(channel, string_cdr('x'), log_time_ns=1)
    writer.close()
    writer.close()
    assert writer.closed
    with pytest.raises(ValueError):
        writer.write(channel, string_cdr('y'), log_time_ns=2)
    with pytest.raises(KeyError):
        Ros2McapWriter(io.BytesIO()).write('/nope', b'', log_time_ns=0)


def test_writes_to_a_stream_without_closing_it():
    stream = io.BytesIO()
    with Ros2McapWriter(stream) as writer:
        writer.write(writer.add_topic('/chatter', STRING), string_cdr('x'), log_time_ns=5)
    assert not stream.closed
    stream.seek(0)
    assert make_reader(stream).get_summary().statistics.message_count == 1


def test_default_output_path():
    path = default_output_path()
    assert re.fullmatch(r'recordings/asagao-\d{8}-\d{6}\.mcap', path)


# ---------------------------------------------------------------------------- recovery

def test_recover_truncated_file_keeps_completed_chunks(tmp_path):
    full = tmp_path / 'full.mcap'
    with Ros2McapWriter(str(full), chunk_size=300) as writer:
        channel = writer.add_topic('/asagao/flower', MARKER, qos=LATCHED)
        for i in range(60):
            writer.write(channel, stamped_cdr(i, 0, b'p' * 40), log_time_ns=i)
    _, summary, _ = summary_of(full)
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 5
    victim = chunks[3]
    data = full.read_bytes()
    # As if killed while writing chunk 3: it and everything after it are gone or torn.
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:victim.chunk_start_offset + victim.chunk_length // 2])
    with pytest.raises(Exception):
        list(read_messages(cut))
    out = tmp_path / 'recovered.mcap'
    count = recover(cut, out)
    expected = [i for i in range(60) if i < victim.message_start_time]
    assert count == len(expected) > 0
    got = list(read_messages(out))
    assert [log for _, _, log, _, _ in got] == expected
    assert [pub for _, _, _, pub, _ in got] == [i * 1_000_000_000 for i in expected]
    assert all(d == stamped_cdr(log, 0, b'p' * 40) for _, _, log, _, d in got)
    header, rsummary, metadata = summary_of(out)
    assert header.profile == 'ros2'
    assert rsummary.statistics.message_count == count
    channel = next(iter(rsummary.channels.values()))
    original = next(iter(summary.channels.values()))
    assert channel.metadata == original.metadata
    bag = yaml.safe_load(metadata[0].metadata['serialized_metadata'])
    assert bag['message_count'] == count
    assert bag['topics_with_message_count'][0]['topic_metadata']['offered_qos_profiles'][0][
        'durability'] == 'transient_local'


def test_recover_a_live_snapshot_gets_every_flushed_chunk(tmp_path):
    live = tmp_path / 'live.mcap'
    writer = Ros2McapWriter(str(live), chunk_size=256)
    try:
        channel = writer.add_topic('/diagnostics', DIAG)
        for i in range(40):
            writer.write(channel, stamped_cdr(i, 1, b'd' * 30), log_time_ns=i)
        # What a SIGKILL right now would leave on disk.
        snapshot = tmp_path / 'snapshot.mcap'
        shutil.copyfile(live, snapshot)
    finally:
        writer.close()
    in_chunks = sum(1 for r in recording.iter_records_until_error(snapshot)
                    if type(r).__name__ == 'Message')
    out = tmp_path / 'out.mcap'
    count = recover(snapshot, out)
    assert count == in_chunks
    assert 40 - 10 <= count < 40
    assert [log for _, _, log, _, _ in read_messages(out)] == list(range(count))


def test_recover_rejects_non_mcap_and_same_path(tmp_path):
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'not an mcap file at all')
    with pytest.raises(Exception, match='magic|header'):
        recover(junk, tmp_path / 'never.mcap')
    with pytest.raises(ValueError):
        recover(junk, junk)


# ---------------------------------------------------------------------------- paths and IO

def test_check_writable_accepts_and_creates_directories(tmp_path):
    target = tmp_path / 'new' / 'deeper' / 'x.mcap'
    assert check_writable(target) == str(target)
    assert target.parent.is_dir()
    assert not target.exists()


def test_check_writable_refuses_a_directory(tmp_path):
    with pytest.raises(UnwritablePathError, match=re.escape(str(tmp_path)) + '.*directory'):
        check_writable(tmp_path)


def test_check_writable_refuses_a_path_under_a_file(tmp_path):
    blocker = tmp_path / 'file.txt'
    blocker.write_text('x')
    target = blocker / 'x.mcap'
    with pytest.raises(UnwritablePathError) as info:
        check_writable(target)
    assert str(target) in str(info.value)
    assert '\n' not in str(info.value)


def test_check_writable_refuses_an_uncreatable_directory():
    with pytest.raises(UnwritablePathError, match=re.escape('/proc/asagao-nope/y.mcap')):
        check_writable('/proc/asagao-nope/y.mcap')


def test_check_writable_refuses_permission_denied(tmp_path):
    if os.geteuid() == 0:
        target = '/sys/kernel/asagao-test.mcap'  # read-only even for root
        if not os.path.isdir('/sys/kernel'):
            pytest.skip('no /sys to test permission denied as root')
    else:
        locked = tmp_path / 'locked'
        locked.mkdir()
        locked.chmod(0o500)
        target = str(locked / 'x.mcap')
    with pytest.raises(UnwritablePathError, match=re.escape(target) + '.*(ermission|ead-only)'):
        check_writable(target)


class FailingStream(io.BytesIO):
    """A stream that fails like a full disk once ``limit`` bytes were written."""

    name = '/fake/disk/full.mcap'

    def __init__(self, limit):
        super().__init__()
        self.limit = limit

    def write(self, data):
        if self.tell() + len(data) > self.limit:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return super().write(data)


def test_disk_full_while_writing_raises_oserror_naming_the_path():
    writer = Ros2McapWriter(FailingStream(limit=4000), chunk_size=500)
    channel = writer.add_topic('/diagnostics', DIAG)
    with pytest.raises(OSError) as info:
        for i in range(1000):
            writer.write(channel, stamped_cdr(i, 0, b'z' * 100), log_time_ns=i)
    assert info.value.errno == errno.ENOSPC
    assert info.value.filename == FailingStream.name
    assert FailingStream.name in str(info.value)
    with pytest.raises(OSError):  # the file is incomplete: no silent carrying on
        writer.write(channel, stamped_cdr(1, 0), log_time_ns=1)
    writer.close()
    writer.close()


def test_disk_full_while_closing_raises():
    stream = FailingStream(limit=10 ** 9)
    writer = Ros2McapWriter(stream)
    writer.write(writer.add_topic('/chatter', STRING), string_cdr('x'), log_time_ns=1)
    stream.limit = stream.tell()
    with pytest.raises(OSError) as info:
        writer.close()
    assert info.value.errno == errno.ENOSPC
    writer.close()


@pytest.mark.skipif(not os.path.exists('/dev/full'), reason='needs /dev/full')
def test_dev_full_fails_at_start_with_the_path():
    with pytest.raises(OSError) as info:
        Ros2McapWriter('/dev/full')
    assert info.value.errno == errno.ENOSPC
    assert '/dev/full' in str(info.value)


def test_unopenable_path_raises_oserror_with_the_path(tmp_path):
    with pytest.raises(OSError) as info:
        Ros2McapWriter(str(tmp_path / 'missing' / 'x.mcap'))
    assert str(tmp_path / 'missing' / 'x.mcap') in str(info.value)
