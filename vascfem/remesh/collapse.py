"""The collapse pass of the remesher (numba, over the array half-edge mesh of
`vascfem.remesh.halfedge`): edges shorter than ratio_lo × their target, and those shorter than
ratio_valence × it whose collapse evens out the valences, are collapsed into one of their ends.

A collapse removes a into b (b keeps its place) when the checks allow it (`_collapse_ok`): a not
FIXED, a rim vertex only along its rim, the link condition, the valence bounds, no triangle normal
turning too far (a folded sliver, `SLIVER_F`, only must not fold), no edge left longer than
ratio_hi × its target.
"""

from __future__ import annotations

import numpy as np

from vascfem.base.jit import kernel
from vascfem.remesh.halfedge import (FIXED, FREE, MAX_RING, RIM, cosine, dist, dst, normal, normal_at, nxt, one_ring,
                                     org, prv, twin)

SLIVER_F = 4.0
"""A triangle with a Frobenius aspect ratio f over this (a sliver: an angle under about 8°) whose normal
is already more than max_normal_turn from its one-ring's (a folded sliver) has no normal of its own
to keep: a collapse only keeps its new normal within 90° of the ring's (no fold) instead of within
max_normal_turn of its own. (Long thin triangles that lie in the surface, as on a CAD cylinder,
keep the strict test.) Vertex noise folds T0's slivers, and their own
normals, turning at every move, refused the collapses that would remove them: they survived to the
end (the aorta with 10% noise: 6 triangles with f up to 75, refused)."""


