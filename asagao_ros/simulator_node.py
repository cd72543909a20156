"""asagao_sim: the fading flower as a live ROS 2 node.

A thin adapter around :class:`asagao_ros.core.Simulation` (no numerics here), played by
:class:`asagao_ros.core.player.Player` as ``asagao_render`` plays it. One timer at
``publish_rate_hz`` makes a frame: the target plant time (the plant clock) advances by the
ROS time since the last frame times ``plant_hours_per_second`` (while running), the player
does one frame's work, at most ``max_short_steps_per_frame`` short steps (a long step of
``long_step_h`` once the clock has entered it, or the next slice of the one relaxing),
and the mesh goes out on ``~/flower`` as a TRIANGLE_LIST Marker encoded straight to CDR
bytes, the state on ``/diagnostics`` with the same stamp (``plant_lag_h``: how far the
mesh's plant time is behind the clock).

A frame's work is counted in short steps, never in wall time, so two runs with the same
parameters (and the same parameter changes and service calls after the same frames) go
through the same states and publish identical meshes at identical plant times; a slow
machine only shows them later (a larger lag).

Two threads: the executor's (timer, parameter and service callbacks) and the stepper's,
which runs the frames (the solver, publishing). One Newton iteration of the flower takes
20-400 ms, so a request must not wait for a frame: the executor thread checks it and
answers at once, and hands the change to the stepper as an operation on a queue. The
stepper applies queued operations between frames, and a queued operation ends the
frame's Newton slice at the next iteration boundary (``Player(on_iteration=...)``), so a
change takes effect there, not after the slice or the long step. Only the stepper
touches the Simulation and the Player (no lock around the numerics); the executor thread
reads them. The solver's Numba kernels hold the GIL, ~35 ms at most, which bounds how
long an answer waits for the interpreter. Nothing queued, nothing changes: the frames run
exactly as before.

Interface (all relative to the node, so two flowers run side by side under different
names or namespaces): topics ``~/flower``, ``/diagnostics``; services ``~/reset``,
``~/pause``, ``~/step``; parameters from :mod:`asagao_ros.core.parameters`. See
``msg_docs/asagao_sim.md``.
"""
import collections
import copy
import signal
import sys
import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rcl_interfaces.msg import ParameterType, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import SetBool, Trigger
from visualization_msgs.msg import Marker

from asagao_ros import diagnostics, marker_encoding, shutdown, topics
from asagao_ros.core import Simulation
from asagao_ros.core import parameters as table
from asagao_ros.core.player import Player

# QoS of ~/flower (a viewer that joins late still gets the current mesh); kept under this
# name for the tests and benches that subscribe as a viewer would.
FLOWER_QOS = topics.FLOWER_QOS

# How long the process lingers after finishing with exit_on_finish, so that subscribers
# (a recorder) receive the last frame [s].
_EXIT_LINGER_S = 1.0
# How long destroy_node waits for the stepper to end (it ends at an iteration boundary) [s].
_STEPPER_JOIN_S = 10.0
# Longest wait of ~/reset (a rebuild) and ~/step for the stepper to take them up [s].
_SERVICE_WAIT_S = 60.0

# Parameters that change what the published Marker looks like without a step.
_MARKER_PARAMS = ('frame_id', 'marker_ns', 'marker_id', 'position_m')

_ROS_TYPES = {
    table.DOUBLE: ParameterType.PARAMETER_DOUBLE,
    table.INTEGER: ParameterType.PARAMETER_INTEGER,
    table.BOOL: ParameterType.PARAMETER_BOOL,
    table.STRING: ParameterType.PARAMETER_STRING,
    table.DOUBLE_ARRAY: ParameterType.PARAMETER_DOUBLE_ARRAY,
}


def parameter_descriptor(spec):
    """The ROS ParameterDescriptor of one table row (range, read-only, unit in the text)."""
    descriptor = ParameterDescriptor(
        name=spec.name, type=_ROS_TYPES[spec.type], description=spec.description(),
        read_only=spec.read_only)
    if spec.range is not None:
        low, high, step = spec.range
        if spec.type == table.DOUBLE:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(low), to_value=float(high), step=float(step))]
        elif spec.type == table.INTEGER:
            descriptor.integer_range = [IntegerRange(
                from_value=int(low), to_value=int(high), step=int(step))]
    if spec.choices:
        descriptor.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    return descriptor


