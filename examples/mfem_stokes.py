"""Steady Stokes flow in a vascfem mesh with MFEM (PyMFEM): P2-P1 Taylor–Hood on the mixed, curved mesh.

    vascfem mesh carotid.stl --scale 1000 --boundary-layer 1 -o carotid.msh   # writes carotid.boundaries.json too
    python examples/mfem_stokes.py carotid.msh --flow 6000 [--json]            # mm³/s

MFEM reads our Gmsh MSH 4.1 as it is: tet10 core and wedge18 layer (the prisms kept), order-2 nodes (the
curved wall), boundary attributes = our facet ids, element attributes core 1 / layer 2. The problem is
`examples/dolfinx_stokes.py`'s: −div(2μ ε(u)) + ∇p = 0, div u = 0 with

    inlet:   u = −n · 2U (1 − ρ²/R²)₊,  ρ the distance from the inlet's axis, U = Q / A (mean velocity)
    wall:    u = 0
    outlets: zero traction (2μ ε(u) − p I)·n = 0 (the natural condition of this form)

with the inlet's centroid, outward normal, area A and equivalent radius R from NAME.boundaries.json.
`--viscous gradient` takes μ ∇u : ∇v instead of 2μ ε(u) : ε(v); its natural outlet condition
μ ∂u/∂n − p n = 0 is the one Poiseuille flow satisfies exactly (the symmetric form's tangential
traction μ ∂u_n/∂r is not zero for Poiseuille), so the Poiseuille test uses it.

The saddle-point system [[A, −Bᵀ], [−B, 0]] (A the H1³ vector block, B = (div u, q)) is assembled by
MFEM with the essential velocity dofs eliminated and solved by MFEM's MINRES with the block-diagonal
preconditioner diag(GS(A), diag(M_p / μ)⁻¹): one symmetric Gauss–Seidel sweep on A (MFEM's GSSmoother)
and Jacobi on the P1 pressure mass matrix M_p / μ, which is spectrally equivalent to the Schur complement
(Elman, Silvester & Wathen). All of it ships with the PyMFEM wheel (serial MFEM: no hypre, no
UMFPack); the iterations grow with the mesh (measured: ~220 on the test tube, 524 on the carotid at
R_el 0.5, 26-70 s on 2 shared cores). Prints the pressure drop (mean inlet pressure − area-weighted
mean outlet pressure), each outlet's flow and the mass balance; `--json` prints one line
{"pressure_drop": Pa, "outlet_flows": {name: Q}, "cells": n, ...}. Units as the DOLFINx example's.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import mfem.ser as mfem
import numpy as np


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mesh", help="Gmsh .msh written by vascfem (NAME.boundaries.json beside it)")
    p.add_argument("--flow", type=float, default=6000.0, help="inflow rate Q in mm³/s (default 6000 = 6 mL/s)")
    p.add_argument("--viscosity", type=float, default=3.5e-3, help="dynamic viscosity μ in Pa·s (default 3.5e-3)")
    p.add_argument("--viscous", choices=("symmetric", "gradient"), default="symmetric",
                   help="viscous term: 2μ ε(u):ε(v) (default, as the DOLFINx example) or μ ∇u:∇v")
    p.add_argument("--tolerance", type=float, default=1e-10, help="MINRES relative tolerance (default 1e-10)")
    p.add_argument("--json", action="store_true", help="print the results as one JSON line")
    return p.parse_args(argv)


def read_mesh(path: Path):
    """Return (MFEM mesh, boundary metadata) of a vascfem .msh and its NAME.boundaries.json."""
    sidecar = path.with_name(path.stem + ".boundaries.json")
    if not path.is_file():
        sys.exit(f"mfem_stokes: {path} not found")
    if not sidecar.is_file():
        sys.exit(f"mfem_stokes: {sidecar} not found; write the mesh with `vascfem mesh ... -o {path.name}`")
    return mfem.Mesh(str(path), 1, 1), json.loads(sidecar.read_text())


def marker(mesh, ids) -> mfem.intArray:
    """Return MFEM's boundary-attribute marker: 1 for the attributes in `ids`, 0 elsewhere."""
    n = mesh.bdr_attributes.Max()
    return mfem.intArray([1 if i + 1 in ids else 0 for i in range(n)])


class InflowProfile(mfem.VectorPyCoefficient):
    """u(x) = −n · 2U (1 − ρ²/R²)₊, U = Q / A: the DOLFINx example's inflow."""

    def __init__(self, inlet: dict, flow: float):
        super().__init__(3)
        self.c, self.n, self.radius = np.array(inlet["centroid"]), np.array(inlet["normal"]), inlet["radius"]
        self.peak = 2.0 * flow / inlet["area"]

    def EvalValue(self, x):
        d = np.asarray(x) - self.c
        rho2 = d @ d - (d @ self.n) ** 2
        return -self.n * self.peak * max(1.0 - rho2 / self.radius**2, 0.0)


