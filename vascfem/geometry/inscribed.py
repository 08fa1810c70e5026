"""Local vessel radius without centerlines: the radius of the largest empty ball that touches the
surface at a vertex from inside (a discrete maximal inscribed sphere, the "shrinking ball" of Ma,
Bai and Wang, "3D medial axis point approximation using nearest neighbors and the normal field",
The Visual Computer 28, 2012).

At a vertex p with inward unit normal n, the ball of radius r touching p is centred at c = p + r·n.
Start with r = the bounding-box diagonal; while some surface point q lies inside the ball, shrink it
to the ball through p and q tangent at p: r = |q − p|² / (2 n·(q − p)) (n·(q − p) > 0 for every q
inside, so r decreases). In a tube of radius R the ball has radius R; in a chamber, the chamber's.

On a marching-cubes staircase both n and the points next to p bound the ball by the stairs, not by the
opposite wall: a vertex normal is tilted by up to 45° from the wall's, and a wall point q at distance d
along it lies ~h/2 off its plane (h the voxel), so the ball is at most ~d / (2 sin θ) or d² / h. Measured
on issue 28's corpus (0.5–1 mm anisotropic voxels), the ball at the ends' rims read 1.5–3.9 times smaller
than the rim (the aorta's 7.9 mm end: 2.2 mm), 1.0–1.7 on the smooth shared models. So n is the
area-weighted mean normal of the triangles within REACH × the longest edge at p, and the points within that
distance of p are ignored: the staircase ends read 1.1–1.9 times smaller than the rim, the smooth 1.0–1.4.
At the rim of a hole the normal is one-sided and tilted, and the ball reads up to ~25 % small
(measured on a ball of radius 10 punched with a hole of radius 1.3): a hole looks larger, never smaller.
Only the vertices asked for are shrunk, all at once; the surface may be open.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from vascfem.geometry.topology import triangle_normals, unique_edges

NEIGHBOURS = 16
"""Points nearest to each ball centre examined per round (the nearest inside the ball and beyond
REACH × the longest edge at p shrinks it)."""

REACH = 2.0
"""The normal at p is averaged, and points next to p ignored, within this × the longest edge at p: a stair
step and its neighbours (3 × takes the ball at test_holes' chamber's wide opening 12 % under its radius)."""

ROUNDS = 50
"""Most shrinking rounds; the real vessels converge in under 10."""


def inscribed_radii(points: np.ndarray, triangles: np.ndarray, vertices: np.ndarray, inward: float = 1.0) -> np.ndarray:
    """Return the radius of the maximal inscribed ball touching the surface at each of `vertices`.

    `inward` is +1 when the triangle normals point into the vessel, −1 when they point out. The
    result is at most the bounding-box diagonal (a vertex no other point faces keeps that).
    """
    points = np.asarray(points, dtype=float)
    vertices = np.asarray(vertices, dtype=np.int64)
    at = np.zeros(len(points), dtype=bool)
    at[vertices] = True
    edges, _ = unique_edges(triangles[at[triangles].any(axis=1)])  # every edge at a vertex asked about
    length = np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1)
    longest = np.zeros(len(points))
    np.maximum.at(longest, edges.ravel(), np.repeat(length, 2))
    p, near = points[vertices], REACH * longest[vertices][:, None]
    centroids = cKDTree(points[triangles].mean(axis=1), balanced_tree=False, compact_nodes=False)  # built 2x faster
    faces = centroids.query_ball_point(p, near[:, 0])  # each ball's indices sorted, whatever the tree
    owner = np.repeat(np.arange(len(p)), [len(f) for f in faces])
    normal = np.zeros_like(p)
    np.add.at(normal, owner, triangle_normals(points, triangles[np.concatenate([*faces, []]).astype(np.int64)]))
    n = inward * normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    tree = cKDTree(points)
    r = np.full(len(vertices), float(np.linalg.norm(np.ptp(points, axis=0))))
    rows = np.arange(len(vertices))
    for _ in range(ROUNDS):
        distance, index = tree.query(p + r[:, None] * n, k=min(NEIGHBOURS, len(points)))
        distance, index = distance.reshape(len(p), -1), index.reshape(len(p), -1)
        q = points[index] - p[:, None]
        inside = (distance < r[:, None] * (1 - 1e-9)) & (np.linalg.norm(q, axis=2) > near)
        first = np.argmax(inside, axis=1)
        shrink = inside[rows, first]
        if not shrink.any():
            break
        q = q[rows, first]
        r = np.where(shrink, np.einsum("ij,ij->i", q, q) / (2 * np.maximum(np.einsum("ij,ij->i", q, n), 1e-300)), r)
    return r
