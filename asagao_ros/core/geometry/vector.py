"""Rows of [n, 3] arrays as 3-vectors: the scatter every force loop ends with."""
from numba import njit


@njit(cache=True, inline='always')
def add_row(out, i, vx, vy, vz):
    """out[i] += (vx, vy, vz)."""
    out[i, 0] += vx
    out[i, 1] += vy
    out[i, 2] += vz


@njit(cache=True, inline='always')
def subtract_row(out, i, vx, vy, vz):
    """out[i] -= (vx, vy, vz)."""
    out[i, 0] -= vx
    out[i, 1] -= vy
    out[i, 2] -= vz
