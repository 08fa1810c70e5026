"""The compiled passes of the remesher over an array half-edge mesh (numba, cached).

Mesh arrays (capacity-sized; `n = [n_vertices, n_triangles]` holds the used counts):
P (nv, 3) points, L (nv,) target edge length, VF (nv,) vertex kind (FREE, RIM, FIXED), VAL (nv,)
valence, VH (nv,) one outgoing half-edge, T (nt, 3) triangles, TID (nt,) entity ids, TA (nt,) alive,
O (3 nt,) twin half-edge. Half-edge h = 3t + k runs from T[t, k] to T[t, (k + 1) % 3]; the surface
is closed, so every half-edge has a twin. Each pass walks the edges in index order and edits in
place (Gauss–Seidel), so the result depends only on the input.
"""

from __future__ import annotations

import numpy as np

from vascfem.jit import kernel

FREE, RIM, FIXED = 0, 1, 2
"""Vertex kinds: inside one entity, on a rim (two entities meet), where three or more entities meet."""

OBTUSE_COS = -0.5
"""cos 120°: a pair of triangles with a larger angle is flipped whenever that makes it smaller."""

SLIVER_F = 4.0
"""A triangle with a Frobenius aspect ratio f over this (a sliver: an angle under about 8°) whose normal
is already more than max_normal_turn from its one-ring's (a folded sliver) has no normal of its own
to keep: a collapse only keeps its new normal within 90° of the ring's (no fold) instead of within
max_normal_turn of its own. (Long thin triangles that lie in the surface, as on a CAD cylinder,
keep the strict test.) Vertex noise folds T0's slivers, and their own
normals, turning at every move, refused the collapses that would remove them: they survived to the
end (the aorta with 10% noise: 6 triangles with f up to 75, refused)."""

MAX_RING = 64
"""Largest one-ring a kernel walks; a vertex with more neighbours is left alone."""


