"""asagao_render: the whole fade, offline, straight into an MCAP recording.

Runs a scene without any ROS middleware (no ``rclpy.init``, no DDS), as fast as the core
allows, one long step (``long_step_h``) after another until the end of the fade, and writes
the file a live ``asagao_sim`` + ``asagao_recorder`` pair would have produced:

* ``/asagao/flower`` (visualization_msgs/msg/Marker, TRIANGLE_LIST, the bytes of
  :func:`asagao_ros.marker_encoding.encode_marker`, offered QoS reliable / transient_local /
  depth 1): the bloom (plant time 0) first, then one frame per long step;
* ``/diagnostics`` (diagnostic_msgs/msg/DiagnosticArray from :mod:`asagao_ros.diagnostics`):
  one per frame with the same stamp, state ``running``, the last one ``finished``;
* ``/parameter_events`` (rcl_interfaces/msg/ParameterEvent): one event at the start, node
  ``/asagao``, every parameter of the node as ``new_parameters``.

Stamps follow :func:`asagao_ros.core.clock.stamp_ns` of plant time since the first frame,
the node's rule, with ``start_ns`` the wall clock when the first frame (the bloom, or the
bud) is written; log_time = publish_time = stamp,
so the file plays back at the pace of a live run (``plant_hours_per_second``).

    asagao_render [--params FILE] --output FILE.mcap [--end-hours H] [--max-short-steps N]

Exit codes: 0 done, 2 bad arguments / parameters / unwritable output (one line, no
traceback), 1 a write error (e.g. a full disk) or a diverged model, 130 interrupted by
SIGINT/SIGTERM (the file is closed with its summary and holds every frame made so far).
"""
import argparse
import dataclasses
import json
import math
import os
import signal
import sys
import threading
import time

from asagao_ros import diagnostics, recording, topics
from asagao_ros.core import Simulation
from asagao_ros.core import clock
from asagao_ros.core.player import Player
from asagao_ros.core import parameters as table
from asagao_ros.marker_encoding import encode_marker, fade_colors, triangle_list_points

__all__ = [
    'NODE_NAME', 'FLOWER_TOPIC', 'DIAGNOSTICS_TOPIC', 'PARAMETER_EVENTS_TOPIC', 'TOPICS',
    'ParamsError', 'Frame', 'RenderSummary',
    'load_params', 'parameter_values', 'fade_frames', 'render', 'main',
]

PROG = 'asagao_render'

# The live node's fully qualified name and topics (asagao_sim: ~/flower, /diagnostics).
NODE_NAME = topics.NODE_NAME
FLOWER_TOPIC = topics.resolve(topics.FLOWER, NODE_NAME)
DIAGNOSTICS_TOPIC = topics.DIAGNOSTICS
PARAMETER_EVENTS_TOPIC = topics.PARAMETER_EVENTS

# Offered QoS per topic, as the live publishers offer it and rosbag2 stores it.
FLOWER_QOS = topics.qos_dict(topics.FLOWER_QOS)
DIAGNOSTICS_QOS = topics.qos_dict(topics.DIAGNOSTICS_QOS)
PARAMETER_EVENTS_QOS = topics.qos_dict(topics.PARAMETER_EVENTS_QOS)

#: (topic, ROS type, offered QoS) of everything a render writes, in channel order.
TOPICS = (
    (FLOWER_TOPIC, topics.TOPIC_TYPES[topics.FLOWER], FLOWER_QOS),
    (DIAGNOSTICS_TOPIC, topics.TOPIC_TYPES[topics.DIAGNOSTICS], DIAGNOSTICS_QOS),
    (PARAMETER_EVENTS_TOPIC, topics.TOPIC_TYPES[topics.PARAMETER_EVENTS], PARAMETER_EVENTS_QOS),
)

# A long step runs in slices of short steps (a Player's frames), so that a SIGINT is noticed
# and the progress bar moves while the core grinds through a long step. The slice is a fixed
# number of short steps, never a wall-time aim: each entry into the core rebuilds the
# collision candidate lists, so slices sized by wall time would make two renders differ.
# 500 flower short steps are about 0.6 s here (1.2 ms each), the longest wait for a SIGINT.
SLICE_SHORT_STEPS = 500

