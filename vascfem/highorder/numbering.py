"""The unique edges of a mixed mesh and the quadratic cells' edge nodes, without a table of edge instances.

Edge ids are the ranks of the (low, high) corner pairs in lexicographic order (as np.unique of the
pairs, axis 0). They come out of buckets by low corner: one pass counts the instances per low
corner, one puts each instance's high corner into its bucket, then each bucket (a few dozen
entries) is sorted and made unique in place; the buckets packed end to end are the edges' high
corners in id order, and an edge's id is the number of edges of the lower buckets plus its rank
in its own. The instance table (instances × 2 int64: 1.5 GB for cerebral_arteries at R_el 0.1)
and its sort are never made: the buckets hold one int32 per instance (int64 past 2^31 vertices)
until they are packed. Every pass
runs on every core (numba prange): the counting and filling ones split the low corners between
the threads (each reads all the cells and writes only its own buckets, so no two threads write
the same place).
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
    count = np.zeros(nv + 1, dtype=np.int64)
    for data, pairs in tables:
        _count_low(data, pairs, count, numba.get_num_threads())
    start = np.cumsum(count)  # start[v + 1] = instances with a low corner ≤ v; count[0] = 0
    bucket = np.empty(int(start[-1]), dtype=index_dtype(nv))
    fill = start[:-1].copy()
    for data, pairs in tables:
        _fill_high(data, pairs, fill, bucket, numba.get_num_threads())
    del fill
    unique = np.empty(nv, dtype=np.int64)
    _sort_unique(start, bucket, unique)
    first = np.zeros(nv + 1, dtype=np.int64)
    np.cumsum(unique, out=first[1:])
    high = np.empty(int(first[-1]), dtype=bucket.dtype)
    _pack(start, first, bucket, high)
    return EdgeBuckets(first, high)


def edge_pairs(buckets: EdgeBuckets) -> np.ndarray:
    """Return the (edges, 2) (low, high) corners of every edge, in id order."""
    nv = len(buckets.first) - 1
    out = np.empty((len(buckets.high), 2), dtype=buckets.high.dtype)
    out[:, 0] = np.repeat(np.arange(nv, dtype=out.dtype), np.diff(buckets.first))
    out[:, 1] = buckets.high
    return out


def write_edge_nodes(data: np.ndarray, pairs: np.ndarray, buckets: EdgeBuckets, out: np.ndarray, column: int,
                     base: int) -> None:
    """Write out[c, column + k] = base + id of edge pairs[k] of cell c (corners data[c])."""
    _lookup(np.ascontiguousarray(data), np.ascontiguousarray(pairs, dtype=np.int64), buckets.first, buckets.high,
            out, column, base)


@kernel(parallel=True)
def _count_low(data, pairs, count, parts):
    for part in numba.prange(parts):  # each thread reads every cell and counts its own low corners
        for c in range(data.shape[0]):
            for k in range(pairs.shape[0]):
                low = min(data[c, pairs[k, 0]], data[c, pairs[k, 1]])
                if low % parts == part:
                    count[low + 1] += 1


@kernel(parallel=True)
def _fill_high(data, pairs, fill, bucket, parts):
    for part in numba.prange(parts):  # each thread fills the buckets of its own low corners
        for c in range(data.shape[0]):
            for k in range(pairs.shape[0]):
                a, b = data[c, pairs[k, 0]], data[c, pairs[k, 1]]
                low = min(a, b)
                if low % parts == part:
                    bucket[fill[low]] = max(a, b)
                    fill[low] += 1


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
def _lookup(data, pairs, first, high, out, column, base):
    for c in numba.prange(data.shape[0]):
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
