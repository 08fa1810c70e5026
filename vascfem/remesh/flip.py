"""The flip passes of the remesher (numba, over the array half-edge mesh of `vascfem.remesh.halfedge`):
edges are flipped towards valence 6 (at a rim, three triangles on each side of it), or, with
use_angles, towards smaller largest angles; and last, `delaunay_pass` flips the few edges left whose
opposite angles sum to more than π.

An edge is flipped only inside one entity, never to an edge that exists, never turning a normal
too far or sharpening the dihedral angle by too much (`_flippable`); a valence flip never makes an
angle over 120° (`OBTUSE_COS`), an angle flip always removes one.
"""

from __future__ import annotations

import numpy as np

from vascfem.base.jit import kernel
from vascfem.geometry.parallel import run_ranges
from vascfem.remesh.halfedge import FREE, MAX_RING, cosine, dst, normal, nxt, one_ring, org, prv, twin

OBTUSE_COS = -0.5
"""cos 120°: a pair of triangles with a larger angle is flipped whenever that makes it smaller."""

DELAUNAY_SLACK = 1e-6
"""Radians by which a pair's opposite angles must exceed π for `delaunay_pass` to flip its edge (four
points on a circle, π to rounding, are left as they are)."""

DELAUNAY_SWEEPS = 8
"""Most sweeps of `delaunay_pass` (a sweep's flips can make a neighbouring pair non-Delaunay)."""

PARALLEL_HALF_EDGES = 3 * 2**17
"""Fewest half-edges (about 130 000 triangles) for which `flip_pass` first judges every edge on all cores:
below, the thread hand-offs and the second judgement of the candidates cost about what they save."""


@kernel()
def _max_angle_cos(P, a, b, c):
    """Return the cosine of the largest angle of triangle (a, b, c)."""
    worst = 1.0
    for x, y, z in ((a, b, c), (b, c, a), (c, a, b)):
        u0, u1, u2 = P[y, 0] - P[x, 0], P[y, 1] - P[x, 1], P[y, 2] - P[x, 2]
        w0, w1, w2 = P[z, 0] - P[x, 0], P[z, 1] - P[x, 1], P[z, 2] - P[x, 2]
        cs = cosine(u0, u1, u2, w0, w1, w2)
        if cs < worst:
            worst = cs
    return worst


