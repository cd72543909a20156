"""Sparse L D L^T factorization over 3 x 3 node blocks: the flower's rest-state solve.

The Hessian of the rest state couples the three coordinates of every free node with each
other and with the nodes it shares a spring, a cell or a contact with, so it is a sparse
matrix of dense 3 x 3 blocks. Factored scalar by scalar (SuperLU), every multiply-add pays
for an index lookup; here the unknowns are nodes and the entries are blocks, so each lookup
carries 27 multiply-adds. The algorithm is QDLDL's up-looking L D L^T (Stellato, Banjac,
Goulart et al., OSQP; after T. A. Davis, "Direct Methods for Sparse Linear Systems", SIAM
2006, ch. 4) with scalars replaced by blocks: L unit lower triangular of 3 x 3 blocks, D
block diagonal. By Sylvester's law of inertia the matrix is positive definite iff every
D block is, and the factorization stops at the first D block that is not, so a matrix that
is not definite costs only the rows up to its first bad pivot; that pivot also bounds how
much more shift the matrix still needs (:func:`indefinite_shift`), so the solver skips
shifts that would fail.

Ordering: fill-reducing for each matrix's own pattern (:func:`fill_reducing_rank`,
SuperLU's multiple minimum degree on the node graph, a few ms on the flower). An order
of the springs alone was measured to leave L 1.6x to 2.6x larger on the flower once its
petal touches itself: contacts join nodes that order keeps in separate branches.

Arrays: ``colptr`` [n + 1], ``rows`` [nnz] (block rows of the upper triangle, column by
column, the diagonal included, duplicates summed), ``values`` [nnz, 3, 3] (the block at
(rows[p], column)); vectors are [n, 3].
"""
import numpy as np
import scipy.sparse
import scipy.sparse.linalg
from numba import njit


def fill_reducing_rank(node_count, pair_a, pair_b):
    """Position [node_count] int64 of each node in a fill-reducing elimination order of
    the graph with edges (pair_a[k], pair_b[k]): multiple minimum degree on A + A^T,
    taken from SuperLU's column order for a diagonally dominant matrix of that pattern
    (so its factorization never pivots and the order is the ordering step's alone)."""
    n = int(node_count)
    if n == 0:
        return np.zeros(0, np.int64)
    indptr, indices, data = _dominant_csc(n, np.asarray(pair_a, np.int64),
                                          np.asarray(pair_b, np.int64))
    dominant = scipy.sparse.csc_matrix((data, indices, indptr), shape=(n, n))
    # In symmetric mode SuperLU fixes the column order before the numeric factorization
    # (no postorder of the tree), so that factorization is paid for and thrown away. Its
    # incomplete LU with every off-diagonal entry dropped (drop_tol 1 of a column's
    # largest, the diagonal here) and single-column supernodes and panels is the
    # cheapest: on whole flower fades (gamma_i 0.5 / 0.7 / 0.8 / 0.95) the same
    # permutation as the complete LU's for all 5,851 orders, and over the default fade's
    # 312 orders 1.0 ms against 2.2 ms a call (1.9x, median of 5 interleaved rounds).
    ilu = scipy.sparse.linalg.spilu(dominant, permc_spec='MMD_AT_PLUS_A',
                                    diag_pivot_thresh=0.0, relax=1, panel_size=1,
                                    drop_tol=1.0, fill_factor=1.0,
                                    options=dict(SymmetricMode=True))
    # scipy's perm_c[j] is the position at which column (node) j is eliminated.
    return np.ascontiguousarray(ilu.perm_c, dtype=np.int64)


