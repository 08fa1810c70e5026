"""Run by /usr/bin/python3 (Debian's DOLFINx) from test_exporters: read our XDMF, print JSON."""

import json
import sys

import basix
import dolfinx
import numpy as np
import ufl
from dolfinx.io import XDMFFile
from mpi4py import MPI

with XDMFFile(MPI.COMM_WORLD, sys.argv[1], "r") as f:
    mesh = f.read_mesh(name="mesh")
    mesh.topology.create_connectivity(2, 3)
    facet_tags = f.read_meshtags(mesh, name="facet_tags")
    cell_tags = f.read_meshtags(mesh, name="mesh")
one = dolfinx.fem.Constant(mesh, 1.0)


def integral(measure):
    return float(dolfinx.fem.assemble_scalar(dolfinx.fem.form(one * measure)))


ds = ufl.Measure("ds", domain=mesh, subdomain_data=facet_tags)
dx = ufl.Measure("dx", domain=mesh, subdomain_data=cell_tags)
points = {name: basix.create_element(basix.ElementFamily.P, cell, 2).points.tolist()
          for name, cell in (("tet10", basix.CellType.tetrahedron), ("tri6", basix.CellType.triangle))}
print(json.dumps({
    "volume": integral(ufl.dx(domain=mesh)),
    "areas": {int(i): integral(ds(int(i))) for i in np.unique(facet_tags.values)},
    "region_volumes": {int(i): integral(dx(int(i))) for i in np.unique(cell_tags.values)},
    "n_cells": mesh.topology.index_map(3).size_global,
    "degree": mesh.geometry.cmap.degree,
    "basix_tet10_points": points["tet10"],
    "basix_tri6_points": points["tri6"],
}))
