"""Where the wall edges' nodes go (steps 2 and 3 of `vascfem.highorder.quadratic`): the wall and rim
edges of a linear mesh's quadratic topology, their nodes projected onto T0 (its wall, its rims, its
feature lines), and the displacements carried up the layer's prism columns with their chord ratios.

`topo` is a `vascfem.highorder.quadratic.QuadraticTopology` throughout. `wall_curving` is one sequence of these operations, run by the quadratic stage on the whole mesh and
by the volume stage's window on the layer alone (`vascfem.highorder.curving`): the same bits either
way.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from vascfem.elements import EDGES, LINEAR, N_CORNERS
from vascfem.geometry.features import Patches
from vascfem.geometry.locator import Locator
from vascfem.geometry.projection import Projector
from vascfem.geometry.topology import index_dtype
from vascfem.highorder.columns import chord_ratio, propagate_columns
from vascfem.highorder.numbering import corner_mean
from vascfem.model import WALL_ID, Surface


def wall_edges(topo, nv: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (wall edges not on a rim, rim edges, cap id of each rim edge) as edge indices.

    A rim edge is an edge of a wall facet that also belongs to a cap facet (id != wall)."""
    on_wall, cap_of = [], []
    for b in topo.facets:
        n, ne = N_CORNERS[LINEAR[b.type]], len(EDGES[LINEAR[b.type]])
        e = b.data[:, n:n + ne] - nv
        is_wall = b.tags == WALL_ID
        on_wall.append(e[is_wall].ravel())
        cap_of.append(np.stack([e[~is_wall].ravel(), np.repeat(b.tags[~is_wall], e.shape[1])], axis=1))
    on_wall = np.unique(np.concatenate(on_wall)) if on_wall else np.zeros(0, dtype=np.int64)
    cap_of = np.concatenate(cap_of) if cap_of else np.zeros((0, 2), dtype=np.int64)
    is_rim = np.isin(on_wall, cap_of[:, 0])
    rim = on_wall[is_rim]
    cap_id = np.zeros(len(topo.edges), dtype=np.int64)
    cap_id[cap_of[:, 0]] = cap_of[:, 1]
    return on_wall[~is_rim], rim, cap_id[rim]


def project_to_reference(x: np.ndarray, reference: Surface, n_wall: int, rim_cap: np.ndarray) -> np.ndarray:
    """Return the targets of the edge nodes x: the first n_wall onto the wall of T0 (id 1), the
    rest onto the rim polyline of T0 between the wall and their cap."""
    out = x.copy()
    projector = Projector(reference)
    if n_wall:
        out[:n_wall] = projector.onto_entities(x[:n_wall], WALL_ID).points
    if len(rim_cap):
        out[n_wall:] = projector.onto_rims(x[n_wall:], WALL_ID, rim_cap).points
    return out


def onto_feature_lines(topo, nv: int, wall: np.ndarray, x: np.ndarray, reference: Surface,
                       features: Patches) -> tuple[np.ndarray, np.ndarray]:
    """Return (positions in `wall`, targets) of the wall edges along a feature line: their nodes x go to
    the closest point of T0's polyline between their two patches.

    A wall facet's patch is that of the T0 wall triangle closest to its centroid; a wall edge is on a
    feature line when its two facets are in two patches that T0's feature lines separate.
    """
    locator = Locator(reference)
    facet_edges, facet_patch = [], []
    for b in topo.facets:
        is_wall = b.tags == WALL_ID
        n, ne = N_CORNERS[LINEAR[b.type]], len(EDGES[LINEAR[b.type]])
        corners = b.data[is_wall, :n]
        closest = locator.closest(corner_mean(topo.points, corners), ids=np.full(len(corners), WALL_ID))
        facet_edges.append((b.data[is_wall, n:n + ne] - nv).ravel())
        facet_patch.append(np.repeat(features.ids[closest.triangle], ne))
    edge, patch = np.concatenate(facet_edges), np.concatenate(facet_patch)
    lo = np.full(len(topo.edges), np.iinfo(np.int32).max, dtype=np.int32)
    hi = np.full(len(topo.edges), np.iinfo(np.int32).min, dtype=np.int32)
    np.minimum.at(lo, edge, patch)
    np.maximum.at(hi, edge, patch)
    lo, hi = lo[wall], hi[wall]
    patched = Projector(Surface(reference.points, reference.triangles, features.ids), locator)
    on = np.flatnonzero((lo != hi) & patched.has_rims(lo, hi))
    return on, patched.onto_rims(x[on], lo[on], hi[on]).points


@dataclass
class Curving:
    """Steps 2 and 3 of the module doc on one linear mesh's topology (`wall_curving`)."""

    n_wall: int
    n_rim: int
    source: np.ndarray
    """Per edge: its wall source (the wall edges, then the rim edges, in edge id order), or -1."""
    weight: np.ndarray
    """Per edge: its chord ratio |edge| / |wall edge|."""
    displacement: np.ndarray
    """(sources, 3): each wall source's node on T0 (its wall, rim or feature line) minus its midpoint."""
    feature_line_edges: int | None
    """Wall edges put onto a feature line (None: no feature lines)."""
    projection_seconds: float


def wall_curving(topo, nv: int, points: np.ndarray, reference: Surface,
                 features: Patches | None, curve_layer: bool):
    """Generate the steps (topology's wall edges, projection onto T0, onto the feature lines, columns and
    chord ratios) of steps 2 and 3 on `topo` (nv linear `points`); return their Curving (StopIteration's
    value). One sequence of operations for the quadratic stage and for the volume stage's window
    (`vascfem.highorder.curving`), so both give the same bits."""
    wall, rim, rim_cap = wall_edges(topo, nv)
    targets = np.concatenate([wall, rim])
    source = np.full(len(topo.edges), -1, dtype=index_dtype(len(targets)))
    source[targets] = np.arange(len(targets))
    start = topo.points[nv + targets]
    yield
    t_project = time.perf_counter()
    displacement = project_to_reference(start, reference, len(wall), rim_cap) - start
    projection_seconds = time.perf_counter() - t_project
    on_lines = None
    if features is not None and features.extra:
        yield
        t_project = time.perf_counter()
        on_line, line_targets = onto_feature_lines(topo, nv, wall, start[: len(wall)], reference, features)
        displacement[on_line] = line_targets - start[on_line]
        on_lines = len(on_line)
        projection_seconds += time.perf_counter() - t_project
    yield
    if curve_layer:
        source = propagate_columns(topo, source)
    weight = chord_ratio(points, topo.edges, source, targets)
    return Curving(len(wall), len(rim), source, weight, displacement, on_lines, projection_seconds)


def finish(steps):
    """Run a generator of steps through; return its value."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value
