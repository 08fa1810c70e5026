"""The tetrahedron: 4-node (tetra) and 10-node (tetra10) Lagrange elements in Gmsh node order,
and the Bézier basis of their Jacobian determinant.

Reference tetrahedron: corners (0,0,0), (1,0,0), (0,1,0), (0,0,1); barycentric coordinates
λ = (1 - u - v - w, u, v, w). Shape functions: tetra N_i = λ_i; tetra10 corners λ_i (2 λ_i - 1),
edge (a, b) 4 λ_a λ_b, edges in the order of `vascfem.elements.EDGES["tetra"]`.

det J: x is of degree p in ξ, so each column of J = ∂x/∂ξ has degree p - 1 and det J has degree
3 (p - 1): 0 for tetra (constant), 3 for tetra10 (20 Bézier coefficients on the tetrahedron).
"""

from __future__ import annotations

import numpy as np

from vascfem import elements
from vascfem.highorder import bernstein

CORNERS = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
EDGES = elements.EDGES["tetra"]
NODES = {"tetra": CORNERS, "tetra10": np.vstack([CORNERS, CORNERS[EDGES].mean(axis=1)])}
"""Reference coordinates of the nodes, in node order."""

JACOBIAN_DEGREE = {"tetra": 0, "tetra10": 3}
REFERENCE_VOLUME = 1.0 / 6.0

GRAD_BARY = np.array([[-1.0, -1.0, -1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
"""∂λ_i/∂ξ_j (4, 3)."""

ROOT_DOMAIN = CORNERS
"""A sub-domain of the reference element is a tetrahedron given by its 4 corners (4, 3)."""

CHILDREN = np.array([
    (0, 4, 6, 7), (4, 1, 5, 9), (6, 5, 2, 8), (7, 9, 8, 3),
    (4, 6, 7, 9), (4, 6, 5, 9), (6, 7, 9, 8), (6, 5, 9, 8),
])
"""Bey's 1 -> 8 refinement: children as indices into (corners, edge midpoints in EDGES order)."""


def barycentric(xi: np.ndarray) -> np.ndarray:
    """Return λ (..., 4) = (1 - u - v - w, u, v, w) at reference points xi (..., 3)."""
    return np.concatenate([1.0 - xi.sum(axis=-1, keepdims=True), xi], axis=-1)


def shape(cell_type: str, xi: np.ndarray) -> np.ndarray:
    """Return the shape functions N (..., n_nodes) at reference points xi (..., 3)."""
    lam = barycentric(xi)
    if cell_type == "tetra":
        return lam
    return np.concatenate([lam * (2.0 * lam - 1.0), 4.0 * lam[..., EDGES[:, 0]] * lam[..., EDGES[:, 1]]], axis=-1)


def shape_grad(cell_type: str, xi: np.ndarray) -> np.ndarray:
    """Return ∂N_i/∂ξ_j (..., n_nodes, 3) at reference points xi (..., 3)."""
    lam = barycentric(xi)[..., None]
    if cell_type == "tetra":
        return np.broadcast_to(GRAD_BARY, lam.shape[:-2] + (4, 3))
    a, b = EDGES[:, 0], EDGES[:, 1]
    corner = (4.0 * lam - 1.0) * GRAD_BARY
    edge = 4.0 * (lam[..., a, :] * GRAD_BARY[b] + lam[..., b, :] * GRAD_BARY[a])
    return np.concatenate([corner, edge], axis=-2)


def sample_points(cell_type: str, domains: np.ndarray) -> np.ndarray:
    """Return the Bézier interpolation points (D, K, 3) of det J on each sub-domain (D, 4, 3)."""
    return bernstein.lattice(3, JACOBIAN_DEGREE[cell_type]) @ domains


def bezier_basis(cell_type: str, xi: np.ndarray) -> np.ndarray:
    """Return the Bernstein basis of det J (..., K) at reference points xi (..., 3)."""
    return bernstein.bernstein(3, JACOBIAN_DEGREE[cell_type], barycentric(xi))


def lagrange_to_bezier(cell_type: str) -> np.ndarray:
    """Return T (K, K): Bézier coefficients of det J = T @ (det J at `sample_points`)."""
    return bernstein.lagrange_to_bezier(3, JACOBIAN_DEGREE[cell_type])


def subdivide(domains: np.ndarray) -> np.ndarray:
    """Return the 8 children (D, 8, 4, 3) of each sub-domain (D, 4, 3)."""
    nodes = np.concatenate([domains, domains[:, EDGES].mean(axis=2)], axis=1)
    return nodes[:, CHILDREN]
