"""Explicit surface remeshing T0 -> T: edge split, collapse, flip and tangential relaxation, every point
projected back onto T0.

One iteration (Botsch–Kobbelt): split edges longer than 1.4·L, collapse edges shorter than 0.8·L
(Botsch–Kobbelt's 4/3 and 4/5 leave the median edge at ≈ 0.94·L on our models; 1.4 centres it),
flip edges towards valence 6, relax vertices in their tangent plane and project them onto T0.
Split and collapse compare each edge with L/ρ̄, ρ̄ the local density (the mean edge/target over about
three rings, `_local_density`): any uniform edge/target inside the 0.8–1.4 band is stable, so without
ρ̄ a region keeps whatever its start gave it (0.90–1.14 × L inside a refinement sphere on the carotid,
0.98 outside it); with ρ̄ the band moves until the region's mean edge/target is 1 (0.99–1.00 inside).
Iterations stop when each kind of operation touches at most `settled_share` of the vertices
(the mesh has settled) or after `max_iterations`; then a few relaxation passes with angle flips.
Two levels (`coarse_factor` c = 2): the iterations first run from T0 to the target c·L, that mesh
gets one Loop subdivision (every new vertex has valence 6) and is projected onto T0, and the
iterations run again to L. Started from T0 directly, the collapses leave 5–7 dislocations that
flips cannot remove (≈ 76% valence 6); the subdivided coarse mesh keeps c⁻² of them (≈ 92%).
L is the target edge length, read from the sizing field on T0 through the locator. Points move
only on the reference triangles of their own entity (wall on the wall, a cap in its plane); rim
vertices (where two entities meet) move only along the original rim polyline; edges between
entities are never flipped. Feature lines (creases of T0 sharper than `feature_angle` that cut
the wall into patches, `vascfem.geometry.features`) are kept by the same rules: each patch is an
entity of its own while remeshing, and the patch ids are mapped back to the entity ids at the end;
a line's corners (where it turns by more than the feature angle) are FIXED like the points where
three patches meet.
The topological passes are numba kernels over an array half-edge mesh
(`remesh_kernels`); projection is one batched locator query per pass.

Where the target is too long for the geometry, it is shrunk, locally, and the remesh goes on:
- before: to the local feature size λ of T0 (`feature_size` auto: the distance across the lumen and
  the gap to an opposite wall along each wall point's normal, `vascfem.sizing.feature_size`),
  L' = min(L, λ) blended back into L at gradation 0.3;
- after: the result is checked for slivers (f > `REPAIR_ASPECT_RATIO`) and crossing triangle pairs
  (`vascfem.geometry.intersections`); around each the target is multiplied by `REPAIR_SHRINK` and
  blended back, and the surface is remeshed from T0 at that target, up to `repair_rounds` times
  (`_repaired`). Only what is left then (f > `MAX_ASPECT_RATIO` or a crossing) is refused.
The statistics give the area share where the target was shrunk, the smallest factor, the places
(`shrunk_places`) and what the repair removed; `describe_shrink` words them as a warning.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from vascfem.remesh import kernels as K
from vascfem.errors import BadInputError, MeshingError
from vascfem.geometry.features import Patches, feature_patches
from vascfem.geometry.intersections import self_intersections
from vascfem.geometry.locator import Locator
from vascfem.geometry.projection import Projector
from vascfem.model import Surface
from vascfem.options import Param, ParamGroup
from vascfem.sizing.feature_size import graded_minimum, local_feature_size
from vascfem.surface.subdivision import loop_subdivide
from vascfem.geometry.topology import frobenius_aspect_ratio, point_adjacency, triangle_areas, unique_edges

MAX_TRIANGLES = 20_000_000
"""A sizing field asking for more triangles than this is refused."""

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

COARSE_MIN_SHARE, COARSE_MAX_F = 0.98, 2.0
"""A coarse-level mesh with f ≤ 1.2 for fewer triangles, or a larger max f, is not used as the start."""

MIN_FEATURE_PATCH = 10.0
"""A patch cut off by creases that holds fewer target triangles (or fewer triangles of T0) than
this is no patch (its creases are noise or too small to mesh along): on the shared models, clean
or with 10% vertex noise, every such patch is under 10; the example vessel's are 57 and more."""
CREASE_SCALE = 0.5
"""A crease must be sharp over this many target edges around it: the crotch of a bifurcation is
(36–45° over one target edge, 40–133° over half), the voxel steps of a marching-cubes surface are not."""

