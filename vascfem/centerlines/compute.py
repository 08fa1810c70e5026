"""Centerlines of a vessel: computed from its capped surface, fully automatically.

Method (after VMTK's vtkvmtkPolyDataCenterlines, REFERENCE.md §3):

1. Internal Voronoi diagram. Delaunay tetrahedralisation of the capped surface's points (TetGen's,
   exact predicates, through MeshPy: 0.4 s on 41k points where qhull took 2.3 s). A tetrahedron is
   kept when its circumcentre lies on the inner side of the tangent planes of all four vertices, (c − x_v)·n_v < 0 with n_v the outward area-weighted point
   normal. The kept circumcentres are the Voronoi vertices; their circumradius is the radius of the
   maximal inscribed sphere there (an empty Delaunay sphere touching four surface points: TetGen's exact
   predicates make every tetrahedron's circumsphere empty). A flat tetrahedron's circumcentre is computed
   exactly (ILL_CONDITIONED): on surfaces sampled in exact circles (flow extensions, synthetic tubes) four
   points of one ring, or two pairs on two rings, are cocircular and, but for rounding, coplanar; their
   circumcentre lies on the line through the centre of their circle normal to its plane, where only the
   rounding of the coordinates places it, and the floating-point formula (condition ≈ 1 / flatness) puts it
   anywhere on that line: on a tilted tube of exact circles, spheres with surface points 0.9 of their radius
   deep, centres up to 10 R off the axis, out of the vessel where the tangent-plane test still passes them,
   and no path from the inlet to the outlet. Computed exactly, each is the empty sphere TetGen's Delaunay
   test saw (none deeper than 1e-13 of its radius), its centre between the wall and the axis.
2. Graph. Two Voronoi vertices are joined when their tetrahedra share a face; the edge weight is
   |c_i − c_j| / ((r_i + r_j)/2), the discrete form of the eikonal |∇T| = 1/R, so minimal paths keep to
   the middle of the lumen where the inscribed spheres are largest.
3. Seeds. For every opening, the seed is the largest inscribed sphere whose boundary passes within
   SEED_GAP × the opening radius of the cap centre (it sits on the axis, one radius inside the cap).
   The inlet's seed is the source; every other opening is a target.
4. Minimal paths. scipy.sparse.csgraph.dijkstra from the inlet seed; each outlet's path is backtraced
   through the predecessors and the cap centres are added as its two endpoints (inlet -> outlet).
5. Smoothing and resampling. Each path is parameterised by u = ∫ ds / r (so one unit of u is one
   local radius), sampled at Δu = 0.1, smoothed by SMOOTH_PASSES moving averages over ±SMOOTH_HALF
   samples (the window shrinks symmetrically towards the ends, so the endpoints stay at the cap centres),
   then resampled at a step of `step` × the local radius.
6. Radius. At every final point the inscribed radius is recomputed as the distance to the wall (not
   to the caps), with a KD-tree over the wall's vertices, edge midpoints and triangle centroids (the
   distance to the nearest of these overestimates the distance to the triangles by < 1% at
   the edge lengths of real surfaces). The
   Voronoi radius is used only to parameterise the smoothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from vascfem.errors import BadInputError, MeshingError
from vascfem.model import WALL_ID, Opening, Surface
from vascfem.geometry.delaunay import delaunay
from vascfem.geometry.frame import local_origin
from vascfem.geometry.parallel import in_background
from vascfem.geometry.topology import lengths3, signed_volume, triangle_edges, triangle_normals
from vascfem.surface.capping import wall_points

ILL_CONDITIONED = 1e-6
"""A tetrahedron flatter than this (6·volume / longest edge³; 1/√2 regular) gets its circumcentre in exact
arithmetic: the floating-point formula solves a system of condition ≈ 1 / flatness, so any other is within
≈ 1e-10 of its size (the spheres of the carotid with 5 R flow extensions: at most 6e-12 of their radius deep in
surface points). The flat ones are 0.1% of the tetrahedra of a marching-cubes carotid, 4% of the extended
carotid's; about 5 µs each."""

SEED_GAP = 0.05
"""A seed sphere passes within this fraction of the opening radius of the cap centre."""

DENSE_STEP = 0.1
"""Sampling step of the path before smoothing, in local radii."""

SMOOTH_HALF = 5
"""Half-width of the moving average, in dense samples (±0.5 local radius)."""

