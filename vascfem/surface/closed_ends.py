"""Where a surface's vessels end closed: its flat caps and its rounded tips (`vascfem.surface.ends` opens them).

Flat caps. A capper's caps, and the end faces that marching cubes makes where an image border crops a vessel,
are patches of triangles grown from coplanar seeds (FLAT_DEG, SEED_AREA) whose corners lie within CAP_FLAT × r of
a plane; a cap is a round disc bounded by one loop (FLAT_DISC), the surface near it lies behind its plane and the
wall behind it runs along its normal (CAP_TAPER), which the flat facets of a staircase wall do not. A cap is
flat (removed exactly) when the wall falls away at its rim (CREASE); one on a rim that strays from its plane (a
capper's cap on a real, hand-cut rim: slivers and fan triangles that face anywhere) is nearly flat, and is cut
off by a plane just behind it when a geodesic tip lies on it (NEAR_TIP).

Rounded tips. The local maxima, over a ball of one typical vessel radius (r = 2V/A), of the geodesic distance
from the surface's far end: one at every vessel end a segmentation let fade out inside the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from vascfem.geometry.topology import (boundary_loops, flood, neighbours, point_adjacency, signed_volume,
                                       triangle_adjacency, triangle_areas, triangle_normals)
from vascfem.model import Opening, Surface
from vascfem.surface.capping import fan_capped
from vascfem.surface.manifold import edge_table
from vascfem.surface.openings import find_openings

FLAT_DEG = 1.0
"""A flat cap is grown from a patch of triangles coplanar to this angle (degrees) ..."""

SEED_AREA = 4.0
"""... of at least this many median triangles' area (a large triangle of a capper's cap: one of a fan on an end
of R/e = 10 edges has about 5-10; the largest of the aneurysm's ear-cut caps 6-10)."""

CAP_FLAT = 0.15
"""A flat cap's corners lie within this × r of its plane (r the radius of the disc of its area; capper caps on
real rims stray up to 0.07 r; the same bound as STRAY, so its opening can be capped as it is), and the surface
within 2 r of its centre lies behind that plane to this × r (the wall near a flat facet that marching cubes
leaves on a staircase wall mostly rises 0.5–1.2 r beyond the facet's plane)."""

CAP_FACING = 0.87
"""A triangle grows a cap when its normal is within 30° of the cap's (cos 30°: not the 45° shoulder of a
marching-cubes end face) ..."""

CAP_ROUNDS = 3
"""... in at most this many rounds of growing and fitting the plane again (more let patches of a smooth wall grow
into false caps)."""

CREASE = 10.0
"""A cap is flat (removed as it is) when the wall's first vertices behind its rim lie deeper than this × the
cap's own spread about its plane (a capper's flat cap: spread ~1e-7 r, first vertices ≥ 0.002 r deep; a rim
that strays 0.02-0.07 r: first vertices 0.02-0.1 r deep); else it is cut off by a plane (`ends._cut_near_cap`)."""

CAP_DEPTH = 1.0
"""A flat patch caps a vessel end when the wall behind it, over this × its rim's radius, ..."""

CAP_TAPER = 0.2
"""... runs along its normal: the wall's mean |n·N| there is under this (0.03–0.12 behind a marching-cubes end
face, whose staircase shoulder leans 45° over one voxel; 0.3–0.5 around the flat facets that marching cubes
leaves on a wall, where the wall goes on near the facet's plane)."""

FLAT_DISC = 0.9
"""A flat cap is a round disc: its area is at least this × π r², r the mean distance of its rim from its centre
(a disc 1, an ellipse of axes 1.5 : 1 0.96; the flat facets that marching cubes leaves on a wall 0.57–0.76)."""

NEAR_TIP = 1.2
"""A nearly flat cap ends the vessel: a geodesic tip of the surface (`rounded_tips`) lies within this × its radius
of its centre (on a capped end the tip lies on the cap or its rim)."""

CAP_TIP = 1.5
"""A rounded tip within this × a flat cap's radius of its centre is that cap's end (on a flat-capped end the
geodesic tip lies on the cap's rim); the other tips are rounded ends of their own."""


