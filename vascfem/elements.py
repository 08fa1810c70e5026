"""Internal node order of every cell type: the one table all stages and writers agree on.

Corner vertices first, then one node per edge in the order of `EDGES`, then one node per quad
face in the order of `FACES` (wedge18 and quad9 only). The internal order equals Gmsh's (MSH 4.1)
order, so the Gmsh writer needs no permutation; every other writer permutes from this table
(`vascfem/base/node_order.py`).

Orientation: tets have positive signed volume det[x1-x0, x2-x0, x3-x0] > 0. Wedges follow
Gmsh/Basix: the normal of the bottom triangle (0, 1, 2) by the right-hand rule points toward the
top triangle (3, 4, 5) (VTK uses the mirror convention). Surface facets are oriented with normals
pointing out of the domain.
"""

import numpy as np

LINEAR = {"triangle6": "triangle", "quad9": "quad", "tetra10": "tetra", "wedge18": "wedge"}
"""Quadratic cell type -> its linear type."""

QUADRATIC = {v: k for k, v in LINEAR.items()}

N_CORNERS = {"triangle": 3, "quad": 4, "tetra": 4, "wedge": 6}

EDGES = {
    "triangle": np.array([(0, 1), (1, 2), (0, 2)]),
    "quad": np.array([(0, 1), (1, 2), (2, 3), (0, 3)]),
    "tetra": np.array([(0, 1), (1, 2), (0, 2), (0, 3), (2, 3), (1, 3)]),
    "wedge": np.array([(0, 1), (0, 2), (0, 3), (1, 2), (1, 4), (2, 5), (3, 4), (3, 5), (4, 5)]),
}
"""Edges of each linear cell as pairs of corner indices, in node order of the quadratic cell."""

FACES = {
    "quad": np.array([(0, 1, 2, 3)]),
    "wedge": np.array([(0, 1, 4, 3), (0, 2, 5, 3), (1, 2, 5, 4)]),
}
"""Quad faces that carry a face node (quad9, wedge18), in node order."""

BOUNDARY_FACES = {
    "tetra": [("triangle", (1, 2, 3)), ("triangle", (0, 3, 2)), ("triangle", (0, 1, 3)), ("triangle", (0, 2, 1))],
    "wedge": [
        ("triangle", (0, 2, 1)),
        ("triangle", (3, 4, 5)),
        ("quad", (0, 1, 4, 3)),
        ("quad", (1, 2, 5, 4)),
        ("quad", (0, 3, 5, 2)),
    ],
}
"""Faces of each linear cell, ordered so that their normals point out of the cell."""

N_NODES = {
    "triangle": 3, "quad": 4, "tetra": 4, "wedge": 6,
    "triangle6": 6, "quad9": 9, "tetra10": 10, "wedge18": 18,
}