@njit(cache=True)
def _dominant_csc(n, pair_a, pair_b):
    """Canonical CSC (indptr, indices, data) of the n x n surrogate of the graph: -k at
    (a, b) and (b, a) for an edge listed k times, and on the diagonal 1 plus the absolute
    sum of its column's other entries (diagonally dominant). Rows ascend within a column."""
    m = pair_a.shape[0]
    total = 2 * m + n
    entry_row = np.empty(total, np.int64)
    entry_col = np.empty(total, np.int64)
    for k in range(m):
        entry_row[2 * k], entry_col[2 * k] = pair_a[k], pair_b[k]
        entry_row[2 * k + 1], entry_col[2 * k + 1] = pair_b[k], pair_a[k]
    for j in range(n):
        entry_row[2 * m + j] = entry_col[2 * m + j] = j
    # Counting sort by row, then a stable one by column: each column's rows in order.
    start = np.zeros(n + 1, np.int64)
    for e in range(total):
        start[entry_row[e] + 1] += 1
    for j in range(n):
        start[j + 1] += start[j]
    by_row = np.empty(total, np.int64)
    fill = start[:-1].copy()
    for e in range(total):
        by_row[fill[entry_row[e]]] = e
        fill[entry_row[e]] += 1
    start[:] = 0
    for e in range(total):
        start[entry_col[e] + 1] += 1
    for j in range(n):
        start[j + 1] += start[j]
    by_col = np.empty(total, np.int64)
    fill[:] = start[:-1]
    for s in range(total):
        e = by_row[s]
        by_col[fill[entry_col[e]]] = e
        fill[entry_col[e]] += 1
    indptr = np.zeros(n + 1, np.int64)
    indices = np.empty(total, np.int64)
    data = np.zeros(total)
    out = 0
    for j in range(n):
        diagonal = -1
        for s in range(start[j], start[j + 1]):
            e = by_col[s]
            r = entry_row[e]
            if out == indptr[j] or indices[out - 1] != r:
                indices[out] = r
                out += 1
                if r == j:
                    diagonal = out - 1
            if e < 2 * m:
                data[out - 1] -= 1.0
        degree = 0.0
        for s in range(indptr[j], out):
            degree += abs(data[s])
        data[diagonal] += degree + 1.0
        indptr[j + 1] = out
    return indptr, indices[:out], data[:out]


@njit(cache=True)
def upper_pattern(n, block_rows, block_cols):
    """(colptr, rows, target) of the upper triangle from unsorted block triplets with
    block_rows[k] <= block_cols[k]: triplet k goes to slot target[k] (duplicates share a
    slot). Every column gets its diagonal block, first, zero if no triplet names it."""
    m = block_rows.shape[0]
    count = np.ones(n + 1, np.int64)   # one slot per column for the diagonal
    count[0] = 0
    for k in range(m):
        count[block_cols[k] + 1] += 1
    for j in range(n):
        count[j + 1] += count[j]
    fill = count[:-1].copy()
    slot_rows = np.empty(count[n], np.int64)
    slot_from = np.empty(count[n], np.int64)
    for j in range(n):
        slot_rows[fill[j]] = j
        slot_from[fill[j]] = -1
        fill[j] += 1
    for k in range(m):
        j = block_cols[k]
        slot_rows[fill[j]] = block_rows[k]
        slot_from[fill[j]] = k
        fill[j] += 1
    colptr = np.zeros(n + 1, np.int64)
    rows = np.empty(count[n], np.int64)
    target = np.empty(m, np.int64)
    where = -np.ones(n, np.int64)     # where[row]: its slot in the column being built
    out = 0
    for j in range(n):
        for s in range(count[j], count[j + 1]):
            r = slot_rows[s]
            if where[r] < colptr[j]:
                where[r] = out
                rows[out] = r
                out += 1
            if slot_from[s] >= 0:
                target[slot_from[s]] = where[r]
        colptr[j + 1] = out
    return colptr, rows[:out], target


@njit(cache=True)
def sum_upper(n, colptr, rows, target, block_values):
    """values [nnz, 3, 3] of the pattern of :func:`upper_pattern`: the triplets' blocks
    summed into their slots in triplet order, the diagonal blocks symmetrized."""
    values = np.zeros((rows.shape[0], 3, 3))
    for k in range(target.shape[0]):
        at = target[k]
        for a in range(3):
            for c in range(3):
                values[at, a, c] += block_values[k, a, c]
    for j in range(n):
        s = colptr[j]      # the diagonal block
        for a in range(3):
            for c in range(a + 1, 3):
                mean = 0.5 * (values[s, a, c] + values[s, c, a])
                values[s, a, c] = mean
                values[s, c, a] = mean
    return values


