"""The asagao_sim node with real ROS, no launch files.

In-process tests put the simulator and a test client on one private Context (fixture
``ros_context``) and one executor, so every wait is a bounded spin. Tests of the process
(signals, latency as a user sees it, run_all) start ``python -m ...`` subprocesses on their
own domain (fixture ``ros_env``) and talk to them from a private Context on that domain.
Every subprocess is killed in ``finally``.
"""
import math
import os
import signal
import statistics
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterType
from std_srvs.srv import SetBool, Trigger
from visualization_msgs.msg import Marker

from asagao_ros import marker_encoding, simulator_node
from asagao_ros.core import parameters as table

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
START_TIMEOUT_S = 60.0     # a first start may compile the Numba kernels
EXIT_TIMEOUT_S = 20.0
CALL_TIMEOUT_S = 10.0


# ----- helpers ------------------------------------------------------------------------

def marker_points(data):
    msg = deserialize_message(data, Marker)
    return msg, np.array([(p.x, p.y, p.z) for p in msg.points])


class Client:
    """A test node with a raw Marker subscription, a /diagnostics subscription, service
    clients and a parameter client for one simulator node; spins ``executor``."""

    def __init__(self, context, executor, sim_name='asagao', namespace=''):
        self.node = rclpy.create_node(f'test_client_{sim_name}', context=context)
        self.executor = executor
        executor.add_node(self.node)
        base = f'{namespace}/{sim_name}'
        self.fqn = base
        self.markers = []
        self.diagnostics = []
        self.stamped_diagnostics = []     # (header stamp (sec, nanosec), values)
        self.node.create_subscription(Marker, f'{base}/flower', self.markers.append,
                                      simulator_node.FLOWER_QOS, raw=True)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        self.reset = self.node.create_client(Trigger, f'{base}/reset')
        self.pause = self.node.create_client(SetBool, f'{base}/pause')
        self.step = self.node.create_client(Trigger, f'{base}/step')
        self.params = AsyncParameterClient(self.node, base)

    def _on_diag(self, msg):
        for status in msg.status:
            if status.name == self.fqn:
                values = {kv.key: kv.value for kv in status.values}
                self.diagnostics.append(values)
                stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
                self.stamped_diagnostics.append((stamp, values))

    @property
    def state(self):
        return self.diagnostics[-1] if self.diagnostics else {}

    def plant_time(self):
        return float(self.state['plant_time_h'])

    def spin_until(self, predicate, timeout, what):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return
            self.executor.spin_once(timeout_sec=0.02)
        pytest.fail(f'timed out after {timeout} s waiting for {what}; last {self.state}')

    def call(self, future, timeout=CALL_TIMEOUT_S):
        self.executor.spin_until_future_complete(future, timeout_sec=timeout)
        assert future.done(), 'no answer in time'
        return future.result()

    def wait_for_services(self):
        for client in (self.reset, self.pause, self.step):
            self.spin_until(client.service_is_ready, START_TIMEOUT_S, client.srv_name)
        self.spin_until(self.params.services_are_ready, START_TIMEOUT_S, 'parameter services')

    def set(self, **values):
        response = self.call(self.params.set_parameters(
            [Parameter(name, value=value) for name, value in values.items()]))
        return response.results

    def get(self, name):
        return self.call(self.params.get_parameters([name])).values[0]

    def trigger(self, client, timeout=CALL_TIMEOUT_S):
        return self.call(client.call_async(Trigger.Request()), timeout)

    def set_paused(self, paused):
        return self.call(self.pause.call_async(SetBool.Request(data=paused)))

    def wait_settled(self, plant_time_h, timeout=30.0):
        """Until /diagnostics shows the model at rest at ``plant_time_h`` [h]."""
        self.spin_until(lambda: self.state.get('settled') == 'true'
                        and math.isclose(self.plant_time(), plant_time_h, rel_tol=1e-5),
                        timeout, f'settled at {plant_time_h} h')
        # The frame that settled published its marker just before the diagnostics.
        self.executor.spin_once(timeout_sec=0.05)


def wait_applied(client, sim, timeout=5.0, **config):
    """Until the node's stepper has applied ``config`` to its Simulation (an accepted set
    is answered at once and applied at the stepper's next iteration boundary)."""
    client.spin_until(lambda: all(getattr(sim.simulation.config, k) == v
                                  for k, v in config.items()), timeout, f'{config} applied')