SMOOTH_PASSES = 3

MIN_PATH_RADIUS = 0.1
"""Along a path, radii below this × the path's median radius count as that (small slivers near the
wall would otherwise shrink the sampling step and the smoothing window to nothing)."""

INSIDE_FRACTION = 0.9
"""Imported centerlines are refused when fewer of their points lie inside the closed surface."""


@dataclass
class Centerlines:
    """Polylines of inscribed spheres: points (n, 3), radius (n,), lines = point-index arrays, inlet -> outlet."""

    points: np.ndarray
    radius: np.ndarray
    lines: list[np.ndarray]

    def __post_init__(self):
        self.points = np.ascontiguousarray(self.points, dtype=np.float64).reshape(-1, 3)
        self.radius = np.ascontiguousarray(self.radius, dtype=np.float64).ravel()
        self.lines = [np.asarray(line, dtype=np.int64) for line in self.lines]

    @property
    def n_lines(self) -> int:
        return len(self.lines)

    def line_lengths(self) -> np.ndarray:
        """Return the arc length Σ |p_{k+1} − p_k| of every line."""
        return np.array([np.linalg.norm(np.diff(self.points[line], axis=0), axis=1).sum() for line in self.lines])

    @classmethod
    def from_polylines(cls, polylines: list[np.ndarray], radii: list[np.ndarray]) -> "Centerlines":
        """Return centerlines with each polyline's points stored consecutively."""
        sizes = np.cumsum([0] + [len(p) for p in polylines])
        lines = [np.arange(a, b) for a, b in zip(sizes[:-1], sizes[1:])]
        return cls(np.concatenate(polylines), np.concatenate(radii), lines)


def compute_centerlines(capped: Surface, openings: list[Opening], step: float = 0.2) -> Centerlines:
    """Return one centerline per outlet, inlet cap centre -> outlet cap centre, with inscribed radii.

    `capped` is the closed surface with wall id 1 and cap ids; `openings` carry the cap ids and roles.
    `step` is the resampling step as a fraction of the local radius.
    """
    inlets = [o for o in openings if o.role == "inlet"]
    outlets = sorted((o for o in openings if o.role != "inlet"), key=lambda o: o.cap_id)
    if len(openings) < 2 or len(inlets) != 1:
        raise BadInputError(
            f"centerlines need one inlet and at least one outlet; the surface has {len(openings)} opening(s) "
            f"and {len(inlets)} inlet(s). A vessel with a single open end has no inlet -> outlet path: "
            "give the surface with all its ends open")
    wall = in_background(_wall_tree, _wall_samples(capped))  # the k-d tree builds without the GIL, beside TetGen
    centres, radii, graph = voronoi_graph(capped)
    columns = np.ascontiguousarray(centres.T)
    seeds = [_seed(columns, radii, o) for o in [inlets[0]] + outlets]
    cost, pred = dijkstra(graph, directed=False, indices=seeds[0], return_predecessors=True)
    polylines = []
    for outlet, seed in zip(outlets, seeds[1:]):
        if not np.isfinite(cost[seed]):
            raise MeshingError(
                f"the inner Voronoi diagram does not connect the inlet (cap {inlets[0].cap_id}) to outlet cap "
                f"{outlet.cap_id} at {np.round(outlet.center, 3).tolist()}; the vessel may be pinched shut there "
                "or the surface too coarse: check it with `vascfem info`, or try --subdivide 1")
        path = _backtrace(pred, seed)
        points = np.vstack([inlets[0].center, centres[path], outlet.center])
        r = np.concatenate([[radii[path[0]]], radii[path], [radii[path[-1]]]])
        polylines.append(_smooth_resample(points, r, step))
    # one query for every line (each point's nearest sample is its own): on the axis of a tube the nearest
    # wall sample is one of a whole ring, ~25 µs a point, so the query splits over the cores once, not per line
    radius = wall.result().query(np.concatenate(polylines), k=1, workers=-1)[0]
    return Centerlines.from_polylines(polylines, np.split(radius, np.cumsum([len(p) for p in polylines])[:-1]))


def point_normals(surface: Surface) -> np.ndarray:
    """Return the unit area-weighted point normals, pointing out of the closed surface."""
    tn = triangle_normals(surface.points, surface.triangles)
    if signed_volume(surface.points, surface.triangles) < 0:
        tn = -tn
    corners = surface.triangles.T.ravel()  # every first corner, then every second, every third: np.add.at's order
    n = np.stack([np.bincount(corners, weights=np.tile(tn[:, j], 3), minlength=surface.n_points) for j in range(3)],
                 axis=1)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(length > 0, length, 1.0)