@dataclass
class Facets:
    """What the cap search measures of a surface once: per triangle its vector area tn (twice its area along its
    normal), area, unit normal, corners (m, 3, 3) and centroid; KD-trees of the centroids and of the points; the
    point adjacency (`graph`) and the triangle adjacency (triangles sharing an edge)."""

    tn: np.ndarray
    area: np.ndarray
    unit: np.ndarray
    corners: np.ndarray
    centroids: np.ndarray
    tree: cKDTree
    points: cKDTree
    graph: sp.csr_matrix
    adjacency: sp.csr_matrix

    @classmethod
    def of(cls, s: Surface) -> "Facets":
        tn = triangle_normals(s.points, s.triangles)
        area = 0.5 * np.linalg.norm(tn, axis=1)
        corners = s.points[s.triangles]
        centroids = corners.mean(axis=1)
        edges, inverse, _ = edge_table(s.triangles)  # the ends stage's, remembered
        return cls(tn, area, tn / np.maximum(2.0 * area, 1e-300)[:, None], corners, centroids, cKDTree(centroids),
                   cKDTree(s.points), point_adjacency(s.triangles, s.n_points, edges),
                   triangle_adjacency(s.triangles, inverse))


def flat_caps(s: Surface) -> list[np.ndarray]:
    """Return the triangle indices of each flat cap of a surface (module docstring, "Flat caps")."""
    return find_caps(s)[0]


def find_caps(s: Surface) -> tuple[list[np.ndarray], list[tuple]]:
    """Return (flat caps, nearly flat caps) of `find_caps_and_tips`."""
    return find_caps_and_tips(s)[:2]


def find_caps_and_tips(s: Surface) -> tuple[list[np.ndarray], list[tuple], np.ndarray | None]:
    """Return (the triangle indices of each flat cap, (centre, normal, radius, vertex ids) of each nearly flat one).

    Seeds are the patches coplanar to FLAT_DEG of at least SEED_AREA median triangles, largest first; each is
    grown to the cap it lies in (`_grown_cap`). The cap is the region beyond its plane less CAP_FLAT × r (r the
    radius of the disc of the seed's area), grown over edges from the seed's corners; it is kept when it is a
    round disc (area ≥ FLAT_DISC π r², r the mean distance of its rim from its area centroid), the surface within
    2 r lies behind its plane (to CAP_FLAT × r) and the wall behind it runs along its normal (`wall_inclination` <
    CAP_TAPER over CAP_DEPTH r). It is flat when the grown patch is that whole region and the wall falls away at
    its rim (CREASE: every triangle across the rim has its far corner deeper than CREASE × the patch's own
    spread); else (a capper's cap on a rim that strays from its plane, whose triangles are slivers that face
    anywhere) it is nearly flat, and is cut off by a plane just behind it (`ends._cut_near_cap`) when a geodesic
    tip (`rounded_tips`, not those at ends cut open) lies within NEAR_TIP × r of its centre (a patch of a smooth wall
    is no end; seeds farther than twice the typical radius from every tip are not examined further, and the region
    beyond a seed's plane is looked for within twice that distance: an end's is smaller). Third: the surface's
    `rounded_tips` at its openings when they were needed, else None (`ends` reuses them).
    """
    f = Facets.of(s)
    ta, tb = sp.triu(f.adjacency).nonzero()
    m = s.n_triangles
    flat = np.einsum("ij,ij->i", f.unit[ta], f.unit[tb]) > np.cos(np.radians(FLAT_DEG))
    _, label = connected_components(sp.coo_matrix((np.ones(flat.sum()), (ta[flat], tb[flat])), shape=(m, m)),
                                    directed=False)
    patch_area = np.bincount(label, f.area)
    order = np.argsort(label, kind="stable")
    bounds = np.r_[0, np.cumsum(np.bincount(label))]  # patch k: order[bounds[k]:bounds[k + 1]], sliced when used
    seeds = np.flatnonzero(patch_area >= SEED_AREA * np.median(f.area))
    tips = raw_tips = None  # the geodesic tips, found when a seed is not a flat cap: nearly flat caps lie at them
    claimed = np.zeros(m, dtype=bool)
    caps, near = [], []
    half_area = 0.5 * f.area.sum()
    for k in seeds[np.argsort(-patch_area[seeds], kind="stable")]:
        patch = order[bounds[k]:bounds[k + 1]]
        if claimed[patch].any() or patch_area[k] > half_area:
            continue
        grown = _grown_cap(s, patch, f)
        claimed[grown] = True
        exact = _creased(s, grown, f) and len(boundary_loops(s.triangles[grown])) == 1
        if not exact:
            if tips is None:  # the tips of closed ends: not those at the ends cut open
                openings = find_openings(s)
                r = typical_radius(s, openings)
                raw_tips = rounded_tips(s, openings, r)
                found = tips_away(s, raw_tips, [(o.center, o.radius) for o in openings])
                tips = cKDTree(s.points[found].reshape(-1, 3))
                reach = 2.0 * r
            if tips.query(f.centroids[grown].mean(axis=0))[0] > reach:
                continue
        cap = grown if exact else end_region(s, grown, f, 2.0 * reach)
        disc = _end_disc(s, cap, f)
        if disc is None:
            continue
        claimed[cap] = True
        if exact:
            caps.append(grown)
        elif tips.query(disc[0])[0] < NEAR_TIP * disc[2]:
            near.append((*disc, np.unique(s.triangles[grown])))
    return caps, near, raw_tips


