"""Local repair of small self-intersections (segmentation noise, folded slivers): the crossing regions are
smoothed, alone, until the crossings vanish.

A crossing is small when its two triangles are close along the surface: within a few edge rings of
each other (NEAR_RINGS), as a fold or a noisy spike makes them. Two parts of the surface that pass
through each other (two vessels, a branch through the wall) cross with triangles far apart along it:
those are refused, as is a repair that would move a point by more than MAX_MOVE × its local edge.

Rounds: the region is the crossing triangles' vertices grown by REPAIR_RINGS rings; each round moves
its free vertices by one Laplace step x ← x + λ·U x (`umbrella_operator`, the region's border
and open-end rims fixed), tests the whole surface again, and grows by one ring each region that still
crosses (a region whose crossings are gone stops moving). Open ends never move.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from vascfem.errors import BadInputError
from vascfem.geometry.intersections import self_intersections
from vascfem.geometry.topology import boundary_edges, point_adjacency, umbrella_operator, unique_edges
from vascfem.model import Surface

REPAIR_RINGS = 1
"""The first region: the crossing triangles' vertices and this many rings of neighbours."""

NEAR_RINGS = 3
"""A crossing pair is small when its triangles are within this many edge rings of each other."""

MAX_MOVE = 0.5
"""Refuse a repair that moves a point by more than this × its local edge (mean of its edges)."""

STEP = 0.25
"""Laplace step λ per round. Measured on the shared models with 10% vertex noise: λ = 0.25 clears every
crossing in one or two rounds moving points by under 0.3 × the local edge; three steps of ½ per round
moved them by 0.5–0.8 × (the umbrella operator's pull along the surface at slivers), and steps along the
normal only cannot unfold a triangle flipped within the surface."""

MAX_ROUNDS = 20
"""Rounds before the repair gives up (each grows a region still crossing by one ring)."""


class Repair(NamedTuple):
    """One repaired region: where, how many crossing pairs it had, the points moved, the largest move."""

    centre: np.ndarray
    pairs: int
    points: int
    max_displacement: float
    local_edge: float


def _grow(adjacency: sp.csr_matrix, mask: np.ndarray, rings: int) -> np.ndarray:
    """Return `mask` with `rings` rings of neighbours added."""
    for _ in range(rings):
        mask = mask | (adjacency @ mask.astype(np.float64) > 0)
    return mask


def _labels(adjacency: sp.csr_matrix, mask: np.ndarray) -> np.ndarray:
    """Return the component label of each point of `mask` among the edges inside it (-1 outside)."""
    inside = sp.diags(mask.astype(np.float64))
    _, label = connected_components(inside @ adjacency @ inside, directed=False)
    return np.where(mask, label, -1)


def _at(points: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in np.asarray(points).reshape(-1, 3).mean(axis=0)) + ")"


def local_edge_length(surface: Surface) -> np.ndarray:
    """Return the mean length of the edges at each point."""
    edges, _ = unique_edges(surface.triangles)
    length = np.linalg.norm(surface.points[edges[:, 0]] - surface.points[edges[:, 1]], axis=1)
    count = np.bincount(edges.ravel(), minlength=surface.n_points)
    return np.bincount(edges.ravel(), np.repeat(length, 2), minlength=surface.n_points) / np.maximum(count, 1)


def repair_self_intersections(surface: Surface, pairs: np.ndarray, prefix: str = "") -> tuple[Surface, list[Repair]]:
    """Return (surface with the small crossings `pairs` smoothed away, one Repair per region); BadInputError
    when parts far apart along the surface cross, or when the repair would move a point too far."""
    t, p0, n = surface.triangles, surface.points, surface.n_points
    adjacency = point_adjacency(t, n)
    _refuse_far_pairs(surface, adjacency, pairs, prefix)
    free = np.ones(n, dtype=bool)
    free[boundary_edges(t).ravel()] = False
    limit = MAX_MOVE * local_edge_length(surface)
    first = np.zeros(n, dtype=bool)
    first[t[pairs.ravel()].ravel()] = True
    region = np.zeros(n, dtype=bool)
    x, crossing = p0.copy(), pairs
    for _ in range(MAX_ROUNDS):
        touched = np.zeros(n, dtype=bool)
        touched[t[crossing.ravel()].ravel()] = True
        label = _labels(adjacency, region)
        live = np.isin(label, label[touched & region]) & region  # regions still crossing grow by one ring
        region |= _grow(adjacency, touched, REPAIR_RINGS) | _grow(adjacency, live, 1)
        label = _labels(adjacency, region)
        live = np.isin(label, label[touched]) & region
        x += STEP * (umbrella_operator(t, n, live & free) @ x)
        moved = np.linalg.norm(x - p0, axis=1)
        if (moved > limit).any():
            k = int(np.argmax(moved / np.maximum(limit, 1e-300)))
            raise BadInputError(
                f"{prefix}the surface intersects itself near {_at(p0[k])} ({len(pairs)} crossing triangle pair(s) "
                f"in all): smoothing the crossings away there would move points by more than {MAX_MOVE:g} × the "
                "local edge length; fix the segmentation or smoothing there and retry")
        crossing = self_intersections(Surface(x, t))
        if len(crossing) == 0:
            break
    else:
        i, j = (int(v) for v in crossing[0])
        raise BadInputError(
            f"{prefix}the surface intersects itself: {len(crossing)} crossing triangle pair(s) remain after local "
            f"smoothing, e.g. triangles {i} and {j} near {_at(x[np.r_[t[i], t[j]]])}; fix the segmentation or "
            "smoothing there and retry")
    return Surface(x, t, surface.ids, surface.point_data), _regions(adjacency, p0, x, first, pairs, t, limit)


def _refuse_far_pairs(surface: Surface, adjacency: sp.csr_matrix, pairs: np.ndarray, prefix: str) -> None:
    """Raise BadInputError when a crossing pair's triangles are more than NEAR_RINGS rings apart."""
    t = surface.triangles
    crossing = np.zeros(surface.n_points, dtype=bool)
    crossing[t[pairs.ravel()].ravel()] = True
    label = _labels(adjacency, _grow(adjacency, crossing, (NEAR_RINGS + 1) // 2))
    far = label[t[pairs[:, 0], 0]] != label[t[pairs[:, 1], 0]]
    if far.any():
        i, j = (int(v) for v in pairs[np.argmax(far)])
        raise BadInputError(
            f"{prefix}the surface intersects itself: {int(far.sum())} crossing triangle pair(s) join parts of the "
            f"surface that are far apart along it (two vessels or a branch through the wall?), e.g. triangles {i} "
            f"and {j} near {_at(surface.points[np.r_[t[i], t[j]]])}; too large to repair by smoothing: fix the "
            "segmentation there and retry")


def _regions(adjacency, p0, x, first, pairs, t, limit) -> list[Repair]:
    """Return one Repair per connected set of moved points."""
    moved = np.linalg.norm(x - p0, axis=1)
    label = _labels(adjacency, moved > 0)
    out = []
    for k in np.unique(label[label >= 0]):  # one per region: a handful to a few hundred
        members = label == k
        n_pairs = int(members[t[pairs[:, 0]]].any(axis=1).sum())
        out.append(Repair(p0[members].mean(axis=0), n_pairs, int(members.sum()), float(moved[members].max()),
                          float(limit[members][np.argmax(moved[members])] / MAX_MOVE)))
    return out
