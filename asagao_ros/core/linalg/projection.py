"""PSD projections of the barriers' 12 x 12 Hessian blocks (Newton's second rung).

A block of a contact pair or a cell tetrahedron couples four nodes. Its energy depends
only on where the nodes are relative to each other (a distance, a volume), so the block
has the three translations in its null space and lives in the 9-dimensional space of
relative positions. Both projections below work there:

- :func:`project_pair_blocks` (contact pairs): an eigendecomposition of the 9 x 9 block
  in orthonormal relative coordinates, negative eigenvalues set to 0.
- :func:`project_volume_blocks` (cell tets): no general eigensolver. A tet's barrier
  b(V / V0) has the Hessian b'' g g^T + b' grad^2 V, V = c det(Y) with Y [3, 3] the
  relative positions in orthonormal coordinates, and the eigenvectors of that are known
  from the SVD Y = U S W^T (Smith, de Goes and Kim, "Analytic Eigensystems for
  Isotropic Distortion Energies", ACM TOG 2019, the eigensystem of I3 = det F): six
  "twist" and "flip" modes (u_k w_j^T -/+ u_j w_k^T) / sqrt(2), each an eigenvector on
  its own, and the three "scaling" modes u_i w_i^T, which span an invariant 3 x 3 block
  (g lies in it). The eigenvalues are read off the block itself (its Rayleigh quotients
  on those modes), so the projection needs only two 3 x 3 symmetric eigenproblems.

Both give the block's own eigen-projection. Measured on the flower's first three long
steps against a 12 x 12 LAPACK ``eigh``: 3,232 tet blocks 2.6e-14 of the block's largest
entry apart, 9 us against 57 us a block (a 12 x 12 ``eigh`` here costs 30-60 us in NumPy
or Numba alike, most of it not arithmetic); 594 pair blocks 6e-9 apart, 28-32 us, the
difference being the round-off of a central-difference block in its translations, which
the 9 x 9 form drops.
"""
import math

import numpy as np
from numba import njit

# Orthonormal coordinates of four nodes' relative positions: rows orthogonal to
# (1, 1, 1, 1) and to each other (Helmert's basis); y_k = sum_n HELMERT[k, n] x_n.
HELMERT = np.array([[-1.0, 1.0, 0.0, 0.0],
                    [-1.0, -1.0, 2.0, 0.0],
                    [-1.0, -1.0, -1.0, 3.0]]) / np.sqrt([[2.0], [6.0], [12.0]])
_SQRT_HALF = math.sqrt(0.5)


@njit(cache=True)
def sym3_eigh(a, w, v):
    """Eigenvalues ``w`` [3] and eigenvectors (the columns of ``v`` [3, 3]) of the
    symmetric 3 x 3 matrix ``a`` (not modified), by cyclic Jacobi rotations; unsorted."""
    m = a.copy()
    for r in range(3):
        for c in range(3):
            v[r, c] = 1.0 if r == c else 0.0
    for _sweep in range(50):
        off = m[0, 1] ** 2 + m[0, 2] ** 2 + m[1, 2] ** 2
        if off == 0.0 or off <= 1e-32 * (m[0, 0] ** 2 + m[1, 1] ** 2 + m[2, 2] ** 2):
            break
        for pair in range(3):
            p = 0 if pair < 2 else 1
            q = 1 if pair == 0 else 2
            apq = m[p, q]
            if apq == 0.0:
                continue
            theta = (m[q, q] - m[p, p]) / (2.0 * apq)
            t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
            c = 1.0 / math.sqrt(t * t + 1.0)
            s = t * c
            for k in range(3):
                mkp, mkq = m[k, p], m[k, q]
                m[k, p] = c * mkp - s * mkq
                m[k, q] = s * mkp + c * mkq
            for k in range(3):
                mpk, mqk = m[p, k], m[q, k]
                m[p, k] = c * mpk - s * mqk
                m[q, k] = s * mpk + c * mqk
            for k in range(3):
                vkp, vkq = v[k, p], v[k, q]
                v[k, p] = c * vkp - s * vkq
                v[k, q] = s * vkp + c * vkq
    for k in range(3):
        w[k] = m[k, k]