# Node names a params file may use for the simulator (``ros2 run ... --params-file``).
_NODE_KEYS = ('/**', 'asagao', '/asagao')

_EXIT_OK, _EXIT_FAILED, _EXIT_USAGE, _EXIT_INTERRUPTED = 0, 1, 2, 130


class ParamsError(ValueError):
    """A parameters file that cannot be used; ``str()`` is one line naming file and key."""


# ----------------------------------------------------------------------------------------
# Parameters
# ----------------------------------------------------------------------------------------

def _flatten(prefix, mapping, out):
    # ROS 2 params files may nest namespaces: {a: {b: 1}} is the parameter 'a.b'.
    for key, value in mapping.items():
        name = f'{prefix}.{key}' if prefix else str(key)
        if isinstance(value, dict):
            _flatten(name, value, out)
        else:
            out[name] = value


def load_params(path):
    """The simulator's parameter overrides in a ROS 2 params file, as ``{name: value}``.

    Reads the ``ros__parameters`` of the ``/**`` key and of the node's own key (``asagao``,
    ``/asagao`` or a namespaced ``.../asagao``); sections of other nodes are ignored. Values
    are checked against :mod:`asagao_ros.core.parameters` (integers given for doubles become
    doubles, as the node's pre-set callback does). Raises :class:`ParamsError` naming the
    file and the offending key for an unknown parameter or a bad value.
    """
    import yaml
    shown = os.fspath(path)
    try:
        with open(shown, encoding='utf-8') as f:
            doc = yaml.safe_load(f)
    except OSError as err:
        raise ParamsError(f"cannot read params file '{shown}': {err.strerror or err}") from None
    except yaml.YAMLError as err:
        where = getattr(err, 'problem_mark', None)
        at = f' (line {where.line + 1})' if where is not None else ''
        raise ParamsError(f"params file '{shown}' is not valid YAML{at}") from None
    if not isinstance(doc, dict):
        raise ParamsError(f"params file '{shown}' must map node names to 'ros__parameters'")
    found = {}
    sections = 0
    for node, body in doc.items():
        node = str(node)
        if not (node in _NODE_KEYS or node.endswith('/asagao')):
            continue
        if not isinstance(body, dict) or not isinstance(body.get('ros__parameters'), dict):
            raise ParamsError(f"params file '{shown}': '{node}' has no 'ros__parameters' mapping")
        sections += 1
        _flatten('', body['ros__parameters'], found)
    if not sections:
        raise ParamsError(f"params file '{shown}' has no parameters for {NODE_NAME} "
                          "(expected a '/**:' or 'asagao:' key holding 'ros__parameters')")
    values = {}
    for name, value in found.items():
        values[name] = _checked(shown, name, value)
    return values


def _checked(shown, name, value):
    spec = table.PARAMETERS_BY_NAME.get(name)
    if spec is None:
        if name in table.ROS_BUILTIN_PARAMETERS or name.startswith('qos_overrides.'):
            return value          # accepted by every node; nothing to do offline
        if name in table.CONFIG_FIELDS:
            return value          # a core field the table does not list yet; the core checks it
        raise ParamsError(
            f"params file '{shown}': unknown parameter '{name}' (neither a SimConfig field "
            "nor an asagao_sim parameter; see msg_docs/asagao_sim.md)")
    if spec.type == table.DOUBLE and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    elif spec.type == table.DOUBLE_ARRAY and isinstance(value, list):
        value = [float(v) if isinstance(v, int) and not isinstance(v, bool) else v
                 for v in value]
    reason = table.check_value(spec, value)
    if reason:
        raise ParamsError(f"params file '{shown}': {reason}")
    return value


def parameter_values(overrides=None):
    """Every parameter of the node: the table's defaults with ``overrides`` applied."""
    values = table.defaults()
    values.update(overrides or {})
    return values


