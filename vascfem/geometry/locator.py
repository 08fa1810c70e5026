"""Closest points on a triangle surface: a uniform-grid candidate search, then exact point–triangle distances.

The search is exact, not approximate. Each triangle is binned into every cell of a uniform grid
(cell size h ≥ its bounding box, so at most 2 × 2 × 2 cells) that its bounding box overlaps; a
query visits the cells in shells of growing Chebyshev distance s around its own cell, skipping
cells farther than d, and stops when (s − 1)·h > d, where d is the best distance found: a triangle
closer than d has a point in a cell closer than d, where it is binned. With a good hint (a nearby
triangle, as when a point moved a little) d is small and one or two cells are searched. Queries
far from the surface (not settled within a few shells) take the candidates of a k-d tree instead:
the triangles with a centroid within |p − nearest centroid| + r, r ≥ max |vertex − centroid|.
Triangles are grouped into size classes (factor 4 in r) so that a few large triangles (e.g. cap
fans) do not coarsen the grid for the rest.
"""

from __future__ import annotations

from concurrent.futures import Future
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from vascfem.base.jit import kernel
from vascfem.geometry.parallel import in_background, run_ranges
from vascfem.geometry.topology import stable_order
from vascfem.model import Surface

SIZE_CLASS_FACTOR = 4.0
"""Ratio of the largest to the smallest triangle radius within one size class (beyond the 90th percentile)."""

CELLS_PER_TRIANGLE = 16.0
"""Upper bound on the number of grid cells per binned triangle (memory bound of a grid)."""

MAX_SHELL = 3
"""Grid shells searched before a query counts as far and goes to the k-d tree."""

MIN_SORTED = 4096
"""Fewest hinted queries that are sorted by their hints (a sort costs about what it saves at a few thousand)."""


@dataclass
class Closest:
    """The closest point on the surface for each query."""

    points: np.ndarray
    """(k, 3) closest points."""
    triangle: np.ndarray
    """(k,) index of the triangle they lie on."""
    bary: np.ndarray
    """(k, 3) barycentric coordinates in that triangle (sum 1, all ≥ 0)."""
    distance: np.ndarray
    """(k,) Euclidean distance from the query to the closest point."""


