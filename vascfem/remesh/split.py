"""The split pass of the remesher (numba, over the array half-edge mesh of `vascfem.remesh.halfedge`):
every edge longer than ratio × its target is cut at its midpoint.

The pair (a, b, c), (b, a, d) becomes four triangles around the midpoint m, a new vertex to be
projected onto T0 (VNEW), a RIM vertex when ab separates two entities. An edge whose opposite
vertices lie almost on it is not split (`_split_shortens`): the new edges would be no shorter and
splitting would only make more slivers, forever; a flip repairs such a pair instead.
"""

from __future__ import annotations

from vascfem.base.jit import kernel
from vascfem.remesh.halfedge import FREE, RIM, dist, dst, nxt, org, prv, twin


@kernel()
def _split_shortens(P, a, b, c, d):
    """Return whether the new edges m–c and m–d (m the midpoint of ab) are shorter than ab.

    They are not when c or d lies almost on the line ab (a sliver): splitting there would only
    make more slivers, each with a long edge, forever; a flip repairs such a pair instead.
    """
    ab2 = 0.0
    mc2 = 0.0
    md2 = 0.0
    for k in range(3):
        m = 0.5 * (P[a, k] + P[b, k])
        ab2 += (P[a, k] - P[b, k]) ** 2
        mc2 += (m - P[c, k]) ** 2
        md2 += (m - P[d, k]) ** 2
    return mc2 < 0.98 * ab2 and md2 < 0.98 * ab2


@kernel()
def split_pass(P, L, VF, VAL, VH, VA, VNEW, RT, T, TID, TA, O, n, ratio):
    """Split every edge longer than ratio·(L_a + L_b)/2 at its midpoint; return the number of splits.

    New vertices get VNEW = 1 (to be projected), L = (L_a + L_b)/2, the reference-triangle hint RT
    of a, and kind RIM when the edge separates two entities. Stops early (returns −(splits + 1)) when the arrays are full.
    """
    splits = 0
    h = 0
    while h < 3 * n[1]:
        t0 = h // 3
        if not TA[t0]:
            h += 1
            continue
        g = O[h]
        a = org(T, h)
        b = dst(T, h)
        if h > g or dist(P, a, b) <= ratio * 0.5 * (L[a] + L[b]):
            h += 1
            continue
        if n[0] + 1 > len(P) or n[1] + 2 > len(T):
            return -(splits + 1)
        t1 = g // 3
        c = dst(T, nxt(h))
        d = dst(T, nxt(g))
        if not _split_shortens(P, a, b, c, d):
            h += 1
            continue
        o_bc, o_ca, o_ad, o_db = O[nxt(h)], O[prv(h)], O[nxt(g)], O[prv(g)]
        m = n[0]
        t2 = n[1]
        t3 = n[1] + 1
        n[0] += 1
        n[1] += 2
        for k in range(3):
            P[m, k] = 0.5 * (P[a, k] + P[b, k])
        L[m] = 0.5 * (L[a] + L[b])
        VF[m] = RIM if TID[t0] != TID[t1] else FREE
        VNEW[m] = 1
        VA[m] = True
        RT[m] = RT[a]
        T[t0, 0], T[t0, 1], T[t0, 2] = a, m, c
        T[t2, 0], T[t2, 1], T[t2, 2] = m, b, c
        T[t1, 0], T[t1, 1], T[t1, 2] = b, m, d
        T[t3, 0], T[t3, 1], T[t3, 2] = m, a, d
        TID[t2] = TID[t0]
        TID[t3] = TID[t1]
        TA[t2] = True
        TA[t3] = True
        twin(O, 3 * t0, 3 * t3)
        twin(O, 3 * t0 + 1, 3 * t2 + 2)
        twin(O, 3 * t0 + 2, o_ca)
        twin(O, 3 * t2, 3 * t1)
        twin(O, 3 * t2 + 1, o_bc)
        twin(O, 3 * t1 + 1, 3 * t3 + 2)
        twin(O, 3 * t1 + 2, o_db)
        twin(O, 3 * t3 + 1, o_ad)
        VH[a] = 3 * t0
        VH[b] = 3 * t2 + 1
        VH[c] = 3 * t0 + 2
        VH[d] = 3 * t1 + 2
        VH[m] = 3 * t2
        VAL[m] = 4
        VAL[c] += 1
        VAL[d] += 1
        splits += 1
        h = 3 * t0
    return splits