def _parameter_event(values, stamp):
    """The ParameterEvent a starting node publishes: all its parameters as new ones."""
    from rcl_interfaces.msg import ParameterEvent
    from rclpy.parameter import Parameter
    kinds = {table.DOUBLE: Parameter.Type.DOUBLE, table.INTEGER: Parameter.Type.INTEGER,
             table.BOOL: Parameter.Type.BOOL, table.STRING: Parameter.Type.STRING,
             table.DOUBLE_ARRAY: Parameter.Type.DOUBLE_ARRAY}
    event = ParameterEvent()
    event.stamp.sec, event.stamp.nanosec = stamp
    event.node = NODE_NAME
    # Declared by rclpy itself in every node (Jazzy), before the node's own table.
    params = [Parameter('use_sim_time', Parameter.Type.BOOL, False),
              Parameter('start_type_description_service', Parameter.Type.BOOL, True)]
    for spec in table.PARAMETERS:
        value = values[spec.name]
        if spec.type == table.DOUBLE_ARRAY:
            value = [float(v) for v in value]
        params.append(Parameter(spec.name, kinds[spec.type], value))
    event.new_parameters = [p.to_parameter_msg() for p in params]
    return event


# ----------------------------------------------------------------------------------------
# The fade, frame by frame
# ----------------------------------------------------------------------------------------

@dataclasses.dataclass
class Frame:
    """One published frame: the mesh and the state at one plant time."""

    index: int                 # 0 = the start (the bloom, or the bud)
    plant_time_h: float        # [h]
    stamp_ns: int              # ROS time of the frame [ns] (clock.stamp_ns)
    marker: bytes              # CDR of the visualization_msgs/Marker
    diagnostics: object        # diagnostic_msgs/DiagnosticArray message
    report: object             # LongStepReport of the long step, None for the bloom
    state: str                 # 'running' or 'finished'
    wall_s: float              # wall time spent making this frame [s]


def _split(stamp):
    return stamp // 1_000_000_000, stamp % 1_000_000_000


def fade_frames(sim, *, end_hours, start_ns, values, max_short_steps=None, stop=None,
                on_progress=None, penetrations=True):
    """Yield the :class:`Frame` s of the fade of ``sim`` from its bloom to ``end_hours`` [h].

    The bloom (the current state, normally plant time 0) first, then one frame per long step
    of ``sim.config.long_step_h`` (the last one shorter if ``end_hours`` is not a multiple;
    from a bud, ``opening_long_step_h`` until full bloom).
    ``values`` are the node's parameters (frame_id, marker_ns, marker_id, position_m,
    plant_hours_per_second are used). ``max_short_steps`` caps each long step (default the
    core's ``max_short_steps``). ``stop()`` returning True ends the fade early (after the
    current slice of short steps, without a frame for the unfinished long step).
    ``on_progress(frame_index, short_steps_so_far)`` is called while a long step runs.
    ``penetrations`` adds the core's independent penetration count to each diagnostics.
    """
    stop = stop or (lambda: False)
    on_progress = on_progress or (lambda index, steps: None)
    cfg = sim.config
    rate = float(values['plant_hours_per_second'])
    cap = int(cfg.max_short_steps if max_short_steps is None else max_short_steps)
    triangles = sim.topology.triangles
    origin_h = sim.plant_time_h
    extra_common = [('end_time_h', f'{end_hours:.6g}'),
                    ('plant_hours_per_second', f'{rate:.6g}')]
    index = 0
    report = None
    # The target is the end of the fade: the player never waits, it only works.
    player = Player(sim, steps_per_frame=SLICE_SHORT_STEPS, max_short_steps=cap,
                    end_time_h=end_hours)
    player.set_target(end_hours)
    while True:
        begin = time.perf_counter()
        if index > 0:
            player.frame()
            while not player.settled and not stop():
                on_progress(index, player.report.short_steps)
                player.frame()
            report = player.report
            if not player.settled:
                return      # interrupted inside this long step: no half-relaxed frame
        finished = player.at_end
        # start_ns is the first frame's (the bloom's, or a bud's before it).
        stamp = clock.stamp_ns(sim.plant_time_h - origin_h, start_ns=start_ns,
                               plant_hours_per_second=rate)
        sec, nanosec = _split(stamp)
        marker = encode_marker(
            stamp_sec=sec, stamp_nanosec=nanosec, frame_id=values['frame_id'],
            ns=values['marker_ns'], marker_id=values['marker_id'],
            points=triangle_list_points(sim.positions, triangles),
            colors=fade_colors(sim.node_wilt(), triangles),
            position=values['position_m'], orientation=(0.0, 0.0, 0.0, 1.0),
            scale=(1.0, 1.0, 1.0), color=(1.0, 1.0, 1.0, 1.0))
        state = diagnostics.FINISHED if finished else diagnostics.RUNNING
        wall = time.perf_counter() - begin
        # The node's realtime factor is plant time over ROS time; on this file's timeline
        # that is the mapping itself (0 for the bloom, where no plant time passed).
        realtime = rate * 3600.0 if index > 0 else 0.0
        status = diagnostics.status_values(
            sim, report, state=state, wall_per_frame_s=wall, realtime_factor=realtime,
            penetrations=sim.penetrations() if penetrations else None,
            extra=extra_common + [
                ('short_steps_last_frame', report.short_steps if report else 0),
                ('scene', cfg.scene), ('pending_on_reset', '')])
        array = diagnostics.build_diagnostic_array(
            node_name=NODE_NAME, values=status, stamp_sec=sec, stamp_nanosec=nanosec)
        yield Frame(index=index, plant_time_h=sim.plant_time_h, stamp_ns=stamp, marker=marker,
                    diagnostics=array, report=report, state=state,
                    wall_s=time.perf_counter() - begin)
        if finished or stop():
            return
        index += 1


