"""Exact orientation of four points (Shewchuk's filtered orient3d): the audit's
only geometric primitive.
"""
import numpy as np
from numba import njit

import numpy as np
from numba import njit


# ----- exact orientation --------------------------------------------------------------
# Shewchuk, "Adaptive precision floating-point arithmetic and fast robust geometric
# predicates" (1997): unit roundoff, Dekker's splitter and the static error bound of the
# floating-point orient3d (errboundA). Below the bound the sign is decided exactly.
_EPS = 2.0 ** -53
_SPLITTER = 2.0 ** 27 + 1.0
_O3D_BOUND = (7.0 + 56.0 * _EPS) * _EPS
# 24 monomials of three coordinates, 4 exact components each (see orient3d_exact).
_EXPANSION_CAPACITY = 100
UNSURE = 2  # the filter's answer when only the exact sign can tell


@njit(cache=True)
def _two_sum(a, b):
    # Knuth: s + e == a + b exactly (round-to-nearest, no overflow).
    s = a + b
    bv = s - a
    av = s - bv
    return s, (a - av) + (b - bv)


@njit(cache=True)
def _split(a):
    # Dekker: a == hi + lo with each half fitting in 26 bits, so their products are exact.
    c = _SPLITTER * a
    big = c - a
    hi = c - big
    return hi, a - hi


@njit(cache=True)
def _two_product(a, b):
    # Dekker: p + e == a * b exactly (no overflow, no underflow of e).
    p = a * b
    ahi, alo = _split(a)
    bhi, blo = _split(b)
    err = p - ahi * bhi
    err -= alo * bhi
    err -= ahi * blo
    return p, alo * blo - err


@njit(cache=True)
def _grow(e, n, b):
    # Shewchuk's Grow-Expansion with zero elimination: e[:n] (non-overlapping, increasing
    # magnitude) plus the double b, in place; returns the new length.
    q = b
    m = 0
    for i in range(n):
        q, h = _two_sum(q, e[i])
        if h != 0.0:
            e[m] = h
            m += 1
    if q != 0.0:
        e[m] = q
        m += 1
    return m


# det3 of rows (r0, r1, r2) = sum over the six permutations of sign * r0[i] r1[j] r2[k].
_PERMS = np.array([[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]])
_PERM_SIGNS = np.array([1.0, -1.0, -1.0, 1.0, 1.0, -1.0])


@njit(cache=True)
def _grow_det3(e, n, sign, m, r0, r1, r2):
    # sign * det[m[r0]; m[r1]; m[r2]] grown exactly into e[:n]: each monomial p q r is
    # four exact doubles (p q = h + l, h r = h1 + l1, l r = h2 + l2). A loop rather than
    # unrolled code keeps the compile short; this runs only below the filter.
    for k in range(6):
        s = sign * _PERM_SIGNS[k]
        p = m[r0, _PERMS[k, 0]]
        q = m[r1, _PERMS[k, 1]]
        r = m[r2, _PERMS[k, 2]]
        if p == 0.0 or q == 0.0 or r == 0.0:
            continue
        h, l = _two_product(p, q)
        h1, l1 = _two_product(h, r)
        h2, l2 = _two_product(l, r)
        n = _grow(e, n, s * h1)
        n = _grow(e, n, s * l1)
        n = _grow(e, n, s * h2)
        n = _grow(e, n, s * l2)
    return n


@njit(cache=True)
def _two_diff_tail(a, b):
    # The rounding error of a - b (0 when the difference is exact, as for nearby points).
    x = a - b
    bv = a - x
    av = x + bv
    return (a - av) + (bv - b)


