"""Independent audit of a petal state: surface self-intersections, inverted cells, curl.

This is the oracle the tests and benchmarks judge the solver by, so it shares no code with
the solvers (nothing from dynamics/ or newton/; only the floating-point geometry of
:mod:`..geometry`: the grid broad phase, which skips only pairs with disjoint boxes, the
tet volume and the cell split) and makes no topology exclusions of its own beyond what
geometry forces:

- :func:`self_intersections` counts every (surface edge, surface triangle) pair that share
  no node and where the edge passes through the triangle, over the whole mesh. The
  segment-triangle test uses only the signs of 3x3 determinants (:func:`orient3d`), which
  are exact: a floating-point filter with Shewchuk's error bound, and exact expansion
  arithmetic when the filter cannot decide.
- :func:`inverted_cells` and :func:`negative_volume_cells` split each hexahedral cell
  into six tetrahedra (:data:`CELL_TETS`, the split the rest-state solver guards) and
  compare their orientation to a reference state (the bloom).
- :func:`pillar_curls_deg` measures a rib's roll as a sum of small rotations between
  consecutive cross-sections, so it cannot jump by 360 deg the way an unwrapped tip angle
  can.
- :func:`weld_points` turns a published TRIANGLE_LIST back into an indexed mesh, so the
  Marker itself can be audited.

Positions ``x`` are [node_count, 3] float64 in metres throughout.
"""
from .crossings import (self_intersections, self_intersection_pairs,  # noqa: F401
                        surface_edges, weld_points)
from .cells import (CELL_TETS, cell_tet_volumes, cell_tet_signs,  # noqa: F401
                    inverted_cells, negative_volume_cells)
from .curls import pillar_curls_deg  # noqa: F401
from .predicates import orient3d  # noqa: F401
from .penetration import count_embedded_nodes  # noqa: F401
