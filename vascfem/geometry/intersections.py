"""Self-intersections of a triangle surface and first hits of rays on it, over a uniform grid of
the triangles' bounding boxes, in compiled kernels (numba, cached).

Self-intersections: candidate pairs from the grid, then sign-of-determinant segment/triangle tests.
Two non-coplanar triangles intersect exactly when an edge of one crosses the other (the ends of
their common segment lie on their edges). A crossing is counted only where the orientation
signs are strict, so triangles that merely touch at a shared vertex or edge do not count;
triangles sharing an edge are skipped, and coplanar (to 1e-9 of their size) pairs are not
crossings: coplanar overlaps are not detected.

Candidates: every triangle is entered in the grid cells its bounding box overlaps (cell = the 90th
percentile of the boxes' largest side, doubled until there are at most MAX_ENTRIES_PER_TRIANGLE
entries per triangle); two triangles are a candidate when their boxes overlap, and a pair is tested
once, in the cell holding the lower corner of the boxes' intersection. Every pair whose boxes
overlap is tested, so no crossing is missed.

Rays: each walks the grid cells it passes through in order (Amanatides–Woo) and tests the triangles
entered there (Möller–Trumbore), stopping at the first cell that starts behind its nearest hit.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from vascfem.base.jit import kernel
from vascfem.geometry.parallel import ranges, run_parts, run_ranges
from vascfem.geometry.topology import stable_order

PLANE_TOL = 1e-9
"""A vertex closer than this × the pair's size to the other triangle's plane counts as on it."""

MAX_ENTRIES_PER_TRIANGLE = 16
"""Grid cells per triangle on average at most (bounds the memory when a few triangles are huge)."""


class BoxGrid(NamedTuple):
    """Triangle bounding boxes entered in a uniform grid: entry e of triangle owner[e] lies in cell
    keys[e] = (x·ny + y)·nz + z (sorted), cells of side `cell` from `origin`, shape = (nx, ny, nz)."""

    lo: np.ndarray
    hi: np.ndarray
    keys: np.ndarray
    owner: np.ndarray
    shape: np.ndarray
    origin: np.ndarray
    cell: float


def box_grid(points: np.ndarray, triangles: np.ndarray) -> BoxGrid:
    """Return the grid of the triangles' bounding boxes (cell = the 90th percentile of the boxes'
    largest side, doubled until there are at most MAX_ENTRIES_PER_TRIANGLE entries per triangle).

    A triangle's entries are its boxes' cells (x, y, z) in x-, then y-, then z-order, the triangles in
    order: the entries sorted by key keep that order within a cell (a stable sort)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    triangles = np.ascontiguousarray(triangles, dtype=np.int64)
    lo, hi = np.empty((len(triangles), 3)), np.empty((len(triangles), 3))
    _boxes(points, triangles, lo, hi)
    origin = lo.min(axis=0)
    cell = max(float(np.quantile((hi - lo).max(axis=1), 0.9)), 1e-300)
    first, span = np.empty((len(triangles), 3), dtype=np.int64), np.empty((len(triangles), 3), dtype=np.int64)
    while _cell_spans(lo, hi, origin, cell, first, span) > MAX_ENTRIES_PER_TRIANGLE * len(triangles):
        cell *= 2.0
    shape = (first + span).max(axis=0)
    owner, keys = _entries(first, span, shape, int(span.prod(axis=1).sum()))
    order = stable_order(keys, int(shape.prod()))
    return BoxGrid(lo, hi, keys[order], owner[order], shape, origin, cell)


@kernel(nogil=True)
def _boxes(points, triangles, lo, hi):
    """Write each triangle's bounding box corners to lo and hi."""
    for t in range(len(triangles)):
        for d in range(3):
            a, b, c = points[triangles[t, 0], d], points[triangles[t, 1], d], points[triangles[t, 2], d]
            lo[t, d], hi[t, d] = min(a, b, c), max(a, b, c)


