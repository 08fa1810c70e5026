"""Run by a DOLFINx Python (`dolfinx_env.dolfinx_python()`: 0.11 or Debian's 0.5) from the tests: read our
mesh with DOLFINx's own reader and print JSON.

    python dolfinx_read.py MESH.xdmf      XDMFFile: mesh, facet tags, cell tags (volume, areas, region volumes)
    python dolfinx_read.py MESH.xdmf FACETS.xdmf     the same, the facet tags from their own file (split layout)
    python dolfinx_read.py MESH.vtkhdf    dolfinx.io.vtkhdf.read_mesh (≥ 0.10): the mesh only (no tags there)
    python dolfinx_read.py MESH.msh       dolfinx.io.gmsh.read_from_msh (≥ 0.10, needs the gmsh module): cell
                                          types and counts; on a one-type mesh its tags, volume and areas too
"""

import json
import sys

from mpi4py import MPI  # before dolfinx: the 0.11 wheel finds its MPI library through mpi4py

import basix
import dolfinx
import numpy as np
import ufl

path = sys.argv[1]
facet_tags = cell_tags = None
extra = {}
if path.endswith(".vtkhdf"):
    from dolfinx.io import vtkhdf

    mesh = vtkhdf.read_mesh(MPI.COMM_WORLD, path)
elif path.endswith(".msh"):
    from dolfinx.io import gmsh as gmshio

    data = gmshio.read_from_msh(path, MPI.COMM_WORLD, 0, gdim=3)
    mesh, facet_tags, cell_tags = data.mesh, data.facet_tags, data.cell_tags
    topology = mesh.topology
    extra = {"cells_per_type": {t.name: m.size_global for t, m in zip(topology.entity_types[3], topology.index_maps(3))},
             "degrees": [c.degree for c in mesh.geometry.cmaps],
             "physical_groups": {name: [g.dim, g.tag] for name, g in data.physical_groups.items()},
             "tags": cell_tags is not None and facet_tags is not None}
    if len(topology.entity_types[3]) > 1:  # mixed: forms on it are not this script's business
        print(json.dumps(extra))
        sys.exit(0)
    if facet_tags is not None:
        topology.create_connectivity(2, 3)
else:
    with dolfinx.io.XDMFFile(MPI.COMM_WORLD, path, "r") as f:
        mesh = f.read_mesh(name="mesh")
        mesh.topology.create_connectivity(2, 3)
        cell_tags = f.read_meshtags(mesh, name="mesh")
    with dolfinx.io.XDMFFile(MPI.COMM_WORLD, sys.argv[2] if len(sys.argv) > 2 else path, "r") as f:
        facet_tags = f.read_meshtags(mesh, name="facet_tags")
one = dolfinx.fem.Constant(mesh, 1.0)
cmap = mesh.geometry.cmaps[0] if hasattr(mesh.geometry, "cmaps") else mesh.geometry.cmap


def integral(measure):
    return float(dolfinx.fem.assemble_scalar(dolfinx.fem.form(one * measure)))


result = {
    **extra,
    "dolfinx": dolfinx.__version__,
    "cell_type": mesh.topology.cell_type.name,
    "volume": integral(ufl.dx(domain=mesh)),
    "n_cells": mesh.topology.index_map(3).size_global,
    "degree": cmap.degree,
}
if facet_tags is not None:
    ds = ufl.Measure("ds", domain=mesh, subdomain_data=facet_tags)
    dx = ufl.Measure("dx", domain=mesh, subdomain_data=cell_tags)
    points = {name: basix.create_element(basix.ElementFamily.P, cell, 2).points.tolist()
              for name, cell in (("tet10", basix.CellType.tetrahedron), ("tri6", basix.CellType.triangle))}
    result.update({
        "areas": {int(i): integral(ds(int(i))) for i in np.unique(facet_tags.values)},
        "region_volumes": {int(i): integral(dx(int(i))) for i in np.unique(cell_tags.values)},
        "basix_tet10_points": points["tet10"],
        "basix_tri6_points": points["tri6"],
    })
print(json.dumps(result))
