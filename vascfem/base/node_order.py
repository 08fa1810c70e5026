"""Node-order permutations from the internal order (`vascfem.elements`, = Gmsh's) to each format.

One table: `PERMUTATIONS[convention][cell_type]` is an index array `p` with
`cells_in_format = cells_internal[:, p]`. Conventions:

- "vtk": VTK (.vtu) and XDMF (which uses VTK's order). tetra10 swaps the last two edge nodes
  ((2,3) and (1,3)); wedge18 reorders its edge nodes to VTK's (0,1) (1,2) (2,0) (3,4) (4,5) (5,3)
  (0,3) (1,4) (2,5) and face nodes to (0,1,4,3) (1,2,5,4) (2,0,3,5). Wedge corners are NOT
  mirrored: VTK's parametric coordinates (vtkCell.GetParametricCoords) put (0, 1, 2) at t = 0 and
  (3, 4, 5) at t = 1 with the same handedness as Gmsh, and VTK 9.7's vtkWedge face table, its
  vtkCellSizeFilter and vtkMeshQuality all give positive volume in that convention. The "mirror"
  of REFERENCE.md §7 is the vtkWedge *documentation*, older VTK releases (a VTK 9.0-era
  vtkWedge.cxx lists face 0 as (0,1,2), outward) and meshio; those report our linear wedges with
  negative volume.
- "basix": DOLFINx/Basix, its in-memory geometry order (DOLFINx *reads* XDMF in VTK order and
  permutes itself). Basix numbers tet edges (2,3),(1,3),(1,2),(0,3),(0,2),(0,1) and triangle edges
  (1,2),(0,2),(0,1); prisms equal Gmsh's.
- "skfem": scikit-fem's MeshTet2 takes tet10 with edge nodes in its reference edge order
  (0,1),(1,2),(0,2),(0,3),(1,3),(2,3) (skfem/refdom.py RefTet.edges) = VTK's order.

Every row is checked in tests/test_exporters.py against the format's own reference-node
coordinates (VTK `GetParametricCoords`, Basix `element.points`) or by reading files back.
"""

import numpy as np

_IDENTITY = {name: np.arange(n) for name, n in
             {"triangle": 3, "quad": 4, "tetra": 4, "triangle6": 6, "quad9": 9}.items()}

_TETRA10_VTK = np.array([0, 1, 2, 3, 4, 5, 6, 7, 9, 8])
_WEDGE18_VTK = np.array([0, 1, 2, 3, 4, 5, 6, 9, 7, 12, 14, 13, 8, 10, 11, 15, 17, 16])
"""VTK edges (0,1) (1,2) (2,0) (3,4) (4,5) (5,3) (0,3) (1,4) (2,5) are the internal edge nodes
6 9 7 12 14 13 8 10 11; VTK faces (0,1,4,3) (1,2,5,4) (2,0,3,5) the internal face nodes 15 17 16."""

PERMUTATIONS = {
    "gmsh": {**_IDENTITY, "wedge": np.arange(6), "tetra10": np.arange(10), "wedge18": np.arange(18)},
    "vtk": {**_IDENTITY, "wedge": np.arange(6), "tetra10": _TETRA10_VTK, "wedge18": _WEDGE18_VTK},
    "basix": {"triangle": np.arange(3), "tetra": np.arange(4), "wedge": np.arange(6),
              "triangle6": np.array([0, 1, 2, 4, 5, 3]),
              "tetra10": np.array([0, 1, 2, 3, 8, 9, 5, 7, 6, 4]),
              "wedge18": np.arange(18)},
    "skfem": {"tetra": np.arange(4), "tetra10": _TETRA10_VTK},
}


def to_format(cells: np.ndarray, cell_type: str, convention: str) -> np.ndarray:
    """Return the cells reordered into `convention`'s node order: cells[:, PERMUTATIONS[c][type]]."""
    return np.ascontiguousarray(cells[:, PERMUTATIONS[convention][cell_type]])


def from_format(cells: np.ndarray, cell_type: str, convention: str) -> np.ndarray:
    """Return the cells reordered from `convention`'s node order back into the internal order."""
    return np.ascontiguousarray(cells[:, np.argsort(PERMUTATIONS[convention][cell_type])])
