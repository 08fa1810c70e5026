"""Solution-adaptive meshing with DOLFINx: solve, `vascfem adapt`, solve again (steady Stokes or Navier–Stokes).

Runs on DOLFINx 0.11 (the `dolfinx-solver-real` wheel, Python ≥ 3.12; `mpi4py.MPI` is imported before
`dolfinx`) and calls the `vascfem` command (any Python: `--vascfem CMD`, default `vascfem` on PATH) for
the meshes:

    python examples/dolfinx_adapt.py carotid_bifurcation.stl --scale 1000 --model navier-stokes \\
        --vascfem /path/to/venv/bin/vascfem --workdir adapt_ns --json

Cycle 0 meshes the surface (`vascfem mesh --rel R --boundary-layer K -o W/cycle0.xdmf`, the FEniCS
profile: prisms split into tet10) and solves on it; then each cycle k = 1..--cycles writes the velocity
(`XDMFFile.write_function`, P2 on the P2 geometry, W/cycle{k-1}_velocity.xdmf), runs
`vascfem adapt SURFACE --solution W/cycle{k-1}_velocity.xdmf --field velocity --cells N_k` (N_k from
--cells, or the first mesh's cells × --growth^k) and solves on the new mesh.

Problem (as examples/dolfinx_stokes.py; lengths in mm after --scale, μ in Pa·s, u in mm/s, p in Pa):
P2-P1 Taylor–Hood, parabolic inflow on the inlet (NAME.boundaries.json: centroid, normal, radius),
no-slip wall, zero traction at the outlets. `stokes`: −div(2μ ε(u)) + ∇p = 0; `navier-stokes` adds
ρ (∇u) u (ρ = --density in kg/m³, i.e. ρ·1e-6 kg/mm³ × 1e3 in these units), Newton (PETSc SNES) from the
Stokes solution. The flow: --flow Q (mm³/s), or by default Q from --reynolds (Re = ρ U D / μ at the
inlet, U = Q/A the mean velocity, D = 2R): 300 gives Q ≈ 3.9 mL/s on the carotid. The momentum equation of
`navier-stokes` carries grad-div stabilisation γ ∫ (div u)(div v) dx, γ = --grad-div × ρ U D (default 1: γ =
1.05 Pa·s = 300 μ at Re 300; in the residual and the Jacobian). It is consistent (div u = 0 holds for the exact
solution) but not for the discrete one: P2-P1 keeps div u only weakly, and γ penalises the rest. Measured on the
R_el 0.85 carotid with flow extensions (`--mesh-option '--flow-extension-inlet 5 --flow-extension-outlet 10'`,
given to mesh and adapt alike; the inflow is then set on the extension's inlet; 45 759 dofs): with γ the density
continuation goes from Re 200 to 300 in one step of 8 Newton iterations (Δp 737.6 Pa, mean WSS 3.435 Pa at
Re 300), where plain Galerkin (`--grad-div 0`) stalls at Re 272 (282 by arclength continuation: the branch
does not turn, Newton's reach shrinks; benchmarks/README.md, "Navier–Stokes at Re 300"). It is a different
answer on that mesh: at Re 200 Δp 604.7 Pa against plain Galerkin's 588.6 (+2.7 %), mean WSS 3.025 against
3.181 Pa (−4.9 %), the first outlet's share 0.394 against 0.379; γ = 0.1 ρUD gives Δp +2.6 %, 0.01 ρUD +1.5 %
(neither takes the step from Re 200 to 300). γ in the Jacobian only (the plain answer kept) and plain Newton
at Re 300 started from the grad-div solution both fail. The three adapt cycles at Re 300 on that setup
(`--cycles 3`, the same cell budget) all converge: Δp 737.6, 728.2, 742.5, 763.5 Pa, mean WSS 3.435, 3.467,
3.516, 3.510 Pa (MUMPS; on the iterative solver see below).
`--continuation pseudo-transient` takes pseudo-time steps at the full ρ instead (measured without γ: Re 100 on
the R_el 0.85 carotid in 17 steps; at Re 300 the steps do not settle).

Linear solver (--solver): `direct` = MUMPS LU of the block matrix; `iterative` = PETSc on the nested blocks:
for Stokes MINRES with a block-diagonal preconditioner, one V-cycle of smoothed-aggregation AMG (GAMG, the
rigid-body modes as near-null space) on the velocity block and Jacobi on the pressure mass matrix scaled by
1/μ; for the Newton steps of Navier–Stokes FGMRES with the block upper triangle of examples/ns_blocks.py:
three GAMG-preconditioned GMRES iterations on the velocity block and the grad-div Schur approximation
−(μ + γ) M_p⁻¹. `auto` (default) is direct below --direct-below velocity+pressure dofs and for Navier–Stokes.
The iterative solver keeps the matrices and the AMG hierarchy only and gives MUMPS's answer, but takes longer:
Navier–Stokes at Re 300 on the extended R_el 0.85 carotid (45 759 dofs) follows MUMPS's Newton path to Δp and
mean WSS within 4e-16 and 2e-15, in 1 408 CPU s and 286 MB against MUMPS's 131 CPU s and 561 MB (55–120 FGMRES
iterations a Newton step: GAMG is weak on the velocity block, which γ = 300 μ makes a nearly incompressible
elasticity operator); Re 50 on the R_el 0.85 carotid: 162 against 29 CPU s, 224 against 447 MB. Where memory
is short, MUMPS out of core is faster: `--mumps-ooc` writes MUMPS's factors to disk (MUMPS_OOC_TMPDIR, default
/tmp) and keeps only the active fronts in memory (the same answer; the extended carotid at Re 300, R_el 0.6,
104 918 dofs: 622 MB peak against 1.36 GB in core, 170 against 178 s; R_el 0.45, 229 219 dofs: 1.24 GB against
3.31 GB, 590 against 464 CPU s). `auto` turns it on for Navier–Stokes from --direct-below dofs. `--mumps-blr
EPS` (block low-rank factors, an approximate LU preconditioning GMRES) saved 8 % at R_el 0.6 (1.25 GB at EPS
1e-5, 2–3 GMRES iterations a Newton step) and nothing beside out of core.

Each cycle prints (and with --json one JSON line per cycle) the cells (DOLFINx's tet10, and the
hybrid cells vascfem counted), the dofs, the pressure drop (mean inlet pressure − area-weighted mean
outlet pressure), the outlet split, and the wall shear stress τ = σn − (σn·n)n, σ = 2μ ε(u): its mean
over the wall ∫|τ| ds / ∫ ds (Pa) and its L2 norm (∫|τ|² ds)^½ (Pa·mm). With --wall-data it also
writes W/cycle{k}_wall.npz (and the velocity of the last cycle too): the wall vertices, triangles and τ there (a lumped L2 projection onto
P1 over the wall) and their lumped area weights, which `benchmarks/adaptivity.py` compares across meshes.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

from mpi4py import MPI  # before dolfinx: the 0.11 wheel finds its MPI library through mpi4py

import dolfinx
import numpy as np
import ufl
from dolfinx import fem, io
from dolfinx.fem import petsc
from petsc4py import PETSc

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ns_blocks  # noqa: E402
from dolfinx_stokes import boundary_results, inflow_profile, read_mesh  # noqa: E402

MONITOR = bool(os.environ.get("DOLFINX_ADAPT_MONITOR"))
"""Print PETSc's SNES residuals (set DOLFINX_ADAPT_MONITOR=1)."""