class AsagaoSimulator(Node):
    """Steps one flower (or pillar) and publishes its mesh and state."""

    def __init__(self, node_name='asagao', **kwargs):
        super().__init__(node_name, **kwargs)
        self._values = self._declare_table()
        self._warn_unknown_overrides()
        cfg = table.config_from_values(self._values)
        # Raises ValueError with the core's reason (e.g. an unstable tau_s).
        self._sim = Simulation(cfg)
        self._built = cfg
        # The stepper's own copy of the values: a change reaches it with its operation.
        self._live = dict(self._values)
        # Operations for the stepper (callables, run in order on its thread), and whether
        # a frame is due; both under _wake's lock.
        self._ops = collections.deque()
        self._wake = threading.Condition()
        self._frame_due = False
        self._stopping = False

        self._flower_pub = self.create_publisher(Marker, topics.FLOWER, topics.FLOWER_QOS)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                                      topics.DIAGNOSTICS_QOS)
        self.create_service(Trigger, topics.RESET, self._on_reset)
        self.create_service(SetBool, topics.PAUSE, self._on_pause)
        self.create_service(Trigger, topics.STEP, self._on_step)

        # Paused as requested (the executor's replies) and as the stepper runs it.
        self._paused = self._pause_requested = bool(self._values['start_paused'])
        wait_s = self._values['wait_for_subscriber_s']
        self._wait_deadline = time.monotonic() + wait_s if wait_s > 0 else None
        self._exit_at = None
        self._clear_run_state()
        self._last_tick_ns = self.get_clock().now().nanoseconds

        self.add_pre_set_parameters_callback(self._pre_set_parameters)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._timer = self.create_timer(1.0 / self._values['publish_rate_hz'], self._on_frame)

        topo = self._sim.topology
        self.get_logger().info(
            f'{cfg.scene}: {topo.node_count} nodes, {topo.triangles.shape[0]} triangles; '
            f'{self._flower_pub.topic_name} in frame \'{self._values["frame_id"]}\' at '
            f'{self._values["publish_rate_hz"]:g} Hz; plant time {self._sim.plant_time_h:g} '
            f'to {self._values["end_time_h"]:g} h plays in '
            f'{(self._values["end_time_h"] - self._sim.plant_time_h) / self._values["plant_hours_per_second"]:.3g} s'
            + (' (paused)' if self._paused else ''))
        self._publish_frame()
        self._stepper = threading.Thread(target=self._run_stepper, daemon=True,
                                         name=f'{node_name} stepper')
        self._stepper.start()

    def destroy_node(self):
        """Stop the stepper (at its next iteration boundary), then destroy the node."""
        with self._wake:
            self._stopping = True
            self._wake.notify_all()
        if self._stepper.is_alive() and self._stepper is not threading.current_thread():
            self._stepper.join(timeout=_STEPPER_JOIN_S)
        return super().destroy_node()

    # ----- the stepper thread --------------------------------------------------------
    def _request(self, op):
        """Queue ``op`` (a callable) for the stepper: it runs between frames, and the
        frame's solve ends at its next iteration boundary to let it in."""
        with self._wake:
            self._ops.append(op)
            self._wake.notify_all()

    def _request_and_wait(self, op, timeout_s):
        """Queue ``op`` and wait until the stepper has run it; its return value."""
        done, cancelled = threading.Event(), threading.Event()
        box = {}

        def run():
            if cancelled.is_set():     # the caller gave up and said so
                done.set()
                return
            try:
                box['value'] = op()
            except BaseException as err:  # handed back to the waiting callback
                box['error'] = err
            finally:
                done.set()
        self._request(run)
        if not done.wait(timeout_s):
            cancelled.set()
            raise TimeoutError(f'the stepper did not take the request up in {timeout_s:g} s')
        if 'error' in box:
            raise box['error']
        return box.get('value')

    def _at_iteration_boundary(self):
        # Called by the solver between iterations (on the stepper thread): a queued
        # operation (or the end) ends the slice here; the next frame continues it.
        return bool(self._ops) or self._stopping

    def _run_stepper(self):
        while True:
            with self._wake:
                while not (self._ops or self._frame_due or self._stopping):
                    self._wake.wait()
                if self._stopping:
                    return
                due, self._frame_due = self._frame_due, False
            try:
                self._run_ops()
                if due:
                    self._frame()
            except Exception as err:  # noqa: BLE001 (the stepper must not die silently)
                if self._stopping:
                    return
                self._diverged = self._dirty = True
                self.get_logger().error(f'stepping failed: {err!r}; stepping stopped, '
                                        'call ~/reset')

    def _run_ops(self):
        while True:
            with self._wake:
                if not self._ops:
                    return
                op = self._ops.popleft()
            op()

    # ----- parameters ---------------------------------------------------------------
    def _declare_table(self):
        # Start-up overrides (-p, --params-file) get the pre-set rule too: an integer for
        # a double (`-p publish_rate_hz:=5`) is that double, not a type error. rclpy
        # keeps them in a private dict; without it the rule simply does not apply.
        overrides = getattr(self, '_parameter_overrides', None)
        if isinstance(overrides, dict):
            for param in self._pre_set_parameters(list(overrides.values())):
                overrides[param.name] = param
        values = {}
        for spec in table.PARAMETERS:
            default = spec.default
            if isinstance(default, list):
                default = list(default)
            param = self.declare_parameter(spec.name, default, parameter_descriptor(spec))
            values[spec.name] = _plain(param.value)
            reason = table.check_value(spec, values[spec.name])
            if reason:
                raise ValueError(reason)
        return values

    def _warn_unknown_overrides(self):
        # rclpy keeps start-up overrides (--params-file, -p) for this node in a private
        # dict; a key in there that the table does not declare is silently ignored by
        # rclpy, so name it (a typo in a params file would otherwise go unnoticed).
        overrides = getattr(self, '_parameter_overrides', {}) or {}
        for name in sorted(overrides):
            if (name not in table.PARAMETERS_BY_NAME
                    and name not in table.ROS_BUILTIN_PARAMETERS
                    and not name.startswith('qos_overrides.')):
                self.get_logger().warning(
                    f'ignoring parameter override {name!r}: asagao_sim has no such '
                    'parameter (see msg_docs/asagao_sim.md)')

    def _pre_set_parameters(self, parameter_list):
        """An integer for a double parameter becomes a double (``ros2 param set ... 1``)."""
        converted = []
        for param in parameter_list:
            spec = table.PARAMETERS_BY_NAME.get(param.name)
            if spec is not None and spec.type == table.DOUBLE \
                    and param.type_ == Parameter.Type.INTEGER:
                param = Parameter(param.name, Parameter.Type.DOUBLE, float(param.value))
            elif spec is not None and spec.type == table.DOUBLE_ARRAY \
                    and param.type_ == Parameter.Type.INTEGER_ARRAY:
                param = Parameter(param.name, Parameter.Type.DOUBLE_ARRAY,
                                  [float(v) for v in param.value])
            converted.append(param)
        return converted

    def _validate_parameters(self, parameter_list):
        """Check only (nothing changes here); a refusal names the reason and the values
        that stay. The node's own parameters by their table row; a change of the
        configuration by the core's one check of the candidate configuration on the
        running scene (:meth:`Simulation.check`: ranges, rules between fields, the short
        step's bound where the paper's dynamics run), once per set."""
        candidate = dict(self._values)
        changed = []
        for param in parameter_list:
            spec = table.PARAMETERS_BY_NAME.get(param.name)
            if spec is None:
                continue
            value = _plain(param.value)
            reason = None if spec.config else table.check_value(spec, value)
            if reason:
                return _refuse(f'{reason}; {param.name} stays {_text(self._values[param.name])}')
            candidate[param.name] = value
            changed.append(param.name)
        if not any(table.PARAMETERS_BY_NAME[n].config for n in changed):
            return SetParametersResult(successful=True)
        try:
            self._sim.check(table.config_from_values(candidate))
        except ValueError as err:
            names = ', '.join(f'{n} stays {_text(self._values[n])}' for n in changed)
            return _refuse(f'{err}; {names}')
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameter_list):
        """Accepted values: the reply goes out at once, the stepper applies them at its
        next iteration boundary (:meth:`_apply_live`); the frame rate here and now."""
        changes = {}
        for param in parameter_list:
            if param.name not in table.PARAMETERS_BY_NAME:
                continue
            value = _plain(param.value)
            self._values[param.name] = value
            changes[param.name] = value
            if param.name == 'publish_rate_hz':
                self._timer.timer_period_ns = int(1e9 / value)
        if changes:
            self._request(lambda: self._apply_live(changes))

    def _apply_live(self, changes):
        """On the stepper, checked already: the configuration's live fields through the
        core's one apply (the gammas continuously, the rest from the next slice), the
        player's and the Marker's here; reset-applied ones wait for ~/reset."""
        live_config = {}
        for name, value in changes.items():
            spec = table.PARAMETERS_BY_NAME[name]
            self._live[name] = value
            if spec.config and spec.apply == table.LIVE:
                live_config[name] = value
            elif name == 'max_short_steps_per_frame':
                self._player.steps_per_frame = int(value)
            elif name == 'end_time_h':
                self._player.end_time_h = float(value)
            elif name in _MARKER_PARAMS:
                self._dirty = True
            elif spec.apply == table.RESET:
                self.get_logger().info(f'{name} = {_text(value)} takes effect on ~/reset')
        if live_config:
            self._sim.apply(**live_config)

    def _pending_reset(self, values=None):
        """Reset-applied parameters whose value (``values``, default the stepper's)
        differs from the built scene's."""
        values = self._live if values is None else values
        return [name for name in table.names(table.RESET)
                if table.PARAMETERS_BY_NAME[name].config
                and values[name] != getattr(self._built, name)]

    # ----- services -----------------------------------------------------------------
    # Each checks the request and answers on the executor thread; what changes the flower
    # runs on the stepper. ~/pause answers at once; ~/reset too unless it rebuilds (the
    # reply says whether the core accepted the new scene); ~/step (only while paused,
    # when the stepper is idle or settling) once it ran the long step's first slice.
    def _on_reset(self, request, response):
        pending = self._pending_reset(self._values)
        if pending:
            cfg = table.config_from_values(self._values)
            try:
                error = self._request_and_wait(lambda: self._rebuild(cfg), _SERVICE_WAIT_S)
            except TimeoutError as err:
                error = err
            if error is not None:
                response.success = False
                response.message = (f'reset refused ({", ".join(pending)} changed): {error}; '
                                    'the flower runs on unchanged')
                return response
            response.message = f'back to the {cfg.start}, rebuilt with the new {", ".join(pending)}'
        else:
            self._request(self._reset)
            response.message = f'back to the {self._sim.config.start}'
        response.success = True
        return response

    def _rebuild(self, cfg):
        """On the stepper: the scene of ``cfg`` at its start; the core's refusal, or None."""
        try:
            sim = Simulation(cfg)
        except (ValueError, FloatingPointError) as err:
            return err
        self._sim, self._built = sim, cfg
        self._restart()
        return None

    def _reset(self):
        """On the stepper: back to the start of the built scene."""
        self._sim.reset()
        self._restart()

    def _restart(self):
        self._clear_run_state()
        self._last_tick_ns = self.get_clock().now().nanoseconds
        self._publish_frame()

    def _on_pause(self, request, response):
        was = self._pause_requested
        paused = self._pause_requested = bool(request.data)
        self._request(lambda: self._set_paused(paused))
        plant = self._sim.plant_time_h
        if paused and was:
            response.message = f'already paused at plant time {plant:.6g} h'
        elif paused:
            response.message = f'paused at plant time {plant:.6g} h'
        elif was:
            response.message = f'running from plant time {plant:.6g} h'
        else:
            response.message = 'already running'
        response.success = True
        return response

    def _set_paused(self, paused):
        """On the stepper."""
        self._paused = paused
        if paused:
            # Plant time stops where the mesh is: a clock that ran ahead is pulled back,
            # so no further long step starts while paused (the current one still settles).
            self._player.set_target(self._player.reached_h)
        self._publish_diagnostics()

    def _on_step(self, request, response):
        if not self._pause_requested:
            response.success = False
            response.message = ('refused: ~/step works only while paused '
                                '(call ~/pause with data: true first)')
            return response
        if self._diverged:
            response.success = False
            response.message = 'refused: the model diverged; call ~/reset'
            return response

        def step():
            hours = self._sim.default_long_step_h()
            before = self._sim.plant_time_h
            self._work(lambda: self._player.advance(hours))
            self._publish_frame()
            return hours, before, self._sim.plant_time_h, self._player.settled
        try:
            hours, before, after, settled = self._request_and_wait(step, _SERVICE_WAIT_S)
        except TimeoutError as err:
            response.success = False
            response.message = f'refused: {err}'
            return response
        response.success = True
        response.message = (f'one long step of {hours:g} h: plant time {before:.6g} -> '
                            f'{after:.6g} h'
                            + ('' if settled else '; settling over the next frames'))
        return response

    # ----- frames -------------------------------------------------------------------
    def _clear_run_state(self):
        # A new player: the plant clock starts again at the current plant time (the
        # bloom after a reset), so the path from here depends on nothing that went before.
        self._player = Player(self._sim, steps_per_frame=self._live['max_short_steps_per_frame'],
                              end_time_h=self._live['end_time_h'],
                              on_iteration=self._at_iteration_boundary)
        self._frame_steps = 0
        self._diverged = False
        self._finished = False
        self._end_reached_at = None
        self._dirty = True
        self._wall_per_frame_s = 0.0
        self._realtime_factor = 0.0
        self._penetration_due = 0.0
        self._penetrations = None
        self._moved_since_check = True
        self._exit_at = None

    @property
    def state(self):
        """running, paused, finished, waiting (for a subscriber) or diverged."""
        if self._diverged:
            return diagnostics.DIVERGED
        if self._wait_deadline is not None:
            return diagnostics.WAITING
        if self._paused:
            return diagnostics.PAUSED
        if self._finished:
            return diagnostics.FINISHED
        return diagnostics.RUNNING

    @property
    def exit_requested(self):
        """True once exit_on_finish has let the last frame go out."""
        return self._exit_at is not None and time.monotonic() >= self._exit_at

    @property
    def simulation(self):
        """The core Simulation being stepped (replaced by a rebuilding ~/reset)."""
        return self._sim

    @property
    def player(self):
        """The :class:`~asagao_ros.core.player.Player` stepping the simulation."""
        return self._player

    def _on_frame(self):
        # The timer (executor thread): a frame is due; the stepper runs it. A frame that
        # takes longer than the period is followed by the next one at once.
        with self._wake:
            self._frame_due = True
            self._wake.notify_all()

    def _frame(self):
        """One frame, on the stepper: advance the plant clock, step, publish."""
        start = time.perf_counter()
        now_ns = self.get_clock().now().nanoseconds
        elapsed_s = max(0.0, (now_ns - self._last_tick_ns) * 1e-9)
        self._last_tick_ns = now_ns
        if self._wait_deadline is not None and (
                self._flower_pub.get_subscription_count() > 0
                or time.monotonic() >= self._wait_deadline):
            self._wait_deadline = None
        player = self._player
        hours = 0.0
        if self.state in (diagnostics.RUNNING, diagnostics.FINISHED):
            # The plant clock: only the target moves with ROS time; how far the mesh
            # follows it in this frame is the player's fixed amount of work.
            before = player.target_h
            player.set_target(before + elapsed_s * self._live['plant_hours_per_second'])
            hours = player.target_h - before
        self._realtime_factor = hours * 3600.0 / elapsed_s if elapsed_s > 0 else 0.0
        self._frame_steps = 0
        # Recounted on a wall-clock period, but it only reads the state: it never takes
        # the place of a frame's steps, so it cannot change the path.
        self._update_penetrations()
        if not self._diverged:
            self._work(player.frame)
        self._update_finished()
        # One stamp for the frame's mesh and diagnostics, so a subscriber can tell the
        # plant time of each mesh.
        stamp = self.get_clock().now().to_msg()
        if self._dirty:
            self._publish_marker(stamp)
        self._wall_per_frame_s = time.perf_counter() - start
        self._publish_diagnostics(stamp)

    def _work(self, step):
        """Run one frame's work of the player (``step()``, a Player method)."""
        try:
            report = step()
        except FloatingPointError as err:
            self._diverged = True
            self._dirty = True
            self.get_logger().error(f'{err}; stepping stopped, call ~/reset')
            return
        if report is None:
            return      # idle: the plant is where the clock is, or the fade is over
        self._frame_steps += report.short_steps
        self._dirty = True
        self._moved_since_check = True

    def _update_penetrations(self):
        """Recount penetrations when due (every penetration_check_period_s of wall time)."""
        period = self._live['penetration_check_period_s']
        if period <= 0 or time.monotonic() < self._penetration_due:
            return
        self._penetration_due = time.monotonic() + period
        if not self._moved_since_check and self._penetrations is not None:
            return
        self._moved_since_check = False
        self._penetrations = self._sim.penetrations()

    def _update_finished(self):
        plant = self._sim.plant_time_h
        end = self._live['end_time_h']
        at_end = not self._diverged and self._player.at_end
        if not at_end:
            self._end_reached_at = None
        elif self._end_reached_at is None:
            self._end_reached_at = time.monotonic()
        timeout_s = self._live['settle_timeout_s']
        settled = self._player.settled
        # The timeout only declares the fade finished (and lets exit_on_finish end the
        # process); the player keeps relaxing the last long step, so the path stays the same.
        timed_out = at_end and not settled and timeout_s > 0 and \
            time.monotonic() - self._end_reached_at >= timeout_s
        finished = at_end and (settled or timed_out)
        if finished and not self._finished:
            if timed_out:
                self.get_logger().warning(
                    f'not settled {timeout_s:g} s after reaching end_time_h (last move '
                    f'{self._player.report.last_move_m:.3g} m per short step); the fade is '
                    f'finished anyway at plant time {plant:.6g} h')
            else:
                self.get_logger().info(f'the fade is finished at plant time {plant:.6g} h')
        self._finished = finished
        if finished and self._live['exit_on_finish'] and self.state == diagnostics.FINISHED \
                and self._exit_at is None:
            self._exit_at = time.monotonic() + _EXIT_LINGER_S

    def _publish_marker(self, stamp):
        sim = self._sim
        triangles = sim.topology.triangles
        data = marker_encoding.encode_marker(
            stamp_sec=stamp.sec, stamp_nanosec=stamp.nanosec,
            frame_id=self._live['frame_id'], ns=self._live['marker_ns'],
            marker_id=self._live['marker_id'],
            points=marker_encoding.triangle_list_points(sim.positions, triangles),
            colors=marker_encoding.fade_colors(sim.node_wilt(), triangles),
            position=self._live['position_m'], orientation=(0.0, 0.0, 0.0, 1.0),
            scale=(1.0, 1.0, 1.0), color=(1.0, 1.0, 1.0, 1.0))
        self._flower_pub.publish(data)
        self._dirty = False

    def _publish_diagnostics(self, stamp=None):
        # The current long step over all its frames so far.
        report = self._player.report
        if report is not None:
            # Settled as the player counts it: also a stalled solve or a capped long step.
            report = copy.copy(report)
            report.settled = self._player.settled
        values = diagnostics.status_values(
            self._sim, report, state=self.state, wall_per_frame_s=self._wall_per_frame_s,
            realtime_factor=self._realtime_factor, penetrations=self._penetrations,
            lag_h=self._player.lag_h,
            extra=[('end_time_h', f'{self._live["end_time_h"]:.6g}'),
                   ('plant_hours_per_second',
                    f'{self._live["plant_hours_per_second"]:.6g}'),
                   ('short_steps_last_frame', self._frame_steps),
                   ('scene', self._sim.config.scene),
                   ('pending_on_reset', ','.join(self._pending_reset()))])
        if stamp is None:
            stamp = self.get_clock().now().to_msg()
        name = self.get_fully_qualified_name()
        self._diagnostics_pub.publish(diagnostics.build_diagnostic_array(
            node_name=name, values=values, stamp_sec=stamp.sec, stamp_nanosec=stamp.nanosec))

    def _publish_frame(self):
        self._update_finished()
        stamp = self.get_clock().now().to_msg()
        self._publish_marker(stamp)
        self._publish_diagnostics(stamp)