class Locator:
    """Exact closest-point queries on a fixed triangle surface, optionally restricted to one entity id."""

    def __init__(self, surface: Surface):
        self.surface = surface
        self._points = np.ascontiguousarray(surface.points, dtype=np.float64)
        self._triangles = np.ascontiguousarray(surface.triangles, dtype=np.int64)
        self._groups: dict[int | None, list[_SizeClass]] = {}
        self._plane = _planes(self._points, self._triangles)
        self._building: Future | None = None

    def prepare(self) -> None:
        """Start building the grids of every entity in a pool thread (`in_background`) while the caller goes on
        (numpy and a nogil kernel: little of it holds the GIL); the first search waits for them. The same
        grids as built on demand."""
        entities = [int(v) for v in np.unique(self.surface.ids)]
        self._building = in_background(lambda: {e: _size_classes(self._points, self._triangles, self._members(e))
                                                for e in entities})

    def closest(self, points: np.ndarray, ids: np.ndarray | None = None, hint: np.ndarray | None = None,
                by_entity: bool = False) -> Closest:
        """Return the closest surface point of each query (only triangles with id ids[i] for query i).

        by_entity (no ids): search the whole surface entity by entity, in the grids of the entity searches,
        instead of in one grid of all triangles (the same answers: each entity's closest (distance, lowest
        triangle id) improves the best so far; cheaper when those grids exist and good hints bound the
        search in the entities the queries are not on).

        hint: optional guess of the triangle per query (e.g. the answer of a previous query from a
        nearby point; −1 for none). It only speeds the search up; the answer is the same. Hinted queries
        are searched by entity id and then in the order of their hints (each answer depends on its query
        alone): each entity's queries are one slice, and queries near each other read the same grid cells,
        one after the other.
        """
        q = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(q)
        if ids is not None:
            ids = np.asarray(ids).reshape(-1)
            if len(ids) != n:
                raise ValueError(f"ids has {len(ids)} entries for {n} query points")
        order = None
        if hint is not None:
            hint = np.asarray(hint, dtype=np.int64).reshape(-1)
            if ids is not None:
                hint = np.where((hint >= 0) & (self.surface.ids[np.maximum(hint, 0)] == ids), hint, -1)
            if n >= MIN_SORTED:
                order = self._order(hint, ids)
                q, hint, ids = q.take(order, axis=0), hint.take(order), None if ids is None else ids.take(order)
        if order is None:
            d2, tri, bary = self._search(q, ids, hint, by_entity)
        else:
            found = self._search_sorted(q, ids, hint, by_entity)
            d2, tri, bary = (np.empty_like(a) for a in found)
            d2[order], tri[order], bary[order] = found
        closest = np.einsum("kj,kjd->kd", bary, self._corners(tri))
        return Closest(closest, tri, bary, np.sqrt(d2))

    def _corners(self, tri: np.ndarray) -> np.ndarray:
        """Return the (k, 3, 3) corner points of the triangles tri (`take`: about twice as fast as indexing)."""
        return self._points.take(self._triangles.take(tri, axis=0), axis=0)

    def _order(self, hint, ids) -> np.ndarray:
        """Return the stable order of the queries by (entity id, hint): each entity's queries one slice, its
        unhinted ones first, then by hint."""
        top = len(self._triangles) + 1  # hints -1..m-1
        if ids is None:
            return stable_order(hint + 1, top)
        ids = ids.astype(np.int64)
        if len(ids) and (ids.min() < 0 or ids.max() >= 2**20):
            ids = np.unique(ids, return_inverse=True)[1].reshape(-1)
        return stable_order(ids * top + hint + 1, (int(ids.max()) + 1) * top)

    def _search_sorted(self, q, ids, hint, by_entity=False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`_search` of queries in the order of `_order`: each entity's queries, and among them the hinted
        ones, are one slice, searched in place (the answers are `_search`'s, query by query)."""
        n = len(q)
        d2 = np.full(n, np.inf)
        tri = np.full(n, -1, dtype=np.int64)
        bary = np.zeros((n, 3))
        ptr = np.arange(n + 1, dtype=np.int64)
        if ids is None:
            bounds, values = [0, n], [None]
        else:
            first = np.flatnonzero(ids[1:] != ids[:-1]) + 1
            bounds, values = [0, *first.tolist(), n], [int(v) for v in ids[np.r_[0, first]]]
        for value, lo, hi in zip(values, bounds[:-1], bounds[1:]):
            seeded = lo + int(np.searchsorted(hint[lo:hi], 0))
            qs, cand = q[seeded:hi], hint[seeded:hi]
            sub = d2[seeded:hi], tri[seeded:hi], bary[seeded:hi]
            run_ranges(lambda a, b: _closest_on_candidates(qs[a:b], self._points, self._triangles, ptr[a:b + 1],
                                                           cand, *(x[a:b] for x in sub)), hi - seeded)
            for entity in self._entities(value, by_entity):
                self._query_into(entity, q[lo:hi], d2[lo:hi], tri[lo:hi], bary[lo:hi])
        return d2, tri, bary

    def _search(self, q, ids, hint, by_entity=False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (squared distance, triangle, barycentric coordinates) of the closest point of each query."""
        n = len(q)
        d2 = np.full(n, np.inf)
        tri = np.full(n, -1, dtype=np.int64)
        bary = np.zeros((n, 3))
        if hint is not None:
            seeded = np.flatnonzero(hint >= 0)
            sub = d2[seeded], tri[seeded], bary[seeded]
            qs, cand, ptr = q[seeded], hint[seeded], np.arange(len(seeded) + 1, dtype=np.int64)
            run_ranges(lambda lo, hi: _closest_on_candidates(qs[lo:hi], self._points, self._triangles, ptr[lo:hi + 1],
                                                             cand, *(a[lo:hi] for a in sub)), len(seeded))
            d2[seeded], tri[seeded], bary[seeded] = sub
        if ids is None:
            for entity in self._entities(None, by_entity):
                self._query_into(entity, q, d2, tri, bary)
        else:
            for value in np.unique(ids):
                sel = np.flatnonzero(ids == value)
                sub = d2[sel], tri[sel], bary[sel]
                self._query_into(int(value), q[sel], *sub)
                d2[sel], tri[sel], bary[sel] = sub
        return d2, tri, bary

    def _entities(self, value: int | None, by_entity: bool) -> list[int | None]:
        """Return the entities whose grids a search restricted to `value` (None: all triangles) visits."""
        if value is None and by_entity:
            return [int(v) for v in np.unique(self.surface.ids)]
        return [value]

    def interpolate(self, values: np.ndarray, closest: Closest) -> np.ndarray:
        """Return Σ_j bary_j · values[vertex_j] at each closest point (values per surface point)."""
        v = np.asarray(values).take(self._triangles.take(closest.triangle, axis=0), axis=0)
        return np.einsum("kj,kj...->k...", closest.bary, v)

    def _classes(self, entity: int | None) -> list["_SizeClass"]:
        """Return (building once) the size classes of the triangles with this id (all if None)."""
        if self._building is not None:
            built, self._building = self._building.result(), None
            self._groups.update(built)
        if entity not in self._groups:
            self._groups[entity] = _size_classes(self._points, self._triangles, self._members(entity))
        return self._groups[entity]

    def _members(self, entity: int | None) -> np.ndarray:
        """Return the triangles with this id (all if None); ValueError if there is none."""
        if entity is None:
            return np.arange(len(self._triangles))
        sel = np.flatnonzero(self.surface.ids == entity)
        if len(sel) == 0:
            raise ValueError(f"the surface has no triangle with entity id {entity}")
        return sel

    def _query_into(self, entity, q, best_d2, best_tri, best_bary) -> None:
        """Improve best_d2/best_tri/best_bary (one row per query of q, in place) to the closest triangle among
        those of `entity`."""
        for g in self._classes(entity):
            def grid(lo, hi, g=g):
                return _grid_closest(q[lo:hi], self._points, self._triangles, self._plane, g.entry_index,
                                     g.entry_centroid, g.entry_radii, g.start, g.origin, g.dims, g.h, MAX_SHELL,
                                     best_d2[lo:hi], best_tri[lo:hi], best_bary[lo:hi])

            far = np.flatnonzero(np.concatenate(run_ranges(grid, len(q))))
            if len(far):
                _far_queries(g, q[far], self._points, self._triangles, far, best_d2, best_tri, best_bary)


PLANE_TOLERANCE = 1e-12
"""Relative round-off allowed in a plane distance (`_planes`): a thousand times the float64 epsilon of the
coordinates, so that a plane never prunes a triangle that is as close as the best."""


def _planes(points, triangles) -> np.ndarray:
    """Return per triangle (n, n·a, thickness): its unit normal n, the offset of its plane and the largest
    |n·x − n·a| over its corners (0 but for round-off; the whole triangle when it has no normal: n = 0).

    For any point x of the triangle |p − x| ≥ |n·p − n·a| − thickness (n·x − n·a is affine, so over the
    triangle it is largest at a corner): a lower bound of the distance that is sharp for the triangles of a
    smooth surface around a point on it, where the bound by the centroid and radius is not.
    """
    a, b, c = (points[triangles[:, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    length = np.linalg.norm(n, axis=1)
    n = np.divide(n, length[:, None], out=np.zeros_like(n), where=length[:, None] > 0)
    offset = (n * a).sum(axis=1)
    thickness = np.max([np.abs((n * x).sum(axis=1) - offset) for x in (a, b, c)], axis=0)
    thickness = np.where(length > 0, thickness, np.inf)
    return np.ascontiguousarray(np.column_stack([n, offset, thickness]))


def _far_queries(g, q, points, triangles, rows, best_d2, best_tri, best_bary) -> None:
    """Settle queries far from the surface with a k-d tree: candidates within |p − nearest centroid| + r."""
    if g.tree is None:
        g.tree = cKDTree(g.centroid)
    near, _ = g.tree.query(q)
    bound = np.minimum(near, np.sqrt(best_d2[rows])) + g.radius
    lists = g.tree.query_ball_point(q, bound)
    counts = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
    ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    cand = g.index[np.concatenate(lists).astype(np.int64)]
    sub = best_d2[rows], best_tri[rows], best_bary[rows]
    _closest_on_candidates(q, points, triangles, ptr, cand, *sub)
    best_d2[rows], best_tri[rows], best_bary[rows] = sub


@dataclass
class _SizeClass:
    """Triangles of one size class binned into a uniform grid (CSR: cell c holds the entries
    start[c]:start[c+1], each a triangle id with its centroid and radius, stored in cell order so that
    a query reads them one after the other)."""

    index: np.ndarray
    centroid: np.ndarray
    """Per triangle of the class: its id and centroid (for the k-d tree)."""
    entry_index: np.ndarray
    entry_centroid: np.ndarray
    entry_radii: np.ndarray
    """Per entry: triangle id, centroid and max |vertex − centroid|."""
    start: np.ndarray
    origin: np.ndarray
    dims: np.ndarray
    h: float
    radius: float
    """Largest distance from a centroid to a vertex of its triangle."""
    tree: cKDTree | None = None
    """k-d tree over the centroids, built on the first far query."""


def _size_classes(points, triangles, sel) -> list[_SizeClass]:
    """Return the triangles `sel` grouped by r = max |vertex − centroid| (r ≤ r90, then classes ×4), gridded."""
    a, b, c = (points[triangles[sel, k]] for k in range(3))
    centroid = (a + b + c) / 3.0
    r = np.sqrt(np.maximum(np.maximum(((a - centroid) ** 2).sum(axis=1), ((b - centroid) ** 2).sum(axis=1)),
                           ((c - centroid) ** 2).sum(axis=1)))
    box_lo, box_hi = np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c)
    r90 = max(float(np.percentile(r, 90)), 1e-300)
    label = np.ceil(np.log(np.maximum(r, r90) / r90) / np.log(SIZE_CLASS_FACTOR) - 1e-12).astype(np.int64)
    classes = []
    for v in np.unique(label):
        k = label == v
        classes.append(_grid(sel[k], centroid[k], r[k] * (1 + 1e-9), box_lo[k], box_hi[k]))
    return classes


def _grid(index, centroid, radii, box_lo, box_hi) -> _SizeClass:
    """Return the grid of cell size h ≥ 2·max radius (≥ every bounding box; grown until within the cell
    budget) with each triangle in the ≤ 8 cells its bounding box overlaps."""
    radius = float(radii.max())
    lo = box_lo.min(axis=0)
    extent = np.maximum(box_hi.max(axis=0) - lo, 1e-300)
    h = max(2.0 * radius, float(extent.max()) * 1e-6)
    while True:
        dims = np.floor(extent / h).astype(np.int64) + 1
        if dims.prod() <= CELLS_PER_TRIANGLE * len(index) + 8:
            break
        h *= 1.25
    first = np.minimum(np.floor((box_lo - lo) / h).astype(np.int64), dims - 1)
    last = np.minimum(np.floor((box_hi - lo) / h).astype(np.int64), dims - 1)
    start, owner = _bin_boxes(first, last, dims)
    return _SizeClass(index, centroid, index[owner], np.ascontiguousarray(centroid[owner]), radii[owner],
                      start, lo, dims, h, radius)


@kernel(nogil=True)
def _bin_boxes(first, last, dims):
    """Return the CSR (start, owner) of the cells: box i is in every cell from first[i] to last[i]
    (a counting sort; owners in increasing order within a cell)."""
    cells = np.empty(27, np.int64)  # 8 suffice (h ≥ every box); 27 leaves room for round-off
    start = np.zeros(dims[0] * dims[1] * dims[2] + 1, np.int64)
    for i in range(len(first)):
        for k in range(_box_cells(first[i], last[i], dims, cells)):
            start[cells[k] + 1] += 1
    for c in range(1, len(start)):
        start[c] += start[c - 1]
    fill = start[:-1].copy()
    owner = np.empty(start[-1], np.int64)
    for i in range(len(first)):
        for k in range(_box_cells(first[i], last[i], dims, cells)):
            owner[fill[cells[k]]] = i
            fill[cells[k]] += 1
    return start, owner


@kernel()
def _box_cells(first, last, dims, out):
    """Fill out[:k] with the flat ids of the cells from first to last; return k."""
    k = 0
    for a in range(first[0], last[0] + 1):
        for b in range(first[1], last[1] + 1):
            for c in range(first[2], last[2] + 1):
                out[k] = (a * dims[1] + b) * dims[2] + c
                k += 1
    return k


@kernel()
def _dot(x0, x1, x2, y0, y1, y2):
    return x0 * y0 + x1 * y1 + x2 * y2


@kernel()
def _closest_on_triangle(p0, p1, p2, a0, a1, a2, b0, b1, b2, c0, c1, c2):
    """Return the barycentric coordinates (u, v, w) of the closest point to p on triangle abc (Ericson 5.1.5)."""
    ab0, ab1, ab2 = b0 - a0, b1 - a1, b2 - a2
    ac0, ac1, ac2 = c0 - a0, c1 - a1, c2 - a2
    ap0, ap1, ap2 = p0 - a0, p1 - a1, p2 - a2
    d1 = _dot(ab0, ab1, ab2, ap0, ap1, ap2)
    d2 = _dot(ac0, ac1, ac2, ap0, ap1, ap2)
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    bp0, bp1, bp2 = p0 - b0, p1 - b1, p2 - b2
    d3 = _dot(ab0, ab1, ab2, bp0, bp1, bp2)
    d4 = _dot(ac0, ac1, ac2, bp0, bp1, bp2)
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return 1.0 - v, v, 0.0
    cp0, cp1, cp2 = p0 - c0, p1 - c1, p2 - c2
    d5 = _dot(ab0, ab1, ab2, cp0, cp1, cp2)
    d6 = _dot(ac0, ac1, ac2, cp0, cp1, cp2)
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return 1.0 - w, 0.0, w
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return 0.0, 1.0 - w, w
    total = va + vb + vc
    if total <= 0.0:  # zero-area triangle: the closest of its vertices
        da = _dot(ap0, ap1, ap2, ap0, ap1, ap2)
        db = _dot(bp0, bp1, bp2, bp0, bp1, bp2)
        dc = _dot(cp0, cp1, cp2, cp0, cp1, cp2)
        if da <= db and da <= dc:
            return 1.0, 0.0, 0.0
        if db <= dc:
            return 0.0, 1.0, 0.0
        return 0.0, 0.0, 1.0
    v = vb / total
    w = vc / total
    return 1.0 - v - w, v, w


@kernel(nogil=True)
def _grid_closest(q, points, triangles, plane, index, centroid, radii, start, origin, dims, h, max_shell,
                  best_d2, best_tri, best_bary):
    """Update best_* in place with the closest triangle of the grid; return the queries not settled in max_shell.

    Cells are visited in shells around the query's cell; a cell is skipped when its box is farther
    than d, a triangle when |p − centroid| − r_t > d or when its plane is farther than d (`_planes`, less
    `PLANE_TOLERANCE` × the coordinates' size).
    """
    nx, ny, nz = dims[0], dims[1], dims[2]
    smax = min(max(nx, max(ny, nz)), max_shell)
    unresolved = np.zeros(len(q), np.bool_)
    c = np.empty(3, np.int64)
    tolerance = PLANE_TOLERANCE
    for i in range(len(q)):
        p = q[i]
        size = abs(p[0]) + abs(p[1]) + abs(p[2])
        for d in range(3):
            c[d] = min(max(int(np.floor((p[d] - origin[d]) / h)), 0), dims[d] - 1)
        for s in range(smax + 1):
            reach = np.sqrt(best_d2[i])
            if (s - 1) * h > reach:
                break
            for ci in range(max(c[0] - s, 0), min(c[0] + s, nx - 1) + 1):
                gx = _gap(p[0], origin[0] + ci * h, h)
                if gx > reach:
                    continue
                for cj in range(max(c[1] - s, 0), min(c[1] + s, ny - 1) + 1):
                    gy = _gap(p[1], origin[1] + cj * h, h)
                    if gx * gx + gy * gy > reach * reach:
                        continue
                    full = abs(ci - c[0]) == s or abs(cj - c[1]) == s
                    ck = max(c[2] - s, 0)
                    k_hi = min(c[2] + s, nz - 1)
                    while ck <= k_hi:
                        if not (full or abs(ck - c[2]) == s):
                            ck = max(ck + 1, c[2] + s)
                            continue
                        gz = _gap(p[2], origin[2] + ck * h, h)
                        cell = (ci * ny + cj) * nz + ck
                        ck += 1
                        if gx * gx + gy * gy + gz * gz > reach * reach:
                            continue
                        for j in range(start[cell], start[cell + 1]):
                            dx = p[0] - centroid[j, 0]
                            dy = p[1] - centroid[j, 1]
                            dz = p[2] - centroid[j, 2]
                            lower = np.sqrt(dx * dx + dy * dy + dz * dz) - radii[j]
                            if lower > 0.0 and lower * lower > best_d2[i]:
                                continue
                            t = index[j]
                            lower = (abs(plane[t, 0] * p[0] + plane[t, 1] * p[1] + plane[t, 2] * p[2] - plane[t, 3])
                                     - plane[t, 4] - tolerance * (abs(plane[t, 3]) + size))
                            if lower > 0.0 and lower * lower > best_d2[i]:
                                continue
                            _try_triangle(p, points, triangles, t, i, best_d2, best_tri, best_bary)
                        reach = np.sqrt(best_d2[i])
        unresolved[i] = smax * h <= np.sqrt(best_d2[i])
    return unresolved


@kernel(nogil=True)
def _closest_on_candidates(q, points, triangles, ptr, cand, best_d2, best_tri, best_bary):
    """Update best_* in place with the closest of the candidate triangles cand[ptr[i]:ptr[i+1]] of query i."""
    for i in range(len(q)):
        for j in range(ptr[i], ptr[i + 1]):
            _try_triangle(q[i], points, triangles, cand[j], i, best_d2, best_tri, best_bary)


@kernel()
def _gap(x, lo, h):
    """Return the distance from coordinate x to the interval [lo, lo + h]."""
    if x < lo:
        return lo - x
    if x > lo + h:
        return x - lo - h
    return 0.0


@kernel()
def _try_triangle(p, points, triangles, t, i, best_d2, best_tri, best_bary):
    """Replace the best answer of query i by triangle t if t is closer (ties: lower triangle id)."""
    ia, ib, ic = triangles[t, 0], triangles[t, 1], triangles[t, 2]
    a0, a1, a2 = points[ia, 0], points[ia, 1], points[ia, 2]
    b0, b1, b2 = points[ib, 0], points[ib, 1], points[ib, 2]
    c0, c1, c2 = points[ic, 0], points[ic, 1], points[ic, 2]
    u, v, w = _closest_on_triangle(p[0], p[1], p[2], a0, a1, a2, b0, b1, b2, c0, c1, c2)
    dx = u * a0 + v * b0 + w * c0 - p[0]
    dy = u * a1 + v * b1 + w * c1 - p[1]
    dz = u * a2 + v * b2 + w * c2 - p[2]
    d2 = dx * dx + dy * dy + dz * dz
    if d2 < best_d2[i] or (d2 == best_d2[i] and t < best_tri[i]):
        best_d2[i] = d2
        best_tri[i] = t
        best_bary[i, 0] = u
        best_bary[i, 1] = v
        best_bary[i, 2] = w