def solve(mesh, meta: dict, flow: float, mu: float, viscous: str = "symmetric", tolerance: float = 1e-10):
    """Return (u, p, info): the velocity and pressure GridFunctions of the module doc's problem and
    the solver's figures (dofs, iterations, seconds)."""
    dim = mesh.Dimension()
    V = mfem.FiniteElementSpace(mesh, mfem.H1_FECollection(2, dim), dim)
    Q = mfem.FiniteElementSpace(mesh, mfem.H1_FECollection(1, dim))
    inlet = next(b for b in meta["boundaries"] if b["role"] == "inlet")
    walls = [b["id"] for b in meta["boundaries"] if b["role"] == "wall"]

    u, p = mfem.GridFunction(V), mfem.GridFunction(Q)
    u.space, p.space = V, Q  # a GridFunction does not own its space: it must not be collected before them
    u.Assign(0.0)
    p.Assign(0.0)
    u.ProjectBdrCoefficient(InflowProfile(inlet, flow), marker(mesh, [inlet["id"]]))
    u.ProjectBdrCoefficient(mfem.VectorConstantCoefficient(mfem.Vector([0.0] * dim)), marker(mesh, walls))
    essential = mfem.intArray()
    V.GetEssentialTrueDofs(marker(mesh, [inlet["id"]] + walls), essential)

    # MFEM keeps pointers to the coefficients: each is held by a name until the forms are assembled
    viscosity, zero, minus_one, inverse_viscosity = (mfem.ConstantCoefficient(c) for c in (mu, 0.0, -1.0, 1.0 / mu))
    a = mfem.BilinearForm(V)
    a.AddDomainIntegrator(mfem.ElasticityIntegrator(zero, viscosity)
                          if viscous == "symmetric" else mfem.VectorDiffusionIntegrator(viscosity))
    a.Assemble()
    b = mfem.MixedBilinearForm(V, Q)
    b.AddDomainIntegrator(mfem.VectorDivergenceIntegrator(minus_one))
    b.Assemble()
    m = mfem.BilinearForm(Q)
    m.AddDomainIntegrator(mfem.MassIntegrator(inverse_viscosity))
    m.Assemble()
    m.Finalize()

    zero_u, zero_p = mfem.Vector(V.GetTrueVSize()), mfem.Vector(Q.GetTrueVSize())
    zero_u.Assign(0.0)
    zero_p.Assign(0.0)
    A, X, F = mfem.SparseMatrix(), mfem.Vector(), mfem.Vector()
    a.FormLinearSystem(essential, u, zero_u, A, X, F)
    B, Xq, G = mfem.SparseMatrix(), mfem.Vector(), mfem.Vector()
    b.FormRectangularLinearSystem(essential, mfem.intArray(), u, zero_p, B, Xq, G)
    Bt = mfem.Transpose(B)

    offsets = mfem.intArray([0, V.GetTrueVSize(), V.GetTrueVSize() + Q.GetTrueVSize()])
    system = mfem.BlockOperator(offsets)
    system.SetBlock(0, 0, A)
    system.SetBlock(0, 1, Bt)
    system.SetBlock(1, 0, B)
    rhs, x = mfem.BlockVector(offsets), mfem.BlockVector(offsets)
    rhs.GetBlock(0).Assign(F)
    rhs.GetBlock(1).Assign(G)
    x.Assign(0.0)
    x.GetBlock(0).Assign(X)

    t0 = time.perf_counter()
    velocity_solver = mfem.GSSmoother(A)
    pressure_solver = mfem.DSmoother(m.SpMat())
    preconditioner = mfem.BlockDiagonalPreconditioner(offsets)
    preconditioner.SetDiagonalBlock(0, velocity_solver)
    preconditioner.SetDiagonalBlock(1, pressure_solver)
    minres = mfem.MINRESSolver()
    minres.SetRelTol(tolerance)
    minres.SetAbsTol(0.0)
    minres.SetMaxIter(20000)
    minres.SetOperator(system)
    minres.SetPreconditioner(preconditioner)
    minres.Mult(rhs, x)
    seconds = time.perf_counter() - t0
    if not minres.GetConverged():
        sys.exit(f"mfem_stokes: MINRES did not converge in {minres.GetNumIterations()} iterations "
                 f"(residual {minres.GetFinalNorm():.3g}); try a larger --tolerance")
    u.Assign(x.GetBlock(0))  # a conforming space: true dofs = dofs (RecoverFEMSolution assumes X aliases u)
    p.Assign(x.GetBlock(1))
    info = {"velocity_dofs": V.GetTrueVSize(), "pressure_dofs": Q.GetTrueVSize(),
            "minres_iterations": minres.GetNumIterations(), "solve_seconds": round(seconds, 2)}
    return u, p, info


