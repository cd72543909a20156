"""Shape descriptors of the flower: what a user sees, as numbers. No ROS here.

Positions [N, 3] m (z the flower axis through the origin, the base at the base nodes'
height) and the model's surface triangles in; plain floats and lists out, in SI units.
The flower's axis is the z axis of its own frame (a garden's flowers each have their own).
Each descriptor is a function of its own; :func:`describe` gathers them for a
:class:`~.model.Model` and a state into one flat, JSON-ready dict:

* ``aperture`` [-]: **mouth aperture**, the fraction of the mouth that is open seen from
  above. The mouth is the disk about the axis, in the plane of the tube's base, of radius
  ``mouth_radius_m``: the largest circle about the axis inside the inner outline of the
  base (the surface's edges joining two inner-layer nodes of section 0), 3.5 mm for the
  default flower (R - T_b / 2, the middle of a pillar's inner face). A point of the mouth
  is open when the vertical ray up from it (z above the base) meets no surface triangle;
  the aperture is the open fraction of a fixed square grid of :data:`APERTURE_GRID` rays
  across the disk's diameter (the 3,228 inside the disk count), each intersected exactly
  with every triangle (closed triangles: a ray through an edge is blocked). 1 for an open
  tube whose walls never lean over the mouth, 0 for a corolla closed over it. ``None``
  for a scene without a tube (one pillar).
* ``mouth_radius_m`` [m]: that disk's radius (constant for a model: the base is fixed).
* ``diameter_m`` [m]: **corolla diameter**, the largest horizontal distance between two
  points of the surface: the diameter of the flower's outline seen from above (the
  largest distance between two nodes' (x, y); a triangle mesh's extremes are nodes).
* ``height_m`` [m]: the highest point of the surface above the base (max node z minus the
  base height).
* ``radius_profile_m`` [m]: the **silhouette radius profile** r(z) at the heights
  :data:`PROFILE_HEIGHTS_M` above the base (0, 5, ..., 60 mm): r(z) is the largest
  horizontal distance from the axis of the surface's cut by the plane at height z (exact:
  the largest over the surface edges crossing that plane of their crossing point's
  distance; a cut's segments are farthest from the axis at their ends). 0.0 where the
  plane meets no surface (above the flower), so the list stays JSON numbers.
* ``tip_curl_deg`` [deg]: each pillar's curl since the bloom, sorted ascending (the petals
  are interchangeable): :func:`.audit.pillar_curls_deg`, the same definition as the
  atlas, fig9 and the benches, positive when the tip rolls toward the axis.
* ``energy_j`` [J]: total energy, the springs' elastic energy at the state's rest lengths
  (:func:`.scene.springs.spring_energy`) plus gravity's, sum m g z (z = 0 at the base), as
  :meth:`.simulation.Simulation.energy`. ``None`` when only positions are given and no
  rest lengths.

Cost on the default 1,050-node flower: about 1.2 ms at the bloom and 1.5 ms curled at 5 h
(of which the aperture 0.1-0.4 ms, the curl 0.4-0.8 ms); the surface's edges and the mouth
are computed once per model and kept (:func:`prepare`). The aperture and the profile are
Numba kernels (compiled once, cached on disk like the core's).
"""
import math
import weakref
from dataclasses import dataclass

import numpy as np
from numba import njit

from . import audit
from .scene import topology as topo
from .scene.springs import spring_energy

# Rays across the mouth's diameter (a square grid, cell centres; those inside the disk
# count): the aperture's resolution is one ray's share, 1 / 3,228.
APERTURE_GRID = 64
# Heights above the base [m] of the radius profile: the flower's pillars are 60 mm tall
# upright, so nothing of the default flower lies above the last one.
PROFILE_HEIGHTS_M = tuple(round(0.005 * k, 3) for k in range(13))
# A ray is blocked by a triangle only where that triangle is this far above the base [m]:
# the base's own cap (at the base height, outside the mouth) touches the mouth's rim.
_ABOVE_BASE_M = 1e-9


@dataclass(frozen=True, eq=False)
class Prepared:
    """What the descriptors of one model reuse between calls (see :func:`prepare`):
    ``triangles`` [T, 3], ``edges`` [E, 2] the surface's unique edges, ``surface_nodes``
    the nodes on the surface, ``base_z_m`` [m], ``mouth_radius_m`` [m] (NaN: no tube),
    ``pillars`` (how many pillars the curl measures), ``reference`` [N, 3] m (the bloom the
    curl is measured from)."""

    triangles: np.ndarray
    edges: np.ndarray
    surface_nodes: np.ndarray
    base_z_m: float
    mouth_radius_m: float
    pillars: int
    reference: np.ndarray


