"""The tangential relaxation of the remesher (numba, over the array half-edge mesh of
`vascfem.remesh.halfedge`): one Jacobi step of every vertex towards the area/target-weighted
centroid of its ring in its tangent plane (a rim vertex towards the midpoint of its rim neighbours,
a FIXED vertex stays), and the check that finds the triangles a move turned too far, so that the
levels can undo those moves.
"""

from __future__ import annotations

import numpy as np

from vascfem.base.jit import kernel
from vascfem.geometry.parallel import run_ranges
from vascfem.remesh.halfedge import FIXED, MAX_RING, RIM, cosine, dst, normal, one_ring


def relaxed_points(P, L, VF, VH, VA, T, TID, O, n, step):
    """Return the points after one tangential relaxation step (Jacobi).

    FREE vertex x: x + step·(I − nnᵀ)(c − x), c = Σ w_t·centroid_t / Σ w_t with w_t = A_t / L_t²
    (this evens out area relative to the target). RIM vertex: x + step·(midpoint of its two rim
    neighbours − x). FIXED vertices stay. Each vertex reads only the points before the step, so
    ranges of vertices run on all cores (`vascfem.geometry.parallel`) with the same result.
    """
    out = P[: n[0]].copy()
    terms = np.empty((int(n[1]), 7))
    run_ranges(lambda lo, hi: _triangle_terms(P, L, T, lo, hi, terms), int(n[1]))
    run_ranges(lambda lo, hi: _relaxed_range(P, VF, VH, VA, T, TID, O, step, terms, out, lo, hi), int(n[0]))
    return out


@kernel(nogil=True)
def _triangle_terms(P, L, T, lo, hi, terms):
    """Write to terms[t] for each triangle t in lo..hi what each of its three corners' rings sums: its
    normal (x1 − x0) × (x2 − x0), its weight w_t = A_t / L_t² and the sum of its corners (a dead
    triangle's, read by no ring, are of its last corners)."""
    for t in range(lo, hi):
        a, b, c = T[t, 0], T[t, 1], T[t, 2]
        x0, x1, x2 = normal(P, a, b, c)
        area = 0.5 * np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        lt = (L[a] + L[b] + L[c]) / 3.0
        terms[t, 0], terms[t, 1], terms[t, 2] = x0, x1, x2
        terms[t, 3] = area / (lt * lt)
        for k in range(3):
            terms[t, 4 + k] = P[a, k] + P[b, k] + P[c, k]


@kernel(nogil=True)
def _relaxed_range(P, VF, VH, VA, T, TID, O, step, terms, out, lo, hi):
    """Write to out[v] the relaxed position of each vertex v in lo..hi (`relaxed_points`, the triangles'
    `_triangle_terms` summed over its ring); out holds P."""
    ring = np.empty(MAX_RING, np.int64)
    for v in range(lo, hi):
        if not VA[v] or VF[v] == FIXED:
            continue
        k = one_ring(v, VH, O, T, ring)
        if k < 0:
            continue
        if VF[v] == RIM:
            cnt = 0
            m0 = m1 = m2 = 0.0
            for i in range(k):
                e = ring[i]
                if TID[e // 3] != TID[O[e] // 3]:
                    x = dst(T, e)
                    m0 += P[x, 0]
                    m1 += P[x, 1]
                    m2 += P[x, 2]
                    cnt += 1
            if cnt != 2:
                continue
            out[v, 0] += step * (0.5 * m0 - P[v, 0])
            out[v, 1] += step * (0.5 * m1 - P[v, 1])
            out[v, 2] += step * (0.5 * m2 - P[v, 2])
            continue
        wsum = 0.0
        c0 = c1 = c2 = 0.0
        nn0 = nn1 = nn2 = 0.0
        for i in range(k):
            t = ring[i] // 3
            nn0 += terms[t, 0]
            nn1 += terms[t, 1]
            nn2 += terms[t, 2]
            w = terms[t, 3]
            wsum += w
            c0 += w * terms[t, 4] / 3.0
            c1 += w * terms[t, 5] / 3.0
            c2 += w * terms[t, 6] / 3.0
        nlen = np.sqrt(nn0 * nn0 + nn1 * nn1 + nn2 * nn2)
        if wsum == 0.0 or nlen == 0.0:
            continue
        d0, d1, d2 = c0 / wsum - P[v, 0], c1 / wsum - P[v, 1], c2 / wsum - P[v, 2]
        nn0, nn1, nn2 = nn0 / nlen, nn1 / nlen, nn2 / nlen
        dn = d0 * nn0 + d1 * nn1 + d2 * nn2
        out[v, 0] += step * (d0 - dn * nn0)
        out[v, 1] += step * (d1 - dn * nn1)
        out[v, 2] += step * (d2 - dn * nn2)


@kernel()
def turned_triangles(P_old, P_new, T, TA, n, cos_turn):
    """Return a mask of the alive triangles whose normal turned by more than acos(cos_turn) (or vanished);
    triangles that had no normal before are not judged."""
    bad = np.zeros(n[1], np.bool_)
    for t in range(n[1]):
        if not TA[t]:
            continue
        a, b, c = T[t, 0], T[t, 1], T[t, 2]
        o0, o1, o2 = normal(P_old, a, b, c)
        n0, n1, n2 = normal(P_new, a, b, c)
        if o0 != 0.0 or o1 != 0.0 or o2 != 0.0:
            bad[t] = cosine(o0, o1, o2, n0, n1, n2) < cos_turn
    return bad