BOUNDARY_ORDER = 8
"""Extra quadrature order of the boundary integrals (order = 1 + 8 = 9): u·n |J| on a curved quad9 cap face of
a prism is of degree 5 in each direction, beyond MFEM's default rule for it (with that rule the outflows of a
tube with prisms missed the inflow by 1e-6 relative, without prisms by 1e-14; with this one by 1e-14 both)."""


def boundary_integral(mesh, ones, boundary_id: int, integrator) -> float:
    """Return ∫ f ds over one boundary id: the boundary linear form of `integrator` on the P1 space applied
    to the constant 1 (`ones`), with a quadrature of order 1 + BOUNDARY_ORDER."""
    lf = mfem.LinearForm(ones.FESpace())
    selected = marker(mesh, [boundary_id])  # MFEM keeps pointers to the marker and the integrator's coefficient
    lf.AddBoundaryIntegrator(integrator, selected)
    lf.Assemble()
    return lf(ones)


def boundary_results(mesh, meta: dict, u, p) -> dict:
    """Return per boundary id its flow ∫ u·n ds and mean pressure ∫ p ds / ∫ ds, and the summary.
    The flow's sign follows our outward normals: MFEM's boundary-element normal is flipped where ∫ n ds
    points against the boundary's outward normal in NAME.boundaries.json."""
    ones = mfem.GridFunction(p.FESpace())
    ones.Assign(1.0)
    velocity, pressure, one = mfem.VectorGridFunctionCoefficient(u), mfem.GridFunctionCoefficient(p), mfem.ConstantCoefficient(1.0)
    axes = [mfem.VectorConstantCoefficient(mfem.Vector([float(k == j) for j in range(3)])) for k in range(3)]

    def integral(i, coefficient, normal=False):
        kind = mfem.BoundaryNormalLFIntegrator if normal else mfem.BoundaryLFIntegrator
        return boundary_integral(mesh, ones, i, kind(coefficient, 1, BOUNDARY_ORDER))

    flows, pressures = {}, {}
    for b in meta["boundaries"]:
        i = b["id"]
        flows[i] = integral(i, velocity, normal=True)
        pressures[i] = integral(i, pressure) / integral(i, one)
        if "normal" in b:
            flows[i] *= np.sign(np.array([integral(i, e, normal=True) for e in axes]) @ np.array(b["normal"]))
    inlet = next(b["id"] for b in meta["boundaries"] if b["role"] == "inlet")
    outlets = [b for b in meta["boundaries"] if b["role"] == "outlet"]
    inflow = -flows[inlet]
    outflow = sum(flows[b["id"]] for b in outlets)
    outlet_pressure = sum(pressures[b["id"]] * b["area"] for b in outlets) / sum(b["area"] for b in outlets)
    return {
        "pressure_drop": pressures[inlet] - outlet_pressure,
        "outlet_flows": {b["name"]: flows[b["id"]] for b in outlets},
        "cells": mesh.GetNE(),
        "inflow": inflow,
        "split": {b["name"]: flows[b["id"]] / inflow for b in outlets},
        "mass_balance": (outflow - inflow) / inflow,
        "mean_pressure": {b["name"]: pressures[b["id"]] for b in meta["boundaries"] if b["role"] != "wall"},
    }


def main(argv=None):
    args = parse_args(argv)
    mesh, meta = read_mesh(Path(args.mesh))
    u, p, info = solve(mesh, meta, args.flow, args.viscosity, args.viscous, args.tolerance)
    result = boundary_results(mesh, meta, u, p) | info
    if args.json:
        print(json.dumps(result))
        return
    print(f"{result['cells']} cells, {info['velocity_dofs']} + {info['pressure_dofs']} dofs; MINRES "
          f"{info['minres_iterations']} iterations, {info['solve_seconds']} s")
    print(f"inflow {result['inflow']:.6g} mm³/s; pressure drop {result['pressure_drop']:.6g} Pa")
    for name, q in result["outlet_flows"].items():
        print(f"  {name:<10} flow {q:.6g} mm³/s  ({100 * result['split'][name]:.2f}% of the inflow)")
    print(f"  mass balance (Σ outflow − inflow) / inflow = {result['mass_balance']:.2e}")


if __name__ == "__main__":
    main()
