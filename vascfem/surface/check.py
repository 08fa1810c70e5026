"""Checking and repairing a lumen surface before meshing, and describing it (`vascfem info`).

The repairs run in this order, each on whole arrays, each reported by one warning that says
what was done and where:

1. degenerate triangles: a repeated vertex -> removed; zero area -> its shortest edge collapsed;
2. duplicated triangles: a pair of opposite winding (a double-sided fin) -> both removed; copies
   of the same winding -> one kept;
3. ragged vessel ends: a cluster of defects (non-manifold edges or vertices, inconsistently
   oriented edges) with boundary vertices, all in one plane beyond which the surface does not go
   (a partly closed, badly cut end) -> the end is cut off by that plane moved inward past the last
   defect (`clip_by_plane`: crossing triangles split, no slivers, the new rim planar);
4. flaps (triangles hanging from a non-manifold edge by one edge) -> removed; then non-manifold
   vertices (sheets that touch at a point) -> split, one copy per fan;
5. pieces not connected to the largest (by area) -> removed when they are debris (small and not
   crossing it); a large or crossing piece is refused;
6. inconsistent orientation -> the smaller part of each component flipped;
7. holes in the wall -> filled with a fan; only loops that are clearly defects are holes, every
   other loop is an opening (`classify_loops`, the rules in its docstring; `fill_hole` and
   `keep_opening` name loops to decide otherwise);
8. inward orientation -> all triangles flipped. Outward means a positive enclosed volume, for an
   open surface with each loop closed temporarily by a fan from its centre.

What cannot be repaired raises BadInputError naming the place: non-manifold edges outside a
ragged end, a non-orientable surface, self-intersections. Near-degenerate triangles (min angle
under 1°) and a size that suggests metres are reported as notes; nothing is changed for them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from vascfem.errors import BadInputError
from vascfem.geometry.inscribed import inscribed_radii
from vascfem.geometry.intersections import self_intersections
from vascfem.surface.repair import repair_self_intersections
from vascfem.model import WALL_ID, Surface
from vascfem.options import Param, ParamGroup
from vascfem.surface.openings import loop_order
from vascfem.geometry.topology import (boundary_edges, boundary_loops, edge_valence, signed_volume, triangle_areas,
                       triangle_components, triangle_edges, triangle_normals, unique_edges)

NEAR_DEGENERATE_DEG = 1.0
"""Triangles with a smallest angle under this (degrees) are reported as near-degenerate."""

ZERO_AREA = 1e-10
"""A triangle with area under this × (mean edge)² is degenerate."""

METRES_EXTENT = 0.5
"""A surface whose largest bounding-box side is under this is probably in metres."""

PARAMS = ParamGroup("check", "Holes and openings", (
    Param("fill_hole", int, (), "close boundary loop K with a fan as a hole in the wall (K as `vascfem info` "
          "lists the loops: largest first)", low=0, metavar="K", multiple=True),
    Param("keep_opening", int, (), "keep boundary loop K as an opening even if it looks like a hole",
          low=0, metavar="K", multiple=True),
))
"""What the check stage does with chosen boundary loops, overriding `classify_loops`."""

FEW_EDGES = 6
"""A loop of at most this many edges is a defect (a missing vertex's fan, a missing triangle or two):
the smallest real vessel ends in the shared models have 11 edges."""

HOLE_RATIO = 0.2
"""A loop whose radius is under this × the local vessel radius is a defect."""

END_RATIO = 0.5
"""A loop at least this × the local vessel radius, along which the wall runs, is a vessel end; the
real ends of the shared models measure 1.0 to 1.7 (the inscribed ball is smaller than the rim)."""

END_MAX_COS = 0.5
"""The wall runs along a loop when the median |cos| of wall normals at its rim to its normal is under this."""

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

DEBRIS_AREA = 0.05
"""A piece apart from the largest is removed as debris only under this × the largest piece's area."""


@dataclass
class CheckReport:
    """What check found and did: repairs (one message each), notes, and the counts behind them."""

    repairs: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    counts: dict = field(default_factory=dict)
    loops: list[BoundaryLoop] = field(default_factory=list)
    """Every boundary loop before the holes are filled, in `loop_order`, with what was done to it."""
    units: str | None = None
    """The units warning of `guess_units`, if any."""

    def warnings(self, source: str = "") -> list[str]:
        """Return one warning per repair or note, and the units warning."""
        units = [f"{source}: {self.units}" if source else self.units] if self.units else []
        return self.repairs + self.notes + units


def check_surface(surface: Surface, source: str = "") -> tuple[Surface, list[str]]:
    """Return (repaired surface, one warning per repair or note); raise BadInputError if unrepairable."""
    surface, report = repair_surface(surface, source)
    return surface, report.warnings(source)


def repair_surface(surface: Surface, source: str = "", fill_hole: tuple[int, ...] = PARAMS["fill_hole"].default,
                   keep_opening: tuple[int, ...] = PARAMS["keep_opening"].default) -> tuple[Surface, CheckReport]:
    """Return (repaired surface, CheckReport): the steps of the module docstring, then verification.

    `fill_hole`, `keep_opening`: loop indices (`CheckReport.loops`) to fill or keep whatever
    `classify_loops` says (parameters: `PARAMS`).
    """
    report = CheckReport()
    prefix = f"{source}: " if source else ""
    if surface.n_triangles == 0:
        raise BadInputError(f"{prefix}the surface has no triangles; vascfem needs a triangulated lumen surface")
    s = surface.copy()
    _, _, count = edge_valence(s.triangles)
    report.counts.update(input_components=triangle_components(s.triangles)[0],
                         nonmanifold_edges=int((count > 2).sum()),
                         inconsistent_edges=len(_inconsistent_edges(s.triangles)),
                         nonmanifold_vertices=int((_vertex_fans(s.triangles, s.n_points)[1] > 1).sum()))
    chosen = PARAMS.check(fill_hole=fill_hole, keep_opening=keep_opening)
    for step in (_remove_degenerate, _remove_duplicates, _trim_ragged_ends, _remove_flaps, _split_nonmanifold_vertices,
                 _refuse_nonmanifold_edges, _keep_largest_component, _orient_consistently,
                 lambda s, report, prefix: _fill_holes(s, report, prefix, **chosen), _orient_outward):
        s = step(s, report, prefix)
        if s.n_triangles == 0:
            raise BadInputError(f"{prefix}no usable triangles: all {surface.n_triangles} are degenerate (zero area: "
                                f"collinear or coincident points) or were removed as defects; the surface is unusable, "
                                "export the lumen surface again")
    _verify_manifold(s, prefix)
    s = _repair_self_intersections(s, report, prefix)
    _note_near_degenerate(s, report, prefix)
    report.units = guess_units(s)
    return s, report


def guess_units(surface: Surface) -> str | None:
    """Return a warning if the size suggests metres (largest bounding-box side < 0.5), else None."""
    extent = float(np.ptp(surface.points, axis=0).max()) if surface.n_points else 0.0
    if 0 < extent < METRES_EXTENT:
        return (f"the surface is only {extent:.4g} across; vascfem assumes millimetres, so it is "
                f"probably in metres: rerun with --scale 1000")
    return None


def _at(points: np.ndarray) -> str:
    """Return '(x, y, z)' of the mean of `points` for messages."""
    c = np.asarray(points, dtype=float).reshape(-1, 3).mean(axis=0)
    return "(" + ", ".join(f"{v:.4g}" for v in c) + ")"


def _mean_edge(s: Surface) -> float:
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


def _remove_degenerate(s: Surface, report: CheckReport, prefix: str) -> Surface:
    """Return s without repeated-vertex triangles and with the shortest edge of each zero-area one collapsed."""
    t = s.triangles
    repeated = (t[:, 0] == t[:, 1]) | (t[:, 1] == t[:, 2]) | (t[:, 0] == t[:, 2])
    if repeated.any():
        report.repairs.append(f"{prefix}removed {int(repeated.sum())} degenerate triangle(s) with a repeated "
                              f"vertex, first near {_at(s.points[t[repeated][0]])}")
        s = subset(s, ~repeated)
    zero = triangle_areas(s.points, s.triangles) < ZERO_AREA * _mean_edge(s) ** 2
    report.counts["degenerate_triangles"] = int(repeated.sum() + zero.sum())
    if zero.any():
        p = s.points[s.triangles[zero]]
        k = np.argmin(np.linalg.norm(p - np.roll(p, -1, axis=1), axis=2), axis=1)
        pairs = np.stack([s.triangles[zero, k], s.triangles[zero, (k + 1) % 3]], axis=1)
        points, tris, ids = collapse(s.points, s.triangles, s.ids, pairs, anchored=np.zeros(s.n_points, bool))
        report.repairs.append(f"{prefix}collapsed the shortest edge of {int(zero.sum())} zero-area triangle(s), "
                              f"first near {_at(p[0])}")
        s = subset(Surface(points, tris, ids, s.point_data), np.ones(len(tris), dtype=bool))
    return s


def _remove_duplicates(s: Surface, report: CheckReport, prefix: str) -> Surface:
    """Return s without double-sided fins (both removed) and with one copy of each duplicate."""
    t = s.triangles
    st = np.sort(t, axis=1)
    n = s.n_points
    _, group, count = np.unique((st[:, 0] * n + st[:, 1]) * n + st[:, 2], return_inverse=True, return_counts=True)
    group = group.ravel()
    dup = count[group] > 1
    report.counts["duplicate_triangles"] = int(dup.sum())
    if not dup.any():
        return s
    # winding: rotated to start at its smallest vertex, a triangle is "even" if the other two ascend
    k = np.argmin(t, axis=1)
    rows = np.arange(len(t))
    even = t[rows, (k + 1) % 3] < t[rows, (k + 2) % 3]
    n_even = np.bincount(group, weights=even, minlength=len(count))
    fin = (n_even > 0) & (n_even < count)
    order = np.argsort(group, kind="stable")
    is_first = np.r_[True, group[order][1:] != group[order][:-1]]
    keep = np.ones(len(t), dtype=bool)
    keep[order[~is_first]] = False
    keep[fin[group]] = False
    n_fin = int(fin.sum())
    if n_fin:
        report.repairs.append(f"{prefix}removed {n_fin} double-sided fin(s) (the same triangle twice with "
                              f"opposite winding), first near {_at(s.points[t[fin[group]][0]])}")
    if (~fin[group] & dup).any():
        n_copy = int((dup & ~fin[group] & ~keep).sum())
        report.repairs.append(f"{prefix}removed {n_copy} duplicated triangle(s), first near "
                              f"{_at(s.points[t[dup & ~fin[group]][0]])}")
    return subset(s, keep)


def _edge_pairs(t: np.ndarray):
    """Return (half-edge a, half-edge b, edges, inverse, count) pairing the two half-edges of each
    two-triangle edge."""
    edges, inverse, count = edge_valence(t)
    sel = np.where(count[inverse] == 2)[0]
    sel = sel[np.argsort(inverse[sel], kind="stable")]
    return sel[0::2], sel[1::2], edges, inverse, count


def _inconsistent_edges(t: np.ndarray) -> np.ndarray:
    """Return the (k, 2) two-triangle edges whose triangles run along them in the same direction."""
    a, b, *_ = _edge_pairs(t)
    half = triangle_edges(t)
    return half[a[half[a, 0] == half[b, 0]]]


def _vertex_fans(t: np.ndarray, n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Return (fan label per corner (m, 3), fans per vertex): corners of a vertex are in one fan when
    their triangles are linked around it by two-triangle edges."""
    m = len(t)
    a, b, *_ = _edge_pairs(t)
    half = triangle_edges(t)
    corner = np.arange(3 * m).reshape(m, 3)
    ta, ka, tb = a // 3, a % 3, b // 3
    rows, cols = [], []
    for end in (0, 1):  # link the corners of both edge ends in the two triangles
        v = half[a, end]
        ca = corner[ta, (ka + end) % 3]
        cb = corner[tb, np.argmax(t[tb] == v[:, None], axis=1)]
        rows.append(ca)
        cols.append(cb)
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    _, label = connected_components(sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(3 * m, 3 * m)),
                                    directed=False)
    label = label.reshape(m, 3)
    fan_vertex = np.zeros(label.max(initial=-1) + 1, dtype=np.int64)
    fan_vertex[label.ravel()] = t.ravel()
    return label, np.bincount(fan_vertex, minlength=n_points)


def _trim_ragged_ends(s: Surface, report: CheckReport, prefix: str) -> Surface:
    """Return s with each ragged vessel end (a flat cluster of defects at a boundary) cut off by a plane."""
    t = s.triangles
    edges, _, count = edge_valence(t)
    nonmanifold = edges[count > 2]
    inconsistent = _inconsistent_edges(t)
    _, fans = _vertex_fans(t, s.n_points)
    defect = np.zeros(s.n_points, dtype=bool)
    defect[nonmanifold.ravel()] = defect[inconsistent.ravel()] = True
    defect[fans > 1] = True
    if not defect.any():
        report.counts["ragged_ends_trimmed"] = 0
        return s
    boundary = np.zeros(s.n_points, dtype=bool)
    boundary[edges[count == 1].ravel()] = True
    idx = np.where(defect | boundary)[0]
    h = _mean_edge(s)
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
    short = 0.25 * _mean_edge(s)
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


def _remove_flaps(s: Surface, report: CheckReport, prefix: str) -> Surface:
    """Return s without flaps: triangles on a non-manifold edge with two free (boundary) edges, repeatedly."""
    removed, where = 0, None
    while True:  # a flap of k triangles goes in k rounds at most; real surfaces have one or two
        edges, inverse, count = edge_valence(s.triangles)
        per_tri = count[inverse].reshape(-1, 3)
        flap = (per_tri > 2).any(axis=1) & ((per_tri == 1).sum(axis=1) >= 2)
        if not flap.any():
            break
        where = where if where is not None else _at(s.points[s.triangles[flap]])
        removed += int(flap.sum())
        s = subset(s, ~flap)
    report.counts["flaps_removed"] = removed
    if removed:
        report.repairs.append(f"{prefix}removed {removed} flap triangle(s) hanging from non-manifold edges "
                              f"near {where}")
    return s


def _split_nonmanifold_vertices(s: Surface, report: CheckReport, prefix: str) -> Surface:
    """Return s with every vertex whose triangles form several fans split into one vertex per fan.

    While a non-manifold edge remains nothing is split (that would tear the surface apart along the edge):
    `_refuse_nonmanifold_edges` refuses it next.
    """
    if edge_valence(s.triangles)[2].max(initial=0) > 2:
        return s
    label, fans = _vertex_fans(s.triangles, s.n_points)
    bad = np.where(fans > 1)[0]
    if len(bad) == 0:
        return s
    fan_ids, new_tris = np.unique(label.ravel(), return_inverse=True)
    fan_vertex = np.zeros(len(fan_ids), dtype=np.int64)
    fan_vertex[new_tris] = s.triangles.ravel()
    report.repairs.append(f"{prefix}split {len(bad)} non-manifold vertex(es) (surface sheets touching at a "
                          f"point) into one vertex per sheet, first at {_at(s.points[bad[0]])}")
    return Surface(s.points[fan_vertex], new_tris.reshape(-1, 3), s.ids,
                   {k: v[fan_vertex] for k, v in s.point_data.items()})


def _refuse_nonmanifold_edges(s: Surface, report: CheckReport, prefix: str) -> Surface:
    """Return s unchanged; raise BadInputError if an edge is shared by more than two triangles."""
    edges, _, count = edge_valence(s.triangles)
    bad = edges[count > 2]
    if len(bad):
        raise BadInputError(
            f"{prefix}{len(bad)} non-manifold edge(s) (shared by 3 or more triangles), first between points "
            f"{_at(s.points[bad[0, 0]])} and {_at(s.points[bad[0, 1]])}; repair the surface there (e.g. "
            "MeshLab: Repair non manifold edges) and retry")
    return s


def _keep_largest_component(s: Surface, report: CheckReport, prefix: str) -> Surface:
    """Return the largest (by area) edge-connected component of s, warning about the others.

    Only debris goes: a piece under DEBRIS_AREA × the largest piece's area that does not cross it.
    A larger piece (a second vessel, a double export) or one that crosses the largest cannot be
    told from part of the vessel, so it is refused naming both pieces, their sizes and the crossing.
    """
    n, label = triangle_components(s.triangles)
    report.counts["components_removed"] = n - 1
    if n <= 1:
        return s
    area = np.bincount(label, weights=triangle_areas(s.points, s.triangles), minlength=n)
    big = int(np.argmax(area))
    pairs = self_intersections(s)
    crossing = pairs[(label[pairs[:, 0]] == big) != (label[pairs[:, 1]] == big)] if len(pairs) else pairs
    crossed = np.zeros(n, dtype=bool)
    crossed[label[crossing.ravel()]] = True
    crossed[big] = False
    large = (area >= DEBRIS_AREA * area[big]) & (np.arange(n) != big)
    if (large | crossed).any():
        other = int(np.argmax(np.where(large | crossed, area, -1.0)))
        def piece(k):
            return (f"{int((label == k).sum())} triangles, area {area[k]:.4g}, around "
                    f"{_at(s.points[s.triangles[label == k]])}")
        mine = crossing[(label[crossing[:, 0]] == other) | (label[crossing[:, 1]] == other)]
        where = (f"; they cross each other at {len(mine)} triangle pair(s), first near "
                 f"{_at(s.points[s.triangles[mine[0]].ravel()])}" if len(mine) else "")
        raise BadInputError(
            f"{prefix}the surface has {n} separate pieces and one besides the largest is not small debris "
            f"(under {100 * DEBRIS_AREA:g}% of the largest's area, not crossing it): the largest ({piece(big)}) "
            f"and another ({piece(other)}){where}; vascfem meshes one vessel surface: give each vessel in its "
            "own file, or remove the extra copy (a double export?) and retry")
    keep = label == big
    report.repairs.append(f"{prefix}the surface has {n} separate pieces; kept the largest "
                          f"({int(keep.sum())} triangles), removed {n - 1} small one(s) ({int((~keep).sum())} "
                          f"triangles, {area[~np.isin(np.arange(n), big)].sum():.4g} in area, around "
                          f"{_at(s.points[s.triangles[~keep]])})")
    return subset(s, keep)


def orientation_flips(t: np.ndarray) -> np.ndarray:
    """Return the mask of triangles to flip for a consistent winding (the smaller part of each component).

    Each triangle has two states; a two-triangle edge links equal states if its triangles run along it in
    opposite directions, else opposite states. The component of (t, +) then fixes the flip of t.
    Raises ValueError with a triangle id if some component cannot be oriented.
    """
    m = len(t)
    a, b, *_ = _edge_pairs(t)
    half = triangle_edges(t)
    ta, tb = a // 3, b // 3
    same = half[a, 0] == half[b, 0]
    rows = np.concatenate([ta, ta + m, ta[same], ta[same] + m, ta[~same], ta[~same] + m])
    cols = np.concatenate([tb, tb + m, tb[same] + m, tb[same], tb[~same], tb[~same] + m])
    keep = np.r_[~same, ~same, np.ones(2 * same.sum(), bool), np.zeros(2 * (~same).sum(), bool)]
    rows, cols = rows[keep], cols[keep]
    _, state = connected_components(sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(2 * m, 2 * m)),
                                    directed=False)
    plus, minus = state[:m], state[m:]
    if (plus == minus).any():
        raise ValueError(int(np.argmax(plus == minus)))
    _, component = triangle_components(t)
    root = np.full(component.max() + 1, -1)
    root[component[::-1]] = np.arange(m)[::-1]
    flip = plus != plus[root[component]]
    n_flip = np.bincount(component, weights=flip)
    size = np.bincount(component)
    return np.where((n_flip > size / 2)[component], ~flip, flip)


def _orient_consistently(s: Surface, report: CheckReport, prefix: str) -> Surface:
    """Return s with a consistent winding in each component (the smaller part flipped)."""
    try:
        flip = orientation_flips(s.triangles)
    except ValueError as err:
        tri = int(err.args[0])
        raise BadInputError(f"{prefix}the surface is not orientable (like a Möbius strip) around triangle {tri} "
                            f"at {_at(s.points[s.triangles[tri]])}; repair it there and retry") from None
    report.counts["flipped_triangles"] = int(flip.sum())
    if flip.any():
        s = Surface(s.points, np.where(flip[:, None], s.triangles[:, ::-1], s.triangles), s.ids, s.point_data)
        report.repairs.append(f"{prefix}reoriented {int(flip.sum())} triangle(s) whose winding disagreed with "
                              f"their neighbours, first near {_at(s.points[s.triangles[flip][0]])}")
    return s


@dataclass(frozen=True)
class BoundaryLoop:
    """One boundary loop at the check stage and what vascfem does with it (`vascfem info` lists them)."""

    index: int
    """Its place in `loop_order` (largest disc area first): K of --fill-hole K / --keep-opening K."""
    edges: int
    center: tuple[float, float, float]
    radius: float
    """Mean distance of the rim points to their mean."""
    vessel_radius: float
    """Local vessel radius: the median inscribed-ball radius at the rim vertices (`inscribed_radii`)."""
    wall_along: bool
    """Whether the wall runs along the loop (as along a vessel end) rather than lying across it."""
    action: str
    """"opening" or "hole" (filled)."""
    reason: str
    unsure: bool = False
    """Kept as an opening without being clearly a vessel end (the check warns)."""

    @property
    def ratio(self) -> float:
        """The loop's radius over the local vessel radius."""
        return self.radius / self.vessel_radius if self.vessel_radius > 0 else float("inf")

    def describe(self) -> str:
        """Return 'loop K (13 edges at (x, y, z), radius 2 = 0.2 × the local vessel radius 10)'."""
        return (f"loop {self.index} ({self.edges} edges at {_at(self.center)}, radius {self.radius:.3g} = "
                f"{self.ratio:.2g} × the local vessel radius {self.vessel_radius:.3g})")


def wall_runs_along(s: Surface, rim: np.ndarray) -> bool:
    """Return whether the wall runs along boundary loop `rim` (as along a vessel end, not across it as
    across a hole in the wall): its normals at the rim edges are at more than 60° to the loop's normal
    (median |cos| < END_MAX_COS)."""
    p = s.points[rim]
    area = np.cross(p - p.mean(axis=0), np.roll(p, -1, axis=0) - p.mean(axis=0)).sum(axis=0)
    if len(rim) < 4 or not np.linalg.norm(area) > 0:
        return False
    half = triangle_edges(s.triangles)
    on_rim = np.isin(half[:, 0], rim) & np.isin(half[:, 1], rim)
    normals = triangle_normals(s.points, s.triangles[np.unique(np.where(on_rim)[0] // 3)])
    cos = np.abs(normals @ area) / (np.linalg.norm(normals, axis=1) * np.linalg.norm(area))
    return bool(np.median(cos) < END_MAX_COS)


def classify_loops(s: Surface, rims: list[np.ndarray], fill_hole=(), keep_opening=()) -> list[BoundaryLoop]:
    """Return a BoundaryLoop per rim of `rims` (given in `loop_order`): an opening or a hole, and why.

    The first rule that applies decides: loop K is kept if K is in `keep_opening`, filled if K is in
    `fill_hole`; a loop of at most FEW_EDGES edges is a hole; one of at least END_RATIO × the local
    vessel radius along which the wall runs is a vessel end (an opening); the largest loop (K = 0) is
    an opening; a loop under HOLE_RATIO × the local vessel radius is a hole; every other loop is an
    opening that is `unsure` (warned), as is the largest when it is under HOLE_RATIO, or under END_RATIO with
    the wall across it (a lone hole in a closed segmentation's wall, whose ends the ends stage opens).
    The local vessel radius is measured at the rim itself, so a short stump on a chamber gets its own
    radius, and a hole in the wall that of the vessel around it.
    """
    if not rims:
        return []
    inward = -1.0 if closed_volume(s) >= 0 else 1.0
    radii = inscribed_radii(s.points, s.triangles, np.concatenate(rims), inward)
    vessel = [float(np.median(r)) for r in np.split(radii, np.cumsum([len(r) for r in rims])[:-1])]
    loops = []
    for k, (rim, local) in enumerate(zip(rims, vessel)):  # a handful of loops
        centre = s.points[rim].mean(axis=0)
        radius = float(np.linalg.norm(s.points[rim] - centre, axis=1).mean())
        ratio = radius / local if local > 0 else float("inf")
        along = wall_runs_along(s, rim)
        unsure = False
        if k in keep_opening:
            action, reason = "opening", f"kept by --keep-opening {k}"
        elif k in fill_hole:
            action, reason = "hole", f"filled by --fill-hole {k}"
        elif len(rim) <= FEW_EDGES:
            action, reason = "hole", f"a defect: only {len(rim)} edges (at most {FEW_EDGES})"
        elif ratio >= END_RATIO and along:
            action, reason = "opening", f"a vessel end: at least {END_RATIO:g} × the local vessel radius, the wall runs along it"
        elif k == 0:
            action, reason = "opening", "the largest loop: never filled unless asked"
            unsure = ratio < HOLE_RATIO or (ratio < END_RATIO and not along)  # small, the wall across it: a hole?
        elif ratio < HOLE_RATIO:
            action, reason = "hole", f"a defect: under {HOLE_RATIO:g} × the local vessel radius"
        else:
            action, unsure = "opening", True
            reason = ("not clearly a hole: " + (f"under {END_RATIO:g} × the local vessel radius" if ratio < END_RATIO
                                                else "the wall lies across it"))
        loops.append(BoundaryLoop(k, len(rim), tuple(float(v) for v in centre), radius, local, along, action,
                                  reason, unsure))
    return loops


def _fill_holes(s: Surface, report: CheckReport, prefix: str, fill_hole=(), keep_opening=()) -> Surface:
    """Return s with the boundary loops that `classify_loops` calls holes closed by a fan from their centre."""
    rims = boundary_loops(s.triangles)
    rims = [rims[i] for i in loop_order(s.points, rims)]
    for k in sorted(set(fill_hole) | set(keep_opening)):
        if k >= len(rims):
            flag = "--fill-hole" if k in fill_hole else "--keep-opening"
            raise BadInputError(f"{prefix}{flag} {k} names no boundary loop: the surface has {len(rims)}, numbered "
                                f"0 to {len(rims) - 1} (see `vascfem info`)" if rims else
                                f"{prefix}{flag} {k} names no boundary loop: the surface is closed")
    both = sorted(set(fill_hole) & set(keep_opening))
    if both:
        raise BadInputError(f"{prefix}loop {both[0]} is given both to --fill-hole and to --keep-opening; give one")
    report.loops = classify_loops(s, rims, fill_hole, keep_opening)
    holes = [rim for rim, loop in zip(rims, report.loops) if loop.action == "hole"]
    report.counts["holes_filled"] = len(holes)
    report.notes += [f"{prefix}boundary {loop.describe()} is neither clearly a vessel end nor clearly a hole "
                     f"({loop.reason}): kept as an opening; `--fill-hole {loop.index}` to close it"
                     for loop in report.loops if loop.unsure]
    if not holes:
        return s
    points, tris = [s.points], [s.triangles]
    n = s.n_points
    for rim in holes:  # a handful of loops; each is one vectorised fan
        if len(rim) == 3:
            tris.append(rim[::-1][None])
            continue
        points.append(s.points[rim].mean(axis=0, keepdims=True))
        tris.append(np.stack([np.roll(rim, -1), rim, np.full(len(rim), n)], axis=1))
        n += 1
    filled = [loop for loop in report.loops if loop.action == "hole"]
    report.repairs.append(f"{prefix}filled {len(holes)} hole(s) in the wall with a fan ("
                          f"{'; '.join(f'{loop.describe()}, {loop.reason}' for loop in filled[:5])}"
                          f"{'; ...' if len(holes) > 5 else ''}); `--keep-opening K` keeps loop K open")
    pad = {k: np.concatenate([v, np.zeros((n - s.n_points,) + v.shape[1:], v.dtype)]) for k, v in s.point_data.items()}
    new_tris = np.vstack(tris)
    ids = np.r_[s.ids, np.full(len(new_tris) - s.n_triangles, WALL_ID)]
    return Surface(np.vstack(points), new_tris, ids, pad)


def closed_volume(s: Surface) -> float:
    """Return the enclosed volume with each boundary loop closed by a fan from its centre (> 0: outward)."""
    half = boundary_edges(s.triangles)
    if len(half) == 0:
        return signed_volume(s.points, s.triangles)
    centres = []
    fans = []
    for k, rim in enumerate(boundary_loops(s.triangles)):  # a handful of loops
        centres.append(s.points[rim].mean(axis=0))
        fans.append(np.stack([np.roll(rim, -1), rim, np.full(len(rim), s.n_points + k)], axis=1))
    return signed_volume(np.vstack([s.points, centres]), np.vstack([s.triangles] + fans))


def _orient_outward(s: Surface, report: CheckReport, prefix: str) -> Surface:
    """Return s with outward normals (positive closed_volume), flipping every triangle if needed."""
    volume = closed_volume(s)
    report.counts["enclosed_volume"] = abs(volume)
    report.counts["flipped_inward"] = volume < 0
    if volume >= 0:
        return s
    report.repairs.append(f"{prefix}the normals pointed inward (enclosed volume {volume:.4g}"
                          f"{' with the openings closed by fans' if len(boundary_edges(s.triangles)) else ''}); "
                          "flipped every triangle to point outward")
    return Surface(s.points, s.triangles[:, ::-1], s.ids, s.point_data)


def _verify_manifold(s: Surface, prefix: str) -> None:
    """Raise BadInputError unless s is non-empty, edge- and vertex-manifold and consistently oriented."""
    if s.n_triangles == 0:
        raise BadInputError(f"{prefix}no triangles are left after the repairs; the surface is unusable")
    edges, _, count = edge_valence(s.triangles)
    _, fans = _vertex_fans(s.triangles, s.n_points)
    inconsistent = _inconsistent_edges(s.triangles)
    problems = [(f"{int((count > 2).sum())} non-manifold edge(s)", edges[count > 2]),
                (f"{int((fans > 1).sum())} non-manifold vertex(es)", np.where(fans > 1)[0]),
                (f"{len(inconsistent)} inconsistently oriented edge(s)", inconsistent)]
    for what, where in problems:
        if len(where):
            raise BadInputError(f"{prefix}after the repairs {what} remain, first at "
                                f"{_at(s.points[np.ravel(where[0])])}; repair the surface there and retry")


def _repair_self_intersections(s: Surface, report: CheckReport, prefix: str) -> Surface:
    """Return s with its small self-intersections smoothed away locally (`vascfem.surface.repair`), one
    repair message naming each region; BadInputError when the crossings are too large to repair."""
    pairs = self_intersections(s)
    report.counts["self_intersections"] = len(pairs)
    if len(pairs) == 0:
        return s
    s, regions = repair_self_intersections(s, pairs, prefix)
    places = "; ".join(f"at {_at(r.centre)}: {r.pairs} pair(s), {r.points} points moved by up to "
                       f"{r.max_displacement:.3g} ({r.max_displacement / r.local_edge:.2f} × the local edge)"
                       for r in regions)
    report.repairs.append(f"{prefix}smoothed away {len(pairs)} small self-intersection(s) (crossing triangle pairs) "
                          f"in {len(regions)} region(s): {places}")
    return s


def triangle_min_angles(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Return the smallest interior angle of each triangle in degrees."""
    p = points[triangles]
    u = np.roll(p, -1, axis=1) - p
    v = np.roll(p, 1, axis=1) - p
    cos = np.einsum("ijk,ijk->ij", u, v) / np.maximum(np.linalg.norm(u, axis=2) * np.linalg.norm(v, axis=2), 1e-300)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).min(axis=1)


def _note_near_degenerate(s: Surface, report: CheckReport, prefix: str) -> None:
    """Count triangles with a min angle under NEAR_DEGENERATE_DEG and note the worst."""
    angles = triangle_min_angles(s.points, s.triangles)
    worst = int(np.argmin(angles))
    bad = int((angles < NEAR_DEGENERATE_DEG).sum())
    report.counts.update(near_degenerate=bad, min_angle_deg=float(angles[worst]))
    if bad:
        report.notes.append(f"{prefix}{bad} near-degenerate triangle(s) with an angle under "
                            f"{NEAR_DEGENERATE_DEG:g}°, worst {angles[worst]:.3g}° (triangle {worst} at "
                            f"{_at(s.points[s.triangles[worst]])}); remeshing replaces them")