@kernel(nogil=True)
def _cell_spans(lo, hi, origin, cell, first, span) -> int:
    """Write each box's first cell and its count of cells per axis (cells of side `cell` from
    `origin`); return the number of (triangle, cell) entries."""
    total = 0
    for t in range(len(lo)):
        per = 1
        for d in range(3):
            first[t, d] = np.int64(np.floor((lo[t, d] - origin[d]) / cell))
            span[t, d] = np.int64(np.floor((hi[t, d] - origin[d]) / cell)) - first[t, d] + 1
            per *= span[t, d]
        total += per
    return total


@kernel(nogil=True)
def _entries(first, span, shape, count):
    """Return (owner, key) of the `count` entries: per triangle, the cells of its box in x-, y-, z-order,
    key = (x·ny + y)·nz + z."""
    owner, keys = np.empty(count, dtype=np.int64), np.empty(count, dtype=np.int64)
    e = 0
    for t in range(len(first)):
        for x in range(first[t, 0], first[t, 0] + span[t, 0]):
            for y in range(first[t, 1], first[t, 1] + span[t, 1]):
                for z in range(first[t, 2], first[t, 2] + span[t, 2]):
                    owner[e], keys[e] = t, (x * shape[1] + y) * shape[2] + z
                    e += 1
    return owner, keys


def self_intersections(surface) -> np.ndarray:
    """Return the (k, 2) ids (i < j) of triangle pairs that cross each other, sorted by (i, j)."""
    points = np.ascontiguousarray(surface.points, dtype=np.float64)
    triangles = np.ascontiguousarray(surface.triangles, dtype=np.int64)
    if len(triangles) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    grid = box_grid(points, triangles)
    keys = grid.keys
    starts = [int(np.searchsorted(keys, keys[lo])) for lo, _ in ranges(len(keys))[1:]]  # at a cell's first entry
    bounds = [0] + starts + [len(keys)]

    def part(lo, hi):  # the pairs of the cells of entries lo..hi
        sub = grid._replace(keys=keys[lo:hi], owner=grid.owner[lo:hi])
        hits = np.empty((len(triangles), 2), dtype=np.int64)
        found = _crossing_pairs(points, triangles, *sub, hits)
        if found > len(hits):  # more crossings than triangles: run again with room for all
            hits = np.empty((found, 2), dtype=np.int64)
            _crossing_pairs(points, triangles, *sub, hits)
        return hits[:found]

    hits = np.concatenate(run_parts(part, list(zip(bounds[:-1], bounds[1:]))))
    return hits[np.lexsort(hits.T[::-1])]


