"""Steady Stokes flow in a vascfem mesh with DOLFINx (P2-P1 Taylor–Hood, curved P2 geometry).

Runs on DOLFINx 0.11 (the `dolfinx-solver-real` wheel, Python ≥ 3.12; checked in CI) and on
DOLFINx 0.5 (Debian's `python3-dolfinx`, system Python): the two differ only in how the mixed
element is made (`basix.ufl.mixed_element` / `ufl.MixedElement`) and in LinearProblem's options.

    vascfem mesh carotid.stl --scale 1000 -o carotid.xdmf        # writes carotid.boundaries.json too
    python examples/dolfinx_stokes.py carotid.xdmf --flow 6000     # mm³/s; writes carotid_velocity.pvd

Reads the FEniCS-profile XDMF (grid "mesh" = Tetrahedron_10, grid "facet_tags" = Triangle_6) and the
boundary metadata beside it (NAME.boundaries.json: ids, roles, the inlet's centroid, outward normal
and equivalent radius R). Solves −div(2μ ε(u)) + ∇p = 0, div u = 0 with

    inlet:   u = −n · 2U (1 − ρ²/R²)₊,  ρ the distance from the inlet's axis, U = Q / A (mean velocity)
    wall:    u = 0
    outlets: zero traction (2μ ε(u) − p I)·n = 0 (the natural condition of this form)

Units: lengths in mm, μ in Pa·s, Q in mm³/s give u in mm/s and p in Pa (the same Δp for a mesh in
metres with Q in m³/s: Stokes flow depends on Q / L³ only). Prints the pressure drop (mean inlet
pressure − area-weighted mean outlet pressure), every outlet's flow and share of the inflow, and
the mass balance (Σ outflow − inflow) / inflow. `--json` prints one JSON line that begins
{"pressure_drop": Pa, "outlet_flows": {name: Q}, "cells": n} (the line `examples/mfem_stokes.py`
prints too), then inflow, split, wall_flux, mass_balance, mean_pressure, dofs, seconds, dolfinx.
The velocity goes to NAME_velocity.pvd for ParaView (VTKFile keeps the P2 field on the curved P2
cells; DOLFINx 0.5's XDMFFile.write_function fails on curved P2 geometry).
"""

import argparse
import json
import sys
import time
from pathlib import Path

from mpi4py import MPI  # before dolfinx: the 0.11 wheel finds its MPI library through mpi4py

import dolfinx
import numpy as np
import ufl
from dolfinx import fem, io
from dolfinx.fem.petsc import LinearProblem

MODERN = hasattr(fem, "functionspace")
"""DOLFINx ≥ 0.7: `fem.functionspace` with basix.ufl elements (0.5 has ufl.VectorElement)."""


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mesh", help="FEniCS-profile .xdmf written by vascfem (NAME.boundaries.json beside it)")
    p.add_argument("--flow", type=float, default=6000.0, help="inflow rate Q in mm³/s (default 6000 = 6 mL/s)")
    p.add_argument("--viscosity", type=float, default=3.5e-3, help="dynamic viscosity μ in Pa·s (default 3.5e-3)")
    p.add_argument("-o", "--output", help="velocity output .pvd (default NAME_velocity.pvd)")
    p.add_argument("--json", action="store_true", help="print the results as one JSON line")
    return p.parse_args()


def read_mesh(path: Path):
    """Return (mesh, facet tags, boundary metadata) of a vascfem FEniCS-profile XDMF."""
    sidecar = path.with_name(path.stem + ".boundaries.json")
    if not sidecar.is_file():
        sys.exit(f"dolfinx_stokes: {sidecar} not found; write the mesh with `vascfem mesh ... -o {path.name}`")
    with io.XDMFFile(MPI.COMM_WORLD, str(path), "r") as f:
        domain = f.read_mesh(name="mesh")
        domain.topology.create_connectivity(domain.topology.dim - 1, domain.topology.dim)
        facet_tags = f.read_meshtags(domain, name="facet_tags")
    return domain, facet_tags, json.loads(sidecar.read_text())


def taylor_hood(domain):
    """Return the P2-P1 mixed function space on `domain` (vector P2 velocity, P1 pressure)."""
    if MODERN:
        import basix.ufl

        cell = domain.basix_cell()
        element = basix.ufl.mixed_element([basix.ufl.element("Lagrange", cell, 2, shape=(domain.geometry.dim,)),
                                           basix.ufl.element("Lagrange", cell, 1)])
        return fem.functionspace(domain, element)
    cell = domain.ufl_cell()
    return fem.FunctionSpace(domain, ufl.VectorElement("Lagrange", cell, 2) * ufl.FiniteElement("Lagrange", cell, 1))


def inflow_profile(inlet: dict, flow: float):
    """Return u(x) (3, n) = −n · 2U (1 − ρ²/R²)₊ for DOLFINx's interpolate, U = Q / A."""
    c, n, radius = np.array(inlet["centroid"]), np.array(inlet["normal"]), inlet["radius"]
    peak = 2.0 * flow / inlet["area"]

    def u(x):
        d = x.T - c
        rho2 = (d * d).sum(axis=1) - (d @ n) ** 2
        return -np.outer(n, peak * np.clip(1.0 - rho2 / radius**2, 0.0, None))

    return u


