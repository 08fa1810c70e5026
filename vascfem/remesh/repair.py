"""The check and local repair of a remesh: where the result has slivers or crossing triangles, the
target is shrunk around them and the surface is remeshed from T0 again; what is left is refused.

The result is checked for slivers (f > `REPAIR_ASPECT_RATIO`) and crossing triangle pairs
(`vascfem.geometry.intersections`); around each the target is multiplied by `REPAIR_SHRINK` and
blended back, and the surface is remeshed from T0 at that target, up to `repair_rounds` times
(`remesh_and_repair`). Only what is left then (f > `MAX_ASPECT_RATIO` or a crossing) is refused
(`unrepaired` words the refusal); `describe_shrink` words the shrink of a remesh that succeeded as a
warning.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from vascfem.geometry.intersections import self_intersections
from vascfem.geometry.locator import Locator
from vascfem.geometry.topology import frobenius_aspect_ratio
from vascfem.model import Surface
from vascfem.remesh.levels import run_levels
from vascfem.remesh.stats import RemeshStats, triangle_estimate
from vascfem.sizing.feature_size import graded_minimum

MAX_ASPECT_RATIO = 10.0
"""A remeshed triangle with a larger Frobenius aspect ratio is degenerate: left after the repair, the
remesh is refused."""

REPAIR_ASPECT_RATIO = 3.0
"""A remeshed triangle with a larger Frobenius aspect ratio (a sliver: an angle under about 11°) is
repaired: on the shared models at the defaults the largest is 1.43, on the marching-cubes corpus 1.95
(2.66 at R_el 0.5); the example vessel without the feature-size shrink has 3.9 at R_el 0.7, 5.3 at 0.8
and 29 at 1.0, and the open CT aorta of the corpus at R_el 1 3.9 with it (at 4 it was left)."""

REPAIR_SHRINK = 0.6
"""Each repair round multiplies the target by this at the T0 points near an offending triangle."""

REPAIR_REACH = 1.5
"""Near an offending triangle: within this × its target edge of its centroid (its one-ring and the next)."""


@dataclass
class Repair:
    """What `remesh_and_repair` did: the offenders left (triangle ids of the final mesh; (k, 2) crossing pairs),
    how many of the first result's it removed, and the rounds it ran."""

    degenerate: np.ndarray
    crossing: np.ndarray
    degenerate_repaired: int
    crossings_repaired: int
    rounds: int
    aspect_ratio: np.ndarray
    """The Frobenius aspect ratio f of each triangle of the final mesh (for its quality figures)."""


