"""The rest state of a long step, solved: Newton on springs, gravity, contact and volume.

A long step of the paper ends when the network is at rest at the new rest lengths, i.e.
at a stationary point of the potential

    E(x) = sum_springs 1/2 k (|x_i - x_j| - L0)^2 + sum_nodes m g z
           + kappa sum_pairs b(d_pair)                      (contact, :mod:`.contact`)
           + kappa_v sum_tets |V0| b_v(V / V0)               (cells keep their orientation)

over the free nodes' positions. This module finds it by Newton's method:

- Hessian: the exact one (springs, contact pairs and cell tets, the barriers' curvature
  by central differences of their exact gradients). Where it is not positive definite,
  it is first shifted by mu I [N/m] up to ``MU_SOFT_MAX`` (near rest it is indefinite by
  only a few 0.01 N/m); then the barrier blocks are projected to PSD (their b' times
  distance-Hessian part is what goes far negative: -300 N/m measured on a folding cell,
  against -0.1 N/m from the springs; :mod:`.projection` does it, a cell's block from the
  SVD of its edges) and the shift grows again up to ``MU_SOFT_MAX``;
  failing that, the springs are projected too (a compressed spring's transverse
  curvature k (1 - L0/l) < 0 clamped to 0) and the shift grows 10x until the factor
  exists (a refused factor's bad pivot proves some of those shifts too small; they are
  skipped, not tried: ``INDEFINITE_MARGIN``). mu also grows where the line search had
  to cut a step (a soft bending mode thrown up an energy wall). Why this ladder:
  projecting every spring from the start (the usual recipe) drops the curvature that
  makes Newton quadratic (linear convergence on the curling pillar), and shifting the
  barrier-projected matrix instead of projecting the springs damps every step (shifts
  above the membranes' 3 N/m); msg_docs/journal.md has the measurements.
- Linear solve: the free nodes are numbered by reverse Cuthill-McKee, which puts every
  spring and cell in a narrow band, factored by LAPACK's banded Cholesky. Contacts that
  join nodes far apart in that order (a petal curled onto itself) widen the band of a
  small system (a pillar); a larger one (the flower) is then factored as a sparse matrix
  of 3 x 3 node blocks in a fill-reducing order (:mod:`.block_cholesky`: L D L^T, which
  stops at the first pivot block that is not definite; several times faster than
  SuperLU's scalar factor on the flower's contact states, the same solutions to 1e-10).
- Line search: the step is cut by continuous collision detection (no iterate ever
  crosses), then halved until the energy decreases (Armijo); a tet whose volume would
  change sign has infinite energy, so no iterate inverts a cell either. Where a full
  step changes E by round-off only (``ENERGY_ROUNDOFF``), it is taken if it lowers the
  largest net force. Where the full step was accepted on a matrix that had to be made
  definite (a refused factorization: shifted or projected), the model is known to be too
  stiff along the step, so the step is doubled while E keeps falling (Armijo) and CCD
  allows, up to the move cap (:func:`_expanded_step`), while the largest net force is
  above ``EXPAND_ABOVE_N``: it saves iterations where the flower snaps through or rolls
  on a shifted or projected matrix (msg_docs/journal.md).
- Stop: once the largest net force on a free node is below ``residual_tolerance_n``;
  or, stalled (at round-off), after ``STALL_STEPS`` accepted steps in a row that did not
  lower the energy at all; or at the iteration cap.

Cells: each hexahedral cell is split into the six tetrahedra of
:data:`asagao_ros.core.geometry.tets.CELL_TETS`; b_v is the barrier of :mod:`.contact` on the
ratio V / V0 with activation ``volume_activation`` (dimensionless) and stiffness
``volume_stiffness_pa`` [Pa = J/m^3]. It is zero while every tet keeps more than that
fraction of its bloom volume, so it changes nothing until a cell is about to fold.
"""
import math
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from numba import njit
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import reverse_cuthill_mckee
from threadpoolctl import ThreadpoolController

from ..geometry.tets import tet_volume_gradient, tet_volumes
from ..geometry.vector import add_row, subtract_row
from ..linalg import block_cholesky, projection
from ..scene.springs import spring_energy, spring_vector
from . import contact

ARMIJO_C = 1e-4
# The Levenberg-Marquardt shift [N/m]: raised 10x after a step cut below half its
# length, lowered 10x after a full step, 0 below its floor.
MU_FLOOR = 1e-2
MU_CEILING = 1e6
# ... or this fraction of the largest contact or cell block entry, if higher: a shift
# only has to cover the round-off of the projected blocks (~1e-16 of their entries), and
# a barrier block can exceed any fixed ceiling's reach. Measured on a pillar at the
# parameters' minimums (cell barrier 1 Pa at 0.1 %): a tet squeezed to 1.7e-16 of its
# bloom volume gave blocks of 2.8e22 N/m, still indefinite at 1e6 N/m after projection.
HESSIAN_ROUNDOFF = 1e-10
# A shift is skipped as surely too small if it lies below the failed one plus this
# fraction of block_cholesky.indefinite_shift's bound: half of it, far above round-off
# wherever it skips a 10x rung (the bound is then above MU_FLOOR), so every skipped
# factorization would have failed.
INDEFINITE_MARGIN = 0.5
# The largest shift [N/m] tried on the exact Hessian before the barrier blocks are
# projected, and on that before the springs are: a third of the membrane springs' 3 N/m,
# so the soft modes keep their curvature (an indefinite exact matrix sent straight to
# projection converges linearly on the flower's first long step).
MU_SOFT_MAX = 1.0
# A full step on a refused factor is doubled (:func:`_expanded_step`) only while the
# largest net force is above this [N]: far from rest (where the flower snaps through or
# rolls onto itself, 1e-4 to 1e-1 N). Near rest a doubled step walks along flat modes
# that the undoubled solve stops short on: without this bound, gamma_i 0.3's 3.5 h rest
# state moved 0.13 mm when solved on from 1e-7 to 1e-8 N (0.0007 mm with it). Fixed in
# newtons, not a multiple of the tolerance, so that solves to different tolerances take
# the same steps until they are this close to rest.
EXPAND_ABOVE_N = 1e-4
# One BLAS thread for every solve (see :func:`_one_blas_thread`); made on first use.
_THREADPOOLS = None
# A system this small (DOFs) widens its band to hold every contact; a larger one with
# contacts outside the band is factored as a sparse matrix instead.
BAND_WIDEN_MAX_DOF = 600
# A solve whose accepted steps leave the energy unchanged this many times in a row has
# reached round-off: E (~0.02 J on the flower) cannot resolve a step below ~1e-18 J, so no
# further step can lower it. Measured on the 1e-9 N reference's 3.5 h long step: from its
# 9th iteration on, 4,991 steps of the 5,000-iteration cap changed E by exactly 0 and the
# residual stayed at 1.48e-9 N (158 s); a 1e-7 N solve lowers E by ~1e-14 J a step there.
STALL_STEPS = 10
# A trial step whose energy change is within this fraction of E is below E's resolution
# (its round-off: single ulps, ~3.5e-18 J on the flower's 0.02 J); the line search then
# asks the net force instead. Measured on accurate.yaml's (1e-8 N) last long step: its
# Newton step from 1.7e-8 N changed E by +-1e-17 J, was halved 7-26 times a trial, and
# the shift those cuts raised reached MU_CEILING before the solve stalled at 2.2e-8 N.
# Such a step may raise E by that round-off: E is monotone to within it.
ENERGY_ROUNDOFF = 1e-14


