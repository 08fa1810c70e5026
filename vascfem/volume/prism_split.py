"""Conforming split of wedges into tetrahedra and of quads into triangles by global vertex order.

Every quad face is cut by the diagonal from its smallest global vertex id, so two cells sharing
a quad cut it the same way (Dompierre, Labbé, Vallet, Camarero 1999). A wedge is first turned
(rotation or top/bottom mirror, orientation kept) so that its smallest vertex is corner 0; the
quad opposite it (1, 2, 5, 4) then decides between the two splits that have that diagonal.
"""

from __future__ import annotations

import numpy as np

TURN = np.array([
    [0, 1, 2, 3, 4, 5],
    [1, 2, 0, 4, 5, 3],
    [2, 0, 1, 5, 3, 4],
    [3, 5, 4, 0, 2, 1],
    [4, 3, 5, 1, 0, 2],
    [5, 4, 3, 2, 1, 0],
])
"""Row i: the corner permutation that brings corner i to position 0 (bottom normal toward top kept)."""

SPLIT_15 = np.array([(0, 1, 2, 5), (0, 1, 5, 4), (0, 4, 5, 3)])
"""Three positive tets of a turned wedge whose quad (1, 2, 5, 4) is cut by the diagonal 1-5."""

SPLIT_24 = np.array([(0, 1, 2, 4), (0, 4, 2, 5), (0, 4, 5, 3)])
"""The same when that quad is cut by the diagonal 2-4."""


def split_wedges(wedges: np.ndarray) -> np.ndarray:
    """Return (3w, 4) tetrahedra, three per wedge in wedge order, conforming across shared quads."""
    w = np.asarray(wedges)
    if len(w) == 0:
        return np.zeros((0, 4), dtype=np.int64)
    turned = np.take_along_axis(w, TURN[np.argmin(w, axis=1)], axis=1)
    diag_15 = np.minimum(turned[:, 1], turned[:, 5]) < np.minimum(turned[:, 2], turned[:, 4])
    tets = np.where(diag_15[:, None, None], turned[:, SPLIT_15], turned[:, SPLIT_24])
    return tets.reshape(-1, 4)


def split_quads(quads: np.ndarray) -> np.ndarray:
    """Return (2q, 3) triangles, two per quad with its winding, cut from the smallest vertex id."""
    q = np.asarray(quads)
    if len(q) == 0:
        return np.zeros((0, 3), dtype=np.int64)
    start = np.argmin(q, axis=1)
    r = np.take_along_axis(q, (start[:, None] + np.arange(4)) % 4, axis=1)
    return np.stack([r[:, [0, 1, 2]], r[:, [0, 2, 3]]], axis=1).reshape(-1, 3)
