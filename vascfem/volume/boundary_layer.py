"""The prismatic boundary layer: N sublayers of wedges grown inward from the wall triangles.

Every wall vertex v gets N copies x_v + s_k·T_v·d_v (k = 1..N) along the smoothed inward normal d_v
(replaced, where it is nearly tangent to an incident triangle, by the direction that sees them all best),
with total thickness T_v = thickness × (mean incident wall edge length) and cumulative fractions s_k
of a geometric series thinnest at the wall: t_k ∝ q^(N-1-k), k = 0 at the wall. Rim vertices (wall ∩
cap) move inside their cap plane, so the sidewall quads of the layer lie in the cap and carry its id;
the cap's interior vertices follow by the harmonic extension of the rim displacement, so the cap
triangles meet the inner rim. Where the layer would tangle (non-positive prism Jacobian, inverted
or intersecting inner surface, too close to the opposite wall) the thickness is reduced locally and
smoothly (halved at the tangled vertices, then graded); the report says how many vertices were
reduced, by how much, over what share of the wall area, and where (`thinned_regions`).

The layer is never refused for a valid surface. A vertex whose layer keeps less than USABLE of the
requested thickness has no usable layer: its prisms are still there and certified valid, only a
film (the layer ends there without a step, so the mesh stays conforming with tets and prisms
only). On staircase surfaces (marching cubes) and coarse meshes of sharp creases that happens on
small patches: near rims, in folds, where walls come close. The report gives the shares of the
wall area (barycentric vertex areas) with the full layer, a thinned one and none
(`bl_area_share_full|thinned|none`); `layer_coverage_min` is a gate for users who would rather be
told than get a mesh with less layer. Where the wall is folded so that no direction sees all the
triangles at a vertex (no thinning helps), the vertex is moved towards its neighbours and the
move is reported (`unfold`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import spsolve

from vascfem.errors import BadInputError, MeshingError, VerificationError
from vascfem.geometry.intersections import first_hits, self_intersections
from vascfem.model import WALL_ID, Surface
from vascfem.options import Param, ParamGroup
from vascfem.geometry.topology import edge_valence, signed_volume, triangle_areas, triangle_normals, unique_edges
from vascfem.volume.layer_directions import smoothed_inward_normals, visible_directions
from vascfem.volume.measures import wedge_jacobian_lower_bound

PARAMS = ParamGroup("volume", "Boundary layer", (
    Param("boundary_layer", int, 3, "number of prism sublayers (0: none)", low=0, metavar="N"),
    Param("bl_thickness", float, 0.25, "total layer thickness / local edge length (thinned locally where it "
          "does not fit)", low=0, low_open=True, metavar="F"),
    Param("bl_ratio", float, 0.75, "thickness ratio of neighbouring sublayers, thinnest at the wall", low=0,
          low_open=True, metavar="Q"),
    Param("layer_coverage_min", float, None, "refuse (exit 4) a mesh whose boundary layer is usable (at least 10% of "
          "the requested thickness) on less than this share of the wall area", low=0, high=1, none="no gate",
          metavar="F"),
))

OPPOSITE_WALL_FRACTION = 0.4
"""The layer may fill at most this fraction of the distance to the opposite wall along d_v."""

GRADATION = 0.3
"""Neighbouring vertices' thicknesses differ by at most this factor (T_v ≤ (1 + g)·T_u), or by SLOPE."""

SLOPE = 0.1
"""... or, around a vertex halved because its layer tangled, by at most this × the edge between them
(T_v ≤ T_u + s·|uv|): with the ratio bound alone a vertex halved to 1/32 spreads its thinning over 13
rings (46% of the example vessel's wall at R_el 0.7 below half), with the slope 6%. The thinning by
the opposite wall keeps the ratio alone: its ramps are long and gentle (the slope there lowered the
least prism scaled Jacobian of cerebral_arteries at the defaults from 0.72 to 0.60)."""

USABLE = 0.1
"""A layer thinned below this fraction of the requested thickness is not usable (for resolving the
wall shear layer): the wall area under it is reported as having no layer (`bl_area_share_none`)."""

MAX_UNFOLDS = 3
"""Moves of the wall vertices where the layer stays tangled after every halving (`unfold`)."""

WARN_FACTOR = 0.5
"""Regions thinned below this fraction of the requested thickness are named in a warning."""

MIN_INNER_AREA_RATIO = 0.1
"""An inner-surface triangle smaller than this fraction of its wall triangle counts as tangled."""