def end_region(s: Surface, patch: np.ndarray, f: Facets, within: float = np.inf) -> np.ndarray:
    """Return the triangles of the region beyond the patch's plane less CAP_FLAT × r (r the radius of the disc of
    its area), edge-connected to its corners: the whole end a nearly flat patch lies on; none when that region
    reaches farther than `within` from the patch's centre (no end: a plane through a marching-cubes staircase
    facet cuts a whole side off a vessel)."""
    a = f.area[patch].sum()
    normal = f.tn[patch].sum(axis=0) / np.linalg.norm(f.tn[patch].sum(axis=0))
    center = (f.area[patch, None] * f.centroids[patch]).sum(axis=0) / a
    depth = -CAP_FLAT * np.sqrt(a / np.pi)
    if np.isinf(within):
        ids = np.arange(s.n_points)
        candidates = np.arange(s.n_triangles)
    else:
        ids = np.sort(np.asarray(f.points.query_ball_point(center, within), dtype=np.int64))
        candidates = np.asarray(f.tree.query_ball_point(center, within), dtype=np.int64)
    ids = ids[(s.points[ids] - center) @ normal > depth]
    _, label = connected_components(f.graph[ids][:, ids], directed=False)
    at = np.full(s.n_points, -1)
    at[ids] = np.arange(len(ids))  # the position of each point among ids
    start = at[s.triangles[patch[0]]]
    region = np.zeros(s.n_points, dtype=bool)
    region[ids[np.isin(label, label[start[start >= 0]])]] = True
    if not np.isinf(within):
        out = np.unique(f.graph[np.flatnonzero(region)].indices)
        out = out[~region[out]]
        if ((s.points[out] - center) @ normal > depth).any():  # the region goes on past the ball
            return np.zeros(0, dtype=np.int64)
    return candidates[region[s.triangles[candidates]].all(axis=1)]


