"""The prismatic boundary layer: N sublayers of wedges grown inward from the wall triangles.

Every wall vertex v gets N copies x_v + s_k·T_v·d_v (k = 1..N) along the smoothed inward normal d_v,
with total thickness T_v = thickness × (mean incident wall edge length) and cumulative fractions s_k
of a geometric series thinnest at the wall: t_k ∝ q^(N-1-k), k = 0 at the wall. Rim vertices (wall ∩
cap) move inside their cap plane, so the sidewall quads of the layer lie in the cap and carry its id;
the cap's interior vertices follow by the harmonic extension of the rim displacement, so the cap
triangles meet the inner rim. Where the layer would tangle (non-positive prism Jacobian, inverted
or intersecting inner surface, too close to the opposite wall) the thickness is reduced locally and
smoothly (halved at the tangled vertices, then graded); the report says how many vertices were
reduced, by how much, over what share of the wall area, and where (`thinned_regions`).

A vertex whose layer keeps less than USABLE of the requested thickness has no usable layer (its
prisms are still there and valid, only thin). On staircase surfaces (marching cubes) that happens
on small patches: near rims, in folds, where walls come close. The layer is refused only when such
vertices carry more than `bl_max_unusable` of the wall area (barycentric vertex areas); the refusal
names what works instead (smoothing, a thinner layer, fewer sublayers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import spsolve

from vascfem.errors import BadInputError, MeshingError
from vascfem.geometry.intersections import first_hits, self_intersections
from vascfem.model import WALL_ID, Surface
from vascfem.options import Param, ParamGroup
from vascfem.geometry.topology import edge_valence, signed_volume, triangle_areas, triangle_normals, unique_edges
from vascfem.volume.measures import wedge_jacobian_lower_bound

PARAMS = ParamGroup("volume", "Boundary layer", (
    Param("boundary_layer", int, 3, "number of prism sublayers (0: none)", low=0, metavar="N"),
    Param("bl_thickness", float, 0.25, "total layer thickness / local edge length (thinned locally where it "
          "does not fit)", low=0, low_open=True, metavar="F"),
    Param("bl_ratio", float, 0.75, "thickness ratio of neighbouring sublayers, thinnest at the wall", low=0,
          low_open=True, metavar="Q"),
    Param("bl_max_unusable", float, 0.01, "largest share of the wall area where the layer may keep less than "
          "10% of the requested thickness (thinned to fit); more is refused", low=0, high=1, metavar="S"),
))

OPPOSITE_WALL_FRACTION = 0.4
"""The layer may fill at most this fraction of the distance to the opposite wall along d_v."""

GRADATION = 0.3
"""Neighbouring vertices' thicknesses differ by at most this factor (T_v ≤ (1 + g)·T_u)."""

USABLE = 0.1
"""A layer thinned below this fraction of the requested thickness is not usable (for resolving the
wall shear layer); the share of wall area below it is bounded by `bl_max_unusable`."""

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
                        bl_max_unusable: float = PARAMS["bl_max_unusable"].default,
                        smoothing: int = 5, max_iterations: int = 12) -> BoundaryLayer:
    """Return the boundary layer of the closed, outward surface (wall id 1, flat caps 2, 3, ...).

    Raises BadInputError for an open, inward or self-intersecting surface (the input is tested for
    crossings only when the inner surface of the layer has some: an offset of a clean surface that
    is clean itself proves nothing is crossed), MeshingError when more than `bl_max_unusable` of the
    wall area keeps less than USABLE of the requested thickness, or the layer is still tangled after
    `max_iterations` halvings (2^-12 of the thickness).
    """
    PARAMS.check(boundary_layer=boundary_layer, bl_thickness=bl_thickness, bl_ratio=bl_ratio,
                 bl_max_unusable=bl_max_unusable)
    if boundary_layer < 1:
        raise BadInputError("bad option: --boundary-layer must be >= 1 to grow a layer, got 0")
    n_layers, thickness, ratio = boundary_layer, bl_thickness, bl_ratio
    check_closed(surface)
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
    d = smoothed_inward_normals(x, wall_tri, verts, pos, pe, rim, rim_normal, smoothing)
    h = mean_edge_length(x, edges, pe, len(verts))
    nominal = thickness * h
    reach = first_hits(x, wall_tri, x[verts], d, verts, nominal / OPPOSITE_WALL_FRACTION)
    near_wall = OPPOSITE_WALL_FRACTION * reach < nominal
    total = graded(np.where(near_wall, OPPOSITE_WALL_FRACTION * reach, nominal), pe)

    fractions = layer_fractions(n_layers, ratio)
    caps = ~wall
    cap_tri_orig = tri[caps]
    input_checked, bad = False, np.zeros(len(verts), dtype=bool)
    for iteration in range(1, max_iterations + 1):
        layer = _assemble(x, verts, wall_tri, cap_tri_orig, ids[caps], d, total, fractions, cap_of)
        bad, crossed = tangled_vertices(layer, x, wall_tri, cap_tri_orig, pos, cap_of[verts])
        if crossed and not input_checked:
            check_no_self_intersections(surface)
            input_checked = True
        if not bad.any():
            break
        total[bad] *= 0.5
        total = graded(total, pe)
    if bad.any():
        if not input_checked:
            check_no_self_intersections(surface)
        raise MeshingError(f"boundary layer still tangled at {int(bad.sum())} wall vertices after "
                           f"{max_iterations} halvings, e.g. near {np.round(x[verts[bad][0]], 4).tolist()}; "
                           f"{ALTERNATIVES}, or --boundary-layer 0")
    factor = total / nominal
    area = vertex_areas(x, wall_tri, pos, len(verts))
    _check_fit(factor, area / area.sum(), bl_max_unusable, x[verts], pe)
    worst = int(np.argmin(factor))
    reduced = factor < 1.0 - 1e-12
    layer.report = {
        "bl_layers": int(n_layers),
        "bl_thickness_fraction": float(thickness),
        "bl_ratio": float(ratio),
        "bl_first_layer_fraction": float(fractions[0]),
        "bl_iterations": iteration,
        "bl_vertices_reduced": int(reduced.sum()),
        "bl_vertices_reduced_by_opposite_wall": int(near_wall.sum()),
        "bl_vertices_below_half": int((factor < 0.5).sum()),
        "bl_triangles_reduced": int(reduced[pos[wall_tri]].any(axis=1).sum()),
        "bl_min_factor": float(factor[worst]),
        "bl_min_factor_at": np.round(x[verts[worst]], 6).tolist(),
        "bl_mean_thickness": float(total.mean()),
        "bl_area_thinned": float(area[reduced].sum() / area.sum()),
        "bl_area_below_half": float(area[factor < 0.5].sum() / area.sum()),
        "bl_area_unusable": float(area[factor < USABLE].sum() / area.sum()),
        "bl_thinned_regions": thinned_regions(factor, area / area.sum(), x[verts], pe, near_wall,
                                              cap_of[verts], WARN_FACTOR),
    }
    return layer


