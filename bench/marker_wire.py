"""Marker serialisation cost: message objects + serialize_message vs numpy wire encoding.

Both paths start from the same arrays (a flower-sized mesh: 1050 nodes, 2500 random
triangles, a wilt level per node) and end with the bytes a publisher sends:

* slow: triangle_list_points + fade_colors, then a Marker with 7,500 Point and 7,500
  ColorRGBA objects (build_marker_message) and rclpy.serialization.serialize_message;
* fast: triangle_list_points + fade_colors, then encode_marker.

Rounds alternate slow/fast so drift (CPU clock, caches) hits both alike; the medians and
their ratio are reported. ``--json`` prints only
``{"slow_ms_median", "fast_ms_median", "speedup", "repeats"}``.
"""
import argparse
import json
import statistics
import sys
import time

# Before rclpy is imported: loopback-only DDS, a project domain unless one was chosen.
import _common  # noqa: E402  (the repository on sys.path)

_common.localhost_ros(57)


import numpy as np  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from asagao_ros.marker_encoding import (  # noqa: E402
    build_marker_message, encode_marker, fade_colors, triangle_list_points)

NODE_COUNT = 1050
TRIANGLE_COUNT = 2500


def _mesh(seed):
    rng = np.random.default_rng(seed)
    positions = rng.normal(scale=0.03, size=(NODE_COUNT, 3))   # m, about a flower
    triangles = rng.integers(0, NODE_COUNT, size=(TRIANGLE_COUNT, 3))
    wilt = rng.random(NODE_COUNT)
    return positions, triangles, wilt


def _header(frame):
    return dict(stamp_sec=1_700_000_000 + frame, stamp_nanosec=250_000_000,
                frame_id='flower_base', ns='asagao', marker_id=0)


def slow_path(positions, triangles, wilt, frame):
    """Bytes via message objects and rclpy's serialiser."""
    msg = build_marker_message(points=triangle_list_points(positions, triangles),
                               colors=fade_colors(wilt, triangles), **_header(frame))
    return serialize_message(msg)


def fast_path(positions, triangles, wilt, frame):
    """Bytes via numpy and encode_marker."""
    return encode_marker(points=triangle_list_points(positions, triangles),
                         colors=fade_colors(wilt, triangles), **_header(frame))


def _time_ms(fn, *args):
    start = time.perf_counter()
    result = fn(*args)
    return (time.perf_counter() - start) * 1e3, result


def run(repeats, seed=0):
    positions, triangles, wilt = _mesh(seed)
    # Warm-up: imports, type support, allocator; and a check both give the same length.
    slow_bytes = slow_path(positions, triangles, wilt, 0)
    fast_bytes = fast_path(positions, triangles, wilt, 0)
    if len(slow_bytes) != len(fast_bytes):
        raise RuntimeError(f'paths disagree: {len(slow_bytes)} vs {len(fast_bytes)} bytes')
    slow_ms, fast_ms = [], []
    for frame in range(1, repeats + 1):
        # Wilt changes every frame, as in the simulation.
        wilt = np.clip(wilt + 0.001, 0.0, 1.0)
        t, _ = _time_ms(slow_path, positions, triangles, wilt, frame)
        slow_ms.append(t)
        t, _ = _time_ms(fast_path, positions, triangles, wilt, frame)
        fast_ms.append(t)
    slow, fast = statistics.median(slow_ms), statistics.median(fast_ms)
    return {'slow_ms_median': slow, 'fast_ms_median': fast, 'speedup': slow / fast,
            'repeats': repeats, 'bytes': len(fast_bytes)}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=15, help='interleaved rounds')
    parser.add_argument('--json', action='store_true', help='print only JSON')
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error('--repeats must be at least 1')
    result = run(args.repeats)
    if args.json:
        print(json.dumps({key: result[key] for key in
                          ('slow_ms_median', 'fast_ms_median', 'speedup', 'repeats')}))
        return 0
    print(f'Marker TRIANGLE_LIST, {3 * TRIANGLE_COUNT} points + colours, '
          f'{result["bytes"]} bytes, {result["repeats"]} interleaved rounds')
    print(f'  slow (Point/ColorRGBA objects + serialize_message): '
          f'{result["slow_ms_median"]:8.3f} ms median')
    print(f'  fast (numpy + encode_marker):                       '
          f'{result["fast_ms_median"]:8.3f} ms median')
    print(f'  speedup: {result["speedup"]:.1f}x')
    return 0


if __name__ == '__main__':
    sys.exit(main())
