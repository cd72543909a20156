"""A rib's roll as a sum of small rotations between consecutive cross-sections.
"""
import numpy as np
from numba import njit
from ..scene.topology import PILLAR, PILLAR_CORNERS

# ----- curl -------------------------------------------------------------------------------
def _pillar_corner_nodes(topology, pillar_count):
    """[pillar_count, 4, D+1] node indices of the pillar corners (PILLAR_CORNERS order),
    checked against the topology's own node tables."""
    D = topology.sections
    n_pillar = 4 * (D + 1)
    if pillar_count < 1 or pillar_count * n_pillar > topology.node_count:
        raise ValueError(f'pillar_count {pillar_count} does not fit {topology.node_count} nodes')
    idx = (np.arange(pillar_count)[:, None, None] * n_pillar
           + np.arange(4)[None, :, None] * (D + 1) + np.arange(D + 1)[None, None, :])
    layers = np.array([layer for _, layer in PILLAR_CORNERS])
    ok = (np.all(topology.node_part[idx] == PILLAR)
          and np.all(topology.node_part_index[idx] == np.arange(pillar_count)[:, None, None])
          and np.all(topology.node_section[idx] == np.arange(D + 1)[None, None, :])
          and np.all(topology.node_layer[idx] == layers[None, :, None]))
    cols = topology.node_column[idx]
    ok = ok and np.all(cols == cols[:, :, :1])
    ok = ok and all(len(set(cols[p, :, 0].tolist())) == 4 for p in range(pillar_count))
    if not ok:
        raise ValueError('the topology does not start with pillars laid out as '
                         'p*4*(D+1) + corner*(D+1) + section (PILLAR_CORNERS order)')
    return idx


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _pillar_total_rotation(x, idx):
    """[pillar_count] total rotation [rad] of the thickness axis about the width axis,
    summed over consecutive cross-sections from base to tip."""
    columns = np.array([c for c, _ in PILLAR_CORNERS])
    layers = np.array([l for _, l in PILLAR_CORNERS])
    p = x[idx]                                          # [P, 4, D+1, 3]
    right = p[:, columns == 1].mean(axis=1)             # [P, D+1, 3]
    left = p[:, columns == 0].mean(axis=1)
    inner = p[:, layers == 0].mean(axis=1)
    outer = p[:, layers == 1].mean(axis=1)
    w = _unit(right - left)
    t = inner - outer
    t = t - np.sum(t * w, axis=-1, keepdims=True) * w
    axis = _unit(w[:, :-1] + w[:, 1:])                  # [P, D, 3]
    t0 = t[:, :-1]
    t1 = t[:, 1:]
    t0 = t0 - np.sum(t0 * axis, axis=-1, keepdims=True) * axis
    t1 = t1 - np.sum(t1 * axis, axis=-1, keepdims=True) * axis
    sin = np.sum(np.cross(t0, t1) * axis, axis=-1)
    cos = np.sum(t0 * t1, axis=-1)
    return np.arctan2(sin, cos).sum(axis=1)


def pillar_curls_deg(x, reference_x, topology, pillar_count):
    """How far each pillar has rolled since ``reference_x`` [deg], positive when the rib
    tip rolls toward the flower axis (+z through the origin; pillars stand out and up from
    it), negative when it opens away from it. float64 [pillar_count].

    The first ``pillar_count`` parts of ``topology`` must be pillars, node
    ``p*4*(D+1) + corner*(D+1) + s`` (corners in PILLAR_CORNERS order, section s = 0..D);
    this is checked against the node tables. At every cross-section s a frame is built:
    width axis w_s = mean(right corners) - mean(left corners) (pointing counter-clockwise
    around the flower axis), thickness axis t_s = mean(inner) - mean(outer) made
    orthogonal to w_s. Between consecutive cross-sections, with w_hat the normalised mean
    of their unit width axes and both thickness axes projected on the plane normal to
    w_hat, the signed rotation is atan2((t_s x t_{s+1}) . w_hat, t_s . t_{s+1}); a rib's
    total rotation is the sum over s, and the curl is the change of that total against
    the reference. Rotation about +w_hat bends the rib outward, so the curl is its negative.

    Why it cannot jump: each increment lies in (-180, 180] deg and is small (about the
    rib's total bend / D) while cells stay intact; it would pass 180 deg only if two
    consecutive cross-sections turned face to face, which inverts the cell between them.
    So a rib rolled past 180 or 360 deg keeps counting continuously, where an unwrapped
    tip-segment angle can jump by 360 deg when a middle segment passes the vertical.

    This follows the cross-sections, not the centre line: where the cells shear (the
    inner layer shortened more than the outer), the two turn by different angles (on the
    wilting pillar they differ by some ten per cent).
    """
    idx = _pillar_corner_nodes(topology, int(pillar_count))
    now = _pillar_total_rotation(np.asarray(x, dtype=np.float64), idx)
    ref = _pillar_total_rotation(np.asarray(reference_x, dtype=np.float64), idx)
    return -np.degrees(now - ref)