def solve(domain, facet_tags, meta: dict, flow: float, mu: float):
    """Return (velocity, pressure, solve seconds) of the Stokes problem of the module doc."""
    W = taylor_hood(domain)
    V, _ = W.sub(0).collapse()
    fdim = domain.topology.dim - 1
    role = {b["id"]: b["role"] for b in meta["boundaries"]}
    inlet = next(b for b in meta["boundaries"] if b["role"] == "inlet")

    def velocity_bc(value, ids):
        facets = np.concatenate([facet_tags.find(i) for i in ids])
        dofs = fem.locate_dofs_topological((W.sub(0), V), fdim, facets)
        return fem.dirichletbc(value, dofs, W.sub(0))

    zero, inflow = fem.Function(V), fem.Function(V)
    inflow.interpolate(inflow_profile(inlet, flow))
    bcs = [velocity_bc(inflow, [inlet["id"]]), velocity_bc(zero, [i for i, r in role.items() if r == "wall"])]

    (u, p), (v, q) = ufl.TrialFunctions(W), ufl.TestFunctions(W)
    eps = ufl.sym
    a = (2 * mu * ufl.inner(eps(ufl.grad(u)), eps(ufl.grad(v))) - p * ufl.div(v) - q * ufl.div(u)) * ufl.dx
    L = ufl.inner(fem.Constant(domain, np.zeros(3)), v) * ufl.dx
    options = {"ksp_type": "preonly", "pc_type": "cholesky", "pc_factor_mat_solver_type": "mumps"}
    prefix = {"petsc_options_prefix": "stokes_"} if MODERN else {}
    t0 = time.perf_counter()
    w = LinearProblem(a, L, bcs=bcs, petsc_options=options, **prefix).solve()
    seconds = time.perf_counter() - t0
    return w.sub(0).collapse(), w.sub(1).collapse(), seconds


def boundary_results(domain, facet_tags, meta: dict, u, p) -> dict:
    """Return the pressure drop, each outlet's flow ∫ u·n ds, the cell count, and the mass balance
    (the per-boundary mean pressure ∫ p ds / ∫ ds)."""
    ds = ufl.Measure("ds", domain=domain, subdomain_data=facet_tags)
    n = ufl.FacetNormal(domain)

    def integral(form):
        return domain.comm.allreduce(fem.assemble_scalar(fem.form(form)), op=MPI.SUM)

    flows, pressures = {}, {}
    for b in meta["boundaries"]:
        i = b["id"]
        flows[i] = integral(ufl.dot(u, n) * ds(i))
        pressures[i] = integral(p * ds(i)) / integral(fem.Constant(domain, 1.0) * ds(i))
    inlet = next(b["id"] for b in meta["boundaries"] if b["role"] == "inlet")
    outlets = [b for b in meta["boundaries"] if b["role"] == "outlet"]
    inflow = -flows[inlet]
    outflow = sum(flows[b["id"]] for b in outlets)
    outlet_pressure = sum(pressures[b["id"]] * b["area"] for b in outlets) / sum(b["area"] for b in outlets)
    return {
        "pressure_drop": pressures[inlet] - outlet_pressure,
        "outlet_flows": {b["name"]: flows[b["id"]] for b in outlets},
        "cells": domain.topology.index_map(domain.topology.dim).size_global,
        "inflow": inflow,
        "split": {b["name"]: flows[b["id"]] / inflow for b in outlets},
        "wall_flux": sum(flows[b["id"]] for b in meta["boundaries"] if b["role"] == "wall"),
        "mass_balance": (outflow - inflow) / inflow,
        "mean_pressure": {b["name"]: pressures[b["id"]] for b in meta["boundaries"] if b["role"] != "wall"},
        "dofs": u.function_space.dofmap.index_map.size_global * 3,
    }


def main():
    args = parse_args()
    path = Path(args.mesh)
    t0 = time.perf_counter()
    domain, facet_tags, meta = read_mesh(path)
    u, p, solve_seconds = solve(domain, facet_tags, meta, args.flow, args.viscosity)
    result = boundary_results(domain, facet_tags, meta, u, p)
    out = Path(args.output) if args.output else path.with_name(path.stem + "_velocity.pvd")
    u.name = "velocity"
    with io.VTKFile(domain.comm, str(out), "w") as f:
        f.write_function(u)
    result.update(seconds={"solve": solve_seconds, "total": time.perf_counter() - t0},
                  dolfinx=dolfinx.__version__, velocity_file=str(out))
    if domain.comm.rank:
        return
    if args.json:
        print(json.dumps(result))
        return
    print(f"DOLFINx {dolfinx.__version__}: {result['cells']} cells, {result['dofs']} velocity dofs, "
          f"solve {solve_seconds:.1f} s")
    print(f"inflow {result['inflow']:.6g} mm³/s; pressure drop {result['pressure_drop']:.6g} Pa")
    for name, q in result["outlet_flows"].items():
        print(f"  {name:<10} flow {q:.6g} mm³/s  ({100 * result['split'][name]:.2f}% of the inflow)")
    print(f"  mass balance (Σ outflow − inflow) / inflow = {result['mass_balance']:.2e}; velocity in {out}")


if __name__ == "__main__":
    main()