@kernel()
def _excess(v, tid, VF, VAL, VH, O, T, TID, ring):
    """Return the valence excess of v on the side of entity tid: valence − 6 inside an entity;
    at a rim, (triangles of tid at v) + 1 − 4, so that each side of a rim gets three triangles."""
    if VF[v] == FREE:
        return VAL[v] - 6
    k = one_ring(v, VH, O, T, ring)
    count = 0
    for i in range(k):
        if TID[ring[i] // 3] == tid:
            count += 1
    return count - 3


@kernel()
def _valence_change(h, VF, VAL, VH, O, T, TID, ring):
    """Return the change of Σ(excess)² over the four vertices if edge h is flipped: 4 − 2·(e_a + e_b − e_c − e_d)."""
    tid = TID[h // 3]
    a, b, c, d = org(T, h), dst(T, h), dst(T, nxt(h)), dst(T, nxt(O[h]))
    ea = _excess(a, tid, VF, VAL, VH, O, T, TID, ring)
    eb = _excess(b, tid, VF, VAL, VH, O, T, TID, ring)
    ec = _excess(c, tid, VF, VAL, VH, O, T, TID, ring)
    ed = _excess(d, tid, VF, VAL, VH, O, T, TID, ring)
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
    a = org(T, h)
    b = dst(T, h)
    c = dst(T, nxt(h))
    d = dst(T, nxt(g))
    if c == d or VAL[a] <= 3 or VAL[b] <= 3:
        return False
    k = one_ring(c, VH, O, T, ring)
    if k < 0:
        return False
    for i in range(k):
        if dst(T, ring[i]) == d:
            return False
    m0, m1, m2 = normal(P, a, b, c)
    q0, q1, q2 = normal(P, b, a, d)
    s0, s1, s2 = m0 + q0, m1 + q1, m2 + q2
    n0, n1, n2 = normal(P, a, d, c)
    r0, r1, r2 = normal(P, d, b, c)
    if cosine(n0, n1, n2, s0, s1, s2) < cos_turn or cosine(r0, r1, r2, s0, s1, s2) < cos_turn:
        return False
    old_dihedral = np.arccos(min(1.0, max(-1.0, cosine(m0, m1, m2, q0, q1, q2))))
    new_dihedral = np.arccos(min(1.0, max(-1.0, cosine(n0, n1, n2, r0, r1, r2))))
    return new_dihedral <= old_dihedral + max_dihedral_change


@kernel()
def _angles_before_after(h, P, T, O):
    """Return the cosines of the largest angle of the pair at edge h before and after its flip."""
    g = O[h]
    a = org(T, h)
    b = dst(T, h)
    c = dst(T, nxt(h))
    d = dst(T, nxt(g))
    old = min(_max_angle_cos(P, a, b, c), _max_angle_cos(P, b, a, d))
    new = min(_max_angle_cos(P, a, d, c), _max_angle_cos(P, d, b, c))
    return old, new


@kernel()
def _angles_after(h, P, T, O, worst):
    """Return `_angles_before_after` of edge h with the pair's largest angles before read off worst (per
    triangle, `_max_angle_cos` of its corners: the same number whichever corner the rotation starts at)."""
    g = O[h]
    a = org(T, h)
    b = dst(T, h)
    c = dst(T, nxt(h))
    d = dst(T, nxt(g))
    return min(worst[h // 3], worst[g // 3]), min(_max_angle_cos(P, a, d, c), _max_angle_cos(P, d, b, c))


@kernel()
def _flip(h, VAL, VH, T, O):
    """Flip edge h: triangles (a, b, c), (b, a, d) become (c, a, d), (d, b, c); the new edge c–d is
    half-edge 3·t0 + 2."""
    g = O[h]
    t0 = h // 3
    t1 = g // 3
    a = org(T, h)
    b = dst(T, h)
    c = dst(T, nxt(h))
    d = dst(T, nxt(g))
    o_bc, o_ca, o_ad, o_db = O[nxt(h)], O[prv(h)], O[nxt(g)], O[prv(g)]
    T[t0, 0], T[t0, 1], T[t0, 2] = c, a, d
    T[t1, 0], T[t1, 1], T[t1, 2] = d, b, c
    twin(O, 3 * t0, o_ca)
    twin(O, 3 * t0 + 1, o_ad)
    twin(O, 3 * t0 + 2, 3 * t1 + 2)
    twin(O, 3 * t1, o_db)
    twin(O, 3 * t1 + 1, o_bc)
    VH[a] = 3 * t0 + 1
    VH[b] = 3 * t1 + 1
    VH[c] = 3 * t0
    VH[d] = 3 * t1
    VAL[a] -= 1
    VAL[b] -= 1
    VAL[c] += 1
    VAL[d] += 1


def flip_pass(P, VF, VAL, VH, T, TID, TA, O, n, cos_turn, max_dihedral_change, use_angles, valence_slack,
              todo=None, touched=None) -> int:
    """Flip edges that lower the sum of squared valence excesses (`_excess`) over their four vertices
    without making an angle over 120° (or, if use_angles, that lower the largest angle of the pair and raise that sum by at most
    valence_slack, or by any amount when that angle is over 120°); return the number of flips.

    Refused: what `_flippable` refuses. todo (a mask over the half-edges, None: all): judge only the
    edges it marks and those a flip of this pass touched; touched (a mask over the half-edges, or None):
    set where a flip touched an edge (`_touch`).

    Whether an edge flips depends only on its two triangles, the valences and rings of their four
    vertices, and the points (fixed during a pass), so an edge that no flip touched since it was last
    judged is judged the same again. Hence a large pass (`PARALLEL_HALF_EDGES`) runs in two steps, its
    flips in one sweep in index order (Gauss–Seidel): all cores judge every edge on the mesh as it is
    at the start (`_candidates`, without `_flippable`), then one sweep judges again, in order, only the
    candidates and the edges an earlier flip touched; and a pass given todo = the edges the previous
    pass touched flips what a pass over all of them flips.
    """
    nt, nh = int(n[1]), 3 * int(n[1])
    parallel = nh >= PARALLEL_HALF_EDGES
    worst = np.empty(nt if use_angles else 0)  # an angle pass reads each largest angle at 3 edges: once
    if use_angles:
        run_ranges(lambda lo, hi: _largest_angles(P, T, TA, lo, hi, worst), nt, None if parallel else max(nt, 1))
    if parallel:
        todo = np.zeros(0, np.bool_) if todo is None else todo
        candidate = np.zeros(nh, np.bool_)
        run_ranges(lambda lo, hi: _candidates(P, VF, VAL, VH, T, TID, TA, O, use_angles, valence_slack, worst, todo,
                                              lo, hi, candidate), nh)
    else:  # the ordered sweep judges all (or todo's) edges itself
        candidate = np.ones(nh, np.bool_) if todo is None else todo
    touched = np.zeros(nh, np.bool_) if touched is None else touched
    return _flip_pass(P, VF, VAL, VH, T, TID, TA, O, n, cos_turn, max_dihedral_change, use_angles, valence_slack,
                      worst, candidate, touched)


@kernel(nogil=True)
def _largest_angles(P, T, TA, lo, hi, worst):
    """Write `_max_angle_cos` of each alive triangle lo..hi to worst."""
    for t in range(lo, hi):
        if TA[t]:
            worst[t] = _max_angle_cos(P, T[t, 0], T[t, 1], T[t, 2])


@kernel()
def _angles_wanted(h, P, T, O, use_angles, worst):
    """Return whether the largest angles of the pair at edge h let `flip_pass` flip it (the valence change did)."""
    if use_angles:
        old, new = _angles_after(h, P, T, O, worst)
        return new > old + 1e-6
    old, new = _angles_before_after(h, P, T, O)
    return not (new < OBTUSE_COS and new < old)


@kernel(nogil=True)
def _candidates(P, VF, VAL, VH, T, TID, TA, O, use_angles, valence_slack, worst, todo, lo, hi, candidate):
    """Set candidate[h] for the half-edges h in lo..hi (of those todo marks; length 0: all) whose edge the sweep of
    `_flip_pass` would flip if `_flippable` allowed it."""
    ring = np.empty(MAX_RING, np.int64)
    for h in range(lo, hi):  # the sweep's judgement up to `_flippable`, written out (see `_flip_pass`)
        if len(todo) and not todo[h]:
            continue
        t, g = h // 3, O[h]
        if not TA[t] or h > g or TID[t] != TID[g // 3]:
            continue
        a, b, c, d = T[t, h % 3], T[t, (h % 3 + 1) % 3], T[t, (h % 3 + 2) % 3], T[g // 3, (g % 3 + 2) % 3]
        if VF[a] == FREE and VF[b] == FREE and VF[c] == FREE and VF[d] == FREE:  # no ring to walk
            change = 4 - 2 * (VAL[a] + VAL[b] - VAL[c] - VAL[d])
        else:
            change = _valence_change(h, VF, VAL, VH, O, T, TID, ring)
        if use_angles:
            if change > valence_slack and min(worst[t], worst[g // 3]) > OBTUSE_COS:
                continue
        elif change >= 0:
            continue
        if not _angles_wanted(h, P, T, O, use_angles, worst):
            continue
        candidate[h] = True


@kernel()
def _touch(v, VH, O, T, ring, touched):
    """Mark in touched both half-edges of every edge of the triangles at v; return False (nothing marked) if
    its ring is too big to walk."""
    k = one_ring(v, VH, O, T, ring)
    if k < 0:
        return False
    for i in range(k):
        t = ring[i] // 3
        for e in range(3 * t, 3 * t + 3):
            touched[e] = True
            touched[O[e]] = True
    return True


@kernel()
def _flip_pass(P, VF, VAL, VH, T, TID, TA, O, n, cos_turn, max_dihedral_change, use_angles, valence_slack, worst,
               candidate, touched):
    """The ordered sweep of `flip_pass` over the candidates and the edges touched (marked here, `_touch`),
    with the largest-angle cosines worst per triangle (kept up to date). Its judgement up to `_flippable` is
    `_candidates`' written out again: as a kernel called per edge it cost as much as the judgement itself,
    and inlined by numba (`inline="always"`) the R_el 0.1 remesh took 10-30 % longer (measured)."""
    ring = np.empty(MAX_RING, np.int64)
    flips = 0
    for h in range(3 * n[1]):
        if not (candidate[h] or touched[h]):
            continue
        t, g = h // 3, O[h]
        if not TA[t] or h > g or TID[t] != TID[g // 3]:
            continue
        a, b, c, d = T[t, h % 3], T[t, (h % 3 + 1) % 3], T[t, (h % 3 + 2) % 3], T[g // 3, (g % 3 + 2) % 3]
        if VF[a] == FREE and VF[b] == FREE and VF[c] == FREE and VF[d] == FREE:  # no ring to walk
            change = 4 - 2 * (VAL[a] + VAL[b] - VAL[c] - VAL[d])
        else:
            change = _valence_change(h, VF, VAL, VH, O, T, TID, ring)
        if use_angles:
            if change > valence_slack and min(worst[t], worst[g // 3]) > OBTUSE_COS:
                continue
        elif change >= 0:
            continue
        if not _angles_wanted(h, P, T, O, use_angles, worst):
            continue
        if not _flippable(h, P, VAL, VH, T, TID, TA, O, cos_turn, max_dihedral_change, ring):
            continue
        t0, t1 = t, g // 3
        _flip(h, VAL, VH, T, O)
        if use_angles:
            worst[t0] = _max_angle_cos(P, T[t0, 0], T[t0, 1], T[t0, 2])
            worst[t1] = _max_angle_cos(P, T[t1, 0], T[t1, 1], T[t1, 2])
        for v in (a, b, c, d):
            if not _touch(v, VH, O, T, ring, touched):
                touched[:] = True  # a ring too big to walk: every edge counts as touched
        flips += 1
    return flips


def delaunay_pass(P, VF, VAL, VH, T, TID, TA, O, n, cos_turn, max_dihedral_change, moved) -> int:
    """Flip every edge inside an entity whose opposite angles γ (at c in (a, b, c)) and δ (at d in (b, a, d))
    sum to more than π + `DELAUNAY_SLACK`, when `_flippable` allows it, in sweeps until one flips nothing
    (at most `DELAUNAY_SWEEPS`); mark the four corners of each flipped pair in `moved` (a mask over the
    vertices); return the number of flips.

    Why. A core mesher tetrahedralises the surface's points first and then recovers the triangles that the
    Delaunay tetrahedralisation lacks; a pair with γ + δ > π is (on a smooth wall) not in it. The remesher
    leaves a handful (2 edges of 93 000 on cerebral_arteries at the defaults), and for those HXT ran its
    whole boundary recovery: 0.5 of its 1.5 s there. On a planar pair the flipped edge's angles sum to
    2π − (γ + δ) < π, so nothing flips back."""
    return _delaunay_pass(P, VAL, VH, T, TID, TA, O, n, cos_turn, max_dihedral_change, np.pi + DELAUNAY_SLACK,
                          DELAUNAY_SWEEPS, moved)


@kernel()
def _angle_at(P, x, a, b):
    """Return the angle at x of the triangle (x, a, b), in radians."""
    cs = cosine(P[a, 0] - P[x, 0], P[a, 1] - P[x, 1], P[a, 2] - P[x, 2], P[b, 0] - P[x, 0], P[b, 1] - P[x, 1],
                P[b, 2] - P[x, 2])
    return np.arccos(min(1.0, max(-1.0, cs)))


@kernel()
def _delaunay_pass(P, VAL, VH, T, TID, TA, O, n, cos_turn, max_dihedral_change, limit, sweeps, moved):
    ring = np.empty(MAX_RING, np.int64)
    flips = 0
    for _ in range(sweeps):
        flipped = 0
        for h in range(3 * n[1]):
            t, g = h // 3, O[h]
            if not TA[t] or h > g or TID[t] != TID[g // 3]:
                continue
            a, b, c, d = T[t, h % 3], T[t, (h % 3 + 1) % 3], T[t, (h % 3 + 2) % 3], T[g // 3, (g % 3 + 2) % 3]
            if _angle_at(P, c, a, b) + _angle_at(P, d, a, b) <= limit:
                continue
            if not _flippable(h, P, VAL, VH, T, TID, TA, O, cos_turn, max_dihedral_change, ring):
                continue
            _flip(h, VAL, VH, T, O)
            for v in (a, b, c, d):
                moved[v] = True
            flipped += 1
        flips += flipped
        if flipped == 0:
            break
    return flips
