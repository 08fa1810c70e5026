"""Loop subdivision of a triangle surface, with crease rules that keep caps flat and rims on their curve.

One level splits every triangle into four at its edge midpoints and moves all points by one
sparse averaging matrix S (new points = S @ old points). An edge is a crease when it is an open
boundary edge, non-manifold, or lies between triangles of different entity ids (a cap rim).
Rules (Loop 1987; creases as Hoppe et al. 1994):
- smooth edge (a, b) with opposite vertices c, d: 3/8 (a + b) + 1/8 (c + d); crease edge: (a + b) / 2;
- smooth vertex of valence n: (1 − nβ) v + β Σ neighbours, β = (5/8 − (3/8 + cos(2π/n)/4)²) / n;
- crease vertex (exactly two crease edges, to a and b): 3/4 v + 1/8 (a + b);
- corner (one or more than two crease edges): stays.
Points on a flat cap stay in its plane (convex combinations of cap points), rim points move along
the rim polygon only. Children inherit their parent's id; point data is averaged by the same S.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from vascfem.errors import BadInputError
from vascfem.model import Surface
from vascfem.geometry.topology import unique_edges
from vascfem.surface.capping import wall_points
from vascfem.options import Param, ParamGroup

SUBDIVISION_TRIGGER = 1.5
"""Automatic Loop subdivision: one level while the median T0 edge exceeds this many target edges."""

MAX_AUTO_SUBDIVISION = 2

PARAMS = ParamGroup("load", "Subdivision", (
    Param("subdivide", int, None, "levels of Loop subdivision of T0", low=0, high=4, metavar="N",
          none=f"automatic where a sizing field exists (mesh, remesh): one level per factor 2 while T0's median edge exceeds {SUBDIVISION_TRIGGER:g} × the "
               f"median target edge (at most {MAX_AUTO_SUBDIVISION})"),
))


def loop_beta(valence: np.ndarray) -> np.ndarray:
    """Return Loop's smooth-vertex weight β(n) = (5/8 − (3/8 + cos(2π/n)/4)²) / n."""
    n = np.maximum(np.asarray(valence, dtype=np.float64), 1.0)
    return (5.0 / 8.0 - (3.0 / 8.0 + np.cos(2.0 * np.pi / n) / 4.0) ** 2) / n


def crease_edges(triangles: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (edges (e, 2), inverse (3m,) half-edge -> edge, crease flag per edge).

    Crease: used by other than two triangles, or by triangles of different ids (their ids vary:
    k·Σ id² ≠ (Σ id)² over the k triangles at the edge).
    """
    edges, inverse = unique_edges(triangles)
    half_ids = np.repeat(ids.astype(np.float64), 3)
    count = np.bincount(inverse, minlength=len(edges))
    total = np.bincount(inverse, weights=half_ids, minlength=len(edges))
    squares = np.bincount(inverse, weights=half_ids**2, minlength=len(edges))
    return edges, inverse, (count != 2) | (count * squares != total**2)


def subdivision_matrix(triangles: np.ndarray, ids: np.ndarray, n_points: int) -> tuple[sp.csr_matrix, np.ndarray]:
    """Return (S (n + e, n), edges): one Loop level maps old points to [moved vertices; edge points]."""
    edges, inverse, crease = crease_edges(triangles, ids)
    e = len(edges)
    a, b = edges[:, 0], edges[:, 1]
    opposite = triangles[:, [2, 0, 1]].ravel()
    smooth_half = ~crease[inverse]
    edge_rows = np.concatenate([np.arange(e), np.arange(e), inverse[smooth_half]])
    edge_cols = np.concatenate([a, b, opposite[smooth_half]])
    end_weight = np.where(crease, 0.5, 3.0 / 8.0)
    edge_vals = np.concatenate([end_weight, end_weight, np.full(np.count_nonzero(smooth_half), 1.0 / 8.0)])

    valence = np.bincount(edges.ravel(), minlength=n_points)
    n_crease = np.bincount(edges[crease].ravel(), minlength=n_points)
    beta = loop_beta(valence)
    both_rows, both_cols = np.concatenate([a, b]), np.concatenate([b, a])
    both_crease = np.concatenate([crease, crease])
    smooth_v, crease_v = n_crease == 0, n_crease == 2
    use_smooth = smooth_v[both_rows]
    use_crease = crease_v[both_rows] & both_crease
    nb_rows = np.concatenate([both_rows[use_smooth], both_rows[use_crease]])
    nb_cols = np.concatenate([both_cols[use_smooth], both_cols[use_crease]])
    nb_vals = np.concatenate([beta[both_rows[use_smooth]], np.full(np.count_nonzero(use_crease), 1.0 / 8.0)])
    self_vals = np.where(smooth_v, 1.0 - valence * beta, np.where(crease_v, 3.0 / 4.0, 1.0))

    rows = np.concatenate([np.arange(n_points), nb_rows, n_points + edge_rows])
    cols = np.concatenate([np.arange(n_points), nb_cols, edge_cols])
    vals = np.concatenate([self_vals, nb_vals, edge_vals])
    return sp.csr_matrix((vals, (rows, cols)), shape=(n_points + e, n_points)), inverse


def loop_subdivide(surface: Surface, levels: int) -> Surface:
    """Return `surface` after `levels` Loop subdivisions: 4^levels × the triangles, ids inherited."""
    if not (isinstance(levels, (int, np.integer)) and levels >= 0):
        raise BadInputError(f"--subdivide must be a whole number ≥ 0, got {levels}")
    points, triangles, ids = surface.points, surface.triangles, surface.ids
    point_data = dict(surface.point_data)
    for _ in range(levels):
        n = len(points)
        matrix, inverse = subdivision_matrix(triangles, ids, n)
        points = matrix @ points
        point_data = {k: matrix @ v for k, v in point_data.items()}
        e_ab, e_bc, e_ca = (n + inverse).reshape(-1, 3).T
        a, b, c = triangles.T
        triangles = np.stack([
            np.stack([a, e_ab, e_ca], axis=1),
            np.stack([e_ab, b, e_bc], axis=1),
            np.stack([e_ca, e_bc, c], axis=1),
            np.stack([e_ab, e_bc, e_ca], axis=1),
        ], axis=1).reshape(-1, 3)
        ids = np.repeat(ids, 4)
    return Surface(points, triangles, ids, point_data)


def auto_levels(reference: Surface, capped: Surface, edge_length: np.ndarray) -> int:
    """Return how many Loop levels make T0 fine enough for the target edge length (per point of `capped`).

    One level per factor 2 while the median edge of T0 exceeds SUBDIVISION_TRIGGER × the median
    target edge on the wall (the remesher projects onto T0, so T0 must resolve the target size),
    at most MAX_AUTO_SUBDIVISION levels.
    """
    edges, _ = unique_edges(reference.triangles)
    median_edge = float(np.median(np.linalg.norm(np.diff(reference.points[edges], axis=1)[:, 0], axis=1)))
    wall = wall_points(capped)
    target = float(np.median(edge_length[wall]))
    levels = 0
    while median_edge / 2**levels > SUBDIVISION_TRIGGER * target and levels < MAX_AUTO_SUBDIVISION:
        levels += 1
    return levels
