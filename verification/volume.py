"""Mesh counts and volumes: Σ ∫ det J over the cells, and the volume enclosed by the reference wall
T0 closed by the mesh's caps, by the divergence theorem V = (1/3)∮ x·n dA.

The flux quadrature is exact for straight and P2 faces (x·(x_ξ × x_η) has degree 4 on a triangle6
and (5, 5) on a quad9).
"""

from __future__ import annotations

import numpy as np

from vascfem.model import WALL_ID, VolumeMesh

from vascfem.highorder.facets import face_quadrature
from vascfem.highorder.jacobian import element_volumes
from verification.boundary import Boundary


def face_flux(points: np.ndarray, faces: np.ndarray, face_type: str, origin=np.zeros(3)) -> np.ndarray:
    """Return (1/3)∫ (x − origin)·n dA per face (n dA = x_ξ × x_η dξ dη, the face's own orientation)."""
    return flux(points[faces] - origin, face_type)


def flux(x: np.ndarray, face_type: str) -> np.ndarray:
    """Return (1/3)∫ x·n dA per face from its node coordinates x (m, k, 3)."""
    if not len(x):
        return np.zeros(0)
    pos, n, weights = face_quadrature(x, face_type)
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