@njit(cache=True)
def symbolic(n, colptr, rows):
    """Elimination tree ``parent`` [n] (-1 at a root) and ``lcolptr`` [n + 1] (the
    column pointers of L's strictly lower blocks) of the upper pattern."""
    parent = -np.ones(n, np.int64)
    counts = np.zeros(n, np.int64)
    visited = -np.ones(n, np.int64)
    for j in range(n):
        visited[j] = j
        for p in range(colptr[j], colptr[j + 1]):
            i = rows[p]
            while i < j and visited[i] != j:
                if parent[i] == -1:
                    parent[i] = j
                counts[i] += 1
                visited[i] = j
                i = parent[i]
    lcolptr = np.zeros(n + 1, np.int64)
    for j in range(n):
        lcolptr[j + 1] = lcolptr[j] + counts[j]
    return parent, lcolptr


@njit(cache=True)
def _spd_inverse(d, out):
    """Inverse of the symmetric 3 x 3 block ``d`` into ``out``; False unless ``d`` is
    positive definite (every pivot of its Cholesky factor positive)."""
    a00 = d[0, 0]
    a10 = 0.5 * (d[1, 0] + d[0, 1])
    a20 = 0.5 * (d[2, 0] + d[0, 2])
    a11 = d[1, 1]
    a21 = 0.5 * (d[2, 1] + d[1, 2])
    a22 = d[2, 2]
    if not a00 > 0.0:
        return False
    p1 = a11 - a10 * a10 / a00
    if not p1 > 0.0:
        return False
    c21 = a21 - a20 * a10 / a00
    p2 = a22 - a20 * a20 / a00 - c21 * c21 / p1
    if not p2 > 0.0:
        return False
    det = a00 * p1 * p2
    out[0, 0] = (a11 * a22 - a21 * a21) / det
    out[0, 1] = out[1, 0] = (a20 * a21 - a10 * a22) / det
    out[0, 2] = out[2, 0] = (a10 * a21 - a11 * a20) / det
    out[1, 1] = (a00 * a22 - a20 * a20) / det
    out[1, 2] = out[2, 1] = (a10 * a20 - a00 * a21) / det
    out[2, 2] = (a00 * a11 - a10 * a10) / det
    return True