@dataclass
class RestProblem:
    """Everything fixed about a scene's rest-state solve: which nodes move, their band
    numbering, the contact surface and the tets whose volume is guarded.

    ``node_rank`` [node_count] int64: position of a free node in the band order, -1 for
    a fixed node. ``bandwidth``: of the DOF band (3 per node). ``spring_pairs`` [k, 2]
    int64: the free nodes' spring graph in band positions (the sparse factorization's
    ordering starts from it). ``mesh``: (vertices, edges, triangles) of
    :func:`contact.surface_mesh`. ``tets`` [k, 4] int32 and ``tet_volume0`` [k] m^3
    (signed, at the bloom).
    """

    free_mask: np.ndarray
    node_rank: np.ndarray
    bandwidth: int
    spring_pairs: np.ndarray
    mesh: tuple
    tets: np.ndarray
    tet_volume0: np.ndarray

    @property
    def dof_count(self):
        """Number of unknowns: 3 per free node."""
        return 3 * int(np.count_nonzero(self.free_mask))


def build_problem(*, free_mask, spring_i, spring_j, triangles, cells, cell_tets,
                  reference_positions):
    """A :class:`RestProblem` for the free nodes ``free_mask`` [node_count] bool, springs
    ``spring_i``/``spring_j``, surface ``triangles`` [t, 3] and hexahedral ``cells`` [c, 8]
    split by ``cell_tets`` [6, 4] (local corners), volumes taken at
    ``reference_positions`` [node_count, 3] m."""
    free_mask = np.asarray(free_mask, bool)
    free = np.flatnonzero(free_mask)
    local = -np.ones(free_mask.shape[0], np.int64)
    local[free] = np.arange(free.shape[0])
    keep = free_mask[spring_i] & free_mask[spring_j]
    a, b = local[spring_i[keep]], local[spring_j[keep]]
    n = free.shape[0]
    graph = coo_matrix((np.ones(2 * a.shape[0]), (np.r_[a, b], np.r_[b, a])), shape=(n, n))
    order = reverse_cuthill_mckee(graph.tocsr(), symmetric_mode=True)
    rank = -np.ones(free_mask.shape[0], np.int64)
    rank[free[order]] = np.arange(n)
    node_band = int(np.max(np.abs(rank[spring_i[keep]] - rank[spring_j[keep]]), initial=0))
    pairs = np.unique(np.sort(np.c_[rank[spring_i[keep]], rank[spring_j[keep]]], axis=1),
                      axis=0)
    moving = free_mask[cells].any(axis=1)
    tets = np.ascontiguousarray(cells[moving][:, cell_tets].reshape(-1, 4), dtype=np.int32)
    # Every cell is fully connected by springs, so its tets lie within the spring band.
    volume0 = tet_volumes(reference_positions, tets)
    return RestProblem(free_mask=free_mask, node_rank=rank, bandwidth=3 * node_band + 2,
                       spring_pairs=np.ascontiguousarray(pairs, dtype=np.int64),
                       mesh=contact.surface_mesh(triangles), tets=tets,
                       tet_volume0=np.ascontiguousarray(volume0))


@dataclass
class NewtonReport:
    """What one rest-state solve did. Forces [N], distances [m], energies [J], wall [s]."""

    iterations: int
    converged: bool
    residual_n: float
    energy_j: float
    contacts: int
    closest_m: float
    smallest_volume_ratio: float
    factorizations: int
    ccd_cuts: int
    wall_s: float
    expansions: int = 0           # full steps doubled on (see _expanded_step)
    last_move_m: float = 0.0
    stalled: bool = False
    contact_nodes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    energies_j: list = field(default_factory=list)
    mu: float = 0.0               # [N/m] the shift at the end (to continue a capped solve)
    lists: object = None          # the candidate lists at the end (likewise)


