"""A Foxglove setParameters through the bridge, in process: one round trip to the node.

The simulator node and the bridge's ROS side (:class:`FoxgloveBridge`, what both WebSocket
servers call for a client's getParameters / setParameters) share one private Context; an
executor thread completes the bridge's calls, as ``asagao_foxglove`` spins it. The
bridge's parameter client is counted: how many requests reach the node per set.
"""
import threading
import time

import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from asagao_ros import foxglove_bridge, simulator_node

NODE = '/asagao'
START_TIMEOUT_S = 60.0


@pytest.fixture
def bridged(ros_context):
    """(simulator node, bridge, requests): ``requests`` lists the parameter service calls
    the bridge made to the node, by name."""
    sim = simulator_node.AsagaoSimulator(
        'asagao', context=ros_context, parameter_overrides=[
            Parameter('scene', value='pillar'), Parameter('start_paused', value=True)])
    bridge = foxglove_bridge.FoxgloveBridge(context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(sim)
    executor.add_node(bridge)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.02)
    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    client = bridge._param_clients[NODE]
    deadline = time.monotonic() + START_TIMEOUT_S
    while not client.services_are_ready() and time.monotonic() < deadline:
        time.sleep(0.05)
    requests = []
    for name in ('get_parameters', 'set_parameters', 'list_parameters'):
        method = getattr(client, name)
        setattr(client, name, lambda *args, method=method, name=name, **kwargs:
                (requests.append(name), method(*args, **kwargs))[1])
    try:
        yield sim, bridge, requests
    finally:
        stop.set()
        spinner.join(timeout=5.0)
        for node in (sim, bridge):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()


def _wait(predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    pytest.fail(f'timed out after {timeout} s waiting for {what}')


def test_a_set_is_one_round_trip_to_the_node(bridged):
    sim, bridge, requests = bridged
    name = f'{NODE}.gamma_inner'
    # A viewer reads the parameters when it connects.
    listed = dict((n, v) for n, v, _ in bridge.get_parameters([name, f'{NODE}.tau_s']))
    assert listed[name] == 0.7
    del requests[:]
    values, refusals = bridge.set_parameters([(name, 0.5, 'float64')])
    assert refusals == [] and values == [(name, 0.5, 'float64')]
    assert requests == ['set_parameters']
    _wait(lambda: sim.simulation.config.gamma_inner == 0.5, 5.0, 'gamma_inner applied')
    # Refused: still one request, the reply holds the value that stays, with the reason.
    del requests[:]
    values, refusals = bridge.set_parameters([(name, 2.0, 'float64')])
    assert requests == ['set_parameters']
    assert values == [(name, 0.5, 'float64')]
    assert len(refusals) == 1 and '0.95' in refusals[0], refusals
    # A whole number for a double (JSON cannot tell): the bridge knows the type.
    del requests[:]
    values, refusals = bridge.set_parameters([(name, 0, None)])
    assert refusals == [] and values == [(name, 0.0, 'float64')]
    assert requests == ['set_parameters']
    assert sim.get_parameter('gamma_inner').value == 0.0


def test_a_set_before_any_read_fetches_only_what_it_has_not_seen(bridged):
    sim, bridge, requests = bridged
    name = f'{NODE}.gamma_outer'
    values, refusals = bridge.set_parameters([(name, 0.1, 'float64')])
    assert refusals == [] and values == [(name, 0.1, 'float64')]
    assert requests == ['get_parameters', 'set_parameters']
    del requests[:]
    values, refusals = bridge.set_parameters([(name, 0.2, 'float64')])
    assert requests == ['set_parameters'] and values == [(name, 0.2, 'float64')]
    _wait(lambda: sim.simulation.config.gamma_outer == 0.2, 5.0, 'gamma_outer applied')