@pytest.fixture
def harness(ros_context):
    """make(name, **params) -> (simulator node, Client), on one executor."""
    executor = SingleThreadedExecutor(context=ros_context)
    nodes = []

    def make(name='asagao', namespace=None, **params):
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        kwargs = {'namespace': namespace} if namespace else {}
        sim = simulator_node.AsagaoSimulator(name, context=ros_context,
                                             parameter_overrides=overrides, **kwargs)
        executor.add_node(sim)
        client = Client(ros_context, executor, name, f'/{namespace}' if namespace else '')
        nodes.extend([sim, client.node])
        client.wait_for_services()
        client.spin_until(lambda: client.markers and client.diagnostics, 10.0,
                          'first marker and diagnostics')
        return sim, client

    try:
        yield make
    finally:
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()


@pytest.fixture
def client_context(ros_env):
    """A private Context on the subprocess's domain."""
    context = Context()
    rclpy.init(context=context, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    executor = SingleThreadedExecutor(context=context)
    try:
        yield context, executor
    finally:
        executor.shutdown()
        rclpy.try_shutdown(context=context)


def start(ros_env, module, *ros_args, args=()):
    env = dict(ros_env)
    env['PYTHONPATH'] = REPO + os.pathsep + env.get('PYTHONPATH', '')
    cmd = [sys.executable, '-m', module, *args]
    if ros_args:
        cmd += ['--ros-args', *ros_args]
    return subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def stop(proc, sig=signal.SIGINT, timeout=EXIT_TIMEOUT_S):
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def kill(proc):
    if proc.poll() is None:
        proc.kill()
        try:
            proc.communicate(timeout=EXIT_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            pass


# ----- the default flower ---------------------------------------------------------------

def test_flower_markers_from_the_default_scene(harness):
    sim, client = harness()
    first, points0 = marker_points(client.markers[0])
    assert first.type == Marker.TRIANGLE_LIST and first.action == Marker.ADD
    assert first.header.frame_id == 'asagao'
    assert len(first.points) == 7500 and len(points0) // 3 == 2500
    assert len(first.colors) == len(first.points)
    assert np.all(np.isfinite(points0))
    assert all(c.a == 1.0 for c in first.colors[:10])
    assert first.color.a == 1.0
    assert (first.scale.x, first.scale.y, first.scale.z) == (1.0, 1.0, 1.0)
    q = first.pose.orientation
    assert math.isclose(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w, 1.0)
    assert first.header.stamp.sec > 0
    # Above the base plane and about the flower's size [m].
    assert points0[:, 2].min() > -1e-3 and np.abs(points0).max() < 0.2

    # The mesh changes as plant time advances.
    client.spin_until(lambda: client.state.get('plant_time_h') and client.plant_time() > 0.03
                      and len(client.markers) > 3, 20.0, 'plant time to advance')
    later, points1 = marker_points(client.markers[-1])
    assert len(later.points) == 7500 and np.all(np.isfinite(points1))
    assert np.max(np.abs(points1 - points0)) > 1e-7
    assert client.state['state'] == 'running'
    # Stepping (a frame that recounts penetrations may skip its steps).
    assert any(int(d['short_steps_last_frame']) > 0 for d in client.diagnostics[-5:])
    assert later.header.stamp.sec * 10**9 + later.header.stamp.nanosec > \
        first.header.stamp.sec * 10**9 + first.header.stamp.nanosec

    # Transient local, depth 1: a late subscriber still gets the current mesh.
    late = []
    client.node.create_subscription(Marker, '/asagao/flower', late.append,
                                    simulator_node.FLOWER_QOS, raw=True)
    client.spin_until(lambda: late, 5.0, 'the latched mesh')


# ----- parameters ---------------------------------------------------------------------

PILLAR_FAST = {'scene': 'pillar', 'gamma_outer': 0.05, 'gamma_inner': 0.7,
               'start_paused': True}


def test_gamma_changes_the_evolution_side_by_side(harness):
    # Two pillars side by side (different names); same steps, different gamma_inner.
    sim_a, a = harness('flower_a', **PILLAR_FAST)
    sim_b, b = harness('flower_b', namespace='garden', **PILLAR_FAST)
    assert b.fqn == '/garden/flower_b'
    result, = b.set(gamma_inner=0.3)
    assert result.successful, result.reason
    wait_applied(b, sim_b, gamma_inner=0.3)
    assert b.get('gamma_inner').double_value == 0.3
    assert sim_a.simulation.config.gamma_inner == 0.7
    # One long step each (early in the fade, before any contact, so it settles quickly).
    for client in (a, b):
        response = client.trigger(client.step)
        assert response.success, response.message
    for client in (a, b):
        client.wait_settled(plant_time_h=0.5)
    _, tip_a = marker_points(a.markers[-1])
    _, tip_b = marker_points(b.markers[-1])
    # The published contraction follows each node's gamma, and so does the shape.
    assert float(b.state['gamma_inner']) == 0.3
    assert float(b.state['contraction_inner']) < float(a.state['contraction_inner'])
    assert np.max(np.abs(tip_a - tip_b)) > 1e-4


def test_parameter_validation_through_the_services(harness):
    sim, client = harness(**PILLAR_FAST)

    # Out of range: refused, the reason names the range, the old value stays.
    result, = client.set(gamma_inner=1.5)
    assert not result.successful
    assert '0.95' in result.reason, result.reason
    assert client.get('gamma_inner').double_value == 0.7
    assert sim.simulation.config.gamma_inner == 0.7

    # An integer for a double is accepted (pre-set converts it).
    result, = client.set(gamma_outer=0)
    assert result.successful, result.reason
    value = client.get('gamma_outer')
    assert value.type == ParameterType.PARAMETER_DOUBLE and value.double_value == 0.0
    wait_applied(client, sim, gamma_outer=0.0)
    result, = client.set(publish_rate_hz=20)
    assert result.successful, result.reason

    # Read-only: refused.
    result, = client.set(scene='flower')
    assert not result.successful and 'read-only' in result.reason
    result, = client.set(sections=10)
    assert not result.successful and 'read-only' in result.reason

    # A tau above the scene's stability bound: refused with the bound.
    result, = client.set(tau_s=9e-4)
    assert not result.successful and 'stable' in result.reason, result.reason
    assert client.get('tau_s').double_value == table.PARAMETERS_BY_NAME['tau_s'].default

    # Cross-field check of the core (contact_offset_m below contact_margin_m).
    result, = client.set(contact_offset_m=0.004)
    assert not result.successful and 'contact_offset_m' in result.reason, result.reason

    # A bad choice for a string: refused naming the choices.
    result, = client.set(collision_scope='everything')
    assert not result.successful and 'tips_first' in result.reason

    # A reset-applied value is accepted, pending until ~/reset rebuilds.
    result, = client.set(tau_s=3e-4)
    assert result.successful, result.reason
    client.spin_until(lambda: client.state.get('pending_on_reset') == 'tau_s', 5.0, 'pending')
    response = client.trigger(client.reset, timeout=START_TIMEOUT_S)   # rebuilds the scene
    assert response.success and 'tau_s' in response.message, response.message
    assert sim.simulation.config.tau_s == 3e-4

    # Every declared descriptor carries its range and read-only flag.
    described = client.call(client.params.describe_parameters(
        ['gamma_inner', 'sections', 'scene'])).descriptors
    gamma, sections, scene = described
    assert gamma.floating_point_range[0].to_value == 0.95 and not gamma.read_only
    assert sections.integer_range[0].from_value == 2 and sections.read_only
    assert scene.read_only and 'pillar' in scene.additional_constraints


def test_gamma_refused_with_the_cores_stability_reason(harness):
    # Close to the stability bound, a larger gamma_inner makes tau_s unstable: the core's
    # check refuses it (through on-set, without touching the running flower).
    sim, client = harness(scene='pillar', solver='dynamics', tau_s=5.4e-4, start_paused=True)
    result, = client.set(gamma_inner=0.9)
    assert not result.successful
    assert "unstable for the paper's short steps" in result.reason, result.reason
    assert 'stays 0.7' in result.reason
    assert sim.simulation.config.gamma_inner == 0.7
    assert client.get('gamma_inner').double_value == 0.7
    result, = client.set(gamma_inner=0.5)
    assert result.successful, result.reason
    wait_applied(client, sim, gamma_inner=0.5)


def test_a_gamma_set_is_checked_once_and_applied_once(harness, monkeypatch):
    """One path for a live parameter: a gamma_inner set through the parameter service
    validates the configuration once (on the executor, before the answer) and the
    stepper applies it once, without checking it again."""
    from asagao_ros.core import simulation
    from asagao_ros.core import model
    sim, client = harness(**PILLAR_FAST)
    checks, applies = [], []
    check_config = model.check_config
    monkeypatch.setattr(model, 'check_config',
                        lambda cfg: (checks.append(cfg.gamma_inner), check_config(cfg))[1])
    apply = simulation.Simulation.apply
    monkeypatch.setattr(simulation.Simulation, 'apply',
                        lambda self, **changes: (applies.append(changes),
                                                 apply(self, **changes))[1])
    result, = client.set(gamma_inner=0.6)
    assert result.successful, result.reason
    wait_applied(client, sim, gamma_inner=0.6)
    assert checks == [0.6] and applies == [{'gamma_inner': 0.6}]
    assert sim.simulation.schedule.inner.gamma == 0.6
    # Out of its range: refused by the descriptor (the table's range, declared) before any
    # check of the configuration, never applied; the old value stays.
    result, = client.set(gamma_inner=1.5)
    assert not result.successful and '0.95' in result.reason, result.reason
    assert checks == [0.6] and applies == [{'gamma_inner': 0.6}]
    assert client.get('gamma_inner').double_value == 0.6


def test_newton_takes_gammas_whose_short_step_bound_fails_and_dynamics_refuses_them(harness):
    """The short step's stability bound over the fade is the paper's dynamics' alone: a
    newton node takes gamma_inner 0.9 at a tau_s the bound refuses for it, but switching
    that node to the paper's dynamics is refused with the bound (the solver stays)."""
    sim, client = harness(scene='pillar', tau_s=5.4e-4, start_paused=True)
    assert sim.simulation.tau_bound_s(gamma_inner=0.9) < 5.4e-4
    result, = client.set(gamma_inner=0.9)
    assert result.successful, result.reason
    wait_applied(client, sim, gamma_inner=0.9)
    result, = client.set(solver='dynamics')
    assert not result.successful
    assert "unstable for the paper's short steps" in result.reason, result.reason
    assert 'solver stays' in result.reason and "'newton'" in result.reason, result.reason
    assert client.get('solver').string_value == 'newton'
    assert sim.simulation.config.solver == 'newton'
    # Back to a gamma the bound holds for, the switch is taken.
    result, = client.set(gamma_inner=0.5)
    assert result.successful, result.reason
    result, = client.set(solver='dynamics')
    assert result.successful, result.reason
    wait_applied(client, sim, gamma_inner=0.5, solver='dynamics')


def test_a_set_is_answered_during_a_long_step_and_applied_at_an_iteration_boundary(harness):
    """The flower's first long step as one frame's slice (~60-80 Newton iterations,
    seconds of work): a gamma set sent while it iterates is answered before the long step
    has settled, ends the slice at the next iteration boundary (a slice of up to 10,000
    iterations stops a few in, unsettled), and the new gamma is on the Simulation while
    the long step still relaxes."""
    sim, client = harness(start_paused=True, max_short_steps_per_frame=10000,
                          end_time_h=0.5)
    iterations = []
    player = sim.player
    boundary = player.on_iteration

    def counted():
        iterations.append(time.monotonic())
        return boundary()
    player.on_iteration = counted
    assert client.set_paused(False).success
    # The long step [0, 0.5 h] starts with the next frame; a few iterations into it:
    client.spin_until(lambda: len(iterations) >= 3, 60.0, 'the solve to iterate')
    assert not player.settled
    n_frames = len(client.diagnostics)
    result, = client.set(gamma_inner=0.6)
    assert result.successful, result.reason
    # Answered while the long step was still relaxing: its rest state is not reached and
    # no frame of it settled has gone out.
    assert not player.settled and sim.simulation.plant_time_h == 0.5
    assert not any(d['settled'] == 'true' and float(d['plant_time_h']) == 0.5
                   for d in client.diagnostics[n_frames:])
    # The set ended the slice at the next iteration boundary: its frame went out unsettled.
    client.spin_until(lambda: any(float(d['plant_time_h']) == 0.5
                                  for d in client.diagnostics[n_frames:]), 30.0,
                      'the frame of the cut slice')
    cut = next(d for d in client.diagnostics[n_frames:] if float(d['plant_time_h']) == 0.5)
    assert cut['settled'] == 'false', cut
    assert 3 <= int(cut['short_steps_last_frame']) < 10000, cut
    # ... and the new gamma took effect there, while the long step still relaxes (its
    # next slice runs with it), not at its end.
    wait_applied(client, sim, timeout=30.0, gamma_inner=0.6)
    assert not player.settled and sim.simulation.plant_time_h == 0.5
    assert player is sim.player


# ----- reproducible runs ----------------------------------------------------------------

PILLAR_REPRO = {'scene': 'pillar', 'plant_hours_per_second': 0.5, 'long_step_h': 0.25,
                'end_time_h': 0.75, 'max_short_steps_per_frame': 3, 'publish_rate_hz': 20.0,
                'settle_timeout_s': 0.0}


def _meshes_by_plant_state(client, markers):
    """{(plant_time_h, short_steps of the long step): mesh} of every published frame,
    each mesh matched to its frame's diagnostics by the stamp they share."""
    states = {stamp: values for stamp, values in client.stamped_diagnostics}
    out = {}
    for k, data in enumerate(markers):
        msg, points = marker_points(data)
        values = states.get((msg.header.stamp.sec, msg.header.stamp.nanosec))
        if values is None:
            # Only the bloom, published at construction: the mesh is latched (transient
            # local), its diagnostics went out before the client subscribed.
            assert k == 0, f'mesh {k} without the diagnostics of its frame'
            values = {'plant_time_h': '0', 'short_steps': '0'}
        out[(values['plant_time_h'], values['short_steps'])] = points
    return out


def _run_to_finish(harness, name, delay_s):
    """Run a node on PILLAR_REPRO until finished; every frame of it is held up by a random
    0 to ``delay_s`` [s] before its work (a slow or loaded machine), so its frames come at
    other ROS times, and plant times of the clock, than another run's."""
    sim, client = harness(name, **PILLAR_REPRO)
    # Every mesh, not only the latest as the depth-1 topic keeps it for a viewer.
    client.all_markers = []
    client.node.create_subscription(
        Marker, f'/{name}/flower', client.all_markers.append,
        QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                   reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL), raw=True)
    rng = np.random.default_rng(7)
    frame = sim.player.frame

    def slow_frame():
        time.sleep(float(rng.uniform(0.0, delay_s)))
        return frame()
    if delay_s:
        sim.player.frame = slow_frame
    client.spin_until(lambda: client.state.get('state') == 'finished', 60.0,
                      'the fade to finish')
    # The other run's frames must not share the executor with this one's.
    client.executor.remove_node(sim)
    end = time.monotonic() + 0.3
    client.spin_until(lambda: time.monotonic() > end, 2.0, 'the last frames')
    return sim, client


def test_two_runs_publish_identical_meshes_at_identical_plant_times(harness):
    _, a = _run_to_finish(harness, 'run_a', delay_s=0.0)
    _, b = _run_to_finish(harness, 'run_b', delay_s=0.08)
    meshes_a = _meshes_by_plant_state(a, a.all_markers)
    meshes_b = _meshes_by_plant_state(b, b.all_markers)
    common = sorted(set(meshes_a) & set(meshes_b))
    # Every long step's frames: the slices and the rest state at 0.25, 0.5, 0.75 h (the
    # bloom may be gone from the depth-1 latched topic before the client reads it).
    assert {plant for plant, _ in common} >= {'0.25', '0.5', '0.75'}, common
    assert len(common) >= 8, common
    for key in common:
        np.testing.assert_array_equal(meshes_a[key], meshes_b[key], err_msg=str(key))
    # Nearly the same frames, not just some (a subscriber of the depth-1 mesh topic may
    # miss one now and then, so not necessarily all).
    assert len(common) >= 0.8 * max(len(meshes_a), len(meshes_b)), (meshes_a.keys(),
                                                                     meshes_b.keys())
    # The delays did change the timing: the runs published different numbers of frames
    # or at different lags.
    lags_a = [d['plant_lag_h'] for d in a.diagnostics]
    lags_b = [d['plant_lag_h'] for d in b.diagnostics]
    assert lags_a != lags_b


def test_lag_behind_the_plant_clock_on_diagnostics(harness):
    sim, client = harness(scene='pillar', plant_hours_per_second=2.0, long_step_h=0.25,
                          end_time_h=1.0, max_short_steps_per_frame=1)
    # One Newton iteration a frame (a long step takes 10-20) is far too little for 2 h/s:
    # the mesh falls behind the clock.
    client.spin_until(lambda: float(client.state.get('plant_lag_h', 0)) > 0.3, 20.0,
                      'a lag behind the plant clock')
    lag = float(client.state['plant_lag_h'])
    assert lag == pytest.approx(sim.player.lag_h, abs=0.2)
    assert float(client.state['plant_time_h']) < 1.0
    # Plant time stops at end_time_h: the mesh catches up and the lag goes to 0.
    assert client.set(max_short_steps_per_frame=5000)[0].successful
    client.spin_until(lambda: client.state.get('state') == 'finished', 30.0, 'finished')
    assert float(client.state['plant_lag_h']) == 0.0
    assert client.plant_time() == pytest.approx(1.0)


# ----- services -----------------------------------------------------------------------

def test_pause_step_reset(harness):
    sim, client = harness(scene='pillar', plant_hours_per_second=0.5, long_step_h=0.25)
    client.spin_until(lambda: client.plant_time() > 0.2, 10.0, 'plant time to advance')

    # ~/step is refused while running.
    response = client.trigger(client.step)
    assert not response.success and 'paused' in response.message

    # Pause stops plant time.
    assert client.set_paused(True).success
    client.spin_until(lambda: client.state['state'] == 'paused', 5.0, 'paused')
    paused_at = sim.simulation.plant_time_h
    t_end = time.monotonic() + 0.5
    client.spin_until(lambda: time.monotonic() > t_end, 2.0, 'half a second')
    assert sim.simulation.plant_time_h == paused_at
    assert client.plant_time() == pytest.approx(paused_at, rel=1e-5)

    # Step: exactly one long step of long_step_h.
    response = client.trigger(client.step)
    assert response.success, response.message
    assert sim.simulation.plant_time_h == pytest.approx(paused_at + 0.25, abs=1e-12)
    client.spin_until(lambda: client.plant_time() == pytest.approx(paused_at + 0.25, rel=1e-5),
                      5.0, 'the step on /diagnostics')
    assert client.state['state'] == 'paused'

    # Reset: back to the bloom, the mesh is the bloom's.
    n = len(client.markers)
    response = client.trigger(client.reset)
    assert response.success, response.message
    # Answered at once; the stepper resets at its next iteration boundary (a frame still
    # settling the step may go out first) and publishes the bloom's frame.
    client.spin_until(lambda: len(client.markers) > n and client.plant_time() == 0.0, 5.0,
                      'the bloom frame')
    client.executor.spin_once(timeout_sec=0.05)
    assert sim.simulation.plant_time_h == 0.0
    # The bloom itself (the first mesh this client received may already be a frame into
    # the fade: one Newton iteration moves nodes up to 2 mm).
    bloom = marker_encoding.triangle_list_points(sim.simulation.bloom_positions,
                                                 sim.simulation.topology.triangles)
    _, again = marker_points(client.markers[-1])
    np.testing.assert_array_equal(again, bloom.reshape(-1, 3))

    # Resume: plant time runs again, and the fade ends at end_time_h.
    assert client.set(end_time_h=0.3)[0].successful
    assert client.set_paused(False).success
    client.spin_until(lambda: client.state.get('state') == 'finished', 20.0, 'finished')
    assert client.plant_time() == pytest.approx(0.3)


def test_start_bud_set_through_the_parameter_service_plays_the_day_after_reset(harness):
    """ros2 param set start bud, then ~/reset: plant time starts at the closed bud, the
    diagnostics show the opening, then full bloom and the fade, to end_time_h."""
    sim, client = harness(scene='pillar', start_paused=True, plant_hours_per_second=1.0,
                          max_short_steps_per_frame=50, end_time_h=0.5)
    assert sim.simulation.plant_time_h == 0.0
    for result in client.set(start='bud', bloom_duration_h=0.5):
        assert result.successful, result.reason
    client.spin_until(lambda: 'start' in client.state.get('pending_on_reset', ''), 5.0,
                      'start pending')
    response = client.trigger(client.reset, timeout=START_TIMEOUT_S)   # rebuilds the scene
    assert response.success and 'start' in response.message, response.message
    client.spin_until(lambda: client.state.get('phase') == 'opening', 5.0, 'the bud')
    assert client.plant_time() == pytest.approx(-0.5)
    bud_marker, _ = marker_points(client.markers[-1])
    # The opening's long step is live, like long_step_h.
    assert client.set(opening_long_step_h=0.25)[0].successful
    wait_applied(client, sim, opening_long_step_h=0.25)
    n = len(client.diagnostics)
    assert client.set_paused(False).success
    client.spin_until(lambda: client.state.get('state') == 'finished', 30.0, 'finished')
    assert client.plant_time() == pytest.approx(0.5)
    seen = client.diagnostics[n:]
    plant = [float(d['plant_time_h']) for d in seen]
    assert plant == sorted(plant) and plant[0] < 0.0
    assert {h for h in plant if h < 0.0} == {-0.5, -0.25}    # the opening's long steps
    phases = [d['phase'] for d in seen]
    assert phases.index('fading') > 0 and 'opening' not in phases[phases.index('fading'):]
    # The bud is the red-purple end of the colour scale, every vertex alike; the fade
    # then colours each node by its own wilting.
    bud = {(c.r, c.g, c.b) for c in bud_marker.colors}
    assert bud == {tuple(float(v) for v in np.float32(marker_encoding.WILT_PINK))}, bud
    faded, _ = marker_points(client.markers[-1])
    assert len({(c.r, c.g, c.b) for c in faded.colors}) > 10


def test_solver_switches_to_the_paper_dynamics_while_running(harness):
    """A paused node takes solver 'dynamics' (the paper's short steps) and its stopping
    rule live; an unknown solver is refused naming the two; the next ~/step relaxes by
    the paper's method to delta_x."""
    sim, client = harness(scene='pillar', plant_hours_per_second=0.5, long_step_h=0.25,
                          max_short_steps_per_frame=2000)
    assert client.set_paused(True).success
    client.spin_until(lambda: client.state.get('state') == 'paused', 5.0, 'paused')
    paused_at = sim.simulation.plant_time_h
    results = client.set(solver='dynamics', delta_x_m=1e-5)
    assert all(r.successful for r in results), [r.reason for r in results]
    refused = client.set(solver='verlet')[0]
    assert not refused.successful and 'dynamics, newton' in refused.reason
    assert client.get('solver').string_value == 'dynamics'
    # The step runs the solver in the call: on a fresh clone its kernels compile first.
    response = client.trigger(client.step, timeout=START_TIMEOUT_S)
    assert response.success, response.message
    client.spin_until(lambda: client.state.get('solver') == 'dynamics'
                      and client.state.get('settled') == 'true'
                      and client.plant_time() == pytest.approx(paused_at + 0.25, rel=1e-5),
                      20.0, 'a dynamics long step at rest')
    assert sim.simulation.config.solver == 'dynamics'


# ----- the process ----------------------------------------------------------------------

def _wait_running(client, proc, timeout=START_TIMEOUT_S):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f'simulator exited early ({proc.returncode}):\n{err}')
        client.executor.spin_once(timeout_sec=0.05)
        if client.state.get('state') == 'running' and client.plant_time() > 0 \
                and int(client.state.get('short_steps_last_frame', 0)) > 0:
            return
    pytest.fail('the simulator did not start stepping in time')


