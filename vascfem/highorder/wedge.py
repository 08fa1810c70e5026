"""The wedge (prism): 6-node (wedge) and 18-node (wedge18) Lagrange elements in Gmsh node order,
and the Bézier basis of their Jacobian determinant.

Reference prism (Gmsh's): triangle (u, v) in the unit triangle × w in [-1, 1]; corners 0, 1, 2 at
w = -1 and 3, 4, 5 above them at w = +1. Every node is a tensor product of a triangle node and a
line node (`TENSOR`): N = T_a(u, v) · L_k(w), with T the P1 or P2 triangle functions (λ = (1-u-v,
u, v); corners λ_i (2λ_i - 1), edges 4 λ_a λ_b) and L the P1 or P2 line functions on [-1, 1]
(ends (1 ∓ w)/2, or w (w ∓ 1)/2 and the middle 1 - w²).

det J: x ∈ P_p(u, v) ⊗ P_p(w). ∂x/∂u and ∂x/∂v ∈ P_{p-1}(u, v) ⊗ P_p(w), ∂x/∂w ∈ P_p(u, v) ⊗
P_{p-1}(w), so det J has degree 3p - 2 in (u, v) and 3p - 1 in w: (1, 2) for wedge (9 Bézier
coefficients), (4, 5) for wedge18 (15 × 6 = 90). The Bézier basis is the tensor product of the
triangle basis of that degree and the line basis in t = (w + 1) / 2.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from vascfem import elements
from vascfem.highorder import bernstein

CORNERS = np.array([[0, 0, -1], [1, 0, -1], [0, 1, -1], [0, 0, 1], [1, 0, 1], [0, 1, 1]], dtype=float)
EDGES = elements.EDGES["wedge"]
FACES = elements.FACES["wedge"]
NODES = {
    "wedge": CORNERS,
    "wedge18": np.vstack([CORNERS, CORNERS[EDGES].mean(axis=1), CORNERS[FACES].mean(axis=1)]),
}
"""Reference coordinates of the nodes, in node order."""

TRIANGLE_NODES = {1: np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])}
TRIANGLE_NODES[2] = np.vstack([TRIANGLE_NODES[1], TRIANGLE_NODES[1][elements.EDGES["triangle"]].mean(axis=1)])
LINE_NODES = {1: np.array([-1.0, 1.0]), 2: np.array([-1.0, 1.0, 0.0])}

ORDER = {"wedge": 1, "wedge18": 2}
JACOBIAN_DEGREE = {"wedge": (1, 2), "wedge18": (4, 5)}
"""(degree in the triangle, degree along the axis) of det J."""
REFERENCE_VOLUME = 1.0


def _tensor(cell_type: str) -> np.ndarray:
    """Return (triangle node, line node) per node (n, 2), found by matching reference coordinates."""
    p, nodes = ORDER[cell_type], NODES[cell_type]
    tri = np.argmin(np.linalg.norm(nodes[:, None, :2] - TRIANGLE_NODES[p][None], axis=2), axis=1)
    line = np.argmin(np.abs(nodes[:, None, 2] - LINE_NODES[p][None]), axis=1)
    return np.stack([tri, line], axis=1)


TENSOR = {t: _tensor(t) for t in ORDER}

GRAD_BARY = np.array([[-1.0, -1.0], [1.0, 0.0], [0.0, 1.0]])
TRIANGLE_CHILDREN = np.array([(0, 3, 5), (3, 1, 4), (5, 4, 2), (3, 4, 5)])
"""1 -> 4 split of a triangle: indices into (corners, midpoints of edges (0,1), (1,2), (0,2))."""

ROOT_DOMAIN = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 1.0]])
"""A sub-domain is a sub-triangle × sub-interval (4, 2): rows 0-2 the triangle corners (u, v),
row 3 the interval (w_lo, w_hi)."""


def _triangle(p: int, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the P_p triangle functions (..., n) and their (u, v) gradients (..., n, 2)."""
    lam = np.concatenate([1.0 - uv.sum(axis=-1, keepdims=True), uv], axis=-1)
    if p == 1:
        return lam, np.broadcast_to(GRAD_BARY, lam.shape + (2,))
    a, b = elements.EDGES["triangle"].T
    val = np.concatenate([lam * (2 * lam - 1), 4 * lam[..., a] * lam[..., b]], axis=-1)
    lam = lam[..., None]
    grad = np.concatenate([(4 * lam - 1) * GRAD_BARY,
                           4 * (lam[..., a, :] * GRAD_BARY[b] + lam[..., b, :] * GRAD_BARY[a])], axis=-2)
    return val, grad


