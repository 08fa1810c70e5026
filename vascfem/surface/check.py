"""Checking and repairing a lumen surface before meshing, and describing it (`vascfem info`).

The repairs run in this order, each on whole arrays, each reported by one warning that says
what was done and where:

1. degenerate triangles: a repeated vertex -> removed; zero area -> its shortest edge collapsed
   (`trim.collapse`);
2. duplicated triangles: a pair of opposite winding (a double-sided fin) -> both removed; copies
   of the same winding -> one kept;
3. ragged vessel ends: a cluster of defects (non-manifold edges or vertices, inconsistently
   oriented edges) with boundary vertices, all in one plane beyond which the surface does not go
   (a partly closed, badly cut end) -> the end is cut off by that plane moved inward past the last
   defect (`vascfem.surface.trim`: crossing triangles split, no slivers, the new rim planar);
4. flaps (triangles hanging from a non-manifold edge by one edge) -> removed; then non-manifold
   vertices (sheets that touch at a point) -> split, one copy per fan (`manifold.vertex_fans`);
5. pieces not connected to the largest (by area) -> removed when they are debris (small and not
   crossing it); a large or crossing piece is refused;
6. inconsistent orientation -> the smaller part of each component flipped (`manifold.orientation_flips`);
7. holes in the wall -> filled with a fan; only loops that are clearly defects are holes, every
   other loop is an opening (`vascfem.surface.loops`: `classify_loops`, the rules in its docstring;
   `fill_hole` and `keep_opening` name loops to decide otherwise);
8. inward orientation -> all triangles flipped. Outward means a positive enclosed volume, for an
   open surface with each loop closed temporarily by a fan from its centre (`loops.closed_volume`).

What cannot be repaired raises BadInputError naming the place: non-manifold edges outside a
ragged end, a non-orientable surface, self-intersections. Near-degenerate triangles (min angle
under 1°) and a size that suggests metres are reported as notes; nothing is changed for them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vascfem.errors import BadInputError
from vascfem.geometry.intersections import self_intersections
from vascfem.surface.repair import repair_self_intersections
from vascfem.model import Surface
from vascfem.options import Param, ParamGroup
from vascfem.surface.loops import BoundaryLoop, closed_volume, fill_holes
from vascfem.surface.manifold import (components, edge_table, inconsistent_edges, orientation_flips, remembering,
                                      vertex_fans)
from vascfem.surface.trim import collapse, mean_edge, subset, trim_ragged_ends
from vascfem.geometry.topology import boundary_edges, triangle_areas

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
"""What the check stage does with chosen boundary loops, overriding `loops.classify_loops`."""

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
    `loops.classify_loops` says (parameters: `PARAMS`).
    """
    with remembering():  # the steps ask the same topology of an unchanged surface
        return _repair_surface(surface, source, fill_hole, keep_opening)


def _repair_surface(surface: Surface, source: str, fill_hole: tuple[int, ...],
                    keep_opening: tuple[int, ...]) -> tuple[Surface, CheckReport]:
    report = CheckReport()
    prefix = f"{source}: " if source else ""
    if surface.n_triangles == 0:
        raise BadInputError(f"{prefix}the surface has no triangles; vascfem needs a triangulated lumen surface")
    s = surface.copy()
    _, _, count = edge_table(s.triangles)
    report.counts.update(input_components=components(s.triangles)[0],
                         nonmanifold_edges=int((count > 2).sum()),
                         inconsistent_edges=len(inconsistent_edges(s.triangles)),
                         nonmanifold_vertices=int((vertex_fans(s.triangles, s.n_points)[1] > 1).sum()))
    chosen = PARAMS.check(fill_hole=fill_hole, keep_opening=keep_opening)
    for step in (_remove_degenerate, _remove_duplicates, trim_ragged_ends, _remove_flaps, _split_nonmanifold_vertices,
                 _refuse_nonmanifold_edges, _keep_largest_component, _orient_consistently,
                 lambda s, report, prefix: fill_holes(s, report, prefix, **chosen), _orient_outward):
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


def _remove_degenerate(s: Surface, report: CheckReport, prefix: str) -> Surface:
    """Return s without repeated-vertex triangles and with the shortest edge of each zero-area one collapsed."""
    t = s.triangles
    repeated = (t[:, 0] == t[:, 1]) | (t[:, 1] == t[:, 2]) | (t[:, 0] == t[:, 2])
    if repeated.any():
        report.repairs.append(f"{prefix}removed {int(repeated.sum())} degenerate triangle(s) with a repeated "
                              f"vertex, first near {_at(s.points[t[repeated][0]])}")
        s = subset(s, ~repeated)
    zero = triangle_areas(s.points, s.triangles) < ZERO_AREA * mean_edge(s) ** 2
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


def _remove_flaps(s: Surface, report: CheckReport, prefix: str) -> Surface:
    """Return s without flaps: triangles on a non-manifold edge with two free (boundary) edges, repeatedly."""
    removed, where = 0, None
    while True:  # a flap of k triangles goes in k rounds at most; real surfaces have one or two
        edges, inverse, count = edge_table(s.triangles)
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
    if edge_table(s.triangles)[2].max(initial=0) > 2:
        return s
    label, fans = vertex_fans(s.triangles, s.n_points)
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
    edges, _, count = edge_table(s.triangles)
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
    n, label = components(s.triangles)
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
    edges, _, count = edge_table(s.triangles)
    _, fans = vertex_fans(s.triangles, s.n_points)
    inconsistent = inconsistent_edges(s.triangles)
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