# Reassociation and contraction (FMA) only: no finite-math assumption, so a NaN pivot
# still fails the definiteness test.
@njit(cache=True, fastmath={'reassoc', 'contract'})
def factor(n, colptr, rows, values, shift, parent, lcolptr, lrows, lvalues, dinv, pivot,
           fill):
    """L D L^T of the upper block matrix plus ``shift`` I into ``lrows``/``lvalues``
    [lcolptr[n]] (L's blocks, column by column) and ``dinv`` [n, 3, 3] (D's inverses).
    Returns -1, or the first block k whose D block is not positive definite (then the
    matrix plus the shift is not): that block is then in ``pivot`` [3, 3], L's columns
    hold their rows up to k, column c's in lrows[lcolptr[c]:fill[c]] (``fill`` [n], work)."""
    marked = np.zeros(n, np.bool_)
    pattern = np.empty(n, np.int64)
    path = np.empty(n, np.int64)
    fill[:] = lcolptr[:-1]
    y = np.zeros((n, 3, 3))
    d = np.empty((3, 3))
    lkc = np.empty((3, 3))
    for k in range(n):
        for a in range(3):
            for c in range(3):
                d[a, c] = 0.0
            d[a, a] = shift
        # Row k's pattern: every column reached from column k's entries up the tree,
        # in an order where each column comes before its ancestors.
        found = 0
        for p in range(colptr[k], colptr[k + 1]):
            b = rows[p]
            if b == k:
                for a in range(3):
                    for c in range(3):
                        d[a, c] += values[p, a, c]
                continue
            for a in range(3):
                for c in range(3):
                    y[b, a, c] = values[p, a, c]
            steps = 0
            i = b
            while i != -1 and i < k and not marked[i]:
                marked[i] = True
                path[steps] = i
                steps += 1
                i = parent[i]
            while steps > 0:
                steps -= 1
                pattern[found] = path[steps]
                found += 1
        for t in range(found - 1, -1, -1):
            c = pattern[t]
            # y_r -= L_rc y_c for the rows r of column c above k (the hot loop: y_c
            # held in registers, the 3 x 3 product written out).
            c00, c01, c02 = y[c, 0, 0], y[c, 0, 1], y[c, 0, 2]
            c10, c11, c12 = y[c, 1, 0], y[c, 1, 1], y[c, 1, 2]
            c20, c21, c22 = y[c, 2, 0], y[c, 2, 1], y[c, 2, 2]
            for q in range(lcolptr[c], fill[c]):
                r = lrows[q]
                l0, l1, l2 = lvalues[q, 0, 0], lvalues[q, 0, 1], lvalues[q, 0, 2]
                y[r, 0, 0] -= l0 * c00 + l1 * c10 + l2 * c20
                y[r, 0, 1] -= l0 * c01 + l1 * c11 + l2 * c21
                y[r, 0, 2] -= l0 * c02 + l1 * c12 + l2 * c22
                l0, l1, l2 = lvalues[q, 1, 0], lvalues[q, 1, 1], lvalues[q, 1, 2]
                y[r, 1, 0] -= l0 * c00 + l1 * c10 + l2 * c20
                y[r, 1, 1] -= l0 * c01 + l1 * c11 + l2 * c21
                y[r, 1, 2] -= l0 * c02 + l1 * c12 + l2 * c22
                l0, l1, l2 = lvalues[q, 2, 0], lvalues[q, 2, 1], lvalues[q, 2, 2]
                y[r, 2, 0] -= l0 * c00 + l1 * c10 + l2 * c20
                y[r, 2, 1] -= l0 * c01 + l1 * c11 + l2 * c21
                y[r, 2, 2] -= l0 * c02 + l1 * c12 + l2 * c22
            # L_kc = y_c^T D_c^-1; D_k -= L_kc y_c.
            for a in range(3):
                for e in range(3):
                    s = 0.0
                    for m in range(3):
                        s += y[c, m, a] * dinv[c, m, e]
                    lkc[a, e] = s
            for a in range(3):
                for e in range(3):
                    s = 0.0
                    for m in range(3):
                        s += lkc[a, m] * y[c, m, e]
                    d[a, e] -= s
            at = fill[c]
            lrows[at] = k
            for a in range(3):
                for e in range(3):
                    lvalues[at, a, e] = lkc[a, e]
                    y[c, a, e] = 0.0
            fill[c] += 1
            marked[c] = False
        if not _spd_inverse(d, dinv[k]):
            pivot[:, :] = d
            return k
    return -1


@njit(cache=True)
def indefinite_shift(k, pivot, lcolptr, fill, lrows, lvalues):
    """After :func:`factor` failed at block k with Schur complement ``pivot``: t [N/m]
    such that the matrix plus (shift + s) I is not positive definite for any s < t (0 if
    the pivot has no negative eigenvalue). With v the unit eigenvector of the pivot's
    least eigenvalue lambda < 0 and w = L^-T (v at block k), w^T (A + shift I) w =
    v^T D_k v = lambda, so the Rayleigh quotient lambda / |w|^2 bounds the least
    eigenvalue from above: t = -lambda / |w|^2. L's columns before k hold exactly their
    rows up to k at the failure (up to ``fill``), and w needs no more than them."""
    if not np.all(np.isfinite(pivot)):   # a NaN pivot proves nothing
        return 0.0
    lam, vec = np.linalg.eigh(0.5 * (pivot + pivot.T))
    if not lam[0] < 0.0:
        return 0.0
    w = np.zeros((k + 1, 3))
    for a in range(3):
        w[k, a] = vec[a, 0]
    for c in range(k - 1, -1, -1):
        for q in range(lcolptr[c], fill[c]):
            r = lrows[q]
            for a in range(3):
                w[c, a] -= (lvalues[q, 0, a] * w[r, 0] + lvalues[q, 1, a] * w[r, 1]
                            + lvalues[q, 2, a] * w[r, 2])
    norm2 = 0.0
    for c in range(k + 1):
        norm2 += w[c, 0] ** 2 + w[c, 1] ** 2 + w[c, 2] ** 2
    return -lam[0] / norm2