def _line(p: int, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the P_p line functions on [-1, 1] (..., n) and their derivatives (..., n)."""
    one = np.ones_like(w)
    if p == 1:
        return np.stack([(1 - w) / 2, (1 + w) / 2], -1), np.stack([-one / 2, one / 2], -1)
    return (np.stack([w * (w - 1) / 2, w * (w + 1) / 2, 1 - w * w], -1),
            np.stack([w - 0.5, w + 0.5, -2 * w], -1))


def shape(cell_type: str, xi: np.ndarray) -> np.ndarray:
    """Return the shape functions N (..., n_nodes) at reference points xi (..., 3)."""
    p, (t, k) = ORDER[cell_type], TENSOR[cell_type].T
    tri, _ = _triangle(p, xi[..., :2])
    line, _ = _line(p, xi[..., 2])
    return tri[..., t] * line[..., k]


def shape_grad(cell_type: str, xi: np.ndarray) -> np.ndarray:
    """Return ∂N_i/∂ξ_j (..., n_nodes, 3) at reference points xi (..., 3)."""
    p, (t, k) = ORDER[cell_type], TENSOR[cell_type].T
    tri, dtri = _triangle(p, xi[..., :2])
    line, dline = _line(p, xi[..., 2])
    return np.concatenate([dtri[..., t, :] * line[..., k, None], (tri[..., t] * dline[..., k])[..., None]], axis=-1)


def sample_points(cell_type: str, domains: np.ndarray) -> np.ndarray:
    """Return the Bézier interpolation points (D, K, 3) of det J on each sub-domain (D, 4, 2);
    point a·(q+1) + b is triangle lattice point a at line lattice point b."""
    p, q = JACOBIAN_DEGREE[cell_type]
    uv = bernstein.lattice(2, p) @ domains[:, :3]
    w = bernstein.lattice(1, q) @ domains[:, 3].T
    d, st, sl = len(domains), uv.shape[1], w.shape[0]
    pts = np.concatenate([np.broadcast_to(uv[:, :, None], (d, st, sl, 2)),
                          np.broadcast_to(w.T[:, None, :, None], (d, st, sl, 1))], axis=-1)
    return pts.reshape(d, st * sl, 3)


def bezier_basis(cell_type: str, xi: np.ndarray) -> np.ndarray:
    """Return the tensor Bernstein basis of det J (..., K) at reference points xi (..., 3), in the
    order of `sample_points`."""
    p, q = JACOBIAN_DEGREE[cell_type]
    lam = np.concatenate([1.0 - xi[..., :2].sum(axis=-1, keepdims=True), xi[..., :2]], axis=-1)
    t = (xi[..., 2:] + 1.0) / 2.0
    tri = bernstein.bernstein(2, p, lam)
    line = bernstein.bernstein(1, q, np.concatenate([1.0 - t, t], axis=-1))
    return (tri[..., :, None] * line[..., None, :]).reshape(xi.shape[:-1] + (-1,))


@lru_cache(maxsize=None)
def lagrange_to_bezier(cell_type: str) -> np.ndarray:
    """Return T (K, K): Bézier coefficients of det J = T @ (det J at `sample_points`)."""
    p, q = JACOBIAN_DEGREE[cell_type]
    return np.kron(bernstein.lagrange_to_bezier(2, p), bernstein.lagrange_to_bezier(1, q))


def subdivide(domains: np.ndarray) -> np.ndarray:
    """Return the 8 children (D, 8, 4, 2) of each sub-domain (D, 4, 2): 4 sub-triangles × 2 halves."""
    tri = domains[:, :3]
    nodes = np.concatenate([tri, tri[:, elements.EDGES["triangle"]].mean(axis=2)], axis=1)
    tris = nodes[:, TRIANGLE_CHILDREN]
    lo, hi = domains[:, 3, 0], domains[:, 3, 1]
    mid = (lo + hi) / 2
    halves = np.stack([np.stack([lo, mid], -1), np.stack([mid, hi], -1)], axis=1)
    kids = np.concatenate([np.repeat(tris, 2, axis=1), np.tile(halves, (1, 4, 1))[:, :, None, :]], axis=2)
    return kids
