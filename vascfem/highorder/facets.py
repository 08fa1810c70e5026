"""Boundary facets as maps: P1/P2 triangle and bilinear/biquadratic quad shape functions, the
quadrature rules on their reference cells, and the positions and area normals x_ξ × x_η at the
quadrature points of a whole block of facets at once.

Reference cells: the triangle (ξ, η) = (λ1, λ2) with area 1/2, the quad [-1, 1]². The verification
suites (deviation, volume flux) and the boundary metadata (areas, centroids, normals) all
integrate over the curved facets through `face_quadrature`.
"""

from __future__ import annotations

import numpy as np

from vascfem.geometry.topology import cross3

_A, _B = 0.445948490915965, 0.091576213509771
TRI_POINTS = np.array([(1 - 2 * _A, _A, _A), (_A, 1 - 2 * _A, _A), (_A, _A, 1 - 2 * _A),
                       (1 - 2 * _B, _B, _B), (_B, 1 - 2 * _B, _B), (_B, _B, 1 - 2 * _B)])
TRI_WEIGHTS = np.array([0.223381589678011] * 3 + [0.109951743655322] * 3) / 2.0
"""Degree-4 rule on the reference triangle (area 1/2), barycentric points."""

_G = np.array([-np.sqrt(0.6), 0.0, np.sqrt(0.6)])
_GW = np.array([5.0, 8.0, 5.0]) / 9.0
QUAD_POINTS = np.stack(np.meshgrid(_G, _G, indexing="ij"), -1).reshape(-1, 2)
QUAD_WEIGHTS = np.outer(_GW, _GW).ravel()
"""3 × 3 Gauss rule on [-1, 1]² (exact to degree 5 in each direction)."""

QUAD9_NODES = np.array([(0, 0), (1, 0), (1, 1), (0, 1), (2, 0), (1, 2), (2, 1), (0, 2), (2, 2)])
"""Node k of a quad9 sits at the 1D nodes (-1, 1, 0)[QUAD9_NODES[k]] in (ξ, η) (Gmsh order)."""

_LINEAR_TRIANGLE_GRAD = np.array([(-1, -1), (1, 0), (0, 1)], dtype=np.float64)


def triangle6_basis(bary: np.ndarray) -> np.ndarray:
    """Return (k, 6) P2 shape functions at barycentric points (λ0, λ1, λ2): λi(2λi − 1), 4λiλj."""
    l0, l1, l2 = np.asarray(bary, dtype=np.float64).T
    return np.stack([l0 * (2 * l0 - 1), l1 * (2 * l1 - 1), l2 * (2 * l2 - 1), 4 * l0 * l1, 4 * l1 * l2, 4 * l0 * l2], 1)


def triangle6_basis_grad(bary: np.ndarray) -> np.ndarray:
    """Return (k, 6, 2) derivatives of the P2 shape functions along ξ = λ1, η = λ2."""
    l0, l1, l2 = np.asarray(bary, dtype=np.float64).T
    z = np.zeros_like(l0)
    d_xi = np.stack([1 - 4 * l0, 4 * l1 - 1, z, 4 * (l0 - l1), 4 * l2, -4 * l2], 1)
    d_eta = np.stack([1 - 4 * l0, z, 4 * l2 - 1, -4 * l1, 4 * l1, 4 * (l0 - l2)], 1)
    return np.stack([d_xi, d_eta], 2)


def _lagrange_1d(t: np.ndarray):
    """Return (values, derivatives), each (k, 3), of the quadratic Lagrange basis at nodes -1, 1, 0."""
    v = np.stack([t * (t - 1) / 2, t * (t + 1) / 2, 1 - t * t], 1)
    d = np.stack([t - 0.5, t + 0.5, -2 * t], 1)
    return v, d


def quad_basis_grad(uv: np.ndarray, n_nodes: int) -> np.ndarray:
    """Return (k, n, 2) derivatives of the quad4 (bilinear) or quad9 (biquadratic) basis."""
    if n_nodes == 4:
        s = np.array([(-1, -1), (1, -1), (1, 1), (-1, 1)], dtype=np.float64)
        u, v = uv[:, :1], uv[:, 1:]
        return np.stack([s[:, 0] * (1 + s[:, 1] * v) / 4, s[:, 1] * (1 + s[:, 0] * u) / 4], 2)
    (vu, du), (vv, dv) = _lagrange_1d(uv[:, 0]), _lagrange_1d(uv[:, 1])
    a, b = QUAD9_NODES[:, 0], QUAD9_NODES[:, 1]
    return np.stack([du[:, a] * vv[:, b], vu[:, a] * dv[:, b]], 2)


def quad_basis(uv: np.ndarray, n_nodes: int) -> np.ndarray:
    """Return (k, n) values of the quad4 or quad9 basis on [-1, 1]²."""
    if n_nodes == 4:
        s = np.array([(-1, -1), (1, -1), (1, 1), (-1, 1)], dtype=np.float64)
        return (1 + uv[:, :1] * s[:, 0]) * (1 + uv[:, 1:] * s[:, 1]) / 4
    (vu, _), (vv, _) = _lagrange_1d(uv[:, 0]), _lagrange_1d(uv[:, 1])
    return vu[:, QUAD9_NODES[:, 0]] * vv[:, QUAD9_NODES[:, 1]]


def gauss_rules(n: int):
    """Return ((triangle barycentric points, weights), (quad points, weights)) with n Gauss points
    per direction: the quad's tensor rule, and on the triangle the collapsed (Duffy) rule
    ξ = u, η = (1 − u)·v, dξ dη = (1 − u) du dv, exact to degree 2n − 2."""
    t, w = np.polynomial.legendre.leggauss(n)
    u, v = np.meshgrid((1 + t) / 2, (1 + t) / 2, indexing="ij")
    xi, eta = u.ravel(), ((1 - u) * v).ravel()
    tri_weights = (np.outer(w, w) / 4 * (1 - u)).ravel()
    quad = np.stack(np.meshgrid(t, t, indexing="ij"), -1).reshape(-1, 2)
    return (np.stack([1 - xi - eta, xi, eta], 1), tri_weights), (quad, np.outer(w, w).ravel())


def face_quadrature(x: np.ndarray, face_type: str, rule=None):
    """Return (positions (m, k, 3), area normals x_ξ × x_η (m, k, 3), weights (k,)) at the k points
    of the rule on each face with node coordinates x (m, n, 3); ∫ f dA = Σ_k w_k f(x_k) |n_k|.

    `rule` is (points, weights) on the face's reference cell (triangle: barycentric points; quad:
    points in [-1, 1]²); default the degree-4 triangle rule and the 3 × 3 Gauss quad rule.
    """
    if face_type.startswith("tri"):
        bary, weights = rule or (TRI_POINTS, TRI_WEIGHTS)
        if x.shape[1] == 6:
            basis, grad = triangle6_basis(bary), triangle6_basis_grad(bary)
        else:
            basis, grad = np.asarray(bary, dtype=np.float64), np.broadcast_to(_LINEAR_TRIANGLE_GRAD, (len(bary), 3, 2))
    else:
        uv, weights = rule or (QUAD_POINTS, QUAD_WEIGHTS)
        basis, grad = quad_basis(uv, x.shape[1]), quad_basis_grad(uv, x.shape[1])
    k = len(weights)
    pos = basis @ x
    d = (np.ascontiguousarray(grad.transpose(0, 2, 1)).reshape(2 * k, -1) @ x).reshape(len(x), k, 2, 3)
    return pos, cross3(d[:, :, 0], d[:, :, 1]), np.asarray(weights)
