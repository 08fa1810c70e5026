"""Block preconditioner for the Newton steps of steady Navier–Stokes (P2-P1 Taylor–Hood, grad-div).

The Newton Jacobian of examples/dolfinx_adapt.py (Flow.navier_stokes) is the saddle-point matrix

    J = [[F, Bᵀ], [B, 0]],  F = 2μ ε:ε + ρ (linearised convection) + γ div div (+ backflow),  B = −div,

as a PETSc nest. `configure` puts FGMRES on the Newton KSP, preconditioned by the block upper triangle

    P = [[F, Bᵀ], [0, S̃]],  P⁻¹ (x_u, x_p) = (F̃⁻¹ (x_u − Bᵀ y_p), y_p),  y_p = S̃⁻¹ x_p,

F̃⁻¹ three GMRES iterations on F preconditioned by GAMG (the rigid-body modes as near-null space,
GMRES/SOR level smoothers; options under "ns_u_"), and S̃ an approximation of the Schur complement
S = −B F⁻¹ Bᵀ on the P1 pressure space: the grad-div / augmented-Lagrangian part (Olshanskii; Heister &
Rapin) plus, optionally, pressure convection–diffusion (PCD, Kay–Loghin–Wathen, in fenapack's BRM1 form):

    S̃⁻¹ = −M_p⁻¹ ((μ + γ) I + κ K_p A_p⁻¹),   K_p = ρ w·∇,

i.e. −(M_p⁻¹ F_p A_p⁻¹ + γ M_p⁻¹) with F_p = μ A_p + K_p for κ = 1, the identity kept exact where A_p carries
the boundary condition: M_p the pressure mass matrix, A_p the pressure Laplacian with p = 0 on the outlets,
w the Newton iterate, ρ read at every Newton step (the continuation changes it). κ = ns_pcd_kp_scale,
default 0: −(μ + γ) M_p⁻¹ alone, which measured better than PCD here.

Measured on the Re 300 Newton Jacobian of the extended R_el 0.85 carotid (45 759 dofs; FGMRES to 1e-6,
right-hand side the residual at 0.7 ρ): with exact (MUMPS) velocity solves, PCD (κ = 1) needs 37 FGMRES
iterations (31 for the Jacobian at 0.7 ρ), κ = 0 33 (29), PETSc's LSC 27 (26); with the default velocity
solve κ = 0 needs 64 (55) FGMRES iterations, 24 CPU s a solve, against 1.4 s for MUMPS's factorisation and
solve of the whole system. The velocity block is the weak half: γ = 300 μ makes it nearly incompressible
elasticity, on which GAMG needs ~50 GMRES iterations per 1e-2 (7 at γ/10); ILU(0) and ILU(1) break down.
"""

from __future__ import annotations

import numpy as np
import ufl
from dolfinx import fem
from dolfinx.fem import petsc
from petsc4py import PETSc


def _ksp(A, prefix: str, defaults: dict) -> PETSc.KSP:
    """A KSP on A with options from PETSc's database under `prefix`, `defaults` where none are given."""
    opts = PETSc.Options()
    for k, v in defaults.items():
        if not opts.hasName(prefix + k):
            opts[prefix + k] = v
    ksp = PETSc.KSP().create(A.comm)
    ksp.setOptionsPrefix(prefix)
    ksp.setOperators(A)
    ksp.setFromOptions()
    return ksp


def _value(c) -> float:
    return float(c.value) if isinstance(c, fem.Constant) else float(c)


