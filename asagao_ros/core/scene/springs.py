"""The springs' forces and energy (paper 2.4 (3)): Hooke springs between nodes, and
gravity. Shared by both solvers and the descriptors.

Structure-of-arrays throughout: positions ``x`` [node_count, 3] m, springs as
``spring_i``/``spring_j`` int32, ``spring_k`` N/m, ``spring_rest`` m. Every tunable is
an argument: Numba freezes module globals at compile time, so a global would silently
ignore a change made at run time.
"""
import math

import numpy as np
from numba import njit

from ..geometry.vector import add_row, subtract_row


@njit(cache=True, inline='always')
def spring_vector(x, i, j):
    """(dx, dy, dz, length): the spring from node j to node i, x_i - x_j [m], and its
    length [m]. Every spring loop of the core starts here (the forces, the energy, the
    rest-state solver's Hessian, the tau bound's stiffness product)."""
    dx = x[i, 0] - x[j, 0]
    dy = x[i, 1] - x[j, 1]
    dz = x[i, 2] - x[j, 2]
    return dx, dy, dz, math.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True, fastmath=False)
def spring_forces(x, spring_i, spring_j, spring_k, spring_rest, gravity_force, force):
    """Sum spring forces and gravity into ``force`` [node_count, 3] N (overwritten).

    f_ij = -k (|x_i - x_j| - L0) (x_i - x_j)/|x_i - x_j| on node i: the paper prints it
    without the minus sign; with it a stretched spring pulls i toward j.
    ``gravity_force`` [node_count, 3] N is m_i g.
    """
    force[:, :] = gravity_force
    for s in range(spring_i.shape[0]):
        i = spring_i[s]
        j = spring_j[s]
        dx, dy, dz, length = spring_vector(x, i, j)
        if length <= 0.0:
            continue
        scale = -spring_k[s] * (length - spring_rest[s]) / length
        fx = scale * dx
        fy = scale * dy
        fz = scale * dz
        add_row(force, i, fx, fy, fz)
        subtract_row(force, j, fx, fy, fz)


@njit(cache=True)
def spring_energy(x, spring_i, spring_j, spring_k, spring_rest):
    """Elastic energy sum 1/2 k (|x_i - x_j| - L0)^2 [J]."""
    e = 0.0
    for s in range(spring_i.shape[0]):
        _, _, _, length = spring_vector(x, spring_i[s], spring_j[s])
        stretch = length - spring_rest[s]
        e += 0.5 * spring_k[s] * stretch * stretch
    return e
