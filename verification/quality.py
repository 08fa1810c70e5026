"""Shape measures of the straight (corner-vertex) elements: triangle aspect ratio, tet radius ratio
and dihedral angles, and a prism shape measure.

Curved (quadratic) elements are measured on their corner vertices; whether the curved map is valid
is the Jacobian suite's job. Every measure is 1 for the ideal element and falls toward 0 (below 0
when inverted) as the element degenerates, except the aspect ratio f (1 ideal, grows) and angles.
"""

from __future__ import annotations

import numpy as np

from vascfem.elements import EDGES, LINEAR
from vascfem.topology import frobenius_aspect_ratio

from .metric import Metric

triangle_aspect_ratio = frobenius_aspect_ratio
"""f = (e1² + e2² + e3²) / (4√3·A) per triangle (1 for equilateral)."""

TET_FACES = np.array([(1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1)])
"""Face k is opposite vertex k, oriented outward for a positive tet."""

WEDGE_CORNERS = np.array([(0, 1, 2, 3), (1, 2, 0, 4), (2, 0, 1, 5), (3, 5, 4, 0), (4, 3, 5, 1), (5, 4, 3, 2)])
"""Corner c, its two neighbours in its triangle and its neighbour across the layer, ordered so that
det[x_a - x_c, x_b - x_c, x_d - x_c] > 0 for a valid wedge (Gmsh orientation)."""

IDEAL_WEDGE_CORNER = np.sqrt(3.0) / 2.0
"""Corner scaled Jacobian of a right prism over an equilateral triangle: sin 60°."""


def _tet_vectors(points: np.ndarray, tets: np.ndarray):
    x = points[tets[:, :4]]
    return x, x[:, 1] - x[:, 0], x[:, 2] - x[:, 0], x[:, 3] - x[:, 0]


def tet_signed_volume(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Return V = det[x1 - x0, x2 - x0, x3 - x0] / 6 per tet (corner vertices)."""
    _, a, b, c = _tet_vectors(points, tets)
    return np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0


def tet_face_normals(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Return (n, 4, 3) outward area normals of the faces opposite each vertex, |n| = 2·area."""
    f = points[tets[:, :4]][:, TET_FACES]
    return np.cross(f[:, :, 1] - f[:, :, 0], f[:, :, 2] - f[:, :, 0])


def tet_radius_ratio(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Return ρ = 3·r_in / R per tet, r_in = 3V/S, R = |a²(b×c) + b²(c×a) + c²(a×b)| / (12|V|).

    1 for the regular tet, signed like V (negative when inverted); equals Gmsh's "gamma".
    """
    _, a, b, c = _tet_vectors(points, tets)
    six_v = np.einsum("ij,ij->i", a, np.cross(b, c))
    area = 0.5 * np.linalg.norm(tet_face_normals(points, tets), axis=2).sum(axis=1)
    lift = (
        (a * a).sum(1)[:, None] * np.cross(b, c)
        + (b * b).sum(1)[:, None] * np.cross(c, a)
        + (c * c).sum(1)[:, None] * np.cross(a, b)
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        r_in = 0.5 * six_v / area
        r_out = np.linalg.norm(lift, axis=1) / (2.0 * np.abs(six_v))
        return np.where(six_v != 0, 3.0 * r_in / r_out, 0.0)


def tet_dihedral_angles(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Return (n, 6) dihedral angles in degrees at the edges EDGES["tetra"]: π − ∠(n_k, n_l).

    n_k, n_l are the outward normals of the two faces meeting at edge (i, j), the faces opposite
    the other two vertices k, l. The regular tet has arccos(1/3) ≈ 70.53° at every edge.
    """
    n = tet_face_normals(points, tets)
    n = n / np.linalg.norm(n, axis=2, keepdims=True)
    other = np.array([sorted({0, 1, 2, 3} - {int(i), int(j)}) for i, j in EDGES["tetra"]])
    cos = np.einsum("nej,nej->ne", n[:, other[:, 0]], n[:, other[:, 1]])
    return np.degrees(np.pi - np.arccos(np.clip(cos, -1.0, 1.0)))


def wedge_corner_scaled_jacobian(points: np.ndarray, wedges: np.ndarray) -> np.ndarray:
    """Return (n, 6) det[e_a, e_b, e_d] / (|e_a||e_b||e_d|) / sin 60° at each corner (1 for a right
    prism over an equilateral triangle, negative where the corner is inverted)."""
    x = points[wedges[:, :6]][:, WEDGE_CORNERS]
    e = x[:, :, 1:] - x[:, :, :1]
    det = np.einsum("ncj,ncj->nc", e[:, :, 0], np.cross(e[:, :, 1], e[:, :, 2]))
    norm = np.linalg.norm(e, axis=3).prod(axis=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(norm > 0, det / norm, 0.0) / IDEAL_WEDGE_CORNER


def wedge_shape(points: np.ndarray, wedges: np.ndarray) -> np.ndarray:
    """Return q = min(corner scaled Jacobians, 1/f(bottom triangle), 1/f(top triangle)) per wedge.

    1 for a right prism over an equilateral triangle whatever its height (thin boundary-layer
    prisms are not penalised for being thin); a prism whose top is sheared by s over height h
    has q = h / √(h² + s²); q < 0 when a corner is inverted.
    """
    w = wedges[:, :6]
    corner = wedge_corner_scaled_jacobian(points, w).min(axis=1)
    f = np.maximum(triangle_aspect_ratio(points, w[:, :3]), triangle_aspect_ratio(points, w[:, 3:6]))
    return np.minimum(corner, 1.0 / f)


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