def test_answers_within_100_ms_while_stepping(ros_env, client_context):
    """The live preset (the paper's dynamics, 25 short steps a frame, ~40 ms): every
    parameter set and service call is answered while the stepper works (the default
    Newton flower's latency is bench/steering.py's)."""
    context, executor = client_context
    proc = start(ros_env, 'asagao_ros.simulator_node', '--params-file', 'params/live.yaml')
    try:
        client = Client(context, executor)
        _wait_running(client, proc)
        client.wait_for_services()
        param_s, service_s = [], []
        for i in range(12):
            # Each while the flower is being stepped (the fade runs for a minute).
            begin = time.perf_counter()
            result, = client.set(gamma_inner=0.6 if i % 2 else 0.7)
            param_s.append(time.perf_counter() - begin)
            assert result.successful, result.reason
            begin = time.perf_counter()
            response = client.trigger(client.step)     # refused: not paused
            service_s.append(time.perf_counter() - begin)
            assert not response.success
            time.sleep(0.037)   # land at different phases of the frame
        frames = [float(d['wall_per_frame_s']) for d in client.diagnostics[-30:]]
        print('\nparam', [round(v * 1e3) for v in param_s], 'service',
              [round(v * 1e3) for v in service_s], 'frames', [round(v * 1e3) for v in frames])
        assert client.state['state'] == 'running'
        print(f'\nparameter set: median {statistics.median(param_s) * 1e3:.1f} ms, '
              f'max {max(param_s) * 1e3:.1f} ms; service call: median '
              f'{statistics.median(service_s) * 1e3:.1f} ms, max {max(service_s) * 1e3:.1f} '
              f'ms; frame wall median {statistics.median(frames) * 1e3:.1f} ms')
        # Within 100 ms. The two cores are shared with whatever else runs (other test
        # sessions), so one sample in twelve may be delayed by the OS; the rest may not.
        for samples in (param_s, service_s):
            assert sorted(samples)[-2] < 0.1, samples
            assert statistics.median(samples) < 0.1, samples
    finally:
        kill(proc)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signal_ends_with_exit_0_and_no_traceback(ros_env, client_context, sig):
    context, executor = client_context
    # An integer for a double at start-up is accepted as well (publish_rate_hz:=20).
    proc = start(ros_env, 'asagao_ros.simulator_node', '-p', 'scene:=pillar',
                 '-p', 'publish_rate_hz:=20')
    try:
        client = Client(context, executor)
        _wait_running(client, proc)
        code, out, err = stop(proc, sig)
        assert code == 0, err
        assert 'Traceback' not in err + out, err
    finally:
        kill(proc)