_PREPARED = weakref.WeakKeyDictionary()


def surface_edges(triangles):
    """Unique undirected edges [E, 2] int (low, high) of the triangles [T, 3]."""
    tri = np.asarray(triangles)
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def mouth_radius(positions, topology, edges=None):
    """Radius [m] of the mouth: the largest circle about the z axis inside the base's inner
    outline, i.e. the smallest distance from the axis to a surface edge joining two inner
    nodes of section 0. NaN when the base has no closed inner outline around the axis
    (fewer than three such edges, e.g. one pillar)."""
    x = np.asarray(positions, dtype=np.float64)
    edges = surface_edges(topology.triangles) if edges is None else edges
    base_inner = (topology.node_section == 0) & (topology.node_layer == topo.INNER)
    ring = edges[base_inner[edges[:, 0]] & base_inner[edges[:, 1]]]
    if ring.shape[0] < 3:
        return float('nan')
    a = x[ring[:, 0], :2]
    b = x[ring[:, 1], :2]
    d = b - a
    # Closest point of each segment to the axis (origin of the xy plane).
    u = np.clip(-np.sum(a * d, axis=1) / np.maximum(np.sum(d * d, axis=1), 1e-300), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + u[:, None] * d, axis=1)))


def aperture_rays(radius_m, grid=APERTURE_GRID):
    """(x0, spacing, inside) of the aperture's ray grid over the disk of ``radius_m`` [m]
    about the axis: ray (i, j) stands at (x0 + (i + 1/2) spacing, x0 + (j + 1/2) spacing)
    [m]; ``inside`` [grid, grid] bool (row j, column i) marks the rays in the disk."""
    if not (radius_m > 0 and math.isfinite(radius_m)):
        raise ValueError(f'the mouth radius must be finite and > 0, got {radius_m!r}')
    if int(grid) != grid or grid < 1:
        raise ValueError(f'grid must be a positive integer, got {grid!r}')
    grid = int(grid)
    h = 2.0 * radius_m / grid
    c = -radius_m + (np.arange(grid) + 0.5) * h
    inside = c[None, :] ** 2 + c[:, None] ** 2 <= radius_m * radius_m
    return -radius_m, h, inside


def mouth_aperture(positions, triangles, radius_m, *, base_z_m=0.0, grid=APERTURE_GRID):
    """Open fraction [-] of the mouth (the disk of ``radius_m`` [m] about the z axis at
    height ``base_z_m`` [m]): the share of the grid's rays (:func:`aperture_rays`) whose
    vertical ray up from the base meets none of ``triangles`` [T, 3] at ``positions``
    [N, 3] m. A ray meets a triangle when its (x, y) lies in the triangle's projection
    (edges included) where the triangle is above the base. Vertical triangles (zero
    projected area) cover no ray of positive measure and are skipped."""
    x = np.ascontiguousarray(positions, dtype=np.float64)
    tri = np.ascontiguousarray(triangles, dtype=np.int64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f'positions must be [N, 3], got {x.shape}')
    if tri.ndim != 2 or tri.shape[1] != 3 or (tri.size and (tri.min() < 0
                                                             or tri.max() >= x.shape[0])):
        raise ValueError('triangles must be [T, 3] indices of the positions')
    x0, h, inside = aperture_rays(radius_m, grid)
    blocked = _blocked_rays(x, tri, x0, h, inside, float(base_z_m) + _ABOVE_BASE_M)
    return 1.0 - float(np.count_nonzero(blocked)) / float(np.count_nonzero(inside))


