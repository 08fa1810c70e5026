"""Edge tables and connectivity of triangle surfaces, as array operations."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from vascfem.geometry.frame import local_origin
from vascfem.base.jit import kernel


def index_dtype(n: int) -> type:
    """Return the integer type for indices below n: int32 when it fits (half the memory), else int64."""
    return np.int32 if n < 2 ** 31 else np.int64


@kernel()
def stable_order(keys, top):
    """Return the stable sorting order of integer keys 0 <= key < top (np.argsort(keys, kind="stable")):
    a least significant digit radix sort in as few passes of at most 20 bits as top needs (a single
    counting sort up to 2^20)."""
    bits = 1
    while (1 << bits) < top:
        bits += 1
    passes = (bits + 19) // 20
    width = (bits + passes - 1) // passes
    mask = (1 << width) - 1
    order = np.arange(len(keys))
    spare = np.empty_like(order)
    start = np.empty((1 << width) + 1, np.int64)
    for p in range(passes):
        shift = p * width
        start[:] = 0
        for i in range(len(keys)):
            start[((keys[order[i]] >> shift) & mask) + 1] += 1
        for d in range(1 << width):
            start[d + 1] += start[d]
        for i in range(len(keys)):
            digit = (keys[order[i]] >> shift) & mask
            spare[start[digit]] = order[i]
            start[digit] += 1
        order, spare = spare, order
    return order


def triangle_edges(triangles: np.ndarray) -> np.ndarray:
    """Return the directed half-edges (3m, 2): row 3t+k is edge (v_k, v_{k+1}) of triangle t."""
    t = np.asarray(triangles)
    return np.stack([t, np.roll(t, -1, axis=1)], axis=2).reshape(-1, 2)


def unique_edges(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (edges (e, 2) with e[:,0] < e[:,1], inverse (3m,) mapping half-edge -> edge)."""
    half = np.sort(triangle_edges(triangles), axis=1).astype(np.int64)
    n = int(half.max()) + 1 if len(half) else 1
    key, inverse = np.unique(half[:, 0] * n + half[:, 1], return_inverse=True)  # same order as axis=0
    return np.stack([key // n, key % n], axis=1), inverse.ravel()


def edge_valence(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (edges, inverse, count): how many triangles share each unique edge."""
    edges, inverse = unique_edges(triangles)
    return edges, inverse, np.bincount(inverse, minlength=len(edges))


def boundary_edges(triangles: np.ndarray) -> np.ndarray:
    """Return the directed boundary half-edges (b, 2), oriented as in their triangle."""
    _, inverse, count = edge_valence(triangles)
    return triangle_edges(triangles)[count[inverse] == 1]


def boundary_loops(triangles: np.ndarray) -> list[np.ndarray]:
    """Return each boundary loop as an ordered array of vertex ids (following triangle winding).

    Assumes a manifold boundary (every boundary vertex has one outgoing boundary edge).
    """
    return half_edge_loops(boundary_edges(triangles))


def half_edge_loops(half: np.ndarray) -> list[np.ndarray]:
    """Return the loops that the directed boundary half-edges `half` (b, 2) form (`boundary_loops`)."""
    if len(half) == 0:
        return []
    nxt = dict(zip(half[:, 0].tolist(), half[:, 1].tolist()))
    loops, seen = [], set()
    for start in half[:, 0].tolist():
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        loops.append(np.array(loop, dtype=np.int64))
    return loops


def triangle_adjacency(triangles: np.ndarray, inverse: np.ndarray | None = None) -> sp.csr_matrix:
    """Return the sparse (m, m) matrix linking triangles that share an edge (`inverse`: unique_edges' second
    array, when the caller has it)."""
    m = len(triangles)
    inverse = unique_edges(triangles)[1] if inverse is None else inverse
    tri = np.repeat(np.arange(m), 3)
    inc = sp.csr_matrix((np.ones(3 * m), (tri, inverse)), shape=(m, inverse.max() + 1 if m else 0))
    adj = (inc @ inc.T).tocsr()
    adj.setdiag(0)
    adj.eliminate_zeros()
    return adj


def point_adjacency(triangles: np.ndarray, n_points: int, edges: np.ndarray | None = None) -> sp.csr_matrix:
    """Return the symmetric sparse (n, n) matrix linking the points joined by an edge (`edges`: unique_edges'
    first array, when the caller has it)."""
    edges = unique_edges(triangles)[0] if edges is None else edges
    ones = np.ones(2 * len(edges))
    return sp.csr_matrix((ones, (np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]])),
                         shape=(n_points, n_points))


def neighbours(adjacency: sp.csr_matrix, ids: np.ndarray) -> np.ndarray:
    """Return the column indices of the rows `ids` of a CSR matrix (with repeats): the points joined to `ids`."""
    ids = np.asarray(ids, dtype=np.int64)
    start = adjacency.indptr[ids]
    count = adjacency.indptr[ids + 1] - start
    offset = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    return adjacency.indices[np.repeat(start, count) + offset]


def flood(adjacency: sp.csr_matrix, seeds: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """Return the bool mask of the `allowed` points reachable from the allowed `seeds` through allowed points
    (a compiled depth-first walk: the work grows with the region, not with the mesh)."""
    return _flood(adjacency.indptr, adjacency.indices, np.asarray(seeds, dtype=np.int64).reshape(-1),
                  np.asarray(allowed, dtype=np.bool_))


@kernel()
def _flood(indptr, indices, seeds, allowed):
    """Return the mask of the `allowed` nodes of the CSR graph (indptr, indices) reachable from `seeds`."""
    reached = np.zeros(len(allowed), np.bool_)
    stack = np.empty(len(allowed), np.int64)
    top = 0
    for v in seeds:
        if allowed[v] and not reached[v]:
            reached[v] = True
            stack[top] = v
            top += 1
    while top:
        top -= 1
        v = stack[top]
        for j in range(indptr[v], indptr[v + 1]):
            w = indices[j]
            if allowed[w] and not reached[w]:
                reached[w] = True
                stack[top] = w
                top += 1
    return reached


def triangle_components(triangles: np.ndarray, inverse: np.ndarray | None = None) -> tuple[int, np.ndarray]:
    """Return (number of edge-connected components, component label per triangle) (`inverse` as for
    `triangle_adjacency`)."""
    if len(triangles) == 0:
        return 0, np.zeros(0, dtype=np.int64)
    return connected_components(triangle_adjacency(triangles, inverse), directed=False)


def vertex_valence(triangles: np.ndarray, n_points: int) -> np.ndarray:
    """Return the number of edges at each vertex."""
    edges, _ = unique_edges(triangles)
    return np.bincount(edges.ravel(), minlength=n_points)


def umbrella_operator(triangles: np.ndarray, n_points: int, free: np.ndarray) -> sp.csr_matrix:
    """Return U = W − I on the `free` rows (zero rows elsewhere), W the mean over each vertex's edge neighbours."""
    edges, _ = unique_edges(triangles)
    rows, cols = np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]]
    keep = free[rows]
    rows, cols = rows[keep], cols[keep]
    degree = np.bincount(rows, minlength=n_points).astype(np.float64)
    W = sp.csr_matrix((1.0 / degree[rows], (rows, cols)), shape=(n_points, n_points))
    return (W - sp.diags(np.where(degree > 0, 1.0, 0.0))).tocsr()


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Return the area-weighted vertex normals n_i = Σ of the triangle normals at i (|n_i| = 2 × their area)."""
    n = np.repeat(triangle_normals(points, triangles), 3, axis=0)
    return np.stack([np.bincount(triangles.ravel(), n[:, k], minlength=len(points)) for k in range(3)], axis=1)


def triangle_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Return the area-weighted normals (m, 3): n = (x1 - x0) × (x2 - x0), |n| = 2A."""
    p = points[triangles]
    return cross3(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return a × b over the last axis (a₁b₂ − a₂b₁, a₂b₀ − a₀b₂, a₀b₁ − a₁b₀): np.cross's bits in a third of its
    time (4.7 -> 1.6 ms on 8192 × 7 pairs)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def lengths3(x: np.ndarray) -> np.ndarray:
    """Return |x| over the last axis of 3, ((x₀² + x₁²) + x₂²)^½: np.linalg.norm's bits, whose reduction over an
    axis of 3 is 3-18 times slower."""
    return np.sqrt((x[..., 0] * x[..., 0] + x[..., 1] * x[..., 1]) + x[..., 2] * x[..., 2])


def triangle_areas(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Return the triangle areas A = |(x1 - x0) × (x2 - x0)| / 2."""
    return 0.5 * np.linalg.norm(triangle_normals(points, triangles), axis=1)


def signed_volume(points: np.ndarray, triangles: np.ndarray) -> float:
    """Return the enclosed volume V = Σ x0 · (x1 × x2) / 6 (positive for outward normals), of a closed surface.

    Summed about `local_origin`: far from the origin the products would cancel to noise.
    """
    p = points[triangles] - local_origin(points)
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


def frobenius_aspect_ratio(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Return f = (e1² + e2² + e3²) / (4√3·A) per triangle (1 for equilateral)."""
    p = points[triangles]
    e2 = ((p - np.roll(p, -1, axis=1)) ** 2).sum(axis=2).sum(axis=1)
    area = triangle_areas(points, triangles)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(area > 0, e2 / (4.0 * np.sqrt(3.0) * area), np.inf)


def row_ids(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (one id per row, the first row of each id) of a non-negative integer table: equal
    rows share an id, ids 0, 1, ... in lexicographic order of the rows (as np.unique(axis=0)).

    When a row and its index fit in 63 bits together (`packed_keys`), one SIMD sort of those keys
    orders the rows (`key_ids`). Otherwise (wider rows, larger meshes) an LSD radix sort whose
    digits are the table's own values (one counting pass per column, O(rows · columns + max
    value)): 10× faster than np.unique of packed keys.
    """
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    if not rows.size:
        return np.zeros(len(rows), dtype=np.int64), np.zeros(0, dtype=np.int64)
    if rows.min() < 0 or len(rows) >= 2 ** 31:
        raise ValueError("row_ids needs non-negative integers and fewer than 2^31 rows")
    n_values = int(rows.max()) + 1
    bits = key_bits(n_values, len(rows), rows.shape[1])
    if bits is None:
        return _row_ids(rows, n_values)
    ids, first, _ = key_ids(packed_keys(rows.T, np.arange(len(rows)), *bits), bits[1])
    return ids, first


def key_bits(n_values: int, n_rows: int, columns: int) -> tuple[int, int] | None:
    """Return (bits per value, bits of the row index) of `packed_keys`, None when a key would take
    more than 63 bits."""
    value_bits, index_bits = max(1, (n_values - 1).bit_length()), max(1, (n_rows - 1).bit_length())
    return None if columns * value_bits + index_bits > 63 else (value_bits, index_bits)


def packed_keys(columns, index: np.ndarray, value_bits: int, index_bits: int) -> np.ndarray:
    """Return the int64 keys (... ((c0 << v | c1) << v | c2) ...) << i | index of the value columns
    (their order is the rows' lexicographic order, then the index's)."""
    key = np.array(columns[0], dtype=np.int64)
    for column in columns[1:]:
        key <<= value_bits
        key |= column
    key <<= index_bits
    key |= index
    return key


def key_ids(key: np.ndarray, index_bits: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (id per key, the first index of each id, the row part of each id's key) of
    `packed_keys` with the indices 0..n-1 (ids in the order of the rows), sorting `key` in place:
    with numpy's SIMD quicksort of int64, row_ids of the 4.6 M edge ends of cerebral_arteries'
    quadratic mesh takes 0.21 CPU s against the radix kernel's 0.39 s."""
    key.sort()  # equal rows end up in index order: the first of each group is its smallest index
    index = key & ((1 << index_bits) - 1)
    key >>= index_bits
    new = np.empty(len(key), dtype=bool)
    new[:1] = True
    np.not_equal(key[1:], key[:-1], out=new[1:])
    ids = np.empty(len(key), dtype=np.int64)
    ids[index] = np.cumsum(new) - 1
    return ids, index[new], key[new]


@kernel()
def _row_ids(rows, n_values):
    n, k = rows.shape
    order, swap = np.arange(n).astype(np.int32), np.empty(n, np.int32)  # 2^31 rows at most: half the memory
    count = np.empty(n_values + 1, np.int64)
    for c in range(k - 1, -1, -1):  # stable counting sort by column c, last column first
        count[:] = 0
        for i in range(n):
            count[rows[i, c] + 1] += 1
        for v in range(n_values):
            count[v + 1] += count[v]
        for i in range(n):
            r = order[i]
            swap[count[rows[r, c]]] = r
            count[rows[r, c]] += 1
        order, swap = swap, order
    ids, first = np.empty(n, np.int64), np.empty(n, np.int64)
    current = -1
    for i in range(n):
        r = order[i]
        new = i == 0
        for c in range(k):
            new = new or rows[r, c] != rows[order[i - 1], c]
        if new:
            current += 1
            first[current] = r  # the stable sort puts the smallest row index of a group first
        ids[r] = current
    return ids, first[:current + 1].copy()
