"""Pictures of the fade: PNG frames and a side-by-side montage from the flower's Markers.

    python -m asagao_ros.frames --input FILE.mcap --output-dir DIR [--hours 0,2.5,5]
    python -m asagao_ros.frames [--params FILE] --output-dir DIR [--hours ...]   (a fresh run)

The meshes are the ``/asagao/flower`` TRIANGLE_LIST Markers of a recording (live or from
``asagao_render``), decoded with ``rclpy.serialization.deserialize_message``; without
``--input`` the fade is run here first (the renderer's frames, no file). Each selected frame
is drawn with matplotlib (Agg, no display) as a Poly3DCollection: one face per triangle, its
colour the mean of its three vertex colours, lit by a fixed directional light (two-sided
Lambert plus ambient), with the same camera and axis limits for every frame so that the
shrinking is visible. The title is the plant time.

Plant time of a Marker: the ``plant_time_h`` of the ``/diagnostics`` message stamped with
it or just after it (the node publishes the state right after the mesh); without
diagnostics, the Marker stamps are mapped back with ``plant_hours_per_second`` (from
``/parameter_events`` or the default) from the first Marker as plant time 0.

Writes ``asagao_<H>h.png`` per frame (e.g. ``asagao_02.50h.png``) and ``fade.png``, the
selected frames side by side (bloom / mid-fade / end by default).
"""
import argparse
import io
import math
import os
import sys
import time

import numpy as np

__all__ = ['MeshFrame', 'frames_from_recording', 'frames_from_run', 'select_frames',
           'draw_frame', 'write_frames', 'main']

PROG = 'asagao_frames'
FLOWER_TOPIC = '/asagao/flower'
DIAGNOSTICS_TOPIC = '/diagnostics'
PARAMETER_EVENTS_TOPIC = '/parameter_events'
TRIANGLE_LIST = 11

# Camera and light: the same for every frame (degrees; matplotlib's view_init convention).
CAMERA_ELEVATION_DEG = 28.0
CAMERA_AZIMUTH_DEG = -58.0
LIGHT_DIRECTION = np.array([-0.35, -0.55, 0.76])   # toward the light, in the flower frame
AMBIENT = 0.38
DIFFUSE = 0.62
BACKGROUND = '#f7f5f0'
# matplotlib's 3D axes leave room for tick labels we do not draw: fill more of the picture.
ZOOM = 1.25

# A diagnostics message counts as the Marker's when stamped within this after it [ns].
_MATCH_WINDOW_NS = 2_000_000_000


class MeshFrame:
    """One decoded Marker: triangles [T, 3, 3] (m, in the Marker's frame), RGBA [T, 3, 4]."""

    __slots__ = ('plant_time_h', 'stamp_ns', 'triangles', 'vertex_colors', 'frame_id')

    def __init__(self, plant_time_h, stamp_ns, triangles, vertex_colors, frame_id):
        self.plant_time_h = plant_time_h
        self.stamp_ns = stamp_ns
        self.triangles = triangles
        self.vertex_colors = vertex_colors
        self.frame_id = frame_id


def _quaternion_matrix(x, y, z, w):
    n = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def decode_marker(data, *, plant_time_h=None):
    """A :class:`MeshFrame` from the CDR bytes of a TRIANGLE_LIST Marker.

    The marker pose is applied (vertices in header.frame_id); per-vertex colours are used,
    the marker colour when there are none. Raises ValueError for another marker type.
    """
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import Marker
    msg = deserialize_message(bytes(data), Marker)
    if msg.type != TRIANGLE_LIST:
        raise ValueError(f'marker type {msg.type} is not a TRIANGLE_LIST ({TRIANGLE_LIST})')
    count = len(msg.points) - len(msg.points) % 3
    pts = np.array([(p.x, p.y, p.z) for p in msg.points[:count]], dtype=float).reshape(-1, 3)
    q = msg.pose.orientation
    rot = _quaternion_matrix(q.x, q.y, q.z, q.w)
    pos = np.array([msg.pose.position.x, msg.pose.position.y, msg.pose.position.z])
    pts = pts @ rot.T + pos
    if len(msg.colors) >= count and count:
        rgba = np.array([(c.r, c.g, c.b, c.a) for c in msg.colors[:count]], dtype=float)
    else:
        c = msg.color
        rgba = np.tile([c.r, c.g, c.b, c.a], (count, 1)).astype(float)
    stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    return MeshFrame(plant_time_h, stamp, pts.reshape(-1, 3, 3), rgba.reshape(-1, 3, 4),
                     msg.header.frame_id)


# ----------------------------------------------------------------------------------------
# Where the frames come from
# ----------------------------------------------------------------------------------------

