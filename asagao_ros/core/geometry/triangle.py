"""A triangle's frame and plane, and the point of a triangle closest to a point.

Two questions with two answers, on purpose: :func:`plane_foot` and :func:`barycentric`
give the weights of a point's foot on the (unbounded) plane, which the node-face
collision tests against [0, 1] itself; :func:`point_triangle_weights` clamps to the
triangle (Voronoi regions), as the contact barrier's distance needs.

Positions ``x`` [node_count, 3] m; a, b, c node rows of a triangle's corners.
"""
import math

from numba import njit


@njit(cache=True, inline='always')
def face_edges(x, a, b, c):
    """Edges e1 = b - a, e2 = c - a [m] of the triangle (a, b, c) at positions ``x`` and
    its area vector e1 x e2 [m^2] (twice the area, along the normal):
    (e1x, e1y, e1z, e2x, e2y, e2z, nx, ny, nz)."""
    e1x = x[b, 0] - x[a, 0]
    e1y = x[b, 1] - x[a, 1]
    e1z = x[b, 2] - x[a, 2]
    e2x = x[c, 0] - x[a, 0]
    e2y = x[c, 1] - x[a, 1]
    e2z = x[c, 2] - x[a, 2]
    nx = e1y * e2z - e1z * e2y
    ny = e1z * e2x - e1x * e2z
    nz = e1x * e2y - e1y * e2x
    return e1x, e1y, e1z, e2x, e2y, e2z, nx, ny, nz


@njit(cache=True, inline='always')
def face_frame(x, a, b, c):
    """Edges and unit normal of the triangle (a, b, c) at positions ``x`` [m]:
    (e1x, e1y, e1z, e2x, e2y, e2z, nx, ny, nz, ok) with e1 = b - a, e2 = c - a and the
    normal e1 x e2 / |e1 x e2| (:func:`face_edges` normalised); ok is False (normal 0)
    for a degenerate face."""
    e1x, e1y, e1z, e2x, e2y, e2z, nx, ny, nz = face_edges(x, a, b, c)
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    if nn == 0.0:
        return e1x, e1y, e1z, e2x, e2y, e2z, 0.0, 0.0, 0.0, False
    return e1x, e1y, e1z, e2x, e2y, e2z, nx / nn, ny / nn, nz / nn, True


@njit(cache=True, inline='always')
def barycentric(e1x, e1y, e1z, e2x, e2y, e2z, px, py, pz):
    """(ok, u, w): the point a + p of the face's plane as a + u e1 + w e2 (u, w the
    weights of corners b and c); ok is False for a degenerate face."""
    d00 = e1x * e1x + e1y * e1y + e1z * e1z
    d01 = e1x * e2x + e1y * e2y + e1z * e2z
    d11 = e2x * e2x + e2y * e2y + e2z * e2z
    d20 = px * e1x + py * e1y + pz * e1z
    d21 = px * e2x + py * e2y + pz * e2z
    det = d00 * d11 - d01 * d01
    if det <= 0.0:
        return False, 0.0, 0.0
    return True, (d11 * d20 - d01 * d21) / det, (d00 * d21 - d01 * d20) / det


@njit(cache=True, inline='always')
def plane_foot(x, i, a, b, c):
    """Node i against the plane of triangle (a, b, c): (ok, d, nx, ny, nz, e1x, e1y, e1z,
    e2x, e2y, e2z, fx, fy, fz) with d [m] the signed distance along the unit normal and
    f the node's foot point relative to corner a; ok is False for a degenerate face."""
    e1x, e1y, e1z, e2x, e2y, e2z, nx, ny, nz, ok = face_frame(x, a, b, c)
    px = x[i, 0] - x[a, 0]
    py = x[i, 1] - x[a, 1]
    pz = x[i, 2] - x[a, 2]
    d = px * nx + py * ny + pz * nz
    return (ok, d, nx, ny, nz, e1x, e1y, e1z, e2x, e2y, e2z,
            px - d * nx, py - d * ny, pz - d * nz)


@njit(cache=True, inline='always')
def _edge_dots(p, q, abx, aby, abz, acx, acy, acz):
    # (ab . (p - q), ac . (p - q)): where p lies along the two edges, seen from corner q.
    qx, qy, qz = p[0] - q[0], p[1] - q[1], p[2] - q[2]
    return abx * qx + aby * qy + abz * qz, acx * qx + acy * qy + acz * qz


@njit(cache=True)
def point_triangle_weights(p, a, b, c):
    """Barycentric weights (w_a, w_b, w_c) of the point of triangle abc closest to p
    (3-vectors [m]; Ericson, Real-Time Collision Detection, 5.1.5).

    The Voronoi regions are tested in Ericson's order (corner a, corner b, edge ab,
    corner c, edge ac, edge bc, the face): the corner and edge tests read alike because
    they are the same test for another corner, each on its own dot products."""
    abx, aby, abz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    acx, acy, acz = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    d1, d2 = _edge_dots(p, a, abx, aby, abz, acx, acy, acz)
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    d3, d4 = _edge_dots(p, b, abx, aby, abz, acx, acy, acz)
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return 1.0 - v, v, 0.0
    d5, d6 = _edge_dots(p, c, abx, aby, abz, acx, acy, acz)
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return 1.0 - w, 0.0, w
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return 0.0, 1.0 - w, w
    denom = va + vb + vc
    if denom <= 0.0:  # degenerate (zero-area) triangle: fall back to its first corner
        return 1.0, 0.0, 0.0
    v = vb / denom
    w = vc / denom
    return 1.0 - v - w, v, w
