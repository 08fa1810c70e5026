"""Feature lines of a surface: its sharp creases, kept as borders between patches.

An edge inside one entity is a crease when its dihedral angle (the angle between the normals of its
two triangles) exceeds a threshold. The creases that cut an entity into separate pieces are its
feature lines: each piece (patch) gets an id of its own, so that the remesher keeps a feature line
exactly as it keeps the rim between two entities (vertices on it move along it, where three patches
meet they stay, no flip or collapse crosses it). A crease that ends inside a patch (an open chain, a
lone sharp edge of noise) cuts nothing and is left smooth, and a patch lighter than `min_weight`
(a few triangles enclosed by noisy edges) is merged back into its neighbours. Where a scale is given
(the target edge), an edge is a crease only when the surface is also sharp at that scale: the mean
normals of the two sides within that distance of the edge turn by more than the threshold, so the
voxel steps of a marching-cubes surface (sharp edge by edge, smooth over a few voxels) are no creases.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import chain

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from vascfem.geometry.topology import triangle_normals, unique_edges
from vascfem.model import Surface

__all__ = ["Patches", "dihedral_angles", "feature_patches", "scale_dihedral"]

BALL_BLOCK = 1 << 15
"""Edges per ball query in `scale_dihedral`: the members of one block's balls are Python lists, so a
block bounds the memory (one query for the 2 million voxel-step edges of a marching-cubes wall took
over 10 GB)."""


@dataclass
class Patches:
    """The patches of a surface cut along its feature lines."""

    ids: np.ndarray
    """(m,) patch id per triangle: the entity id for the largest patch of each entity, new ids above
    the largest entity id for the others."""
    entity: np.ndarray
    """Entity id of each patch id (indexed by patch id): entity[ids] are the surface's ids."""
    crease_edges: int
    """Number of edges on the feature lines."""
    corners: np.ndarray
    """Point indices where a feature line turns by more than the angle, or where other than two
    feature-line edges meet: the remesher keeps them in place."""

    @property
    def extra(self) -> int:
        """Number of patches beyond one per entity (0: no feature line)."""
        return int(len(np.unique(self.ids)) - len(np.unique(self.entity[self.ids])))


