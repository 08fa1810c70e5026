"""Where a triangle set fails to be an oriented manifold: the check stage's defect topology.

Everything is read off the half-edges (`triangle_edges`) of the triangle array alone, no points:
- `edge_pairs`: the two half-edges of each edge with exactly two triangles;
- `inconsistent_edges`: two-triangle edges whose triangles run along them in the same direction;
- `vertex_fans`: the corners of a vertex linked around it by two-triangle edges form a fan; more than
  one fan at a vertex is a non-manifold vertex (sheets that touch at a point);
- `orientation_flips`: the triangles to flip for a consistent winding, as connected components of a
  graph on (triangle, state) pairs.

The check stage asks `edge_table`, `components`, `edge_pairs`, `vertex_fans` and `loops` of one triangle array several
times (before the repairs, in them, after them) and most surfaces need none, as the ends stage asks the boundary of
one surface (`boundary_half_edges`, `loops`) a dozen times: inside `remembering()` each keeps its last answer and
gives it again, read-only (`loops` and `boundary_half_edges` give new arrays), for an array equal to the last one.
"""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from vascfem.geometry.topology import edge_valence, half_edge_loops, triangle_components, triangle_edges


_LAST: dict[str, tuple] = {}
"""Inside `remembering()`: function name -> (its triangle array (a copy), its other arguments, its answer)
of the last call."""

_DEPTH = [0]


@contextmanager
def remembering():
    """Within the block, `edge_table`, `components`, `edge_pairs`, `vertex_fans` and `loops` answer a repeated
    question from memory."""
    _DEPTH[0] += 1
    try:
        yield
    finally:
        _DEPTH[0] -= 1
        if not _DEPTH[0]:
            _LAST.clear()


def _remembered(name: str, t: np.ndarray, args: tuple, compute) -> tuple:
    """Return compute()'s arrays, read-only: the last answer of `name` when t and args equal its last ones
    (outside `remembering()`, compute()'s own)."""
    if not _DEPTH[0]:
        return tuple(compute())
    last = _LAST.get(name)
    if last is not None and last[1] == args and last[0].shape == t.shape and np.array_equal(last[0], t):
        return last[2]
    result = tuple(compute())
    for a in result:
        if isinstance(a, np.ndarray):
            a.flags.writeable = False
    _LAST[name] = (np.array(t, copy=True), args, result)
    return result


def edge_table(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return `edge_valence(t)` (edges, inverse, count), remembered inside `remembering()`."""
    t = np.asarray(t)
    return _remembered("edge_table", t, (), lambda: edge_valence(t))


def boundary_half_edges(t: np.ndarray) -> np.ndarray:
    """Return `topology.boundary_edges(t)` (the directed boundary half-edges, a new array) from `edge_table`."""
    t = np.asarray(t)
    _, inverse, count = edge_table(t)
    return triangle_edges(t)[count[inverse] == 1]


def loops(t: np.ndarray) -> list[np.ndarray]:
    """Return `topology.boundary_loops(t)` (new arrays), remembered inside `remembering()`."""
    t = np.asarray(t)
    return [loop.copy() for loop in _remembered("loops", t, (), lambda: half_edge_loops(boundary_half_edges(t)))]


def components(t: np.ndarray) -> tuple[int, np.ndarray]:
    """Return `triangle_components(t)` (count, label per triangle), remembered inside `remembering()`."""
    t = np.asarray(t)
    return _remembered("components", t, (), lambda: triangle_components(t, edge_table(t)[1]))


def edge_pairs(t: np.ndarray):
    """Return (half-edge a, half-edge b, edges, inverse, count) pairing the two half-edges of each
    two-triangle edge (read-only arrays)."""
    t = np.asarray(t)
    return _remembered("edge_pairs", t, (), lambda: _edge_pairs(t))


def _edge_pairs(t: np.ndarray):
    edges, inverse, count = edge_table(t)
    sel = np.where(count[inverse] == 2)[0]
    sel = sel[np.argsort(inverse[sel], kind="stable")]
    return sel[0::2], sel[1::2], edges, inverse, count


def inconsistent_edges(t: np.ndarray) -> np.ndarray:
    """Return the (k, 2) two-triangle edges whose triangles run along them in the same direction."""
    a, b, *_ = edge_pairs(t)
    half = triangle_edges(t)
    return half[a[half[a, 0] == half[b, 0]]]


def vertex_fans(t: np.ndarray, n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Return (fan label per corner (m, 3), fans per vertex): corners of a vertex are in one fan when
    their triangles are linked around it by two-triangle edges (read-only arrays)."""
    t = np.asarray(t)
    return _remembered("vertex_fans", t, (int(n_points),), lambda: _vertex_fans(t, n_points))


def _vertex_fans(t: np.ndarray, n_points: int) -> tuple[np.ndarray, np.ndarray]:
    m = len(t)
    a, b, *_ = edge_pairs(t)
    half = triangle_edges(t)
    corner = np.arange(3 * m).reshape(m, 3)
    ta, ka, tb = a // 3, a % 3, b // 3
    rows, cols = [], []
    for end in (0, 1):  # link the corners of both edge ends in the two triangles
        v = half[a, end]
        ca = corner[ta, (ka + end) % 3]
        cb = corner[tb, np.argmax(t[tb] == v[:, None], axis=1)]
        rows.append(ca)
        cols.append(cb)
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    _, label = connected_components(sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(3 * m, 3 * m)),
                                    directed=False)
    label = label.reshape(m, 3)
    fan_vertex = np.zeros(label.max(initial=-1) + 1, dtype=np.int64)
    fan_vertex[label.ravel()] = t.ravel()
    return label, np.bincount(fan_vertex, minlength=n_points)


def orientation_flips(t: np.ndarray) -> np.ndarray:
    """Return the mask of triangles to flip for a consistent winding (the smaller part of each component).

    Each triangle has two states; a two-triangle edge links equal states if its triangles run along it in
    opposite directions, else opposite states. The component of (t, +) then fixes the flip of t.
    Raises ValueError with a triangle id if some component cannot be oriented.
    """
    m = len(t)
    a, b, *_ = edge_pairs(t)
    half = triangle_edges(t)
    ta, tb = a // 3, b // 3
    same = half[a, 0] == half[b, 0]
    rows = np.concatenate([ta, ta + m, ta[same], ta[same] + m, ta[~same], ta[~same] + m])
    cols = np.concatenate([tb, tb + m, tb[same] + m, tb[same], tb[~same], tb[~same] + m])
    keep = np.r_[~same, ~same, np.ones(2 * same.sum(), bool), np.zeros(2 * (~same).sum(), bool)]
    rows, cols = rows[keep], cols[keep]
    _, state = connected_components(sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(2 * m, 2 * m)),
                                    directed=False)
    plus, minus = state[:m], state[m:]
    if (plus == minus).any():
        raise ValueError(int(np.argmax(plus == minus)))
    _, component = components(t)
    root = np.full(component.max() + 1, -1)
    root[component[::-1]] = np.arange(m)[::-1]
    flip = plus != plus[root[component]]
    n_flip = np.bincount(component, weights=flip)
    size = np.bincount(component)
    return np.where((n_flip > size / 2)[component], ~flip, flip)
