"""The unique edges of a mixed mesh and the quadratic cells' edge nodes, without a table of edge instances.

Edge ids are the ranks of the (low, high) corner pairs in lexicographic order (as np.unique of the
pairs, axis 0). They come out of buckets by low corner: one pass counts the instances per low
corner, one puts each instance's high corner into its bucket, then each bucket (a few dozen
entries) is sorted and made unique in place; the buckets packed end to end are the edges' high
corners in id order, and an edge's id is the number of edges of the lower buckets plus its rank
in its own. The instance table (instances × 2 int64: 1.5 GB for cerebral_arteries at R_el 0.1)
and its sort are never made: the buckets hold one int32 per instance (int64 past 2^31 vertices)
until they are packed. Every pass
runs on every core (numba prange): the counting and filling ones split the cells between the
threads, each counting in its own row of counts and writing its own slots of each bucket (part p's
instances of a corner after those of the parts before it), so each reads only its share of the
cells and no two threads write the same counter. `edge_table` writes the edge table and the edge
midpoints in one pass over the packed buckets; `write_edge_nodes` copies a cell's corners and
writes its edge nodes in one pass over the cells.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from vascfem.base.jit import kernel
from vascfem.geometry.topology import index_dtype


class EdgeBuckets(NamedTuple):
    """The unique edges of a mesh grouped by their low corner, in id order."""

    first: np.ndarray
    """(nv + 1,) id of the first edge whose low corner is v; first[-1] the number of edges."""
    high: np.ndarray
    """(edges,) high corner of each edge: sorted within each low corner."""


def edge_buckets(blocks, nv: int, edges: dict) -> EdgeBuckets:
    """Return the EdgeBuckets of the cells of `blocks` (objects with .data (n, corners) and .type;
    `edges[type]` their (k, 2) corner pairs) over nv vertices."""
    tables = [(np.ascontiguousarray(b.data), np.ascontiguousarray(edges[b.type], dtype=np.int64)) for b in blocks]
    parts = numba.get_num_threads()
    instances = sum(len(data) * len(pairs) for data, pairs in tables)
    count = np.zeros((parts, nv), dtype=index_dtype(instances + 1))
    for data, pairs in tables:
        _count_low(data, pairs, count)
    fill = np.empty((parts, nv), dtype=np.int64)  # part p's instances of v go after those of the parts before it
    start = np.zeros(nv + 1, dtype=np.int64)
    np.cumsum(count.sum(axis=0, dtype=np.int64), out=start[1:])
    fill[0] = start[:-1]
    for p in range(1, parts):
        np.add(fill[p - 1], count[p - 1], out=fill[p])
    del count
    bucket = np.empty(int(start[-1]), dtype=index_dtype(nv))
    for data, pairs in tables:
        _fill_high(data, pairs, fill, bucket)
    del fill
    unique = np.empty(nv, dtype=np.int64)
    _sort_unique(start, bucket, unique)
    first = np.zeros(nv + 1, dtype=np.int64)
    np.cumsum(unique, out=first[1:])
    high = np.empty(int(first[-1]), dtype=bucket.dtype)
    _pack(start, first, bucket, high)
    return EdgeBuckets(first, high)


def edge_table(buckets: EdgeBuckets, x: np.ndarray, mid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Return ((edges, 2) (low, high) corners of every edge in id order, (edges, 3) their midpoints
    (x[low] + x[high]) / 2, the bits of `corner_sum` / 2; in `mid` if given), in one pass over the buckets."""
    pairs = np.empty((len(buckets.high), 2), dtype=buckets.high.dtype)
    if mid is None:
        mid = np.empty((len(buckets.high), x.shape[1]), dtype=x.dtype)
    _pairs_and_midpoints(buckets.first, buckets.high, np.ascontiguousarray(x), pairs, mid)
    return pairs, mid