@dataclass
class BoundaryLayer:
    """The grown layer: points (original points first, cap interiors moved in plane, then N·|W|
    layer points), wedges per sublayer, the inner closed surface the core fills, and the facets."""

    points: np.ndarray
    wedges: np.ndarray
    """(N·m_wall, 6) in the internal order: bottom (0, 1, 2) toward top (3, 4, 5), layer by layer."""
    inner: Surface
    """The closed surface bounding the core: the top of the layer plus the cap interiors (ids kept)."""
    wall_triangles: np.ndarray
    cap_triangles: np.ndarray
    cap_ids: np.ndarray
    quads: np.ndarray
    """(N·rim edges, 4) sidewall quads at the caps, outward."""
    quad_ids: np.ndarray
    report: dict


def grow_boundary_layer(surface: Surface, boundary_layer: int = PARAMS["boundary_layer"].default,
                        bl_thickness: float = PARAMS["bl_thickness"].default, bl_ratio: float = PARAMS["bl_ratio"].default,
                        layer_coverage_min: float | None = PARAMS["layer_coverage_min"].default,
                        smoothing: int = 5, max_iterations: int = 12) -> BoundaryLayer:
    """Return the boundary layer of the closed, outward surface (wall id 1, flat caps 2, 3, ...).

    The layer always completes: where it tangles it is thinned; where no thinning untangles it
    within `max_iterations` halvings (2^-12 of the thickness), the wall is folded there, so those
    wall vertices are moved towards their neighbours (`unfold`, at most MAX_UNFOLDS times, named
    in the report) and the layer is grown again. The report gives the shares of the wall area with
    the full layer, a thinned one and none usable (under USABLE of the requested thickness).
    Raises BadInputError for an open, inward or self-intersecting surface (the input is tested for
    crossings only when the inner surface of the layer has some: an offset of a clean surface that
    is clean itself proves nothing is crossed), VerificationError when the share of the wall with a
    usable layer is below `layer_coverage_min` (a gate the user sets), MeshingError when unfolding
    does not untangle the layer.
    """
    PARAMS.check(boundary_layer=boundary_layer, bl_thickness=bl_thickness, bl_ratio=bl_ratio,
                 layer_coverage_min=layer_coverage_min)
    if boundary_layer < 1:
        raise BadInputError("bad option: --boundary-layer must be >= 1 to grow a layer, got 0")
    check_closed(surface)
    start = surface.points
    for attempt in range(MAX_UNFOLDS + 1):
        layer, stuck = _grow(surface, boundary_layer, bl_thickness, bl_ratio, smoothing, max_iterations)
        if layer is not None:
            break
        if attempt == MAX_UNFOLDS:
            raise MeshingError(f"boundary layer still tangled at {len(stuck)} wall vertices after {max_iterations} "
                               f"halvings and {MAX_UNFOLDS} unfolding moves of the wall there, e.g. near "
                               f"{np.round(surface.points[stuck[0]], 4).tolist()}; {ALTERNATIVES}, or --boundary-layer 0")
        surface = unfold(surface, stuck)
    shift = np.linalg.norm(surface.points - start, axis=1)
    moved = np.flatnonzero(shift > 0)
    layer.report.update(bl_wall_vertices_moved=int(len(moved)), bl_wall_max_move=float(shift.max(initial=0.0)),
                        bl_wall_moved_at=np.round(start[np.argmax(shift)], 4).tolist() if len(moved) else None)
    _check_coverage(layer.report, layer_coverage_min)
    return layer