def _end_disc(s: Surface, cap: np.ndarray, f: Facets) -> tuple | None:
    """Return (area centroid, unit normal, radius) of the patch `cap` when it closes a vessel end as a flat cap
    does (`find_caps`: one loop, a round disc, the surface near it behind its plane, the wall behind running along
    its normal), else None."""
    loops = boundary_loops(s.triangles[cap])
    if len(loops) != 1 or len(cap) > s.n_triangles // 2:
        return None
    a = f.area[cap].sum()
    normal = f.tn[cap].sum(axis=0) / np.linalg.norm(f.tn[cap].sum(axis=0))
    center = (f.area[cap, None] * f.centroids[cap]).sum(axis=0) / a
    r = float(np.linalg.norm(s.points[loops[0]] - center, axis=1).mean())
    if a < FLAT_DISC * np.pi * r ** 2:
        return None
    ball = f.points.query_ball_point(center, 2.0 * r)
    if ((s.points[ball] - center) @ normal).max() > CAP_FLAT * r:
        return None
    if abs(wall_inclination(s, center, normal, r, CAP_DEPTH, skip=cap, centroids=f.tree)) >= CAP_TAPER:
        return None
    return center, normal, r


def _creased(s: Surface, cap: np.ndarray, f: Facets) -> bool:
    """Return whether the wall falls away at the rim of the patch `cap`: every vertex joined by an edge to the rim
    from outside (a neighbour of its corners that is none of them) lies deeper behind its plane than CREASE × the
    patch's own spread about it."""
    normal = f.tn[cap].sum(axis=0) / np.linalg.norm(f.tn[cap].sum(axis=0))
    corners = np.unique(s.triangles[cap])
    mean = s.points[corners].mean(axis=0)
    spread = np.abs((s.points[corners] - mean) @ normal).max()
    out = neighbours(f.graph, corners)
    corner = np.zeros(s.n_points, dtype=bool)
    corner[corners] = True
    out = out[~corner[out]]
    return bool(len(out)) and float(-((s.points[out] - mean) @ normal).max()) > CREASE * spread


def _grown_cap(s: Surface, seed: np.ndarray, f: Facets) -> np.ndarray:
    """Return the triangles of the flat cap that the coplanar patch `seed` lies in, grown CAP_ROUNDS times: the
    plane is the patch's (n the unit sum of its vector areas, which for any triangulation of a loop is the loop's
    own vector area: slivers do not tilt it; through its area centroid), and the cap the triangles edge-connected
    to the seed that face along n (n_t·n ≥ CAP_FACING) with every corner within CAP_FLAT × r of the plane (r the
    radius of the disc of the patch's area), plus the triangles within that distance whose corners are all the
    cap's (slivers of a capper's cap on a rim that strays from its plane face anywhere); until it stops growing."""
    cap = seed
    for _ in range(CAP_ROUNDS):
        before = len(cap)
        a = f.area[cap].sum()
        normal = f.tn[cap].sum(axis=0)
        normal /= np.linalg.norm(normal)
        center = (f.area[cap, None] * f.centroids[cap]).sum(axis=0) / a
        r = np.sqrt(a / np.pi)
        local = np.asarray(f.tree.query_ball_point(center, 3.0 * r), dtype=np.int64)
        d = np.abs(_heights(f.corners[local] - center, normal)).max(axis=1)
        near = local[d <= CAP_FLAT * r]
        facing = np.zeros(s.n_triangles, dtype=bool)
        facing[near[f.unit[near] @ normal >= CAP_FACING]] = True
        if facing[cap].any():
            grown = flood(f.adjacency, cap, facing)
        else:
            grown = np.zeros(s.n_triangles, dtype=bool)
            grown[cap] = True
        corners = np.zeros(s.n_points, dtype=bool)
        corners[s.triangles[np.flatnonzero(grown)]] = True
        grown[near[corners[s.triangles[near]].all(axis=1)]] = True
        cap = np.flatnonzero(grown)
        if len(cap) == before:
            break
    return cap


