"""Cutting parts off a surface: subsets, edge collapses, the cut by a plane, and the trim of ragged vessel ends.

- `subset`: the surface with only some triangles and the points they use.
- `collapse`: groups of points merged into one, no triangle turned over (the check stage collapses zero-area
  triangles with it; `clip_by_plane` its slivers).
- `clip_by_plane`: the part beyond a plane cut away, crossing triangles split (Sutherland-Hodgman per triangle,
  vectorised), kept vertices near a crossing moved onto it and short cut segments collapsed, so the new rim is
  planar with no slivers (the ends stage cuts vessel ends with it too).
- `trim_ragged_ends`, step 3 of the check stage (`vascfem.surface.check`): the defect vertices (on non-manifold or
  inconsistently oriented edges, or with several fans) and the boundary vertices are grouped into clusters
  (closer than CLUSTER_EDGES × mean edge). A cluster is a ragged end when it has defects, a boundary vertex and
  at least MIN_END_POINTS points, is flat (its thickness from the plane fitted to it at most FLAT_END × its
  radius), and almost no surface near it lies beyond that plane (under END_BEYOND of the points within
  2 radii + 4 edges): the end is cut by the plane moved TRIM_EDGES × mean edge inward past its innermost defect,
  and the largest piece kept.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from vascfem.model import Surface
from vascfem.surface.manifold import edge_table, inconsistent_edges, vertex_fans
from vascfem.geometry.topology import triangle_areas, triangle_components, triangle_normals, unique_edges

CLUSTER_EDGES = 5.0
"""Defect and boundary vertices closer than this × mean edge belong to one cluster."""

TRIM_EDGES = 1.5
"""A ragged end is cut this × mean edge inside its innermost defect."""

FLAT_END = 0.05
"""A defect cluster is a flat end when its thickness is under this × its radius."""

END_BEYOND = 0.02
"""... and when under this fraction of the surface points near it lie beyond its plane."""

MIN_END_POINTS = 6
"""... and when it has at least this many points: fewer (the two ends of a fin's edge and its apex,
always coplanar) are a local defect that the flap and non-manifold steps handle, not a vessel end."""


def _at(points: np.ndarray) -> str:
    """Return '(x, y, z)' of the mean of `points` for messages."""
    c = np.asarray(points, dtype=float).reshape(-1, 3).mean(axis=0)
    return "(" + ", ".join(f"{v:.4g}" for v in c) + ")"


def mean_edge(s: Surface) -> float:
    """Return the mean edge length over all half-edges."""
    p = s.points[s.triangles]
    return float(np.linalg.norm(p - np.roll(p, -1, axis=1), axis=2).mean()) if s.n_triangles else 0.0


def subset(s: Surface, keep: np.ndarray) -> Surface:
    """Return the surface with only the triangles in `keep` and the points they use."""
    tris, ids = s.triangles[keep], s.ids[keep]
    used = np.zeros(s.n_points, dtype=bool)
    used[tris.ravel()] = True
    new_id = np.cumsum(used) - 1
    return Surface(s.points[used], new_id[tris], ids, {k: v[used] for k, v in s.point_data.items()})


def trim_ragged_ends(s: Surface, report, prefix: str) -> Surface:
    """Return s with each ragged vessel end (a flat cluster of defects at a boundary) cut off by a plane.

    `report`: the check stage's `CheckReport`, given a repair per end trimmed and the count.
    """
    t = s.triangles
    edges, _, count = edge_table(t)
    nonmanifold = edges[count > 2]
    inconsistent = inconsistent_edges(t)
    _, fans = vertex_fans(t, s.n_points)
    defect = np.zeros(s.n_points, dtype=bool)
    defect[nonmanifold.ravel()] = defect[inconsistent.ravel()] = True
    defect[fans > 1] = True
    if not defect.any():
        report.counts["ragged_ends_trimmed"] = 0
        return s
    boundary = np.zeros(s.n_points, dtype=bool)
    boundary[edges[count == 1].ravel()] = True
    idx = np.where(defect | boundary)[0]
    h = mean_edge(s)
    pairs = cKDTree(s.points[idx]).query_pairs(CLUSTER_EDGES * h, output_type="ndarray")
    _, label = connected_components(sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                                                  shape=(len(idx), len(idx))), directed=False)
    cuts = []
    for k in np.unique(label[defect[idx]]):  # one plane per ragged end (a handful)
        members = idx[label == k]
        if not boundary[members].any() or len(members) < MIN_END_POINTS:
            continue
        q = s.points[members]
        centre = q.mean(axis=0)
        normal = np.linalg.svd(q - centre, full_matrices=False)[2][2]
        radius = float(np.linalg.norm(q - centre, axis=1).max())
        thickness = float(np.abs((q - centre) @ normal).max())
        if thickness > FLAT_END * radius:
            continue
        reach = 2.0 * radius + 4.0 * h
        near = np.linalg.norm(s.points - centre, axis=1) < reach
        if ((s.points[near] - centre) @ normal).mean() > 0:
            normal = -normal  # point out of the vessel: the wall lies behind the end
        beyond = ((s.points[near] - centre) @ normal > thickness + h).mean()
        if beyond > END_BEYOND:
            continue  # the surface goes on past the plane: not the end of a vessel
        cuts.append((centre, normal, radius, thickness + TRIM_EDGES * h, reach, int(defect[members].sum())))
    for centre, normal, radius, offset, reach, n_defect in cuts:
        s = clip_by_plane(s, centre - offset * normal, normal, reach)
        report.repairs.append(
            f"{prefix}trimmed a ragged, partly closed vessel end at {_at(centre)} (radius {radius:.3g}; "
            f"{n_defect} vertices on non-manifold or inconsistently oriented edges) with a plane "
            f"{offset:.3g} inside it, normal {_at(normal)}")
    trimmed = len(cuts)
    report.counts["ragged_ends_trimmed"] = trimmed
    if trimmed and s.n_triangles:  # nothing left: repair_surface refuses it next
        s = subset(s, triangle_components(s.triangles)[1] == _largest(s))
    return s


def clip_by_plane(s: Surface, origin: np.ndarray, normal: np.ndarray, reach: float = np.inf,
                  region: np.ndarray | None = None) -> Surface:
    """Return s with the part on the +normal side of the plane, within `reach` of origin, cut away.

    `region` (a bool per point), when given, limits the cut further to those points: a vessel end's
    piece beyond the plane, not another branch that the plane also crosses.

    Triangles that cross the plane are split at the edge crossings (a shared edge gets one new point).
    No slivers are left along the cut: a kept vertex within 0.25 mean edge of a crossing on one of its
    edges is moved along that edge onto it, and cut edges shorter than that are collapsed, so every
    point moves within the surface and the new rim stays in the plane.
    """
    short = 0.25 * mean_edge(s)
    d = (s.points - origin) @ normal
    far = np.linalg.norm(s.points - origin, axis=1) >= reach
    if region is not None:
        far |= ~region
    d[far] = np.minimum(d[far], 0.0)  # nothing beyond the reach is cut
    t = s.triangles
    edges, inverse = unique_edges(t)
    da, db = d[edges[:, 0]], d[edges[:, 1]]
    cross = np.where(da * db < 0)[0]
    w = da[cross] / (da[cross] - db[cross])
    p0, p1 = s.points[edges[cross, 0]], s.points[edges[cross, 1]]
    n = s.n_points
    points = np.vstack([s.points, p0 + w[:, None] * (p1 - p0)])
    new_id = np.full(len(edges), -1)
    new_id[cross] = n + np.arange(len(cross))
    # Sutherland-Hodgman per triangle: slots (v0, x01, v1, x12, v2, x20), kept where valid, fanned
    inside = d[t] <= 0
    x = new_id[inverse].reshape(-1, 3)
    slots = np.stack([t[:, 0], x[:, 0], t[:, 1], x[:, 1], t[:, 2], x[:, 2]], axis=1)
    valid = np.stack([inside[:, 0], x[:, 0] >= 0, inside[:, 1], x[:, 1] >= 0, inside[:, 2], x[:, 2] >= 0], axis=1)
    n_valid = valid.sum(axis=1)
    poly = np.take_along_axis(slots, np.argsort(~valid, axis=1, kind="stable"), axis=1)[:, :4]
    tris = np.vstack([poly[n_valid >= 3][:, [0, 1, 2]], poly[n_valid == 4][:, [0, 2, 3]]])
    ids = np.r_[s.ids[n_valid >= 3], s.ids[n_valid == 4]]
    # slivers: a kept vertex near a crossing on its edge, and short cut segments, are collapsed
    kept_end = np.where(da[cross] <= 0, edges[cross, 0], edges[cross, 1])
    near = np.linalg.norm(points[n:] - points[kept_end], axis=1) < short
    segments = unique_edges(tris)[0]
    segments = segments[(segments >= n).all(axis=1)]
    segments = segments[np.linalg.norm(points[segments[:, 0]] - points[segments[:, 1]], axis=1) < short]
    pairs = np.vstack([np.stack([kept_end[near], n + np.where(near)[0]], axis=1), segments])
    points, tris, ids = collapse(points, tris, ids, pairs, anchored=np.arange(len(points)) >= n)
    return subset(Surface(points, tris, ids), np.ones(len(tris), dtype=bool))


def collapse(points, triangles, ids, pairs, anchored):
    """Return (points, triangles, ids) with each group of points linked by `pairs` merged into one.

    A group sits at the mean of its anchored points (of all, if none is anchored). Groups whose merge
    would flip a triangle (its normal turning by more than 90°) are left as they were; triangles that
    lose a vertex are removed.
    """
    m = len(points)
    _, label = connected_components(sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                                                  shape=(m, m)), directed=False)
    before = triangle_normals(points, triangles)
    for _ in range(3):  # each further pass drops the groups that flipped something in the one before
        weight = np.where(anchored, 1.0, 1e-9)
        size = np.bincount(label, weight)
        moved = np.stack([np.bincount(label, weight * points[:, i]) / size for i in range(3)], axis=1)[label]
        first = np.full(label.max() + 1, m)
        np.minimum.at(first, label, np.arange(m))
        merged = first[label][triangles]
        good = (merged[:, 0] != merged[:, 1]) & (merged[:, 1] != merged[:, 2]) & (merged[:, 0] != merged[:, 2])
        flipped = good & (np.einsum("ij,ij->i", before, triangle_normals(moved, merged)) <= 0)
        if not flipped.any():
            break
        undo = np.isin(label, label[triangles[flipped].ravel()])
        label = np.unique(np.where(undo, label.max() + 1 + np.arange(m), label), return_inverse=True)[1].ravel()
    return moved, merged[good], ids[good]


def _largest(s: Surface) -> int:
    """Return the label of the largest (by area) edge-connected component."""
    _, label = triangle_components(s.triangles)
    return int(np.argmax(np.bincount(label, weights=triangle_areas(s.points, s.triangles))))