DENSITY_UNITS = 1e-6
"""ρ in kg/m³ × this gives ρ in the units where μ (Pa·s) Δu (mm/s over mm²) is in Pa/mm: kg/mm³ × 1e3."""


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("surface", help="lumen surface (what `vascfem mesh` reads)")
    p.add_argument("--scale", type=float, default=1.0, help="vascfem --scale (1000 for a surface in metres)")
    p.add_argument("--model", choices=("stokes", "navier-stokes"), default="stokes")
    p.add_argument("--continuation", choices=("density", "pseudo-transient"), default="density",
                   help="Navier–Stokes: Newton steps in ρ from Stokes, or pseudo-time steps at the full ρ")
    p.add_argument("--pseudo-dt", type=float, help="first pseudo-time step in s (default 0.1 R/U at the inlet)")
    p.add_argument("--grad-div", type=float, default=1.0, help="Navier–Stokes: grad-div stabilisation γ (div u, "
                   "div v) with γ = this × ρ U D at the inlet (default 1; 0: plain Galerkin, Re ≤ 282 on the "
                   "carotid)")
    p.add_argument("--cycles", type=int, default=3, help="adaptation cycles after the first solve (default 3)")
    p.add_argument("--cells", type=int, nargs="+", help="cells asked of `vascfem adapt` in each cycle (one value: "
                   "every cycle); default: the first mesh's cells × --growth^k")
    p.add_argument("--growth", type=float, default=1.0, help="cells of cycle k / cells of cycle 0 (default 1: the "
                   "same budget, redistributed)")
    p.add_argument("--rel", type=float, default=0.6, help="R_el of the first mesh (and the bound of the adapted size)")
    p.add_argument("--boundary-layer", type=int, default=1, help="prism sublayers (0: none)")
    p.add_argument("--mesh-option", action="append", default=[], help="more vascfem options, e.g. "
                   "'--bl-thickness 0.3' (repeatable; given to mesh and adapt)")
    p.add_argument("--adapt-option", action="append", default=[], help="more `vascfem adapt` options")
    p.add_argument("--first-mesh", help="use this vascfem .xdmf (FEniCS profile, boundaries.json beside it) as cycle 0")
    p.add_argument("--flow", type=float, help="inflow Q in mm³/s (default: from --reynolds)")
    p.add_argument("--reynolds", type=float, default=300.0, help="inlet Reynolds number ρ U 2R / μ that sets Q "
                   "when --flow is not given (default 300)")
    p.add_argument("--viscosity", type=float, default=3.5e-3, help="μ in Pa·s (default 3.5e-3)")
    p.add_argument("--density", type=float, default=1060.0, help="ρ in kg/m³ (default 1060)")
    p.add_argument("--solver", choices=("auto", "direct", "iterative"), default="auto")
    p.add_argument("--direct-below", type=int, default=400_000, help="`auto`: MUMPS below this many dofs; above, "
                   "the iterative solver for Stokes and MUMPS out of core for Navier–Stokes")
    p.add_argument("--rtol", type=float, default=1e-8, help="relative tolerance of the Krylov solver")
    p.add_argument("--mumps-blr", type=float, default=0.0, metavar="EPS", help="direct: MUMPS block low-rank "
                   "factors with dropping tolerance EPS, preconditioning GMRES (0: off, the full LU)")
    p.add_argument("--mumps-ooc", action="store_true", help="direct: MUMPS out of core (factors on disk, in "
                   "MUMPS_OOC_TMPDIR or /tmp)")
    p.add_argument("--vascfem", default="vascfem", help="the vascfem command (split like a shell line)")
    p.add_argument("--workdir", default="adapt_run", help="meshes, velocities and wall data go here")
    p.add_argument("--wall-data", action="store_true", help="write W/cycle{k}_wall.npz (wall τ at P1 vertices)")
    p.add_argument("--json", action="store_true", help="one JSON line per cycle")
    return p.parse_args(argv)


