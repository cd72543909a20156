"""Inverted cells: each hexahedral cell split into six tetrahedra (the split the
rest-state solver guards, :data:`..geometry.tets.CELL_TETS`), their orientation compared
with a reference state (the bloom).
"""
import numpy as np
from numba import njit
from ..geometry.tets import CELL_TETS, tet_volume
from .predicates import orient3d_tuples, row_tuple

# ----- cell inversion --------------------------------------------------------------------
@njit(cache=True)
def _tet_volumes(x, cells, tets):
    n = cells.shape[0]
    vol = np.empty((n, tets.shape[0]))
    for c in range(n):
        for t in range(tets.shape[0]):
            vol[c, t] = tet_volume(x, cells[c, tets[t, 0]], cells[c, tets[t, 1]],
                                   cells[c, tets[t, 2]], cells[c, tets[t, 3]])
    return vol


@njit(cache=True)
def _tet_orientations(x, cells, tets):
    n = cells.shape[0]
    sign = np.empty((n, tets.shape[0]), dtype=np.int8)
    for c in range(n):
        for t in range(tets.shape[0]):
            n0, n1 = cells[c, tets[t, 0]], cells[c, tets[t, 1]]
            n2, n3 = cells[c, tets[t, 2]], cells[c, tets[t, 3]]
            sign[c, t] = orient3d_tuples(row_tuple(x, n0), row_tuple(x, n1), row_tuple(x, n2),
                                         row_tuple(x, n3))
    return sign


def _cells_array(cells):
    return np.ascontiguousarray(cells, dtype=np.int64).reshape(-1, 8)


def cell_tet_volumes(x, cells):
    """Signed volumes [m^3] of the :data:`CELL_TETS` tetrahedra of every cell.

    ``x`` [node_count, 3] m; ``cells`` int [cell_count, 8]. Returns float64
    [cell_count, 6] (floating point; the signs used by the counts below are exact).
    """
    return _tet_volumes(np.ascontiguousarray(x, dtype=np.float64), _cells_array(cells),
                        CELL_TETS)


def cell_tet_signs(reference_x, cells):
    """Exact orientation (+1, -1, or 0 if degenerate) of every :data:`CELL_TETS`
    tetrahedron at a reference state, int8 [cell_count, 6].

    The reference (the bloom) defines what "not inverted" means, since a part's corner
    ordering may make all its tetrahedra negative (a mirrored part). A tetrahedron already
    flat at the reference gets 0 and makes its cell count as inverted in every state.
    """
    return _tet_orientations(np.ascontiguousarray(reference_x, dtype=np.float64),
                             _cells_array(cells), CELL_TETS)


def inverted_cells(x, cells, signs):
    """Number of cells with at least one tetrahedron flat or turned inside out relative to
    ``signs`` (:func:`cell_tet_signs` of the reference): exact orientation times reference
    sign <= 0. A corner pushed through the cell's opposite face inverts the tetrahedra
    that hold it."""
    now = _tet_orientations(np.ascontiguousarray(x, dtype=np.float64), _cells_array(cells),
                            CELL_TETS)
    bad = (now.astype(np.int16) * np.asarray(signs, dtype=np.int16)) <= 0
    return int(np.count_nonzero(bad.any(axis=1)))


def negative_volume_cells(x, cells, signs):
    """Number of cells whose total signed volume, sum over the six tetrahedra of volume
    times reference sign [m^3], is <= 0: the whole cell turned inside out, a coarser
    measure than :func:`inverted_cells` (a single pushed-in corner usually leaves it
    positive)."""
    vol = cell_tet_volumes(x, cells)
    total = (vol * np.asarray(signs, dtype=np.float64)).sum(axis=1)
    return int(np.count_nonzero(total <= 0.0))
