"""asagao_render: the whole fade, offline, straight into an MCAP recording.

Runs a scene without any ROS middleware (no ``rclpy.init``, no DDS), as fast as the core
allows, one long step (``long_step_h``) after another until the end of the fade, and writes
the file a live ``asagao_sim`` + ``asagao_recorder`` pair would have produced:

* ``/asagao/flower`` (visualization_msgs/msg/Marker, TRIANGLE_LIST, the bytes of
  :func:`asagao_ros.marker_encoding.encode_marker`, offered QoS reliable / transient_local /
  depth 1): the bloom (plant time 0) first, then a frame every ``1 / publish_rate_hz`` of
  ROS time as a live run shows them: the rest state of each long step at its plant time,
  the frames between on a path that keeps the surface free of crossings
  (:mod:`asagao_ros.replay`); with ``--frames long-steps`` one frame per long step;
* ``/diagnostics`` (diagnostic_msgs/msg/DiagnosticArray from :mod:`asagao_ros.diagnostics`):
  one per frame with the same stamp, state ``running``, the last one ``finished``;
* ``/parameter_events`` (rcl_interfaces/msg/ParameterEvent): one event at the start, node
  ``/asagao``, every parameter of the node as ``new_parameters``.

Stamps follow :func:`asagao_ros.core.clock.stamp_ns` of plant time since the first frame,
the node's rule, with ``start_ns`` the wall clock when the first frame (the bloom, or the
bud) is written; log_time = publish_time = stamp,
so the file plays back at the pace of a live run (``plant_hours_per_second``).

    asagao_render [--params FILE] --output FILE.mcap [--end-hours H] [--max-short-steps N]
                  [--frames live|long-steps]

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
from typing import NamedTuple

from asagao_ros import diagnostics, recording, replay, topics
from asagao_ros.core import Simulation
from asagao_ros.core import clock
from asagao_ros.core.player import Player
from asagao_ros.core import parameters as table
from asagao_ros.core.scene.state import OPENING_EPS_H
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

#: Frame modes: ``live``, frames at the live node's rate of plant time between the rest
#: states (:mod:`asagao_ros.replay`); ``long-steps``, one frame per long step.
LIVE, LONG_STEPS = 'live', 'long-steps'
FRAME_MODES = (LIVE, LONG_STEPS)


@dataclasses.dataclass
class Frame:
    """One published frame: the mesh and the state at one plant time."""

    index: int                 # 0 = the start (the bloom, or the bud), then every frame
    plant_time_h: float        # [h]
    stamp_ns: int              # ROS time of the frame [ns] (clock.stamp_ns)
    marker: bytes              # CDR of the visualization_msgs/Marker
    diagnostics: object        # diagnostic_msgs/DiagnosticArray message
    report: object             # LongStepReport of the long step, None for the bloom
    state: str                 # 'running' or 'finished'
    wall_s: float              # wall time spent making this frame [s]
    long_step: int = 0         # long steps done at or before this frame (0: the start)
    kind: str = replay.REST    # replay.REST, or how a frame between rest states was made
    positions: object = None   # [node_count, 3] m, the mesh's node positions (not a copy)


def _split(stamp):
    return stamp // 1_000_000_000, stamp % 1_000_000_000


class _At:
    """What :func:`diagnostics.status_values` reads of a Simulation, at another plant time
    [h] between two of its rest states: the contraction and phase of that time, and the
    frame's ``positions`` [node_count, 3] m (its shape descriptors)."""

    def __init__(self, sim, plant_time_h, positions):
        self.config = sim.config
        self.model = sim.model
        self.positions = positions
        self.plant_time_h = plant_time_h
        self._schedule = sim.schedule

    def contraction(self):
        return self._schedule.factors(max(self.plant_time_h, 0.0))

    @property
    def phase(self):
        return 'opening' if self.plant_time_h < -OPENING_EPS_H else 'fading'


