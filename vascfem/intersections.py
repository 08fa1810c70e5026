"""Self-intersections of a triangle surface: candidate pairs from a KD-tree of bounding spheres,
then sign-of-determinant segment/triangle tests, all vectorised.

Two non-coplanar triangles intersect exactly when an edge of one crosses the other (the ends of
their common segment lie on their edges). A crossing is counted only where the orientation
signs are strict, so triangles that merely touch at a shared vertex or edge do not count;
triangles sharing an edge are skipped, and coplanar (to 1e-9 of their size) pairs are not
crossings: coplanar overlaps are not detected.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

PLANE_TOL = 1e-9
"""A vertex closer than this × the pair's size to the other triangle's plane counts as on it."""

CHUNK = 200_000
"""Candidate pairs tested per batch (bounds the memory of the vectorised test)."""


def self_intersections(surface) -> np.ndarray:
    """Return the (k, 2) ids (i < j) of triangle pairs that cross each other."""
    pairs = candidate_pairs(surface.points, surface.triangles)
    hits = [pairs[i:i + CHUNK][_pairs_cross(surface.points, surface.triangles, pairs[i:i + CHUNK])]
            for i in range(0, len(pairs), CHUNK)]
    return np.concatenate(hits) if hits else np.zeros((0, 2), dtype=np.int64)


def candidate_pairs(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Return the (c, 2) pairs i < j whose bounding boxes overlap and that share no edge.

    Found as pairs of bounding spheres (centre = centroid, radius = largest centroid-to-vertex
    distance) that overlap, then kept where the axis-aligned boxes overlap too.
    """
    if len(triangles) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    p = points[triangles]
    centre = p.mean(axis=1)
    radius = np.linalg.norm(p - centre[:, None], axis=2).max(axis=1)
    tree = cKDTree(centre)
    typical = np.quantile(radius, 0.99)
    pairs = [tree.query_pairs(2.0 * typical, output_type="ndarray")]
    big = np.where(radius > typical)[0]
    for i in big:  # the few oversized triangles get their own, wider search
        near = np.asarray(tree.query_ball_point(centre[i], radius[i] + radius.max()), dtype=np.int64)
        pairs.append(np.stack([np.full(len(near), i), near], axis=1))
    pairs = np.sort(np.concatenate(pairs), axis=1)
    dist = np.linalg.norm(centre[pairs[:, 0]] - centre[pairs[:, 1]], axis=1)
    pairs = pairs[(dist <= radius[pairs[:, 0]] + radius[pairs[:, 1]]) & (pairs[:, 0] != pairs[:, 1])]
    key = np.unique(pairs @ np.array([len(triangles), 1]))
    pairs = np.stack([key // len(triangles), key % len(triangles)], axis=1)
    lo, hi = p.min(axis=1), p.max(axis=1)
    boxes = ((lo[pairs[:, 0]] <= hi[pairs[:, 1]]) & (lo[pairs[:, 1]] <= hi[pairs[:, 0]])).all(axis=1)
    pairs = pairs[boxes]
    shared = (triangles[pairs[:, 0]][:, :, None] == triangles[pairs[:, 1]][:, None, :]).sum(axis=(1, 2))
    return pairs[shared < 2]


def _orient(a, b, c, d) -> np.ndarray:
    """Return sign of det[b - a, c - a, d - a] (6 × the signed volume of the tetrahedron abcd)."""
    return np.sign(np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a))


def _segments_cross(p, q, a, b, c) -> np.ndarray:
    """Return whether segment pq crosses triangle abc strictly (ends on opposite sides, inside)."""
    sides = _orient(a, b, c, p) * _orient(a, b, c, q) < 0
    s1, s2, s3 = _orient(p, q, a, b), _orient(p, q, b, c), _orient(p, q, c, a)
    return sides & (s1 != 0) & (s1 == s2) & (s2 == s3)


def _pairs_cross(points, triangles, pairs) -> np.ndarray:
    """Return, per pair, whether an edge of either triangle crosses the other.

    A vertex the two triangles share counts as exactly on the other's plane, and edges through it are
    not tested (a crossing beyond a shared vertex ends on an opposite edge), so rounding cannot turn
    a shared corner into a crossing. Pairs with one triangle on one side of the other's plane
    (touching it at most) are ruled out first.
    """
    ia, ib = triangles[pairs[:, 0]], triangles[pairs[:, 1]]
    ta, tb = points[ia], points[ib]
    shared_a = (ia[:, :, None] == ib[:, None, :]).any(axis=2)
    shared_b = (ib[:, :, None] == ia[:, None, :]).any(axis=2)
    size = np.maximum(np.ptp(ta, axis=1).max(axis=1), np.ptp(tb, axis=1).max(axis=1))
    apart = np.zeros(len(pairs), dtype=bool)
    for u, v, v_shared in ((ta, tb, shared_b), (tb, ta, shared_a)):
        normal = np.cross(u[:, 1] - u[:, 0], u[:, 2] - u[:, 0])
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
        dist = np.einsum("ijk,ik->ij", v - u[:, :1], normal)
        side = np.where(v_shared | (np.abs(dist) < PLANE_TOL * size[:, None]), 0.0, np.sign(dist))
        apart |= (side >= 0).all(axis=1) | (side <= 0).all(axis=1)  # touching (a zero) is no crossing
    keep = ~apart
    ta, tb, shared_a, shared_b = ta[keep], tb[keep], shared_a[keep], shared_b[keep]
    hit = np.zeros(len(ta), dtype=bool)
    for u, v, u_shared in ((ta, tb, shared_a), (tb, ta, shared_b)):
        for k in range(3):
            free = ~(u_shared[:, k] | u_shared[:, (k + 1) % 3])
            hit |= free & _segments_cross(u[:, k], u[:, (k + 1) % 3], v[:, 0], v[:, 1], v[:, 2])
    out = np.zeros(len(pairs), dtype=bool)
    out[keep] = hit
    return out
