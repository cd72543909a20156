"""How long a short step may be: the exponential integrator's stability bound.

Linearised about a state, each vibration mode of the network obeys m x'' + c x' = -lam x
with lam an eigenvalue of the stiffness matrix K = -dF/dx (fixed nodes removed). One step
of the exact update for constant F maps (x, v) through a 2x2 matrix; the step is stable
while that matrix's spectral radius stays <= 1. ``lam_max`` comes from power iteration on
K, where each spring contributes k [n n^T + t (I - n n^T)] with t = max(0, 1 - L0/l) its
tension ratio. To cover the whole fade, the tension ratio is evaluated with every rest
length at its limit contraction (1 - gamma) while the nodes still sit at the bloom: the
most tension the contraction can put into the network before anything moves.

With the paper's values in SI units (k_max 500 N/m, m 5e-6 kg, alpha 20, so c = 1 N s/m)
the bound is below the paper's tau = 1 ms; see ``stable_tau`` and the README.
"""
import math

import numpy as np
from numba import njit

from ..scene.springs import spring_vector


@njit(cache=True)
def _stiffness_times(x, spring_i, spring_j, spring_k, spring_rest, free_mask, vec, out):
    out[:, :] = 0.0
    for s in range(spring_i.shape[0]):
        i = spring_i[s]
        j = spring_j[s]
        # n = (x_i - x_j) / l: k [n n^T + t (I - n n^T)] r is even in n, bit for bit.
        dx, dy, dz, length = spring_vector(x, i, j)
        if length <= 0.0:
            continue
        nx, ny, nz = dx / length, dy / length, dz / length
        tension = max(0.0, 1.0 - spring_rest[s] / length)
        k = spring_k[s]
        rx = (vec[i, 0] if free_mask[i] else 0.0) - (vec[j, 0] if free_mask[j] else 0.0)
        ry = (vec[i, 1] if free_mask[i] else 0.0) - (vec[j, 1] if free_mask[j] else 0.0)
        rz = (vec[i, 2] if free_mask[i] else 0.0) - (vec[j, 2] if free_mask[j] else 0.0)
        rn = rx * nx + ry * ny + rz * nz
        # k [n n^T + t (I - n n^T)] r
        fx = k * (rn * nx + tension * (rx - rn * nx))
        fy = k * (rn * ny + tension * (ry - rn * ny))
        fz = k * (rn * nz + tension * (rz - rn * nz))
        if free_mask[i]:
            out[i, 0] += fx
            out[i, 1] += fy
            out[i, 2] += fz
        if free_mask[j]:
            out[j, 0] -= fx
            out[j, 1] -= fy
            out[j, 2] -= fz


def largest_stiffness_eigenvalue(x, spring_i, spring_j, spring_k, spring_rest, free_mask,
                                 *, iterations=200, seed=7):
    """Largest eigenvalue [N/m] of the stiffness matrix at positions ``x``, by power iteration.

    The estimate is raised by 2 % to cover the power iteration's shortfall.
    """
    rng = np.random.default_rng(seed)
    vec = rng.standard_normal(x.shape)
    vec[~free_mask] = 0.0
    # The whole loop in Numba: in Python its per-iteration overhead was most of the
    # ~100 ms that every gamma change spends validating the new limit (flower).
    return 1.02 * _power_iteration(x, spring_i, spring_j, spring_k, spring_rest, free_mask,
                                   vec, iterations)


@njit(cache=True)
def _power_iteration(x, spring_i, spring_j, spring_k, spring_rest, free_mask, vec,
                     iterations):
    out = np.zeros_like(vec)
    lam = 0.0
    for _ in range(iterations):
        norm = math.sqrt(np.sum(vec * vec))
        if norm == 0.0:
            return 0.0
        vec /= norm
        _stiffness_times(x, spring_i, spring_j, spring_k, spring_rest, free_mask, vec, out)
        lam = np.sum(vec * out)
        vec, out = out, vec
    return lam


def amplification_radius(lam, tau, mass, damping_c):
    """Spectral radius of one exact step for a mode of stiffness ``lam`` [N/m]."""
    e = math.exp(-damping_c * tau / mass)
    drift = (mass / damping_c) * (1.0 - e)
    gain = tau / damping_c - (mass / damping_c ** 2) * (1.0 - e)
    vgain = (1.0 - e) / damping_c
    matrix = np.array([[1.0 - lam * gain, drift], [-lam * vgain, e]])
    return float(max(abs(np.linalg.eigvals(matrix))))


def stable_tau(lam, mass, damping_c, *, upper=1.0):
    """Largest tau [s] with a non-growing step for stiffness ``lam`` [N/m] (bisection)."""
    if lam <= 0.0:
        return upper
    lo, hi = 0.0, upper
    if amplification_radius(lam, hi, mass, damping_c) <= 1.0:
        return upper
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if amplification_radius(lam, mid, mass, damping_c) <= 1.0 + 1e-12:
            lo = mid
        else:
            hi = mid
    return lo
