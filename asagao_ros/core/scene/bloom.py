"""Rest geometry: the bloom by construction (paper 2.3, Figs. 3-4).

An upright pillar of height L, tapering in width W_b -> W_t and thickness T_b -> T_t, gets
a contraction on its OUTER springs and is relaxed until it rests: the shorter outer layer
bends it outward (Fig. 3). The paper does not give that contraction; here it is
``bloom_outer_contraction`` x (section / D) ** ``bloom_profile_exponent`` (springs between
the layers take half), so the base stays a near-cylindrical tube and the rim flares, as a
morning glory does. Five bent pillars are placed radially around a base circle of radius R
(Fig. 4a) and membranes are spanned between them along the circle (Fig. 4b), stress-free.
The same assembly of upright pillars is the closed bud (:mod:`.opening`).

Local pillar frame: x radial (outward), y tangential (counter-clockwise), z the flower axis.
"""
import math

import numpy as np

from .topology import BETWEEN, INNER, OUTER, PILLAR_CORNERS

BETWEEN_SHARE = 0.5


def upright_pillar_positions(topology, *, height_m, width_base_m, width_tip_m,
                             thickness_base_m, thickness_tip_m, node_offset=0):
    """Node positions [m] of an upright pillar (nodes node_offset .. +4(D+1)) in its frame.

    The pillar's centre line is the z axis; the inner layer is at x = -T/2.
    """
    D = topology.sections
    x = np.zeros((4 * (D + 1), 3))
    for k, (column, layer) in enumerate(PILLAR_CORNERS):
        for s in range(D + 1):
            u = s / D
            w = width_base_m + (width_tip_m - width_base_m) * u
            t = thickness_base_m + (thickness_tip_m - thickness_base_m) * u
            n = k * (D + 1) + s
            x[n] = ((t / 2) if layer == 1 else (-t / 2), (w / 2) if column == 1 else (-w / 2),
                    height_m * u)
    return x


def bloom_rest_factors(topology, spring_subset, *, outer_contraction, profile_exponent):
    """Rest-length factors [-] that bend an upright pillar open: outer springs shortened."""
    idx = topology.spring_indices[spring_subset]
    sections = topology.node_section[idx].mean(axis=1) / topology.sections
    shrink = outer_contraction * sections ** profile_exponent
    layer = topology.spring_layer[spring_subset].copy()
    # Only springs that run along the rib (joining two cross-sections) bend it; shrinking
    # the outer face's width as well would curl the rib across and, where the contraction
    # grows along the rib, tip its lower half inward.
    secs = topology.node_section[idx]
    layer[secs[:, 0] == secs[:, 1]] = INNER
    factor = np.ones(idx.shape[0])
    factor[layer == OUTER] -= shrink[layer == OUTER]
    factor[layer == BETWEEN] -= BETWEEN_SHARE * shrink[layer == BETWEEN]
    return factor


def place_radially(local, angle_rad, radius_m):
    """Rotate a pillar from its local frame about z by ``angle_rad`` and move it out to
    ``radius_m`` [m] (the pillar's centre line at the base circle)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    out = np.empty_like(local)
    xr = local[:, 0] + radius_m
    out[:, 0] = c * xr - s * local[:, 1]
    out[:, 1] = s * xr + c * local[:, 1]
    out[:, 2] = local[:, 2]
    return out


def span_membrane(left, right, columns):
    """Own node positions [m] of a membrane between two pillar edges, along the circle.

    ``left`` and ``right`` are [D+1, 3] edge positions of one layer. The ``columns`` own
    columns are interpolated in cylindrical coordinates (radius, angle, height), so the
    membrane follows the funnel's round cross-section rather than a chord.
    Returns [columns, D+1, 3].
    """
    rl = np.hypot(left[:, 0], left[:, 1])
    rr = np.hypot(right[:, 0], right[:, 1])
    al = np.arctan2(left[:, 1], left[:, 0])
    ar = np.arctan2(right[:, 1], right[:, 0])
    ar = al + np.mod(ar - al, 2 * math.pi)  # counter-clockwise from left to right
    out = np.empty((columns, left.shape[0], 3))
    for j in range(columns):
        u = (j + 1) / (columns + 1)
        r = (1 - u) * rl + u * rr
        a = (1 - u) * al + u * ar
        out[j, :, 0] = r * np.cos(a)
        out[j, :, 1] = r * np.sin(a)
        out[j, :, 2] = (1 - u) * left[:, 2] + u * right[:, 2]
    return out


def assemble_flower(pillar_local, *, node_count, sections, pillar_count, membrane_columns,
                    base_radius_m):
    """Node positions [node_count, 3] m of a flower: ``pillar_local`` (one pillar's
    [4(D+1), 3] positions in its frame) placed radially ``pillar_count`` times around the
    base circle of radius ``base_radius_m``, and the membranes' own nodes spanned between
    neighbouring pillars (:func:`span_membrane`), in the node order of
    :func:`asagao_ros.core.topology.flower_topology`."""
    D, P, M = sections, pillar_count, membrane_columns
    n_pillar = 4 * (D + 1)
    x = np.zeros((node_count, 3))
    for p in range(P):
        x[p * n_pillar:(p + 1) * n_pillar] = place_radially(pillar_local, 2 * math.pi * p / P,
                                                            base_radius_m)
    base = P * n_pillar
    per_membrane = 2 * M * (D + 1)
    for m in range(P):
        left = m * n_pillar
        right = ((m + 1) % P) * n_pillar
        for layer in (0, 1):
            # Plus side of pillar m: corners (1, layer) -> index 1 + 2 layer.
            edge_l = x[left + (1 + 2 * layer) * (D + 1): left + (2 + 2 * layer) * (D + 1)]
            edge_r = x[right + (2 * layer) * (D + 1): right + (1 + 2 * layer) * (D + 1)]
            own = span_membrane(edge_l, edge_r, M)
            for j in range(M):
                start = base + m * per_membrane + (2 * j + layer) * (D + 1)
                x[start:start + D + 1] = own[j]
    return x
