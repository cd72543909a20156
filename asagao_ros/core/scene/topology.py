"""Topology of the mass-spring flower: nodes, springs and surface triangles (paper 2.2-2.3).

A part (pillar or membrane) is a stack of D sections S_1..S_D between D+1 cross-sections,
two layers thick (inner, facing the flower axis; outer). Every hexahedral cell between two
consecutive cross-sections is fully connected: 12 edges, 12 face diagonals, 4 body
diagonals, a spring shared by two cells counted once. At D = 20 this gives exactly the
paper's Table 1: pillar 84 nodes / 446 springs / 164 triangles, membrane 126 / 1279 / 336,
flower (5 pillars, 5 membranes of 3 own node columns) 1050 / 8625 / 2500.

Everything here is integer bookkeeping; geometry lives in :mod:`asagao_ros.core.bloom`.
"""
from dataclasses import dataclass

import numpy as np

# Spring kind (Table 2 rows): along the rib (k_pv), across in a cross-section (k_ph),
# diagonal (k_pd: face and body diagonals).
ALONG, ACROSS, DIAGONAL = 0, 1, 2
# Part a node or spring belongs to.
PILLAR, MEMBRANE = 0, 1
# Layer role. A spring joining two inner-layer nodes is INNER, two outer-layer nodes OUTER,
# anything through the thickness (edges and diagonals that cross layers) is BETWEEN.
INNER, OUTER, BETWEEN = 0, 1, 2

# Pillar cross-section corners: column (0 = minus side, 1 = plus side, counter-clockwise
# around the flower axis) and layer (0 inner, 1 outer).
PILLAR_CORNERS = ((0, 0), (1, 0), (0, 1), (1, 1))  # inner-left, inner-right, outer-left, outer-right


@dataclass(frozen=True)
class Topology:
    """Node, spring and triangle tables of a scene, structure-of-arrays.

    Node arrays have shape [node_count]; spring arrays [spring_count]; triangles
    [triangle_count, 3]. ``node_column`` is a unique id per line of nodes running base to
    tip (``node_section`` 0 = base cross-section, D = tip).
    """

    sections: int
    node_section: np.ndarray       # int32, 0..D
    node_layer: np.ndarray         # int8, INNER or OUTER
    node_part: np.ndarray          # int8, PILLAR or MEMBRANE
    node_part_index: np.ndarray    # int32, which pillar / membrane
    node_column: np.ndarray        # int32, unique id of the base-to-tip line of the node
    spring_indices: np.ndarray     # int32 [spring_count, 2]
    spring_kind: np.ndarray        # int8, ALONG / ACROSS / DIAGONAL
    spring_part: np.ndarray        # int8, PILLAR if both ends are pillar nodes
    spring_layer: np.ndarray       # int8, INNER / OUTER / BETWEEN
    triangles: np.ndarray          # int32 [triangle_count, 3]
    triangle_part: np.ndarray      # int8
    cells: np.ndarray              # int32 [cell_count, 8], corner (a, b, l) at a*4 + b*2 + l
    cell_part_index: np.ndarray    # int32, flat part id (pillars first, then membranes)

    @property
    def node_count(self):
        """Number of mass nodes."""
        return int(self.node_section.shape[0])

    @property
    def spring_count(self):
        """Number of springs."""
        return int(self.spring_indices.shape[0])

    @property
    def triangle_count(self):
        """Number of surface triangles."""
        return int(self.triangles.shape[0])