# ----- energy terms ------------------------------------------------------------------------
@njit(cache=True)
def _spring_terms(x, spring_i, spring_j, spring_k, spring_rest, grad, blocks, project):
    """Spring energy [J]; adds its gradient [N] to ``grad``; writes each spring's 3x3
    Hessian block [N/m] k (n n^T + (1 - L0/l)(I - n n^T)) to ``blocks``, with ``project``
    the transverse factor clamped at 0 (the block's PSD projection)."""
    e = 0.0
    for s in range(spring_i.shape[0]):
        i = spring_i[s]
        j = spring_j[s]
        dx, dy, dz, length = spring_vector(x, i, j)
        k = spring_k[s]
        stretch = length - spring_rest[s]
        e += 0.5 * k * stretch * stretch
        if length <= 0.0:
            continue
        scale = k * stretch / length
        add_row(grad, i, scale * dx, scale * dy, scale * dz)
        subtract_row(grad, j, scale * dx, scale * dy, scale * dz)
        n0, n1, n2 = dx / length, dy / length, dz / length
        transverse = 1.0 - spring_rest[s] / length
        if project:
            transverse = max(0.0, transverse)
        for r in range(3):
            nr = n0 if r == 0 else (n1 if r == 1 else n2)
            for c in range(3):
                nc = n0 if c == 0 else (n1 if c == 1 else n2)
                eye = 1.0 if r == c else 0.0
                blocks[s, r, c] = k * (nr * nc + transverse * (eye - nr * nc))
    return e


@njit(cache=True)
def _tet_terms(x, tets, volume0, activation, stiffness, grad, term_nodes, term_blocks,
               start, want_terms):
    """Volume barrier: energy [J] (inf if a tet changed sign), gradient into ``grad``,
    Hessian blocks [N/m] (:func:`_volume_barrier_hessian`) from row ``start``.
    Returns (energy, rows used, smallest V / V0)."""
    e = 0.0
    rows = start
    smallest = np.inf
    for t in range(tets.shape[0]):
        a, b, c, d = tets[t, 0], tets[t, 1], tets[t, 2], tets[t, 3]
        ux, uy, uz = x[b, 0] - x[a, 0], x[b, 1] - x[a, 1], x[b, 2] - x[a, 2]
        vx, vy, vz = x[c, 0] - x[a, 0], x[c, 1] - x[a, 1], x[c, 2] - x[a, 2]
        wx, wy, wz = x[d, 0] - x[a, 0], x[d, 1] - x[a, 1], x[d, 2] - x[a, 2]
        # V and its gradients with respect to corners b, c, d (a's is minus their sum).
        volume, gbx, gby, gbz, gcx, gcy, gcz, gdx, gdy, gdz = tet_volume_gradient(
            ux, uy, uz, vx, vy, vz, wx, wy, wz)
        ratio = volume / volume0[t]
        smallest = min(smallest, ratio)
        if ratio >= activation:
            continue
        if ratio <= 0.0:
            return np.inf, rows, smallest
        scale = stiffness * abs(volume0[t])
        e += scale * contact.barrier(ratio, activation)
        if not want_terms:
            continue
        g1 = scale * contact.barrier_d1(ratio, activation) / volume0[t]
        grad[a, 0] -= g1 * (gbx + gcx + gdx)
        grad[a, 1] -= g1 * (gby + gcy + gdy)
        grad[a, 2] -= g1 * (gbz + gcz + gdz)
        grad[b, 0] += g1 * gbx
        grad[b, 1] += g1 * gby
        grad[b, 2] += g1 * gbz
        grad[c, 0] += g1 * gcx
        grad[c, 1] += g1 * gcy
        grad[c, 2] += g1 * gcz
        grad[d, 0] += g1 * gdx
        grad[d, 1] += g1 * gdy
        grad[d, 2] += g1 * gdz
        term_nodes[rows, 0] = a
        term_nodes[rows, 1] = b
        term_nodes[rows, 2] = c
        term_nodes[rows, 3] = d
        _volume_barrier_hessian(x, a, b, c, d, volume0[t], activation, scale,
                                term_blocks[rows])
        rows += 1
    return e, rows, smallest


@njit(cache=True)
def _volume_gradient(p, g):
    """Volume [m^3] of the tet of corners ``p`` [4, 3] and its gradient [m^2] into g [12]."""
    ux, uy, uz = p[1, 0] - p[0, 0], p[1, 1] - p[0, 1], p[1, 2] - p[0, 2]
    vx, vy, vz = p[2, 0] - p[0, 0], p[2, 1] - p[0, 1], p[2, 2] - p[0, 2]
    wx, wy, wz = p[3, 0] - p[0, 0], p[3, 1] - p[0, 1], p[3, 2] - p[0, 2]
    volume, g[3], g[4], g[5], g[6], g[7], g[8], g[9], g[10], g[11] = tet_volume_gradient(
        ux, uy, uz, vx, vy, vz, wx, wy, wz)
    for a in range(3):
        g[a] = -(g[3 + a] + g[6 + a] + g[9 + a])
    return volume


@njit(cache=True)
def _volume_barrier_hessian(x, a, b, c, d, volume0, activation, scale, out):
    """Hessian [N/m], 12 x 12, of scale b(V / V0): b'' g g^T / V0^2 + b' grad^2 V / V0,
    grad^2 V by central differences of the exact (quadratic) gradient, which are exact
    up to round-off. Not projected: see :func:`contact.barrier_hessian`."""
    p = np.empty((4, 3))
    for k, node in enumerate((a, b, c, d)):
        for axis in range(3):
            p[k, axis] = x[node, axis]
    g = np.empty(12)
    volume = _volume_gradient(p, g)
    ratio = volume / volume0
    h = 1e-3 * abs(volume0) ** (1.0 / 3.0)
    gp = np.empty(12)
    gm = np.empty(12)
    hess = np.empty((12, 12))
    for m in range(12):
        node, axis = m // 3, m % 3
        keep = p[node, axis]
        p[node, axis] = keep + h
        _volume_gradient(p, gp)
        p[node, axis] = keep - h
        _volume_gradient(p, gm)
        p[node, axis] = keep
        for r in range(12):
            hess[r, m] = (gp[r] - gm[r]) / (2.0 * h)
    b1 = scale * contact.barrier_d1(ratio, activation) / volume0
    b2 = scale * contact.barrier_d2(ratio, activation) / (volume0 * volume0)
    full = np.empty((12, 12))
    for r in range(12):
        for q in range(12):
            full[r, q] = b2 * g[r] * g[q] + 0.5 * b1 * (hess[r, q] + hess[q, r])
    out[:, :] = full


