"""Shared test set-up: DDS stays on loopback, and every ROS test gets its own domain.

Each test that touches ROS takes the ``ros_context`` fixture: a private rclpy Context
initialised on a domain id of its own, so tests never see each other's nodes, and
never anything off this machine.
"""
import itertools
import os

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', '61')

# Domain ids 100..199 for in-process contexts, 200..229 for subprocesses; the base one
# (from .ci/run or the Makefile) is never reused by a test.
_context_domains = itertools.cycle(range(100, 200))


def pytest_configure(config):
    config.addinivalue_line(
        'markers', 'slow: a whole fade, a subprocess per case or a hypothesis sweep; '
        '`make test-fast` (pytest -m "not slow") leaves them out of the edit loop')

_process_domains = itertools.cycle(range(200, 230))


@pytest.fixture
def ros_domain_id():
    """A fresh ROS_DOMAIN_ID for a subprocess (its env must also carry LOCALHOST)."""
    return next(_process_domains)


@pytest.fixture
def ros_env(ros_domain_id):
    """Environment for a ROS subprocess: loopback discovery and its own domain."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(ros_domain_id)
    env['PYTHONUNBUFFERED'] = '1'
    return env


@pytest.fixture
def ros_context():
    """A private, initialised rclpy Context on its own domain; shut down afterwards."""
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context, domain_id=next(_context_domains))
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


# Runs a node's module as ``python -m`` would, with rclpy's teardown made to hang (the
# bridge's shutdown hung once in CI); the stack dump then names ``stalled_teardown``.
_STALLED_TEARDOWN = '''
import runpy, sys, time
import rclpy
def stalled_teardown(*args, **kwargs):
    time.sleep(600)
rclpy.try_shutdown = stalled_teardown
runpy.run_module(sys.argv.pop(1), run_name='__main__', alter_sys=True)
'''


@pytest.fixture
def stalled_teardown_cmd():
    """``cmd(module, *args)``: the command line that runs ``module`` with a hanging
    ``rclpy.try_shutdown``."""
    import sys

    def cmd(module, *args):
        return [sys.executable, '-c', _STALLED_TEARDOWN, module, *map(str, args)]
    return cmd
