"""Surface deviation between the mesh wall and the reference surface T0, both ways.

Wall → T0: each wall facet's map (P2 for triangle6) is evaluated at the barycentric lattice of
level n (interior points, not only the nodes) and the largest distance of those samples to T0 is
the facet's deviation. T0 → wall: each T0 wall vertex's distance to the wall: the closest of the
facets' n² lattice sub-triangles gives a start, then Gauss–Newton steps on the P2 map of that
facet find the closest point of the curved facet itself (so no chord error is left). Both are also
given relative to the local edge length (the mean straight edge of the wall facet).
"""

from __future__ import annotations

import numpy as np

from vascfem.geometry.locator import Locator
from vascfem.model import WALL_ID, Surface

from vascfem.highorder.facets import triangle6_basis, triangle6_basis_grad
from verification.boundary import lattice, lattice_triangles, map_triangles
from verification.metric import Metric

SAMPLE_LEVEL = 4
"""Lattice level n: (n+1)(n+2)/2 samples per facet (15), n² sub-triangles (16)."""

NEWTON_STEPS = 4
"""Gauss–Newton steps of the closest-point search on a curved facet."""


def facet_edge_length(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Return the mean length of the three straight corner edges of each facet."""
    x = points[faces[:, :3]]
    return np.linalg.norm(x - np.roll(x, -1, axis=1), axis=2).mean(axis=1)


def reference_wall(reference: Surface) -> Surface:
    """Return the wall part of T0 (its triangles with the wall id, or all when none has it)."""
    wall = reference.ids == WALL_ID
    if wall.all() or not wall.any():
        return reference
    return Surface(reference.points, reference.triangles[wall], reference.ids[wall])


def wall_to_reference(points: np.ndarray, faces: np.ndarray, reference: Surface,
                      level: int = SAMPLE_LEVEL) -> np.ndarray:
    """Return the largest distance from each facet's lattice samples to T0's wall."""
    samples = map_triangles(points, faces, lattice(level))
    distance = Locator(reference_wall(reference)).closest(samples.reshape(-1, 3)).distance
    return distance.reshape(samples.shape[:2]).max(axis=1)


def refined_wall(points: np.ndarray, faces: np.ndarray, level: int = SAMPLE_LEVEL) -> Surface:
    """Return the wall as a linear surface: each facet's map on the level-n lattice, n² sub-triangles
    per facet (sub-triangle t belongs to facet t // n²)."""
    samples = map_triangles(points, faces, lattice(level))
    k = samples.shape[1]
    sub = lattice_triangles(level)
    triangles = (np.arange(len(faces))[:, None, None] * k + sub[None]).reshape(-1, 3)
    return Surface(samples.reshape(-1, 3), triangles)


def closest_on_tri6(nodes: np.ndarray, query: np.ndarray, bary: np.ndarray,
                    steps: int = NEWTON_STEPS) -> np.ndarray:
    """Return the distance from each query to its curved facet (nodes (m, 6, 3)), from a start
    (m, 3) in barycentrics: Gauss–Newton on |x(ξ, η) − q|², clamped to the triangle; the best of the
    start and every step (each a point of the facet, so an upper bound of the distance)."""
    uv = np.asarray(bary, dtype=np.float64)[:, 1:].copy()

    def at(uv):
        lam = np.column_stack([1 - uv.sum(axis=1), uv])
        return (np.einsum("mn,mnj->mj", triangle6_basis(lam), nodes) - query,
                np.einsum("mnd,mnj->mdj", triangle6_basis_grad(lam), nodes))

    r, jac = at(uv)
    best = np.linalg.norm(r, axis=1)
    for _ in range(steps):
        h = np.einsum("mdj,mej->mde", jac, jac)
        g = np.einsum("mdj,mj->md", jac, r)
        det = h[:, 0, 0] * h[:, 1, 1] - h[:, 0, 1] * h[:, 1, 0]
        det = np.where(np.abs(det) > 0, det, np.inf)
        step = -np.column_stack([h[:, 1, 1] * g[:, 0] - h[:, 0, 1] * g[:, 1],
                                 h[:, 0, 0] * g[:, 1] - h[:, 1, 0] * g[:, 0]]) / det[:, None]
        uv = np.clip(uv + step, 0.0, 1.0)
        uv /= np.maximum(uv.sum(axis=1), 1.0)[:, None]
        r, jac = at(uv)
        best = np.minimum(best, np.linalg.norm(r, axis=1))
    return best


def reference_to_wall(points: np.ndarray, faces: np.ndarray, reference: Surface,
                      level: int = SAMPLE_LEVEL) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (T0 wall vertex ids, their distance to the wall, the wall facet each is closest to)."""
    ref = reference_wall(reference)
    vertices = np.unique(ref.triangles)
    query = ref.points[vertices]
    closest = Locator(refined_wall(points, faces, level)).closest(query)
    facet = closest.triangle // level**2
    if faces.shape[1] != 6:
        return vertices, closest.distance, facet
    corners = lattice(level)[lattice_triangles(level)[closest.triangle % level**2]]
    start = np.einsum("mk,mkj->mj", closest.bary, corners)
    return vertices, closest_on_tri6(points[faces[facet]], query, start), facet


def deviation_metrics(points: np.ndarray, faces: np.ndarray, reference: Surface,
                      level: int = SAMPLE_LEVEL) -> list[Metric]:
    """Return the wall → T0 and T0 → wall deviations, absolute and relative to the local edge length."""
    edge = facet_edge_length(points, faces)
    centroid = map_triangles(points, faces, np.full((1, 3), 1.0 / 3.0))[:, 0]
    out_dist = wall_to_reference(points, faces, reference, level)
    vertices, in_dist, facet = reference_to_wall(points, faces, reference, level)
    ref_points = reference.points[vertices]
    return [
        Metric("deviation_wall_to_reference", "wall → T0 distance, max over facet samples",
               out_dist, "wall facet", centroid, bad="high"),
        Metric("deviation_wall_to_reference_rel", "wall → T0 distance / local edge length",
               out_dist / edge, "wall facet", centroid, bad="high"),
        Metric("deviation_reference_to_wall", "T0 → wall distance per T0 vertex",
               in_dist, "reference point", ref_points, bad="high", index=vertices),
        Metric("deviation_reference_to_wall_rel", "T0 → wall distance / local edge length",
               in_dist / edge[facet], "reference point", ref_points, bad="high", index=vertices),
    ]
