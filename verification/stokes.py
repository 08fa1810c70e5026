"""Steady Stokes flow in a straight tube with Taylor–Hood P2-P1 (scikit-fem), against Poiseuille.

The check a solver user cares about: on our P2 mesh the discrete flow matches the exact one.
Tube along z from 0 to L, radius R, viscosity mu, mean velocity U:
    u_z = 2U (1 - r²/R²),  p = 8 mu U (L - z) / R²,  WSS = 4 mu U / R.
Inlet (z = 0): the exact profile imposed at the velocity nodes; wall: no-slip; outlet: do-nothing
(mu du/dn - p n = 0, which Poiseuille flow satisfies). Weak form: mu (grad u, grad v) - (p, div v)
- (div u, q) = 0, solved through its pressure Schur complement (`_solve_stokes`). The mesh enters
skfem through the node-order table (`node_order` "skfem" row); geometry is isoparametric
(MeshTet2), so curved wall nodes make a curved wall. Needs scikit-fem (the `test` extra).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse.linalg as spl
from skfem import Basis, BilinearForm, ElementTetP1, ElementTetP2, ElementVector, FacetBasis, Functional, MeshTet2
from skfem.helpers import dot, grad

from vascfem.volume.blocks import merge_by_type
from vascfem.base.node_order import to_format
from vascfem.errors import BadInputError, VerificationError
from vascfem.model import WALL_ID, VolumeMesh


def facet_index(mesh: MeshTet2, triangles: np.ndarray) -> np.ndarray:
    """Return skfem facet indices of triangles given by their 3 corner vertex ids."""
    n = np.int64(mesh.nvertices)
    key = lambda f: (f[0] * n + f[1]) * n + f[2]  # noqa: E731
    facets = np.sort(mesh.facets, axis=0).astype(np.int64)
    order = np.argsort(key(facets))
    wanted = key(np.sort(triangles, axis=1).T.astype(np.int64))
    pos = np.searchsorted(key(facets)[order], wanted)
    found = order[np.minimum(pos, len(order) - 1)]
    if not np.array_equal(key(facets[:, found]), wanted):
        raise BadInputError("a boundary facet of the mesh is not a face of its tetrahedra")
    return found


def to_skfem(mesh: VolumeMesh) -> MeshTet2:
    """Return the skfem MeshTet2 of an all-tet10 VolumeMesh (corner vertices first)."""
    blocks = merge_by_type(mesh.cells)
    if mesh.order != 2 or [b.type for b in blocks] != ["tetra10"]:
        raise BadInputError("the Stokes check needs an all-tetra10 mesh; split prisms first "
                            "(vascfem.highorder.prism_split.split_prisms)")
    t = to_format(blocks[0].data, "tetra10", "skfem")
    m = MeshTet2(mesh.points.T, t.T)
    if m.nvertices != mesh.n_vertices or not np.allclose(m.p[:, :m.nvertices], mesh.points[:mesh.n_vertices].T):
        raise BadInputError("the mesh's first n_vertices points are not its corner vertices")
    return m


def _solve_stokes(basis_u: Basis, inlet: np.ndarray, wall: np.ndarray, mu: float, inflow) -> tuple[np.ndarray, np.ndarray]:
    """Return (u, p) dof vectors of Taylor–Hood Stokes with u = (0, 0, inflow(x, y)) on the inlet
    facets, u = 0 on the wall facets, do-nothing elsewhere.

    mu (grad u, grad v) decouples into one scalar P2 Laplacian A per component (vector dofs are
    interleaved: dof 3i + c is component c of scalar dof i), so with B_c = (d_c u, q) the pressure
    solves the Schur system (CG, pressure-mass preconditioner) sum_c B_c A^-1 B_c^T p = sum_c B_c A^-1 (A_IF g_c) - B_cF g_c
    and u_c = A^-1 (B_c^T p - A_IF g_c) on the free dofs I."""
    basis_s = basis_u.with_element(ElementTetP2())
    basis_p = basis_u.with_element(ElementTetP1())

    @BilinearForm
    def laplace(u, v, _):
        return mu * dot(grad(u), grad(v))

    A = laplace.assemble(basis_s).tocsr()
    Bs = [BilinearForm(lambda u, q, _, c=c: grad(u)[c] * q).assemble(basis_s, basis_p).tocsr() for c in range(3)]
    fixed = np.union1d(basis_s.get_dofs(inlet).all(), basis_s.get_dofs(wall).all())
    free = np.setdiff1d(np.arange(basis_s.N), fixed)
    g = np.zeros((3, basis_s.N))
    inlet_dofs = np.setdiff1d(basis_s.get_dofs(inlet).all(), basis_s.get_dofs(wall).all())
    g[2, inlet_dofs] = inflow(*basis_s.doflocs[:2, inlet_dofs])
    lu = spl.splu(A[free][:, free].tocsc())
    lifted = [lu.solve(A[free][:, fixed] @ g[c, fixed]) for c in range(3)]
    BI = [B[:, free].tocsr() for B in Bs]
    schur = spl.LinearOperator((basis_p.N, basis_p.N), dtype=float,
                               matvec=lambda p: sum(BI[c] @ lu.solve(BI[c].T @ p) for c in range(3)))
    mass = BilinearForm(lambda p, q, _: p * q / mu).assemble(basis_p)
    rhs = sum(BI[c] @ lifted[c] - Bs[c][:, fixed] @ g[c, fixed] for c in range(3))
    p, info = spl.cg(schur, rhs, rtol=1e-12, atol=0.0, M=spl.LinearOperator(mass.shape, spl.splu(mass.tocsc()).solve),
                     maxiter=1000)
    if info:
        raise VerificationError(f"the Stokes pressure iteration did not converge ({info} iterations)")
    u = np.zeros(basis_u.N)
    for c in range(3):
        uc = g[c].copy()
        uc[free] = lu.solve(BI[c].T @ p) - lifted[c]
        u[c::3] = uc
    return u, p


def poiseuille_check(mesh: VolumeMesh, radius: float, length: float, mu: float = 1.0, mean_velocity: float = 1.0,
                     wall_id: int = WALL_ID, inlet_id: int = 2) -> dict:
    """Return the relative errors of a Taylor–Hood Stokes solve on `mesh` against Poiseuille flow.

    velocity_error = ||u_h - u||_L2 / ||u||_L2 over the mesh; wss_error = || |tau_h| - tau ||_L2(wall)
    / ||tau||_L2(wall) with tau = mu (grad u + grad u^T) n minus its normal part; pressure_drop_error
    = |(mean p_h on inlet) - 8 mu U L / R²| / (8 mu U L / R²); plus sizes."""
    m = to_skfem(mesh)
    facets = merge_by_type(mesh.facets)
    tri = next(b for b in facets if b.type == "triangle6")
    wall = facet_index(m, tri.data[tri.tags == wall_id, :3])
    inlet = facet_index(m, tri.data[tri.tags == inlet_id, :3])
    U, R = mean_velocity, radius
    element_u = ElementVector(ElementTetP2())
    basis_u = Basis(m, element_u, intorder=4)
    u_h, p_h = _solve_stokes(basis_u, inlet, wall, mu, lambda x, y: 2 * U * (1 - (x**2 + y**2) / R**2))
    basis_p = basis_u.with_element(ElementTetP1())

    def exact_u(x):
        r2 = x[0] ** 2 + x[1] ** 2
        return np.array([0 * r2, 0 * r2, 2 * U * (1 - r2 / R**2)])

    tau_exact = 4 * mu * U / R

    def wall_shear(w):
        g = w["u"].grad
        traction = mu * np.einsum("ij...,j...->i...", g + np.swapaxes(g, 0, 1), w.n)
        shear = traction - np.einsum("i...,i...->...", traction, w.n) * w.n
        return np.sqrt(np.sum(shear**2, axis=0))

    uh = basis_u.interpolate(u_h)
    err_u = Functional(lambda w: np.sum((w["u"].value - exact_u(w.x)) ** 2, axis=0)).assemble(basis_u, u=uh)
    norm_u = Functional(lambda w: np.sum(exact_u(w.x) ** 2, axis=0)).assemble(basis_u)
    fb_wall = FacetBasis(m, element_u, facets=wall, intorder=4)
    err_wss = Functional(lambda w: (wall_shear(w) - tau_exact) ** 2).assemble(fb_wall, u=fb_wall.interpolate(u_h))
    wall_area = Functional(lambda w: 1.0 + 0 * w.x[0]).assemble(fb_wall)
    fb_in = FacetBasis(m, ElementTetP1(), facets=inlet, intorder=4)
    p_in = Functional(lambda w: w["p"].value).assemble(fb_in, p=fb_in.interpolate(p_h))
    inlet_area = Functional(lambda w: 1.0 + 0 * w.x[0]).assemble(fb_in)
    drop = 8 * mu * U * length / R**2
    return {
        "velocity_error": float(np.sqrt(err_u / norm_u)),
        "wss_error": float(np.sqrt(err_wss / (tau_exact**2 * wall_area))),
        "pressure_drop_error": float(abs(p_in / inlet_area - drop) / drop),
        "wall_area": float(wall_area),
        "n_cells": int(m.t.shape[1]),
        "n_velocity_dofs": int(basis_u.N),
        "n_pressure_dofs": int(basis_p.N),
    }