@njit(cache=True)
def _rotation_svd(y, u, w):
    """Y = U diag(s) W^T with U, W rotations (det +1) and s [3] returned, s[0] >= s[1]
    >= |s[2]|, s[2] carrying det Y's sign (the rotation-variant SVD)."""
    yty = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            yty[r, c] = y[0, r] * y[0, c] + y[1, r] * y[1, c] + y[2, r] * y[2, c]
    lam = np.empty(3)
    vecs = np.empty((3, 3))
    sym3_eigh(yty, lam, vecs)
    order = np.argsort(-lam)
    for r in range(3):
        for c in range(3):
            w[r, c] = vecs[r, order[c]]
    det = (w[0, 0] * (w[1, 1] * w[2, 2] - w[1, 2] * w[2, 1])
           - w[0, 1] * (w[1, 0] * w[2, 2] - w[1, 2] * w[2, 0])
           + w[0, 2] * (w[1, 0] * w[2, 1] - w[1, 1] * w[2, 0]))
    if det < 0.0:
        for r in range(3):
            w[r, 2] = -w[r, 2]
    # U's first two columns from Y W (Gram-Schmidt), the third their cross product.
    for i in range(2):
        for r in range(3):
            u[r, i] = y[r, 0] * w[0, i] + y[r, 1] * w[1, i] + y[r, 2] * w[2, i]
    norm = math.sqrt(u[0, 0] ** 2 + u[1, 0] ** 2 + u[2, 0] ** 2)
    for r in range(3):
        u[r, 0] /= norm
    dot = u[0, 0] * u[0, 1] + u[1, 0] * u[1, 1] + u[2, 0] * u[2, 1]
    for r in range(3):
        u[r, 1] -= dot * u[r, 0]
    norm = math.sqrt(u[0, 1] ** 2 + u[1, 1] ** 2 + u[2, 1] ** 2)
    for r in range(3):
        u[r, 1] /= norm
    u[0, 2] = u[1, 0] * u[2, 1] - u[2, 0] * u[1, 1]
    u[1, 2] = u[2, 0] * u[0, 1] - u[0, 0] * u[2, 1]
    u[2, 2] = u[0, 0] * u[1, 1] - u[1, 0] * u[0, 1]


@njit(cache=True)
def _volume_modes(p, modes):
    """The nine eigenvectors [9, 12] (rows; node-major, 3 n + axis) of a tet's volume
    barrier Hessian at corners ``p`` [4, 3]: scaling u_i w_i^T, then for each axis i
    twist and flip (u_k w_j^T -/+ u_j w_k^T) / sqrt(2), (i, j, k) cyclic."""
    y = np.empty((3, 3))
    for axis in range(3):
        for k in range(3):
            y[axis, k] = (HELMERT[k, 0] * p[0, axis] + HELMERT[k, 1] * p[1, axis]
                          + HELMERT[k, 2] * p[2, axis] + HELMERT[k, 3] * p[3, axis])
    u = np.empty((3, 3))
    w = np.empty((3, 3))
    _rotation_svd(y, u, w)
    mode = np.empty((3, 3))   # a mode as a matrix over Y [axis, k]
    for m in range(9):
        for axis in range(3):
            for k in range(3):
                if m < 3:
                    mode[axis, k] = u[axis, m] * w[k, m]
                else:
                    i = (m - 3) // 2
                    j = (i + 1) % 3
                    l = (i + 2) % 3
                    sign = -1.0 if (m - 3) % 2 == 0 else 1.0
                    mode[axis, k] = _SQRT_HALF * (u[axis, l] * w[k, j]
                                                  + sign * u[axis, j] * w[k, l])
        for n in range(4):
            for axis in range(3):
                modes[m, 3 * n + axis] = (HELMERT[0, n] * mode[axis, 0]
                                          + HELMERT[1, n] * mode[axis, 1]
                                          + HELMERT[2, n] * mode[axis, 2])