@kernel()
def _org(T, h):
    return T[h // 3, h % 3]


@kernel()
def _dst(T, h):
    return T[h // 3, (h % 3 + 1) % 3]


@kernel()
def _nxt(h):
    return 3 * (h // 3) + (h % 3 + 1) % 3


@kernel()
def _prv(h):
    return 3 * (h // 3) + (h % 3 + 2) % 3


@kernel()
def _ring(v, VH, O, T, out):
    """Fill out[:k] with the outgoing half-edges of v (one per incident triangle); return k (-1 if too big)."""
    h0 = VH[v]
    h = h0
    k = 0
    while True:
        if k >= len(out):
            return -1
        out[k] = h
        k += 1
        h = O[_prv(h)]
        if h == h0:
            return k


@kernel()
def _normal(P, a, b, c):
    """Return (x1 − x0) × (x2 − x0) of triangle (a, b, c) as three scalars."""
    u0, u1, u2 = P[b, 0] - P[a, 0], P[b, 1] - P[a, 1], P[b, 2] - P[a, 2]
    w0, w1, w2 = P[c, 0] - P[a, 0], P[c, 1] - P[a, 1], P[c, 2] - P[a, 2]
    return u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0


@kernel()
def _normal_at(P, x, a, b, c, pos):
    """Return the normal of triangle (a, b, c) with vertex x moved to pos."""
    pa0, pa1, pa2 = (pos[0], pos[1], pos[2]) if a == x else (P[a, 0], P[a, 1], P[a, 2])
    pb0, pb1, pb2 = (pos[0], pos[1], pos[2]) if b == x else (P[b, 0], P[b, 1], P[b, 2])
    pc0, pc1, pc2 = (pos[0], pos[1], pos[2]) if c == x else (P[c, 0], P[c, 1], P[c, 2])
    u0, u1, u2 = pb0 - pa0, pb1 - pa1, pb2 - pa2
    w0, w1, w2 = pc0 - pa0, pc1 - pa1, pc2 - pa2
    return u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0


@kernel()
def _cos(a0, a1, a2, b0, b1, b2):
    """Return the cosine of the angle between two vectors (−1 if either is zero)."""
    na = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    nb_ = np.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    if na == 0.0 or nb_ == 0.0:
        return -1.0
    return (a0 * b0 + a1 * b1 + a2 * b2) / (na * nb_)


@kernel()
def _dist(P, a, b):
    d0, d1, d2 = P[a, 0] - P[b, 0], P[a, 1] - P[b, 1], P[a, 2] - P[b, 2]
    return np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@kernel()
def _twin(O, h, g):
    O[h] = g
    O[g] = h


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
        a = _org(T, h)
        b = _dst(T, h)
        if h > g or _dist(P, a, b) <= ratio * 0.5 * (L[a] + L[b]):
            h += 1
            continue
        if n[0] + 1 > len(P) or n[1] + 2 > len(T):
            return -(splits + 1)
        t1 = g // 3
        c = _dst(T, _nxt(h))
        d = _dst(T, _nxt(g))
        if not _split_shortens(P, a, b, c, d):
            h += 1
            continue
        o_bc, o_ca, o_ad, o_db = O[_nxt(h)], O[_prv(h)], O[_nxt(g)], O[_prv(g)]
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
        _twin(O, 3 * t0, 3 * t3)
        _twin(O, 3 * t0 + 1, 3 * t2 + 2)
        _twin(O, 3 * t0 + 2, o_ca)
        _twin(O, 3 * t2, 3 * t1)
        _twin(O, 3 * t2 + 1, o_bc)
        _twin(O, 3 * t1 + 1, 3 * t3 + 2)
        _twin(O, 3 * t1 + 2, o_db)
        _twin(O, 3 * t3 + 1, o_ad)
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
    c = _dst(T, _nxt(h))
    d = _dst(T, _nxt(g))
    if rim_edge and (VF[c] != FREE or VF[d] != FREE):
        return False  # a triangle with three rim vertices: its entity could lose its last triangle at the rim
    if VAL[c] - 1 < min_valence or VAL[d] - 1 < min_valence or VAL[a] + VAL[b] - 4 > max_valence:
        return False
    ka = _ring(a, VH, O, T, ring_a)
    if ka < 0:
        return False
    stamp[0] += 1
    s = stamp[0]
    for i in range(ka):
        mark[_dst(T, ring_a[i])] = s
    kb = _ring(b, VH, O, T, ring_b)
    if kb < 0:
        return False
    for i in range(kb):
        x = _dst(T, ring_b[i])
        if mark[x] == s and x != c and x != d:
            return False
    t0 = h // 3
    t1 = g // 3
    pos = P[b]
    r0 = r1 = r2 = 0.0
    for i in range(ka):
        t = ring_a[i] // 3
        o0, o1, o2 = _normal(P, T[t, 0], T[t, 1], T[t, 2])
        r0, r1, r2 = r0 + o0, r1 + o1, r2 + o2
    for i in range(ka):
        e = ring_a[i]
        t = e // 3
        if t == t0 or t == t1:
            continue
        x = _dst(T, e)
        if _dist(P, b, x) > ratio_hi * 0.5 * (L[b] + L[x]):
            return False
        o0, o1, o2 = _normal(P, T[t, 0], T[t, 1], T[t, 2])
        n0, n1, n2 = _normal_at(P, a, T[t, 0], T[t, 1], T[t, 2], pos)
        if VF[a] == FREE and _sliver(P, T, e) and _cos(o0, o1, o2, r0, r1, r2) < cos_turn:
            if _cos(r0, r1, r2, n0, n1, n2) <= 0.0:
                return False
        elif _cos(o0, o1, o2, n0, n1, n2) < cos_turn:
            return False
    return True


@kernel()
def _collapse(a, b, h, VAL, VH, VA, T, TA, O, ring_a, ka):
    """Remove vertex a into b along half-edge h = a→b (ring_a[:ka] = outgoing half-edges of a)."""
    g = O[h]
    c = _dst(T, _nxt(h))
    d = _dst(T, _nxt(g))
    x1, x2 = O[_nxt(h)], O[_prv(h)]
    y1, y2 = O[_nxt(g)], O[_prv(g)]
    for i in range(ka):
        t = ring_a[i] // 3
        for k in range(3):
            if T[t, k] == a:
                T[t, k] = b
    _twin(O, x1, x2)
    _twin(O, y1, y2)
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
    c = _dst(T, _nxt(h))
    d = _dst(T, _nxt(g))
    before = (VAL[a] - 6) ** 2 + (VAL[b] - 6) ** 2 + (VAL[c] - 6) ** 2 + (VAL[d] - 6) ** 2
    after = (VAL[a] + VAL[b] - 10) ** 2 + (VAL[c] - 7) ** 2 + (VAL[d] - 7) ** 2
    return after + 2 <= before


@kernel()
def _sliver(P, T, h):
    """Return whether the triangle of half-edge h has f = Σe² / (4√3·A) = Σe² / (2√3·|n|) > SLIVER_F."""
    t = h // 3
    a, b, c = T[t, 0], T[t, 1], T[t, 2]
    o0, o1, o2 = _normal(P, a, b, c)
    e2 = _dist(P, a, b) ** 2 + _dist(P, b, c) ** 2 + _dist(P, c, a) ** 2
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
        a = _org(T, h)
        b = _dst(T, h)
        length = _dist(P, a, b) / (0.5 * (L[a] + L[b]))
        if length >= ratio_lo and not (length < ratio_valence and _collapse_evens_valence(a, b, h, g, VAL, T)):
            continue
        for a_, b_, h_ in ((a, b, h), (b, a, g)):
            if _collapse_ok(a_, b_, h_, P, L, VF, VAL, VH, T, TID, O, stamp, mark, ring_a, ring_b, ratio_hi,
                            cos_turn, min_valence, max_valence):
                ka = _ring(a_, VH, O, T, ring_a)
                _collapse(a_, b_, h_, VAL, VH, VA, T, TA, O, ring_a, ka)
                collapses += 1
                break
    return collapses


@kernel()
def _max_angle_cos(P, a, b, c):
    """Return the cosine of the largest angle of triangle (a, b, c)."""
    worst = 1.0
    for x, y, z in ((a, b, c), (b, c, a), (c, a, b)):
        u0, u1, u2 = P[y, 0] - P[x, 0], P[y, 1] - P[x, 1], P[y, 2] - P[x, 2]
        w0, w1, w2 = P[z, 0] - P[x, 0], P[z, 1] - P[x, 1], P[z, 2] - P[x, 2]
        cs = _cos(u0, u1, u2, w0, w1, w2)
        if cs < worst:
            worst = cs
    return worst


@kernel()
def _excess(v, tid, VF, VAL, VH, O, T, TID, ring):
    """Return the valence excess of v on the side of entity tid: valence − 6 inside an entity;
    at a rim, (triangles of tid at v) + 1 − 4, so that each side of a rim gets three triangles."""
    if VF[v] == FREE:
        return VAL[v] - 6
    k = _ring(v, VH, O, T, ring)
    count = 0
    for i in range(k):
        if TID[ring[i] // 3] == tid:
            count += 1
    return count - 3


@kernel()
def _valence_change(h, VF, VAL, VH, O, T, TID, ring):
    """Return the change of Σ(excess)² over the four vertices if edge h is flipped: 4 − 2·(e_a + e_b − e_c − e_d)."""
    tid = TID[h // 3]
    g = O[h]
    ea = _excess(_org(T, h), tid, VF, VAL, VH, O, T, TID, ring)
    eb = _excess(_dst(T, h), tid, VF, VAL, VH, O, T, TID, ring)
    ec = _excess(_dst(T, _nxt(h)), tid, VF, VAL, VH, O, T, TID, ring)
    ed = _excess(_dst(T, _nxt(g)), tid, VF, VAL, VH, O, T, TID, ring)
    return 4 - 2 * (ea + eb - ec - ed)


@kernel()
def _flippable(h, P, VAL, VH, T, TID, TA, O, cos_turn, max_dihedral_change, ring):
    """Return whether edge h may be flipped: inside one entity, no existing opposite edge, no new normal
    more than acos(cos_turn) from the pair's mean normal, no dihedral angle sharper by more than
    max_dihedral_change, no vertex left with fewer than 3 edges."""
    t0 = h // 3
    if not TA[t0]:
        return False
    g = O[h]
    if TID[t0] != TID[g // 3]:
        return False
    a = _org(T, h)
    b = _dst(T, h)
    c = _dst(T, _nxt(h))
    d = _dst(T, _nxt(g))
    if c == d or VAL[a] <= 3 or VAL[b] <= 3:
        return False
    k = _ring(c, VH, O, T, ring)
    if k < 0:
        return False
    for i in range(k):
        if _dst(T, ring[i]) == d:
            return False
    m0, m1, m2 = _normal(P, a, b, c)
    q0, q1, q2 = _normal(P, b, a, d)
    s0, s1, s2 = m0 + q0, m1 + q1, m2 + q2
    n0, n1, n2 = _normal(P, a, d, c)
    r0, r1, r2 = _normal(P, d, b, c)
    if _cos(n0, n1, n2, s0, s1, s2) < cos_turn or _cos(r0, r1, r2, s0, s1, s2) < cos_turn:
        return False
    old_dihedral = np.arccos(min(1.0, max(-1.0, _cos(m0, m1, m2, q0, q1, q2))))
    new_dihedral = np.arccos(min(1.0, max(-1.0, _cos(n0, n1, n2, r0, r1, r2))))
    return new_dihedral <= old_dihedral + max_dihedral_change


@kernel()
def _angles_before_after(h, P, T, O):
    """Return the cosines of the largest angle of the pair at edge h before and after its flip."""
    g = O[h]
    a = _org(T, h)
    b = _dst(T, h)
    c = _dst(T, _nxt(h))
    d = _dst(T, _nxt(g))
    old = min(_max_angle_cos(P, a, b, c), _max_angle_cos(P, b, a, d))
    new = min(_max_angle_cos(P, a, d, c), _max_angle_cos(P, d, b, c))
    return old, new


@kernel()
def _flip(h, VAL, VH, T, O):
    """Flip edge h: triangles (a, b, c), (b, a, d) become (c, a, d), (d, b, c); the new edge c–d is
    half-edge 3·t0 + 2."""
    g = O[h]
    t0 = h // 3
    t1 = g // 3
    a = _org(T, h)
    b = _dst(T, h)
    c = _dst(T, _nxt(h))
    d = _dst(T, _nxt(g))
    o_bc, o_ca, o_ad, o_db = O[_nxt(h)], O[_prv(h)], O[_nxt(g)], O[_prv(g)]
    T[t0, 0], T[t0, 1], T[t0, 2] = c, a, d
    T[t1, 0], T[t1, 1], T[t1, 2] = d, b, c
    _twin(O, 3 * t0, o_ca)
    _twin(O, 3 * t0 + 1, o_ad)
    _twin(O, 3 * t0 + 2, 3 * t1 + 2)
    _twin(O, 3 * t1, o_db)
    _twin(O, 3 * t1 + 1, o_bc)
    VH[a] = 3 * t0 + 1
    VH[b] = 3 * t1 + 1
    VH[c] = 3 * t0
    VH[d] = 3 * t1
    VAL[a] -= 1
    VAL[b] -= 1
    VAL[c] += 1
    VAL[d] += 1


@kernel()
def flip_pass(P, VF, VAL, VH, T, TID, TA, O, n, cos_turn, max_dihedral_change, use_angles, valence_slack):
    """Flip edges that lower the sum of squared valence excesses (`_excess`) over their four vertices
    without making an angle over 120° (or, if use_angles, that lower the largest angle of the pair and raise that sum by at most
    valence_slack, or by any amount when that angle is over 120°); return the number of flips.

    Refused: what `_flippable` refuses.
    """
    ring = np.empty(MAX_RING, np.int64)
    flips = 0
    for h in range(3 * n[1]):
        if not TA[h // 3] or h > O[h] or TID[h // 3] != TID[O[h] // 3]:
            continue
        change = _valence_change(h, VF, VAL, VH, O, T, TID, ring)
        if not use_angles and change >= 0:
            continue
        old, new = _angles_before_after(h, P, T, O)
        if use_angles:
            if new <= old + 1e-6:
                continue
            if change > valence_slack and old > OBTUSE_COS:
                continue
        elif new < OBTUSE_COS and new < old:
            continue
        if not _flippable(h, P, VAL, VH, T, TID, TA, O, cos_turn, max_dihedral_change, ring):
            continue
        _flip(h, VAL, VH, T, O)
        flips += 1
    return flips


@kernel()
def relaxed_positions(P, L, VF, VH, VA, T, TID, O, n, step):
    """Return the points after one tangential relaxation step (Jacobi).

    FREE vertex x: x + step·(I − nnᵀ)(c − x), c = Σ w_t·centroid_t / Σ w_t with w_t = A_t / L_t²
    (this evens out area relative to the target). RIM vertex: x + step·(midpoint of its two rim
    neighbours − x). FIXED vertices stay.
    """
    out = P[: n[0]].copy()
    ring = np.empty(MAX_RING, np.int64)
    for v in range(n[0]):
        if not VA[v] or VF[v] == FIXED:
            continue
        k = _ring(v, VH, O, T, ring)
        if k < 0:
            continue
        if VF[v] == RIM:
            cnt = 0
            m0 = m1 = m2 = 0.0
            for i in range(k):
                e = ring[i]
                if TID[e // 3] != TID[O[e] // 3]:
                    x = _dst(T, e)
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
            a, b, c = T[t, 0], T[t, 1], T[t, 2]
            x0, x1, x2 = _normal(P, a, b, c)
            nn0 += x0
            nn1 += x1
            nn2 += x2
            area = 0.5 * np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
            lt = (L[a] + L[b] + L[c]) / 3.0
            w = area / (lt * lt)
            wsum += w
            c0 += w * (P[a, 0] + P[b, 0] + P[c, 0]) / 3.0
            c1 += w * (P[a, 1] + P[b, 1] + P[c, 1]) / 3.0
            c2 += w * (P[a, 2] + P[b, 2] + P[c, 2]) / 3.0
        nlen = np.sqrt(nn0 * nn0 + nn1 * nn1 + nn2 * nn2)
        if wsum == 0.0 or nlen == 0.0:
            continue
        d0, d1, d2 = c0 / wsum - P[v, 0], c1 / wsum - P[v, 1], c2 / wsum - P[v, 2]
        nn0, nn1, nn2 = nn0 / nlen, nn1 / nlen, nn2 / nlen
        dn = d0 * nn0 + d1 * nn1 + d2 * nn2
        out[v, 0] += step * (d0 - dn * nn0)
        out[v, 1] += step * (d1 - dn * nn1)
        out[v, 2] += step * (d2 - dn * nn2)
    return out


@kernel()
def turned_triangles(P_old, P_new, T, TA, n, cos_turn):
    """Return a mask of the alive triangles whose normal turned by more than acos(cos_turn) (or vanished);
    triangles that had no normal before are not judged."""
    bad = np.zeros(n[1], np.bool_)
    for t in range(n[1]):
        if not TA[t]:
            continue
        a, b, c = T[t, 0], T[t, 1], T[t, 2]
        o0, o1, o2 = _normal(P_old, a, b, c)
        n0, n1, n2 = _normal(P_new, a, b, c)
        if o0 != 0.0 or o1 != 0.0 or o2 != 0.0:
            bad[t] = _cos(o0, o1, o2, n0, n1, n2) < cos_turn
    return bad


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