def write_edge_nodes(data: np.ndarray, pairs: np.ndarray, buckets: EdgeBuckets, out: np.ndarray, base: int) -> None:
    """Write out[c, :n] = data[c] (its n corners) and out[c, n + k] = base + id of edge pairs[k] of cell c."""
    _lookup(np.ascontiguousarray(data), np.ascontiguousarray(pairs, dtype=np.int64), buckets.first, buckets.high,
            out, base)


@kernel(parallel=True)
def _count_low(data, pairs, count):
    parts, n = count.shape[0], data.shape[0]
    for part in numba.prange(parts):  # each thread counts the instances of its own cells, in its own row
        for c in range(part * n // parts, (part + 1) * n // parts):
            for k in range(pairs.shape[0]):
                count[part, min(data[c, pairs[k, 0]], data[c, pairs[k, 1]])] += 1


@kernel(parallel=True)
def _fill_high(data, pairs, fill, bucket):
    parts, n = fill.shape[0], data.shape[0]
    for part in numba.prange(parts):  # each thread fills its own slots (fill[part]) from its own cells
        for c in range(part * n // parts, (part + 1) * n // parts):
            for k in range(pairs.shape[0]):
                a, b = data[c, pairs[k, 0]], data[c, pairs[k, 1]]
                low = min(a, b)
                bucket[fill[part, low]] = max(a, b)
                fill[part, low] += 1


@kernel(parallel=True)
def _sort_unique(start, bucket, unique):
    for v in numba.prange(len(start) - 1):
        s, m = start[v], 0
        for i in range(start[v], start[v + 1]):  # insertion into the sorted, unique head bucket[s:s + m]
            key = bucket[i]
            j = m
            while j > 0 and bucket[s + j - 1] > key:
                j -= 1
            if j > 0 and bucket[s + j - 1] == key:
                continue
            for t in range(m, j, -1):
                bucket[s + t] = bucket[s + t - 1]
            bucket[s + j] = key
            m += 1
        unique[v] = m


@kernel(parallel=True)
def _pack(start, first, bucket, high):
    for v in numba.prange(len(first) - 1):
        for j in range(first[v + 1] - first[v]):
            high[first[v] + j] = bucket[start[v] + j]


@kernel(parallel=True)
def _pairs_and_midpoints(first, high, x, pairs, mid):
    for v in numba.prange(len(first) - 1):
        for e in range(first[v], first[v + 1]):
            h = high[e]
            pairs[e, 0], pairs[e, 1] = v, h
            for d in range(x.shape[1]):
                mid[e, d] = (x[v, d] + x[h, d]) / 2


@kernel(parallel=True)
def _lookup(data, pairs, first, high, out, base):
    column = data.shape[1]
    for c in numba.prange(data.shape[0]):
        for j in range(column):
            out[c, j] = data[c, j]
        for k in range(pairs.shape[0]):
            a, b = data[c, pairs[k, 0]], data[c, pairs[k, 1]]
            low, key = min(a, b), max(a, b)
            lo, hi = first[low], first[low + 1]
            while lo < hi:  # the bucket is sorted: binary search
                mid = (lo + hi) // 2
                if high[mid] < key:
                    lo = mid + 1
                else:
                    hi = mid
            out[c, column + k] = base + lo


@kernel(parallel=True)
def _corner_sum(x, corners, out):
    for i in numba.prange(corners.shape[0]):
        for d in range(x.shape[1]):
            total = x[corners[i, 0], d]
            for j in range(1, corners.shape[1]):
                total += x[corners[i, j], d]
            out[i, d] = total


def corner_sum(x: np.ndarray, corners: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Return x[c0] + x[c1] + ... per row of corners, summed left to right (the bits of
    x[corners].sum(axis=1), without its (n, k, 3) temporary, on every core), in `out` if given."""
    if out is None:
        out = np.empty((len(corners), x.shape[1]), dtype=x.dtype)
    _corner_sum(np.ascontiguousarray(x), np.ascontiguousarray(corners), out)
    return out
