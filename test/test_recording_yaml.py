"""The rosbag2 YAML of a recording comes from PyYAML, laid out as yaml-cpp (rosbag2) lays it.

rosbag2 Jazzy writes ``serialized_metadata`` and ``offered_qos_profiles`` with yaml-cpp's
``YAML::Dump``: sequences indented under their key, double quotes only where a plain scalar
would read back as something else, ``~`` for null, no trailing newline. The expected texts
below are that layout; every one must also read back to the value it was made from.
"""
import yaml

from asagao_ros import recording


def test_bag_metadata_layout_is_yaml_cpp_s():
    value = {
        'version': 9,
        'relative_file_paths': ['fade.mcap'],
        'files': [{'path': 'fade.mcap', 'duration': {'nanoseconds': 5}}],
        'topics_with_message_count': [],
        'compression_format': '',
        'custom_data': None,
        'ros_distro': 'jazzy',
    }
    text = recording._dump_yaml(value)
    assert text == (
        'version: 9\n'
        'relative_file_paths:\n'
        '  - fade.mcap\n'
        'files:\n'
        '  - path: fade.mcap\n'
        '    duration:\n'
        '      nanoseconds: 5\n'
        'topics_with_message_count: []\n'
        'compression_format: ""\n'
        'custom_data: ~\n'
        'ros_distro: jazzy')
    assert yaml.safe_load(text) == value


def test_strings_that_would_read_back_as_something_else_are_double_quoted():
    value = {'a': 'true', 'b': '1.5', 'c': 'null', 'd': '~', 'e': 'with: colon',
             'f': '/asagao/flower', 'g': 'RIHS01_' + '0' * 64, 'h': 'é', 'i': 'x' * 300}
    text = recording._dump_yaml(value)
    lines = dict(line.split(': ', 1) for line in text.splitlines())
    assert [lines[k] for k in 'abcde'] == ['"true"', '"1.5"', '"null"', '"~"',
                                          '"with: colon"']
    assert lines['f'] == '/asagao/flower' and lines['g'] == value['g']
    assert lines['h'] == 'é' and lines['i'] == 'x' * 300     # unescaped, never folded
    assert yaml.safe_load(text) == value


def test_empty_and_bare_values():
    assert recording._dump_yaml([]) == '[]'
    assert recording._dump_yaml('jazzy') == 'jazzy'
    assert recording._dump_yaml(7) == '7'
    assert recording.offered_qos_profiles_yaml(None) == '[]'
