"""Quadratic upgrade of the linear mixed mesh: tetra10 + wedge18 cells, triangle6 + quad9 facets,
wall nodes on T0, every element certified valid.

1. Topology: one node per unique edge, one per quad face (wedge sides, layer sidewalls in the
   caps); numbering corners first (the linear points), then edge nodes, then face nodes.
2. Projection: the node of each wall edge goes to its closest point on the wall of T0 (the
   locator, restricted to id 1). A rim edge (shared by a wall facet and a cap facet) goes to its
   closest point on the rim polyline of T0 (the edges between wall triangles and that cap's
   triangles, or T0's open boundary when T0 carries no such cap). A wall edge along a feature
   line (between two of the remesher's patches) goes to its closest point on T0's polyline of that
   line, so the P2 edge follows the crease. Cap edges stay straight, in their plane.
3. Layer curving (isoparametric, Moxey et al. 2015): the displacement d of each wall edge is
   carried up its prism column (edge (a, b) of a wedge's bottom triangle -> edge (a+3, b+3) of its
   top one) into every sublayer and onto the layer's inner surface, scaled by the chord ratio
   |edge| / |wall edge|, which reproduces the offsets of a circular arc exactly (convex or
   concave: sagitta ∝ c² / ρ with c and ρ shrinking or growing together). The core tetrahedra on
   the inner surface take those curved faces; their other edges stay straight. Quad face nodes
   are the Coons centre of their four edges: x_f = Σ x_edge / 2 - Σ x_corner / 4.
4. Certification and repair: det J of every cell is bounded by its Bézier coefficients
   (`vascfem.highorder.jacobian`). A cell is repaired when its lower bound is not positive or
   its certified scaled Jacobian lower / upper (≤ min det J / max det J) is under
   SCALED_JACOBIAN_FLOOR while it has curved nodes: its wall sources (the wall edges its curved
   nodes come from) are scaled by the largest fraction t ∈ [0, 1] that bisection certifies valid
   and above the floor; shared sources take the smallest fraction, the cells around every
   changed source are certified again, and this repeats. After `repair_rounds` rounds the
   sources of cells still to repair are made straight. A straight cell under the floor is kept
   (the linear mesh's shape); a cell invalid with all its sources straight is invalid in the
   linear mesh: VerificationError (exit 4).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numba
import numpy as np

from vascfem.base.jit import kernel
from vascfem.highorder.columns import chord_ratio
from vascfem.highorder.jacobian import jacobian_bounds, local_bounds, straight_tet_det
from vascfem.highorder.numbering import corner_mean, corner_sum, edge_table, number_edges
from vascfem.highorder.wall_nodes import finish, wall_curving, wall_edges

from vascfem.elements import EDGES, FACES, LINEAR, N_CORNERS, QUADRATIC
from vascfem.errors import BadInputError, VerificationError
from vascfem.geometry.features import Patches
from vascfem.geometry.topology import index_dtype, row_ids
from vascfem.model import CellBlock, Surface, VolumeMesh
from vascfem.options import Param, ParamGroup

PARAMS = ParamGroup("quadratic", "Element order", (
    Param("order", int, 2, "1: tet4 + wedge6; 2: tet10 + wedge18, wall nodes on T0, every element certified",
          choices=(1, 2)),
))

BISECTION_STEPS = 10
"""Bisection steps on the relaxation fraction of an invalid cell (resolution 2^-10)."""

SCALED_JACOBIAN_FLOOR = 0.1
"""Least certified min det J / max det J of a curved cell (Gmsh's HighOrderThresholdMin default).
Without it the curving left cells down to 0.038 on cerebral_arteries (issue 17)."""

REPAIR_MARGIN = 0.1
"""A relaxed cell is accepted when its det J lower bound is at least this fraction of its straight
(linear) cell's, so that repair never leaves a barely valid cell."""

def upgrade_to_quadratic(volume: VolumeMesh, reference: Surface, project: bool = True, curve_layer: bool = True,
                         repair_rounds: int = 6, max_depth: int = 8,
                         features: Patches | None = None, curving=None) -> tuple[VolumeMesh, dict]:
    """Return (quadratic VolumeMesh, report) of the linear `volume`, wall nodes on `reference`.

    `reference` is the capped T0 with ids (wall 1, caps 2, ...); `features`, its feature-line patches
    (the remesher's), puts the nodes of wall edges along a feature line onto its polyline
    (`onto_feature_lines`). `project=False` keeps every edge
    straight (an isoparametric copy of the linear mesh); `curve_layer=False` curves only the wall
    edges. `max_depth` bounds the subdivision levels of the certification. The report counts the
    new nodes, the projected and relaxed wall edges, the certified det J bounds and the timings
    (`certification_seconds` includes the repair rounds).

    `curving`: the `vascfem.highorder.curving.WallCurving` of this mesh's layer (`prepare_wall_curving`
    with the same `features`, `curve_layer` and `max_depth`), computed while the core was meshed: its
    projections, sources, chord ratios and wedge bounds are used, not computed again (the same bits;
    one prepared for another mesh or other options is not used: a warning says so and the curving is
    computed here);
    `projection_seconds` is then the time the volume stage spent projecting, `curving_placed_seconds`
    the time spent here putting its values onto this mesh's numbering.
    """
    t_start = time.perf_counter()
    if volume.order != 1:
        raise BadInputError("upgrade_to_quadratic needs a linear mesh (order 1); this one has order "
                            f"{volume.order}")
    topo = quadratic_topology(volume)
    nv = len(volume.points)
    report = {"vertices": nv, "edge_nodes": len(topo.edges), "face_nodes": len(topo.faces), "points": len(topo.points)}
    t_project = time.perf_counter()
    known = {}
    unfit = curving.unfit(volume, curve_layer, max_depth) if project and curving is not None else None
    if unfit:  # a cache of this stage's own work: computed here instead, and said
        warnings.warn(f"upgrade_to_quadratic: the wall curving handed over {unfit}; computed here instead",
                      stacklevel=2)
    if project and curving is not None and not unfit:
        report.update(wall_edges=curving.n_wall + curving.n_rim, rim_edges=curving.n_rim)
        source, weight, sources, known = curving.place(topo, nv, volume)
        displacement = curving.displacement
        if curving.feature_line_edges is not None:
            report["feature_line_edges"] = curving.feature_line_edges
        report["curving_placed_seconds"] = time.perf_counter() - t_project
        t_project -= curving.projection_seconds
    else:
        source, weight, displacement, sources = _curve_here(topo, nv, volume, reference, project, curve_layer,
                                                            features, report)
    report["projection_seconds"] = time.perf_counter() - t_project
    report["curved_edges"] = int((source >= 0).sum())
    report["max_wall_displacement"] = float(np.linalg.norm(displacement, axis=1).max(initial=0.0))

    t_cert = time.perf_counter()
    points, alpha, bounds, rounds = certify_and_repair(topo, source, sources, weight, displacement, repair_rounds,
                                                       max_depth, known)
    del weight, source
    report["certification_seconds"] = time.perf_counter() - t_cert

    moved = np.linalg.norm(displacement, axis=1) > 1e-12 * np.linalg.norm(np.ptp(volume.points, axis=0))
    relaxed = (alpha < 1) & moved
    report.update({
        "repair_rounds": rounds,
        "relaxed_wall_edges": int(relaxed.sum()),
        "straightened_wall_edges": int(((alpha == 0) & moved).sum()),
        "relaxed_fraction": float(relaxed.mean()) if len(alpha) else 0.0,
        "max_relaxation_distance": float(((1 - alpha) * np.linalg.norm(displacement, axis=1)).max(initial=0.0)),
    })
    for b, (lower, upper) in zip(topo.cells, bounds):
        report[f"min_det_jacobian_{b.type}"] = float(lower.min(initial=np.inf))
        scaled = lower / upper
        report[f"min_scaled_jacobian_{b.type}"] = float(scaled.min(initial=np.inf))
        report[f"scaled_jacobian_p1_{b.type}"] = float(np.percentile(scaled, 1)) if len(scaled) else np.inf
        report[f"below_scaled_jacobian_floor_{b.type}"] = int((scaled < SCALED_JACOBIAN_FLOOR).sum())
    report["seconds"] = time.perf_counter() - t_start
    mesh = VolumeMesh(points, topo.cells, topo.facets, order=2, n_vertices=nv,
                      facet_names=dict(volume.facet_names), cell_names=dict(volume.cell_names))
    return mesh, report


def _curve_here(topo: QuadraticTopology, nv: int, volume: VolumeMesh, reference: Surface, project: bool,
                curve_layer: bool, features: Patches | None, report: dict) -> tuple:
    """Return (wall source per edge, chord ratio per edge, displacement per source, `cell_sources` per
    cell block) of steps 2 and 3 (`wall_curving`; straight with `project` False), counting the wall and
    rim edges in `report`."""
    if project:
        c = finish(wall_curving(topo, nv, volume.points, reference, features, curve_layer))
        source, weight, displacement = c.source, c.weight, c.displacement
        if c.feature_line_edges is not None:
            report["feature_line_edges"] = c.feature_line_edges
        n_wall, n_rim = c.n_wall, c.n_rim
    else:
        wall, rim, _ = wall_edges(topo, nv)
        n_wall, n_rim = len(wall), len(rim)
        source = np.full(len(topo.edges), -1, dtype=index_dtype(n_wall + n_rim))
        weight = chord_ratio(volume.points, topo.edges, source, np.concatenate([wall, rim]))
        displacement = np.zeros((n_wall + n_rim, 3))
    report.update(wall_edges=n_wall + n_rim, rim_edges=n_rim)
    return source, weight, displacement, [cell_sources(b, source, nv) for b in topo.cells]


def certify_and_repair(topo: QuadraticTopology, source: np.ndarray, sources: list[CellSources], weight: np.ndarray,
                       displacement: np.ndarray, repair_rounds: int, max_depth: int, known: dict | None = None):
    """Return (points, α per wall source, (lower, upper) det J bounds per cell block, repair rounds);
    points is topo.points, curved in place; `sources` are the blocks' `cell_sources`; `known`: cell
    block index -> its `cell_bounds` at α = 1, certified already (`WallCurving.wedge_bounds`).

    Starts from α = 1 (every wall node on T0) and lowers α for the sources of cells whose
    certified lower bound is not positive, until every cell is certified valid (see the module
    docstring); raises VerificationError for a cell invalid with all its nodes straight.
    """
    alpha = np.ones(len(displacement))
    points = curved_points(topo, source, weight, displacement, alpha)
    known = known or {}
    bounds = [tuple(a.copy() for a in known[i]) if i in known else cell_bounds(b, points, src, max_depth)
              for i, (b, src) in enumerate(zip(topo.cells, sources))]
    rounds = 0
    repair = [to_repair(lower, upper, alpha, src) for (lower, upper), src in zip(bounds, sources)]
    while any(r.any() for r in repair):
        rounds += 1
        new_alpha = alpha.copy()
        for b, src, flagged in zip(topo.cells, sources, repair):
            rows = np.flatnonzero(flagged)
            current = np.append(alpha, 0.0)[src.of(rows)]  # source -1 (a straight edge) reads the appended 0
            stuck = current.max(axis=1, initial=0.0) == 0
            if stuck.any():
                raise_invalid(b, rows[stuck], points)
            if rounds > repair_rounds:
                t = np.zeros(len(rows))
            else:
                t = largest_valid_fraction(straight_nodes(topo, b.data[rows]), points[b.data[rows]], b.type, max_depth)
            has = src.of(rows) >= 0
            np.minimum.at(new_alpha, src.of(rows)[has], (t[:, None] * current)[has])
        changed = np.append(new_alpha < alpha, False)
        alpha = new_alpha
        points = curved_points(topo, source, weight, displacement, alpha, changed[:-1])
        for (lower, upper), b, src in zip(bounds, topo.cells, sources):
            rows = src.rows[changed[src.src].any(axis=1)]
            lower[rows], upper[rows] = jacobian_bounds(points, b.data, b.type, rows, max_depth=max_depth)
        repair = [to_repair(lower, upper, alpha, src) for (lower, upper), src in zip(bounds, sources)]
    return points, alpha, bounds, rounds


def cell_bounds(block: CellBlock, points: np.ndarray, src: CellSources, max_depth: int) -> tuple[np.ndarray, np.ndarray]:
    """Return certified (lower, upper) bounds of det J per cell: Bézier bounds (`local_bounds`) for
    cells with a curved edge (a wall source), det[x1-x0, x2-x0, x3-x0] itself for a tetra10 without
    one (its edge nodes are its edge midpoints: an affine map, det J constant)."""
    if block.type != "tetra10":
        return jacobian_bounds(points, block.data, block.type, max_depth=max_depth)
    lower = straight_tet_det(points, block.data)
    upper = lower.copy()
    lower[src.rows], upper[src.rows] = jacobian_bounds(points, block.data, block.type, src.rows, max_depth=max_depth)
    return lower, upper


def to_repair(lower: np.ndarray, upper: np.ndarray, alpha: np.ndarray, src: CellSources) -> np.ndarray:
    """Return per cell whether it must be relaxed: det J lower bound ≤ 0, or a certified scaled
    Jacobian lower / upper under SCALED_JACOBIAN_FLOOR while some of its nodes are curved (α > 0)."""
    repair = lower <= 0
    low = np.flatnonzero(~repair & (lower < SCALED_JACOBIAN_FLOOR * upper))
    repair[low] = np.append(alpha, 0.0)[src.of(low)].max(axis=1, initial=0.0) > 0  # only they need α
    return repair


@dataclass
class QuadraticTopology:
    """The quadratic node numbering of a linear mesh."""

    points: np.ndarray
    """Node positions: corners, edge midpoints, face centres (straight, until `curved_points` moves
    the edge and face nodes in place)."""
    edges: np.ndarray
    """(e, 2) corner pairs; edge i carries node nv + i."""
    faces: np.ndarray
    """(f, 4) sorted corners of each quad face; face j carries node nv + e + j."""
    cells: list[CellBlock]
    facets: list[CellBlock]
    face_corners: np.ndarray
    """(f, 4) corners of each face in cycle order."""
    face_edge_nodes: np.ndarray
    """(f, 4) edge node ids of each face (for the Coons face node)."""


def quadratic_topology(volume: VolumeMesh) -> QuadraticTopology:
    """Return the quadratic numbering of `volume`: node nv + i on edge i, nv + ne + j on face j."""
    blocks = volume.cells + volume.facets
    for b in blocks:
        if b.type not in EDGES:
            raise BadInputError(f"upgrade_to_quadratic: cell type {b.type!r} is not supported "
                                f"(expected {', '.join(EDGES)})")
    nv = len(volume.points)
    quads = [b for b in blocks if b.type in FACES]
    corners = [b.data[:, FACES[b.type]].reshape(-1, 4) for b in quads]
    corners = np.concatenate(corners) if corners else np.zeros((0, 4), dtype=np.int64)
    sorted_corners = np.sort(corners, axis=1)
    face_of, first = row_ids(sorted_corners)
    faces = sorted_corners[first]
    instances = sum(len(b.data) * len(EDGES[b.type]) for b in blocks)
    slots = index_dtype(nv + instances + len(faces))  # holds the bucket slots, then the final ids
    n_faces = {b.type: len(FACES[b.type]) if b.type in FACES else 0 for b in blocks}
    datas = [np.empty((len(b.data), b.data.shape[1] + len(EDGES[b.type]) + n_faces[b.type]),
                      dtype=np.promote_types(b.data.dtype, slots)) for b in blocks]
    buckets = number_edges(blocks, nv, EDGES, datas)
    ne = len(buckets.high)
    x = volume.points
    points = np.empty((nv + ne + len(faces), 3), dtype=x.dtype)
    points[:nv] = x
    edges, _ = edge_table(buckets, x, points[nv:nv + ne])
    del buckets

    new_blocks, face_edges, f0 = [], [], 0
    dtype = index_dtype(len(points))
    for b, data in zip(blocks, datas):
        n, nc, nk, nf = len(b.data), b.data.shape[1], len(EDGES[b.type]), n_faces[b.type]
        data = data.astype(np.promote_types(b.data.dtype, dtype), copy=False)  # narrower only past 2^31 slots
        if nf:
            np.add(face_of[f0:f0 + n * nf].reshape(n, nf), nv + ne, out=data[:, nc + nk:])
            face_edges.append(data[:, nc + face_edge_positions(b.type)].reshape(-1, 4))
            f0 += n * nf
        new_blocks.append(CellBlock(QUADRATIC[b.type], data, b.tags))
    del datas
    face_edge_nodes = np.concatenate(face_edges)[first] if face_edges else np.zeros((0, 4), dtype=np.int64)
    face_corners = corners[first]
    corner_mean(x, face_corners, out=points[nv + ne:])
    n_cells = len(volume.cells)
    return QuadraticTopology(points, edges, faces, new_blocks[:n_cells], new_blocks[n_cells:],
                             face_corners, face_edge_nodes)


def face_edge_positions(cell_type: str) -> np.ndarray:
    """Return (n_faces, 4): for each quad face of the cell, the positions in EDGES of its 4 edges."""
    edges = [tuple(sorted(e)) for e in EDGES[cell_type].tolist()]
    return np.array([[edges.index(tuple(sorted((f[k], f[(k + 1) % 4])))) for k in range(4)]
                     for f in FACES[cell_type].tolist()])


def curved_points(topo: QuadraticTopology, source: np.ndarray, weight: np.ndarray, displacement: np.ndarray,
                  alpha: np.ndarray, changed: np.ndarray | None = None) -> np.ndarray:
    """Return topo.points with the edge nodes moved in place to straight + α_s · w_i · d_s (edge node i,
    s its source; straight: its edge's midpoint) and the face nodes at the Coons centre
    Σ x_edge / 2 - Σ x_corner / 4 of their curved edges.

    With `changed` (per source, whether its α changed since the last call), only the nodes of those
    sources and the faces around them are recomputed, by the same operations: the result has the
    same bits as a full evaluation. The corners never move, so the straight positions are always
    at hand (`straight_nodes`) and the mesh's points exist once."""
    points = topo.points
    nv = len(points) - len(topo.edges) - len(topo.faces)
    has = np.flatnonzero(source >= 0 if changed is None else np.append(changed, False)[source])
    s = source[has]
    points[nv + has] = corner_mean(points, topo.edges[has]) + (alpha[s] * weight[has])[:, None] * displacement[s]
    if len(topo.faces):
        faces = slice(None) if changed is None else np.flatnonzero(
            np.isin(topo.face_edge_nodes - nv, has).any(axis=1))
        points[nv + len(topo.edges):][faces] = (corner_sum(points, topo.face_edge_nodes[faces]) / 2
                                                - corner_sum(points, topo.face_corners[faces]) / 4)
    return points


def straight_nodes(topo: QuadraticTopology, nodes: np.ndarray) -> np.ndarray:
    """Return the straight positions (nodes.shape + (3,)) of the nodes: corners where they are, edge
    nodes at their edge's midpoint, face nodes at their face's corner mean (the bits of
    `quadratic_topology`)."""
    points, ne, nf = topo.points, len(topo.edges), len(topo.faces)
    nv = len(points) - ne - nf
    flat = nodes.ravel()
    out = points[np.minimum(flat, nv - 1)]
    edge, face = (flat >= nv) & (flat < nv + ne), flat >= nv + ne
    out[edge] = corner_mean(points, topo.edges[flat[edge] - nv])
    out[face] = corner_mean(points, topo.face_corners[flat[face] - nv - ne])
    return out.reshape(nodes.shape + (3,))


class CellSources:
    """The wall sources of the edge nodes of the cells of a block that have one (the curved cells)."""

    def __init__(self, rows: np.ndarray, src: np.ndarray):
        self.rows = rows
        """Sorted rows of the cells with a curved edge node."""
        self.src = src
        """(len(rows), n_edges) wall source of each edge node of those cells, -1 for straight edges."""

    def of(self, rows: np.ndarray) -> np.ndarray:
        """Return the sources (len(rows), n_edges) of any cells of the block (-1 throughout for a straight one)."""
        at = np.minimum(np.searchsorted(self.rows, rows), max(len(self.rows) - 1, 0))
        out = np.full((len(rows), self.src.shape[1]), -1, dtype=self.src.dtype)
        if len(self.rows):
            hit = self.rows[at] == rows
            out[hit] = self.src[at[hit]]
        return out


def cell_sources(block: CellBlock, source: np.ndarray, nv: int) -> CellSources:
    """Return the CellSources of a block: which cells have an edge node with a wall source, and their sources."""
    n, ne = N_CORNERS[LINEAR[block.type]], len(EDGES[LINEAR[block.type]])
    data = np.ascontiguousarray(block.data)
    has = _has_source(data, n, ne, nv, source)
    rows = np.flatnonzero(has)
    src = np.empty((len(rows), ne), dtype=source.dtype)
    _gather_sources(data, n, nv, source, rows, src)
    return CellSources(rows, src)


@kernel(parallel=True)
def _has_source(data, n, ne, nv, source):
    out = np.zeros(data.shape[0], dtype=np.bool_)
    for c in numba.prange(data.shape[0]):
        for k in range(n, n + ne):
            if source[data[c, k] - nv] >= 0:
                out[c] = True
    return out


@kernel(parallel=True)
def _gather_sources(data, n, nv, source, rows, out):
    for i in numba.prange(len(rows)):
        for k in range(out.shape[1]):
            out[i, k] = source[data[rows[i], n + k] - nv]


def largest_valid_fraction(x_straight: np.ndarray, x_curved: np.ndarray, cell_type: str, max_depth: int) -> np.ndarray:
    """Return per cell the largest t in [0, 1] (by bisection) with straight + t (curved - straight)
    certified valid with margin: lower bound > REPAIR_MARGIN × the straight cell's (0 if none) and
    lower ≥ SCALED_JACOBIAN_FLOOR × upper bound."""
    lo, hi = np.zeros(len(x_straight)), np.ones(len(x_straight))
    delta = x_curved - x_straight
    floor = np.maximum(REPAIR_MARGIN * local_bounds(x_straight, cell_type, max_depth=max_depth)[0], 0.0)
    for _ in range(BISECTION_STEPS):
        mid = (lo + hi) / 2
        lower, upper, _ = local_bounds(x_straight + mid[:, None, None] * delta, cell_type, max_depth=max_depth)
        ok = (lower > floor) & (lower >= SCALED_JACOBIAN_FLOOR * upper)
        lo = np.where(ok, mid, lo)
        hi = np.where(ok, hi, mid)
    return lo


def raise_invalid(block: CellBlock, rows: np.ndarray, points: np.ndarray) -> None:
    """Raise VerificationError for cells that stay invalid with every curved node straight."""
    centre = points[block.data[rows[0], :N_CORNERS[LINEAR[block.type]]]].mean(axis=0)
    raise VerificationError(
        f"{len(rows)} {block.type} cell(s) have det J <= 0 even with straight edges (cell {int(rows[0])} near "
        f"{np.round(centre, 4).tolist()}): the linear mesh is invalid there; check the boundary layer "
        "(thinner layers, fewer sublayers) or the surface near that point")