DENSITY_STEPS = 10
"""Neighbour averagings of the local density ρ̄ (about 3 rings around each vertex): on the carotid with a
refinement sphere, 4 and 25 give the same edge/target inside and outside it to ±2%."""

PARAMS = ParamGroup("remesh", "Remeshing (advanced)", advanced=True, params=(
    Param("split_ratio", float, 1.4, "split edges longer than this × the target edge L", low=1, low_open=True),
    Param("collapse_ratio", float, 0.8, "collapse edges shorter than this × L", low=0, high=1, low_open=True, high_open=True),
    Param("valence_collapse_ratio", float, 1.0, "also collapse edges shorter than this × L where that evens out valences",
          low=0, low_open=True),
    Param("coarse_factor", float, 2.0, "remesh first to this × L, Loop-subdivide, then to L (1: one level, from T0)",
          low=1),
    Param("max_iterations", int, 20, "most split/collapse/flip/relax iterations per level", low=1),
    Param("settled_share", float, 0.002, "stop when each kind of operation touches at most this share of the vertices",
          low=0, high=1),
    Param("flip_sweeps", int, 4, "valence flip sweeps per iteration", low=0),
    Param("final_relaxations", int, 5, "angle-flip and relaxation passes after the iterations", low=0),
    Param("relax_step", float, 0.5, "tangential relaxation step, a fraction of the way to the weighted centroid",
          low=0, high=1, low_open=True),
    Param("max_normal_turn", float, 0.6, "refuse a collapse or flip that turns a triangle normal by more (radians)",
          low=0, high=3.1416, low_open=True),
    Param("max_dihedral_change", float, 0.2, "refuse a flip that sharpens the dihedral angle by more (radians)",
          low=0, low_open=True),
    Param("min_valence", int, 4, "refuse a collapse that leaves a vertex with fewer edges", low=3),
    Param("max_valence", int, 10, "refuse a collapse that leaves a vertex with more edges", low=6),
    Param("max_triangles", int, MAX_TRIANGLES, "refuse a sizing field asking for more triangles", low=1),
    Param("feature_angle", float, 45.0, "keep creases of T0 sharper than this dihedral angle (degrees) as feature "
          "lines, where they cut the wall into patches (180: no feature lines)", low=0, high=180),
    Param("feature_size", str, "auto", "auto: shrink the target edge where it is longer than the local feature size "
          "(the distance across the lumen, the gap to an opposite wall); off: keep the sizing field",
          choices=("auto", "off")),
    Param("repair_rounds", int, 6, "most rounds of local repair (the target shrunk around each degenerate or "
          "crossing triangle, the mesh remeshed there) before a bad result is refused", low=0),
))
"""The parameters of `remesh` (angles in radians, the feature angle in degrees)."""


@dataclass
class SurfaceQuality:
    """The remesh quality figures of a surface against its target edge length."""

    triangles: int
    points: int
    share_f_le_1_2: float
    """Share of triangles with Frobenius aspect ratio f ≤ 1.2."""
    max_f: float
    valence_histogram: dict[int, int]
    """Interior vertices per valence."""
    share_valence_6: float
    min_valence: int
    max_valence: int
    edge_ratio_median: float
    """Median over triangles of mean edge length / mean target."""
    edge_ratio_p5_p95: list[float]
    share_edge_ratio_0_7_1_3: float

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class RemeshStats(SurfaceQuality):
    """What `remesh` made: the quality figures, the iterations run and the distance to T0."""

    seconds: float = 0.0
    iterations: int = 0
    operations: list[dict] | None = None
    """Operation counts of each iteration of the final level."""
    coarse_iterations: int = 0
    coarse_start: bool = False
    """True when the final level started from the subdivided coarse mesh, False when from T0."""
    max_distance_to_reference: float = 0.0
    feature_edges: int = 0
    """Edges of T0 on its feature lines."""
    feature_patches: int = 0
    """Patches the feature lines cut off the entities (0: no feature line)."""
    target_shrunk_area_share: float = 0.0
    """Share of T0's area where the target edge was shrunk below the sizing field (local feature size
    and repair together)."""
    target_shrunk_min_factor: float = 1.0
    """Smallest target / sizing field over T0 (1: nothing shrunk)."""
    feature_size_area_share: float = 0.0
    """Share of T0's area shrunk to the local feature size before remeshing (`vascfem.sizing.feature_size`)."""
    degenerate_repaired: int = 0
    """Triangles with f > `REPAIR_ASPECT_RATIO` in the first result that the repair removed."""
    crossings_repaired: int = 0
    """Crossing triangle pairs in the first result that the repair removed."""
    repair_rounds: int = 0
    shrunk_places: list[dict] | None = None
    """The largest connected places where the target was shrunk: centre (the point shrunk most), area
    share of T0, smallest factor."""