def offenders(surface: Surface, f: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Return (the triangles with f > `REPAIR_ASPECT_RATIO`, the (k, 2) crossing triangle pairs); f: the
    triangles' aspect ratios when known."""
    f = frobenius_aspect_ratio(surface.points, surface.triangles) if f is None else f
    return np.flatnonzero(~(f <= REPAIR_ASPECT_RATIO)), self_intersections(surface)


def remesh_and_repair(reference: Surface, edge_length: np.ndarray, corners: np.ndarray, locator: Locator, p: dict,
                      cos_turn: float) -> tuple[tuple, Repair]:
    """Return (the last `run_levels`, what the repair left and did): remesh, and while the result has offenders
    (`offenders`: slivers f > `REPAIR_ASPECT_RATIO`, crossing pairs), at most `repair_rounds` times,
    shrink the target around them (`_shrunk_around`) and remesh from T0 again (not when the shrunk field
    would ask for more than `max_triangles`).

    From T0, not on from the result: refining a fold keeps it folded (on the example vessel at R_el
    0.8, 5 crossing pairs became 63 and then 180 628 when the iterations went on at the shrunk
    target), while a mesh made at the shrunk target from the start does not fold there. Away from the
    shrunk places the field is the same, and so is the kind of mesh made there; the cost is one
    remesh per round, only when there is something to repair."""
    tree = cKDTree(reference.points)
    first = None
    rounds = 0
    while True:
        run = run_levels(reference, edge_length, corners, locator, p, cos_turn)
        surface = run[0].surface()
        f = frobenius_aspect_ratio(surface.points, surface.triangles)
        degenerate, crossing = offenders(surface, f)
        if first is None:
            first = (len(degenerate), len(crossing))
        if not (len(degenerate) or len(crossing)) or rounds == p["repair_rounds"]:
            break
        shrunk = _shrunk_around(reference, tree, edge_length, surface, np.unique(np.r_[degenerate, crossing.ravel()]))
        if triangle_estimate(reference, shrunk) > p["max_triangles"]:
            break
        rounds += 1
        edge_length = shrunk
    return run, Repair(degenerate, crossing, max(first[0] - len(degenerate), 0), max(first[1] - len(crossing), 0), rounds,
                       f)


def _shrunk_around(reference: Surface, tree: cKDTree, field: np.ndarray, surface: Surface, bad: np.ndarray) -> np.ndarray:
    """Return the field × `REPAIR_SHRINK` at the T0 points within `REPAIR_REACH`·L of the centroid of each
    triangle `bad` of `surface` (and at the nearest one), blended back into the field (`graded_minimum`)."""
    centre = surface.points[surface.triangles[bad]].mean(axis=1)
    reach = REPAIR_REACH * surface.point_data["TargetEdgeLength"][surface.triangles[bad]].mean(axis=1)
    near = np.unique(np.concatenate([np.concatenate(tree.query_ball_point(centre, reach)).astype(np.int64),
                                     tree.query(centre)[1]]))
    limit = np.full(len(field), np.inf)
    limit[near] = REPAIR_SHRINK * field[near]
    return graded_minimum(reference, field, limit)


def unrepaired(surface: Surface, repair: Repair, budget: bool, factor: np.ndarray) -> str:
    """Return the refusal of a remesh whose repair failed: what is left, where, what was tried (`budget`:
    the triangle budget stopped the rounds)."""
    f = frobenius_aspect_ratio(surface.points, surface.triangles)
    bad = np.r_[repair.degenerate, repair.crossing.ravel()]
    worst = int(bad[np.argmax(f[bad])])
    where = np.round(surface.points[surface.triangles[worst]].mean(axis=0), 4).tolist()
    left = []
    if len(repair.degenerate):
        left.append(f"{len(repair.degenerate)} degenerate triangles (aspect ratio up to {f[repair.degenerate].max():.3g})")
    if len(repair.crossing):
        left.append(f"{len(repair.crossing)} crossing triangle pairs")
    shrunk = f" (the target shrunk down to {factor.min():.2g}× the sizing field)" if factor.min() < 1 else ""
    stopped, more = ((" (another would ask for more than --max-triangles)", "a larger --max-triangles") if budget
                     else ("", "more --repair-rounds"))
    return (f"remeshing left {' and '.join(left)} after {repair.rounds} rounds of local repair{stopped}{shrunk}, the "
            f"worst near {where}, target edge "
            f"{surface.point_data['TargetEdgeLength'][surface.triangles[worst]].mean():.3g}: the surface is not meshable "
            f"there at this size; check the input near that point (a fold, a gap narrower than the target), or allow {more}")


def describe_shrink(stats: RemeshStats) -> str | None:
    """Return the warning that says where and how much the target edge was shrunk (None: nowhere)."""
    if not stats.shrunk_places:
        return None
    places = "; ".join(f"near {q['centre']} ({100 * q['area_share']:.2g}% of the surface, to {q['min_factor']:.2f}×)"
                       for q in stats.shrunk_places)
    repaired = [f"{n} {what}" for n, what in ((stats.degenerate_repaired, "degenerate triangles"),
                                             (stats.crossings_repaired, "crossing triangle pairs")) if n]
    return (f"the target edge was too long for the vessel in places and was shrunk there: "
            f"{100 * stats.target_shrunk_area_share:.2g}% of the surface, down to {stats.target_shrunk_min_factor:.2f}× "
            f"the sizing field ({places})" + (f"; repaired {' and '.join(repaired)}" if repaired else ""))