ALTERNATIVES = "try --smooth taubin (staircase or noisy surfaces), a thinner layer (--bl-thickness), or fewer sublayers (--boundary-layer)"
"""What the refusals propose."""


def describe_thinning(report: dict) -> str:
    """Return the warning that names where the layer was thinned below WARN_FACTOR (from a layer report)."""
    regions = report["bl_thinned_regions"]
    places = "; ".join(f"{r['area_share']:.2%} of the wall near {r['at']} ({r['why']}, least {r['min_factor']:.2f})"
                       for r in regions)
    return (f"boundary layer thinned to fit on {report['bl_area_thinned']:.1%} of the wall area, below half the "
            f"requested thickness on {report['bl_area_below_half']:.2%}, below {USABLE:.0%} on "
            f"{report['bl_area_unusable']:.2%} (least {report['bl_min_factor']:.3f}); largest regions below half: {places}")


def _check_fit(factor: np.ndarray, share: np.ndarray, max_unusable: float, where: np.ndarray, pe: np.ndarray) -> None:
    """Raise MeshingError when the vertices keeping less than USABLE of the requested thickness carry
    more than `max_unusable` of the wall area (`share`: each vertex's share of it)."""
    unusable = factor < USABLE
    if share[unusable].sum() <= max_unusable:
        return
    regions = thinned_regions(factor, share, where, pe, np.zeros(len(factor), dtype=bool),
                              np.zeros(len(factor), dtype=np.int64), USABLE)
    places = "; ".join(f"{r['area_share']:.1%} near {r['at']} (least {r['min_factor']:.3f})" for r in regions[:3])
    raise MeshingError(f"boundary layer does not fit: {share[unusable].sum():.1%} of the wall area ({int(unusable.sum())} "
                       f"wall vertices) would keep less than {USABLE:.0%} of the requested thickness, more than the "
                       f"{max_unusable:.0%} allowed (--bl-max-unusable): {places}; {ALTERNATIVES}")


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


def smoothed_inward_normals(x, wall_tri, verts, pos, pe, rim, rim_normal, iterations) -> np.ndarray:
    """Return the unit inward directions per wall vertex: area-weighted normals, Laplacian smoothed,
    rim directions projected into their cap plane."""
    nv = len(verts)
    corner = pos[wall_tri].ravel()
    tn = np.repeat(-triangle_normals(x, wall_tri), 3, axis=0)
    d = _in_plane(_unit(_sum_at(corner, tn, nv)), rim, rim_normal)
    deg = np.bincount(pe.ravel(), minlength=nv)[:, None]
    ends, starts = np.concatenate([pe[:, 0], pe[:, 1]]), np.concatenate([pe[:, 1], pe[:, 0]])
    for _ in range(iterations):
        d = _in_plane(_unit(0.5 * d + 0.5 * _sum_at(ends, d[starts], nv) / deg), rim, rim_normal)
    return d


def _sum_at(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Return the (n, 3) sums of the rows of values per index (np.add.at, by bincount)."""
    return np.stack([np.bincount(index, values[:, k], n) for k in range(3)], axis=1)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _in_plane(d, rim, rim_normal) -> np.ndarray:
    """Return d with the rim rows projected onto their cap plane and renormalised."""
    d = d.copy()
    p = d[rim] - np.einsum("ij,ij->i", d[rim], rim_normal)[:, None] * rim_normal
    d[rim] = _unit(p)
    return d


def mean_edge_length(x, edges, pe, n) -> np.ndarray:
    """Return per wall vertex the mean length of its incident wall edges."""
    length = np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=1)
    total = np.bincount(pe.ravel(), weights=np.repeat(length, 2), minlength=n)
    return total / np.bincount(pe.ravel(), minlength=n)


def graded(total: np.ndarray, pe: np.ndarray, max_sweeps: int = 50) -> np.ndarray:
    """Return total reduced until no neighbour is more than (1 + GRADATION) times thicker."""
    total = total.copy()
    for _ in range(max_sweeps):
        limit = total.copy()
        np.minimum.at(limit, pe[:, 0], (1 + GRADATION) * total[pe[:, 1]])
        np.minimum.at(limit, pe[:, 1], (1 + GRADATION) * total[pe[:, 0]])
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