@njit(cache=True)
def _floor_terms(x, free_nodes, floor_z, d_hat, kappa, grad, diag, want):
    """The base plane z = floor_z as a barrier on free nodes: energy [J]; z-gradient and
    z-curvature [N/m] into ``grad`` / ``diag`` [node_count]."""
    e = 0.0
    for q in range(free_nodes.shape[0]):
        i = free_nodes[q]
        d = x[i, 2] - floor_z
        if d >= d_hat:
            continue
        if d <= 0.0:
            return np.inf
        e += kappa * contact.barrier(d, d_hat)
        if want:
            grad[i, 2] += kappa * contact.barrier_d1(d, d_hat)
            diag[i] += kappa * contact.barrier_d2(d, d_hat)
    return e


# ----- the band ---------------------------------------------------------------------------
@njit(cache=True)
def _add_block(ab, rank, a, b, block, sign, transpose):
    """Add sign * block (H[a, b] = block, or block^T with ``transpose``) to the lower band."""
    ra = rank[a]
    rb = rank[b]
    if ra < 0 or rb < 0:
        return
    for r in range(3):
        for c in range(3):
            value = sign * (block[c, r] if transpose else block[r, c])
            i = 3 * ra + r
            j = 3 * rb + c
            if i >= j:
                ab[i - j, j] += value
            elif a == b:
                continue
            else:
                ab[j - i, i] += value


@njit(cache=True)
def _assemble(ab, rank, spring_i, spring_j, blocks, term_nodes, term_blocks, term_count,
              floor_diag, mu):
    """The band [bw + 1, dof] (LAPACK lower storage) of the Hessian plus mu I: spring
    blocks, then the 12 x 12 terms of contacts and cells (all within the band)."""
    ab[:, :] = 0.0
    for s in range(spring_i.shape[0]):
        i = spring_i[s]
        j = spring_j[s]
        _add_block(ab, rank, i, i, blocks[s], 1.0, False)
        _add_block(ab, rank, j, j, blocks[s], 1.0, False)
        if rank[i] >= 0 and rank[j] >= 0:
            if rank[i] >= rank[j]:
                _add_block(ab, rank, i, j, blocks[s], -1.0, False)
            else:
                _add_block(ab, rank, j, i, blocks[s], -1.0, True)
    block = np.empty((3, 3))
    for t in range(term_count):
        for k in range(4):
            for m in range(k, 4):
                nk = term_nodes[t, k]
                nm = term_nodes[t, m]
                if rank[nk] < 0 or rank[nm] < 0:
                    continue
                for r in range(3):
                    for c in range(3):
                        block[r, c] = term_blocks[t, 3 * k + r, 3 * m + c]
                if k == m:
                    _add_block(ab, rank, nk, nk, block, 1.0, False)
                elif rank[nk] >= rank[nm]:
                    _add_block(ab, rank, nk, nm, block, 1.0, False)
                else:
                    _add_block(ab, rank, nm, nk, block, 1.0, True)
    for i in range(rank.shape[0]):
        if rank[i] >= 0:
            ab[0, 3 * rank[i] + 2] += floor_diag[i]
    for j in range(ab.shape[1]):
        ab[0, j] += mu


@njit(cache=True)
def _block_triplets(rank, spring_i, spring_j, blocks, term_nodes, term_blocks, term_count,
                    floor_diag):
    """The Hessian [N/m] as upper-triangle 3 x 3 block triplets (row <= column in the
    order ``rank``; duplicates not summed) for :class:`.block_cholesky.BlockMatrix`."""
    cap = 3 * spring_i.shape[0] + 10 * term_count + rank.shape[0]
    rows = np.empty(cap, np.int64)
    cols = np.empty(cap, np.int64)
    vals = np.empty((cap, 3, 3))
    k = 0
    for s in range(spring_i.shape[0]):
        ri = rank[spring_i[s]]
        rj = rank[spring_j[s]]
        for case in range(3):
            p = ri if case != 1 else rj
            q = rj if case != 0 else ri
            if p < 0 or q < 0:
                continue
            sign = -1.0 if case == 2 else 1.0
            rows[k] = min(p, q)
            cols[k] = max(p, q)
            for r in range(3):
                for c in range(3):
                    vals[k, r, c] = sign * blocks[s, r, c]
            k += 1
    for t in range(term_count):
        for a in range(4):
            p = rank[term_nodes[t, a]]
            if p < 0:
                continue
            for b in range(a, 4):
                q = rank[term_nodes[t, b]]
                if q < 0:
                    continue
                # The block (p, q) of the term, or its mirror (q, p) = (p, q)^T.
                lo, hi = (a, b) if p <= q else (b, a)
                rows[k] = min(p, q)
                cols[k] = max(p, q)
                for r in range(3):
                    for c in range(3):
                        vals[k, r, c] = term_blocks[t, 3 * lo + r, 3 * hi + c]
                k += 1
    for i in range(rank.shape[0]):
        p = rank[i]
        if p < 0 or floor_diag[i] == 0.0:
            continue
        rows[k] = p
        cols[k] = p
        vals[k, :, :] = 0.0
        vals[k, 2, 2] = floor_diag[i]
        k += 1
    return rows[:k], cols[:k], vals[:k]


@njit(cache=True)
def _gather(grad, rank, out):
    """Node gradient [node_count, 3] -> DOF vector in band order; returns the largest
    nodal force norm [N] on a free node."""
    worst = 0.0
    for i in range(rank.shape[0]):
        r = rank[i]
        if r < 0:
            continue
        out[3 * r] = grad[i, 0]
        out[3 * r + 1] = grad[i, 1]
        out[3 * r + 2] = grad[i, 2]
        worst = max(worst, math.sqrt(grad[i, 0] ** 2 + grad[i, 1] ** 2 + grad[i, 2] ** 2))
    return worst