def _long_step_count(now_h, end_h, step_h, opening_step_h=None):
    """Long steps from ``now_h`` to ``end_h`` [h] as the player takes them: of ``step_h``,
    and before full bloom (plant time 0, where the opening's last one ends) of
    ``opening_step_h`` [h]."""
    def count(span_h, each_h):
        return int(math.ceil(span_h / each_h - 1e-9)) if span_h > 1e-9 else 0

    if now_h < -1e-9:
        return (count(min(end_h, 0.0) - now_h, opening_step_h or step_h)
                + count(end_h, step_h))
    return count(end_h - now_h, step_h)


# ----------------------------------------------------------------------------------------
# Writing the file
# ----------------------------------------------------------------------------------------

@dataclasses.dataclass
class RenderSummary:
    """What a render did. Times in seconds [s] of wall clock, plant time in hours [h]."""

    output: str
    frames: int
    long_steps: int
    start_time_h: float        # [h] plant time of the first frame (0 = full bloom)
    plant_time_h: float
    end_hours: float
    bytes: int
    wall_s: float              # the whole render: scene build, fade, file
    build_s: float             # building the scene (bloom relaxation, kernel loading)
    fade_s: float              # the long steps and the file
    short_steps: int
    hit_cap_frames: int
    interrupted: bool
    scene: str

    @property
    def frames_per_s(self):
        """Frames written per second of the whole render."""
        return self.frames / self.wall_s if self.wall_s > 0 else 0.0

    def as_dict(self):
        out = dataclasses.asdict(self)
        out['frames_per_s'] = self.frames_per_s
        return out

    def text(self):
        size = _human_bytes(self.bytes)
        head = 'interrupted: ' if self.interrupted else ''
        capped = f', {self.hit_cap_frames} long steps hit the short-step cap' \
            if self.hit_cap_frames else ''
        return (f'{head}wrote {self.output}: {self.frames} frames of the {self.scene} '
                f'(plant time {self.start_time_h:.6g} to {self.plant_time_h:.6g} h), {size}, '
                f'{self.wall_s:.2f} s wall ({self.build_s:.2f} s scene build), '
                f'{self.frames_per_s:.2f} frames/s{capped}')


def _human_bytes(count):
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if count < 1024 or unit == 'GiB':
            return f'{count:.0f} {unit}' if unit == 'B' else f'{count:.1f} {unit}'
        count /= 1024.0
    return f'{count} B'


class _Progress:
    """A one-line text progress bar on a stream (``\\r``, no dependency)."""

    WIDTH = 24

    def __init__(self, stream, total_steps, end_hours, enabled):
        self.stream = stream
        self.total = max(1, total_steps)
        self.end_hours = end_hours
        self.enabled = enabled
        self.begin = time.perf_counter()
        self._shown = False

    def show(self, done_steps, plant_h, note=''):
        if not self.enabled:
            return
        fraction = min(1.0, done_steps / self.total)
        filled = int(round(fraction * self.WIDTH))
        bar = '#' * filled + '-' * (self.WIDTH - filled)
        line = (f'\r{PROG} [{bar}] {fraction * 100:3.0f}%  long step {done_steps}/{self.total}'
                f'  plant {plant_h:.2f}/{self.end_hours:g} h'
                f'  {time.perf_counter() - self.begin:6.1f} s')
        if note:
            line += f'  {note}'
        self.stream.write(line.ljust(100)[:140])
        self.stream.flush()
        self._shown = True

    def done(self):
        if self.enabled and self._shown:
            self.stream.write('\n')
            self.stream.flush()