class _Builder:
    """Accumulates nodes, deduplicated springs, triangles and cells."""

    def __init__(self, sections):
        self.sections = sections
        self.nodes = []      # (section, layer, part, part_index, column)
        self.columns = 0
        self.springs = {}    # (min, max) -> (kind, part, layer)
        self.triangles = []  # (a, b, c, part)
        self.cells = []
        self.cell_parts = []

    def add_column(self, layer, part, part_index):
        """Add a base-to-tip line of D+1 nodes; return their indices."""
        first = len(self.nodes)
        column = self.columns
        self.columns += 1
        for section in range(self.sections + 1):
            self.nodes.append((section, layer, part, part_index, column))
        return list(range(first, first + self.sections + 1))

    def add_cell(self, corner, flat_part):
        """Fully connect a hexahedral cell. ``corner[a][b][l]`` is the node at section
        offset a, across offset b, layer l. Springs already present keep their first owner.
        """
        pts = [(a, b, l) for a in (0, 1) for b in (0, 1) for l in (0, 1)]
        self.cells.append([corner[a][b][l] for (a, b, l) in pts])
        self.cell_parts.append(flat_part)
        for p in range(8):
            for q in range(p + 1, 8):
                (a1, b1, l1), (a2, b2, l2) = pts[p], pts[q]
                i, j = corner[a1][b1][l1], corner[a2][b2][l2]
                key = (min(i, j), max(i, j))
                if key in self.springs:
                    continue
                da, db, dl = abs(a1 - a2), abs(b1 - b2), abs(l1 - l2)
                if da + db + dl == 1:
                    kind = ALONG if da else ACROSS
                else:
                    kind = DIAGONAL
                part = PILLAR if self.nodes[i][2] == PILLAR and self.nodes[j][2] == PILLAR else MEMBRANE
                li, lj = self.nodes[i][1], self.nodes[j][1]
                layer = li if li == lj else BETWEEN
                self.springs[key] = (kind, part, layer)

    def add_quad(self, a, b, c, d, part):
        """Two triangles (a, b, c) and (a, c, d) of the quad a-b-c-d."""
        self.triangles.append((a, b, c, part))
        self.triangles.append((a, c, d, part))

    def build(self):
        """Freeze into a :class:`Topology`."""
        nodes = np.array(self.nodes, dtype=np.int64).reshape(-1, 5)
        keys = sorted(self.springs)
        vals = np.array([self.springs[k] for k in keys], dtype=np.int64).reshape(-1, 3)
        tris = np.array(self.triangles, dtype=np.int64).reshape(-1, 4)
        return Topology(
            sections=self.sections,
            node_section=nodes[:, 0].astype(np.int32),
            node_layer=nodes[:, 1].astype(np.int8),
            node_part=nodes[:, 2].astype(np.int8),
            node_part_index=nodes[:, 3].astype(np.int32),
            node_column=nodes[:, 4].astype(np.int32),
            spring_indices=np.array(keys, dtype=np.int32).reshape(-1, 2),
            spring_kind=vals[:, 0].astype(np.int8),
            spring_part=vals[:, 1].astype(np.int8),
            spring_layer=vals[:, 2].astype(np.int8),
            triangles=tris[:, :3].astype(np.int32),
            triangle_part=tris[:, 3].astype(np.int8),
            cells=np.array(self.cells, dtype=np.int32).reshape(-1, 8),
            cell_part_index=np.array(self.cell_parts, dtype=np.int32),
        )


def _add_pillar(builder, pillar_index):
    """Add one pillar; return its corner columns as ``cols[column][layer] -> node list``."""
    cols = [[None, None], [None, None]]
    for column, layer in PILLAR_CORNERS:
        cols[column][layer] = builder.add_column(layer, PILLAR, pillar_index)
    D = builder.sections
    for s in range(D):
        corner = [[[cols[b][l][s + a] for l in (0, 1)] for b in (0, 1)] for a in (0, 1)]
        builder.add_cell(corner, pillar_index)
    # Surface: inner face (layer 0), outer face (layer 1), minus and plus side faces.
    for s in range(D):
        il0, ir0, ol0, or0 = (cols[c][l][s] for c, l in PILLAR_CORNERS)
        il1, ir1, ol1, or1 = (cols[c][l][s + 1] for c, l in PILLAR_CORNERS)
        builder.add_quad(il0, il1, ir1, ir0, PILLAR)   # inner, normal toward the axis
        builder.add_quad(ol0, or0, or1, ol1, PILLAR)   # outer
        builder.add_quad(il0, ol0, ol1, il1, PILLAR)   # minus side
        builder.add_quad(ir0, ir1, or1, or0, PILLAR)   # plus side
    for s, flip in ((0, False), (D, True)):
        il, ir, ol, orr = (cols[c][l][s] for c, l in PILLAR_CORNERS)
        if flip:
            builder.add_quad(il, ir, orr, ol, PILLAR)
        else:
            builder.add_quad(il, ol, orr, ir, PILLAR)
    return cols