@njit(cache=True)
def _blocked_rays(x, triangles, x0, h, inside, floor_z):
    """[n, n] bool: the rays of ``inside`` (cell centres x0 + (i + 1/2) h) that meet a
    triangle above ``floor_z`` [m]. Each triangle is rasterised over the rays in its
    bounding box; a ray is in its projection when the three edge functions (twice the
    signed areas of the sub-triangles) all have the triangle's sign or are zero."""
    n = inside.shape[0]
    blocked = np.zeros((n, n), dtype=np.bool_)
    for t in range(triangles.shape[0]):
        a, b, c = triangles[t, 0], triangles[t, 1], triangles[t, 2]
        ax, ay, az = x[a, 0], x[a, 1], x[a, 2]
        bx, by, bz = x[b, 0], x[b, 1], x[b, 2]
        cx, cy, cz = x[c, 0], x[c, 1], x[c, 2]
        zmin = min(az, bz, cz)
        if max(az, bz, cz) <= floor_z:
            continue
        area2 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        if area2 == 0.0:
            continue
        s = 1.0 if area2 > 0.0 else -1.0
        i0 = max(int(math.ceil((min(ax, bx, cx) - x0) / h - 0.5)), 0)
        i1 = min(int(math.floor((max(ax, bx, cx) - x0) / h - 0.5)), n - 1)
        j0 = max(int(math.ceil((min(ay, by, cy) - x0) / h - 0.5)), 0)
        j1 = min(int(math.floor((max(ay, by, cy) - x0) / h - 0.5)), n - 1)
        for j in range(j0, j1 + 1):
            py = x0 + (j + 0.5) * h
            for i in range(i0, i1 + 1):
                if blocked[j, i] or not inside[j, i]:
                    continue
                px = x0 + (i + 0.5) * h
                w0 = ((bx - px) * (cy - py) - (by - py) * (cx - px)) * s
                w1 = ((cx - px) * (ay - py) - (cy - py) * (ax - px)) * s
                w2 = ((ax - px) * (by - py) - (ay - py) * (bx - px)) * s
                if w0 >= 0.0 and w1 >= 0.0 and w2 >= 0.0:
                    # Only a triangle reaching down to the floor needs its height here.
                    if zmin > floor_z or (w0 * az + w1 * bz + w2 * cz) / abs(area2) > floor_z:
                        blocked[j, i] = True
    return blocked


def corolla_diameter(positions, nodes=None):
    """Largest horizontal distance [m] between two of ``positions`` [N, 3] m (those of
    ``nodes`` when given): the diameter of the outline seen from above. Exact: the widths
    along 64 directions bound it from below, and only nodes far enough from the axis to
    reach past that bound (|p_i| + |p_j| >= it) are compared pairwise."""
    x = np.asarray(positions, dtype=np.float64)
    xy = x[:, :2] if nodes is None else x[nodes, :2]
    if xy.shape[0] < 2:
        return 0.0
    angle = np.pi * np.arange(64) / 64
    proj = xy @ np.stack([np.cos(angle), np.sin(angle)])   # [N, 64]
    lower = float(np.max(proj.max(axis=0) - proj.min(axis=0)))
    # Centred on its own middle the test is sharpest (the outline's centre may be off the
    # axis); distances do not change with the shift.
    mid = 0.5 * (xy.min(axis=0) + xy.max(axis=0))
    xy = xy - mid
    r = np.hypot(xy[:, 0], xy[:, 1])
    cand = xy[r >= lower - r.max() - 1e-12]
    best = lower
    # Pairwise over the candidates, in blocks so a round outline of all nodes stays small.
    for first in range(0, cand.shape[0], 512):
        block = cand[first:first + 512]
        d2 = np.sum((block[:, None, :] - cand[None, :, :]) ** 2, axis=2)
        best = max(best, math.sqrt(float(d2.max())))
    return best


def corolla_height(positions, base_z_m=0.0, nodes=None):
    """Highest point [m] of ``positions`` [N, 3] m (of ``nodes`` when given) above
    ``base_z_m`` [m]."""
    z = np.asarray(positions, dtype=np.float64)[:, 2]
    z = z if nodes is None else z[nodes]
    return float(z.max() - base_z_m)


def radius_profile(positions, edges, heights_m=PROFILE_HEIGHTS_M, base_z_m=0.0):
    """Silhouette radius r(z) [m] at each of ``heights_m`` [m] above ``base_z_m``: the
    largest horizontal distance from the z axis of the surface's cut by the plane at that
    height, from the surface ``edges`` [E, 2] at ``positions`` [N, 3] m: each edge crossing
    the plane gives its crossing point, an end on the plane itself. 0.0 where the plane
    meets no edge. float64 [len(heights_m)]."""
    x = np.ascontiguousarray(positions, dtype=np.float64)
    z = np.ascontiguousarray(heights_m, dtype=np.float64) + float(base_z_m)
    return _radius_profile(x, np.ascontiguousarray(edges, dtype=np.int64), z)


@njit(cache=True)
def _radius_profile(x, edges, heights):
    out = np.zeros(heights.shape[0])
    for e in range(edges.shape[0]):
        a, b = edges[e, 0], edges[e, 1]
        za, zb = x[a, 2], x[b, 2]
        lo, hi = min(za, zb), max(za, zb)
        for k in range(heights.shape[0]):
            z = heights[k]
            if z < lo or z > hi:
                continue
            if za == zb:        # in the plane: both ends are in the cut
                r = max(math.hypot(x[a, 0], x[a, 1]), math.hypot(x[b, 0], x[b, 1]))
            else:
                u = (z - za) / (zb - za)
                r = math.hypot(x[a, 0] + u * (x[b, 0] - x[a, 0]),
                               x[a, 1] + u * (x[b, 1] - x[a, 1]))
            if r > out[k]:
                out[k] = r
    return out