def voronoi_graph(capped: Surface) -> tuple[np.ndarray, np.ndarray, sp.csr_matrix]:
    """Return (Voronoi vertices (v, 3), inscribed radii (v,), graph with weights |c_i − c_j| / mean r)."""
    origin = local_origin(capped.points)
    points = capped.points - origin
    normals = point_normals(capped)
    simplices, neighbours = delaunay(points)
    corner = _columns(points, simplices)
    centre, radius = _circumspheres(corner, lambda ill: points[simplices[ill]])
    inner = _inner_side(centre, corner, _columns(normals, simplices))
    del corner
    size = np.linalg.norm(np.ptp(points, axis=0))
    keep = inner.all(axis=1) & np.isfinite(radius) & (radius < size)
    index = np.full(len(simplices) + 1, -1)  # tet -> Voronoi vertex; the extra last entry maps neighbour -1 to -1
    index[np.flatnonzero(keep)] = np.arange(keep.sum())
    a = np.repeat(np.arange(keep.sum()), 4)
    b = index[neighbours[keep].ravel()]
    pair = b > a
    a, b = a[pair], b[pair]
    if not keep.any():
        raise MeshingError("no Delaunay sphere of the surface points lies inside the surface: the capped surface "
                           "must be closed and consistently oriented; check it with `vascfem info`")
    c, r = centre[keep] + origin, radius[keep]
    weight = lengths3(c[a] - c[b]) / (0.5 * (r[a] + r[b])) + 1e-12
    n = len(c)
    return c, r, sp.csr_matrix((weight, (a, b)), shape=(n, n))


def _columns(values: np.ndarray, simplices: np.ndarray) -> np.ndarray:
    """Return the (4, 3, t) view in which [k, j] is the contiguous row of coordinate j of corner k of every
    tetrahedron, gathered once (values (n, 3) per point)."""
    return values.T[:, simplices.T].transpose(1, 0, 2)