def fade_frames(sim, *, end_hours, start_ns, values, max_short_steps=None, stop=None,
                on_progress=None, penetrations=True, frames=LIVE):
    """Yield the :class:`Frame` s of the fade of ``sim`` from its bloom to ``end_hours`` [h].

    The bloom (the current state, normally plant time 0) first, then the rest state of
    every long step of ``sim.config.long_step_h`` (the last one shorter if ``end_hours`` is
    not a multiple; from a bud, ``opening_long_step_h`` until full bloom). With ``frames``
    ``'live'`` (default), also a frame at every plant time of the live node's frame grid
    (``plant_hours_per_second / publish_rate_hz`` apart from the first frame) between two
    rest states, on a path between them that keeps the surface free of crossings where the
    solver does (:mod:`asagao_ros.replay`; ``Frame.kind`` says how it was made); its
    colours are the two rest states' wilt levels interpolated in plant time. The rest
    states are the same bit for bit in both modes.
    ``values`` are the node's parameters (frame_id, marker_ns, marker_id, position_m,
    plant_hours_per_second, publish_rate_hz are used). ``max_short_steps`` caps each long
    step (default the core's ``max_short_steps``). ``stop()`` returning True ends the fade
    early (after the current slice of short steps, without a frame for the unfinished long
    step, nor any between it and the last rest state).
    ``on_progress(long_step_index, short_steps_so_far)`` is called while a long step runs.
    ``penetrations`` adds the core's independent penetration count to each rest state's
    diagnostics (frames between rest states repeat the last count, as a live node repeats
    its last check).
    """
    if frames not in FRAME_MODES:
        raise ValueError(f'frames must be one of {FRAME_MODES}, got {frames!r}')
    stop = stop or (lambda: False)
    on_progress = on_progress or (lambda index, steps: None)
    cfg = sim.config
    rate = float(values['plant_hours_per_second'])
    live = frames == LIVE
    frame_h = rate / float(values['publish_rate_hz'])     # plant hours per live frame
    cap = int(cfg.max_short_steps if max_short_steps is None else max_short_steps)
    triangles = sim.topology.triangles
    origin_h = sim.plant_time_h
    # Only Newton with contact keeps its states apart (CCD-cut line search); elsewhere the
    # frames between rest states are interpolated unchecked.
    checked = cfg.solver == 'newton' and cfg.barrier_stiffness > 0
    checker = replay.SegmentChecker(triangles, cfg.barrier_distance_m) \
        if live and checked else None
    extra_common = [('end_time_h', f'{end_hours:.6g}'),
                    ('plant_hours_per_second', f'{rate:.6g}')]
    long_index = 0
    count = 0
    report = None
    last = None     # the last rest state: (plant time [h], positions copy, wilt, count)
    # The target is the end of the fade: the player never waits, it only works.
    recorder = replay.IterateRecorder(sim.positions) if checker is not None else None
    player = Player(sim, steps_per_frame=SLICE_SHORT_STEPS, max_short_steps=cap,
                    end_time_h=end_hours, on_iteration=recorder)
    player.set_target(end_hours)

    def marker_of(stamp, points_x, wilt):
        sec, nanosec = _split(stamp)
        return encode_marker(
            stamp_sec=sec, stamp_nanosec=nanosec, frame_id=values['frame_id'],
            ns=values['marker_ns'], marker_id=values['marker_id'],
            points=triangle_list_points(points_x, triangles),
            colors=fade_colors(wilt, triangles),
            position=values['position_m'], orientation=(0.0, 0.0, 0.0, 1.0),
            scale=(1.0, 1.0, 1.0), color=(1.0, 1.0, 1.0, 1.0))

    def diagnostics_of(stamp, view, rep, state, wall, count_now, steps_last, kind):
        sec, nanosec = _split(stamp)
        # The node's realtime factor is plant time over ROS time; on this file's timeline
        # that is the mapping itself (0 for the bloom, where no plant time passed).
        realtime = rate * 3600.0 if rep is not None else 0.0
        status = diagnostics.status_values(
            view, rep, state=state, wall_per_frame_s=wall, realtime_factor=realtime,
            penetrations=count_now,
            extra=extra_common + [
                ('short_steps_last_frame', steps_last),
                ('scene', cfg.scene), ('pending_on_reset', ''), ('replay_frame', kind)])
        return diagnostics.build_diagnostic_array(
            node_name=NODE_NAME, values=status, stamp_sec=sec, stamp_nanosec=nanosec)

    timeline = _Timeline(origin_h=origin_h, frame_h=frame_h, start_ns=start_ns,
                         plant_hours_per_second=rate, checker=checker, checked=checked,
                         marker_of=marker_of, diagnostics_of=diagnostics_of)
    while True:
        begin = time.perf_counter()
        iterates = None
        if long_index > 0:
            if recorder is not None:
                recorder.start()
            player.frame()
            while not player.settled and not stop():
                on_progress(long_index, player.report.short_steps)
                player.frame()
            report = player.report
            if not player.settled:
                return      # interrupted inside this long step: no half-relaxed frame
            if recorder is not None:
                iterates = recorder.take(report.short_steps, sim.positions)
        solve_s = time.perf_counter() - begin
        finished = player.at_end
        wilt = sim.node_wilt()
        count_now = sim.penetrations() if penetrations else None
        if live and last is not None:
            yield from _between(timeline, sim, last, iterates, report, count, wilt,
                                long_index)
            count += len(replay.frame_times(last[0], sim.plant_time_h, origin_h, frame_h))
            # The rest state's frame counts its long step's solve, not the frames between.
            begin = time.perf_counter() - solve_s
        # start_ns is the first frame's (the bloom's, or a bud's before it).
        stamp = clock.stamp_ns(sim.plant_time_h - origin_h, start_ns=start_ns,
                               plant_hours_per_second=rate)
        marker = marker_of(stamp, sim.positions, wilt)
        state = diagnostics.FINISHED if finished else diagnostics.RUNNING
        array = diagnostics_of(stamp, sim, report, state, time.perf_counter() - begin,
                               count_now, report.short_steps if report else 0, replay.REST)
        yield Frame(index=count, plant_time_h=sim.plant_time_h, stamp_ns=stamp, marker=marker,
                    diagnostics=array, report=report, state=state,
                    wall_s=time.perf_counter() - begin, long_step=long_index,
                    kind=replay.REST, positions=sim.positions)
        count += 1
        if finished or stop():
            return
        last = (sim.plant_time_h, sim.positions.copy(), wilt, count_now)
        long_index += 1