def _heights(x: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Return x @ normal for x (k, 3, 3): the same numbers as numpy's stacked product (one BLAS call per 3 × 3
    block), in one call over the (3k, 3) rows, 40 times faster."""
    return (x.reshape(-1, 3) @ normal).reshape(x.shape[:-1])


def wall_inclination(s: Surface, center: np.ndarray, normal: np.ndarray, radius: float, depth: float,
                     skip: np.ndarray | None = None, centroids: cKDTree | None = None) -> float:
    """Return the area-weighted mean n·ν of the wall in the band `depth` × radius deep behind the plane
    (center, normal) within 2 radii of the centre, triangles `skip` left out: 0 where the wall runs along ν,
    > 0 where it closes; NaN when no triangle lies in the band (a plane smaller than the mesh's triangles).
    `centroids`, a tree of the triangles' centroids, makes the work local (many calls on a large surface)."""
    if centroids is None:
        d = (s.points - center) @ normal
        in_band = (d <= 1e-9 * radius) & (d >= -depth * radius)
        band = np.flatnonzero(in_band[s.triangles].all(axis=1))
    else:
        near = np.sort(np.asarray(centroids.query_ball_point(center, 2.0 * radius), dtype=np.int64))
        d = _heights(s.points[s.triangles[near]] - center, normal)
        band = near[((d <= 1e-9 * radius) & (d >= -depth * radius)).all(axis=1)]
    if skip is not None:
        band = np.setdiff1d(band, skip, assume_unique=True)
    tris = s.triangles[band]
    tris = tris[np.linalg.norm(s.points[tris].mean(axis=1) - center, axis=1) < 2.0 * radius]
    n = triangle_normals(s.points, tris)
    total = np.linalg.norm(n, axis=1).sum()
    return float((n @ normal).sum() / total) if total > 0 else float("nan")


def rounded_tips(s: Surface, fans: list[Opening] = (), r: float | None = None) -> np.ndarray:
    """Return the vertex ids of the rounded tips of a surface, closed or open at `fans`: the local maxima of the
    geodesic distance from its farthest point over a ball of one typical radius r (2V/A, `typical_radius(s, fans)`
    unless given) (on an open surface, the tips at its open ends too: `tips_away` leaves them out)."""
    edges, length, first, f = far_end_distance(s)
    r = typical_radius(s, fans) if r is None else r
    # a maximum over its ball is one over its edge neighbours closer than r: test the ball only there
    ring = np.full(s.n_points, -np.inf)
    np.maximum.at(ring, edges[:, 0], f[edges[:, 1]])
    np.maximum.at(ring, edges[:, 1], f[edges[:, 0]])
    long = np.zeros(s.n_points, dtype=bool)
    long[edges[length >= r]] = True
    candidates = np.flatnonzero((f >= ring) | long)
    near = cKDTree(s.points).query_ball_point(s.points[candidates], r, workers=-1)
    top = candidates[[f[i] >= f[n].max() for i, n in zip(candidates, near)]]
    return np.unique(np.r_[first, top])


def far_end_distance(s: Surface) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """Return (edges, their lengths, the far end, the geodesic distance along edges of every vertex from it): the
    far end is the vertex geodesically farthest from the point farthest from the centroid."""
    edges = edge_table(s.triangles)[0]
    length = np.linalg.norm(s.points[edges[:, 0]] - s.points[edges[:, 1]], axis=1)
    graph = sp.coo_matrix((length, (edges[:, 0], edges[:, 1])), shape=(s.n_points, s.n_points)).tocsr()
    start = int(np.argmax(np.linalg.norm(s.points - s.points.mean(axis=0), axis=1)))
    first = int(np.argmax(dijkstra(graph, directed=False, indices=start)))
    return edges, length, first, dijkstra(graph, directed=False, indices=first)


def tips_away(s: Surface, tips: np.ndarray, ends: list[tuple[np.ndarray, float]]) -> np.ndarray:
    """Return the tips farther than CAP_TIP × r from every end (centre, radius r): the tips of other ends (a flat
    cap's or an opening's own tip lies on its rim)."""
    return tips[[all(np.linalg.norm(s.points[t] - c) > CAP_TIP * r for c, r in ends) for t in tips]]


def typical_radius(s: Surface, fans: list[Opening] = ()) -> float:
    """Return r = 2V/A, the radius of a long tube with the surface's volume V and area A; V with the
    openings `fans` (the ends cut open by hand) closed by fans."""
    closed = fan_capped(s, fans) if fans else s
    return 2.0 * abs(signed_volume(closed.points, closed.triangles)) / triangle_areas(s.points, s.triangles).sum()