@njit(cache=True)
def orient3d_exact(a, b, c, d):
    # Exact sign of det[b - a; c - a; d - a] = -det[a - d; b - d; c - d].
    for k in range(3):
        # All four on one coordinate plane (a cap at z = 0): a zero column, det 0.
        if a[k] == d[k] and b[k] == d[k] and c[k] == d[k]:
            return 0
    m = np.empty((4, 3))
    exact = True
    for k in range(3):
        m[0, k] = a[k]
        m[1, k] = b[k]
        m[2, k] = c[k]
        m[3, k] = d[k]
        for r in range(3):
            if _two_diff_tail(m[r, k], d[k]) != 0.0:
                exact = False
    e = np.empty(_EXPANSION_CAPACITY)
    if exact:
        # Common case below the filter (nearby points, Sterbenz): the differences are
        # exact, so the determinant of differences is evaluated exactly, six monomials.
        for r in range(3):
            for k in range(3):
                m[r, k] -= m[3, k]
        n = _grow_det3(e, 0, -1.0, m, 0, 1, 2)
    else:
        # det3(b, c, d) - det3(a, c, d) + det3(a, b, d) - det3(a, b, c) (cofactors of the
        # 4x4 determinant with a column of ones): in the original coordinates nothing is
        # rounded; 24 monomials.
        n = _grow_det3(e, 0, 1.0, m, 1, 2, 3)
        n = _grow_det3(e, n, -1.0, m, 0, 2, 3)
        n = _grow_det3(e, n, 1.0, m, 0, 1, 3)
        n = _grow_det3(e, n, -1.0, m, 0, 1, 2)
    # The sum is a non-overlapping expansion: its largest component carries the sign.
    if n == 0:
        return 0
    return 1 if e[n - 1] > 0.0 else -1


@njit(cache=True)
def orient3d_filter(a, b, c, d):
    # Sign of det[b - a; c - a; d - a] when the floating-point value is farther from 0
    # than its error bound, else UNSURE. Coordinate tuples: no array views, so no
    # reference counting in the inner loops.
    adx = a[0] - d[0]
    ady = a[1] - d[1]
    adz = a[2] - d[2]
    bdx = b[0] - d[0]
    bdy = b[1] - d[1]
    bdz = b[2] - d[2]
    cdx = c[0] - d[0]
    cdy = c[1] - d[1]
    cdz = c[2] - d[2]
    bdxcdy = bdx * cdy
    cdxbdy = cdx * bdy
    cdxady = cdx * ady
    adxcdy = adx * cdy
    adxbdy = adx * bdy
    bdxady = bdx * ady
    # Shewchuk's orient3d: det[a - d; b - d; c - d], the negative of ours.
    det = adz * (bdxcdy - cdxbdy) + bdz * (cdxady - adxcdy) + cdz * (adxbdy - bdxady)
    permanent = ((abs(bdxcdy) + abs(cdxbdy)) * abs(adz) + (abs(cdxady) + abs(adxcdy)) * abs(bdz)
                 + (abs(adxbdy) + abs(bdxady)) * abs(cdz))
    bound = _O3D_BOUND * permanent
    if det > bound:
        return -1
    if -det > bound:
        return 1
    return UNSURE


@njit(cache=True)
def orient3d_tuples(a, b, c, d):
    # Exact sign of det[b - a; c - a; d - a] on coordinate tuples.
    s = orient3d_filter(a, b, c, d)
    if s != UNSURE:
        return s
    return orient3d_exact(a, b, c, d)


@njit(cache=True)
def orient3d(a, b, c, d):
    """Exact sign of det[b - a; c - a; d - a] (six times the signed volume of the
    tetrahedron a, b, c, d): +1 when d lies on the side of the plane a, b, c that
    (b - a) x (c - a) points to, -1 on the other side, 0 exactly on the plane.

    ``a``..``d`` are 3-vectors [m]. The floating-point determinant decides when it is
    farther from zero than its rounding-error bound; otherwise the determinant is
    evaluated exactly. Exact for any coordinates whose triple products neither overflow
    nor underflow (|coordinate| within about 1e-90 .. 1e90).
    """
    return orient3d_tuples((a[0], a[1], a[2]), (b[0], b[1], b[2]), (c[0], c[1], c[2]),
                (d[0], d[1], d[2]))


@njit(cache=True, inline='always')
def row_tuple(x, i):
    return (x[i, 0], x[i, 1], x[i, 2])
