"""The exact exponential integrator of one short step (paper 2.4 (4)): m dv/dt = F - c v
with F held constant over the step.

Positions ``x`` [node_count, 3] m, velocities ``v`` [node_count, 3] m/s.
"""
import math

import numpy as np
from numba import njit


def integrator_coefficients(node_mass, damping_c, tau):
    """Per-node coefficients of the exact step for constant F over ``tau`` [s].

    With e = exp(-c tau / m):
        v = F/c + (v_p - F/c) e                                 (paper (3), typo corrected)
        x = x_p + (v_p - F/c)(m/c)(1 - e) + (F/c) tau           (paper (4))
    i.e. x = x_p + v_p * drift + F * gain and v = v_p * e + F * vgain.
    Returns ``(e, drift, gain, vgain)``, each [node_count].
    """
    m = np.asarray(node_mass, dtype=np.float64)
    c = float(damping_c)
    e = np.exp(-c * tau / m)
    drift = (m / c) * (1.0 - e)
    gain = tau / c - (m / (c * c)) * (1.0 - e)
    vgain = (1.0 - e) / c
    return e, drift, gain, vgain


@njit(cache=True)
def integrate(x, v, force, free_nodes, decay, drift, gain, vgain):
    """Advance the free nodes one short step in place; return the largest displacement [m]."""
    largest = 0.0
    for n in range(free_nodes.shape[0]):
        i = free_nodes[n]
        moved2 = 0.0
        for d in range(3):
            dx = v[i, d] * drift[i] + force[i, d] * gain[i]
            v[i, d] = v[i, d] * decay[i] + force[i, d] * vgain[i]
            x[i, d] += dx
            moved2 += dx * dx
        if moved2 > largest:
            largest = moved2
    return math.sqrt(largest)
