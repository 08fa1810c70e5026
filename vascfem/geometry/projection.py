"""The one projection onto T0, shared by the remesher and the quadratic upgrade: a point onto the
triangles of its own entity (wall onto the wall, a cap onto its plane), a rim point (where two
entities meet) onto the rim polyline between those two entities.

Rims are the edges of T0 whose two triangles carry different ids, grouped by the id pair (lo, hi);
an open T0 (wall only) has its boundary edges as the one rim of every cap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vascfem.errors import BadInputError
from vascfem.base.jit import kernel
from vascfem.geometry.locator import Closest, Locator
from vascfem.geometry.topology import boundary_edges, unique_edges
from vascfem.model import WALL_ID, Surface

__all__ = ["OnRim", "Projector", "closest_on_segments"]


@dataclass
class OnRim:
    """The closest rim point of each query."""

    points: np.ndarray
    """(k, 3) closest points."""
    a: np.ndarray
    """(k,) first vertex (of T0) of the rim edge they lie on."""
    b: np.ndarray
    """(k,) second vertex of that edge."""
    s: np.ndarray
    """(k,) position along it: point = (1 − s)·x_a + s·x_b."""

    def interpolate(self, values: np.ndarray) -> np.ndarray:
        """Return a T0 point field at the rim points: (1 − s)·v_a + s·v_b."""
        return (1 - self.s) * values[self.a] + self.s * values[self.b]


class Projector:
    """Closest points on T0 by entity (wall, caps) and on its rims (wall–cap borders)."""

    def __init__(self, reference: Surface, locator: Locator | None = None):
        self.reference = reference
        self.locator = locator or Locator(reference)
        edges, inverse = unique_edges(reference.triangles)
        owner = np.repeat(reference.ids, 3)
        lo = np.full(len(edges), np.iinfo(np.int32).max, dtype=np.int32)
        hi = np.full(len(edges), np.iinfo(np.int32).min, dtype=np.int32)
        np.minimum.at(lo, inverse, owner)
        np.maximum.at(hi, inverse, owner)
        self.open = not (reference.ids != WALL_ID).any()
        if self.open:
            rim_edges, key = boundary_edges(reference.triangles), np.zeros(0, dtype=np.int64)
            key = np.zeros(len(rim_edges), dtype=np.int64)
        else:
            rim = np.flatnonzero(lo != hi)
            rim_edges, key = edges[rim], _key(lo[rim], hi[rim])
        order = np.argsort(key, kind="stable")
        self.rim_edges, rim_key = np.asarray(rim_edges)[order], key[order]
        self.keys, start = np.unique(rim_key, return_index=True)
        self.ptr = np.append(start, len(rim_key)).astype(np.int64)

    def onto_entities(self, points: np.ndarray, ids, hint: np.ndarray | None = None) -> Closest:
        """Return the closest point of each query on the T0 triangles of its entity id (a number or one per query)."""
        ids = np.broadcast_to(np.asarray(ids, dtype=np.int64), (len(points),))
        return self.locator.closest(points, ids=ids, hint=hint)

    def onto_rims(self, points: np.ndarray, lo, hi) -> OnRim:
        """Return the closest point of each query on the rim between entities lo and hi (numbers or one per query).

        Raises BadInputError when T0 has no such rim."""
        n = len(points)
        group, found = self._groups(lo, hi, n)
        missing = ~found
        if missing.any():
            k = int(np.flatnonzero(missing)[0])
            raise BadInputError(f"the reference surface has no rim between ids {int(np.broadcast_to(lo, (n,))[k])} "
                                f"and {int(np.broadcast_to(hi, (n,))[k])}: pass the capped T0 with its ids")
        a, b = self.rim_edges[:, 0], self.rim_edges[:, 1]
        x = self.reference.points
        out, seg, s = closest_on_segments(np.ascontiguousarray(points, dtype=np.float64), x[a], x[b], self.ptr, group)
        return OnRim(out, a[seg], b[seg], s)


    def has_rims(self, lo, hi) -> np.ndarray:
        """Return whether T0 has a rim between entities lo and hi, per query (arrays of one length)."""
        return self._groups(lo, hi, len(lo))[1]

    def _groups(self, lo, hi, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Return (rim group, whether it exists) of n queries between entities lo and hi."""
        key = np.zeros(n, dtype=np.int64) if self.open else _key(np.broadcast_to(lo, (n,)), np.broadcast_to(hi, (n,)))
        group = np.searchsorted(self.keys, key)
        return group, (group < len(self.keys)) & (self.keys[np.minimum(group, len(self.keys) - 1)] == key)


def _key(lo, hi) -> np.ndarray:
    """Return one int64 key per (lo, hi) id pair."""
    return np.asarray(lo, dtype=np.int64) * 2**32 + np.asarray(hi, dtype=np.int64)


@kernel()
def closest_on_segments(q, A, B, ptr, group):
    """Return (points, segment, s) of the closest point on segments A[j]B[j], j in ptr[group[i]]:ptr[group[i]+1]."""
    out = np.empty_like(q)
    seg = np.empty(len(q), np.int64)
    par = np.empty(len(q))
    for i in range(len(q)):
        best = np.inf
        for j in range(ptr[group[i]], ptr[group[i] + 1]):
            u0, u1, u2 = B[j, 0] - A[j, 0], B[j, 1] - A[j, 1], B[j, 2] - A[j, 2]
            w0, w1, w2 = q[i, 0] - A[j, 0], q[i, 1] - A[j, 1], q[i, 2] - A[j, 2]
            uu = u0 * u0 + u1 * u1 + u2 * u2
            s = 0.0 if uu == 0.0 else min(1.0, max(0.0, (u0 * w0 + u1 * w1 + u2 * w2) / uu))
            e0, e1, e2 = w0 - s * u0, w1 - s * u1, w2 - s * u2
            d2 = e0 * e0 + e1 * e1 + e2 * e2
            if d2 < best:
                best = d2
                seg[i] = j
                par[i] = s
        j = seg[i]
        for k in range(3):
            out[i, k] = A[j, k] + par[i] * (B[j, k] - A[j, k])
    return out, seg, par