def test_bad_start_up_value_is_one_line_and_exit_2(ros_env):
    proc = start(ros_env, 'asagao_ros.simulator_node', '-p', 'scene:=pillar',
                 '-p', 'tau_s:=0.001')
    try:
        out, err = proc.communicate(timeout=START_TIMEOUT_S)
        assert proc.returncode == 2, err
        assert 'asagao_sim: error: tau_s' in err and 'unstable' in err, err
        assert 'Traceback' not in err
    finally:
        kill(proc)


def test_a_bloom_that_passes_through_itself_is_refused_at_start_naming_its_shape(ros_env):
    """membrane_columns 0 spans each membrane straight through the pillars' sides: the node
    does not start a flower that crosses itself, and says which shape parameters make it."""
    proc = start(ros_env, 'asagao_ros.simulator_node', '-p', 'membrane_columns:=0')
    try:
        out, err = proc.communicate(timeout=START_TIMEOUT_S)
        assert proc.returncode == 2, err
        assert 'asagao_sim: error: the bloom passes through itself' in err, err
        assert 'membrane_columns' in err and 'Traceback' not in err
    finally:
        kill(proc)


# ----- run_all --------------------------------------------------------------------------

def _read_mcap(path):
    """({topic: Channel}, {topic: message count}) from a closed MCAP file."""
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        summary = make_reader(f).get_summary()
    channels = summary.channels
    topics = {c.topic: c for c in channels.values()}
    counts = {c.topic: summary.statistics.channel_message_counts.get(cid, 0)
              for cid, c in channels.items()}
    return topics, counts