def _add_membrane(builder, membrane_index, flat_part, left_edge, right_edge, columns):
    """Add a membrane of ``columns`` own node columns between two pillar edges.

    ``left_edge[layer]`` and ``right_edge[layer]`` are the node lists of the facing pillar
    edges. Returns the membrane's own columns ``own[j][layer]``.
    """
    own = [[builder.add_column(l, MEMBRANE, membrane_index) for l in (0, 1)]
           for _ in range(columns)]
    lattice = [left_edge] + own + [right_edge]
    D = builder.sections
    for s in range(D):
        for k in range(columns + 1):
            corner = [[[lattice[k + b][l][s + a] for l in (0, 1)] for b in (0, 1)] for a in (0, 1)]
            builder.add_cell(corner, flat_part)
    for s in range(D):
        for k in range(columns + 1):
            a0, b0 = lattice[k], lattice[k + 1]
            builder.add_quad(a0[0][s], a0[0][s + 1], b0[0][s + 1], b0[0][s], MEMBRANE)  # inner
            builder.add_quad(a0[1][s], b0[1][s], b0[1][s + 1], a0[1][s + 1], MEMBRANE)  # outer
    for s, flip in ((0, False), (D, True)):
        for k in range(columns + 1):
            a0, b0 = lattice[k], lattice[k + 1]
            if flip:
                builder.add_quad(a0[0][s], b0[0][s], b0[1][s], a0[1][s], MEMBRANE)
            else:
                builder.add_quad(a0[0][s], a0[1][s], b0[1][s], b0[0][s], MEMBRANE)
    return own


def pillar_topology(sections=20):
    """One pillar (rib) of ``sections`` sections: 4(D+1) nodes, 22D+6 springs, 8D+4 triangles."""
    _check_counts(sections, 1, 1)
    builder = _Builder(sections)
    _add_pillar(builder, 0)
    return builder.build()


def membrane_topology(sections=20, columns=3):
    """One membrane with its two bounding pillar edges as anchors, counted as in Table 1.

    The anchor edges (2 x 2 columns of D+1 nodes) are included as nodes so that the part
    can be simulated on its own; :func:`part_counts` gives the membrane's own counts.
    """
    _check_counts(sections, columns, 1)
    builder = _Builder(sections)
    left = [builder.add_column(l, PILLAR, 0) for l in (0, 1)]
    right = [builder.add_column(l, PILLAR, 1) for l in (0, 1)]
    _add_membrane(builder, 0, 0, left, right, columns)
    return builder.build()


def flower_topology(sections=20, columns=3, pillars=5):
    """The whole flower: ``pillars`` pillars placed radially and a membrane between each
    neighbouring pair (counter-clockwise). Node order: all pillars, then all membranes.
    """
    _check_counts(sections, columns, pillars)
    builder = _Builder(sections)
    edges = [_add_pillar(builder, p) for p in range(pillars)]
    for m in range(pillars):
        plus_edge = edges[m][1]                      # pillar m's counter-clockwise side
        minus_edge = edges[(m + 1) % pillars][0]     # next pillar's clockwise side
        _add_membrane(builder, m, pillars + m, plus_edge, minus_edge, columns)
    return builder.build()


def part_counts(sections=20, columns=3):
    """Closed-form own counts per part (Table 1's rule), for checking the builders.

    Returns ``{'pillar': (nodes, springs, triangles), 'membrane': (...)}``; a membrane's
    springs and triangles include those that attach it to the pillars.
    """
    D, M = sections, columns
    C = M + 1  # cells across a membrane
    pillar = (4 * (D + 1), 22 * D + 6, 8 * D + 4)
    membrane = (
        2 * M * (D + 1),
        (2 * C + M) * (D + 1) + 2 * M * D + 4 * C * D + 2 * M * D + 2 * C * (D + 1) + 4 * C * D,
        4 * C * D + 4 * C,
    )
    return {'pillar': pillar, 'membrane': membrane}


def _check_counts(sections, columns, pillars):
    if int(sections) != sections or sections < 1:
        raise ValueError(f'sections (D) must be a positive integer, got {sections!r}')
    if int(columns) != columns or columns < 0:
        raise ValueError(f'membrane columns must be a non-negative integer, got {columns!r}')
    if int(pillars) != pillars or pillars < 1:
        raise ValueError(f'pillar count must be a positive integer, got {pillars!r}')


def node_neighbours(topology):
    """Spring neighbours of every node as CSR arrays ``(ptr [N+1], idx [...])``, sorted."""
    n = topology.node_count
    i, j = topology.spring_indices[:, 0], topology.spring_indices[:, 1]
    src = np.concatenate([i, j])
    dst = np.concatenate([j, i])
    order = np.lexsort((dst, src))
    src, dst = src[order], dst[order]
    ptr = np.zeros(n + 1, dtype=np.int32)
    np.add.at(ptr, src + 1, 1)
    return np.cumsum(ptr).astype(np.int32), dst.astype(np.int32)