def remesh(reference: Surface, edge_length: np.ndarray, patches: Patches | None = None,
           **params) -> tuple[Surface, RemeshStats]:
    """Return (the remeshed surface with ids and point data "TargetEdgeLength", statistics).

    reference: the capped closed surface T0 (ids wall 1, caps 2, ...); edge_length: the target edge
    length at each of its points; patches: T0's feature-line patches (`reference_patches` at the
    feature angle when None). Parameters: `PARAMS`.
    """
    p = {**PARAMS.defaults(), **PARAMS.check(**params)}
    requested = _checked_sizing(reference, edge_length, p["max_triangles"])
    t_start = time.perf_counter()
    edge_length = requested
    if p["feature_size"] == "auto":
        edge_length = _checked_sizing(
            reference, graded_minimum(reference, requested, local_feature_size(reference, requested)), p["max_triangles"])
    feature_shrunk = edge_length < requested
    if patches is None:
        patches = reference_patches(reference, edge_length, p["feature_angle"])
    reference = Surface(reference.points, reference.triangles, patches.ids)
    locator = Locator(reference)
    cos_turn = float(np.cos(p["max_normal_turn"]))
    corners = reference.points[patches.corners]
    run, repair = _repaired(reference, edge_length, corners, locator, p, cos_turn)
    mesh, history, coarse_history, coarse_used, projector = run
    surface = mesh.surface()
    surface.ids = patches.entity[surface.ids].astype(np.int32)
    seconds = time.perf_counter() - t_start
    point_area = _point_areas(reference)
    factor = projector.edge_length / requested
    stats = RemeshStats(
        **quality(surface, surface.point_data["TargetEdgeLength"]).as_dict(),
        seconds=seconds, iterations=len(history), operations=history,
        coarse_iterations=len(coarse_history), coarse_start=coarse_used,
        max_distance_to_reference=float(locator.closest(surface.points, hint=mesh.RT[: mesh.nv]).distance.max()),
        feature_edges=patches.crease_edges, feature_patches=patches.extra,
        target_shrunk_area_share=float(point_area[factor < 1].sum() / point_area.sum()),
        target_shrunk_min_factor=float(factor.min()),
        feature_size_area_share=float(point_area[feature_shrunk].sum() / point_area.sum()),
        degenerate_repaired=repair.degenerate_repaired, crossings_repaired=repair.crossings_repaired,
        repair_rounds=repair.rounds, shrunk_places=shrunk_places(reference, factor, point_area))
    if repair.degenerate.size or repair.crossing.size:
        raise MeshingError(_unrepaired(surface, repair, repair.rounds < p["repair_rounds"], factor))
    return surface, stats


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


def reference_patches(reference: Surface, edge_length: np.ndarray, angle: float) -> Patches:
    """Return T0's patches along its feature lines, each of weight at least `MIN_FEATURE_PATCH`: a
    triangle weighs min(A / (√3/4·L²), 1), L the mean target at its corners (so a patch holds that
    many target triangles and that many triangles of T0: two large noisy triangles are no patch), and
    each crease sharp over half a target edge (voxel steps are not)."""
    target = np.sqrt(3) / 4 * edge_length[reference.triangles].mean(axis=1) ** 2
    weight = np.minimum(triangle_areas(reference.points, reference.triangles) / target, 1.0)
    return feature_patches(reference, angle, weight, MIN_FEATURE_PATCH, scale=CREASE_SCALE * edge_length)