def tip_curls_sorted(positions, reference, topology, pillars):
    """Each pillar's curl [deg] since ``reference`` (:func:`.audit.pillar_curls_deg`),
    sorted ascending: which petal is which does not matter."""
    return np.sort(audit.pillar_curls_deg(positions, reference, topology, pillars))


def total_energy(model, positions, spring_rest_m):
    """Elastic energy at ``spring_rest_m`` [spring_count] m plus gravity's potential
    energy [J] of ``positions`` [node_count, 3] m (z from the base plane z = 0), as
    :meth:`.simulation.Simulation.energy`."""
    x = np.ascontiguousarray(positions, dtype=np.float64)
    e = spring_energy(x, model.spring_i, model.spring_j, model.spring_k,
                      np.ascontiguousarray(spring_rest_m, dtype=np.float64))
    return float(e - np.sum(model.gravity_force[:, 2] * x[:, 2]))


def prepare(model):
    """The per-model part of the descriptors (:class:`Prepared`), computed once and kept
    while the model lives."""
    got = _PREPARED.get(model)
    if got is not None:
        return got
    t = model.topology
    edges = surface_edges(t.triangles)
    base = model.bloom_positions[t.node_section == 0, 2]
    flower = model.config.scene == 'flower'
    radius = mouth_radius(model.bloom_positions, t, edges) if flower else float('nan')
    got = Prepared(triangles=np.ascontiguousarray(t.triangles), edges=edges,
                   surface_nodes=np.unique(t.triangles), base_z_m=float(base.mean()),
                   mouth_radius_m=radius,
                   pillars=int(model.config.pillar_count) if flower else 1,
                   reference=model.bloom_positions)
    _PREPARED[model] = got
    return got


def _positions_and_rest(state_or_positions, spring_rest_m):
    """(positions, rest lengths or None) from a Simulation, a State or an array."""
    obj = state_or_positions
    if hasattr(obj, 'positions') and hasattr(obj, 'spring_rest'):
        rest = obj.spring_rest if spring_rest_m is None else spring_rest_m
        return np.asarray(obj.positions, dtype=np.float64), rest
    return np.asarray(obj, dtype=np.float64), spring_rest_m


def describe(model, state_or_positions, *, spring_rest_m=None, heights_m=PROFILE_HEIGHTS_M,
             grid=APERTURE_GRID):
    """Every descriptor of ``model``'s flower in one flat, JSON-ready dict (see the module
    docstring for each definition and unit): ``aperture``, ``mouth_radius_m``,
    ``diameter_m``, ``height_m``, ``radius_profile_m`` (list, at ``heights_m``),
    ``tip_curl_deg`` (sorted list), ``energy_j``.

    ``state_or_positions``: a :class:`~.state.State` or
    :class:`~.simulation.Simulation` (its positions and rest lengths), or positions
    [node_count, 3] m (energy then needs ``spring_rest_m`` [spring_count] m, else None).
    ValueError for positions of the wrong shape or not finite."""
    prep = prepare(model)
    x, rest = _positions_and_rest(state_or_positions, spring_rest_m)
    n = model.topology.node_count
    if x.shape != (n, 3):
        raise ValueError(f'positions must be [{n}, 3] for this model, got {x.shape}')
    if not np.all(np.isfinite(x)):
        raise ValueError('positions must be finite')
    base = prep.base_z_m
    aperture = (None if not math.isfinite(prep.mouth_radius_m) else
                mouth_aperture(x, prep.triangles, prep.mouth_radius_m, base_z_m=base,
                               grid=grid))
    return {
        'aperture': aperture,
        'mouth_radius_m': prep.mouth_radius_m if math.isfinite(prep.mouth_radius_m) else None,
        'diameter_m': corolla_diameter(x, prep.surface_nodes),
        'height_m': corolla_height(x, base, prep.surface_nodes),
        'radius_profile_m': [float(r) for r in radius_profile(x, prep.edges, heights_m, base)],
        'tip_curl_deg': [float(c) + 0.0 for c in tip_curls_sorted(x, prep.reference,
                                                            model.topology, prep.pillars)],
        'energy_j': None if rest is None else total_energy(model, x, rest),
    }
