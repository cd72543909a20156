"""Shared geometry of the core, in Numba: one home for each concept the solvers and the
audit both need.

- :mod:`.triangle` a triangle's frame and plane (edges, unit normal, barycentric
  coordinates, a point's foot on the plane) and the point of a triangle closest to a
  point (:func:`.triangle.point_triangle_weights`)
- :mod:`.segment`  the closest points of two segments
- :mod:`.tets`     the signed volume of a tetrahedron, its gradient, and the split of a
  hexahedral cell into six tetrahedra (:data:`.tets.CELL_TETS`)
- :mod:`.grid`     the uniform-grid broad phase: pairs of overlapping axis-aligned boxes
- :mod:`.vector`   rows of [n, 3] arrays as 3-vectors (a force's scatter)

Floating point only: the audit's exact predicates (:mod:`..audit.predicates`) are a
deliberate second opinion and stay there. Imports nothing else of the core.
"""