def _read_lines(stream, lines):
    for line in stream:
        lines.append(line)


# run_all's bridge on ports the system picks, so a `make run` on this machine (8765, 8766)
# and these tests never meet.
ANY_FOXGLOVE_PORTS = ('--foxglove-port', '0', '--foxglove-legacy-port', '0')


@pytest.mark.slow
def test_run_all_records_and_stops_on_sigint(ros_env, tmp_path):
    output = tmp_path / 'run.mcap'
    proc = start(ros_env, 'asagao_ros.run_all',
                 args=('--params-file', 'params/pillar.yaml', '--output', str(output),
                       *ANY_FOXGLOVE_PORTS))
    out, err = [], []
    readers = [threading.Thread(target=_read_lines, args=(proc.stdout, out), daemon=True),
               threading.Thread(target=_read_lines, args=(proc.stderr, err), daemon=True)]
    for reader in readers:
        reader.start()
    try:
        # Wait until the recorder records the flower and the fade runs for a while.
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline and proc.poll() is None \
                and not any('recording /asagao/flower' in line for line in err):
            time.sleep(0.1)
        assert proc.poll() is None, ''.join(err)
        time.sleep(2.0)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=40.0)
        for reader in readers:
            reader.join(timeout=5.0)
        text = ''.join(out + err)
        assert proc.returncode == 0, text
        assert 'Traceback' not in text, text
        assert f'recording to {output}' in ''.join(out)
        topics, counts = _read_mcap(output)
        assert topics['/asagao/flower'].message_encoding == 'cdr'
        # The simulator held the bloom until the recorder subscribed: ~2 s at 10 Hz.
        assert counts['/asagao/flower'] >= 10 and counts['/diagnostics'] >= 10, counts
    finally:
        kill(proc)