def _diagnostic_plant_times(path):
    """[(stamp_ns, plant_time_h)] of the recording's /diagnostics, in stamp order."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message
    from asagao_ros.recording import read_messages
    out = []
    for topic, _schema, log_time, _pub, data in read_messages(path):
        if topic != DIAGNOSTICS_TOPIC:
            continue
        msg = deserialize_message(data, DiagnosticArray)
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec or log_time
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if 'plant_time_h' in values:
                try:
                    out.append((stamp, float(values['plant_time_h'])))
                except ValueError:
                    pass
                break
    out.sort()
    return out


def _plant_hours_per_second(path):
    from rcl_interfaces.msg import ParameterEvent
    from rclpy.serialization import deserialize_message
    from asagao_ros.core.clock import DEFAULT_PLANT_HOURS_PER_SECOND
    from asagao_ros.recording import read_messages
    rate = DEFAULT_PLANT_HOURS_PER_SECOND
    for topic, _schema, _log, _pub, data in read_messages(path):
        if topic != PARAMETER_EVENTS_TOPIC:
            continue
        event = deserialize_message(data, ParameterEvent)
        for param in list(event.new_parameters) + list(event.changed_parameters):
            if param.name == 'plant_hours_per_second' and param.value.double_value > 0:
                rate = param.value.double_value
    return rate


def _marker_plant_time(stamp, diag):
    """Plant time of the Marker stamped ``stamp`` from [(stamp, plant_h)], or None."""
    if not diag:
        return None
    stamps = [s for s, _ in diag]
    i = int(np.searchsorted(stamps, stamp, side='left'))
    if i < len(diag) and diag[i][0] - stamp <= _MATCH_WINDOW_NS:
        return diag[i][1]
    # None at or just after: the nearest one before.
    return diag[i - 1][1] if i > 0 else diag[0][1]


def frames_from_recording(path, *, hours=None, topic=FLOWER_TOPIC):
    """Decode the Markers of ``topic`` in the MCAP ``path`` closest to each of ``hours``.

    ``hours`` [h]: plant times wanted (default: first, middle and last plant time found).
    Only the chosen Markers are decoded (a live recording holds hundreds). Returns
    :class:`MeshFrame` s in the order of ``hours``. Raises LookupError without Markers.
    """
    from asagao_ros.recording import read_messages
    diag = _diagnostic_plant_times(path)
    stamps = []
    for index, (name, _schema, log_time, _pub, data) in enumerate(read_messages(path)):
        if name == topic:
            stamp = int.from_bytes(data[4:8], 'little') * 1_000_000_000 \
                + int.from_bytes(data[8:12], 'little')
            stamps.append((stamp or log_time, index))
    if not stamps:
        raise LookupError(f"no messages on {topic} in '{os.fspath(path)}'")
    stamps.sort()
    if diag:
        plant = [_marker_plant_time(s, diag) for s, _ in stamps]
    else:
        rate = _plant_hours_per_second(path)
        plant = [(s - stamps[0][0]) * 1e-9 * rate for s, _ in stamps]
    chosen = select_frames(plant, hours)
    wanted = {stamps[i][1]: i for i in set(chosen)}
    decoded = {}
    for index, (name, _schema, _log, _pub, data) in enumerate(read_messages(path)):
        if index in wanted:
            k = wanted[index]
            decoded[k] = decode_marker(data, plant_time_h=plant[k])
    return [decoded[i] for i in chosen]


def frames_from_run(*, overrides=None, hours=None, end_hours=None, max_short_steps=None,
                    progress_stream=None):
    """Run the fade here (as ``asagao_render`` does, no file) and decode the frames wanted."""
    from asagao_ros import render
    from asagao_ros.core import Simulation
    from asagao_ros.core import parameters as table
    values = render.parameter_values(overrides)
    cfg = table.config_from_values(values)
    if end_hours is None:
        end_hours = float(overrides['end_time_h']) if overrides and 'end_time_h' in overrides \
            else float(cfg.fade_duration_h)
    sim = Simulation(cfg)
    markers, plant = [], []
    for frame in render.fade_frames(sim, end_hours=end_hours, start_ns=time.time_ns(),
                                    values=values, max_short_steps=max_short_steps,
                                    penetrations=False):
        markers.append(frame.marker)
        plant.append(frame.plant_time_h)
        if progress_stream is not None:
            progress_stream.write(f'\r{PROG}: plant time {frame.plant_time_h:.2f}/'
                                  f'{end_hours:g} h')
            progress_stream.flush()
    if progress_stream is not None:
        progress_stream.write('\n')
    chosen = select_frames(plant, hours)
    return [decode_marker(markers[i], plant_time_h=plant[i]) for i in chosen]


def select_frames(plant_times, hours=None):
    """Indices into ``plant_times`` [h] nearest each of ``hours`` (default first/mid/last)."""
    if not plant_times:
        raise LookupError('no frames to choose from')
    times = np.asarray(plant_times, dtype=float)
    if hours is None:
        first, last = float(times.min()), float(times.max())
        hours = [first, 0.5 * (first + last), last]
    return [int(np.argmin(np.abs(times - float(h)))) for h in hours]


# ----------------------------------------------------------------------------------------
# Drawing
# ----------------------------------------------------------------------------------------

def _shaded_face_colors(frame):
    tri = frame.triangles
    rgb = frame.vertex_colors[:, :, :3].mean(axis=1)
    alpha = frame.vertex_colors[:, :, 3].mean(axis=1)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1)
    normal = normal / np.where(length > 0, length, 1.0)[:, None]
    light = LIGHT_DIRECTION / np.linalg.norm(LIGHT_DIRECTION)
    # Two-sided: a petal is lit on whichever side faces the light.
    lambert = np.abs(normal @ light)
    shade = AMBIENT + DIFFUSE * lambert
    out = np.empty((tri.shape[0], 4))
    out[:, :3] = np.clip(rgb * shade[:, None], 0.0, 1.0)
    out[:, 3] = np.clip(alpha, 0.0, 1.0)
    return out


def view_box(frames, margin=0.04):
    """(center [3], half extents [3]) of a box holding every frame: the shared camera.

    One scale on all three axes (metres look the same in x, y and z); each axis only as
    long as the flower is, so a flat flower does not float in empty space.
    """
    pts = np.concatenate([f.triangles.reshape(-1, 3) for f in frames if f.triangles.size])
    low, high = pts.min(axis=0), pts.max(axis=0)
    center = 0.5 * (low + high)
    half = 0.5 * (high - low) * (1.0 + margin)
    return center, np.maximum(half, 0.05 * max(float(half.max()), 1e-6))


def draw_frame(ax, frame, box, *, title=None):
    """Draw ``frame`` on the 3D axes ``ax`` with the shared ``box`` = (center, half)."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    colors = _shaded_face_colors(frame)
    # Edges in the face colour hide the hairline seams antialiasing leaves between faces.
    coll = Poly3DCollection(frame.triangles, facecolors=colors, edgecolors=colors,
                            linewidths=0.25)
    ax.add_collection3d(coll)
    center, half = box
    ax.set_xlim(center[0] - half[0], center[0] + half[0])
    ax.set_ylim(center[1] - half[1], center[1] + half[1])
    ax.set_zlim(center[2] - half[2], center[2] + half[2])
    ax.set_box_aspect(tuple(half / half.max()), zoom=ZOOM)
    ax.view_init(elev=CAMERA_ELEVATION_DEG, azim=CAMERA_AZIMUTH_DEG)
    ax.set_axis_off()
    ax.set_facecolor(BACKGROUND)
    if title is None:
        title = f'plant time {frame.plant_time_h:.1f} h' if frame.plant_time_h is not None \
            else 'asagao'
    ax.set_title(title, fontsize=11, pad=0)