def render(output, *, overrides=None, end_hours=None, max_short_steps=None,
           chunk_size=recording.DEFAULT_CHUNK_SIZE, start_ns=None, stop=None,
           progress_stream=None, penetrations=True):
    """Render the fade of the scene given by ``overrides`` (params) into ``output`` (MCAP).

    ``overrides``: {parameter: value} (see :func:`load_params`; None = the default scene).
    ``end_hours`` [h]: where the fade ends (default ``end_time_h`` if overridden, else the
    scene's ``fade_duration_h``). ``start_ns``: ROS time of the first frame, the bloom or the
    bud (default: the wall
    clock then). ``stop()`` True interrupts (the file is still closed properly).
    ``progress_stream``: where the progress bar goes (None = no bar).

    Returns a :class:`RenderSummary`. Raises :class:`recording.UnwritablePathError` before
    any work if ``output`` cannot be written, ValueError for a scene the core refuses,
    OSError for a failed write (the file is closed as far as possible).
    """
    wall_begin = time.perf_counter()
    path = recording.check_writable(output)
    values = parameter_values(overrides)
    cfg = table.config_from_values(values)
    if end_hours is None:
        end_hours = float(overrides['end_time_h']) if overrides and 'end_time_h' in overrides \
            else float(cfg.fade_duration_h)
    if not (math.isfinite(end_hours) and end_hours >= 0):
        raise ValueError(f'end hours must be finite and >= 0, got {end_hours!r}')
    if max_short_steps is not None and int(max_short_steps) < 1:
        raise ValueError(f'max short steps must be >= 1, got {max_short_steps!r}')
    stop = stop or (lambda: False)
    # Spec CDR for the rclpy-built messages (rclpy's own bytes of a ParameterEvent are not;
    # see asagao_ros.recording.SpecCdr). The Marker bytes of encode_marker already are.
    cdr = {topic: recording.spec_cdr(type_name) for topic, type_name, _ in TOPICS
           if topic != FLOWER_TOPIC}

    sim = Simulation(cfg)
    build_s = time.perf_counter() - wall_begin
    start_h = sim.plant_time_h      # 0 at the bloom, -bloom_duration_h at a bud
    total_steps = _long_step_count(start_h, end_hours, cfg.long_step_h,
                                   cfg.opening_long_step_h)
    bar = _Progress(progress_stream, total_steps, end_hours, progress_stream is not None)
    frames = short_steps = capped = 0
    plant_h = start_h
    writer = recording.Ros2McapWriter(path, chunk_size=chunk_size)
    try:
        channels = {topic: writer.add_topic(topic, type_name, qos=qos)
                    for topic, type_name, qos in TOPICS}
        if start_ns is None:
            start_ns = time.time_ns()
        event = _parameter_event(values, _split(start_ns))
        writer.write(channels[PARAMETER_EVENTS_TOPIC],
                     cdr[PARAMETER_EVENTS_TOPIC].serialize(event),
                     log_time_ns=start_ns, publish_time_ns=start_ns)
        bar.show(0, start_h, cfg.start)

        def on_progress(index, steps):
            bar.show(index - 1, plant_h, f'{steps} short steps')

        for frame in fade_frames(sim, end_hours=end_hours, start_ns=start_ns, values=values,
                                 max_short_steps=max_short_steps, stop=stop,
                                 on_progress=on_progress, penetrations=penetrations):
            writer.write(channels[FLOWER_TOPIC], frame.marker,
                         log_time_ns=frame.stamp_ns, publish_time_ns=frame.stamp_ns)
            writer.write(channels[DIAGNOSTICS_TOPIC],
                         cdr[DIAGNOSTICS_TOPIC].serialize(frame.diagnostics),
                         log_time_ns=frame.stamp_ns, publish_time_ns=frame.stamp_ns)
            # Each frame is its own chunk on disk at once (a frame is ~0.3 MB, so zstd still
            # has plenty to work with): a render killed with SIGKILL loses no finished frame.
            writer.flush()
            frames += 1
            plant_h = frame.plant_time_h
            if frame.report is not None:
                short_steps += frame.report.short_steps
                capped += int(frame.report.hit_cap)
            bar.show(frame.index, plant_h, 'capped' if frame.report and frame.report.hit_cap
                     else '')
    finally:
        bar.done()
        writer.close()
    interrupted = bool(stop()) and frames < total_steps + 1
    size = os.path.getsize(path)
    wall = time.perf_counter() - wall_begin
    return RenderSummary(
        output=os.fspath(output), frames=frames, long_steps=max(0, frames - 1),
        start_time_h=start_h, plant_time_h=plant_h, end_hours=end_hours, bytes=size,
        wall_s=wall, build_s=build_s, fade_s=wall - build_s, short_steps=short_steps, hit_cap_frames=capped,
        interrupted=interrupted, scene=cfg.scene)


