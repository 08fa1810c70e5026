"""Native HDF5 mesh file (h5py), layout "vascfem-mesh" version 1 (README "Native HDF5 layout").

/                      attrs: format, format_version, order, n_vertices, units, node_order,
                       versions (JSON), stage_log (JSON list, when a log is given)
/points                (n, 3) float64; for order 2 the first n_vertices rows are the corners
/cells/<type>/connectivity   (m, k) int64 in the internal (= Gmsh) node order
/cells/<type>/region_ids     (m,) int32           attrs of /cells/<type>: cell_type, n_nodes,
                                                  node_order, gmsh_type, vtk_type
/cells.attrs["names"]        JSON {region id: name}
/facets/<type>/...           the same with boundary_ids; /facets.attrs["names"] {id: name},
                             /facets.attrs["boundaries"] the boundary metadata JSON (vascfem.boundaries)
/p1/<linear type>/connectivity  the corner columns of each cell block: with /p1.attrs
                                n_vertices they are the P1 (pressure) mesh on points[:n_vertices]
"""

from __future__ import annotations

import json
from importlib import metadata
from pathlib import Path

import h5py
import numpy as np

from vascfem.base.atomic import atomic_output
from vascfem.boundaries import mesh_boundaries, to_json
from vascfem.elements import LINEAR, N_NODES
from vascfem.errors import BadInputError
from vascfem.model import CellBlock, VolumeMesh, cell_names, facet_names

from exporters.gmsh.msh import GMSH_TYPES
from exporters.rows import write_rows
from vascfem.volume.blocks import corner_count, merge_by_type
from exporters.vtu.vtu import VTK_TYPES

FORMAT = "vascfem-mesh"
FORMAT_VERSION = 1
NODE_ORDER = "internal = Gmsh MSH 4.1 (vascfem.elements; permutations in vascfem/base/node_order.py)"


def _versions() -> dict[str, str]:
    """Return the versions of vascfem and the libraries that shaped the mesh."""
    out = {}
    for name in ("vascfem", "numpy", "scipy", "gmsh", "meshpy", "vtk", "h5py"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def _write_blocks(group, blocks: list[CellBlock], tag_name: str) -> None:
    for b in _by_type(blocks):
        sub = group.create_group(b.type)
        write_rows(sub, "connectivity", b.data.shape, np.int64, lambda i, j, data=b.data: data[i:j])
        sub[tag_name] = b.tags
        sub.attrs.update(cell_type=b.type, n_nodes=N_NODES[b.type], node_order=NODE_ORDER,
                         gmsh_type=GMSH_TYPES[b.type], vtk_type=VTK_TYPES[b.type])


def write(path, mesh: VolumeMesh, *, log=None, boundaries=None, units: str = "mm") -> None:
    """Write `mesh` in the native HDF5 layout (module doc), with `units`, the stage `log` and the
    `boundaries` metadata (default `mesh_boundaries(mesh)`)."""
    boundaries = boundaries if boundaries is not None else mesh_boundaries(mesh, units=units)
    with atomic_output(path) as tmp, h5py.File(tmp, "w") as h5:
        h5.attrs.update(format=FORMAT, format_version=FORMAT_VERSION, order=mesh.order,
                        n_vertices=mesh.n_vertices, units=units, node_order=NODE_ORDER,
                        versions=json.dumps(_versions()))
        if log is not None:
            h5.attrs["stage_log"] = json.dumps(log, default=str)
        h5["points"] = mesh.points
        _write_blocks(h5.create_group("cells"), mesh.cells, "region_ids")
        _write_blocks(h5.create_group("facets"), mesh.facets, "boundary_ids")
        h5["cells"].attrs["names"] = json.dumps(cell_names(mesh))
        h5["facets"].attrs["names"] = json.dumps(facet_names(mesh))
        h5["facets"].attrs["boundaries"] = to_json(boundaries)
        p1 = h5.create_group("p1")
        p1.attrs["n_vertices"] = mesh.n_vertices
        for b in _by_type(mesh.cells):
            k = corner_count(b.type)
            write_rows(p1, f"{LINEAR.get(b.type, b.type)}/connectivity", (len(b.data), k), np.int64,
                       lambda i, j, data=b.data, k=k: data[i:j, :k])


def _by_type(blocks: list[CellBlock]) -> list[CellBlock]:
    """Return one block per type: the blocks themselves when each type has one (no copy), else merged."""
    return blocks if len({b.type for b in blocks}) == len(blocks) else merge_by_type(blocks)


def read(path) -> VolumeMesh:
    """Return the volume mesh of a native .h5 file (format "vascfem-mesh")."""
    if not Path(path).is_file():
        raise BadInputError(f"cannot read {path}: no such file")
    with h5py.File(path, "r") as h5:
        if h5.attrs.get("format") != FORMAT:
            raise BadInputError(f"{path} is not a vascfem HDF5 mesh (no format={FORMAT!r} attribute); "
                                "an .h5 beside an .xdmf is read through its .xdmf")
        blocks = [[CellBlock(t, g[t]["connectivity"][()], g[t][tag][()]) for t in g]
                  for g, tag in ((h5["cells"], "region_ids"), (h5["facets"], "boundary_ids"))]
        names = [{int(k): v for k, v in json.loads(h5[g].attrs["names"]).items()} for g in ("cells", "facets")]
        return VolumeMesh(h5["points"][()], blocks[0], blocks[1], order=int(h5.attrs["order"]),
                          n_vertices=int(h5.attrs["n_vertices"]), facet_names=names[1], cell_names=names[0])