@njit(cache=True)
def _scatter(p, rank, out):
    """DOF vector in band order -> node displacements [node_count, 3] (0 on fixed
    nodes); returns the largest node displacement [m]."""
    worst = 0.0
    for i in range(rank.shape[0]):
        r = rank[i]
        if r < 0:
            out[i, 0] = out[i, 1] = out[i, 2] = 0.0
            continue
        out[i, 0] = p[3 * r]
        out[i, 1] = p[3 * r + 1]
        out[i, 2] = p[3 * r + 2]
        worst = max(worst, math.sqrt(p[3 * r] ** 2 + p[3 * r + 1] ** 2 + p[3 * r + 2] ** 2))
    return worst


# ----- the solver --------------------------------------------------------------------------
@dataclass
class _Terms:
    energy: float
    grad: np.ndarray
    term_nodes: np.ndarray
    term_blocks: np.ndarray
    term_count: int
    floor_diag: np.ndarray
    contacts: int
    closest: float
    smallest_ratio: float
    positions: np.ndarray = None   # the x these terms are of (a view: valid until x moves)


class _Energy:
    """E(x) and its derivatives for one solve (fixed rest lengths and parameters)."""

    def __init__(self, problem, spring_i, spring_j, spring_k, spring_rest, gravity_force,
                 *, d_hat, kappa, volume_activation, volume_stiffness, floor_z, project):
        self.p = problem
        self.si, self.sj, self.sk, self.rest = spring_i, spring_j, spring_k, spring_rest
        self.gravity = gravity_force
        self.free_nodes = np.flatnonzero(problem.free_mask).astype(np.int64)
        self.d_hat, self.kappa = d_hat, kappa
        self.activation, self.stiffness = volume_activation, volume_stiffness
        self.floor_z = floor_z
        self.blocks = np.empty((spring_i.shape[0], 3, 3))
        self.guard_volumes = volume_stiffness > 0 and volume_activation > 0
        self.project = project
        self._none = (np.empty((0, 3)), np.empty(0), np.empty((0, 4), np.int64),
                      np.empty((0, 12, 12)))
        # The sparse factorization's last order (with the term pairs it is of) and last
        # matrix (with its triplets' rows and columns), reused while a Hessian has the
        # same graph or the same block pattern: the order is a function of the graph
        # alone and the symbolic analysis of the pattern alone, so reuse changes no bit.
        self._order = self._matrix = None

    def _gravity_energy(self, x):
        return -float(np.sum(self.gravity[self.free_nodes] * x[self.free_nodes]))

    def value(self, x, pt, ee):
        """E(x) [J]; +inf where a pair touches or a tet has inverted. ``pt`` None: without
        the contact pairs' barrier (>= 0), a lower bound that needs no candidate lists."""
        mesh = self.p.mesh
        grad0, diag0, nodes0, blocks0 = self._none
        e = spring_energy(x, self.si, self.sj, self.sk, self.rest) + self._gravity_energy(x)
        if self.kappa > 0:
            if pt is not None:
                e += contact.barrier_energy(x, pt, ee, mesh[0], mesh[1], mesh[2],
                                            self.d_hat, self.kappa)
            e += _floor_terms(x, self.free_nodes, self.floor_z, self.d_hat, self.kappa,
                              grad0, diag0, False)
        if self.guard_volumes:
            ev, _, _ = _tet_terms(x, self.p.tets, self.p.tet_volume0, self.activation,
                                  self.stiffness, grad0, nodes0, blocks0, 0, False)
            e += ev
        return e

    def terms(self, x, pt, ee):
        """Energy [J], gradient [N] and Hessian terms at x."""
        mesh = self.p.mesh
        grad = -self.gravity.copy()
        e = _spring_terms(x, self.si, self.sj, self.sk, self.rest, grad, self.blocks,
                          self.project)
        e += self._gravity_energy(x)
        # Room for every pair, not only the active ones: counting those first would
        # compute every pair's distance twice.
        capacity = (self.p.tets.shape[0] if self.guard_volumes else 0)
        if self.kappa > 0:
            capacity += pt.shape[0] + ee.shape[0]
        nodes = np.zeros((capacity, 4), np.int64)
        # Only the first term_count blocks are written and read.
        term_blocks = np.empty((capacity, 12, 12))
        floor_diag = np.zeros(x.shape[0])
        count = 0
        closest = math.inf
        if self.kappa > 0:
            eb, count, closest = contact.barrier_terms(
                x, pt, ee, mesh[0], mesh[1], mesh[2], self.d_hat, self.kappa, grad, nodes,
                term_blocks)
            e += eb
            e += _floor_terms(x, self.free_nodes, self.floor_z, self.d_hat, self.kappa,
                              grad, floor_diag, True)
        contacts = count
        smallest = math.inf
        if self.guard_volumes:
            ev, count, smallest = _tet_terms(x, self.p.tets, self.p.tet_volume0,
                                             self.activation, self.stiffness, grad, nodes,
                                             term_blocks, count, True)
            e += ev
        return _Terms(e, grad, nodes, term_blocks, count, floor_diag, contacts, closest,
                      smallest, x)

    def newton_direction(self, terms, mu, rhs):
        """Solve (H + mu I) p = rhs [DOF, band order] with H as exact as the factor
        allows, in three rungs: the exact Hessian with the smallest shift mu' >= mu (10x
        steps from MU_FLOOR) up to MU_SOFT_MAX; with contact or cell terms, their blocks
        projected to PSD, the shift again from mu up to MU_SOFT_MAX; then the springs
        projected too, the shift from mu up to MU_CEILING (or HESSIAN_ROUNDOFF of the
        largest barrier block entry, if higher). Returns (p, mu', factorizations)."""
        problem = self.p
        n = problem.dof_count
        needed = _term_bandwidth(problem.node_rank, terms.term_nodes, terms.term_count)
        band = needed <= problem.bandwidth or n <= BAND_WIDEN_MAX_DOF
        width = min(max(needed, problem.bandwidth), n - 1)
        term_blocks = terms.term_blocks
        spring_blocks = self.blocks
        rung = 0   # 0: exact; 1: barrier blocks projected; 2: springs projected as well
        factorizations = 0
        matrix = by_block = None
        stale = True   # the sparse matrix's blocks are not this rung's
        shift = mu
        while True:
            factorizations += 1
            surely_indefinite = -1.0   # a shift up to which this matrix is proven indefinite
            if band:
                ab = np.empty((width + 1, n))
                _assemble(ab, problem.node_rank, self.si, self.sj, spring_blocks,
                          terms.term_nodes, term_blocks, terms.term_count, terms.floor_diag,
                          shift)
                try:
                    factor = scipy.linalg.cholesky_banded(ab, lower=True, check_finite=False)
                    return (scipy.linalg.cho_solve_banded((factor, True), rhs,
                                                          check_finite=False),
                            shift, factorizations)
                except np.linalg.LinAlgError:
                    pass
            else:
                if by_block is None:
                    block_rank, by_block = self._block_order(terms)
                    rhs_blocks = rhs.reshape(-1, 3)[by_block]
                if stale:
                    triplets = _block_triplets(block_rank, self.si, self.sj, spring_blocks,
                                               terms.term_nodes, term_blocks,
                                               terms.term_count, terms.floor_diag)
                    if matrix is None:
                        matrix = self._block_matrix(triplets)
                    else:
                        # A rung changes the blocks' values, not which blocks there are:
                        # the pattern and its symbolic analysis stay.
                        matrix.set_values(triplets[2])
                    stale = False
                solution = matrix.solve_shifted(shift, rhs_blocks)
                if solution is not None:
                    p = np.empty(n)
                    p.reshape(-1, 3)[by_block] = solution
                    return p, shift, factorizations
                surely_indefinite = shift + INDEFINITE_MARGIN * matrix.indefinite_by
            shift = max(MU_FLOOR, 10.0 * shift)
            # This rung's shifts end at MU_SOFT_MAX if a next rung follows it.
            next_rung = (rung == 0 and terms.term_count) or (rung == 1 and not self.project)
            # Shifts the failed factorization proves too small are skipped, not tried:
            # the same shift is found, for fewer factorizations.
            limit = MU_SOFT_MAX if next_rung else MU_CEILING
            while shift <= surely_indefinite and shift <= limit and shift < MU_CEILING:
                shift = 10.0 * shift
            if next_rung and shift > MU_SOFT_MAX and rung == 0:
                # Near rest the exact matrix is often indefinite by a few 0.01 N/m
                # (a compressed spring's buckling mode against the membrane's softest
                # ones), which a small shift cures while keeping Newton quadratic.
                # Beyond that, drop the barriers' negative curvature (b' times the
                # distance or volume Hessian: -300 N/m measured on a folding cell) and
                # start the shift again from where it was.
                rung = 1
                term_blocks = term_blocks[:terms.term_count].copy()
                projection.project_pair_blocks(term_blocks, terms.contacts)
                projection.project_volume_blocks(terms.positions, terms.term_nodes,
                                                 term_blocks, terms.contacts,
                                                 terms.term_count)
                stale = True
                shift = mu
            elif next_rung and shift > MU_SOFT_MAX:
                # Still indefinite: compressed springs (the contracting membranes
                # buckle). A shift above their 3 N/m would damp every direction alike,
                # so drop their negative transverse curvature instead.
                rung = 2
                spring_blocks = np.empty_like(self.blocks)
                _spring_terms(terms.positions, self.si, self.sj, self.sk, self.rest,
                              np.zeros_like(terms.grad), spring_blocks, True)
                stale = True
                shift = mu
            elif shift >= MU_CEILING and shift >= _shift_ceiling(terms):
                # A numerical failure of the state, reported as the node and the
                # renderer report a non-finite one.
                raise FloatingPointError('the rest-state Hessian stayed indefinite up to '
                                         f'a shift of {_shift_ceiling(terms):.3g} N/m')


    def _block_order(self, terms):
        """:func:`_block_order` of these terms, the last one while their pairs are the
        last ones."""
        extra = _term_pairs(self.p.node_rank, terms.term_nodes, terms.term_count)
        if self._order is None or not np.array_equal(extra, self._order[0]):
            self._order = extra, _block_order(self.p, extra)
        return self._order[1]

    def _block_matrix(self, triplets):
        """A :class:`.block_cholesky.BlockMatrix` of these triplets: the last one,
        refilled, while their rows and columns are the last ones."""
        rows, cols, values = triplets
        last = self._matrix
        if (last is not None and np.array_equal(rows, last[0])
                and np.array_equal(cols, last[1])):
            last[2].set_values(values)
        else:
            self._matrix = rows, cols, block_cholesky.BlockMatrix(self.p.dof_count // 3,
                                                                  rows, cols, values)
        return self._matrix[2]