@kernel()
def _collapse_ok(a, b, h, P, L, VF, VAL, VH, T, TID, O, stamp, mark, ring_a, ring_b, ratio_hi, cos_turn,
                 min_valence, max_valence):
    """Return whether removing a into b (along half-edge h = a→b, b keeps its place) keeps the mesh valid.

    Refused: a FIXED, a RIM unless h is a rim edge towards a rim vertex whose two opposite vertices
    are FREE, a non-manifold result
    (link condition), an opposite vertex left with fewer than min_valence edges, b with more than
    max_valence, a triangle normal turning by more than acos(cos_turn) from its own (a folded sliver,
    `SLIVER_F`, has none to keep: its new normal must only stay within 90° of the area-weighted normal
    of a's ring, a FREE), an edge longer than ratio_hi·L.
    """
    g = O[h]
    rim_edge = TID[h // 3] != TID[g // 3]
    if VF[a] == FIXED:
        return False
    if VF[a] == RIM and not (rim_edge and VF[b] != FREE):
        return False
    c = dst(T, nxt(h))
    d = dst(T, nxt(g))
    if rim_edge and (VF[c] != FREE or VF[d] != FREE):
        return False  # a triangle with three rim vertices: its entity could lose its last triangle at the rim
    if VAL[c] - 1 < min_valence or VAL[d] - 1 < min_valence or VAL[a] + VAL[b] - 4 > max_valence:
        return False
    ka = one_ring(a, VH, O, T, ring_a)
    if ka < 0:
        return False
    stamp[0] += 1
    s = stamp[0]
    for i in range(ka):
        mark[dst(T, ring_a[i])] = s
    kb = one_ring(b, VH, O, T, ring_b)
    if kb < 0:
        return False
    for i in range(kb):
        x = dst(T, ring_b[i])
        if mark[x] == s and x != c and x != d:
            return False
    t0 = h // 3
    t1 = g // 3
    pos = P[b]
    r0 = r1 = r2 = 0.0
    for i in range(ka):
        t = ring_a[i] // 3
        o0, o1, o2 = normal(P, T[t, 0], T[t, 1], T[t, 2])
        r0, r1, r2 = r0 + o0, r1 + o1, r2 + o2
    for i in range(ka):
        e = ring_a[i]
        t = e // 3
        if t == t0 or t == t1:
            continue
        x = dst(T, e)
        if dist(P, b, x) > ratio_hi * 0.5 * (L[b] + L[x]):
            return False
        o0, o1, o2 = normal(P, T[t, 0], T[t, 1], T[t, 2])
        n0, n1, n2 = normal_at(P, a, T[t, 0], T[t, 1], T[t, 2], pos)
        if VF[a] == FREE and _sliver(P, T, e) and cosine(o0, o1, o2, r0, r1, r2) < cos_turn:
            if cosine(r0, r1, r2, n0, n1, n2) <= 0.0:
                return False
        elif cosine(o0, o1, o2, n0, n1, n2) < cos_turn:
            return False
    return True


@kernel()
def _collapse(a, b, h, VAL, VH, VA, T, TA, O, ring_a, ka):
    """Remove vertex a into b along half-edge h = a→b (ring_a[:ka] = outgoing half-edges of a)."""
    g = O[h]
    c = dst(T, nxt(h))
    d = dst(T, nxt(g))
    x1, x2 = O[nxt(h)], O[prv(h)]
    y1, y2 = O[nxt(g)], O[prv(g)]
    for i in range(ka):
        t = ring_a[i] // 3
        for k in range(3):
            if T[t, k] == a:
                T[t, k] = b
    twin(O, x1, x2)
    twin(O, y1, y2)
    VH[b] = x2
    VH[c] = x1
    VH[d] = y1
    TA[h // 3] = False
    TA[g // 3] = False
    VA[a] = False
    VAL[b] += VAL[a] - 4
    VAL[c] -= 1
    VAL[d] -= 1


@kernel()
def _collapse_evens_valence(a, b, h, g, VAL, T):
    """Return whether collapsing edge ab lowers Σ(valence − 6)² over a, b and the opposite c, d by ≥ 2."""
    c = dst(T, nxt(h))
    d = dst(T, nxt(g))
    before = (VAL[a] - 6) ** 2 + (VAL[b] - 6) ** 2 + (VAL[c] - 6) ** 2 + (VAL[d] - 6) ** 2
    after = (VAL[a] + VAL[b] - 10) ** 2 + (VAL[c] - 7) ** 2 + (VAL[d] - 7) ** 2
    return after + 2 <= before


@kernel()
def _sliver(P, T, h):
    """Return whether the triangle of half-edge h has f = Σe² / (4√3·A) = Σe² / (2√3·|n|) > SLIVER_F."""
    t = h // 3
    a, b, c = T[t, 0], T[t, 1], T[t, 2]
    o0, o1, o2 = normal(P, a, b, c)
    e2 = dist(P, a, b) ** 2 + dist(P, b, c) ** 2 + dist(P, c, a) ** 2
    return e2 > SLIVER_F * 2.0 * np.sqrt(3.0) * np.sqrt(o0 * o0 + o1 * o1 + o2 * o2)


@kernel()
def collapse_pass(P, L, VF, VAL, VH, VA, T, TID, TA, O, n, ratio_lo, ratio_hi, cos_turn, min_valence,
                  max_valence, ratio_valence):
    """Collapse the edges shorter than ratio_lo·(L_a + L_b)/2, and those shorter than ratio_valence·L
    whose collapse evens out the valences, that pass the checks; return the count."""
    stamp = np.zeros(1, np.int64)
    mark = np.zeros(n[0], np.int64)
    ring_a = np.empty(MAX_RING, np.int64)
    ring_b = np.empty(MAX_RING, np.int64)
    collapses = 0
    for h in range(3 * n[1]):
        if not TA[h // 3]:
            continue
        g = O[h]
        if h > g:
            continue
        a = org(T, h)
        b = dst(T, h)
        length = dist(P, a, b) / (0.5 * (L[a] + L[b]))
        if length >= ratio_lo and not (length < ratio_valence and _collapse_evens_valence(a, b, h, g, VAL, T)):
            continue
        for a_, b_, h_ in ((a, b, h), (b, a, g)):
            if _collapse_ok(a_, b_, h_, P, L, VF, VAL, VH, T, TID, O, stamp, mark, ring_a, ring_b, ratio_hi,
                            cos_turn, min_valence, max_valence):
                ka = one_ring(a_, VH, O, T, ring_a)
                _collapse(a_, b_, h_, VAL, VH, VA, T, TA, O, ring_a, ka)
                collapses += 1
                break
    return collapses