def _figure(width_px, height_px, dpi):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width_px / dpi, height_px / dpi), dpi=dpi, facecolor=BACKGROUND)
    FigureCanvasAgg(fig)
    return fig


def _save_png(fig, path, *, palette):
    """Save ``fig`` as PNG; with ``palette`` as an optimised 8-bit palette image (small)."""
    from PIL import Image
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    image = Image.fromarray(rgba[:, :, :3].copy())
    if palette:
        image = image.quantize(colors=255, method=Image.Quantize.MEDIANCUT,
                               dither=Image.Dither.NONE)
    buffer = io.BytesIO()
    image.save(buffer, format='PNG', optimize=True)
    with open(path, 'wb') as f:
        f.write(buffer.getvalue())
    return image.size


def _label(frame):
    """'bloom, plant time 0 h' for the bloom, 'opening, plant time -1 h' before it (a day
    from the bud), else 'plant time H h'."""
    h = frame.plant_time_h
    if h is None:
        return None
    if h < -1e-9:
        return f'opening, plant time {h:.1f} h'
    return f'bloom, plant time {h:.1f} h' if h < 1e-9 else f'plant time {h:.1f} h'


def write_frames(frames, output_dir, *, size_px=640, montage_height_px=420, dpi=100,
                 montage_name='fade.png', palette=True):
    """Write one PNG per frame and the montage into ``output_dir``; return the paths.

    Every frame is ``size_px`` square; the montage puts them side by side, each
    ``montage_height_px`` square under its title. The camera box is shared by all.
    """
    os.makedirs(output_dir, exist_ok=True)
    box = view_box(frames)
    paths = []
    for frame in frames:
        fig = _figure(size_px, size_px, dpi)
        ax = fig.add_axes((0.0, 0.0, 1.0, 0.94), projection='3d')
        draw_frame(ax, frame, box, title=_label(frame))
        h = frame.plant_time_h if frame.plant_time_h is not None else 0.0
        path = os.path.join(output_dir, f'asagao_{h:05.2f}h.png')
        _save_png(fig, path, palette=palette)
        paths.append(path)
    if montage_name and frames:
        count = len(frames)
        fig = _figure(montage_height_px * count, montage_height_px, dpi)
        for i, frame in enumerate(frames):
            ax = fig.add_axes((i / count, 0.0, 1.0 / count, 0.93), projection='3d')
            draw_frame(ax, frame, box, title=_label(frame))
        path = os.path.join(output_dir, montage_name)
        _save_png(fig, path, palette=palette)
        paths.append(path)
    return paths


