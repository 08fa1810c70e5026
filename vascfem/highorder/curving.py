"""Wall curving of the quadratic upgrade, computed from the layer alone while the core is meshed.

Steps 2 and 3 of `vascfem.highorder.quadratic` (the wall and rim edges' nodes projected onto T0,
onto the feature lines, their displacement carried up the prism columns with the chord ratios)
and step 4's first certification of the wedge18 cells read nothing of the core: every curved edge
is an edge of the layer mesh (the wedges and the facets, on the layer's points; without a layer,
the facets on the surface's), and a wedge18's nodes are its corners, its edges' nodes and its quad
faces' Coons centres. `prepare_wall_curving` does that work on the layer mesh, in the volume
stage's window beside the core mesher (`vascfem.volume.build.build_volume`'s `layer_work`), and
`WallCurving.place` puts its values onto the whole mesh's numbering in the quadratic stage.

Why the bits are those of the whole mesh's computation: edge ids are the lexicographic order of
their (low, high) corner ids in both numberings and the layer's point ids are the whole mesh's
first ones, so the wall and rim edges (and so the wall sources) come in the same order, the
projections get the same queries, the midpoints (x_low + x_high) / 2 and chord ratios are the same
operations on the same numbers, and the quad faces' first instances (wedges, then quad facets;
tets have none) give the Coons centres the same sums in the same order. The quadratic stage's
seconds shrink by this work; the volume stage's hold it (its `wall_curving_seconds`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from vascfem.elements import EDGES, LINEAR, N_CORNERS
from vascfem.geometry.features import Patches
from vascfem.geometry.topology import index_dtype
from vascfem.highorder import jacobian
from vascfem.highorder.quadratic import CellSources, cell_sources, curved_points, quadratic_topology
from vascfem.highorder.wall_nodes import finish, wall_curving
from vascfem.model import Surface, VolumeMesh

BOUNDS_STEP = 16 * jacobian.CHUNK
"""Wedges certified per step of `wall_curving_steps` (a multiple of jacobian.CHUNK; ~0.3 CPU s): a step
is what the volume stage's thread waits for when it takes over the steps left after the core."""


