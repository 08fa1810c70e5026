"""Shape measures of the straight (corner-vertex) elements: triangle aspect ratio, tet radius ratio
and dihedral angles, and a prism shape measure.

Curved (quadratic) elements are measured on their corner vertices; whether the curved map is valid
is the Jacobian suite's job. Every measure is 1 for the ideal element and falls toward 0 (below 0
when inverted) as the element degenerates, except the aspect ratio f (1 ideal, grows) and angles.
"""

from __future__ import annotations

import numpy as np

from vascfem.elements import LINEAR
from vascfem.geometry.topology import frobenius_aspect_ratio
from vascfem.volume.measures import tet_dihedral_angles, tet_radius_ratio, wedge_shape

from verification.metric import Metric

triangle_aspect_ratio = frobenius_aspect_ratio
"""f = (e1² + e2² + e3²) / (4√3·A) per triangle (1 for equilateral)."""


def quality_metrics(points: np.ndarray, blocks: dict[str, np.ndarray], wall: np.ndarray | None) -> list[Metric]:
    """Return the shape metrics of the tet and wedge blocks ({cell type: connectivity}, linear or
    quadratic: measured on the corners) and of the wall triangles (corner connectivity or None)."""
    out = []
    types = {LINEAR.get(t, t): t for t in blocks}
    if wall is not None and len(wall):
        out.append(Metric("wall_aspect_ratio", "wall triangle aspect ratio f (1 = equilateral)",
                          triangle_aspect_ratio(points, wall), "wall facet", points[wall].mean(1), bad="high"))
    tets = blocks.get(types.get("tetra"))
    if tets is not None and len(tets):
        loc = points[tets[:, :4]].mean(1)
        angles = tet_dihedral_angles(points, tets)
        out += [
            Metric("tet_radius_ratio", "tet radius ratio 3·r_in/R (1 = regular; Gmsh's gamma)",
                   tet_radius_ratio(points, tets), types["tetra"], loc),
            Metric("tet_min_dihedral", "tet minimum dihedral angle (deg; regular 70.53)", angles.min(1),
                   types["tetra"], loc),
            Metric("tet_max_dihedral", "tet maximum dihedral angle (deg; regular 70.53)", angles.max(1),
                   types["tetra"], loc, bad="high"),
        ]
    wedges = blocks.get(types.get("wedge"))
    if wedges is not None and len(wedges):
        out.append(Metric("wedge_shape", "prism shape min(corner scaled Jacobian, 1/f of its triangles)",
                          wedge_shape(points, wedges), types["wedge"], points[wedges[:, :6]].mean(1)))
    return out
