"""The boundary loops of a surface at the check stage: openings or holes, the holes filled, the enclosed volume.

`classify_loops` tells a vessel end (an opening) from a hole in the wall (a defect) by three measures of each
loop: its radius over the local vessel radius (the median inscribed-ball radius at its rim vertices,
`inscribed_radii`: a short stump on a chamber gets its own radius, a hole in the wall that of the vessel around
it), whether the wall runs along it, as along a vessel end, or lies across it, as across a hole
(`wall_runs_along`), and its radius in its own edges (a segmentation drop-out is a voxel or two across: a few
triangles of the staircase). Its docstring gives the rules, FEW_EDGES, DROP_OUT_EDGES, HOLE_RATIO and END_RATIO
their thresholds.
`fill_holes` (step 7 of `vascfem.surface.check`) closes the holes with a fan from their centre, `--fill-hole K`
and `--keep-opening K` deciding for loop K. `closed_volume` is the enclosed volume of the surface with each loop
closed by such a fan: its sign says whether the normals point outward.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vascfem.errors import BadInputError
from vascfem.geometry.inscribed import inscribed_radii
from vascfem.model import WALL_ID, Surface
from vascfem.surface.openings import loop_order
from vascfem.geometry.topology import signed_volume, triangle_edges, triangle_normals
from vascfem.surface.manifold import boundary_half_edges, loops as boundary_loops

FEW_EDGES = 6
"""A loop of at most this many edges is a defect (a missing vertex's fan, a missing triangle or two):
the smallest real vessel ends in the shared models have 11 edges."""

HOLE_RATIO = 0.2
"""A loop whose radius is under this × the local vessel radius is a defect."""

DROP_OUT_EDGES = 1.6
"""A loop with the wall across it, smaller than the local vessel radius and at most this × its mean edge in
radius, is a defect: a drop-out in a marching-cubes wall. Issue 28's corpus (holes of one voxel punched in
staircase walls at 0.5–1 mm anisotropic voxels; 7–13 edges, 0.17–0.56 × the local vessel radius: a voxel is a
large part of a small vessel, so the ratio alone cannot tell them) measures 0.95–1.47; the two-ring hole
punched in the smooth carotid (test_check) 1.85, the 3.2-radius hole in the chamber (test_holes) 3.45, which
stay unsure; the smallest real ends (cerebral_arteries, 11 edges) measure 1.77 but the wall runs along them."""

END_RATIO = 0.5
"""A loop at least this × the local vessel radius, along which the wall runs, is a vessel end; the
real ends of the shared models measure 1.0 to 1.4, those of issue 28's marching-cubes corpus 1.1 to 1.9 (the
inscribed ball is smaller than the rim)."""

END_MAX_COS = 0.5
"""The wall runs along a loop when the median |cos| of wall normals at its rim to its normal is under this."""


def _at(points: np.ndarray) -> str:
    """Return '(x, y, z)' of the mean of `points` for messages."""
    c = np.asarray(points, dtype=float).reshape(-1, 3).mean(axis=0)
    return "(" + ", ".join(f"{v:.4g}" for v in c) + ")"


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
    on = np.zeros(s.n_points, dtype=bool)
    on[rim] = True
    on_rim = on[half[:, 0]] & on[half[:, 1]]
    normals = triangle_normals(s.points, s.triangles[np.unique(np.where(on_rim)[0] // 3)])
    cos = np.abs(normals @ area) / (np.linalg.norm(normals, axis=1) * np.linalg.norm(area))
    return bool(np.median(cos) < END_MAX_COS)


def classify_loops(s: Surface, rims: list[np.ndarray], fill_hole=(), keep_opening=()) -> list[BoundaryLoop]:
    """Return a BoundaryLoop per rim of `rims` (given in `loop_order`): an opening or a hole, and why.

    The first rule that applies decides: loop K is kept if K is in `keep_opening`, filled if K is in
    `fill_hole`; a loop of at most FEW_EDGES edges is a hole; one of at least END_RATIO × the local
    vessel radius along which the wall runs is a vessel end (an opening); a loop with the wall across it,
    under the local vessel radius and at most DROP_OUT_EDGES × its mean edge in radius is a hole (a
    drop-out, even the largest: a closed segmentation's only loops may be drop-outs); the largest loop (K = 0) is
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
        mean_edge = float(np.linalg.norm(s.points[rim] - s.points[np.roll(rim, 1)], axis=1).mean())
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
        elif not along and ratio < 1 and radius <= DROP_OUT_EDGES * mean_edge:
            action, reason = "hole", (f"a defect, a drop-out: {radius / mean_edge:.2g} × its mean edge in radius "
                                      f"(at most {DROP_OUT_EDGES:g}), the wall across it")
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


def fill_holes(s: Surface, report, prefix: str, fill_hole=(), keep_opening=()) -> Surface:
    """Return s with the boundary loops that `classify_loops` calls holes closed by a fan from their centre.

    `report`: the check stage's `CheckReport`, given the loops, the repair, a note per unsure loop and the count.
    """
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
    half = boundary_half_edges(s.triangles)
    if len(half) == 0:
        return signed_volume(s.points, s.triangles)
    centres = []
    fans = []
    for k, rim in enumerate(boundary_loops(s.triangles)):  # a handful of loops
        centres.append(s.points[rim].mean(axis=0))
        fans.append(np.stack([np.roll(rim, -1), rim, np.full(len(rim), s.n_points + k)], axis=1))
    return signed_volume(np.vstack([s.points, centres]), np.vstack([s.triangles] + fans))