def _grow(surface: Surface, n_layers: int, thickness: float, ratio: float, smoothing: int,
          max_iterations: int) -> tuple[BoundaryLayer | None, np.ndarray]:
    """Return (the layer with its report, no vertex), or (None, the wall vertices still tangled after
    `max_iterations` halvings)."""
    x, tri, ids = surface.points, surface.triangles, surface.ids
    wall = ids == WALL_ID
    wall_tri = tri[wall]
    verts = np.unique(wall_tri)
    pos = np.full(len(x), -1, dtype=np.int64)
    pos[verts] = np.arange(len(verts))
    cap_of = rim_caps(surface)
    normal_of = np.zeros((int(ids.max()) + 1, 3))
    for c, (_, n) in cap_planes(surface).items():
        normal_of[c] = n
    rim = np.where(cap_of[verts] > 0)[0]
    rim_normal = normal_of[cap_of[verts[rim]]]

    edges, _ = unique_edges(wall_tri)
    pe = pos[edges]
    step = SLOPE * np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=1)
    d = smoothed_inward_normals(x, wall_tri, verts, pos, pe, rim, rim_normal, smoothing)
    d, redirected = visible_directions(x, wall_tri, pos, d, rim, rim_normal)
    h = mean_edge_length(x, edges, pe, len(verts))
    nominal = thickness * h
    reach = first_hits(x, wall_tri, x[verts], d, verts, nominal / OPPOSITE_WALL_FRACTION)
    near_wall = OPPOSITE_WALL_FRACTION * reach < nominal
    total = graded(np.where(near_wall, OPPOSITE_WALL_FRACTION * reach, nominal), pe)

    fractions = layer_fractions(n_layers, ratio)
    caps = ~wall
    cap_tri_orig = tri[caps]
    input_checked = False
    for iteration in range(1, max_iterations + 1):
        layer = _assemble(x, verts, wall_tri, cap_tri_orig, ids[caps], d, total, fractions, cap_of)
        bad, crossed = tangled_vertices(layer, x, wall_tri, cap_tri_orig, pos, cap_of[verts])
        if crossed and not input_checked:
            check_no_self_intersections(surface)
            input_checked = True
        if not bad.any():
            break
        total[bad] *= 0.5
        total = graded(total, pe, step)
    if bad.any():
        if not input_checked:
            check_no_self_intersections(surface)
        return None, verts[bad]
    factor = total / nominal
    share = vertex_areas(x, wall_tri, pos, len(verts))
    share /= share.sum()
    worst = int(np.argmin(factor))
    reduced = factor < 1.0 - 1e-12
    none = factor < USABLE
    layer.report = {
        "bl_layers": int(n_layers),
        "bl_thickness_fraction": float(thickness),
        "bl_ratio": float(ratio),
        "bl_first_layer_fraction": float(fractions[0]),
        "bl_iterations": iteration,
        "bl_area_share_full": float(share[~reduced].sum()),
        "bl_area_share_thinned": float(share[reduced & ~none].sum()),
        "bl_area_share_none": float(share[none].sum()),
        "bl_area_below_half": float(share[factor < 0.5].sum()),
        "bl_vertices_reduced": int(reduced.sum()),
        "bl_vertices_reduced_by_opposite_wall": int(near_wall.sum()),
        "bl_vertices_redirected": int(len(redirected)),
        "bl_vertices_below_half": int((factor < 0.5).sum()),
        "bl_triangles_reduced": int(reduced[pos[wall_tri]].any(axis=1).sum()),
        "bl_min_factor": float(factor[worst]),
        "bl_min_factor_at": np.round(x[verts[worst]], 6).tolist(),
        "bl_mean_thickness": float(total.mean()),
        "bl_thinned_regions": thinned_regions(factor, share, x[verts], pe, near_wall, cap_of[verts], WARN_FACTOR),
    }
    return layer, verts[:0]


def unfold(surface: Surface, stuck: np.ndarray) -> Surface:
    """Return the surface with the stuck wall vertices off the rims moved halfway to the centroid of
    their neighbours, x_v <- (x_v + mean_u x_u) / 2: a wall folded at a vertex (its triangles seen
    from no one direction) is what no thinning of the layer untangles. MeshingError when every stuck
    vertex is on a rim (they stay in their cap's plane)."""
    wall = surface.triangles[surface.ids == WALL_ID]
    stuck = stuck[np.isin(stuck, wall) & (rim_caps(surface)[stuck] == 0)]
    if not len(stuck):
        raise MeshingError("boundary layer tangled only at cap rims, where the wall cannot be moved; "
                           f"{ALTERNATIVES}, or --boundary-layer 0")
    edges, _ = unique_edges(wall)
    n = surface.n_points
    adj = sp.coo_matrix((np.ones(2 * len(edges)), (edges.ravel(), edges[:, ::-1].ravel())), shape=(n, n)).tocsr()
    ring = adj[stuck]
    centroid = (ring @ surface.points) / np.asarray(ring.sum(axis=1))
    points = surface.points.copy()
    points[stuck] = 0.5 * (points[stuck] + centroid)
    return Surface(points, surface.triangles, surface.ids)


