"""The array half-edge mesh the remesher's compiled passes edit (numba, cached): its layout, the
vertex kinds, and the walks and measures every pass shares.

Mesh arrays (capacity-sized; `n = [n_vertices, n_triangles]` holds the used counts):
P (nv, 3) points, L (nv,) target edge length, VF (nv,) vertex kind (FREE, RIM, FIXED), VAL (nv,)
valence, VH (nv,) one outgoing half-edge, T (nt, 3) triangles, TID (nt,) entity ids, TA (nt,) alive,
O (3 nt,) twin half-edge. Half-edge h = 3t + k runs from T[t, k] to T[t, (k + 1) % 3]; the surface
is closed, so every half-edge has a twin. Each pass walks the edges in index order and edits in
place (Gauss–Seidel), so the result depends only on the input.
The passes, one module each: `split`, `collapse`, `flip`, `relax`; the arrays are built, grown and
compacted by `vascfem.remesh.mesh.WorkingMesh`.
"""

from __future__ import annotations

import numpy as np

from vascfem.base.jit import kernel

FREE, RIM, FIXED = 0, 1, 2
"""Vertex kinds: inside one entity, on a rim (two entities meet), where three or more entities meet."""

MAX_RING = 64
"""Largest one-ring a kernel walks; a vertex with more neighbours is left alone."""


@kernel()
def org(T, h):
    return T[h // 3, h % 3]


@kernel()
def dst(T, h):
    return T[h // 3, (h % 3 + 1) % 3]


@kernel()
def nxt(h):
    return 3 * (h // 3) + (h % 3 + 1) % 3


@kernel()
def prv(h):
    return 3 * (h // 3) + (h % 3 + 2) % 3


@kernel()
def one_ring(v, VH, O, T, out):
    """Fill out[:k] with the outgoing half-edges of v (one per incident triangle); return k (-1 if too big)."""
    h0 = VH[v]
    h = h0
    k = 0
    while True:
        if k >= len(out):
            return -1
        out[k] = h
        k += 1
        h = O[prv(h)]
        if h == h0:
            return k


@kernel()
def normal(P, a, b, c):
    """Return (x1 − x0) × (x2 − x0) of triangle (a, b, c) as three scalars."""
    u0, u1, u2 = P[b, 0] - P[a, 0], P[b, 1] - P[a, 1], P[b, 2] - P[a, 2]
    w0, w1, w2 = P[c, 0] - P[a, 0], P[c, 1] - P[a, 1], P[c, 2] - P[a, 2]
    return u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0


@kernel()
def normal_at(P, x, a, b, c, pos):
    """Return the normal of triangle (a, b, c) with vertex x moved to pos."""
    pa0, pa1, pa2 = (pos[0], pos[1], pos[2]) if a == x else (P[a, 0], P[a, 1], P[a, 2])
    pb0, pb1, pb2 = (pos[0], pos[1], pos[2]) if b == x else (P[b, 0], P[b, 1], P[b, 2])
    pc0, pc1, pc2 = (pos[0], pos[1], pos[2]) if c == x else (P[c, 0], P[c, 1], P[c, 2])
    u0, u1, u2 = pb0 - pa0, pb1 - pa1, pb2 - pa2
    w0, w1, w2 = pc0 - pa0, pc1 - pa1, pc2 - pa2
    return u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0


@kernel()
def cosine(a0, a1, a2, b0, b1, b2):
    """Return the cosine of the angle between two vectors (−1 if either is zero)."""
    na = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    nb_ = np.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    if na == 0.0 or nb_ == 0.0:
        return -1.0
    return (a0 * b0 + a1 * b1 + a2 * b2) / (na * nb_)


@kernel()
def dist(P, a, b):
    d0, d1, d2 = P[a, 0] - P[b, 0], P[a, 1] - P[b, 1], P[a, 2] - P[b, 2]
    return np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@kernel()
def twin(O, h, g):
    O[h] = g
    O[g] = h


@kernel()
def entity_range(T, TID, TA, n):
    """Return (lo, hi): the smallest and largest entity id of the alive triangles at each vertex."""
    lo = np.full(n[0], np.iinfo(np.int32).max, np.int32)
    hi = np.full(n[0], np.iinfo(np.int32).min, np.int32)
    for t in range(n[1]):
        if TA[t]:
            for k in range(3):
                v = T[t, k]
                lo[v] = min(lo[v], TID[t])
                hi[v] = max(hi[v], TID[t])
    return lo, hi


@kernel()
def twins(T, nv):
    """Return (O, VH, VAL, ok) of the closed triangles T over nv vertices: the twin b→a of each half-edge
    a→b, the last outgoing half-edge and the number of outgoing half-edges of each vertex; ok is False (and
    O incomplete) when some half-edge has no twin or a copy (open, non-manifold or not consistently oriented).

    The half-edges are bucketed by their origin (a counting sort), and the twin of a→b is looked up among
    the few that leave b."""
    nh = 3 * len(T)
    VAL = np.zeros(nv, np.int64)
    for t in range(len(T)):
        for k in range(3):
            VAL[T[t, k]] += 1
    start = np.zeros(nv + 1, np.int64)
    for v in range(nv):
        start[v + 1] = start[v] + VAL[v]
    fill = start[:-1].copy()
    bucket = np.empty(nh, np.int64)
    head = np.empty(nh, np.int64)  # the destination of each bucket entry, read in a row
    VH = np.empty(nv, np.int64)
    for h in range(nh):
        a = T[h // 3, h % 3]
        bucket[fill[a]] = h
        head[fill[a]] = T[h // 3, (h % 3 + 1) % 3]
        fill[a] += 1
        VH[a] = h
    O = np.full(nh, -1, np.int64)
    for h in range(nh):
        a, b = T[h // 3, h % 3], T[h // 3, (h % 3 + 1) % 3]
        found = 0
        for i in range(start[b], start[b + 1]):
            if head[i] == a:
                O[h] = bucket[i]
                found += 1
        copies = 0
        for i in range(start[a], start[a + 1]):
            copies += head[i] == b
        if found != 1 or copies != 1:
            return O, VH, VAL, False
    return O, VH, VAL, True