def _coarse_start(reference, edge_length, corners, locator, projector, p, cos_turn) -> tuple["_Mesh | None", list[dict]]:
    """Return (the working mesh at L from the coarse level, its iterations), or (None, ...) when the
    coarse level is off or its mesh is poor (`COARSE_MIN_SHARE`, `COARSE_MAX_F`: the coarse target
    is too long for the vessel), in which case remeshing starts from T0."""
    if p["coarse_factor"] <= 1:
        return None, []
    coarse_length = p["coarse_factor"] * edge_length
    mesh = _Mesh.from_surface(reference, coarse_length, corners)
    history = _iterate(mesh, _Projector(reference, coarse_length, locator), p, cos_turn)
    coarse = mesh.surface()
    f = frobenius_aspect_ratio(coarse.points, coarse.triangles)
    if (f <= 1.2).mean() < COARSE_MIN_SHARE or f.max() > COARSE_MAX_F:
        return None, history
    start = loop_subdivide(coarse, 1)
    mesh = _Mesh.from_surface(start, start.point_data["TargetEdgeLength"] / p["coarse_factor"], corners)
    projector.project(mesh, mesh.VF[: mesh.nv] != K.FIXED)
    return mesh, history


def _iterate(mesh: "_Mesh", projector: "_Projector", p: dict, cos_turn: float) -> list[dict]:
    """Run split / collapse / flip / relax iterations until settled, then the final relaxations;
    return the operation counts of each iteration."""
    K.flip_pass(*mesh.flip_args(), cos_turn, p["max_dihedral_change"], True, 1000)
    history = []
    for iteration in range(p["max_iterations"]):
        density = _local_density(mesh)
        ops = dict(split=mesh.split(p["split_ratio"], density))
        projector.project(mesh, mesh.VNEW[: mesh.nv].astype(bool))
        ops["collapse"] = K.collapse_pass(*mesh.collapse_args(density), p["collapse_ratio"],
                                          p["split_ratio"], cos_turn, p["min_valence"], p["max_valence"],
                                          p["valence_collapse_ratio"])
        mesh.compact()
        ops["flip"] = _flip_until_settled(mesh, cos_turn, p["max_dihedral_change"], p["flip_sweeps"])
        ops["flip"] += K.flip_pass(*mesh.flip_args(), cos_turn, p["max_dihedral_change"], True, 0)
        _relax(mesh, projector, p["relax_step"], cos_turn)
        history.append(ops)
        if iteration >= 2 and max(ops.values()) <= p["settled_share"] * mesh.nv:
            break
    for _ in range(p["final_relaxations"]):
        K.flip_pass(*mesh.flip_args(), cos_turn, p["max_dihedral_change"], True, 0)
        _relax(mesh, projector, p["relax_step"], cos_turn)
    return history


@dataclass
class _Repair:
    """What `_repaired` did: the offenders left (triangle ids of the final mesh; (k, 2) crossing pairs),
    how many of the first result's it removed, and the rounds it ran."""

    degenerate: np.ndarray
    crossing: np.ndarray
    degenerate_repaired: int
    crossings_repaired: int
    rounds: int


def offenders(surface: Surface) -> tuple[np.ndarray, np.ndarray]:
    """Return (the triangles with f > `REPAIR_ASPECT_RATIO`, the (k, 2) crossing triangle pairs)."""
    f = frobenius_aspect_ratio(surface.points, surface.triangles)
    return np.flatnonzero(~(f <= REPAIR_ASPECT_RATIO)), self_intersections(surface)


def _run(reference: Surface, edge_length: np.ndarray, corners: np.ndarray, locator: Locator, p: dict,
         cos_turn: float) -> tuple["_Mesh", list[dict], list[dict], bool, "_Projector"]:
    """Return (the working mesh remeshed from T0 to the field, its iterations, the coarse level's, whether
    the coarse level was the start, its projector)."""
    projector = _Projector(reference, edge_length, locator)
    mesh, coarse_history = _coarse_start(reference, edge_length, corners, locator, projector, p, cos_turn)
    coarse_used = mesh is not None
    if not coarse_used:
        mesh = _Mesh.from_surface(reference, edge_length, corners)
    history = _iterate(mesh, projector, p, cos_turn)
    return mesh, history, coarse_history, coarse_used, projector