def _expanded_step(energy, lists, x, dx, step_m, max_move_m, full_energy, slope):
    """A longer step than the accepted full one, x -> x + alpha dx with alpha = 2, 4, ...
    while E [J] keeps falling by Armijo's rule (``slope`` = grad . dx [J]), no node moves
    farther than ``max_move_m`` [m] (the full step moves one ``step_m``) and no pair comes
    into contact on the way (CCD over the pairs ``lists`` finds along each trial step;
    ``lists`` None: no contact). Returns (alpha, x_new, E_new, pt, ee), or None if doubling
    does not lower E. Only asked where the factor was refused at first (the model was made
    stiffer than E to be definite), so the full step tends to fall short. Each trial asks
    for its own pairs: most end at the first, and a longer query would move nodes out of
    their candidate segments (a list update) for nothing."""
    mesh = energy.p.mesh
    best = None
    alpha, e_best = 1.0, full_energy
    trial = 2.0
    while trial * step_m <= max_move_m:
        move = trial * dx
        xt = x + move
        wanted = e_best + ARMIJO_C * (trial - alpha) * slope
        # Most trials fail on E without the pairs already: no list query for those.
        et = energy.value(xt, None, None)
        if not et <= wanted:
            break
        if lists is not None:
            allowed, pt, ee = _ccd_limited(lists, mesh, x, move)
            if allowed < 1.0:
                break
            et += contact.barrier_energy(xt, pt, ee, mesh[0], mesh[1], mesh[2],
                                         energy.d_hat, energy.kappa)
        else:
            pt = ee = np.empty((0, 2), np.int32)
        if not et <= wanted:
            break
        best = trial, xt, et, pt, ee
        alpha, e_best = trial, et
        trial *= 2.0
    return best