class _Timeline(NamedTuple):
    """What every live frame of one fade shares (:func:`fade_frames`): its plant-time
    origin [h] and frame length [h], the first stamp [ns] and plant hours per second of
    the mapping to ROS time, the segment checker and whether the path is checked, and the
    functions making a frame's Marker and DiagnosticArray."""

    origin_h: float
    frame_h: float
    start_ns: int
    plant_hours_per_second: float
    checker: object
    checked: bool
    marker_of: object
    diagnostics_of: object


def _between(timeline, sim, last, iterates, report, first_index, wilt, long_index):
    """The live frames strictly between the rest state ``last`` and ``sim``'s (see
    :func:`fade_frames`): on :func:`replay.long_step_path`'s path, at the fraction of the
    long step's plant time each frame's is."""
    begin = time.perf_counter()
    t_a, x_a, wilt_a, count_a = last
    t_b = sim.plant_time_h
    origin_h, marker_of = timeline.origin_h, timeline.marker_of
    diagnostics_of = timeline.diagnostics_of
    times = replay.frame_times(t_a, t_b, origin_h, timeline.frame_h)
    if not times:
        return
    kind, path, keep = replay.long_step_path(x_a, sim.positions, iterates, timeline.checker,
                                             checked=timeline.checked)
    steps = report.short_steps
    # Between rest states the solve is under way: not settled, no residual of its own,
    # the iterations passed so far (on the solver's path, those of the point's segment).
    partial = dataclasses.replace(report, settled=False, residual_n=math.nan, hit_cap=False)
    passed_before = 0
    for k, t in enumerate(times):
        fraction = (t - t_a) / (t_b - t_a)
        x, segment = path.at(fraction)
        if kind == replay.SOLVER_PATH:
            passed = keep[segment]
        elif kind == replay.HELD:
            passed = 0
        else:
            passed = int(round(fraction * steps))
        stamp = clock.stamp_ns(t - origin_h, start_ns=timeline.start_ns,
                               plant_hours_per_second=timeline.plant_hours_per_second)
        marker = marker_of(stamp, x, (1.0 - fraction) * wilt_a + fraction * wilt)
        rep = dataclasses.replace(partial, hours=t, short_steps=passed)
        wall = time.perf_counter() - begin
        array = diagnostics_of(stamp, _At(sim, t, x), rep, diagnostics.RUNNING, wall, count_a,
                               passed - passed_before, kind)
        passed_before = passed
        yield Frame(index=first_index + k, plant_time_h=t, stamp_ns=stamp, marker=marker,
                    diagnostics=array, report=rep, state=diagnostics.RUNNING,
                    wall_s=time.perf_counter() - begin, long_step=long_index - 1, kind=kind,
                    positions=x)
        begin = time.perf_counter()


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
    frame_mode: str = LIVE     # 'live' or 'long-steps' (FRAME_MODES)
    frame_kinds: dict = dataclasses.field(default_factory=dict)   # replay kind: frames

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
        kinds = ', '.join(f'{n} {k}' for k, n in sorted(self.frame_kinds.items()))
        return (f'{head}wrote {self.output}: {self.frames} frames of the {self.scene} '
                f'(plant time {self.start_time_h:.6g} to {self.plant_time_h:.6g} h, '
                f'{self.long_steps} long steps; {kinds}), {size}, '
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
           progress_stream=None, penetrations=True, frames=LIVE):
    """Render the fade of the scene given by ``overrides`` (params) into ``output`` (MCAP).

    ``overrides``: {parameter: value} (see :func:`load_params`; None = the default scene).
    ``end_hours`` [h]: where the fade ends (default ``end_time_h`` if overridden, else the
    scene's ``fade_duration_h``). ``start_ns``: ROS time of the first frame, the bloom or the
    bud (default: the wall
    clock then). ``stop()`` True interrupts (the file is still closed properly).
    ``progress_stream``: where the progress bar goes (None = no bar). ``frames``: ``'live'``
    (frames at the live rate between the rest states) or ``'long-steps'`` (one per long
    step); see :func:`fade_frames`.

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
    if frames not in FRAME_MODES:
        raise ValueError(f'frames must be one of {FRAME_MODES}, got {frames!r}')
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
    written = long_steps = short_steps = capped = 0
    kinds = {}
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
                                 on_progress=on_progress, penetrations=penetrations,
                                 frames=frames):
            writer.write(channels[FLOWER_TOPIC], frame.marker,
                         log_time_ns=frame.stamp_ns, publish_time_ns=frame.stamp_ns)
            writer.write(channels[DIAGNOSTICS_TOPIC],
                         cdr[DIAGNOSTICS_TOPIC].serialize(frame.diagnostics),
                         log_time_ns=frame.stamp_ns, publish_time_ns=frame.stamp_ns)
            # Each frame is its own chunk on disk at once (a frame is ~0.3 MB, so zstd still
            # has plenty to work with): a render killed with SIGKILL loses no finished frame.
            writer.flush()
            written += 1
            kinds[frame.kind] = kinds.get(frame.kind, 0) + 1
            plant_h = frame.plant_time_h
            if frame.kind == replay.REST and frame.report is not None:
                long_steps += 1
                short_steps += frame.report.short_steps
                capped += int(frame.report.hit_cap)
            bar.show(frame.long_step, plant_h, 'capped' if frame.report and frame.report.hit_cap
                     else '')
    finally:
        bar.done()
        writer.close()
    interrupted = bool(stop()) and long_steps < total_steps
    size = os.path.getsize(path)
    wall = time.perf_counter() - wall_begin
    return RenderSummary(
        output=os.fspath(output), frames=written, long_steps=long_steps,
        start_time_h=start_h, plant_time_h=plant_h, end_hours=end_hours, bytes=size,
        wall_s=wall, build_s=build_s, fade_s=wall - build_s, short_steps=short_steps, hit_cap_frames=capped,
        interrupted=interrupted, scene=cfg.scene, frame_mode=frames, frame_kinds=kinds)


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
    parser.add_argument('--frames', choices=FRAME_MODES, default=LIVE,
                        help="'live' (default): frames at the live node's rate of plant time "
                        '(publish_rate_hz of plant_hours_per_second), free of crossings '
                        "between the rest states; 'long-steps': one frame per long step")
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
                         penetrations=not args.no_penetrations, frames=args.frames)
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