@dataclass
class WallCurving:
    """The wall curving of a layer mesh (`prepare_wall_curving`), for the quadratic upgrade of the
    whole linear mesh that holds that layer (`place`)."""

    n_points: int
    """Points of the layer mesh: the whole mesh's first ones."""
    checksums: tuple
    """(points' sum, (block type, rows, ids' sum) per block) of the layer mesh: `place` refuses a mesh
    whose first points or layer blocks differ (a guard against handing over the wrong object; the
    pipeline builds both meshes from the same arrays)."""
    curve_layer: bool
    max_depth: int
    n_wall: int
    """Wall sources off the rims: the wall edges (in edge id order), then the `n_rim` rim edges."""
    n_rim: int
    edge_block: np.ndarray
    """Per curved edge (an edge with a source, in edge id order): the layer mesh's block (wedges,
    then facets) where `edge_at` finds it."""
    edge_at: np.ndarray
    """Per curved edge: row × edges per cell + local edge of one cell of that block holding it."""
    source: np.ndarray
    """Per curved edge: its wall source."""
    weight: np.ndarray
    """Per curved edge: its chord ratio |edge| / |wall edge|."""
    displacement: np.ndarray
    """(sources, 3): each wall source's node on T0 (its wall, rim or feature line) minus its midpoint."""
    feature_line_edges: int | None
    """Wall edges put onto a feature line (None: no feature lines)."""
    wedge_bounds: tuple[np.ndarray, np.ndarray] | None
    """Certified (lower, upper) det J bounds of the wedge18 cells with every node curved (α = 1)."""
    wedge_sources: CellSources | None
    """The wedge18 block's `cell_sources`."""
    projection_seconds: float
    seconds: float

    def unfit(self, mesh: VolumeMesh, curve_layer: bool, max_depth: int) -> str | None:
        """Return why this curving does not serve the upgrade of the linear `mesh` with these options, or
        None. The checksums stand for the test that the mesh's wall and rim edges are the curving's
        sources (its facets are the layer mesh's, and the wall edges are their edges)."""
        if _checksums(mesh, self.n_points) != self.checksums:
            return "was prepared for another mesh (its layer's points or cells differ)"
        if (self.curve_layer, self.max_depth) != (curve_layer, max_depth):
            return f"was prepared with curve_layer={self.curve_layer}, max_depth={self.max_depth}"
        return None

    def place(self, topo, nv: int, mesh: VolumeMesh) -> tuple:
        """Return (wall source per edge, chord ratio per edge, `cell_sources` per cell block, {cell block
        index: (lower, upper) det J bounds at α = 1}) of `topo`, the QuadraticTopology of the linear
        `mesh` (nv vertices): what `upgrade_to_quadratic` computes, with the same bits.

        The mesh must be one the curving fits (`unfit` None)."""
        blocks = [b for b in topo.cells if b.type == "wedge18"] + list(topo.facets)
        edge = np.empty(len(self.edge_at), dtype=np.int64)
        for i, b in enumerate(blocks):
            on = np.flatnonzero(self.edge_block == i)
            n, k = N_CORNERS[LINEAR[b.type]], len(EDGES[LINEAR[b.type]])
            edge[on] = b.data[self.edge_at[on] // k, n + self.edge_at[on] % k] - nv
        source = np.full(len(topo.edges), -1, dtype=index_dtype(self.n_wall + self.n_rim))
        source[edge] = self.source
        weight = np.zeros(len(topo.edges))
        weight[edge] = self.weight
        known = {}
        if self.wedge_bounds is not None:
            known[next(i for i, b in enumerate(topo.cells) if b.type == "wedge18")] = self.wedge_bounds
        sources = [self.wedge_sources if b.type == "wedge18" else cell_sources(b, source, nv) for b in topo.cells]
        return source, weight, sources, known


def prepare_wall_curving(layer: VolumeMesh, reference: Surface, features: Patches | None = None,
                         curve_layer: bool = True, max_depth: int = 8) -> WallCurving:
    """Return the WallCurving of `layer` (`wall_curving_steps` run through)."""
    return finish(wall_curving_steps(layer, reference, features, curve_layer, max_depth))


def wall_curving_steps(layer: VolumeMesh, reference: Surface, features: Patches | None = None,
                       curve_layer: bool = True, max_depth: int = 8):
    """Generate the steps (topology, projections, columns, blocks of wedge bounds) of the WallCurving of
    `layer`: the linear layer mesh (a wedge block or none, and the whole mesh's facets, on the layer's
    points), T0 `reference` and its feature `features`, as `upgrade_to_quadratic(..., curve_layer,
    max_depth)` would curve it; return it (StopIteration's value).

    Each step's result is the same on any thread with any numba thread count (the volume stage runs
    the first ones on a thread of its own, with one numba thread, and the rest on its own thread)."""
    t0 = time.perf_counter()
    topo = quadratic_topology(layer)
    nv = len(layer.points)
    c = yield from wall_curving(topo, nv, layer.points, reference, features, curve_layer)
    source, weight, n_sources = c.source, c.weight, c.n_wall + c.n_rim
    bounds = wedge_sources = None
    wedges = [b for b in topo.cells if b.type == "wedge18"]
    if wedges:
        wedge_sources = cell_sources(wedges[0], source, nv)
        points = curved_points(topo, source, weight, c.displacement, np.ones(n_sources))
        cells = wedges[0].data
        bounds = np.empty(len(cells)), np.empty(len(cells))
        for rows in bound_steps(len(cells)):
            yield
            bounds[0][rows], bounds[1][rows] = jacobian.jacobian_bounds(points, cells, "wedge18", rows,
                                                                        max_depth=max_depth)
    curved = np.flatnonzero(source >= 0)
    block, at = _occurrences(wedges + list(topo.facets), nv, len(topo.edges), curved)
    return WallCurving(nv, _checksums(layer, nv), curve_layer, max_depth, c.n_wall, c.n_rim, block, at,
                       source[curved], weight[curved], c.displacement, c.feature_line_edges, bounds, wedge_sources,
                       c.projection_seconds, time.perf_counter() - t0)


def bound_steps(n: int) -> list[np.ndarray]:
    """Return the rows of the steps that certify n cells: runs of BOUNDS_STEP, the last one longer
    than jacobian.CHUNK (or all n when n ≤ CHUNK). `jacobian_bounds` of such rows has the bits of
    `jacobian_bounds` of all n cells: it works block by block (CHUNK cells, here aligned with its
    blocks of all n), and takes its single-block path (OpenBLAS's threads) only for n ≤ CHUNK."""
    starts = list(range(0, n, BOUNDS_STEP))
    if len(starts) > 1 and n - starts[-1] <= jacobian.CHUNK:
        starts.pop()
    return [np.arange(a, b) for a, b in zip(starts, starts[1:] + [n])]


def _occurrences(blocks, nv: int, n_edges: int, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (block, row × edges per cell + local edge) of one cell holding each of `edges`, the
    first block that holds it."""
    block = np.full(n_edges, -1, dtype=np.int8)
    at = np.zeros(n_edges, dtype=np.int64)
    for i, b in enumerate(blocks):
        n, k = N_CORNERS[LINEAR[b.type]], len(EDGES[LINEAR[b.type]])
        ids = (b.data[:, n:n + k] - nv).ravel()
        new = block[ids] < 0
        block[ids[new]] = i
        at[ids[new]] = np.flatnonzero(new)  # of repeated ids, one write stays: any occurrence serves
    if (block[edges] < 0).any():
        raise AssertionError("a curved edge is in no block of the layer mesh")
    return block[edges], at[edges]


def _checksums(mesh: VolumeMesh, n_points: int) -> tuple:
    """Return the `WallCurving.checksums` of the first n_points points and the wedge and facet blocks of
    the linear `mesh`."""
    blocks = [b for b in mesh.cells if b.type == "wedge"] + list(mesh.facets)
    return (float(mesh.points[:n_points].sum()),
            tuple((b.type, len(b.data), int(b.data.sum(dtype=np.int64))) for b in blocks))