@njit(cache=True)
def _reproject(block, modes, lam, count):
    """block [12, 12] <- modes[:count]^T lam modes[:count] (lam [count, count])."""
    half = np.empty((count, 12))
    for m in range(count):
        for c in range(12):
            acc = 0.0
            for q in range(count):
                acc += lam[m, q] * modes[q, c]
            half[m, c] = acc
    for r in range(12):
        for c in range(12):
            acc = 0.0
            for m in range(count):
                acc += modes[m, r] * half[m, c]
            block[r, c] = acc


@njit(cache=True)
def _rayleigh(block, modes, count, out):
    """out [count, count] <- modes[:count] block modes[:count]^T."""
    half = np.empty((count, 12))
    for m in range(count):
        for c in range(12):
            acc = 0.0
            for r in range(12):
                acc += modes[m, r] * block[r, c]
            half[m, c] = acc
    for m in range(count):
        for q in range(count):
            acc = 0.0
            for c in range(12):
                acc += half[m, c] * modes[q, c]
            out[m, q] = acc


@njit(cache=True)
def project_volume_blocks(x, term_nodes, term_blocks, start, stop):
    """Rows ``start:stop`` of ``term_blocks`` [k, 12, 12] (volume barrier Hessians [N/m]
    of the tets ``term_nodes`` [k, 4] at positions ``x`` [node_count, 3] m) -> their PSD
    projections, in place, through the analytic eigenvectors (module docstring)."""
    p = np.empty((4, 3))
    modes = np.empty((9, 12))
    b = np.empty((9, 9))
    lam = np.zeros((9, 9))
    scaling = np.empty((3, 3))
    values = np.empty(3)
    vectors = np.empty((3, 3))
    for t in range(start, stop):
        for n in range(4):
            for axis in range(3):
                p[n, axis] = x[term_nodes[t, n], axis]
        _volume_modes(p, modes)
        block = term_blocks[t]
        _rayleigh(block, modes, 9, b)
        lam[:, :] = 0.0
        # The scaling modes' 3 x 3 block, projected; the other six are eigenvectors.
        for r in range(3):
            for c in range(3):
                scaling[r, c] = 0.5 * (b[r, c] + b[c, r])
        sym3_eigh(scaling, values, vectors)
        for r in range(3):
            for c in range(3):
                acc = 0.0
                for k in range(3):
                    if values[k] > 0.0:
                        acc += vectors[r, k] * values[k] * vectors[c, k]
                lam[r, c] = acc
        for m in range(3, 9):
            lam[m, m] = max(b[m, m], 0.0)
        _reproject(block, modes, lam, 9)


@njit(cache=True)
def project_pair_blocks(term_blocks, count):
    """Rows ``:count`` of ``term_blocks`` [k, 12, 12] (contact pairs' barrier Hessians
    [N/m]) -> their PSD projections (negative eigenvalues to 0), in place, through the
    9 x 9 block in orthonormal relative coordinates."""
    basis = np.zeros((9, 12))
    for k in range(3):
        for n in range(4):
            for axis in range(3):
                basis[3 * k + axis, 3 * n + axis] = HELMERT[k, n]
    b = np.empty((9, 9))
    for t in range(count):
        block = term_blocks[t]
        _rayleigh(block, basis, 9, b)
        for r in range(9):
            for c in range(r):
                b[r, c] = b[c, r] = 0.5 * (b[r, c] + b[c, r])
        values, vectors = np.linalg.eigh(b)
        if values[0] >= 0.0:
            continue
        lam = np.zeros((9, 9))
        for r in range(9):
            for c in range(9):
                acc = 0.0
                for k in range(9):
                    if values[k] > 0.0:
                        acc += vectors[r, k] * values[k] * vectors[c, k]
                lam[r, c] = acc
        _reproject(block, basis, lam, 9)