def _check_coverage(report: dict, minimum: float | None) -> None:
    """Raise VerificationError when the wall area with a usable layer is below `minimum` (None: no gate)."""
    coverage = 1.0 - report["bl_area_share_none"]
    if minimum is None or coverage >= minimum:
        return
    raise VerificationError(f"boundary layer covers {coverage:.2%} of the wall area with a usable layer (at least "
                            f"{USABLE:.0%} of the requested thickness), less than --layer-coverage-min {minimum:g}; "
                            f"thinnest near {np.round(report['bl_min_factor_at'], 4).tolist()}; {ALTERNATIVES}")


ALTERNATIVES = "try --smooth taubin (staircase or noisy surfaces), a thinner layer (--bl-thickness), or fewer sublayers (--boundary-layer)"
"""What the refusals propose."""


def describe_thinning(report: dict) -> str:
    """Return the warning that names where the layer was thinned below WARN_FACTOR (from a layer report)."""
    regions = report["bl_thinned_regions"]
    places = "; ".join(f"{r['area_share']:.2%} of the wall near {r['at']} ({r['why']}, least {r['min_factor']:.2f})"
                       for r in regions)
    places = f"; largest regions below half: {places}" if regions else ""
    moved = (f"; the wall was folded at {report['bl_wall_vertices_moved']} vertices, moved by up to "
             f"{report['bl_wall_max_move']:.3g} (near {report['bl_wall_moved_at']}) so the layer could grow"
             if report.get("bl_wall_vertices_moved") else "")
    return (f"boundary layer: full on {report['bl_area_share_full']:.1%} of the wall area, thinned to fit on "
            f"{report['bl_area_share_thinned']:.1%}, ended (under {USABLE:.0%} of the requested thickness) on "
            f"{report['bl_area_share_none']:.2%}; below half on {report['bl_area_below_half']:.2%} (least "
            f"{report['bl_min_factor']:.3f}){places}{moved}")


def vertex_areas(x: np.ndarray, wall_tri: np.ndarray, pos: np.ndarray, n: int) -> np.ndarray:
    """Return per wall vertex its barycentric area: A_v = Σ A_t / 3 over its wall triangles."""
    return np.bincount(pos[wall_tri].ravel(), np.repeat(triangle_areas(x, wall_tri) / 3, 3), minlength=n)


def thinned_regions(factor: np.ndarray, share: np.ndarray, where: np.ndarray, pe: np.ndarray,
                    near_wall: np.ndarray, rim_cap: np.ndarray, below: float, listed: int = 5) -> list[dict]:
    """Return the edge-connected patches of wall vertices thinned below `below` × the requested
    thickness, largest share of the wall area first (at most `listed`): share, least factor and
    where, vertices, and why at the thinnest vertex (a cap's rim, the opposite wall close, or else
    the layer tangled there)."""
    thin = factor < below
    if not thin.any():
        return []
    keep = thin[pe[:, 0]] & thin[pe[:, 1]]
    n = len(factor)
    graph = sp.coo_matrix((np.ones(int(keep.sum())), (pe[keep, 0], pe[keep, 1])), shape=(n, n))
    _, part = connected_components(graph, directed=False)
    out = []
    for p in np.unique(part[thin]):
        members = np.flatnonzero(thin & (part == p))
        worst = members[np.argmin(factor[members])]
        why = (f"rim of cap {rim_cap[worst]}" if rim_cap[worst] else
               "opposite wall close" if near_wall[worst] else "layer tangled")
        out.append({"area_share": float(share[members].sum()), "min_factor": float(factor[worst]),
                    "at": np.round(where[worst], 4).tolist(), "vertices": int(len(members)), "why": why})
    return sorted(out, key=lambda r: -r["area_share"])[:listed]


def check_no_self_intersections(surface: Surface) -> None:
    """Raise BadInputError when two triangles of the surface cross each other."""
    crossing = self_intersections(surface)
    if len(crossing):
        where = surface.points[surface.triangles[crossing[0, 0]]].mean(axis=0)
        raise BadInputError(f"surface self-intersects: {len(crossing)} crossing triangle pairs, e.g. near "
                            f"{np.round(where, 4).tolist()}; repair or remesh the surface before meshing")