def _ccd_limited(lists, mesh, x, dx):
    """(alpha, pt, ee): the candidate pairs ``lists`` finds along x -> x + dx and the
    largest fraction alpha in [0, 1] of that step on which none comes into contact
    (:func:`contact.ccd_step`)."""
    pt, ee = lists.reachable(x, dx)
    alpha = contact.ccd_step(x, dx, pt, ee, mesh[0], mesh[1], mesh[2],
                             contact.CCD_MIN_FRACTION, contact.CCD_MAX_ITERATIONS)
    return alpha, pt, ee


def _shift_ceiling(terms):
    """The largest shift [N/m] tried: MU_CEILING, or HESSIAN_ROUNDOFF of the largest
    contact or cell block entry of ``terms`` if higher (only asked once the shift has
    reached MU_CEILING, so the scan stays out of the common iteration)."""
    if not terms.term_count:
        return MU_CEILING
    return max(MU_CEILING,
               HESSIAN_ROUNDOFF * float(np.abs(terms.term_blocks[:terms.term_count]).max()))


def _block_order(problem, extra):
    """The sparse factorization's order for a Hessian whose terms couple the band
    positions ``extra`` [k, 2] (:func:`_term_pairs`): (block_rank [node_count], -1
    fixed; band_of_block [free nodes], the band position at each block position).
    Fill-reducing for the springs and these contact and cell terms together: an order of
    the springs alone was measured to double L on the flower once its petal touches
    itself (23,000 blocks against 14,700, 42,000 by 3 h), as contacts join nodes that
    the springs' order keeps in separate branches."""
    rank = problem.node_rank
    pairs = np.concatenate([problem.spring_pairs, extra])
    n = problem.dof_count // 3
    order = block_cholesky.fill_reducing_rank(n, pairs[:, 0], pairs[:, 1])
    block_rank = np.where(rank >= 0, order[np.maximum(rank, 0)], -1)
    band_of_block = np.empty(n, np.int64)
    band_of_block[order] = np.arange(n)
    return block_rank, band_of_block


@njit(cache=True)
def _term_pairs(rank, term_nodes, term_count):
    """Band positions [k, 2] of the free node pairs the terms couple."""
    out = np.empty((6 * term_count, 2), np.int64)
    k = 0
    for t in range(term_count):
        for a in range(4):
            for b in range(a + 1, 4):
                ra = rank[term_nodes[t, a]]
                rb = rank[term_nodes[t, b]]
                if ra >= 0 and rb >= 0:
                    out[k, 0] = ra
                    out[k, 1] = rb
                    k += 1
    return out[:k]


@njit(cache=True)
def _term_bandwidth(rank, term_nodes, term_count):
    """The DOF band the rank-one terms would need."""
    pairs = _term_pairs(rank, term_nodes, term_count)
    widest = 0
    for k in range(pairs.shape[0]):
        widest = max(widest, 3 * abs(pairs[k, 0] - pairs[k, 1]) + 2)
    return widest


def _one_blas_thread():
    """A context in which BLAS (LAPACK's banded Cholesky, the contact pairs' projections) runs
    on one thread. Its thread count changes the round-off, and on the flower, which is
    multistable once it touches itself, round-off picks the path: the default fade took
    448 Newton iterations with OpenBLAS's 2 threads here and 912 with one, 14.8 mm apart
    at 1.5 h. Pinned, a solve gives the same positions bit for bit on any core count; at
    this size a second thread was measured to gain nothing (with the SuperLU factor used
    before :mod:`.block_cholesky`: 20-33 ms on the flower either way)."""
    global _THREADPOOLS
    if _THREADPOOLS is None:
        _THREADPOOLS = ThreadpoolController()
    return _THREADPOOLS.limit(limits=1, user_api='blas')


def solve_rest_state(x, problem, spring_i, spring_j, spring_k, spring_rest, gravity_force, *,
                     residual_tolerance_n, max_iterations, d_hat_m, barrier_stiffness,
                     volume_activation, volume_stiffness_pa, floor_z_m=0.0, max_move_m,
                     project_springs=False, record_energy=False, lists=None, mu=0.0,
                     on_iteration=None):
    """Move the free nodes of ``x`` [node_count, 3] m (in place) to the rest state at
    ``spring_rest`` [m] by Newton's method (see the module docstring).

    ``residual_tolerance_n`` [N]: stop once the largest net force on a free node is below
    it. ``d_hat_m`` [m], ``barrier_stiffness`` [N/m]: the contact barrier (0 stiffness:
    no contact). ``volume_activation`` [-], ``volume_stiffness_pa`` [Pa]: the cell
    barrier. ``floor_z_m`` [m]: the base plane. ``max_move_m`` [m]: no node moves farther
    in one iteration (the direction is scaled down, not clipped per node).

    Returns a :class:`NewtonReport`; ``energies_j`` holds E after every iteration when
    ``record_energy``. ``lists`` (a :class:`contact.CandidateLists` of this problem and
    d_hat) and ``mu`` [N/m] continue a capped solve where it stopped (its report's
    ``lists`` and ``mu``): a solve cut into slices keeps its shift and its candidates
    instead of restarting both (a broad phase, ~0.1 s on the flower, per slice).
    ``on_iteration``: called with no argument after every iteration (an iteration
    boundary); a true return ends the solve there, as the iteration cap would (a live
    node's stepper hands over requests there). None changes nothing of the solve.
    Raises FloatingPointError on a non-finite state or a Hessian that no shift up to
    MU_CEILING (or HESSIAN_ROUNDOFF of its largest barrier block entry) makes definite.
    """
    with _one_blas_thread():
        return _solve(x, problem, spring_i, spring_j, spring_k, spring_rest, gravity_force,
                      residual_tolerance_n=residual_tolerance_n,
                      max_iterations=max_iterations, d_hat_m=d_hat_m,
                      barrier_stiffness=barrier_stiffness,
                      volume_activation=volume_activation,
                      volume_stiffness_pa=volume_stiffness_pa, floor_z_m=floor_z_m,
                      max_move_m=max_move_m, project_springs=project_springs,
                      record_energy=record_energy, lists=lists, mu=mu,
                      on_iteration=on_iteration)


