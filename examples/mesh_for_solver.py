"""Mesh a vessel with vascfem and hand the P2 mesh and its boundary ids to a FEM solver.

    python examples/mesh_for_solver.py [SURFACE --scale S]

Without a surface it meshes vascfem's built-in example vessel. The solver here is scikit-fem
(`pip install '.[test]'`): a P2 Laplace problem for a potential p with p = 1 on the inlet, p = 0
on every outlet and dp/dn = 0 on the wall (the wall id is what makes it natural there). It prints
how the inflow splits among the outlets (the discrete flux: the reaction A·p on each cap's dofs).
"""

import argparse
import tempfile
from pathlib import Path

import numpy as np
from skfem import Basis, ElementTetP2, asm, condense, solve
from skfem.models.poisson import laplace

import vascfem
from vascfem.highorder.prism_split import split_prisms
from vascfem.app.example import build_example_vessel
from vascfem.surface.io import write_surface
from verification.stokes import facet_index, to_skfem


def mesh(surface: Path | None, scale: float) -> vascfem.MeshModel:
    """Return the meshed model of `surface`, or of the built-in example vessel."""
    if surface is None:
        surface = Path(tempfile.mkdtemp()) / "example_vessel.stl"
        write_surface(surface, build_example_vessel())
    return vascfem.mesh_vessel(surface, scale=scale, rel=0.4)


def solve_potential(model: vascfem.MeshModel) -> dict[str, float]:
    """Return the flux of -grad p through each cap (P2 Laplace, inlet 1, outlets 0), by reaction."""
    tets = split_prisms(model.volume)  # FEniCS-style all-tet10 mesh, P2 geometry kept
    m = to_skfem(tets)
    tri6 = tets.block("triangle6")
    facets = {name: facet_index(m, tri6.data[tri6.tags == i, :3]) for i, name in model.facet_names.items()}
    basis = Basis(m, ElementTetP2())
    fixed = {name: basis.get_dofs(facets=f).all() for name, f in facets.items() if name != "wall"}
    p = np.zeros(basis.N)
    p[fixed["inlet"]] = 1.0
    A = asm(laplace, basis)
    p = solve(*condense(A, np.zeros(basis.N), x=p, D=np.concatenate(list(fixed.values()))))
    reaction = A @ p
    return {name: float(reaction[dofs].sum()) for name, dofs in fixed.items()}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("surface", nargs="?", type=Path)
    parser.add_argument("--scale", type=float, default=1.0)
    args = parser.parse_args()
    model = mesh(args.surface, args.scale)
    print(f"P2 mesh: {len(model.volume.points)} nodes, of which the first {model.volume.n_vertices} are the P1 vertices")
    fluxes = solve_potential(model)
    inflow = fluxes.pop("inlet")
    print(f"inflow {inflow:.4f}; share per outlet: " + ", ".join(f"{k} {-v / inflow:.1%}" for k, v in fluxes.items()))


if __name__ == "__main__":
    main()