# ----------------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------------

def _hours(text):
    try:
        hours = [float(part) for part in text.split(',') if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected comma-separated hours, got {text!r}') from None
    # Negative plant times are before full bloom (a day from the bud, start: bud).
    if not hours or not all(math.isfinite(h) for h in hours):
        raise argparse.ArgumentTypeError(f'expected finite hours, got {text!r}')
    return hours


def build_parser():
    parser = argparse.ArgumentParser(
        prog='python -m asagao_ros.frames',
        description='Render frames of the fade to PNG from a recording (or a fresh run) and '
        'a side-by-side montage.')
    source = parser.add_mutually_exclusive_group()
    source.add_argument('--input', '-i', metavar='FILE.mcap',
                        help='recording with /asagao/flower Markers (live or asagao_render)')
    source.add_argument('--params', metavar='FILE',
                        help='run the fade of this params file here instead of reading one')
    parser.add_argument('--output-dir', '-o', required=True, metavar='DIR')
    parser.add_argument('--hours', type=_hours, metavar='H,H,...',
                        help='plant times to draw [h] (default: first, middle, last; '
                        'before full bloom negative, written --hours=-2,0,5)')
    parser.add_argument('--topic', default=FLOWER_TOPIC, help='Marker topic (default %(default)s)')
    parser.add_argument('--size', type=int, default=640, metavar='PX',
                        help='side of each frame PNG (default %(default)s)')
    parser.add_argument('--montage-height', type=int, default=420, metavar='PX',
                        help='height of the montage (default %(default)s)')
    parser.add_argument('--montage', default='fade.png', metavar='NAME',
                        help="montage file name in DIR ('' = none; default %(default)s)")
    parser.add_argument('--truecolor', action='store_true',
                        help='24-bit PNGs (default: 8-bit palette PNGs, a fraction of the size)')
    parser.add_argument('--end-hours', type=float, metavar='H',
                        help='fresh run only: plant time where the fade ends [h]')
    parser.add_argument('--max-short-steps', type=int, metavar='N',
                        help='fresh run only: cap on the short steps of each long step')
    return parser


def main(argv=None):
    """Entry point; returns the exit code (0, 1 on a bad input, 2 on bad arguments)."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    import matplotlib
    matplotlib.use('Agg')
    args = build_parser().parse_args(argv)
    if args.size < 16 or args.montage_height < 16:
        print(f'{PROG}: error: image sizes must be at least 16 px', file=sys.stderr)
        return 2
    try:
        if args.input:
            frames = frames_from_recording(args.input, hours=args.hours, topic=args.topic)
        else:
            from asagao_ros import render
            overrides = render.load_params(args.params) if args.params else None
            frames = frames_from_run(overrides=overrides, hours=args.hours,
                                     end_hours=args.end_hours,
                                     max_short_steps=args.max_short_steps,
                                     progress_stream=sys.stderr)
        paths = write_frames(frames, args.output_dir, size_px=args.size,
                             montage_height_px=args.montage_height,
                             montage_name=args.montage, palette=not args.truecolor)
    except (LookupError, ValueError, OSError) as err:
        code = 2 if err.__class__.__name__ == 'ParamsError' else 1
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return code
    except Exception as err:   # a file the mcap reader cannot parse
        if err.__class__.__module__.startswith('mcap'):
            print(f'{PROG}: error: cannot read {args.input!r}: {err}', file=sys.stderr)
            return 1
        raise
    for frame, path in zip(frames, paths):
        print(f'{path}  (plant time {frame.plant_time_h:.6g} h)')
    if len(paths) > len(frames):
        print(paths[-1])
    return 0


if __name__ == '__main__':
    sys.exit(main())