def _solve(x, problem, spring_i, spring_j, spring_k, spring_rest, gravity_force, *,
           residual_tolerance_n, max_iterations, d_hat_m, barrier_stiffness,
           volume_activation, volume_stiffness_pa, floor_z_m, max_move_m, project_springs,
           record_energy, lists, mu, on_iteration):
    start = time.perf_counter()
    energy = _Energy(problem, spring_i, spring_j, spring_k, spring_rest, gravity_force,
                     d_hat=d_hat_m, kappa=barrier_stiffness,
                     volume_activation=volume_activation, volume_stiffness=volume_stiffness_pa,
                     floor_z=floor_z_m, project=project_springs)
    mesh = problem.mesh
    free_mask = problem.free_mask
    rank = problem.node_rank
    if lists is None:
        lists = contact.CandidateLists(mesh, free_mask, d_hat_m)
    if barrier_stiffness > 0:
        pt, ee = lists.near(x)
    else:
        pt = ee = np.empty((0, 2), np.int32)
    terms = energy.terms(x, pt, ee)
    if not math.isfinite(terms.energy):
        raise FloatingPointError('the rest-state solve started from a state in contact or '
                                 'with an inverted cell (infinite barrier energy)')
    g = np.empty(problem.dof_count)
    g_trial = np.empty_like(g)
    dx = np.empty_like(x)
    residual = _gather(terms.grad, rank, g)
    iterations = factorizations = cuts = expansions = 0
    last_move = 0.0
    stalled = False
    flat = 0   # accepted steps in a row that left E unchanged
    energies = [terms.energy] if record_energy else []
    while residual > residual_tolerance_n and iterations < max_iterations:
        p, mu, factored = energy.newton_direction(terms, mu, -g)
        factorizations += factored
        longest = _scatter(p, rank, dx)
        if longest > max_move_m:
            dx *= max_move_m / longest
        step_m = min(longest, max_move_m)   # how far the full step moves a node
        slope = float(np.sum(terms.grad * dx))
        if not slope < 0.0:  # not a descent direction (round-off at the floor): stop
            stalled = True
            break
        if barrier_stiffness > 0:
            alpha, pt, ee = _ccd_limited(lists, mesh, x, dx)
        else:
            alpha = 1.0
        if alpha < 1.0:
            cuts += 1
        verified = None   # the terms at xt, where the net force and not E accepted it
        first = True
        while alpha > 1e-12:
            xt = x + alpha * dx
            et = energy.value(xt, pt, ee)
            if et <= terms.energy + ARMIJO_C * alpha * slope:
                break
            if first and abs(et - terms.energy) <= ENERGY_ROUNDOFF * abs(terms.energy):
                # E cannot resolve this step (its change is round-off), so the largest
                # net force decides: a full step that lowers it is taken.
                trial = energy.terms(xt, pt, ee)
                if _gather(trial.grad, rank, g_trial) < residual:
                    verified = trial
                    break
            first = False
            alpha *= 0.5
        else:
            stalled = True
            break
        if factored > 1 and alpha == 1.0 and verified is None and residual > EXPAND_ABOVE_N:
            expanded = _expanded_step(energy, lists if barrier_stiffness > 0 else None, x,
                                      dx, step_m, max_move_m, et, slope)
            if expanded is not None:
                alpha, xt, et, pt, ee = expanded
                expansions += 1
        x[:] = xt
        last_move = alpha * step_m
        iterations += 1
        flat = flat + 1 if not (et < terms.energy or verified is not None) else 0
        terms = verified if verified is not None else energy.terms(x, pt, ee)
        residual = _gather(terms.grad, rank, g)
        if record_energy:
            energies.append(terms.energy)
        # The shift relaxes after every full step, and grows where a step had to be cut
        # (a soft mode thrown into contact or up an energy wall). Growing it only for
        # energy cuts, not CCD cuts, was measured to stall the flower's 1.5 h step.
        if alpha >= 1.0:
            mu = 0.0 if mu <= MU_FLOOR else mu * 0.1
        elif alpha < 0.5:
            mu = min(MU_CEILING, max(MU_FLOOR, mu * 10.0))
        if flat >= STALL_STEPS:
            stalled = True
            break
        if on_iteration is not None and on_iteration():
            break
    if not np.all(np.isfinite(x)):
        raise FloatingPointError('the rest-state solve produced non-finite positions')
    return NewtonReport(
        iterations=iterations, converged=residual <= residual_tolerance_n,
        residual_n=float(residual), energy_j=float(terms.energy), contacts=terms.contacts,
        closest_m=float(terms.closest), smallest_volume_ratio=float(terms.smallest_ratio),
        factorizations=factorizations, ccd_cuts=cuts, expansions=expansions,
        wall_s=time.perf_counter() - start,
        last_move_m=last_move, stalled=stalled, mu=mu, lists=lists,
        contact_nodes=np.unique(terms.term_nodes[:terms.contacts]), energies_j=energies)
