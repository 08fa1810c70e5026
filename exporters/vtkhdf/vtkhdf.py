"""VTKHDF writer (h5py) and reader (VTK's vtkHDFReader): VTK's HDF5 unstructured-grid layout,
version 2.0, one partition.

Profiles (option `profile`, as the .xdmf's):
- "fenics" (default): what DOLFINx 0.11's `dolfinx.io.vtkhdf.read_mesh` reads (measured with the
  `dolfinx-solver-real` wheel): volume cells only, all tetrahedra. Prisms are split into 3 tets each
  (`vascfem.highorder.prism_split`, as the fenics XDMF: boundary and volume unchanged); tet10 goes in
  as the VTK Lagrange tetrahedron, type 71 (the type DOLFINx's own writer uses; our VTK tet10 node
  order is Lagrange's at degree 2), linear tets as 10. DOLFINx refuses any 18-node prism ("Unknown
  prism layout") and cannot take facets in the same grid, so there are none: the boundary ids stay
  in the .xdmf / .msh and NAME.boundaries.json. RegionIds is kept as cell data for ParaView.
- "hybrid": the grid of our .vtu for ParaView: cells then facets (tet10 24, wedge18 32, tri6 22,
  quad9 28; linear 10, 13, 5, 9), CellEntityIds (boundary id on facets, 0 on cells).

/VTKHDF                   attrs Version = [2, 0], Type = "UnstructuredGrid" (ASCII)
/VTKHDF/NumberOfPoints, NumberOfCells, NumberOfConnectivityIds   (1,) int64
/VTKHDF/Points            (n, 3) float64
/VTKHDF/Offsets, Connectivity, Types   VTK node order
/VTKHDF/CellData          RegionIds (region id on cells, 0 on facets), CellEntityIds (hybrid only), int32
/VTKHDF/FieldData         FacetNames, RegionNames ("id=name"), Boundaries (the boundary metadata
                          JSON), StageLog (JSON, when a log is given), Profile: variable-length
                          ASCII strings, the type VTK's own vtkHDFWriter uses (fixed-length strings
                          crash 9.7's reader); NumberOfVertices, ElementOrder (int32)
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import vtk
from vtk.util.numpy_support import numpy_to_vtk, vtk_to_numpy

from vascfem.base.atomic import atomic_output
from vascfem.boundaries import mesh_boundaries, to_json
from vascfem.errors import BadInputError
from vascfem.highorder import prism_split
from vascfem.model import VolumeMesh
from vascfem.volume.blocks import merge_by_type

from exporters.vtu.vtu import cell_types, from_grid, name_strings, vtk_arrays

VERSION = (2, 0)
PROFILES = ("fenics", "hybrid")
LAGRANGE_TETRAHEDRON, QUADRATIC_TETRA = 71, 24
"""VTK_LAGRANGE_TETRAHEDRON (the fenics profile's tet10) and VTK_QUADRATIC_TETRA: same nodes, same order."""


def _fenics_arrays(mesh: VolumeMesh) -> dict[str, np.ndarray]:
    """Return the flat VTK arrays of the fenics profile: the prisms split, tet10 as type 71, no facets."""
    if any(b.type in ("wedge", "wedge18") for b in mesh.cells):
        mesh = prism_split.split_prisms(mesh)
    tets = VolumeMesh(mesh.points, merge_by_type(mesh.cells), [], mesh.order, mesh.n_vertices,
                      dict(mesh.facet_names), dict(mesh.cell_names))
    arrays = vtk_arrays(tets)
    arrays["types"][arrays["types"] == QUADRATIC_TETRA] = LAGRANGE_TETRAHEDRON
    del arrays["CellEntityIds"]
    return arrays


def write(path, mesh: VolumeMesh, *, profile: str = "fenics", log=None, boundaries=None) -> None:
    """Write `mesh` as a .vtkhdf file in the "fenics" or "hybrid" profile (module doc), with the
    `boundaries` metadata (default `mesh_boundaries(mesh)`, taken before any prism split) and the stage `log`."""
    if profile not in PROFILES:
        raise BadInputError(f"unknown VTKHDF profile {profile!r}; choose one of {', '.join(PROFILES)}")
    boundaries = boundaries if boundaries is not None else mesh_boundaries(mesh)
    arrays = _fenics_arrays(mesh) if profile == "fenics" else vtk_arrays(mesh)
    ascii_string = h5py.string_dtype("ascii")
    strings = {**name_strings(mesh), "Boundaries": [to_json(boundaries)], "Profile": [profile]}
    if log is not None:
        strings["StageLog"] = [json.dumps(log, default=str)]
    with atomic_output(path) as tmp, h5py.File(tmp, "w") as h5:
        root = h5.create_group("VTKHDF")
        root.attrs["Version"] = np.array(VERSION, dtype=np.int64)
        root.attrs.create("Type", np.bytes_("UnstructuredGrid"))
        root["NumberOfPoints"] = np.array([len(mesh.points)], dtype=np.int64)
        root["NumberOfCells"] = np.array([len(arrays["types"])], dtype=np.int64)
        root["NumberOfConnectivityIds"] = np.array([len(arrays["connectivity"])], dtype=np.int64)
        root["Points"] = mesh.points
        root["Offsets"], root["Connectivity"], root["Types"] = arrays["offsets"], arrays["connectivity"], arrays["types"]
        cell_data = root.create_group("CellData")
        for name in ("CellEntityIds", "RegionIds"):
            if name in arrays:
                cell_data[name] = arrays[name]
        root.create_group("PointData")
        field = root.create_group("FieldData")
        for name, values in strings.items():
            field.create_dataset(name, data=np.array([v.encode("ascii", "backslashreplace") for v in values],
                                                     dtype=object), dtype=ascii_string)
        field["NumberOfVertices"] = np.array([mesh.n_vertices], dtype=np.int32)
        field["ElementOrder"] = np.array([mesh.order], dtype=np.int32)


def _classic_types(grid: vtk.vtkUnstructuredGrid) -> vtk.vtkUnstructuredGrid:
    """Return `grid` with its Lagrange tetrahedra of 10 nodes retyped as VTK_QUADRATIC_TETRA (same order)."""
    types = cell_types(grid).copy()
    sizes = np.diff(vtk_to_numpy(grid.GetCells().GetOffsetsArray()))
    lagrange = (types == LAGRANGE_TETRAHEDRON) & (sizes == 10)
    if not lagrange.any():
        return grid
    types[lagrange] = QUADRATIC_TETRA
    out = vtk.vtkUnstructuredGrid()
    out.ShallowCopy(grid)
    out.SetCells(numpy_to_vtk(types, deep=1, array_type=vtk.VTK_UNSIGNED_CHAR), grid.GetCells())
    return out


def read(path) -> VolumeMesh:
    """Return the volume mesh of a .vtkhdf unstructured grid (ours in either profile, or any with
    CellEntityIds), read by VTK's vtkHDFReader."""
    path = Path(path)
    if not path.is_file():
        raise BadInputError(f"cannot read {path}: no such file")
    with h5py.File(path, "r") as h5:
        kind = h5["VTKHDF"].attrs.get("Type") if "VTKHDF" in h5 else None
    if kind is None or bytes(kind).decode() != "UnstructuredGrid":
        raise BadInputError(f"{path} is not a VTKHDF unstructured grid (no /VTKHDF group with Type "
                            "'UnstructuredGrid'); write it with -o NAME.vtkhdf or VTK's vtkHDFWriter")
    reader = vtk.vtkHDFReader()
    reader.SetFileName(str(path))
    reader.Update()
    return from_grid(_classic_types(reader.GetOutput()), path)