def dihedral_angles(points: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (edges (e, 2), their two triangles (e, 2), dihedral angle in degrees (e,)) of the edges
    shared by exactly two triangles: angle = acos(n₀·n₁) of the unit triangle normals."""
    edges, inverse = unique_edges(triangles)
    count = np.bincount(inverse, minlength=len(edges))
    keep = count[inverse] == 2
    half = np.flatnonzero(keep)
    order = half[np.argsort(inverse[half], kind="stable")]
    pair = np.stack([order[0::2] // 3, order[1::2] // 3], axis=1)
    n = triangle_normals(points, triangles)
    n /= np.maximum(np.linalg.norm(n, axis=1), np.finfo(float).tiny)[:, None]
    cos = np.einsum("ij,ij->i", n[pair[:, 0]], n[pair[:, 1]])
    return edges[inverse[order[0::2]]], pair, np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def feature_patches(surface: Surface, angle: float, weight: np.ndarray | None = None,
                    min_weight: float = 0.0, scale: np.ndarray | None = None) -> Patches:
    """Return the patches of `surface` cut along the creases sharper than `angle` degrees.

    weight: per triangle (default 1); a patch whose weights sum to less than `min_weight` is merged
    into its neighbours (its creases are dropped), repeatedly until every patch is heavy enough.
    scale: per point (e.g. the target edge length); when given, a crease must also be sharper than
    `angle` at that scale (`scale_dihedral`).
    """
    m = surface.n_triangles
    weight = np.ones(m) if weight is None else np.asarray(weight, dtype=np.float64)
    edges, pair, dihedral = dihedral_angles(surface.points, surface.triangles)
    same = surface.ids[pair[:, 0]] == surface.ids[pair[:, 1]]
    edges, pair, crease = edges[same], pair[same], dihedral[same] > angle
    if scale is not None and crease.any():
        sharp = np.flatnonzero(crease)
        crease[sharp] = scale_dihedral(surface, edges[sharp], pair[sharp], scale) > angle
    while True:
        link = pair[~crease]
        graph = sp.coo_matrix((np.ones(len(link)), (link[:, 0], link[:, 1])), shape=(m, m))
        _, label = connected_components(graph, directed=False)
        light = np.bincount(label, weights=weight)[label] < min_weight
        drop = crease & (light[pair[:, 0]] | light[pair[:, 1]])
        if not drop.any():
            break
        crease &= ~drop
    ids, entity = _patch_ids(surface.ids, label, weight)
    line = edges[ids[pair[:, 0]] != ids[pair[:, 1]]]
    return Patches(ids, entity, len(line), line_corners(surface.points, line, angle))


def line_corners(points: np.ndarray, line: np.ndarray, angle: float) -> np.ndarray:
    """Return the points of the polylines `line` (edges (k, 2)) where they turn by more than `angle`
    degrees, acos(u·w / |u||w|) > angle for u = x − x_a, w = x_b − x (a, b its two neighbours on
    the line), or where other than two of the edges meet."""
    ends = np.r_[line[:, 0], line[:, 1]]
    other = np.r_[line[:, 1], line[:, 0]]
    order = np.argsort(ends, kind="stable")
    ends, other = ends[order], other[order]
    vertex, first, count = np.unique(ends, return_index=True, return_counts=True)
    two = count == 2
    x, a, b = points[vertex[two]], points[other[first[two]]], points[other[first[two] + 1]]
    u, w = x - a, b - x
    cos = np.einsum("ij,ij->i", u, w) / np.maximum(np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1),
                                                    np.finfo(float).tiny)
    turned = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) > angle
    return np.sort(np.r_[vertex[~two], vertex[two][turned]]).astype(np.int64)


def scale_dihedral(surface: Surface, edges: np.ndarray, pair: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Return the dihedral angle in degrees of each edge at its scale r = mean `scale` of its ends:
    acos(n̄₀·n̄₁), n̄ₛ the area-weighted mean normal of the triangles whose centroids lie within r of
    the edge's midpoint on side s (the side of the edge's own triangle s, told by the sign of
    (c − m)·(c₀ − c₁) across the edge)."""
    p, t = surface.points, surface.triangles
    centroid = p[t].mean(axis=1)
    area_normal = triangle_normals(p, t)
    tree = cKDTree(centroid)
    cos = np.empty(len(edges))
    for start in range(0, len(edges), BALL_BLOCK):  # a staircase wall has millions of sharp edges
        block = slice(start, start + BALL_BLOCK)
        mid = p[edges[block]].mean(axis=1)
        across = centroid[pair[block, 0]] - centroid[pair[block, 1]]
        near = tree.query_ball_point(mid, scale[edges[block]].mean(axis=1))
        count = np.fromiter(map(len, near), dtype=np.int64, count=len(near))
        edge = np.repeat(np.arange(len(mid)), count)
        tri = np.fromiter(chain.from_iterable(near), dtype=np.int64, count=int(count.sum()))
        side = np.einsum("ij,ij->i", centroid[tri] - mid[edge], across[edge]) > 0
        sums = np.zeros((len(mid), 2, 3))
        np.add.at(sums, (edge, (~side).astype(np.int64)), area_normal[tri])
        n = sums / np.maximum(np.linalg.norm(sums, axis=2, keepdims=True), np.finfo(float).tiny)
        cos[block] = np.einsum("ij,ij->i", n[:, 0], n[:, 1])
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _patch_ids(ids: np.ndarray, label: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (patch id per triangle, entity of each patch id) from component labels: the heaviest
    component of each entity keeps the entity id, the others are numbered after the largest id."""
    n = int(label.max()) + 1 if len(label) else 0
    entity = np.zeros(n, dtype=np.int64)
    entity[label] = ids
    mass = np.bincount(label, weights=weight, minlength=n)
    by_entity = np.lexsort((-mass, entity))
    first = np.r_[True, entity[by_entity][1:] != entity[by_entity][:-1]]
    patch = np.empty(n, dtype=np.int64)
    patch[by_entity[first]] = entity[by_entity[first]]
    others = np.sort(by_entity[~first])
    top = int(ids.max()) if len(ids) else 0
    patch[others] = top + 1 + np.arange(len(others))
    entity_of = np.arange(top + 1 + len(others), dtype=np.int64)
    entity_of[patch] = entity
    return patch[label].astype(np.int32), entity_of
