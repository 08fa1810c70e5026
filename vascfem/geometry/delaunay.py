"""The Delaunay tetrahedralisation of a point set (TetGen through MeshPy: exact predicates, no joggle), and
the one conversion of MeshPy's arrays to numpy."""

from __future__ import annotations

from itertools import chain

import numpy as np

from vascfem.errors import MeshingError


def delaunay(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (tetrahedra (t, 4), neighbours (t, 4): the tetrahedron across each face, −1 on the hull) of
    the Delaunay tetrahedralisation of `points` (TetGen's switches: Q quiet, z indices from 0, n neighbours).

    Coincident points are given to TetGen once (a tetrahedron uses the first of them): TetGen drops a
    duplicate from its output and numbers the points after it one lower, which would scramble the tetrahedra.
    """
    from meshpy.tet import MeshInfo, Options, tetrahedralize

    distinct, first = _distinct_rows(points)
    info = MeshInfo()
    info.points.resize(len(distinct))
    put = info.points.__setitem__  # MeshPy's set_points, from Python floats: half its time (numpy rows convert slowly)
    for i, point in enumerate(distinct.tolist()):
        put(i, point)
    try:
        out = tetrahedralize(info, Options("Qzn"))
    except RuntimeError as err:
        raise MeshingError(f"the Delaunay tetrahedralisation of {len(points)} surface points failed ({err}); "
                           "check the surface with `vascfem info`") from None
    if len(out.points) != len(distinct):
        raise MeshingError(f"TetGen kept {len(out.points)} of {len(distinct)} distinct surface points (points "
                           "closer than its tolerance); check the surface with `vascfem info`")
    return first[meshpy_array(out.elements, np.int64, 4)], meshpy_array(out.neighbors, np.int64, 4)


def _distinct_rows(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return np.unique(points, axis=0, return_index=True) (the distinct rows sorted by x, then y, then z, and the
    first index of each) by a stable lexsort: the same arrays in half the time."""
    order = np.lexsort((points[:, 2], points[:, 1], points[:, 0]))
    rows = points[order]
    new = np.r_[True, (rows[1:] != rows[:-1]).any(axis=1)]
    return rows[new], order[new]


def meshpy_array(rows, dtype, width: int) -> np.ndarray:
    """Return a MeshPy array (a sequence of rows, without numpy's buffer protocol) as an (n, width) array."""
    return np.fromiter(chain.from_iterable(rows), dtype=dtype, count=width * len(rows)).reshape(-1, width)