def run_vascfem(args, subcommand: str, out: Path, extra: list[str]) -> dict:
    """Run `vascfem SUBCOMMAND SURFACE ... -o OUT --json` and return its summary."""
    cmd = [*shlex.split(args.vascfem), subcommand, args.surface, "--scale", repr(args.scale), "--rel", repr(args.rel),
           "--boundary-layer", str(args.boundary_layer), *[w for o in args.mesh_option for w in shlex.split(o)],
           *extra, "-o", str(out), "--json"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode:
        sys.exit(f"dolfinx_adapt: `{shlex.join(cmd)}` failed (exit {done.returncode}):\n{done.stderr[-3000:]}")
    return json.loads(done.stdout)


def spaces(domain):
    """Return the P2 vector velocity and P1 pressure spaces (Taylor–Hood, as separate blocks)."""
    gdim = domain.geometry.dim
    return fem.functionspace(domain, ("Lagrange", 2, (gdim,))), fem.functionspace(domain, ("Lagrange", 1))


def rigid_body_modes(V) -> PETSc.NullSpace:
    """Return the six rigid-body modes of V (the near-null space GAMG coarsens with)."""
    x = V.tabulate_dof_coordinates()
    imap, bs = V.dofmap.index_map, V.dofmap.index_map_bs
    n = imap.size_local
    x = x[:n]
    basis = np.zeros((6, n, bs))
    for k in range(3):
        basis[k, :, k] = 1.0
    basis[3, :, 0], basis[3, :, 1] = -x[:, 1], x[:, 0]
    basis[4, :, 0], basis[4, :, 2] = x[:, 2], -x[:, 0]
    basis[5, :, 1], basis[5, :, 2] = -x[:, 2], x[:, 1]
    vecs = []
    for b in basis:
        v = PETSc.Vec().createMPI((n * bs, imap.size_global * bs), bsize=bs, comm=V.mesh.comm)
        v.setArray(b.ravel())
        vecs.append(v)
    for i, v in enumerate(vecs):
        for w in vecs[:i]:
            v.axpy(-v.dot(w), w)
        v.scale(1.0 / v.norm())
    return PETSc.NullSpace().create(vectors=vecs, comm=V.mesh.comm)


def solver_options(kind: str, krylov: str, rtol: float, blr: float = 0.0, ooc: bool = False) -> dict:
    """Return the KSP options (no prefix) of the direct or the block-preconditioned iterative solver.

    `blr` > 0: MUMPS's block low-rank factorisation (ICNTL 35 = 2: the factors kept compressed) with dropping
    tolerance `blr` (CNTL 7); the factorisation is then approximate and preconditions GMRES to `rtol`.
    `ooc`: MUMPS out of core (ICNTL 22 = 1), the factors written to MUMPS_OOC_TMPDIR (default /tmp)."""
    if kind == "direct":
        return {"ksp_type": "gmres" if blr else "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps",
                "mat_mumps_icntl_14": 200, "ksp_error_if_not_converged": True,
                **({"mat_mumps_icntl_35": 2, "mat_mumps_cntl_7": blr, "ksp_rtol": rtol, "ksp_atol": 1e-30,
                    "ksp_max_it": 200, "ksp_gmres_restart": 200} if blr else {}),
                **({"mat_mumps_icntl_22": 1} if ooc else {})}
    return {"ksp_type": krylov, "ksp_rtol": rtol, "ksp_atol": 1e-30, "ksp_max_it": 2000,
            **({"ksp_gmres_restart": 200} if krylov == "gmres" else {}), "ksp_error_if_not_converged": True,
            "pc_type": "fieldsplit", "pc_fieldsplit_type": "additive",
            "fieldsplit_u_0_ksp_type": "preonly", "fieldsplit_u_0_pc_type": "gamg",
            "fieldsplit_u_0_pc_gamg_threshold": 0.02, "fieldsplit_u_0_mg_levels_ksp_type": "chebyshev",
            "fieldsplit_u_0_mg_levels_pc_type": "jacobi", "fieldsplit_u_0_mg_levels_ksp_max_it": 3,
            "fieldsplit_p_1_ksp_type": "preonly", "fieldsplit_p_1_pc_type": "jacobi"}


def solver_name(kind: str, blr: float, ooc: bool) -> str:
    """The linear solver as the JSON line names it: "iterative", "direct", "direct (MUMPS BLR 0.0001, out of core)"."""
    extras = [f"MUMPS BLR {blr:g}"] * bool(blr) + ["out of core"] * ooc
    return f"{kind} ({', '.join(extras)})" if kind == "direct" and extras else kind


def push_options(prefix: str, options: dict, keep: bool):
    """Put the fieldsplit sub-solver options (which LinearProblem/NonlinearProblem would drop after their
    own setFromOptions, before the splits exist) into PETSc's database under `prefix`."""
    opts = PETSc.Options()
    for k, v in options.items():
        if keep == k.startswith("fieldsplit_"):
            opts[prefix + k] = v
    return {k: v for k, v in options.items() if not k.startswith("fieldsplit_")} if keep else options


class Flow:
    """The Stokes / Navier–Stokes problem of the module doc on one mesh."""

    def __init__(self, domain, facet_tags, meta, flow, mu, rho, solver, rtol, blr=0.0, ooc=False):
        self.domain, self.facet_tags, self.meta = domain, facet_tags, meta
        self.mu, self.rho = mu, rho
        self.V, self.Q = spaces(domain)
        self.u, self.p = fem.Function(self.V, name="u"), fem.Function(self.Q, name="p")
        self.dofs = (self.V.dofmap.index_map.size_global * self.V.dofmap.index_map_bs
                     + self.Q.dofmap.index_map.size_global)
        self.kind = solver if solver != "auto" else "direct"
        self.rtol, self.blr, self.ooc = rtol, blr, ooc
        fdim = domain.topology.dim - 1
        role = {b["id"]: b["role"] for b in meta["boundaries"]}
        inlet = next(b for b in meta["boundaries"] if b["role"] == "inlet")
        self.flow = flow
        self.inflow = fem.Function(self.V)
        self.inflow.interpolate(inflow_profile(inlet, flow))

        def bc(value, ids):
            facets = np.concatenate([facet_tags.find(i) for i in ids])
            return fem.dirichletbc(value, fem.locate_dofs_topological(self.V, fdim, facets))

        self.bcs = [bc(self.inflow, [inlet["id"]]), bc(fem.Function(self.V), [i for i, r in role.items() if r == "wall"])]
        self.iterations = []

    def _forms(self):
        u, v = ufl.TrialFunction(self.V), ufl.TestFunction(self.V)
        p, q = ufl.TrialFunction(self.Q), ufl.TestFunction(self.Q)
        mu = fem.Constant(self.domain, self.mu)
        eps = ufl.sym
        a00 = 2 * mu * ufl.inner(eps(ufl.grad(u)), eps(ufl.grad(v))) * ufl.dx
        mass = (1.0 / mu) * p * q * ufl.dx
        return u, v, p, q, mu, a00, mass

    def _near_null(self, problem):
        if self.kind == "iterative":
            problem.P_mat.getNestSubMatrix(0, 0).setNearNullSpace(rigid_body_modes(self.V))

    def stokes(self):
        """Solve Stokes flow into self.u, self.p; return the seconds."""
        u, v, p, q, mu, a00, mass = self._forms()
        a = [[a00, -p * ufl.div(v) * ufl.dx], [-q * ufl.div(u) * ufl.dx, None]]
        L = [ufl.inner(fem.Constant(self.domain, np.zeros(3)), v) * ufl.dx, fem.Constant(self.domain, 0.0) * q * ufl.dx]
        options = solver_options(self.kind, "minres", self.rtol, self.blr, self.ooc)
        t0 = time.perf_counter()
        kw = dict(P=[[a00, None], [None, mass]], kind="nest") if self.kind == "iterative" else dict(kind="mpi")
        options = push_options("stokes_", options, keep=self.kind == "iterative")
        problem = petsc.LinearProblem(a, L, bcs=self.bcs, u=[self.u, self.p], petsc_options_prefix="stokes_",
                                      petsc_options=options, **kw)
        self._near_null(problem)
        if self.kind == "iterative":
            problem.solver.setFromOptions()
        problem.solve()
        self.iterations.append(("stokes", problem.solver.getIterationNumber()))
        return time.perf_counter() - t0

    def navier_stokes(self, first_step=0.5, backflow=1.0, max_solves=16, continuation="density", pseudo_dt=None,
                      max_steps=80, grad_div=1.0):
        """Steady Navier–Stokes by Newton (PETSc SNES, backtracking line search) with continuation in ρ from
        the current (Stokes) solution: ρ goes up by `first_step` × ρ per step; a step that does not converge
        in 12 iterations is taken again from the last converged solution at half its size, a converged one
        lets the next step grow 1.5×. Return the seconds. `grad_div` × ρ U D (U, D the inlet's mean speed and
        diameter, ρ the full density in every step) is the γ of the grad-div term γ (div u, div v) (module doc).
        The outlets get the backflow stabilisation
        −β ρ ∫ (u·n)₋ u·v ds ((u·n)₋ = min(u·n, 0), β = `backflow`). Measured without γ on the carotid
        at R_el 0.6: Newton straight from Stokes at Re 300 stalls (the residual 285 -> 250 in 30 steps), and so does
        Picard; the continuation reaches Re 278 and every step beyond stalls.

        `continuation="pseudo-transient"` instead: implicit Euler steps in a pseudo time at the full ρ,
        ρ (u − uₙ)/Δt added to the momentum equation, each step solved by the same Newton; Δt starts at
        `pseudo_dt` (default 0.1 R/U, R and U the inlet's radius and mean speed) and follows switched
        evolution relaxation, Δt ← Δt · clip(rₙ₋₁ / rₙ, 0.5, 4) with r = ‖δu‖/Δt (δu the step's change: r is
        the steady residual's size at the step's solution; a step that fails is taken again at Δt / 4); once ‖δu‖ < 1e-8 ‖u‖ or Δt > 1e6 R/U the steady problem is solved
        by Newton from there (up to `max_steps` steps)."""
        _, _, _, _, mu, _, _ = self._forms()
        v, q = ufl.TestFunction(self.V), ufl.TestFunction(self.Q)
        du, dp = ufl.TrialFunction(self.V), ufl.TrialFunction(self.Q)
        rho = fem.Constant(self.domain, 0.0)
        eps = ufl.sym
        u, p = self.u, self.p
        n = ufl.FacetNormal(self.domain)
        ds = ufl.Measure("ds", domain=self.domain, subdomain_data=self.facet_tags)
        outlets = [b["id"] for b in self.meta["boundaries"] if b["role"] == "outlet"]
        dout = sum((ds(i) for i in outlets[1:]), ds(outlets[0]))
        un_minus = 0.5 * (ufl.dot(u, n) - abs(ufl.dot(u, n)))
        inv_dt = fem.Constant(self.domain, 0.0)
        u_old = fem.Function(self.V)
        inlet = next(b for b in self.meta["boundaries"] if b["role"] == "inlet")
        gamma = fem.Constant(self.domain, grad_div * self.rho * DENSITY_UNITS * self.flow / inlet["area"]
                             * 2 * inlet["radius"])
        F = [(2 * mu * ufl.inner(eps(ufl.grad(u)), eps(ufl.grad(v))) + rho * ufl.inner(ufl.grad(u) * u, v)
              + rho * inv_dt * ufl.inner(u - u_old, v) - p * ufl.div(v) + gamma * ufl.div(u) * ufl.div(v)) * ufl.dx
             - backflow * rho * un_minus * ufl.inner(u, v) * dout,
             -q * ufl.div(u) * ufl.dx]
        J = petsc.derivative_block(F, [u, p], [du, dp])
        J[1][1] = None
        options = {"snes_type": "newtonls", "snes_linesearch_type": "bt", "snes_rtol": 1e-9, "snes_atol": 1e-10,
                   "snes_max_it": 12, **({"snes_monitor": None} if MONITOR else {}),
                   **(solver_options("direct", "gmres", self.rtol * 1e2, self.blr, self.ooc) if self.kind == "direct"
                      else {"ksp_error_if_not_converged": True})}
        t0 = time.perf_counter()
        problem = petsc.NonlinearProblem(F, [u, p], J=J, bcs=self.bcs, petsc_options_prefix="ns_",
                                         petsc_options=options, kind="mpi" if self.kind == "direct" else "nest")
        if self.kind == "iterative":
            self.blocks = ns_blocks.configure(problem.solver.getKSP(), self.Q, mu, rho, gamma, u, self.facet_tags,
                                              outlets, near_null=rigid_body_modes(self.V), rtol=self.rtol * 1e2)
        if continuation == "pseudo-transient":
            return self._pseudo_transient(problem, rho, inv_dt, u_old, pseudo_dt, max_steps, t0)
        done, step = 0.0, first_step
        for _ in range(max_solves):
            saved = u.x.array.copy(), p.x.array.copy()
            share = min(1.0, done + step)
            rho.value = share * self.rho * DENSITY_UNITS
            reason, its = self._newton(problem)
            self.iterations.append(("newton", round(share, 4), *its, reason))
            if reason > 0:
                done, step = share, 1.5 * step
                if done >= 1.0:
                    return time.perf_counter() - t0
            else:
                self._restore(*saved)
                step *= 0.5
        raise RuntimeError(f"Navier–Stokes: no convergence beyond {done:.3f} × ρ in {max_solves} Newton solves: "
                           f"{self.iterations}")

    @staticmethod
    def _newton(problem) -> tuple[int, tuple[int, int]]:
        """Run one Newton solve; return (SNES converged reason, -1 on a PETSc error; (Newton, linear iterations))."""
        try:
            problem.solve()
            reason = problem.solver.getConvergedReason()
        except PETSc.Error:
            reason = -1
        snes = problem.solver
        return int(reason), (snes.getIterationNumber(), snes.getLinearSolveIterations())

    def _restore(self, u_values, p_values) -> None:
        """Put back velocity and pressure values saved before a failed solve."""
        self.u.x.array[:], self.p.x.array[:] = u_values, p_values
        self.u.x.scatter_forward()
        self.p.x.scatter_forward()

    def _pseudo_transient(self, problem, rho, inv_dt, u_old, pseudo_dt, max_steps, t0):
        """Run the pseudo-transient continuation of `navier_stokes`; return the seconds."""
        u, p = self.u, self.p
        inlet = next(b for b in self.meta["boundaries"] if b["role"] == "inlet")
        scale = inlet["radius"] / (self.flow / inlet["area"])
        dt = pseudo_dt or 0.1 * scale
        rho.value = self.rho * DENSITY_UNITS
        last_rate = None
        for _ in range(max_steps):
            steady = dt > 1e6 * scale
            inv_dt.value = 0.0 if steady else 1.0 / dt
            u_old.x.array[:] = u.x.array
            u_old.x.scatter_forward()
            saved = p.x.array.copy()
            reason, its = self._newton(problem)
            change = float(np.linalg.norm(u.x.array - u_old.x.array))
            self.iterations.append(("pseudo", float(f"{dt:.4g}") if not steady else "steady", *its, reason,
                                    float(f"{change:.4g}")))
            if reason <= 0:
                self._restore(u_old.x.array, saved)
                if steady:
                    dt = 1e5 * scale
                dt /= 4
                continue
            if steady:
                return time.perf_counter() - t0
            size = max(float(np.linalg.norm(u.x.array)), 1e-300)
            if change < 1e-8 * size:
                dt = 2e6 * scale
                continue
            rate = change / dt  # ∝ the steady residual ρ (u − uₙ)/Δt at the step's solution
            dt *= min(max((last_rate or rate) / max(rate, 1e-300), 0.5), 4.0)
            last_rate = rate
        raise RuntimeError(f"Navier–Stokes: the pseudo-transient continuation did not reach a steady solution in "
                           f"{max_steps} steps: {self.iterations}")

    def wss(self, wall_ids):
        """Return (mean |τ| over the wall, L2 norm of τ over the wall, wall area)."""
        n = ufl.FacetNormal(self.domain)
        tau = self.traction(n)
        ds = ufl.Measure("ds", domain=self.domain, subdomain_data=self.facet_tags)
        dw = sum((ds(i) for i in wall_ids[1:]), ds(wall_ids[0]))

        def integral(form):
            return self.domain.comm.allreduce(fem.assemble_scalar(fem.form(form)), op=MPI.SUM)

        area = integral(fem.Constant(self.domain, 1.0) * dw)
        return integral(ufl.sqrt(ufl.inner(tau, tau) + 1e-30) * dw) / area, np.sqrt(integral(ufl.inner(tau, tau) * dw)), area

    def traction(self, n):
        sn = 2 * self.mu * ufl.sym(ufl.grad(self.u)) * n
        return sn - ufl.dot(sn, n) * n

    def wall_data(self, wall_ids) -> dict:
        """Return the wall's P1 vertices, triangles, τ there (lumped L2 projection) and lumped area weights."""
        domain = self.domain
        tdim = domain.topology.dim
        V1 = fem.functionspace(domain, ("Lagrange", 1, (3,)))
        S1 = fem.functionspace(domain, ("Lagrange", 1))
        ds = ufl.Measure("ds", domain=domain, subdomain_data=self.facet_tags)
        dw = sum((ds(i) for i in wall_ids[1:]), ds(wall_ids[0]))
        n = ufl.FacetNormal(domain)
        b = fem.assemble_vector(fem.form(ufl.inner(self.traction(n), ufl.TestFunction(V1)) * dw)).array
        m = fem.assemble_vector(fem.form(ufl.TestFunction(S1) * dw)).array
        domain.topology.create_connectivity(tdim, 0)
        domain.topology.create_connectivity(tdim - 1, 0)
        cell_vertices = domain.topology.connectivity(tdim, 0).array.reshape(-1, 4)
        vertex_dof = np.empty(domain.topology.index_map(0).size_local + domain.topology.index_map(0).num_ghosts, int)
        vertex_dof[cell_vertices.ravel()] = S1.dofmap.list.ravel()
        facets = np.concatenate([self.facet_tags.find(i) for i in wall_ids])
        f2v = domain.topology.connectivity(tdim - 1, 0)
        tri = vertex_dof[np.array([f2v.links(f) for f in facets])]
        used, tri = np.unique(tri, return_inverse=True)
        tri = tri.reshape(-1, 3)
        x = S1.tabulate_dof_coordinates()[used]
        tau = b.reshape(-1, 3)[used] / m[used, None]
        return {"points": x, "triangles": tri, "tau": tau, "weight": m[used]}


def solve_on(mesh_path: Path, args, flow: float, model: str) -> tuple[dict, "Flow"]:
    domain, facet_tags, meta = read_mesh(mesh_path)
    kind = args.solver
    probe = spaces(domain)
    dofs = probe[0].dofmap.index_map.size_global * 3 + probe[1].dofmap.index_map.size_global
    ooc = args.mumps_ooc
    if kind == "auto":
        kind = "direct" if dofs < args.direct_below or model == "navier-stokes" else "iterative"
        ooc = ooc or (kind == "direct" and dofs >= args.direct_below)
    prob = Flow(domain, facet_tags, meta, flow, args.viscosity, args.density, kind, args.rtol, args.mumps_blr, ooc)
    seconds = {"stokes": prob.stokes()}
    if model == "navier-stokes":
        seconds["navier_stokes"] = prob.navier_stokes(continuation=args.continuation, pseudo_dt=args.pseudo_dt,
                                                      grad_div=args.grad_div)
    result = boundary_results(domain, facet_tags, meta, prob.u, prob.p)
    wall_ids = [b["id"] for b in meta["boundaries"] if b["role"] == "wall"]
    mean, l2, area = prob.wss(wall_ids)
    result.update(dofs=prob.dofs, velocity_dofs=result["dofs"], wss_mean=mean, wss_l2=l2, wall_area=area,
                  solver=solver_name(kind, args.mumps_blr, ooc), iterations=prob.iterations,
                  seconds=seconds)
    return result, prob


def main(argv=None):
    args = parse_args(argv)
    work = Path(args.workdir)
    work.mkdir(parents=True, exist_ok=True)
    summaries = {}
    first = Path(args.first_mesh) if args.first_mesh else work / "cycle0.xdmf"
    if not args.first_mesh:
        summaries[0] = run_vascfem(args, "mesh", first, [])
    meta = json.loads(first.with_name(first.stem + ".boundaries.json").read_text())
    inlet = next(b for b in meta["boundaries"] if b["role"] == "inlet")
    rho = args.density * DENSITY_UNITS
    flow = args.flow if args.flow else args.reynolds * args.viscosity * inlet["area"] / (rho * 2 * inlet["radius"])
    reynolds = rho * flow / inlet["area"] * 2 * inlet["radius"] / args.viscosity
    mesh_path, cells0 = first, None
    for k in range(args.cycles + 1):
        t0 = time.perf_counter()
        if k:
            if args.cells:
                asked = args.cells[min(k - 1, len(args.cells) - 1)]
            else:
                asked = int(round(cells0 * args.growth ** k))
            velocity = work / f"cycle{k - 1}_velocity.xdmf"
            mesh_path = work / f"cycle{k}.xdmf"
            summaries[k] = run_vascfem(args, "adapt", mesh_path, ["--solution", str(velocity), "--field", "velocity",
                                                                  "--cells", str(asked),
                                                                  *[w for o in args.adapt_option for w in shlex.split(o)]])
        result, prob = solve_on(mesh_path, args, flow, args.model)
        hybrid = summaries.get(k, {}).get("cells")
        if cells0 is None:
            cells0 = sum(hybrid.values()) if hybrid else result["cells"]
        if k < args.cycles or args.wall_data:
            prob.u.name = "velocity"
            with io.XDMFFile(prob.domain.comm, str(work / f"cycle{k}_velocity.xdmf"), "w") as f:
                f.write_mesh(prob.domain)
                f.write_function(prob.u)
        if args.wall_data:
            data = prob.wall_data([b["id"] for b in prob.meta["boundaries"] if b["role"] == "wall"])
            if prob.domain.comm.rank == 0:
                np.savez(work / f"cycle{k}_wall.npz", **data)
        line = {"cycle": k, "model": args.model, "pressure_drop": result["pressure_drop"],
                "wss_mean": result["wss_mean"], "wss_l2": result["wss_l2"], "wall_area": result["wall_area"],
                "cells": result["cells"],
                "hybrid_cells": hybrid, "dofs": result["dofs"], "velocity_dofs": result["velocity_dofs"],
                "split": result["split"], "mass_balance": result["mass_balance"], "flow": flow, "reynolds": reynolds,
                "solver": result["solver"], "iterations": result["iterations"], "mesh": str(mesh_path),
                "adapt": summaries.get(k, {}).get("adapt"), "solve_seconds": result["seconds"],
                "seconds": time.perf_counter() - t0, "dolfinx": dolfinx.__version__}
        if line["adapt"]:
            line["adapt"] = {key: line["adapt"][key] for key in ("cells_asked", "cells_obtained", "runs", "size_min",
                                                                 "size_max", "indicator_min", "indicator_max")}
        if prob.domain.comm.rank:
            continue
        if args.json:
            print(json.dumps(line), flush=True)
        else:
            print(f"cycle {k}: {result['cells']} tet10 ({hybrid or ''}), {result['dofs']} dofs, {result['solver']}: "
                  f"pressure drop {result['pressure_drop']:.5g} Pa, WSS mean {result['wss_mean']:.5g} Pa, "
                  f"L2 {result['wss_l2']:.5g} Pa·mm (Re {reynolds:.0f}, Q {flow:.5g} mm³/s)", flush=True)


if __name__ == "__main__":
    main()
