"""Mesh counts and volumes: Σ ∫ det J over the cells, and the volume enclosed by the reference wall
T0 closed by the mesh's caps, by the divergence theorem V = (1/3)∮ x·n dA.

The flux quadrature is exact for straight and P2 faces (x·(x_ξ × x_η) has degree 4 on a triangle6
and (5, 5) on a quad9).
"""

from __future__ import annotations

import numpy as np

from vascfem.model import WALL_ID, VolumeMesh

from verification.boundary import Boundary, triangle6_basis, triangle6_basis_grad
from vascfem.highorder.jacobian import element_volumes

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


def _lagrange_1d(t: np.ndarray):
    """Return (values, derivatives), each (k, 3), of the quadratic Lagrange basis at nodes -1, 1, 0."""
    v = np.stack([t * (t - 1) / 2, t * (t + 1) / 2, 1 - t * t], 1)
    d = np.stack([t - 0.5, t + 0.5, -2 * t], 1)
    return v, d


QUAD9_NODES = np.array([(0, 0), (1, 0), (1, 1), (0, 1), (2, 0), (1, 2), (2, 1), (0, 2), (2, 2)])
"""Node k of a quad9 sits at the 1D nodes (-1, 1, 0)[QUAD9_NODES[k]] in (ξ, η) (Gmsh order)."""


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


def face_flux(points: np.ndarray, faces: np.ndarray, face_type: str, origin=np.zeros(3)) -> np.ndarray:
    """Return (1/3)∫ (x − origin)·n dA per face (n dA = x_ξ × x_η dξ dη, the face's own orientation)."""
    return flux(points[faces] - origin, face_type)


def flux(x: np.ndarray, face_type: str) -> np.ndarray:
    """Return (1/3)∫ x·n dA per face from its node coordinates x (m, k, 3)."""
    if not len(x):
        return np.zeros(0)
    if face_type.startswith("tri"):
        bary = TRI_POINTS
        if x.shape[1] == 6:
            basis, grad = triangle6_basis(bary), triangle6_basis_grad(bary)
        else:
            basis = bary
            grad = np.broadcast_to(np.array([(-1, -1), (1, 0), (0, 1)], dtype=np.float64), (len(bary), 3, 2))
        weights = TRI_WEIGHTS
    else:
        basis, grad = quad_basis(QUAD_POINTS, x.shape[1]), quad_basis_grad(QUAD_POINTS, x.shape[1])
        weights = QUAD_WEIGHTS
    k = len(weights)
    pos = basis @ x
    d = (np.ascontiguousarray(grad.transpose(0, 2, 1)).reshape(2 * k, -1) @ x).reshape(len(x), k, 2, 3)
    n = np.cross(d[:, :, 0], d[:, :, 1])
    return ((pos * n).sum(axis=2) @ weights) / 3.0


def volume_summary(mesh: VolumeMesh, boundary: Boundary, reference=None) -> dict:
    """Return the mesh volume Σ ∫ det J, and with a reference wall T0 the volume it encloses with the
    mesh's caps and the relative error (V_mesh − V_ref) / V_ref.

    T0's orientation is taken from the mesh: fluxes are measured from the mesh centroid, and T0 is
    flipped when its wall flux has the opposite sign of the mesh wall's.
    """
    out = {"cells": {b.type: int(len(b.data)) for b in mesh.cells},
           "facets": {b.type: int(len(b.data)) for b in mesh.facets},
           "points": int(len(mesh.points)), "order": int(mesh.order)}
    per_block = {b.type: element_volumes(mesh.points, b.data, b.type) for b in mesh.cells}
    out["volume"] = float(sum(v.sum() for v in per_block.values()))
    out["volume_by_type"] = {t: float(v.sum()) for t, v in per_block.items()}
    if reference is None:
        return out
    origin = mesh.points[: mesh.n_vertices].mean(axis=0)
    wall_flux = caps_flux = 0.0
    for t, faces in boundary.faces.items():
        flux = face_flux(mesh.points, faces, t, origin)
        wall = boundary.tags[t] == WALL_ID
        wall_flux += flux[wall].sum()
        caps_flux += flux[~wall].sum()
    tri = reference.triangles[reference.ids == WALL_ID] if (reference.ids == WALL_ID).any() else reference.triangles
    ref_flux = face_flux(reference.points, tri, "triangle", origin).sum()
    if np.sign(ref_flux) != np.sign(wall_flux):
        ref_flux = -ref_flux
    ref_volume = float(ref_flux + caps_flux)
    out["reference_volume"] = ref_volume
    out["volume_error"] = float((out["volume"] - ref_volume) / ref_volume) if ref_volume else None
    return out