class PCD:
    """The Schur complement approximation S̃⁻¹ = −M_p⁻¹ ((μ + γ) I + κ K_p A_p⁻¹) of the module doc.

    `mu`, `gamma`: floats or fem.Constants (read once); `rho`: a fem.Constant (read at each `update`);
    `w`: the velocity Function (the Newton iterate). A_p⁻¹ is one GAMG V-cycle and M_p⁻¹ Jacobi-CG to 1e-6 by
    default (options under `prefix` + "Ap_" / "Mp_"; κ = option `prefix` + "kp_scale", default 0)."""

    def __init__(self, Q, mu, rho, gamma, w, facet_tags, outlet_ids, prefix="ns_pcd_"):
        p, q = ufl.TrialFunction(Q), ufl.TestFunction(Q)
        self.shift = _value(mu) + _value(gamma)
        self.kp_scale = PETSc.Options().getReal(prefix + "kp_scale", 0.0)
        self.Mp = petsc.assemble_matrix(fem.form(p * q * ufl.dx))
        self.Mp.assemble()
        self.ksp_m = _ksp(self.Mp, prefix + "Mp_", {"ksp_type": "cg", "pc_type": "jacobi", "ksp_rtol": 1e-6})
        self.t, self.s = self.Mp.createVecs()
        if not self.kp_scale:  # the default: no A_p, K_p to build
            return
        facets = np.concatenate([facet_tags.find(i) for i in outlet_ids])
        dofs = fem.locate_dofs_topological(Q, Q.mesh.topology.dim - 1, facets)
        bc = fem.dirichletbc(PETSc.ScalarType(0.0), dofs, Q)
        self.outlet_dofs = dofs[dofs < Q.dofmap.index_map.size_local].astype(np.int32)
        self.Ap = petsc.assemble_matrix(fem.form(ufl.inner(ufl.grad(p), ufl.grad(q)) * ufl.dx), bcs=[bc])
        self.Ap.assemble()
        self.kp = fem.form(rho * ufl.dot(w, ufl.grad(p)) * q * ufl.dx)
        self.Kp = petsc.create_matrix(self.kp)
        self.ksp_a = _ksp(self.Ap, prefix + "Ap_", {"ksp_type": "preonly", "pc_type": "gamg"})
        self.z = self.t.duplicate()

    def update(self):
        """Reassemble K_p at the current w and ρ."""
        if not self.kp_scale:
            return
        self.Kp.zeroEntries()
        petsc.assemble_matrix(self.Kp, self.kp)
        self.Kp.assemble()
        self.Kp.scale(self.kp_scale)

    def apply(self, x, y):
        self.t.array[:] = self.shift * x.array_r   # (μ + γ) x
        if self.kp_scale:
            self.s.array[:] = x.array_r
            self.s.array[self.outlet_dofs] = 0.0   # A_p's Dirichlet rows
            self.ksp_a.solve(self.s, self.z)       # z = A_p⁻¹ x
            self.Kp.multAdd(self.z, self.t, self.t)
        self.ksp_m.solve(self.t, y)
        y.scale(-1.0)


class BlockUpper:
    """petsc4py PC (type python) on the nest J = [[F, Bᵀ], [B, 0]]: the block upper triangle of the module doc."""

    def __init__(self, schur, near_null=None, prefix="ns_u_"):
        self.schur, self.near_null, self.prefix = schur, near_null, prefix
        self.ksp_u = None
        self.inner_iterations = []

    def setUp(self, pc):
        _, P = pc.getOperators()
        F, self.Bt = P.getNestSubMatrix(0, 0), P.getNestSubMatrix(0, 1)
        self.iss = P.getNestISs()[0]
        if self.near_null is not None:
            F.setNearNullSpace(self.near_null)
        if self.ksp_u is None:
            self.ksp_u = _ksp(F, self.prefix, {
                "ksp_type": "gmres", "ksp_rtol": 1e-1, "ksp_max_it": 3,
                "pc_type": "gamg", "pc_gamg_threshold": 0.02,
                "mg_levels_ksp_type": "gmres", "mg_levels_ksp_max_it": 3, "mg_levels_pc_type": "sor"})
            self.r = F.createVecLeft()
        self.ksp_u.setOperators(F)
        self.schur.update()

    def apply(self, pc, x, y):
        (xu, xp), (yu, yp) = ([v.getSubVector(i) for i in self.iss] for v in (x, y))
        self.schur.apply(xp, yp)
        self.Bt.mult(yp, self.r)
        self.r.aypx(-1.0, xu)                     # r = x_u − Bᵀ y_p
        self.ksp_u.solve(self.r, yu)
        for v, parts in ((x, (xu, xp)), (y, (yu, yp))):
            for i, part in zip(self.iss, parts):
                v.restoreSubVector(i, part)
        self.inner_iterations.append(self.ksp_u.getIterationNumber())


def configure(ksp, Q, mu, rho, gamma, u, facet_tags, outlet_ids, near_null=None, rtol=1e-6, restart=100,
              prefix="ns_"):
    """Put FGMRES (to `rtol`, restarted every `restart` iterations: it keeps 2 × `restart` vectors) with the
    block preconditioner of the module doc on `ksp`, whose operators are (to be) the nest Jacobian
    [[F, Bᵀ], [B, 0]]. Return the BlockUpper context (its inner_iterations: the velocity solves' iteration
    counts). Inner solvers take options under prefix + "u_", "pcd_Ap_", "pcd_Mp_"; prefix + "pcd_kp_scale"
    (default 0) scales K_p. Call it after the solver's own setFromOptions (which would undo it)."""
    ksp.setType("fgmres")
    ksp.setTolerances(rtol=rtol, atol=1e-30, max_it=500)
    ksp.setGMRESRestart(restart)
    ctx = BlockUpper(PCD(Q, mu, rho, gamma, u, facet_tags, outlet_ids, prefix + "pcd_"), near_null, prefix + "u_")
    pc = ksp.getPC()
    pc.setType(PETSc.PC.Type.PYTHON)
    pc.setPythonContext(ctx)
    return ctx