def _plain(value):
    """A parameter value as plain Python (arrays as lists of floats)."""
    if isinstance(value, (list, tuple)) or hasattr(value, 'tolist'):
        return [float(v) for v in value]
    return value


def _text(value):
    if isinstance(value, float):
        return f'{value:.6g}'
    return repr(value) if isinstance(value, str) else str(value)


def _refuse(reason):
    return SetParametersResult(successful=False, reason=reason)


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main(args=None):
    """Run the simulator until SIGINT/SIGTERM (or the fade ends with exit_on_finish).

    Returns the exit code: 0 after a signal or a finished fade, 2 for a bad start-up value.
    """
    # rclpy's own handlers would shut the context down at once, possibly in the middle
    # of a frame (which then fails to publish). Instead a signal interrupts start-up (the
    # first start compiles the kernels) and, once spinning, ends the loop between
    # callbacks; then the node and the context are shut down in order.
    stop = threading.Event()
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)
    node = None
    code = 0
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        try:
            node = AsagaoSimulator()
        except (ValueError, ParameterException) as err:
            # A bad start-up value (range, type or the core's check): one line, no traceback.
            print(f'asagao_sim: error: {err}', file=sys.stderr)
            code = 2
            return code
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, lambda signum, frame: stop.set())
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        # Signals do not wake the executor's wait, so it is bounded.
        while rclpy.ok() and not stop.is_set() and not node.exit_requested:
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # A second Ctrl-C must not interrupt the clean-up.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        # Every frame is published: the ROS teardown may be cut short.
        shutdown.end_node('asagao_sim', node, exit_code=code)
    return code


if __name__ == '__main__':
    sys.exit(main())