def check_closed(surface: Surface) -> None:
    """Raise BadInputError unless every edge has two triangles, oriented consistently and outward."""
    edges, _, count = edge_valence(surface.triangles)
    open_edges = edges[count != 2]
    if len(open_edges):
        raise BadInputError(f"surface is not closed: {len(open_edges)} edges without exactly two triangles, "
                            f"e.g. at {np.round(surface.points[open_edges[0, 0]], 4).tolist()}; cap the openings first")
    half = np.stack([surface.triangles, np.roll(surface.triangles, -1, axis=1)], axis=2).reshape(-1, 2).astype(np.int64)
    _, count = np.unique(half[:, 0] * surface.n_points + half[:, 1], return_counts=True)
    if (count > 1).any():
        raise BadInputError(f"surface orientation is inconsistent: {int((count > 1).sum())} edges run the same way "
                            "in both their triangles; reorient the triangles consistently")
    if signed_volume(surface.points, surface.triangles) <= 0:
        raise BadInputError("surface normals point inward (enclosed volume <= 0); reorient the surface")


def rim_caps(surface: Surface) -> np.ndarray:
    """Return per point the cap id of the cap it borders when it is also a wall point, else 0."""
    n = surface.n_points
    on_wall = np.zeros(n, dtype=bool)
    on_wall[surface.triangles[surface.ids == WALL_ID].ravel()] = True
    cap_of = np.zeros(n, dtype=np.int64)
    caps = surface.ids != WALL_ID
    cap_pts = surface.triangles[caps].ravel()
    cap_id = np.repeat(surface.ids[caps], 3)
    cap_of[cap_pts] = cap_id
    conflict = np.zeros(n, dtype=bool)
    conflict[cap_pts[cap_of[cap_pts] != cap_id]] = True
    if conflict.any():
        raise BadInputError(f"two caps share a vertex at {np.round(surface.points[np.argmax(conflict)], 4).tolist()}")
    cap_of[~on_wall] = 0
    return cap_of