@njit(cache=True)
def solve(n, lcolptr, lrows, lvalues, dinv, rhs):
    """x [n, 3] with L D L^T x = rhs [n, 3] (the factors of :func:`factor`)."""
    x = rhs.copy()
    for c in range(n):
        for q in range(lcolptr[c], lcolptr[c + 1]):
            r = lrows[q]
            for a in range(3):
                x[r, a] -= (lvalues[q, a, 0] * x[c, 0] + lvalues[q, a, 1] * x[c, 1]
                            + lvalues[q, a, 2] * x[c, 2])
    z = np.empty(3)
    for c in range(n):
        for a in range(3):
            z[a] = dinv[c, a, 0] * x[c, 0] + dinv[c, a, 1] * x[c, 1] + dinv[c, a, 2] * x[c, 2]
        x[c, 0], x[c, 1], x[c, 2] = z[0], z[1], z[2]
    for c in range(n - 1, -1, -1):
        for q in range(lcolptr[c], lcolptr[c + 1]):
            r = lrows[q]
            for a in range(3):
                x[c, a] -= (lvalues[q, 0, a] * x[r, 0] + lvalues[q, 1, a] * x[r, 1]
                            + lvalues[q, 2, a] * x[r, 2])
    return x


class BlockMatrix:
    """A symmetric block matrix (its upper triangle) with its symbolic analysis, to be
    factored at any number of diagonal shifts."""

    def __init__(self, n, block_rows, block_cols, block_values):
        self.n = int(n)
        self.colptr, self.rows, self._target = upper_pattern(self.n, block_rows, block_cols)
        self.set_values(block_values)
        self.parent, self.lcolptr = symbolic(self.n, self.colptr, self.rows)
        size = int(self.lcolptr[-1])
        self.lrows = np.empty(size, np.int64)
        self.lvalues = np.empty((size, 3, 3))
        self.dinv = np.empty((self.n, 3, 3))
        self._pivot = np.empty((3, 3))
        self._fill = np.empty(self.n, np.int64)
        # After a failed solve: a shift increase [N/m] below which the matrix stays
        # indefinite (:func:`indefinite_shift`).
        self.indefinite_by = 0.0

    def set_values(self, block_values):
        """New blocks [m, 3, 3] for the triplets this matrix was built from (same rows
        and columns, same order): the pattern and its analysis are kept."""
        self.values = sum_upper(self.n, self.colptr, self.rows, self._target,
                                np.asarray(block_values, dtype=np.float64))

    def solve_shifted(self, shift, rhs):
        """x [n, 3] with (A + shift I) x = rhs [n, 3] if that matrix is positive
        definite, else None (and :attr:`indefinite_by` set)."""
        failed = factor(self.n, self.colptr, self.rows, self.values, float(shift),
                        self.parent, self.lcolptr, self.lrows, self.lvalues, self.dinv,
                        self._pivot, self._fill)
        if failed >= 0:
            self.indefinite_by = indefinite_shift(failed, self._pivot, self.lcolptr,
                                                  self._fill, self.lrows, self.lvalues)
            return None
        self.indefinite_by = 0.0
        return solve(self.n, self.lcolptr, self.lrows, self.lvalues, self.dinv,
                     np.ascontiguousarray(rhs, dtype=np.float64))