@pytest.mark.slow
def test_run_all_ends_by_itself_when_the_fade_finishes(ros_env, tmp_path):
    output = tmp_path / 'fade.mcap'
    # A short fade (0.5 h of plant time in 1 s) ends before any contact, so it settles fast.
    proc = start(ros_env, 'asagao_ros.run_all',
                 args=('--params-file', 'params/pillar.yaml', '--output', str(output),
                       '--param', 'plant_hours_per_second:=0.5', '--param', 'end_time_h:=0.5',
                       *ANY_FOXGLOVE_PORTS))
    try:
        out, err = proc.communicate(timeout=90.0)
        assert proc.returncode == 0, err
        assert 'the fade is finished' in out + err, out + err
        topics, counts = _read_mcap(output)
        assert counts['/asagao/flower'] >= 5, counts
    finally:
        kill(proc)


@pytest.mark.slow
def test_run_all_plays_a_garden_one_node_per_flower(ros_env, tmp_path):
    """params/garden.yaml names three nodes: run_all starts one simulator each, every
    flower on its own topic at its own base position in the one frame, all recorded, and
    the run ends when every fade is finished."""
    import yaml
    from mcap.reader import make_reader
    output = tmp_path / 'garden.mcap'
    with open(os.path.join(REPO, 'params', 'garden.yaml'), encoding='utf-8') as f:
        garden = yaml.safe_load(f)
    expected = {f'/{name.strip("/")}/flower': section['ros__parameters']
                for name, section in garden.items() if name != '/**'}
    assert len(expected) == 3
    proc = start(ros_env, 'asagao_ros.run_all',
                 args=('--params-file', 'params/garden.yaml', '--output', str(output),
                       '--param', 'plant_hours_per_second:=0.5', '--param', 'end_time_h:=0.5',
                       *ANY_FOXGLOVE_PORTS))
    try:
        out, err = proc.communicate(timeout=150.0)
        assert proc.returncode == 0, err
        assert 'the fade is finished' in out + err, out + err
        last = {}
        with open(output, 'rb') as f:
            for _, channel, message in make_reader(f).iter_messages(topics=list(expected)):
                last[channel.topic] = deserialize_message(message.data, Marker)
        assert set(last) == set(expected)
        for topic, values in expected.items():
            marker = last[topic]
            assert marker.header.frame_id == 'garden'
            position = (marker.pose.position.x, marker.pose.position.y,
                        marker.pose.position.z)
            assert position == pytest.approx(tuple(values['position_m']))
            assert len(marker.points) == 3 * 2500
    finally:
        kill(proc)
