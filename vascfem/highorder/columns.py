"""Layer curving's columns (step 3 of `vascfem.highorder.quadratic`): which wall edge each edge of a
prism column takes its displacement from, and the chord ratio |edge| / |wall edge| that scales it."""

from __future__ import annotations

import numba
import numpy as np

from vascfem.base.jit import kernel
from vascfem.elements import EDGES

WEDGE_COLUMN = np.array([
    [np.flatnonzero((EDGES["wedge"] == e).all(axis=1))[0] for e in (bottom, (bottom[0] + 3, bottom[1] + 3))]
    for bottom in [(0, 1), (0, 2), (1, 2)]
])
"""(3, 2): positions in EDGES["wedge"] of each bottom-triangle edge and the top edge above it."""


def propagate_columns(topo, source: np.ndarray) -> np.ndarray:
    """Return the wall source of every edge of `topo` (a QuadraticTopology): each wedge passes the source of a bottom (top) edge to
    the top (bottom) edge above (below) it, sublayer by sublayer, until nothing changes."""
    source = source.copy()
    nv = len(topo.points) - len(topo.edges) - len(topo.faces)
    pairs = [b.data[:, 6 + WEDGE_COLUMN].reshape(-1, 2) for b in topo.cells if b.type == "wedge18"]
    if pairs:
        _propagate(np.ascontiguousarray(np.concatenate(pairs)), nv, source)
    return source


@kernel()
def _propagate(pairs, nv, source):
    """Sweep the (bottom, top) edge node pairs: pass a source up where the top has none, then down where
    the bottom has none (both decided on the state before the sweep; a later pair writes last), until
    a sweep changes nothing. A pair whose two edges have a source never acts again: each sweep keeps
    only the others, in their order."""
    active = np.arange(len(pairs))
    up, down = np.zeros(len(pairs), dtype=np.bool_), np.zeros(len(pairs), dtype=np.bool_)
    while True:
        moved, n = False, 0
        for i in active:
            lo, hi = source[pairs[i, 0] - nv], source[pairs[i, 1] - nv]
            if lo >= 0 and hi >= 0:
                continue
            up[n], down[n] = lo >= 0, hi >= 0
            moved |= up[n] or down[n]
            active[n] = i
            n += 1
        if not moved:
            return
        active = active[:n]
        for j in range(n):
            if up[j]:
                source[pairs[active[j], 1] - nv] = source[pairs[active[j], 0] - nv]
        for j in range(n):
            if down[j]:
                source[pairs[active[j], 0] - nv] = source[pairs[active[j], 1] - nv]


def chord_ratio(x: np.ndarray, edges: np.ndarray, source: np.ndarray, wall: np.ndarray) -> np.ndarray:
    """Return |edge| / |its wall edge| per edge (0 where an edge has no source)."""
    out = np.zeros(len(edges))
    _chord_ratio(np.ascontiguousarray(x), np.ascontiguousarray(edges), source, np.ascontiguousarray(wall), out)
    return out


@kernel(parallel=True)
def _chord_ratio(x, edges, source, wall, out):
    for i in numba.prange(len(edges)):
        if source[i] >= 0:
            w = wall[source[i]]
            out[i] = _length(x, edges[i, 0], edges[i, 1]) / _length(x, edges[w, 0], edges[w, 1])


@kernel()
def _length(x, a, b):
    """|x[b] - x[a]|, summed as np.linalg.norm(axis=1) sums its three squares (the same bits)."""
    dx, dy, dz = x[b, 0] - x[a, 0], x[b, 1] - x[a, 1], x[b, 2] - x[a, 2]
    return np.sqrt(dx * dx + dy * dy + dz * dz)