def cap_planes(surface: Surface) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Return cap id -> (centroid, outward unit normal) of the cap triangles (area weighted)."""
    planes = {}
    for c in np.unique(surface.ids[surface.ids != WALL_ID]):
        t = surface.triangles[surface.ids == c]
        n = triangle_normals(surface.points, t).sum(axis=0)
        planes[int(c)] = (surface.points[np.unique(t)].mean(axis=0), n / np.linalg.norm(n))
    return planes


def layer_fractions(n_layers: int, ratio: float) -> np.ndarray:
    """Return the cumulative thickness fractions s_1..s_N: t_k ∝ q^(N-1-k), s_N = 1."""
    t = ratio ** (n_layers - 1 - np.arange(n_layers, dtype=float))
    return np.cumsum(t) / t.sum()


def mean_edge_length(x, edges, pe, n) -> np.ndarray:
    """Return per wall vertex the mean length of its incident wall edges."""
    length = np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=1)
    total = np.bincount(pe.ravel(), weights=np.repeat(length, 2), minlength=n)
    return total / np.bincount(pe.ravel(), minlength=n)


def graded(total: np.ndarray, pe: np.ndarray, step: np.ndarray | None = None, max_sweeps: int = 50) -> np.ndarray:
    """Return total reduced until it grows by at most (1 + GRADATION)·T_u from any neighbour u, or
    (with `step`, per edge) by at most max((1 + GRADATION)·T_u, T_u + step): the ratio keeps thick
    layers smooth, the step lets a layer halved to a film at one vertex recover within a few edges."""
    total = total.copy()
    for _ in range(max_sweeps):
        limit = total.copy()
        for a, b in ((0, 1), (1, 0)):
            grown = (1 + GRADATION) * total[pe[:, b]]
            np.minimum.at(limit, pe[:, a], grown if step is None else np.maximum(grown, total[pe[:, b]] + step))
        if np.array_equal(limit, total):
            break
        total = limit
    return total


def _assemble(x, verts, wall_tri, cap_tri, cap_ids, d, total, fractions, cap_of) -> BoundaryLayer:
    """Return the layer for given per-vertex thicknesses (no checks)."""
    n, nw, nl = len(x), len(verts), len(fractions)
    points = np.concatenate([x] + [x[verts] + (s * total)[:, None] * d for s in fractions])
    level = np.empty((nl + 1, n), dtype=np.int64)
    level[0] = np.arange(n)
    for k in range(1, nl + 1):
        level[k] = level[0]
        level[k, verts] = n + (k - 1) * nw + np.arange(nw)
    a, b, c = wall_tri.T
    wedges = np.concatenate([np.stack([level[k - 1, a], level[k - 1, c], level[k - 1, b],
                                       level[k, a], level[k, c], level[k, b]], axis=1) for k in range(1, nl + 1)])
    points[:n] = move_cap_interiors(x, cap_tri, points[level[nl]], cap_of)
    top_cap = level[nl][cap_tri]
    inner = Surface(points, np.concatenate([level[nl][wall_tri], top_cap]),
                    np.concatenate([np.full(len(wall_tri), WALL_ID), cap_ids]))
    quads, quad_ids = sidewall_quads(wall_tri, cap_tri, cap_of, level)
    return BoundaryLayer(points, wedges, inner, wall_tri, top_cap, cap_ids, quads, quad_ids, {})


def move_cap_interiors(x, cap_tri, x_top, cap_of) -> np.ndarray:
    """Return the original points with the cap-interior points moved by the harmonic extension
    (uniform graph Laplacian over the cap triangles) of the rim displacement x_top - x."""
    out = x.copy()
    if len(cap_tri) == 0:
        return out
    edges, _ = unique_edges(cap_tri)
    inner = np.setdiff1d(np.unique(cap_tri), np.where(cap_of > 0)[0])
    if len(inner) == 0:
        return out
    n = len(x)
    w = sp.coo_matrix((np.ones(2 * len(edges)), (edges.ravel(), edges[:, ::-1].ravel())), shape=(n, n)).tocsr()
    lap = sp.diags(np.asarray(w.sum(axis=1)).ravel()) - w
    rim = np.where(cap_of > 0)[0]
    disp_rim = x_top[rim] - x[rim]
    rhs = -lap[inner][:, rim] @ disp_rim
    disp = spsolve(lap[inner][:, inner].tocsc(), rhs)
    out[inner] += disp.reshape(-1, 3)
    return out


def sidewall_quads(wall_tri, cap_tri, cap_of, level) -> tuple[np.ndarray, np.ndarray]:
    """Return the outward sidewall quads of the layer on the rim edges and their cap ids.

    A rim edge is a wall half-edge (a, b) whose reverse (b, a) is a cap half-edge. The wall
    triangle is outward, so the outward quad of its wedge stack there is (a_{k-1}, a_k, b_k, b_{k-1}).
    """
    n = level.shape[1]
    half = np.stack([wall_tri, np.roll(wall_tri, -1, axis=1)], axis=2).reshape(-1, 2)
    cap_half = np.stack([cap_tri, np.roll(cap_tri, -1, axis=1)], axis=2).reshape(-1, 2)
    half = half[np.isin(half[:, 0] * n + half[:, 1], cap_half[:, 1] * n + cap_half[:, 0])]
    nl = len(level) - 1
    quads = np.concatenate([np.stack([level[k - 1, half[:, 0]], level[k, half[:, 0]],
                                      level[k, half[:, 1]], level[k - 1, half[:, 1]]], axis=1)
                            for k in range(1, nl + 1)]) if len(half) else np.zeros((0, 4), dtype=np.int64)
    return quads, np.tile(cap_of[half[:, 0]], nl)


def tangled_vertices(layer: BoundaryLayer, x, wall_tri, cap_tri, pos, rim_cap) -> tuple[np.ndarray, bool]:
    """Return (per wall vertex whether a prism at it is not certified positive, the inner surface is
    inverted, shrunk below MIN_INNER_AREA_RATIO or self-intersecting there, or a cap triangle of its
    cap turned over; whether the inner surface self-intersects). rim_cap: cap id per wall vertex,
    0 off the rim. Crossings are looked for only when nothing else is wrong."""
    nt = len(wall_tri)
    bad_tri = (wedge_jacobian_lower_bound(layer.points, layer.wedges) <= 0).reshape(-1, nt).any(axis=0)
    n0 = triangle_normals(x, wall_tri)
    n1 = triangle_normals(layer.points, layer.inner.triangles[:nt])
    bad_tri |= np.einsum("ij,ij->i", n0, n1) <= MIN_INNER_AREA_RATIO * np.einsum("ij,ij->i", n0, n0)
    bad = np.zeros(len(rim_cap), dtype=bool)
    bad[pos[wall_tri[bad_tri]].ravel()] = True
    turned = np.einsum("ij,ij->i", triangle_normals(layer.points, layer.cap_triangles),
                       triangle_normals(x, cap_tri)) <= 0
    bad |= np.isin(rim_cap, layer.cap_ids[turned]) & (rim_cap > 0)
    if bad.any():
        return bad, False
    hits = np.unique(self_intersections(layer.inner))
    bad[pos[wall_tri[hits[hits < nt]]].ravel()] = True
    bad |= np.isin(rim_cap, layer.cap_ids[hits[hits >= nt] - nt]) & (rim_cap > 0)
    return bad, len(hits) > 0


