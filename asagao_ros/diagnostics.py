"""The simulator's state as one ``diagnostic_msgs/DiagnosticStatus`` (live and offline).

Keys are the parameter names where they are one (``gamma_inner``, ``gamma_outer``), so a
Foxglove plot of ``/diagnostics`` and ``/parameter_events`` line up. The flower's shape
descriptors (:mod:`asagao_ros.core.descriptors`) are among them, recomputed only when the
positions or rest lengths changed since the last status of that state.
"""
import math
import weakref

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from asagao_ros.core import descriptors

RUNNING, PAUSED, FINISHED = 'running', 'paused', 'finished'
# Not stepping yet: holding the bloom until ~/flower has a subscriber (wait_for_subscriber_s).
WAITING = 'waiting'
# The model diverged (non-finite positions); stepping stopped until ~/reset.
DIVERGED = 'diverged'


def status_values(sim, report, *, state, wall_per_frame_s, realtime_factor,
                  penetrations=None, lag_h=0.0, extra=()):
    """Ordered (key, text) pairs of the simulator's state.

    ``sim`` is a :class:`asagao_ros.core.Simulation`, ``report`` its last
    :class:`LongStepReport` (or None before the first step). ``penetrations`` is the
    independent count of nodes inside the petal (``Simulation.penetrations()``, costly, so
    the caller decides how often); without it the report's face crossings are shown.
    ``lag_h`` [h] is how far the plant time shown is behind the target plant time (the
    live node's plant clock; :class:`asagao_ros.core.player.Player.lag_h`), key
    ``plant_lag_h``. ``extra`` is appended as further (key, text) pairs.
    """
    fi, fo, _ = sim.contraction()
    cfg = sim.config
    return [
        ('state', state),
        ('plant_time_h', f'{sim.plant_time_h:.6g}'),
        ('phase', sim.phase),
        ('plant_lag_h', f'{lag_h:.6g}'),
        ('gamma_inner', f'{cfg.gamma_inner:.6g}'),
        ('gamma_outer', f'{cfg.gamma_outer:.6g}'),
        ('contraction_inner', f'{1.0 - fi:.6g}'),
        ('contraction_outer', f'{1.0 - fo:.6g}'),
        ('short_steps', str(report.short_steps if report else 0)),
        ('settled', str(bool(report.settled) if report else True).lower()),
        ('solver', cfg.solver),
        ('residual_n', f'{report.residual_n:.3g}' if report else 'nan'),
        ('contacts', str(report.contacts if report else 0)),
        ('penetrations', str(penetrations if penetrations is not None
                             else (report.crossings if report else 0))),
    ] + shape_values(sim) + [
        ('wall_per_frame_s', f'{wall_per_frame_s:.6g}'),
        ('realtime_factor', f'{realtime_factor:.6g}'),
    ] + [(str(k), str(v)) for k, v in extra]


# Per State: (positions, rest lengths, values) of its last shape_values.
_SHAPES = weakref.WeakKeyDictionary()


def _text(value):
    return 'nan' if value is None or not math.isfinite(value) else f'{value:.6g}'


def shape_values(sim):
    """The scalar shape descriptors of ``sim`` (a :class:`asagao_ros.core.Simulation`) as
    (key, text) pairs: ``aperture`` [-] (nan for one pillar), ``diameter_m`` [m],
    ``height_m`` [m], ``tip_curl_max_deg`` and ``tip_curl_min_deg`` [deg] (the most and
    least curled pillar), ``energy_j`` [J] (:func:`asagao_ros.core.descriptors.describe`).
    About 1.5 ms for the flower; reused while the state's positions and rest lengths stay
    the same (an idle or paused frame). A view without a State (a replay frame between
    two rest states, :class:`asagao_ros.render` ``_At``) is described at its own
    ``positions``; it has no rest lengths of its own, so its energy is nan."""
    state = getattr(sim, 'state', None)
    if state is None:
        return _shape_pairs(descriptors.describe(sim.model, sim.positions))
    last = _SHAPES.get(state)
    if last is not None and np.array_equal(last[0], state.positions) \
            and np.array_equal(last[1], state.spring_rest):
        return last[2]
    values = _shape_pairs(descriptors.describe(sim.model, state))
    _SHAPES[state] = (state.positions.copy(), state.spring_rest.copy(), values)
    return values


def _shape_pairs(got):
    curls = got['tip_curl_deg']
    return [('aperture', _text(got['aperture'])),
            ('diameter_m', _text(got['diameter_m'])),
            ('height_m', _text(got['height_m'])),
            ('tip_curl_max_deg', _text(curls[-1])),
            ('tip_curl_min_deg', _text(curls[0])),
            ('energy_j', _text(got['energy_j']))]


def build_diagnostic_array(*, node_name, values, stamp_sec, stamp_nanosec, level=None):
    """A DiagnosticArray with one status named after the node, hardware_id 'asagao'.

    ``level`` defaults to OK, or ERROR when the state is diverged.
    """
    msg = DiagnosticArray()
    msg.header.stamp.sec = int(stamp_sec)
    msg.header.stamp.nanosec = int(stamp_nanosec)
    status = DiagnosticStatus()
    state = dict(values).get('state', RUNNING)
    if level is None:
        level = DiagnosticStatus.ERROR if state == DIVERGED else DiagnosticStatus.OK
    status.level = level
    status.name = node_name
    status.hardware_id = 'asagao'
    status.message = state
    status.values = [KeyValue(key=k, value=v) for k, v in values]
    msg.status = [status]
    return msg
