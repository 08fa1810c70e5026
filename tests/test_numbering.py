"""The edge numbering's buckets against np.unique of the edge instances, where its hash tables are
stressed: long buckets (a hub vertex joined to every other), many repeats, a sparse vertex range."""

import numpy as np
import pytest

from vascfem.elements import EDGES
from vascfem.highorder.numbering import edge_table, number_edges
from vascfem.model import CellBlock


@pytest.mark.parametrize("dtype", [np.int32, np.int64])
def test_hub_and_repeated_edges_number_as_np_unique(dtype):
    rng = np.random.default_rng(3)
    nv = 5000
    tets = rng.integers(0, nv, size=(20000, 4))
    tets[:3000, 0] = 17  # a hub: bucket 17 holds thousands of instances, hundreds of distinct edges
    tets[3000:6000] = tets[6000:9000]  # every edge of these cells repeated
    tets = tets[(np.sort(tets, axis=1)[:, 1:] != np.sort(tets, axis=1)[:, :-1]).all(axis=1)]  # distinct corners
    tris = rng.integers(0, nv // 2, size=(3000, 3)) * 2  # only even vertices: empty buckets between
    tris = tris[(tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])]
    blocks = [CellBlock("tetra", tets.astype(dtype), np.ones(len(tets), dtype=np.int32)),
              CellBlock("triangle", tris.astype(dtype), np.ones(len(tris), dtype=np.int32))]
    ends = np.sort(np.concatenate([b.data[:, EDGES[b.type]].reshape(-1, 2) for b in blocks]), axis=1)
    unique, ids = np.unique(ends, axis=0, return_inverse=True)
    outs = [np.empty((len(b.data), b.data.shape[1] + len(EDGES[b.type])), dtype=dtype) for b in blocks]
    buckets = number_edges(blocks, nv, EDGES, outs)
    assert np.diff(buckets.first)[17] > 1000  # the hub's table grew past any default size
    pairs, _ = edge_table(buckets, rng.random((nv, 3)))
    assert np.array_equal(pairs, unique)
    start = 0
    for b, out in zip(blocks, outs):
        nc, ne = b.data.shape[1], len(EDGES[b.type])
        assert np.array_equal(out[:, :nc], b.data)
        assert np.array_equal(out[:, nc:], nv + ids.ravel()[start:start + len(b.data) * ne].reshape(-1, ne))
        start += len(b.data) * ne
