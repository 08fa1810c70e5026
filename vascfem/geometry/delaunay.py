"""The Delaunay tetrahedralisation of a point set (TetGen through MeshPy: exact predicates, no joggle), and
the one conversion of MeshPy's arrays to numpy."""

from __future__ import annotations

from itertools import chain

import numpy as np

from vascfem.errors import MeshingError


def delaunay(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (tetrahedra (t, 4), neighbours (t, 4): the tetrahedron across each face, −1 on the hull) of
    the Delaunay tetrahedralisation of `points` (TetGen's switches: Q quiet, z indices from 0, n neighbours)."""
    from meshpy.tet import MeshInfo, Options, tetrahedralize

    info = MeshInfo()
    info.set_points(points)
    try:
        out = tetrahedralize(info, Options("Qzn"))
    except RuntimeError as err:
        raise MeshingError(f"the Delaunay tetrahedralisation of {len(points)} surface points failed ({err}); "
                           "check the surface with `vascfem info`") from None
    return meshpy_array(out.elements, np.int64, 4), meshpy_array(out.neighbors, np.int64, 4)


def meshpy_array(rows, dtype, width: int) -> np.ndarray:
    """Return a MeshPy array (a sequence of rows, without numpy's buffer protocol) as an (n, width) array."""
    return np.fromiter(chain.from_iterable(rows), dtype=dtype, count=width * len(rows)).reshape(-1, width)