def _inner_side(centre: np.ndarray, corner: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Return (t, 4): whether each tetrahedron's circumcentre c lies on the inner side of the tangent plane of each
    of its corners x_v, (c − x_v)·n_v < 0 (False for a NaN centre); corner and normal as `_columns` gives them."""
    c = centre.T
    inner = np.empty((len(centre), 4), dtype=bool)
    with np.errstate(invalid="ignore"):
        for k in range(4):
            inner[:, k] = _dot3(*(c[j] - corner[k, j] for j in range(3)), *normal[k]) < 0
    return inner


def _dot3(x0, x1, x2, y0, y1, y2):
    """Return x·y from its components, summed as numpy's einsum sums three products ((p0 + p2) + p1): the bits of
    the (t, 3) einsum this replaced, from contiguous columns (twice as fast)."""
    return (x0 * y0 + x2 * y2) + x1 * y1


def circumspheres(tet_points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the circumcentres and circumradii of tetrahedra (t, 4, 3): in floating point, exactly for flat ones.

    c = a + (|u|²(v×w) + |v|²(w×u) + |w|²(u×v)) / (2 u·(v×w)) with u, v, w = b−a, c−a, d−a, in floating
    point; for a tetrahedron flatter than ILL_CONDITIONED (|u·(v×w)| < ILL_CONDITIONED · longest edge³), in exact
    arithmetic (`_exact_offsets`).
    """
    return _circumspheres(tet_points.transpose(1, 2, 0), lambda ill: tet_points[ill])


def _circumspheres(corner: np.ndarray, rows) -> tuple[np.ndarray, np.ndarray]:
    """`circumspheres` of the tetrahedra whose corners are `corner` (4, 3, t), `rows(ill)` their (k, 4, 3) corners:
    on contiguous coordinate rows, each operation as numpy's np.cross, einsum and row sums did it on (t, 3) rows (the
    same bits, in 0.6 of the time)."""
    u, v, w = (corner[k] - corner[0] for k in (1, 2, 3))
    vw, wu, uv = _cross(v, w), _cross(w, u), _cross(u, v)
    det = 2.0 * _dot3(*u, *vw)
    uu, vv, ww = (_squared(x) for x in (u, v, w))
    with np.errstate(divide="ignore", invalid="ignore"):
        offset = np.stack([(uu * vw[j] + vv * wu[j] + ww * uv[j]) / det for j in range(3)], axis=1)
    longest = np.maximum.reduce([uu, vv, ww, _squared(v - u), _squared(w - u), _squared(w - v)])
    ill = np.flatnonzero(0.5 * np.abs(det) < ILL_CONDITIONED * longest ** 1.5)
    offset[ill] = _exact_offsets(rows(ill))
    return corner[0].T + offset, lengths3(offset)


def _squared(x: np.ndarray) -> np.ndarray:
    """Return |x|² of the columns x (3, t), summed in order as a row sum of three squares is."""
    return (x[0] * x[0] + x[1] * x[1]) + x[2] * x[2]


def _exact_offsets(tet_points: np.ndarray) -> np.ndarray:
    """Return c − a of each tetrahedron (t, 4, 3) computed exactly from its floating-point corners and rounded once
    (NaN where the corners are exactly coplanar).

    Each coordinate is m·2^e (m an integer of 53 bits, `np.frexp`); times 2^−e_min of its tetrahedron the corners
    are integers, the formula of `circumspheres` is evaluated in Python's integers, and its one division,
    num / (det·2^−e_min), is Python's correctly rounded integer division.
    """
    mantissa, exponent = np.frexp(tet_points)
    exponent = exponent - 53
    low = exponent.min(axis=(1, 2))
    x = (mantissa * 2.0 ** 53).astype(np.int64).astype(object) << (exponent - low[:, None, None]).astype(object)
    u, v, w = (x[:, k] - x[:, 0] for k in (1, 2, 3))
    vw, wu, uv = (_cross(p.T, q.T).T for p, q in ((v, w), (w, u), (u, v)))
    det = 2 * (u * vw).sum(axis=1)
    num = (u * u).sum(axis=1)[:, None] * vw + (v * v).sum(axis=1)[:, None] * wu + (w * w).sum(axis=1)[:, None] * uv
    flat = det == 0
    below = np.array([1 << max(-int(k), 0) for k in low], dtype=object)  # 2^−e_min, and 2^e_min when e_min > 0
    above = np.array([1 << max(int(k), 0) for k in low], dtype=object)
    offset = (np.where(flat[:, None], 0, num * above[:, None]) / np.where(flat, 1, det * below)[:, None]).astype(float)
    offset[flat] = np.nan
    return offset.reshape(-1, 3)


def _cross(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Return the cross product of columns p, q (3, t) as np.cross computes it, p₁q₂ − p₂q₁, ... (also of object
    arrays of Python integers, which np.cross refuses)."""
    return np.stack([p[1] * q[2] - p[2] * q[1], p[2] * q[0] - p[0] * q[2], p[0] * q[1] - p[1] * q[0]])


def _seed(columns: np.ndarray, radii: np.ndarray, opening: Opening) -> int:
    """Return the Voronoi vertex of the largest sphere passing within SEED_GAP·R of the cap centre (`columns`: the
    vertices' coordinates (3, v))."""
    gap = np.sqrt(_squared(columns - opening.center[:, None])) - radii
    near = np.flatnonzero(gap <= SEED_GAP * opening.radius)
    if len(near) == 0:
        return int(np.argmin(gap))
    return int(near[np.argmax(radii[near])])


def _backtrace(pred: np.ndarray, target: int) -> np.ndarray:
    """Return the vertex path source -> target from Dijkstra's predecessor array."""
    path = [target]
    while pred[path[-1]] >= 0:
        path.append(pred[path[-1]])
    return np.array(path[::-1], dtype=np.int64)


def _resample(points: np.ndarray, u: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """Return the polyline `points` (parameter u, increasing) linearly interpolated at `samples`."""
    return np.stack([np.interp(samples, u, points[:, k]) for k in range(3)], axis=1)


def _radius_parameter(points: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Return u = ∫ ds / r along the polyline (trapezoidal)."""
    ds = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(ds * 0.5 * (1 / radius[:-1] + 1 / radius[1:]))])


def _smooth_resample(points: np.ndarray, radius: np.ndarray, step: float) -> np.ndarray:
    """Return the path smoothed by shrinking-window moving averages, resampled at `step` × local radius."""
    radius = np.maximum(radius, MIN_PATH_RADIUS * np.median(radius))
    u = _radius_parameter(points, radius)
    keep = np.concatenate([[True], np.diff(u) > 0])
    points, radius, u = points[keep], radius[keep], u[keep]
    n = max(int(np.ceil(u[-1] / DENSE_STEP)), 2) + 1
    samples = np.linspace(0.0, u[-1], n)
    dense = _resample(points, u, samples)
    dense_r = np.interp(samples, u, radius)
    for _ in range(SMOOTH_PASSES):
        dense, dense_r = _moving_average(dense), _moving_average(dense_r[:, None])[:, 0]
    u = _radius_parameter(dense, dense_r)
    n = max(int(np.ceil(u[-1] / step)), 1) + 1
    return _resample(dense, u, np.linspace(0.0, u[-1], n))


def _moving_average(values: np.ndarray) -> np.ndarray:
    """Return the mean over ±min(SMOOTH_HALF, i, n−1−i) neighbours at each row i (endpoints stay fixed)."""
    n = len(values)
    half = np.minimum(SMOOTH_HALF, np.minimum(np.arange(n), n - 1 - np.arange(n)))
    total = np.vstack([np.zeros((1, values.shape[1])), np.cumsum(values, axis=0)])
    i = np.arange(n)
    return (total[i + half + 1] - total[i - half]) / (2 * half + 1)[:, None]


def _wall_samples(capped: Surface) -> np.ndarray:
    """Return the wall's vertices, edge midpoints and triangle centroids (where the radii are measured)."""
    wall = capped.triangles[capped.ids == WALL_ID]
    if len(wall) == 0:
        raise BadInputError("the capped surface has no wall triangles (id 1); cannot measure vessel radii")
    p = capped.points
    return np.vstack([p[wall_points(capped)], p[triangle_edges(wall)].mean(axis=1), p[wall].mean(axis=1)])


WALL_TREE = {"leafsize": 64, "balanced_tree": False, "compact_nodes": False}
"""How the wall samples' k-d tree is built: sliding-midpoint splits, loose boxes and large leaves. The query points lie
on the axes, where a whole ring of samples is almost equidistant and the search visits every leaf near it: fewer,
larger leaves make the query 2.4 times faster and the build 2.3 times (cerebral_arteries: 240k samples, 3.8k
points, 0.33 -> 0.14 CPU s). The distances are the same (the nearest sample's, computed alike)."""


def _wall_tree(samples: np.ndarray) -> cKDTree:
    return cKDTree(samples, **WALL_TREE)


def points_inside(surface: Surface, points: np.ndarray) -> np.ndarray:
    """Return a bool per point: on the inner side of the tangent plane of its nearest surface vertex.

    (x − v)·n_v < 0 with v the nearest vertex and n_v its outward normal: exact away from sharp creases,
    and cheap (a KD-tree query); enough to tell centerlines that belong to a surface from ones that do not.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    nearest = cKDTree(surface.points).query(points, k=1, workers=-1)[1]
    return np.einsum("ij,ij->i", points - surface.points[nearest], point_normals(surface)[nearest]) < 0


def validate_centerlines(capped: Surface, cl: Centerlines, source: str = "the centerlines") -> None:
    """Raise BadInputError unless `cl` has lines, positive finite radii, the surface's scale, and lies inside it."""
    if cl.n_lines == 0 or all(len(line) < 2 for line in cl.lines):
        raise BadInputError(f"{source}: no polyline with two or more points")
    bad = ~(np.isfinite(cl.radius) & (cl.radius > 0))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise BadInputError(f"{source}: the radius is {cl.radius[k]} at centerline point {k} "
                            f"{np.round(cl.points[k], 4).tolist()} ({bad.sum()} such points); radii must be > 0")
    size_ratio = np.linalg.norm(np.ptp(cl.points, axis=0)) / np.linalg.norm(np.ptp(capped.points, axis=0))
    if not 0.1 < size_ratio < 10:
        raise BadInputError(f"{source}: their extent is {size_ratio:.3g} times the surface's; they are in other units: "
                            "scale them like the surface (--scale)")
    inside = points_inside(capped, cl.points)
    if inside.mean() < INSIDE_FRACTION:
        raise BadInputError(f"{source}: only {100 * inside.mean():.1f}% of the centerline points lie inside the "
                            f"surface (at least {100 * INSIDE_FRACTION:.0f}% must); check that they belong to this "
                            "surface and are in its units")
