"""Explicit surface remeshing T0 -> T: edge split, collapse, flip and tangential relaxation, every point
projected back onto T0 — the stage `remesh`, its parameters and the sizing field's checks.

L is the target edge length, read from the sizing field on T0 through the locator. Points move
only on the reference triangles of their own entity (wall on the wall, a cap in its plane); rim
vertices (where two entities meet) move only along the original rim polyline; edges between
entities are never flipped. Feature lines (creases of T0 sharper than `feature_angle` that cut
the wall into patches, `vascfem.geometry.features`) are kept by the same rules: each patch is an
entity of its own while remeshing, and the patch ids are mapped back to the entity ids at the end;
a line's corners (where it turns by more than the feature angle) are FIXED like the points where
three patches meet.

The rooms of the remesher, in the order a remesh walks them:
- `vascfem.remesh.levels`: the two levels and the split / collapse / flip / relax iterations;
- `vascfem.remesh.mesh`: the working mesh (capacity-sized arrays) and its projection onto T0;
- the numba kernels over its array half-edge mesh, one module per operation: `halfedge` (the
  layout and the walks every pass shares), `split`, `collapse`, `flip`, `relax`; projection is one
  batched locator query per pass;
- `vascfem.remesh.repair`: the check of the result and its local repair;
- `vascfem.remesh.stats`: the statistics record and the quality figures.

Where the target is too long for the geometry, it is shrunk, locally, and the remesh goes on:
- before: to the local feature size λ of T0 (`feature_size` auto: the distance across the lumen and
  the gap to an opposite wall along each wall point's normal, `vascfem.sizing.feature_size`),
  L' = min(L, λ) blended back into L at gradation 0.3;
- after: the result is checked for slivers and crossing triangle pairs and repaired locally
  (`vascfem.remesh.repair`); only what is left then is refused.
The statistics give the area share where the target was shrunk, the smallest factor, the places
(`shrunk_places`) and what the repair removed; `describe_shrink` words them as a warning.
"""

from __future__ import annotations

import time

import numpy as np

from vascfem.errors import BadInputError, MeshingError
from vascfem.geometry.features import Patches, feature_patches
from vascfem.geometry.locator import Locator
from vascfem.geometry.topology import triangle_areas
from vascfem.model import Surface
from vascfem.options import Param, ParamGroup
from vascfem.remesh.repair import remesh_and_repair, unrepaired
from vascfem.remesh.stats import RemeshStats, point_areas, quality, shrunk_places, triangle_estimate
from vascfem.sizing.feature_size import graded_minimum, local_feature_size

MAX_TRIANGLES = 20_000_000
"""A sizing field asking for more triangles than this is refused."""

MIN_FEATURE_PATCH = 10.0
"""A patch cut off by creases that holds fewer target triangles (or fewer triangles of T0) than
this is no patch (its creases are noise or too small to mesh along): on the shared models, clean
or with 10% vertex noise, every such patch is under 10; the example vessel's are 57 and more."""

CREASE_SCALE = 0.5
"""A crease must be sharp over this many target edges around it: the crotch of a bifurcation is
(36–45° over one target edge, 40–133° over half), the voxel steps of a marching-cubes surface are not."""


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
    locator.prepare()  # its grids build beside the first passes, which need no projection
    cos_turn = float(np.cos(p["max_normal_turn"]))
    corners = reference.points[patches.corners]
    run, repair = remesh_and_repair(reference, edge_length, corners, locator, p, cos_turn)
    mesh, history, coarse_history, coarse_used, projector = run
    surface = mesh.surface()
    surface.ids = patches.entity[surface.ids].astype(np.int32)
    seconds = time.perf_counter() - t_start
    point_area = point_areas(reference)
    factor = projector.edge_length / requested
    stats = RemeshStats(
        **quality(surface, surface.point_data["TargetEdgeLength"], aspect_ratio=repair.aspect_ratio).as_dict(),
        seconds=seconds, iterations=len(history), operations=history,
        coarse_iterations=len(coarse_history), coarse_start=coarse_used,
        max_distance_to_reference=float(
            locator.closest(surface.points, hint=mesh.RT[: mesh.nv], by_entity=True).distance.max()),
        feature_edges=patches.crease_edges, feature_patches=patches.extra,
        target_shrunk_area_share=float(point_area[factor < 1].sum() / point_area.sum()),
        target_shrunk_min_factor=float(factor.min()),
        feature_size_area_share=float(point_area[feature_shrunk].sum() / point_area.sum()),
        degenerate_repaired=repair.degenerate_repaired, crossings_repaired=repair.crossings_repaired,
        repair_rounds=repair.rounds, delaunay_flips=history[-1].get("delaunay_flip", 0),
        shrunk_places=shrunk_places(reference, factor, point_area))
    if repair.degenerate.size or repair.crossing.size:
        raise MeshingError(unrepaired(surface, repair, repair.rounds < p["repair_rounds"], factor))
    return surface, stats


def reference_patches(reference: Surface, edge_length: np.ndarray, angle: float) -> Patches:
    """Return T0's patches along its feature lines, each of weight at least `MIN_FEATURE_PATCH`: a
    triangle weighs min(A / (√3/4·L²), 1), L the mean target at its corners (so a patch holds that
    many target triangles and that many triangles of T0: two large noisy triangles are no patch), and
    each crease sharp over half a target edge (voxel steps are not)."""
    target = np.sqrt(3) / 4 * edge_length[reference.triangles].mean(axis=1) ** 2
    weight = np.minimum(triangle_areas(reference.points, reference.triangles) / target, 1.0)
    return feature_patches(reference, angle, weight, MIN_FEATURE_PATCH, scale=CREASE_SCALE * edge_length)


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
    estimate = triangle_estimate(reference, L)
    if estimate > max_triangles:
        raise BadInputError(
            f"the sizing field asks for about {estimate:.3g} triangles (more than {max_triangles:.3g}); "
            f"the smallest target edge is {L.min():.3g}: use a larger --rel or --edge-length, or check the --scale")
    return L
