"""The unique edges of a mixed mesh and the quadratic cells' edge nodes, without a table of edge instances.

Edge ids are the ranks of the (low, high) corner pairs in lexicographic order (as np.unique of the
pairs, axis 0). They come out of buckets by low corner: one pass counts the instances per low
corner, one puts each instance's high corner into its bucket, then each bucket (a few dozen
entries) is made unique through a small hash table (its distinct high corners, counted in one pass
and insertion-sorted in the next: O(instances + Σ distinct²) with the table in L1, where sorting
every instance and searching its rank cost 2.5× the CPU); the buckets packed end to end are the
edges' high corners in id order, and an edge's id is the number of edges of the lower buckets plus
its rank in its own. The instance table (instances × 2 int64: 1.5 GB for cerebral_arteries at R_el 0.1)
and its sort are never made: the buckets hold one int32 per instance (int64 past 2^31 vertices)
until they are packed. Every pass
runs on every core (numba prange): the counting and filling ones split the cells between the
threads, each counting in its own row of counts and writing its own slots of each bucket (part p's
instances of a corner after those of the parts before it), so each reads only its share of the
cells and no two threads write the same counter. The fill also writes each instance's bucket slot
into its cell's edge-node column; the ranking pass (bucket by bucket, in memory order) turns every
slot into its edge's id, so that a cell's edge nodes are one independent read per instance (no
search in a far bucket). `edge_table` writes the edge table and the edge midpoints in one pass
over the packed buckets.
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


def number_edges(blocks, nv: int, edges: dict, outs) -> EdgeBuckets:
    """Return the EdgeBuckets of the cells of `blocks` (objects with .data (n, corners) and .type;
    `edges[type]` their (k, 2) corner pairs) over nv vertices, and write each block's quadratic
    connectivity: outs[i][c, :n] = its corners, outs[i][c, n + k] = nv + id of its edge k.

    Each `outs[i]` is (len(blocks[i].data), ≥ n + k) of an integer type that holds nv + the number of
    edge instances (the instances' bucket slots pass through it)."""
    tables = [(np.ascontiguousarray(b.data), np.ascontiguousarray(edges[b.type], dtype=np.int64)) for b in blocks]
    parts = numba.get_num_threads()
    instances = sum(len(data) * len(pairs) for data, pairs in tables)
    count = np.zeros((parts, nv), dtype=index_dtype(instances + 1))
    for data, pairs in tables:
        _count_low(data, pairs, count)
    fill = np.empty((parts, nv), dtype=count.dtype)  # part p's instances of v go after those of the parts before it
    start = np.zeros(nv + 1, dtype=np.int64)
    np.cumsum(count.sum(axis=0, dtype=np.int64), out=start[1:])
    fill[0] = start[:-1]
    for p in range(1, parts):
        np.add(fill[p - 1], count[p - 1], out=fill[p])
    del count
    bucket = np.empty(instances, dtype=index_dtype(max(nv, instances)))
    for (data, pairs), out in zip(tables, outs):
        _fill_high(data, pairs, fill, bucket, out)
    del fill
    chunks = np.linspace(0, nv, min(nv, 64 * parts) + 1).astype(np.int64)
    size = 1 << int(2 * np.diff(start).max(initial=0)).bit_length()  # tables at most half full
    unique = np.empty(nv, dtype=np.int64)
    _count_unique(start, bucket, chunks, size, unique)
    first = np.zeros(nv + 1, dtype=np.int64)
    np.cumsum(unique, out=first[1:])
    high = np.empty(int(first[-1]), dtype=index_dtype(nv))
    _rank(start, first, bucket, chunks, size, high)
    for (data, pairs), out in zip(tables, outs):
        _edge_nodes(out, data.shape[1], len(pairs), bucket, nv)
    return EdgeBuckets(first, high)


def edge_table(buckets: EdgeBuckets, x: np.ndarray, mid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Return ((edges, 2) (low, high) corners of every edge in id order, (edges, 3) their midpoints
    (x[low] + x[high]) / 2, the bits of `corner_sum` / 2; in `mid` if given), in one pass over the buckets."""
    pairs = np.empty((len(buckets.high), 2), dtype=buckets.high.dtype)
    if mid is None:
        mid = np.empty((len(buckets.high), x.shape[1]), dtype=x.dtype)
    _pairs_and_midpoints(buckets.first, buckets.high, np.ascontiguousarray(x), pairs, mid)
    return pairs, mid


@kernel(parallel=True)
def _count_low(data, pairs, count):
    parts, n = count.shape[0], data.shape[0]
    for part in numba.prange(parts):  # each thread counts the instances of its own cells, in its own row
        for c in range(part * n // parts, (part + 1) * n // parts):
            for k in range(pairs.shape[0]):
                count[part, min(data[c, pairs[k, 0]], data[c, pairs[k, 1]])] += 1


@kernel(parallel=True)
def _fill_high(data, pairs, fill, bucket, out):
    parts, n, nc = fill.shape[0], data.shape[0], data.shape[1]
    for part in numba.prange(parts):  # each thread fills its own slots (fill[part]) from its own cells
        for c in range(part * n // parts, (part + 1) * n // parts):
            for j in range(nc):
                out[c, j] = data[c, j]
            for k in range(pairs.shape[0]):
                a, b = data[c, pairs[k, 0]], data[c, pairs[k, 1]]
                low = min(a, b)
                slot = fill[part, low]
                bucket[slot] = max(a, b)
                out[c, nc + k] = slot  # the instance's slot, until _edge_nodes reads its edge id there
                fill[part, low] += 1


@kernel(inline="always")
def _probe(keys, owner, key, v):
    """Return the slot of key in bucket v's open-addressing table (keys, owner: a power of two long,
    slot i taken by this bucket when owner[i] == v, so a table serves all the buckets of a chunk
    uncleared), or the free slot where it goes (linear probing from a multiplicative hash)."""
    mask = len(keys) - 1
    i = (key * 2654435761) & mask
    while owner[i] == v and keys[i] != key:
        i = (i + 1) & mask
    return i


@kernel(parallel=True)
def _count_unique(start, bucket, chunks, size, unique):
    for chunk in numba.prange(len(chunks) - 1):
        keys, owner = np.empty(size, dtype=bucket.dtype), np.full(size, -1, dtype=np.int64)
        for v in range(chunks[chunk], chunks[chunk + 1]):
            m = 0
            for i in range(start[v], start[v + 1]):
                s = _probe(keys, owner, bucket[i], v)
                if owner[s] != v:
                    owner[s], keys[s] = v, bucket[i]
                    m += 1
            unique[v] = m


@kernel(parallel=True)
def _rank(start, first, bucket, chunks, size, high):
    """Pack each bucket's sorted unique high corners into high, and turn every slot of the bucket
    into the id of its edge: first[v] + the rank of its high corner (kept in the table's `rank`)."""
    for chunk in numba.prange(len(chunks) - 1):
        keys, owner = np.empty(size, dtype=bucket.dtype), np.full(size, -1, dtype=np.int64)
        rank = np.empty(size, dtype=np.int64)
        for v in range(chunks[chunk], chunks[chunk + 1]):
            base, m = first[v], 0
            for i in range(start[v], start[v + 1]):
                key = bucket[i]
                s = _probe(keys, owner, key, v)
                if owner[s] != v:  # a new high corner: insert it into the sorted run high[base:base + m]
                    owner[s], keys[s] = v, key
                    j = m
                    while j > 0 and high[base + j - 1] > key:
                        high[base + j] = high[base + j - 1]
                        j -= 1
                    high[base + j] = key
                    m += 1
            for j in range(m):
                rank[_probe(keys, owner, high[base + j], v)] = j
            for i in range(start[v], start[v + 1]):
                bucket[i] = base + rank[_probe(keys, owner, bucket[i], v)]


@kernel(parallel=True)
def _edge_nodes(out, column, n, ids, base):
    for c in numba.prange(out.shape[0]):
        for k in range(column, column + n):
            out[c, k] = base + ids[out[c, k]]


@kernel(parallel=True)
def _pairs_and_midpoints(first, high, x, pairs, mid):
    for v in numba.prange(len(first) - 1):
        for e in range(first[v], first[v + 1]):
            h = high[e]
            pairs[e, 0], pairs[e, 1] = v, h
            for d in range(x.shape[1]):
                mid[e, d] = (x[v, d] + x[h, d]) / 2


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


def corner_mean(x: np.ndarray, corners: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Return the mean of x over each row of corners (as x[corners].mean(axis=1)), in `out` if given."""
    total = corner_sum(x, corners, out)
    total /= corners.shape[1]
    return total