# ----------------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------------

def build_parser():
    parser = argparse.ArgumentParser(
        prog=PROG, description='Render the fade of a scene offline (no ROS middleware) into '
        'an MCAP recording with the topics and schemas of a live run.')
    parser.add_argument('--params', metavar='FILE',
                        help="ROS 2 params file ('/**: ros__parameters:' form, e.g. "
                        'params/pillar.yaml); default: the flower with SimConfig() defaults')
    parser.add_argument('--output', '-o', metavar='FILE.mcap', required=True,
                        help='recording to write (parent directories are created)')
    parser.add_argument('--end-hours', type=float, metavar='H',
                        help='plant time where the fade ends [h] (default: end_time_h of the '
                        'params, else fade_duration_h, 5 h)')
    parser.add_argument('--max-short-steps', type=int, metavar='N',
                        help="cap on the short steps of each long step (default: the core's "
                        'max_short_steps)')
    parser.add_argument('--chunk-size', type=int, default=recording.DEFAULT_CHUNK_SIZE,
                        metavar='BYTES', help='MCAP chunk size (default %(default)s)')
    parser.add_argument('--start-time-ns', type=int, metavar='NS',
                        help='ROS time of the bloom frame [ns] (default: now); fixes the stamps')
    parser.add_argument('--no-penetrations', action='store_true',
                        help='leave the independent penetration count out of /diagnostics')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    parser.add_argument('--json', action='store_true',
                        help='print the summary as one JSON object instead of text')
    return parser


def _install_stop_handlers(stop):
    # A signal only sets the flag; the loop ends between slices of short steps and the
    # file is closed with its summary. Nothing is raised in the middle of a write.
    def request_stop(signum, frame):
        stop.set()
    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    return previous


def main(argv=None):
    """Entry point of ``asagao_render``; returns the exit code."""
    # No middleware is started, but rclpy is imported: keep any DDS strictly local anyway.
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    stop = threading.Event()
    previous = _install_stop_handlers(stop)
    try:
        return _run(build_parser().parse_args(argv), stop)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def _run(args, stop):
    def fail(message, code):
        print(f'{PROG}: error: {message}', file=sys.stderr)
        return code

    try:
        recording.check_writable(args.output)
    except recording.UnwritablePathError as err:
        return fail(err, _EXIT_USAGE)
    try:
        overrides = load_params(args.params) if args.params else None
    except ParamsError as err:
        return fail(err, _EXIT_USAGE)
    if stop.is_set():
        return _EXIT_INTERRUPTED
    try:
        summary = render(args.output, overrides=overrides, end_hours=args.end_hours,
                         max_short_steps=args.max_short_steps, chunk_size=args.chunk_size,
                         start_ns=args.start_time_ns, stop=stop.is_set,
                         progress_stream=None if args.no_progress or args.json else sys.stderr,
                         penetrations=not args.no_penetrations)
    except recording.UnwritablePathError as err:
        return fail(err, _EXIT_USAGE)
    except FloatingPointError as err:
        return fail(err, _EXIT_FAILED)
    except ValueError as err:
        return fail(err, _EXIT_USAGE)
    except OSError as err:
        return fail(err, _EXIT_FAILED)
    if args.json:
        print(json.dumps(summary.as_dict()))
    else:
        print(summary.text())
    return _EXIT_INTERRUPTED if summary.interrupted else _EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