def first_hits(points: np.ndarray, triangles: np.ndarray, origins: np.ndarray, directions: np.ndarray,
               skip: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Return per ray o + t·d (t > 0, d unit) the t of its first hit within `length` of a triangle
    not incident to vertex skip[r], inf when none (Möller–Trumbore on the triangles of the grid
    cells the ray passes through, in order, stopping at the first cell behind a hit)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    triangles = np.ascontiguousarray(triangles, dtype=np.int64)
    out = np.full(len(origins), np.inf)
    if len(triangles):
        grid = box_grid(points, triangles)
        o, d = np.ascontiguousarray(origins, dtype=np.float64), np.ascontiguousarray(directions, dtype=np.float64)
        skip = np.ascontiguousarray(skip, dtype=np.int64)
        length = np.broadcast_to(np.asarray(length, dtype=np.float64), (len(origins),)).copy()
        run_ranges(lambda lo, hi: _first_hits(points, triangles, *grid, o[lo:hi], d[lo:hi], skip[lo:hi], length[lo:hi],
                                              out[lo:hi]), len(origins))
    return out


@kernel(nogil=True)
def _crossing_pairs(points, triangles, lo, hi, keys, owner, shape, origin, cell, out):
    """Return the number of crossing pairs (i < j) among triangles entered in the same grid cell,
    the first len(out) of them written to out; keys: the sorted cell keys (x·ny + y)·nz + z of the
    entries, owner: their triangles, shape: (nx, ny, nz)."""
    found = 0
    start = 0
    count = len(keys)
    while start < count:
        stop = start
        key = keys[start]
        while stop < count and keys[stop] == key:
            stop += 1
        cz = key % shape[2]
        cy = (key // shape[2]) % shape[1]
        cx = key // (shape[1] * shape[2])
        for a in range(start, stop):
            for b in range(a + 1, stop):
                i, j = owner[a], owner[b]
                if i > j:
                    i, j = j, i
                if not _boxes_meet_here(lo, hi, i, j, origin, cell, cx, cy, cz):
                    continue
                if _pair_crosses(points, triangles[i], triangles[j]):
                    if found < len(out):
                        out[found, 0], out[found, 1] = i, j
                    found += 1
        start = stop
    return found


@kernel(nogil=True)
def _first_hits(points, triangles, lo, hi, keys, owner, shape, origin, cell, o, d, skip, length, out):
    """Write to out[r] the first hit of ray r (see first_hits), walking the grid cells along it
    (Amanatides–Woo) and testing the triangles entered in each."""
    c = np.empty(3, dtype=np.int64)
    step = np.empty(3, dtype=np.int64)
    t_next = np.empty(3)
    t_delta = np.empty(3)
    for r in range(len(o)):
        for a in range(3):
            x = (o[r, a] - origin[a]) / cell
            c[a] = np.int64(np.floor(x))
            if d[r, a] > 0:
                step[a], t_next[a], t_delta[a] = 1, (c[a] + 1 - x) * cell / d[r, a], cell / d[r, a]
            elif d[r, a] < 0:
                step[a], t_next[a], t_delta[a] = -1, (x - c[a]) * cell / -d[r, a], cell / -d[r, a]
            else:
                step[a], t_next[a], t_delta[a] = 0, np.inf, np.inf
        best = np.inf
        t_enter = 0.0
        while t_enter <= length[r] and t_enter < best:
            if 0 <= c[0] < shape[0] and 0 <= c[1] < shape[1] and 0 <= c[2] < shape[2]:
                key = (c[0] * shape[1] + c[1]) * shape[2] + c[2]
                for e in range(np.searchsorted(keys, key), np.searchsorted(keys, key, side="right")):
                    tri = triangles[owner[e]]
                    if tri[0] == skip[r] or tri[1] == skip[r] or tri[2] == skip[r]:
                        continue
                    best = min(best, _ray_triangle(o[r], d[r], points[tri[0]], points[tri[1]], points[tri[2]]))
            a = 0 if t_next[0] <= min(t_next[1], t_next[2]) else (1 if t_next[1] <= t_next[2] else 2)
            t_enter = t_next[a]
            t_next[a] += t_delta[a]
            c[a] += step[a]
        out[r] = best if best <= length[r] else np.inf


@kernel()
def _ray_triangle(o, d, a, b, c) -> float:
    """Return the parameter t > 0 where o + t·d meets triangle abc, inf when it does not (Möller–
    Trumbore; a ray closer to parallel than |det| ≤ 1e-9 |b - a||c - a| counts as missing)."""
    e1 = (b[0] - a[0], b[1] - a[1], b[2] - a[2])
    e2 = (c[0] - a[0], c[1] - a[1], c[2] - a[2])
    pv = (d[1] * e2[2] - d[2] * e2[1], d[2] * e2[0] - d[0] * e2[2], d[0] * e2[1] - d[1] * e2[0])
    det = e1[0] * pv[0] + e1[1] * pv[1] + e1[2] * pv[2]
    scale = np.sqrt(e1[0] ** 2 + e1[1] ** 2 + e1[2] ** 2) * np.sqrt(e2[0] ** 2 + e2[1] ** 2 + e2[2] ** 2)
    if not abs(det) > 1e-9 * scale:
        return np.inf
    inv = 1.0 / det
    tv = (o[0] - a[0], o[1] - a[1], o[2] - a[2])
    u = (tv[0] * pv[0] + tv[1] * pv[1] + tv[2] * pv[2]) * inv
    qv = (tv[1] * e1[2] - tv[2] * e1[1], tv[2] * e1[0] - tv[0] * e1[2], tv[0] * e1[1] - tv[1] * e1[0])
    v = (d[0] * qv[0] + d[1] * qv[1] + d[2] * qv[2]) * inv
    t = (e2[0] * qv[0] + e2[1] * qv[1] + e2[2] * qv[2]) * inv
    if u >= 0 and v >= 0 and u + v <= 1 and t > 0:
        return t
    return np.inf


@kernel()
def _boxes_meet_here(lo, hi, i, j, origin, cell, cx, cy, cz):
    """Return whether the boxes of i and j overlap and the lower corner of their intersection lies
    in cell (cx, cy, cz) (so a pair sharing several cells is tested once)."""
    c = (cx, cy, cz)
    for d in range(3):
        low = max(lo[i, d], lo[j, d])
        if low > min(hi[i, d], hi[j, d]):
            return False
        if np.int64(np.floor((low - origin[d]) / cell)) != c[d]:
            return False
    return True


@kernel()
def _orient(a, b, c, d) -> float:
    """Return sign of det[b - a, c - a, d - a] (6 × the signed volume of the tetrahedron abcd)."""
    u0, u1, u2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    v0, v1, v2 = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    w0, w1, w2 = d[0] - a[0], d[1] - a[1], d[2] - a[2]
    return np.sign((u1 * v2 - u2 * v1) * w0 + (u2 * v0 - u0 * v2) * w1 + (u0 * v1 - u1 * v0) * w2)


@kernel()
def _segment_crosses(p, q, a, b, c) -> bool:
    """Return whether segment pq crosses triangle abc strictly (ends on opposite sides, inside)."""
    if _orient(a, b, c, p) * _orient(a, b, c, q) >= 0:
        return False
    s1, s2, s3 = _orient(p, q, a, b), _orient(p, q, b, c), _orient(p, q, c, a)
    return s1 != 0 and s1 == s2 and s2 == s3


@kernel()
def _pair_crosses(points, ia, ib) -> bool:
    """Return whether an edge of either triangle (vertex ids ia, ib) crosses the other.

    Triangles sharing an edge never cross. A vertex the two triangles share counts as exactly on the
    other's plane, and edges through it are not tested (a crossing beyond a shared vertex ends on an
    opposite edge), so rounding cannot turn a shared corner into a crossing. A triangle on one side
    of the other's plane (touching it at most) rules the pair out first.
    """
    shared_a = shared_b = n_shared = 0
    for r in range(3):
        for s in range(3):
            if ia[r] == ib[s]:
                shared_a |= 1 << r
                shared_b |= 1 << s
                n_shared += 1
    if n_shared >= 2:
        return False
    size = 0.0
    for d in range(3):
        a, b, c = points[ia[0], d], points[ia[1], d], points[ia[2], d]
        size = max(size, max(a, b, c) - min(a, b, c))
        a, b, c = points[ib[0], d], points[ib[1], d], points[ib[2], d]
        size = max(size, max(a, b, c) - min(a, b, c))
    if not (_straddles(points, ia, ib, shared_b, size) and _straddles(points, ib, ia, shared_a, size)):
        return False
    return _edge_crosses(points, ia, shared_a, ib) or _edge_crosses(points, ib, shared_b, ia)


@kernel()
def _straddles(points, u, v, v_shared, size) -> bool:
    """Return whether the vertices of v not shared with u (bits of v_shared) lie strictly on both
    sides of u's plane (closer than PLANE_TOL × size counts as on it)."""
    p0, p1, p2 = points[u[0]], points[u[1]], points[u[2]]
    e1 = (p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2])
    e2 = (p2[0] - p0[0], p2[1] - p0[1], p2[2] - p0[2])
    n0, n1, n2 = e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]
    norm = max(np.sqrt(n0 * n0 + n1 * n1 + n2 * n2), 1e-300)
    above = below = False
    for k in range(3):
        if v_shared >> k & 1:
            continue
        q = points[v[k]]
        dist = ((q[0] - p0[0]) * n0 + (q[1] - p0[1]) * n1 + (q[2] - p0[2]) * n2) / norm
        if abs(dist) >= PLANE_TOL * size:
            above |= dist > 0
            below |= dist < 0
    return above and below


@kernel()
def _edge_crosses(points, u, u_shared, v) -> bool:
    """Return whether an edge of u through no shared vertex (bits of u_shared) crosses v."""
    for k in range(3):
        m = (k + 1) % 3
        if (u_shared >> k & 1) or (u_shared >> m & 1):
            continue
        if _segment_crosses(points[u[k]], points[u[m]], points[v[0]], points[v[1]], points[v[2]]):
            return True
    return False