def _repaired(reference: Surface, edge_length: np.ndarray, corners: np.ndarray, locator: Locator, p: dict,
              cos_turn: float) -> tuple[tuple, _Repair]:
    """Return (the last `_run`, what the repair left and did): remesh, and while the result has offenders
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
        run = _run(reference, edge_length, corners, locator, p, cos_turn)
        surface = run[0].surface()
        degenerate, crossing = offenders(surface)
        if first is None:
            first = (len(degenerate), len(crossing))
        if not (len(degenerate) or len(crossing)) or rounds == p["repair_rounds"]:
            break
        shrunk = _shrunk_around(reference, tree, edge_length, surface, np.unique(np.r_[degenerate, crossing.ravel()]))
        if _triangle_estimate(reference, shrunk) > p["max_triangles"]:
            break
        rounds += 1
        edge_length = shrunk
    return run, _Repair(degenerate, crossing, max(first[0] - len(degenerate), 0), max(first[1] - len(crossing), 0), rounds)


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


def _unrepaired(surface: Surface, repair: _Repair, budget: bool, factor: np.ndarray) -> str:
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


def _point_areas(surface: Surface) -> np.ndarray:
    """Return a third of the area of the triangles at each point (they sum to the surface's area)."""
    return np.bincount(surface.triangles.ravel(), np.repeat(triangle_areas(surface.points, surface.triangles) / 3, 3),
                       minlength=surface.n_points)


SHRUNK_PLACES = 3
"""The warning and the statistics name this many of the largest shrunk places."""


def shrunk_places(surface: Surface, factor: np.ndarray, point_area: np.ndarray) -> list[dict]:
    """Return the `SHRUNK_PLACES` largest connected places of T0 with factor < 1 (by area): the point
    shrunk most (rounded to 4 digits), the place's share of the area, its smallest factor."""
    shrunk = np.flatnonzero(factor < 1)
    if not len(shrunk):
        return []
    adjacency = point_adjacency(surface.triangles, surface.n_points)[shrunk][:, shrunk]
    _, label = connected_components(adjacency, directed=False)
    area = np.bincount(label, point_area[shrunk])
    places = []
    for k in np.argsort(-area, kind="stable")[:SHRUNK_PLACES]:
        members = shrunk[label == k]
        worst = members[np.argmin(factor[members])]
        places.append(dict(centre=np.round(surface.points[worst], 4).tolist(), area_share=float(area[k] / point_area.sum()),
                           min_factor=float(factor[worst])))
    return places


def _triangle_estimate(reference: Surface, edge_length: np.ndarray) -> float:
    """Return the number of triangles the field asks for: Σ A_t / (√3/4 · L_t²), L_t the mean at t's corners."""
    lt = edge_length[reference.triangles].mean(axis=1)
    return float((triangle_areas(reference.points, reference.triangles) / (np.sqrt(3) / 4 * lt**2)).sum())


def _checked_sizing(reference: Surface, edge_length, max_triangles: int) -> np.ndarray:
    """Return the sizing field as floats, or raise BadInputError if it is unusable (before any work)."""
    L = np.asarray(edge_length, dtype=np.float64).reshape(-1)
    if len(L) != reference.n_points:
        raise BadInputError(f"the sizing field has {len(L)} values for {reference.n_points} surface points")
    bad = np.flatnonzero(~np.isfinite(L) | (L <= 0))
    if len(bad):
        i = bad[0]
        raise BadInputError(
            f"the sizing field has {len(bad)} zero, negative or NaN values (first at point {i}, "
            f"{tuple(np.round(reference.points[i], 4))}: {L[i]}); check the centerlines or the --rel/--edge-length option")
    estimate = _triangle_estimate(reference, L)
    if estimate > max_triangles:
        raise BadInputError(
            f"the sizing field asks for about {estimate:.3g} triangles (more than {max_triangles:.3g}); "
            f"the smallest target edge is {L.min():.3g}: use a larger --rel or --edge-length, or check the --scale")
    return L


class _Mesh:
    """The working surface as capacity-sized arrays for the kernels (see `remesh_kernels`)."""

    def __init__(self, P, L, VF, T, TID):
        nv, nt = len(P), len(T)
        self.nv_nt = np.array([nv, nt], dtype=np.int64)
        self.P, self.L, self.VF = P, L, VF.astype(np.int8)
        self.T, self.TID = T, TID.astype(np.int32)
        self.VA = np.ones(nv, dtype=np.bool_)
        self.TA = np.ones(nt, dtype=np.bool_)
        self.VNEW = np.zeros(nv, dtype=np.int8)
        self.RT = np.full(nv, -1, dtype=np.int64)
        """Reference triangle each vertex was last projected onto (a search hint)."""
        self._connect()

    @property
    def nv(self):
        return int(self.nv_nt[0])

    @property
    def nt(self):
        return int(self.nv_nt[1])

    @classmethod
    def from_surface(cls, surface: Surface, edge_length: np.ndarray, corners: np.ndarray | None = None) -> "_Mesh":
        """Return the working mesh of a closed surface, vertex kinds from the number of ids at each vertex;
        the vertex nearest each of the `corners` (points of T0's feature lines, kept by every earlier
        pass, moved by a Loop subdivision) is put back there and FIXED."""
        points, kinds = surface.points.copy(), vertex_kinds(surface)
        if corners is not None and len(corners):
            nearest = cKDTree(points).query(corners)[1]
            points[nearest], kinds[nearest] = corners, K.FIXED
        return cls(points, edge_length.copy(), kinds, surface.triangles.copy(), surface.ids.copy())

    def _connect(self):
        """Compute twins O, valences VAL and outgoing half-edges VH from T (closed manifold required)."""
        T = self.T[: self.nt]
        half = np.stack([T, np.roll(T, -1, axis=1)], axis=2).reshape(-1, 2)
        edges, inverse = unique_edges(T)
        count = np.bincount(inverse, minlength=len(edges))
        if (count != 2).any():
            e = edges[np.flatnonzero(count != 2)[0]]
            raise BadInputError(
                f"the surface to remesh must be closed and manifold; edge {tuple(e)} at "
                f"{tuple(np.round(self.P[e[0]], 4))} has {count[count != 2][0]} triangles (cap the openings first)")
        order = np.argsort(inverse, kind="stable")
        first, second = order[0::2], order[1::2]
        if (half[first, 0] == half[second, 0]).any():
            raise BadInputError("the surface to remesh is not consistently oriented; run the surface check first")
        self.O = np.empty(3 * len(self.T), dtype=np.int64)
        self.O[first], self.O[second] = second, first
        self.VH = np.empty(len(self.P), dtype=np.int64)
        self.VH[half[:, 0]] = np.arange(len(half))
        self.VAL = np.bincount(edges.ravel(), minlength=len(self.P)).astype(np.int64)

    def reserve(self, nv: int, nt: int):
        """Grow the arrays to hold at least nv vertices and nt triangles."""
        def grow(a, n, fill=0):
            if len(a) >= n:
                return a
            out = np.full((n,) + a.shape[1:], fill, dtype=a.dtype)
            out[: len(a)] = a
            return out

        nv, nt = max(nv, len(self.P)), max(nt, len(self.T))
        self.P, self.L, self.VF = grow(self.P, nv), grow(self.L, nv, 1.0), grow(self.VF, nv)
        self.VA, self.VNEW, self.VH, self.VAL = grow(self.VA, nv), grow(self.VNEW, nv), grow(self.VH, nv), grow(self.VAL, nv)
        self.RT = grow(self.RT, nv, -1)
        self.T, self.TID, self.TA, self.O = grow(self.T, nt), grow(self.TID, nt), grow(self.TA, nt), grow(self.O, 3 * nt)

    def split(self, ratio: float, density: np.ndarray | None = None) -> int:
        """Run the split pass at the targets L / density (growing the arrays as needed; no density: L);
        return the number of splits. The new vertices' L is set when they are projected."""
        self.VNEW[:] = 0
        total = 0
        while True:
            self.reserve(2 * self.nv + 16, 2 * self.nt + 32)
            n0 = self.nv
            true_L = self.L[:n0].copy()
            self.L[:n0] /= _padded(density, n0)
            done = K.split_pass(self.P, self.L, self.VF, self.VAL, self.VH, self.VA, self.VNEW, self.RT, self.T,
                                self.TID, self.TA, self.O, self.nv_nt, ratio)
            self.L[:n0] = true_L
            if done >= 0:
                return total + done
            total += -done - 1

    def collapse_args(self, density: np.ndarray | None = None):
        """Return the collapse pass's mesh arguments, at the targets L / density (no density: L)."""
        return (self.P, self.L[: self.nv] / _padded(density, self.nv), self.VF, self.VAL, self.VH, self.VA, self.T, self.TID, self.TA, self.O, self.nv_nt)

    def flip_args(self):
        return (self.P, self.VF, self.VAL, self.VH, self.T, self.TID, self.TA, self.O, self.nv_nt)

    def relax_args(self):
        return (self.P, self.L, self.VF, self.VH, self.VA, self.T, self.TID, self.O, self.nv_nt)

    def compact(self):
        """Drop dead vertices and triangles, renumbering everything (order preserved)."""
        nv, nt = self.nv, self.nt
        vkeep = np.flatnonzero(self.VA[:nv])
        tkeep = np.flatnonzero(self.TA[:nt])
        vmap = np.full(nv, -1, dtype=np.int64)
        vmap[vkeep] = np.arange(len(vkeep))
        tmap = np.full(nt, -1, dtype=np.int64)
        tmap[tkeep] = np.arange(len(tkeep))
        hkeep = (3 * tkeep[:, None] + np.arange(3)).ravel()
        O = self.O[hkeep]
        self.O = 3 * tmap[O // 3] + O % 3
        VH = self.VH[vkeep]
        self.VH = 3 * tmap[VH // 3] + VH % 3
        self.T = vmap[self.T[tkeep]]
        self.TID, self.TA = self.TID[tkeep], self.TA[tkeep]
        self.P, self.L, self.VF = self.P[vkeep], self.L[vkeep], self.VF[vkeep]
        self.VA, self.VNEW, self.VAL, self.RT = self.VA[vkeep], self.VNEW[vkeep], self.VAL[vkeep], self.RT[vkeep]
        self.nv_nt[:] = len(vkeep), len(tkeep)

    def entity_of_vertices(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the smallest and largest entity id of the triangles at each vertex."""
        return K.entity_range(self.T, self.TID, self.TA, self.nv_nt)

    def surface(self) -> Surface:
        """Return the compacted working mesh as a Surface with point data TargetEdgeLength."""
        self.compact()
        return Surface(self.P.copy(), self.T.copy(), self.TID.copy(), {"TargetEdgeLength": self.L.copy()})


def vertex_kinds(surface: Surface) -> np.ndarray:
    """Return FREE / RIM / FIXED per point: how many distinct entity ids its triangles have (1, 2, ≥ 3)."""
    ids = surface.ids.astype(np.int64)
    span = int(ids.max() - ids.min()) + 1 if len(ids) else 1
    pairs = np.unique(surface.triangles.astype(np.int64).ravel() * span + np.repeat(ids - ids.min(), 3))
    count = np.bincount(pairs // span, minlength=surface.n_points)
    return np.select([count <= 1, count == 2], [K.FREE, K.RIM], K.FIXED).astype(np.int8)


class _Projector:
    """Projection of the working mesh onto T0 (`vascfem.geometry.projection.Projector`), carrying the
    target edge length along: free points onto their entity's triangles, rim points onto their rim."""

    def __init__(self, reference: Surface, edge_length: np.ndarray, locator: Locator):
        self.projector = Projector(reference, locator)
        self.edge_length = edge_length

    def project(self, mesh: _Mesh, which: np.ndarray):
        """Move the vertices `which` of the mesh onto T0 and update their target edge length."""
        lo, hi = mesh.entity_of_vertices()
        kinds = mesh.VF[: mesh.nv]
        free = np.flatnonzero(which & (kinds == K.FREE))
        if len(free):
            c = self.projector.onto_entities(mesh.P[free], lo[free], hint=mesh.RT[free])
            mesh.P[free], mesh.RT[free] = c.points, c.triangle
            mesh.L[free] = self.projector.locator.interpolate(self.edge_length, c)
        rim = np.flatnonzero(which & (kinds == K.RIM))
        if len(rim):
            try:
                c = self.projector.onto_rims(mesh.P[rim], lo[rim], hi[rim])
            except BadInputError:
                raise MeshingError("a rim vertex lost its rim (internal error of the remesher)") from None
            mesh.P[rim] = c.points
            mesh.L[rim] = c.interpolate(self.edge_length)


def _local_density(mesh: _Mesh) -> np.ndarray:
    """Return ρ̄ per vertex of the compact mesh, clipped to [0.7, 1.4]: the mean
    edge / target r_e = |e| / ((L_a + L_b)/2) of its edges, then `DENSITY_STEPS` times
    ρ̄_v ← (ρ̄_v + Σ_neighbours ρ̄_w) / (1 + valence_v)."""
    edges, _ = unique_edges(mesh.T[: mesh.nt])
    P, L, nv = mesh.P, mesh.L, mesh.nv
    r = np.linalg.norm(P[edges[:, 0]] - P[edges[:, 1]], axis=1) / L[edges].mean(axis=1)
    valence = np.bincount(edges.ravel(), minlength=nv).astype(np.float64)
    rho = np.bincount(edges.ravel(), weights=np.repeat(r, 2), minlength=nv) / np.maximum(valence, 1)
    ends = np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]]
    neighbours = sp.csr_matrix((np.ones(2 * len(edges)), ends), shape=(nv, nv))
    for _ in range(DENSITY_STEPS):
        rho = (rho + neighbours @ rho) / (1 + valence)
    return np.clip(rho, 0.7, 1.4)


def _padded(density: np.ndarray | None, n: int) -> np.ndarray:
    """Return the density for n vertices, 1 for the vertices added since it was computed (all if None)."""
    density = np.zeros(0) if density is None else density
    return np.r_[density, np.ones(n - len(density))]


def _flip_until_settled(mesh: _Mesh, cos_turn: float, max_dihedral_change: float, sweeps: int) -> int:
    """Run valence flip passes until one flips nothing (at most `sweeps`); return the number of flips."""
    total = 0
    for _ in range(sweeps):
        flips = K.flip_pass(*mesh.flip_args(), cos_turn, max_dihedral_change, False, 0)
        total += flips
        if flips == 0:
            break
    return total


def _relax(mesh: _Mesh, projector: _Projector, step: float, cos_turn: float) -> None:
    """Relax all vertices tangentially, project them, and undo moves that turn a triangle too far."""
    old = mesh.P[: mesh.nv].copy()
    old_L = mesh.L[: mesh.nv].copy()
    mesh.P[: mesh.nv] = K.relaxed_positions(*mesh.relax_args(), step)
    projector.project(mesh, mesh.VF[: mesh.nv] != K.FIXED)
    while True:  # each round restores at least one more vertex, so this ends
        bad = K.turned_triangles(old, mesh.P, mesh.T, mesh.TA, mesh.nv_nt, cos_turn)
        back = np.unique(mesh.T[: mesh.nt][bad])
        back = back[(mesh.P[back] != old[back]).any(axis=1)]
        if len(back) == 0:
            if bad.any():
                raise MeshingError("relaxation turned a triangle that no undo restores (internal error of the remesher)")
            return
        mesh.P[back], mesh.L[back] = old[back], old_L[back]


def quality(surface: Surface, target: np.ndarray, kinds: np.ndarray | None = None) -> SurfaceQuality:
    """Return the remesh quality figures: aspect ratio f, valence of interior vertices, edge / target.

    edge / target per triangle: mean edge length over the mean target of its vertices.
    """
    f = frobenius_aspect_ratio(surface.points, surface.triangles)
    edges, _ = unique_edges(surface.triangles)
    valence = np.bincount(edges.ravel(), minlength=surface.n_points)
    if kinds is None:
        kinds = vertex_kinds(surface)
    interior = valence[kinds == K.FREE]
    p = surface.points[surface.triangles]
    mean_edge = np.linalg.norm(p - np.roll(p, -1, axis=1), axis=2).mean(axis=1)
    ratio = mean_edge / target[surface.triangles].mean(axis=1)
    hist = np.bincount(interior, minlength=10)
    return SurfaceQuality(
        triangles=int(surface.n_triangles),
        points=int(surface.n_points),
        share_f_le_1_2=float((f <= 1.2).mean()),
        max_f=float(f.max()),
        valence_histogram={int(k): int(v) for k, v in enumerate(hist) if v},
        share_valence_6=float((interior == 6).mean()) if len(interior) else 1.0,
        min_valence=int(interior.min()) if len(interior) else 0,
        max_valence=int(interior.max()) if len(interior) else 0,
        edge_ratio_median=float(np.median(ratio)),
        edge_ratio_p5_p95=[float(np.percentile(ratio, 5)), float(np.percentile(ratio, 95))],
        share_edge_ratio_0_7_1_3=float(((ratio >= 0.7) & (ratio <= 1.3)).mean()),
    )
